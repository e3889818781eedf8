"""Standard poses in the z-up world frame, placing a body on the floor, and left/right mirroring.

World frame (docs/contracts.md#scene, #motion): right-handed, z up, metres, floor at z = 0; yaw about z with
yaw 0 = facing +x.  The body model's canonical frame is y up, facing +z, left = +x, so the
world ``global_orient`` folds in the y-up -> z-up rotation as AMASS does:

    R_world = Rz(yaw + pi/2) @ Rx(pi/2) @ R_canonical

``Rx(pi/2)`` takes y (up) to z and the facing direction +z to -y; ``Rz(pi/2)`` turns -y to +x.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import torch

from favor.body.base import NUM_BETAS, SMPLX_JOINT_NAMES, BodyModel, BodyParams
from favor.geometry import rotations

REST_ARM_DROP = math.radians(70.0)
"""Rest pose: each arm lowered this far from the T-pose (shoulder rotation about the body's forward axis).

SMPL-X's T-pose upper arms already point 8-16 degrees below horizontal (its regressed skeleton is
not symmetric), so on the mannequin the upper arms then hang 78-86 degrees below horizontal and the
shoulder-wrist lines about 75 degrees; the hands stay about 5 cm clear of the hips and thighs."""
REST_ELBOW_FLEX = math.radians(10.0)
"""Rest pose: a slight forward bend of each elbow."""

_L_SHOULDER, _R_SHOULDER = SMPLX_JOINT_NAMES.index("left_shoulder"), SMPLX_JOINT_NAMES.index("right_shoulder")
_L_ELBOW, _R_ELBOW = SMPLX_JOINT_NAMES.index("left_elbow"), SMPLX_JOINT_NAMES.index("right_elbow")


def world_orient_rotmat(yaw: float | torch.Tensor, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``(..., 3, 3)`` rotation from the canonical frame to the z-up world for a body facing ``yaw`` (radians)."""
    yaw = torch.as_tensor(yaw, dtype=dtype)
    half_pi = torch.full_like(yaw, math.pi / 2)
    zero = torch.zeros_like(yaw)
    about_z = rotations.rotvec_to_rotmat(torch.stack([zero, zero, yaw + half_pi], dim=-1))
    about_x = rotations.rotvec_to_rotmat(torch.stack([half_pi, zero, zero], dim=-1))
    return about_z @ about_x


def world_orient(yaw: float | torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``(..., 3)`` axis-angle ``global_orient`` of an upright body facing ``yaw`` in the world, zero body pose."""
    return rotations.rotmat_to_rotvec(world_orient_rotmat(yaw)).to(dtype)


def facing_yaw(joints: torch.Tensor) -> torch.Tensor:
    """``(B,)`` world yaw (radians) a body faces, from ``(B, 55, 3)`` z-up world joints.

    Forward is ``(left_hip - right_hip) x up``, so it follows the pelvis, not the head or the feet.
    """
    left = joints[:, SMPLX_JOINT_NAMES.index("left_hip")] - joints[:, SMPLX_JOINT_NAMES.index("right_hip")]
    up = torch.tensor([0.0, 0.0, 1.0], dtype=joints.dtype, device=joints.device).expand_as(left)
    forward = torch.linalg.cross(left, up, dim=-1)
    return torch.atan2(forward[:, 1], forward[:, 0])


def _posed(batch: int, yaw: float | None, dtype: torch.dtype, betas: torch.Tensor | None) -> BodyParams:
    params = BodyParams.zeros(batch, dtype)
    if yaw is not None:
        params.global_orient = world_orient(yaw, dtype).expand(batch, 3).clone()
    if betas is not None:
        params.betas = torch.as_tensor(betas, dtype=dtype).reshape(-1, NUM_BETAS).expand(batch, -1).clone()
    return params


def t_pose(
    batch: int = 1, *, yaw: float | None = 0.0, dtype: torch.dtype = torch.float32, betas: torch.Tensor | None = None
) -> BodyParams:
    """SMPL-X's zero pose (arms straight out, mean hands), upright in the world facing ``yaw``, at the origin.

    ``yaw=None`` keeps the canonical frame (``global_orient`` zero).  ``transl`` is zero: use
    :func:`standing_at` to put the feet on the floor.
    """
    return _posed(batch, yaw, dtype, betas)


def rest_pose(
    batch: int = 1, *, yaw: float | None = 0.0, dtype: torch.dtype = torch.float32, betas: torch.Tensor | None = None
) -> BodyParams:
    """Standing with the arms relaxed at the sides (70 degrees down from the T-pose, elbows bent 10 degrees).

    Same frame conventions as :func:`t_pose`.
    """
    params = _posed(batch, yaw, dtype, betas)
    pose = params.body_pose
    # body_pose row j-1 is SMPL-X joint j; +x is the body's left, so the two sides turn oppositely
    pose[:, _L_SHOULDER - 1, 2] = -REST_ARM_DROP
    pose[:, _R_SHOULDER - 1, 2] = REST_ARM_DROP
    pose[:, _L_ELBOW - 1, 1] = -REST_ELBOW_FLEX
    pose[:, _R_ELBOW - 1, 1] = REST_ELBOW_FLEX
    return params


@torch.no_grad()
def _soles_and_pelvis(model: BodyModel, params: BodyParams) -> tuple[torch.Tensor, torch.Tensor]:
    out = model(params)
    soles = torch.as_tensor(model.regions.soles, device=params.device)
    return out.vertices[:, soles, 2].amin(dim=1), out.joints[:, 0]


def standing_at(
    model: BodyModel,
    betas: torch.Tensor | Sequence[float] | None,
    x: float,
    y: float,
    yaw: float,
    pose: BodyParams | None = None,
) -> BodyParams:
    """World-frame parameters of a body standing on the floor with its pelvis above ``(x, y)``, facing ``yaw``.

    Args:
        model: the body model (its sole vertices define "on the floor").
        betas: ``(10,)`` shape; zeros when None.
        x, y: metres, world floor position of the pelvis.
        yaw: radians about +z, 0 = facing +x.
        pose: body, hand, jaw and eye pose to keep (any batch size); :func:`rest_pose` when None.
            Its ``global_orient`` is replaced by the upright orientation for ``yaw``.

    Returns:
        Parameters whose lowest sole vertex is at z = 0 and whose pelvis joint is at ``(x, y)``.
    """
    base = rest_pose(1) if pose is None else pose.detach()
    batch, dtype = base.batch_size, base.dtype
    shape = torch.zeros(NUM_BETAS) if betas is None else torch.as_tensor(betas)
    params = replace(
        base,
        global_orient=world_orient(yaw, dtype).to(base.device).expand(batch, 3).clone(),
        transl=torch.zeros(batch, 3, dtype=dtype, device=base.device),
        betas=shape.to(dtype=dtype, device=base.device).reshape(-1, NUM_BETAS).expand(batch, -1).clone(),
    )
    lowest, pelvis = _soles_and_pelvis(model, params)
    target = torch.tensor([x, y], dtype=dtype, device=base.device)
    params.transl = torch.cat([target - pelvis[:, :2], -lowest[:, None]], dim=1)
    return params


def _mirror_permutation() -> list[int]:
    swap = {"left_": "right_", "right_": "left_"}
    out = []
    for name in SMPLX_JOINT_NAMES:
        prefix = next((p for p in swap if name.startswith(p)), None)
        out.append(
            SMPLX_JOINT_NAMES.index(swap[prefix] + name[len(prefix) :]) if prefix else SMPLX_JOINT_NAMES.index(name)
        )
    return out


_MIRROR = torch.tensor(_mirror_permutation())


def mirror_params(
    params: BodyParams,
    *,
    normal: Sequence[float] | torch.Tensor | None = None,
    model: BodyModel | None = None,
) -> BodyParams:
    """Mirror a body across a plane: left and right swap, and the posed body is reflected.

    Local joint rotations mirror in the body's canonical frame (reflection of x, the body's left):
    the joint's left/right partner takes ``(r_x, -r_y, -r_z)``; the hands swap the same way.  The
    global rotation ``R`` becomes ``N R M`` (``M`` reflects canonical x, ``N`` is the reflection
    across the plane through the origin with unit ``normal`` in the params' frame).

    Args:
        params: batch ``B``, canonical or world frame.
        normal: ``(3,)`` plane normal in the frame of ``global_orient`` / ``transl``; default ``(1, 0, 0)``
            (the canonical sagittal plane).  For z-up world motion use ``(0, 1, 0)`` (the x-z plane),
            which keeps a body facing +x facing +x.
        model: the pelvis rest position and the mean hands of ``model`` make ``transl`` and the hand
            poses exact; required unless ``normal`` is the canonical x axis, in which case the pelvis is
            taken at x = 0 and the mean hands as mirror images of each other.

    The reflected *surface* is matched: a body whose skeleton is not exactly symmetric (SMPL-X's
    regressed joints, hence the mannequin's, are a few millimetres off) has its pelvis joint land
    ``2 * pelvis_x`` (about 6 mm) from the reflection of the original pelvis joint.
    Mirroring twice returns the input.
    """
    dtype, device = params.dtype, params.device
    flip = torch.tensor([1.0, -1.0, -1.0], dtype=dtype, device=device)
    reflect_x = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=dtype, device=device))
    n = torch.tensor([1.0, 0.0, 0.0]) if normal is None else torch.as_tensor(normal, dtype=torch.float64)
    n = (n / torch.linalg.norm(n)).to(dtype=dtype, device=device)
    if model is None and float(n[0].abs()) < 1.0 - 1e-9:
        raise ValueError("mirroring across a plane other than the canonical x = 0 needs model= (the pelvis position)")
    reflect_n = torch.eye(3, dtype=dtype, device=device) - 2.0 * torch.outer(n, n)

    pose = params.full_pose()
    if model is not None:
        mean = torch.as_tensor(model.hand_mean, dtype=dtype, device=device)
        pose = torch.cat([pose[:, :25], pose[:, 25:] + mean], dim=1)
    mirrored = pose[:, _MIRROR.to(device)] * flip
    if model is not None:
        mirrored = torch.cat([mirrored[:, :25], mirrored[:, 25:] - mean], dim=1)
    rot = rotations.rotvec_to_rotmat(params.global_orient)
    mirrored_rot = reflect_n @ rot @ reflect_x
    mirrored[:, 0] = rotations.rotmat_to_rotvec(mirrored_rot)

    transl = params.transl @ reflect_n.T
    if model is not None:
        with torch.no_grad():
            rest = model(replace(BodyParams.zeros(params.batch_size, dtype, device), betas=params.betas)).joints[:, 0]
        # keep the reflected pelvis where it belongs although the pelvis joint is not at canonical x = 0
        off_plane = rest - rest @ reflect_x.T
        transl = transl + rest @ reflect_n.T - rest - ((rot @ off_plane[..., None])[..., 0]) @ reflect_n.T
    return BodyParams.from_full_pose(mirrored, transl=transl, betas=params.betas)
