"""Grasp refine: the grasp frame post-optimized with paper eq. 1-3, then the object bound to the hand.

A fitted capture's hand is rarely exactly on the object: markers sit on the back of the hand, the
fingers are not captured, the object's shape is its markers' box.  At each grasp frame the grasping
hand's pose (its wrist and fingers) is refined by

    argmin  w_p L_penetrate (eq. 1)  +  w_c L_contact (eq. 2)  +  L_reg (eq. 4, L1 to the fitted pose)

with the keyframe package's own loss functions and weights (:mod:`favor.keyframes.losses`,
:class:`favor.keyframes.config.LossWeights`); the object pose stays the tracked one (it is measured).
Between grasp and release the object is then bound to the wrist with the grasp frame's transform
(as :mod:`favor.motion.carry`, eq. 6's binding); over the last third of the hold the one correction
that lands it on its tracked release pose is eased in (``favor.motion.carry.ramp_to``; the fitted hand
drifts from the measured object by a few cm over a carry, 3.6 cm on the Vicon box lift, which would
otherwise jump at the release).  The hand keeps the refined finger pose and the wrist its correction
(a constant local turn) until the release.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from favor.body.base import SMPLX_JOINT_NAMES, BodyModel, BodyParams
from favor.capture.types import CaptureEvent, TrackedObject
from favor.geometry import rotations
from favor.geometry.primitives import shape_mesh
from favor.geometry.transforms import invert_T
from favor.keyframes import losses
from favor.keyframes.config import LossWeights
from favor.motion.carry import object_frame_sdf, ramp_to
from favor.schemas.scene import SceneObject

REFINE_ITERS = 60
REFINE_LR = 0.01
CONTACT_RADIUS_M = 0.03
"""eq. 2's indicator threshold (3 cm in the paper)."""
_SURFACE_POINTS = 600
RELEASE_RAMP = 1.0 / 3.0
"""Share of a hold, at its end, over which the bound object is eased onto its tracked release pose."""


def release_ramp(frames: int) -> np.ndarray:
    """``(frames,)`` weights: 0, then a smoothstep over the last third of a hold to 1 at its last frame."""
    n = max(1, int(np.ceil(frames * RELEASE_RAMP)))
    x = np.clip((np.arange(frames) - (frames - 1 - n)) / n, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class GraspRefinement:
    """What the refine did at one grasp (depths are the deepest hand vertex inside the object, mm)."""

    frame: int
    object: str
    hand: str
    depth_before_mm: float
    depth_after_mm: float
    contact_before_mm: float
    contact_after_mm: float
    """sqrt of eq. 2 (RMS anchor-to-object distance over the pairs within 3 cm), mm."""


def _scene_object(obj: TrackedObject) -> SceneObject:
    return SceneObject.model_validate({"id": obj.object_id, "category": obj.object_id, "shape": obj.shape,
                                       "position": [0.0, 0.0, 0.0]})  # fmt: skip


def _wrist_row(side: str) -> int:
    return SMPLX_JOINT_NAMES.index(f"{side}_wrist") - 1


def refine_grasp(
    body: BodyModel, params: BodyParams, side: str, obj: TrackedObject, frame: int, iters: int = REFINE_ITERS
) -> tuple[BodyParams, GraspRefinement]:
    """Refine frame ``frame`` of ``params`` (the sequence) for ``side``'s grasp of ``obj``.

    Returns the refined one-frame parameters and the before/after measures.
    """
    region = body.regions.right_hand if side == "right" else body.regions.left_hand
    weights = LossWeights()
    sdf_local = object_frame_sdf(_scene_object(obj))
    T_wo = torch.as_tensor(obj.poses[frame], dtype=torch.float32)
    T_ow = invert_T(T_wo)
    mesh = shape_mesh(_scene_object(obj).shape)
    surface = np.asarray(trimesh.sample.sample_surface(mesh, _SURFACE_POINTS, seed=0)[0])
    surface_world = torch.as_tensor(surface, dtype=torch.float32) @ T_wo[:3, :3].T + T_wo[:3, 3]
    hand_ids = np.asarray(region.vertices, dtype=np.int64)
    anchor_ids = np.asarray(region.anchor_vertices, dtype=np.int64)
    rows = np.concatenate([hand_ids, anchor_ids])
    start = params.index(frame).to(torch.float32)
    hand_field = f"{side}_hand_pose"
    wrist = _wrist_row(side)
    ref_hand = getattr(start, hand_field).detach().clone()
    ref_wrist = start.body_pose[:, wrist].detach().clone()
    hand = ref_hand.clone().requires_grad_(True)
    wrist_rot = ref_wrist.clone().requires_grad_(True)

    def terms() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        p = start.clone()
        setattr(p, hand_field, hand)
        pose = p.body_pose.clone()
        pose[:, wrist] = wrist_rot
        p.body_pose = pose
        verts = body.forward_vertices(p, rows).vertices[0]
        local = verts[: len(hand_ids)] @ T_ow[:3, :3].T + T_ow[:3, 3]
        sdf = sdf_local(local)
        con = losses.contact(verts[len(hand_ids) :], surface_world, CONTACT_RADIUS_M)
        return losses.penetration(sdf), con, sdf.min()

    with torch.no_grad():
        _pen0, con0, depth0 = terms()
    opt = torch.optim.Adam([hand, wrist_rot], lr=REFINE_LR)
    for _ in range(iters):
        opt.zero_grad()
        pen, con, _ = terms()
        reg = weights.reg_hand * losses.pose_regularizer(hand[0], ref_hand[0], torch.ones(hand.shape[1]))
        reg = reg + weights.reg_body * (wrist_rot - ref_wrist).abs().sum()
        loss = weights.penetration * pen + weights.contact * con + reg
        loss.backward()
        opt.step()
    with torch.no_grad():
        _pen1, con1, depth1 = terms()
        out = start.clone()
        setattr(out, hand_field, hand.detach().clone())
        out.body_pose[:, wrist] = wrist_rot.detach()[0]
    info = GraspRefinement(
        frame=frame,
        object=obj.object_id,
        hand=side,
        depth_before_mm=float(torch.relu(-depth0)) * 1000.0,
        depth_after_mm=float(torch.relu(-depth1)) * 1000.0,
        contact_before_mm=float(con0.sqrt()) * 1000.0,
        contact_after_mm=float(con1.sqrt()) * 1000.0,
    )
    return out, info


@torch.no_grad()
def wrist_transforms(body: BodyModel, params: BodyParams, side: str) -> np.ndarray:
    """``(T, 4, 4)`` float64 world transforms of ``side``'s wrist joint."""
    out = body.forward_vertices(params, np.zeros(1, dtype=np.int64))
    j = SMPLX_JOINT_NAMES.index(f"{side}_wrist")
    T = np.tile(np.eye(4), (params.batch_size, 1, 1))
    T[:, :3, :3] = out.joint_rotmats[:, j].double().numpy()
    T[:, :3, 3] = out.joints[:, j].double().numpy()
    return T


def grasp_pairs(events: list[CaptureEvent]) -> list[tuple[CaptureEvent, CaptureEvent]]:
    """Each grasp with the next release of the same object by the same hand."""
    pairs = []
    for i, e in enumerate(events):
        if e.type != "grasp":
            continue
        release = next(
            (r for r in events[i + 1 :] if r.type == "release" and r.object == e.object and r.hand == e.hand), None
        )
        if release is not None and release.frame > e.frame:
            pairs.append((e, release))
    return pairs


def refine_and_bind(
    body: BodyModel, params: BodyParams, objects: list[TrackedObject], events: list[CaptureEvent]
) -> tuple[BodyParams, list[TrackedObject], list[GraspRefinement]]:
    """Refine every grasp frame and bind its object to the hand until the release.

    ``params`` and the objects' poses share one frame rate; returns new ones (inputs untouched).
    """
    params = params.clone()
    by_id = {o.object_id: o for o in objects}
    poses = {o.object_id: o.poses.copy() for o in objects}
    done: list[GraspRefinement] = []
    for grasp, release in grasp_pairs(events):
        obj = by_id.get(grasp.object)
        if obj is None:
            continue
        g, r = grasp.frame, release.frame
        refined, info = refine_grasp(body, params, grasp.hand, obj, g)
        done.append(info)
        field = f"{grasp.hand}_hand_pose"
        wrist = _wrist_row(grasp.hand)
        hold = getattr(params, field).clone()
        hold[g : r + 1] = getattr(refined, field)[0]
        setattr(params, field, hold)
        # the wrist correction of the grasp frame holds until the release (a constant local turn)
        body_pose = params.body_pose.clone()
        R = rotations.rotvec_to_rotmat(body_pose[g : r + 1, wrist])
        fix = R[0].T @ rotations.rotvec_to_rotmat(refined.body_pose[0, wrist].to(R.dtype))
        body_pose[g : r + 1, wrist] = rotations.rotmat_to_rotvec(R @ fix)
        params.body_pose = body_pose
        T_wrist = wrist_transforms(body, params.index(slice(g, r + 1)), grasp.hand)
        tracked_release = poses[grasp.object][r].copy()
        binding = invert_T(T_wrist[0]) @ poses[grasp.object][g]
        poses[grasp.object][g : r + 1] = ramp_to(T_wrist @ binding, tracked_release, release_ramp(r - g + 1))
    bound = [
        TrackedObject(o.object_id, o.shape, poses[o.object_id], o.marker_labels, o.visible_fraction) for o in objects
    ]
    return params, bound, done
