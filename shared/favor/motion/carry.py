"""The carried object (paper "Object Motion", eq. 6): bound to the hand from grasp to release.

The binding is the wrist->object transform of the grasp keyframe,
``T_wrist_object = T_world_wrist(G)^-1 T_world_object(start)``, so at the grasp frame the
object is exactly where it stood.  Per carried frame ``t`` the object is
``T_world_wrist(t) T_wrist_object D(t)``; ``D(t)`` is eq. 6's refinement,

    argmin_D  sum_j -min(SDF_O(D^-1 T_wrist_object^-1 T_world_wrist(t)^-1 V_hj), 0)

over the grasping hand's vertices ``V_hj`` (the object's SDF in its own frame), optimized only
in frames where the hand penetrates, with a small pull to the identity and forced to the
identity at the grasp and release frames.  A last correction, ramped in over the place phase,
absorbs the IK's sub-millimetre residual so the object is *exactly* at its target pose at the
release frame; from then on it stays there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from favor.geometry import rotations
from favor.geometry.primitives import shape_mesh
from favor.geometry.sdf import MeshSDF, PrimitiveSet, object_primitives
from favor.geometry.transforms import invert_T
from favor.motion.trajectories import SdfFn
from favor.optim import Adam
from favor.schemas.scene import SceneObject


def object_frame_sdf(obj: SceneObject) -> SdfFn:
    """The object's SDF in its own frame (origin at its bottom centre), positive outside."""
    at_origin = obj.model_copy(update={"position": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]})
    if obj.shape.type in ("box", "cylinder", "sphere"):
        return PrimitiveSet(object_primitives(at_origin))
    return MeshSDF(shape_mesh(obj.shape))


def exp_se3(xi: torch.Tensor) -> torch.Tensor:
    """``(B, 4, 4)`` transforms from ``(B, 6)`` (rotation vector, translation) -- first order is enough here."""
    T = torch.zeros(xi.shape[0], 4, 4, dtype=xi.dtype)
    T[:, :3, :3] = rotations.rotvec_to_rotmat(xi[:, :3])
    T[:, :3, 3] = xi[:, 3:]
    T[:, 3, 3] = 1.0
    return T


@dataclass(frozen=True)
class CarryReport:
    """Eq. 6 on one carry."""

    frames: int
    frames_refined: int
    hand_depth_before_m: float
    """Deepest hand vertex inside the carried object over the carry, metres."""
    hand_depth_after_m: float
    release_correction_m: float
    """Translation the final ramp absorbed (the IK residual at the release frame), metres."""


def refine_binding(
    T_world_wrist: torch.Tensor,
    hand_vertices: torch.Tensor,
    T_wrist_object: np.ndarray,
    sdf_object: SdfFn,
    window: torch.Tensor,
    iters: int,
    *,
    reg: float,
    cull_m: float,
) -> tuple[torch.Tensor, float, float, int]:
    """Eq. 6 per frame.

    Args:
        T_world_wrist: ``(F, 4, 4)`` wrist transforms of the carried frames.
        hand_vertices: ``(F, H, 3)`` grasping hand vertices, world.
        T_wrist_object: ``(4, 4)`` the binding.
        sdf_object: the object's SDF in its own frame.
        window: ``(F,)`` in [0, 1]: how much of the correction a frame may take (0 at grasp and release).
        iters: Adam iterations.
        reg: pull of the correction to the identity (``MotionOptions.carry_reg``).
        cull_m: hand vertices farther than this outside the object in every refined frame are left out of
            the loop (``MotionOptions.carry_cull_m``; the result is checked and rerun with all of them when a
            left-out vertex ends inside).

    Returns:
        ``(F, 4, 4)`` corrections ``D``, depth before and after (metres), frames refined.
    """
    dtype = T_world_wrist.dtype
    Two = torch.as_tensor(T_wrist_object, dtype=dtype)
    T_world_object = T_world_wrist @ Two
    inv = torch.linalg.inv(T_world_object)
    local = (inv[:, None, :3, :3] @ hand_vertices[..., None])[..., 0] + inv[:, None, :3, 3]  # (F, H, 3)
    with torch.no_grad():
        d = sdf_object(local)
    inner = window > 0
    before = float((-d[inner].min()).clamp(min=0.0)) if bool(inner.any()) else 0.0
    eye = torch.eye(4, dtype=dtype).expand(len(local), 4, 4).clone()
    rows = torch.nonzero((d < 0).any(dim=1) & (window > 0)).flatten()
    if len(rows) == 0 or iters == 0:
        return eye, before, before, 0
    w = window[rows]
    near = (d[rows] < cull_m).any(dim=0)
    every = torch.ones_like(near)
    for columns in (near, every) if bool(near.any()) else (every,):
        xi = _adam_correction(local[rows][:, columns], w, sdf_object, iters, reg)
        with torch.no_grad():
            D = exp_se3(xi * w[:, None])
            eye[rows] = D
            Dinv = torch.linalg.inv(eye)
            q = (Dinv[:, None, :3, :3] @ local[..., None])[..., 0] + Dinv[:, None, :3, 3]
            d_after = sdf_object(q)
        left_out_inside = bool((d_after[rows][:, ~columns] < 0).any())
        if not left_out_inside:
            break
    after = float((-d_after[inner].min()).clamp(min=0.0))
    return eye, before, after, len(rows)


def _adam_correction(pts: torch.Tensor, w: torch.Tensor, sdf_object: SdfFn, iters: int, reg: float) -> torch.Tensor:
    """Eq. 6's Adam loop over ``(R, H', 3)`` object-frame hand points; the ``(R, 6)`` correction."""
    xi = torch.zeros(len(pts), 6, dtype=pts.dtype, requires_grad=True)
    adam = Adam([xi], lr=1e-3)
    for _ in range(iters):
        step = xi * w[:, None]
        R = rotations.rotvec_to_rotmat(step[:, :3])
        q = torch.einsum("fhj,fji->fhi", pts - step[:, None, 3:], R)  # D^-1 p = R^T (p - t)
        loss = torch.relu(-sdf_object(q)).sum() + reg * (xi * xi).sum()
        adam.zero_grad()
        loss.backward()
        adam.step()
    return xi.detach()


def ramp_to(T_world_object: np.ndarray, target: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Blend ``(F, 4, 4)`` poses towards the one correction that lands the last on ``target``.

    ``weights`` ``(F,)`` in [0, 1] (the last 1): frame ``f`` takes that share of the correction.
    """
    last = T_world_object[-1]
    E = invert_T(last) @ target
    rv = rotations.rotmat_to_rotvec(torch.as_tensor(E[:3, :3]))
    out = T_world_object.copy()
    for f, w in enumerate(weights):
        C = np.eye(4)
        C[:3, :3] = rotations.rotvec_to_rotmat(rv * float(w)).numpy()
        C[:3, 3] = E[:3, 3] * float(w)
        out[f] = T_world_object[f] @ C
    out[-1] = target
    return out
