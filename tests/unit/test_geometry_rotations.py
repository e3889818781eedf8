"""favor.geometry.rotations against roma (a test dependency): values and gradients, float32 and float64.

The request path uses our module instead of roma only to keep ``torch._dynamo`` out of a cold process
(docs/motion.md "Cold start"); results must not change, so every conversion is checked for equality
with roma's (same formulas, same order of operations: the keyframe solve is sensitive to the last bit).
"""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import roma
import torch

from favor.geometry import rotations as rot

pytestmark = pytest.mark.unit

DTYPES = [torch.float32, torch.float64]


def _rotvecs(dtype: torch.dtype, n: int = 300) -> torch.Tensor:
    g = torch.Generator().manual_seed(7)
    v = torch.randn(n, 3, generator=g, dtype=dtype) * 1.5
    v[:5] *= 1e-8  # below the Rodrigues switch (first-order branch)
    v[5:10] *= 1e-3 / v[5:10].norm(dim=-1, keepdim=True)  # inside the sinc Taylor branch
    v[10:15] *= (math.pi - 1e-4) / v[10:15].norm(dim=-1, keepdim=True)  # near the half turn
    v[15] = 0.0
    return v


def _grad(f, x: torch.Tensor, weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    x = x.detach().clone().requires_grad_(True)
    y = f(x)
    (y * weight).sum().backward()
    assert x.grad is not None
    return y.detach(), x.grad


def _same(f_ours, f_roma, x: torch.Tensor, out_shape: tuple[int, ...]) -> None:
    w = torch.randn(out_shape, generator=torch.Generator().manual_seed(3), dtype=x.dtype)
    y1, g1 = _grad(f_ours, x, w)
    y2, g2 = _grad(f_roma, x, w)
    assert y1.shape == y2.shape
    assert torch.equal(y1, y2), float((y1 - y2).abs().max())
    assert torch.equal(g1, g2), float((g1 - g2).abs().max())
    assert torch.isfinite(g1).all()


@pytest.mark.parametrize("dtype", DTYPES)
def test_rotvec_rotmat_quaternion_conversions_equal_roma_values_and_gradients(dtype):
    v = _rotvecs(dtype)
    R = roma.rotvec_to_rotmat(v)
    q = roma.rotvec_to_unitquat(v)
    n = len(v)
    _same(rot.rotvec_to_rotmat, roma.rotvec_to_rotmat, v, (n, 3, 3))
    _same(rot.rotvec_to_unitquat, roma.rotvec_to_unitquat, v, (n, 4))
    _same(rot.rotmat_to_rotvec, roma.rotmat_to_rotvec, R, (n, 3))
    _same(rot.rotmat_to_unitquat, roma.rotmat_to_unitquat, R, (n, 4))
    _same(rot.unitquat_to_rotmat, roma.unitquat_to_rotmat, q, (n, 3, 3))
    _same(rot.unitquat_to_rotvec, roma.unitquat_to_rotvec, q, (n, 3))
    _same(rot.unitquat_to_rotvec, roma.unitquat_to_rotvec, -q, (n, 3))  # w < 0: the shorter arc
    _same(rot.quat_normalize, roma.quat_normalize, 2.5 * q, (n, 4))
    _same(rot.quat_conjugation, roma.quat_conjugation, q, (n, 4))
    _same(lambda p: rot.quat_product(p, q.flip(0)), lambda p: roma.quat_product(p, q.flip(0)), q, (n, 4))
    _same(rot.quat_wxyz_to_xyzw, roma.quat_wxyz_to_xyzw, q, (n, 4))
    _same(rot.quat_xyzw_to_wxyz, roma.quat_xyzw_to_wxyz, q, (n, 4))
    other = R.flip(0)
    _same(
        lambda M: rot.rotmat_geodesic_distance(M, other),
        lambda M: roma.rotmat_geodesic_distance(M, other),
        R,
        (n,),
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_batch_shapes_gramschmidt_and_slerp_equal_roma(dtype):
    v = _rotvecs(dtype, 24).reshape(2, 4, 3, 3)  # any leading batch shape
    _same(rot.rotvec_to_rotmat, roma.rotvec_to_rotmat, v, (2, 4, 3, 3, 3))
    M = torch.randn(5, 3, 2, generator=torch.Generator().manual_seed(1), dtype=dtype)
    _same(rot.special_gramschmidt, roma.special_gramschmidt, M, (5, 3, 3))
    R = roma.rotvec_to_rotmat(_rotvecs(dtype, 20))
    s = torch.linspace(0.0, 1.0, 6, dtype=dtype)
    target = R[10:]
    _same(lambda A: rot.rotmat_slerp(A, target, s), lambda A: roma.rotmat_slerp(A, target, s), R[:10], (6, 10, 3, 3))
    _same(lambda A: rot.rotmat_slerp(A, R[3], s), lambda A: roma.rotmat_slerp(A, R[3], s), R[0], (6, 3, 3))
    _same(lambda A: rot.rotmat_slerp(A, A, s), lambda A: roma.rotmat_slerp(A, A, s), R[:4], (6, 4, 3, 3))  # ω = 0


def test_conversions_are_rotations_and_round_trip():
    v = _rotvecs(torch.float64)
    R = rot.rotvec_to_rotmat(v)
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    assert torch.allclose(R @ R.transpose(-1, -2), eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(len(v), dtype=torch.float64), atol=1e-12)
    below = v.norm(dim=-1) < math.pi - 1e-3  # angles < π come back as they were
    assert below.sum() > 100
    assert torch.allclose(rot.rotmat_to_rotvec(R)[below], v[below], atol=1e-9)
    q = rot.rotvec_to_unitquat(v)
    assert torch.allclose(rot.unitquat_to_rotmat(q), R, atol=1e-12)
    # a quarter turn about z takes x to y
    quarter = rot.rotvec_to_rotmat(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    assert torch.allclose(
        quarter @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64),
        torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
        atol=1e-15,
    )
    a = rot.rotmat_geodesic_distance(eye[0], quarter)
    assert abs(float(a) - math.pi / 2) < 1e-12


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        rot.rotvec_to_rotmat(torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        rot.rotmat_to_unitquat(torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        rot.unitquat_to_rotvec(torch.zeros(3))


def test_the_request_path_does_not_import_torch_dynamo():
    """The reason this module exists: the keyframe and motion stages, with their optimizer loops,
    must leave ``torch._dynamo`` (and roma, which imports it) out of a cold process."""
    code = (
        "import sys, torch\n"
        "import favor.grounding.stage, favor.keyframes.stage, favor.motion.stage\n"
        "from favor.optim import Adam\n"
        "x = torch.zeros(3, requires_grad=True); opt = Adam([x], lr=0.1)\n"
        "(x - 1).square().sum().backward(); opt.step()\n"
        "print(sorted(m for m in ('torch._dynamo', 'roma', 'sympy') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
