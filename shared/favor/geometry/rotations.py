"""Rotation conversions in torch (rotation vectors, matrices, unit quaternions), differentiable.

Why our own and not roma: the cold-start target (issue 16 item 5, a cold ``favor rearrange``
process ≤ 4 s beyond a warm job).  roma 1.8.0 (the only release on the index) wraps two of its
functions with ``torch._dynamo.disable`` when ``roma.mappings`` is imported, and so imports
``torch._dynamo`` (with sympy and ``torch.distributed``): 1.4 s of CPU on the idle dev machine,
3–4 s at load 6, for a process that never compiles anything; torch has no switch that keeps it out.
These are the few conversions favor uses, written with the same formulas roma documents (so
results agree to rounding; ``tests/unit/test_geometry_rotations.py`` checks values and gradients
against roma, which stays a test dependency), under roma's names and conventions:

- quaternions are **scalar-last** ``[x, y, z, w]`` (roma's layout; the motion contract's
  scalar-first ``[w, x, y, z]`` is converted in :mod:`favor.geometry.transforms`);
- every function takes any leading batch shape ``(..., 3)`` / ``(..., 3, 3)`` / ``(..., 4)``;
- small angles take a Taylor branch (rotation vector ↔ matrix/quaternion), so values and
  gradients stay finite at the identity.
"""

from __future__ import annotations

import math

import torch

_RODRIGUES_EPS = 1e-6
"""Below this angle (rad) :func:`rotvec_to_rotmat` uses ``I + [v]x`` (first order)."""


_ONE_OVER_2SQRT2 = 1.0 / (2.0 * math.sqrt(2.0))


def _taylor_switch(x: torch.Tensor) -> float:
    """Magnitude below which :func:`_sinc` and :func:`_x_over_sin` use their Taylor series:
    ``2 eps^(1/6)`` of the dtype (≈ 5e-3 in float64, 0.14 in float32), where the series' derivative
    error (∝ x^4) meets the closed form's cancellation error (∝ eps / x^2)."""
    return 2.0 * torch.finfo(x.dtype).eps ** (1.0 / 6.0)


def _sinc(x: torch.Tensor) -> torch.Tensor:
    """``sin(x) / x``, with ``1 - x²/6 + x⁴/120`` near 0."""
    small = x.abs() < _taylor_switch(x)
    safe = torch.where(small, torch.ones_like(x), x)  # the unused branch never divides by 0
    return torch.where(small, 1 - x**2 / 6 + x**4 / 120, torch.sin(x) / safe)


def _x_over_sin(x: torch.Tensor) -> torch.Tensor:
    """``x / sin(x)``, with ``1 + x²/6 + 7x⁴/360`` near 0."""
    small = x.abs() < _taylor_switch(x)
    safe = torch.where(small, torch.ones_like(x), torch.sin(x))
    return torch.where(small, 1 + x**2 / 6 + 7 * x**4 / 360, x / safe)


def _check(t: torch.Tensor, tail: tuple[int, ...], name: str) -> None:
    if tuple(t.shape[-len(tail) :]) != tail:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, tail))}), got {tuple(t.shape)}")


def rotvec_to_rotmat(rotvec: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` axis-angle vectors → ``(..., 3, 3)`` rotation matrices (Rodrigues' formula;
    ``I + [v]x`` below 1e-6 rad)."""
    _check(rotvec, (3,), "rotvec")
    theta = torch.linalg.vector_norm(rotvec, dim=-1)
    small = theta < _RODRIGUES_EPS
    # the axis from a clamped norm: torch.where would otherwise pass NaN gradients from 0/0
    k = rotvec / theta.clamp_min(_RODRIGUES_EPS)[..., None]
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    s, c1 = torch.sin(theta), 1 - torch.cos(theta)
    # products named once and reused (the gradients then sum in one fixed order)
    xs, ys, zs = kx * s, ky * s, kz * s
    xyc, xzc, yzc = kx * ky * c1, kx * kz * c1, ky * kz * c1
    xxc, yyc, zzc = kx**2 * c1, ky**2 * c1, kz**2 * c1
    full = torch.stack(
        [
            1 - yyc - zzc, xyc - zs, xzc + ys,
            xyc + zs, 1 - xxc - zzc, yzc - xs,
            xzc - ys, yzc + xs, 1 - xxc - yyc,
        ],
        dim=-1,
    )  # fmt: skip
    x, y, z = rotvec[..., 0], rotvec[..., 1], rotvec[..., 2]
    one = torch.ones_like(x)
    first = torch.stack([one, -z, y, z, one, -x, -y, x, one], dim=-1)
    R = torch.where(small[..., None], first, full)
    return R.unflatten(-1, (3, 3))


def rotmat_to_unitquat(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotation matrices → ``(..., 4)`` unit quaternions ``[x, y, z, w]``.

    Shepperd's method in Markley's form (J. Guid. Control Dyn. 31(2), 2008): the four candidate
    vectors ``4 q_i q`` are built from the matrix entries and the one with the largest ``q_i²`` is
    normalised, so the result is a unit quaternion even for a slightly non-orthonormal input and no
    square root of a small number is taken."""
    _check(R, (3, 3), "R")
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (row.unbind(-1) for row in R.unbind(-2))
    # rows: 4 q_x q, 4 q_y q, 4 q_z q, 4 q_w q (each [x, y, z, w])
    cand = torch.stack(
        [
            1 + r00 - r11 - r22, r10 + r01, r20 + r02, r21 - r12,
            r01 + r10, 1 + r11 - r22 - r00, r21 + r12, r02 - r20,
            r02 + r20, r12 + r21, 1 + r22 - r00 - r11, r10 - r01,
            r21 - r12, r02 - r20, r10 - r01, 1 + r00 + r11 + r22,
        ],
        dim=-1,
    ).unflatten(-1, (4, 4))  # fmt: skip
    best = cand.diagonal(dim1=-2, dim2=-1).argmax(dim=-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


def unitquat_to_rotmat(quat: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` unit quaternions ``[x, y, z, w]`` (not normalised here) → ``(..., 3, 3)``."""
    _check(quat, (4,), "quat")
    x, y, z, w = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    xx, yy, zz, ww = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    R = torch.stack(
        [
            xx - yy - zz + ww, 2 * (xy - zw), 2 * (xz + yw),
            2 * (xy + zw), -xx + yy - zz + ww, 2 * (yz - xw),
            2 * (xz - yw), 2 * (yz + xw), -xx - yy + zz + ww,
        ],
        dim=-1,
    )  # fmt: skip
    return R.unflatten(-1, (3, 3))


def rotvec_to_unitquat(rotvec: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` axis-angle vectors → ``(..., 4)`` unit quaternions ``[x, y, z, w]``:
    ``[sin(θ/2) axis, cos(θ/2)]`` written as ``sinc(θ/2)/2 · v`` (finite at θ = 0)."""
    _check(rotvec, (3,), "rotvec")
    theta = torch.linalg.vector_norm(rotvec, dim=-1)
    scale = _sinc(theta / 2) / 2.0
    return torch.cat([scale[..., None] * rotvec, torch.cos(theta / 2)[..., None]], dim=-1)


def unitquat_to_rotvec(quat: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` unit quaternions ``[x, y, z, w]`` → ``(..., 3)`` axis-angle vectors of angle
    ≤ π (the quaternion's sign is flipped to ``w ≥ 0`` first)."""
    _check(quat, (4,), "quat")
    sign = (quat[..., 3] > 0).to(quat.dtype) * 2.0 - 1.0
    q = quat * sign[..., None]
    half = torch.atan2(torch.linalg.vector_norm(q[..., :3], dim=-1), q[..., 3])
    return (2.0 * _x_over_sin(half))[..., None] * q[..., :3]


def rotmat_to_rotvec(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotation matrices → ``(..., 3)`` axis-angle vectors (angle ≤ π), through the
    unit quaternion (accurate near 0 and π, unlike ``acos((tr R - 1) / 2)``)."""
    return unitquat_to_rotvec(rotmat_to_unitquat(R))


def quat_product(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``p q`` of ``(..., 4)`` quaternions ``[x, y, z, w]`` (broadcasting)."""
    p, q = torch.broadcast_tensors(p, q)
    pv, pw, qv, qw = p[..., :3], p[..., 3:], q[..., :3], q[..., 3:]
    vec = pw * qv + qw * pv + torch.linalg.cross(pv, qv, dim=-1)
    w = pw[..., 0] * qw[..., 0] - (pv * qv).sum(dim=-1)
    return torch.cat([vec, w[..., None]], dim=-1)


def quat_conjugation(quat: torch.Tensor) -> torch.Tensor:
    """``[-x, -y, -z, w]`` (the inverse of a unit quaternion)."""
    return torch.cat([-quat[..., :3], quat[..., 3:]], dim=-1)


def quat_normalize(quat: torch.Tensor) -> torch.Tensor:
    """``quat`` scaled to unit norm."""
    return quat / torch.linalg.vector_norm(quat, dim=-1, keepdim=True)


def quat_wxyz_to_xyzw(wxyz: torch.Tensor) -> torch.Tensor:
    """Scalar-first ``[w, x, y, z]`` → scalar-last ``[x, y, z, w]``."""
    _check(wxyz, (4,), "quat")
    return torch.cat([wxyz[..., 1:], wxyz[..., :1]], dim=-1)


def quat_xyzw_to_wxyz(xyzw: torch.Tensor) -> torch.Tensor:
    """Scalar-last ``[x, y, z, w]`` → scalar-first ``[w, x, y, z]``."""
    _check(xyzw, (4,), "quat")
    return torch.cat([xyzw[..., 3:], xyzw[..., :3]], dim=-1)


def rotmat_geodesic_distance(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """The angle (rad, ``(...)``) of the rotation between ``R1`` and ``R2``, from
    ``‖R2 - R1‖_F = 2√2 sin(α/2)`` (accurate for small angles, unlike the trace's ``acos``)."""
    chord = torch.linalg.vector_norm(R2 - R1, dim=(-1, -2)) * _ONE_OVER_2SQRT2
    return 2.0 * torch.asin(chord.clamp_max(1.0))


def special_gramschmidt(M: torch.Tensor) -> torch.Tensor:
    """``(..., 3, N≥2)`` → ``(..., 3, 3)``: the rotation whose first two columns are the
    Gram–Schmidt orthonormalisation of ``M``'s first two columns (the 6D representation)."""
    if M.shape[-2] != 3 or M.shape[-1] < 2:
        raise ValueError(f"M must have shape (..., 3, N>=2), got {tuple(M.shape)}")
    a, b = M[..., 0], M[..., 1]
    x = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True)
    b = b - (x * b).sum(dim=-1, keepdim=True) * x
    y = b / torch.linalg.vector_norm(b, dim=-1, keepdim=True)
    return torch.stack([x, y, torch.linalg.cross(x, y, dim=-1)], dim=-1)


def unitquat_slerp(q0: torch.Tensor, q1: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
    """Spherical interpolation along the shorter arc between ``(A..., 4)`` unit quaternions at
    ``steps`` ``(B...)`` (0 → ``q0``, 1 → ``q1``); ``(B..., A..., 4)``, normalised.

    ``sin ω`` is the norm of ``q1``'s component orthogonal to ``q0`` (accurate for small ω); for
    quaternions closer than ``sqrt(eps)`` the interpolation is linear (indistinguishable there, and
    with finite gradients)."""
    _check(q0, (4,), "q0")
    q1 = torch.broadcast_to(q1, q0.shape)
    cos_w = (q0 * q1).sum(dim=-1)
    q1 = torch.where((cos_w < 0)[..., None], -q1, q1)
    cos_w = cos_w.abs()
    ortho = q1 - cos_w[..., None] * q0
    near = ((ortho**2).sum(dim=-1) < torch.finfo(q0.dtype).eps) & (cos_w > 0)
    ortho = torch.where(near[..., None], torch.ones_like(ortho), ortho)
    sin_w = torch.linalg.vector_norm(ortho, dim=-1)
    omega = torch.atan2(sin_w, cos_w)
    lead = (1,) * steps.dim()
    omega, sin_w, near = (t.reshape(*lead, *t.shape, 1) for t in (omega, sin_w, near))
    s = steps.reshape(*steps.shape, *([1] * (q0.dim())))
    a = torch.where(near, 1.0 - s, torch.sin((1.0 - s) * omega) / sin_w)
    b = torch.where(near, s, torch.sin(s * omega) / sin_w)
    return quat_normalize(a * q0.reshape(*lead, *q0.shape) + b * q1.reshape(*lead, *q1.shape))


def rotmat_slerp(R0: torch.Tensor, R1: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
    """Spherical interpolation between ``(A..., 3, 3)`` rotations at ``steps`` ``(B...)``:
    ``(B..., A..., 3, 3)`` (through unit quaternions, the shorter arc)."""
    return unitquat_to_rotmat(unitquat_slerp(rotmat_to_unitquat(R0), rotmat_to_unitquat(R1), steps))


__all__ = [
    "quat_conjugation",
    "quat_normalize",
    "quat_product",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_wxyz",
    "rotmat_geodesic_distance",
    "rotmat_slerp",
    "rotmat_to_rotvec",
    "rotmat_to_unitquat",
    "rotvec_to_rotmat",
    "rotvec_to_unitquat",
    "special_gramschmidt",
    "unitquat_slerp",
    "unitquat_to_rotmat",
    "unitquat_to_rotvec",
]
