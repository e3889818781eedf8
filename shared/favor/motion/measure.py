"""The metrics a synthesized motion carries (``Motion.metrics``), from :mod:`favor.metrics`.

Computed on the model's own vertices at the grasp and release frames (contact, hand-object
distance, SIV) and on vertex subsets over all frames (collision vertices and hands for the
penetration into static objects and the vertex speed, the soles for foot skating and the
floor offset), so a 600-frame motion is measured in well under a second.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from favor.body import BodyModel, BodyParams
from favor.geometry.primitives import world_mesh
from favor.geometry.sdf import PrimitiveSet
from favor.geometry.transforms import pose_from_T
from favor.metrics import foot_skating, hand_object_distance, in_contact, max_vertex_speed, penetration_depth
from favor.metrics.intersection import solid_intersection_volume
from favor.metrics.motion_quality import floor_offset
from favor.motion.kinematics import PoseKinematics
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene, SceneObject


def _posed(obj: SceneObject, T: np.ndarray) -> SceneObject:
    pos, q = pose_from_T(T)
    return obj.model_copy(update={"position": pos.tolist(), "rotation": q.tolist()})


def _object_penetration(scene: Scene, motion: Motion, tracks: dict[str, np.ndarray]) -> float:
    """Deepest point of a moved object inside the static scene or another object, over the motion, metres."""
    worst = 0.0
    objects = {o.id: o for o in scene.objects}
    for oid, T in tracks.items():
        obj = objects[oid]
        local = obj.model_copy(update={"position": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]})
        pts = np.asarray(world_mesh(local).sample(300, seed=1))
        world = np.einsum("tij,kj->tki", T[:, :3, :3], pts) + T[:, None, :3, 3]
        others = PrimitiveSet.from_objects([o for o in scene.objects if o.id != oid and o.id not in tracks])
        if len(others):
            with torch.no_grad():
                d = others(torch.as_tensor(world, dtype=torch.float32))
            worst = max(worst, float((-d.min()).clamp(min=0.0)))
    return worst


def measure_motion(
    model: BodyModel,
    scene: Scene,
    motion: Motion,
    steps: list[tuple[str, str, np.ndarray, np.ndarray]],
    object_tracks: dict[str, np.ndarray],
) -> dict[str, float | int | None]:
    """``Motion.metrics`` of a synthesized motion (metres, cm/s, m/s, cm^3; names carry the unit)."""
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    kin = PoseKinematics(model, params.betas[0])
    regions = model.regions
    with torch.no_grad():
        posed = kin.pose(params)
        soles = kin.skin(posed, regions.soles).double().numpy()
        probe_ids = np.unique(
            np.concatenate(
                [regions.collision_vertices, regions.right_hand.vertices[::4], regions.left_hand.vertices[::4]]
            )
        )
        probe = kin.skin(posed, probe_ids).double().numpy()
    fps = motion.fps
    skating = foot_skating(soles, fps)
    static = PrimitiveSet.from_scene(scene, static_only=True)

    def static_sdf(p: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return static(torch.as_tensor(p, dtype=torch.float32)).double().numpy()

    depth = 0.0
    if len(static):
        lo, hi = static.bounds()  # only a point inside the obstacles' box can be inside an obstacle
        inside_box = probe[np.all((probe >= lo) & (probe <= hi), axis=-1)]
        depth = penetration_depth(inside_box, static_sdf) if len(inside_box) else 0.0
    grasp_frames = [e.frame for e in motion.events if e.type == "grasp"]
    release_frames = [e.frame for e in motion.events if e.type == "release"]
    objects = {o.id: o for o in scene.objects}
    grasp_d: list[float] = []
    release_d: list[float] = []
    contact: list[bool] = []
    siv: list[float] = []
    with torch.no_grad():
        full = model(params.index(grasp_frames + release_frames)).vertices.double().numpy()
    faces = model.faces
    for i, (oid, side, _T0, _T1) in enumerate(steps):
        hand = regions.hand(side).vertices  # type: ignore[arg-type]
        for frame, store, row in ((grasp_frames[i], grasp_d, i), (release_frames[i], release_d, len(grasp_frames) + i)):
            mesh = world_mesh(_posed(objects[oid], object_tracks[oid][frame]))
            store.append(hand_object_distance(full[row][hand], mesh))
            if store is grasp_d:
                contact.append(in_contact(full[row], mesh))
                siv.append(_siv(full[row], faces, objects[oid], object_tracks[oid][frame]))
    return {
        "contact_ratio": float(np.mean(contact)),
        "penetration_cm3": float(np.mean(siv)),
        "siv_cm3": float(np.mean(siv)),
        "hand_object_distance_grasp_mm": 1000.0 * float(max(grasp_d)),
        "hand_object_distance_release_mm": 1000.0 * float(max(release_d)),
        "max_penetration_mm": 1000.0 * depth,
        "object_penetration_mm": 1000.0 * _object_penetration(scene, motion, object_tracks),
        "foot_skating_cm_per_s": skating.cm_per_s,
        "foot_skating_cm_per_frame": skating.cm_per_frame,
        "floor_offset_mm": 1000.0 * floor_offset(soles),
        "floor_lowest_min_mm": 1000.0 * float(soles[..., 2].min(axis=1).min()),
        "floor_lowest_max_mm": 1000.0 * float(soles[..., 2].min(axis=1).max()),
        "max_vertex_speed_m_s": max_vertex_speed(probe, fps),
        "duration_s": motion.num_frames / fps,
        **free_arm_measures(posed.positions.double().numpy(), motion),
    }


WALKING_M_S = 0.1
"""A frame is walking when the pelvis moves faster than this over the floor (metres per second, averaged over
:data:`SMOOTH_S`: the pelvis stops between steps)."""
SMOOTH_S = 1.0
MIN_WALK_S = 0.5
"""Shorter runs of walking frames are not a walk (a weight shift), seconds."""


def free_sides(motion: Motion) -> np.ndarray:
    """``(T,)`` per frame, the side of the hand that does not grasp: the other side of the hand of the frame's
    next grasp or release event (of the last event after it); ``left`` when the motion has no events."""
    events = sorted((e.frame, e.hand) for e in motion.events if e.type in ("grasp", "release"))
    out = np.full(motion.num_frames, "left", dtype=object)
    if not events:
        return out
    k = 0
    for f in range(motion.num_frames):
        while k < len(events) - 1 and events[k][0] < f:
            k += 1
        out[f] = "left" if events[k][1] == "right" else "right"
    return out


def walking_runs(pelvis_xy: np.ndarray, fps: int) -> list[np.ndarray]:
    """Frame indices of each run of walking frames (:data:`WALKING_M_S`, at least :data:`MIN_WALK_S` long)."""
    if len(pelvis_xy) < 2:
        return []
    speed = np.linalg.norm(np.diff(pelvis_xy, axis=0), axis=1) * fps
    speed = np.concatenate([speed[:1], speed])
    k = max(1, round(SMOOTH_S * fps))
    smooth = np.convolve(speed, np.ones(k) / k, mode="same")
    moving = smooth > WALKING_M_S
    runs: list[np.ndarray] = []
    start = None
    for f, m in enumerate([*moving, False]):
        if m and start is None:
            start = f
        elif not m and start is not None:
            if f - start >= MIN_WALK_S * fps:
                runs.append(np.arange(start, f))
            start = None
    return runs


def free_arm_measures(joints: np.ndarray, motion: Motion) -> dict[str, float]:
    """Where the free (non-grasping) hand goes, from ``(T, 55, 3)`` world joints (metres):

    - ``free_wrist_rise_m``: the highest the free wrist gets above the pelvis joint (a hanging arm: about
      -0.1; at the shoulders about +0.45; over the head +0.7 and more);
    - ``free_wrist_behind_m``: the farthest it gets behind the vertical plane through the pelvis joint
      across the body (the hip line's normal);
    - ``free_arm_swing_m``: over each walk, the range of the free wrist's offset ahead of the pelvis along
      the facing; the largest over the walks (0 without a walk).
    """
    from favor.body import SMPLX_JOINT_NAMES, facing_yaw

    T = joints.shape[0]
    if T == 0:
        return {"free_wrist_rise_m": 0.0, "free_wrist_behind_m": 0.0, "free_arm_swing_m": 0.0}
    sides = free_sides(motion)
    wrist_j = {s: SMPLX_JOINT_NAMES.index(f"{s}_wrist") for s in ("left", "right")}
    rows = np.arange(T)
    wrist = joints[rows, [wrist_j[str(s)] for s in sides]]
    pelvis = joints[:, 0]
    yaw = facing_yaw(torch.as_tensor(joints)).numpy()
    forward = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    rel = wrist - pelvis
    ahead = np.einsum("ti,ti->t", rel[:, :2], forward)
    swing = 0.0
    for run in walking_runs(pelvis[:, :2], motion.fps):
        swing = max(swing, float(ahead[run].max() - ahead[run].min()))
    return {
        "free_wrist_rise_m": float(rel[:, 2].max()),
        "free_wrist_behind_m": float(max(0.0, -ahead.min())),
        "free_arm_swing_m": swing,
    }


def _siv(vertices: np.ndarray, faces: np.ndarray, obj: SceneObject, T: np.ndarray) -> float:
    from favor.geometry.voxels import voxelize_object

    vox = voxelize_object(obj)
    centres = vox.centres @ T[:3, :3].T + T[:3, 3]
    return float(solid_intersection_volume(vertices, faces, centres, vox.pitch))


def metrics_of(model: BodyModel, scene: Scene, motion: Motion) -> dict[str, Any]:
    """Measure any ``favor.motion/v1`` document (e.g. one read from disk) against its scene."""
    steps: list[tuple[str, str, np.ndarray, np.ndarray]] = []
    tracks: dict[str, np.ndarray] = {}
    from favor.geometry.transforms import T_from_pose

    for oid, tr in motion.objects.items():
        tracks[oid] = np.stack([T_from_pose(p, q) for p, q in zip(tr.position, tr.rotation, strict=True)])
    grasps = [e for e in motion.events if e.type == "grasp"]
    for e in grasps:
        steps.append((e.object, e.hand, tracks[e.object][0], tracks[e.object][-1]))
    return measure_motion(model, scene, motion, steps, tracks)
