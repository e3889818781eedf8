"""favor.optim.Adam against torch.optim.Adam: the same iterates, step by step (docs/motion.md "Cold start")."""

from __future__ import annotations

import pytest
import torch

from favor.optim import Adam

pytestmark = pytest.mark.unit


def _loss(ps: list[torch.Tensor]) -> torch.Tensor:
    a, b = ps
    return (a**4).sum() + (b.sin() * a[0, 0]).sum() + (a[1] * b[:3]).sum()


def _run(make, dtype: torch.dtype, steps: int, decay: float) -> tuple[list[torch.Tensor], dict]:
    g = torch.Generator().manual_seed(0)
    ps = [torch.randn(4, 3, generator=g, dtype=dtype).requires_grad_(), torch.randn(5, generator=g, dtype=dtype)]
    ps[1].requires_grad_()
    opt = make([{"params": [ps[0]], "lr": 0.1}, {"params": ps[1], "lr": 0.03}])
    for it in range(steps):
        for group in opt.param_groups:  # the keyframe loop's schedule: lr set between steps
            group["lr"] *= decay
        opt.zero_grad()
        _loss(ps).backward()
        if it == 3:
            ps[1].grad = None  # a tensor without a gradient is skipped (its step does not advance)
        opt.step()
    return [p.detach() for p in ps], opt.state


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_adam_matches_torch_adam_step_by_step(dtype):
    ours, s1 = _run(Adam, dtype, 40, 0.97)
    theirs, s2 = _run(torch.optim.Adam, dtype, 40, 0.97)
    for a, b in zip(ours, theirs, strict=True):
        assert float((a - b).abs().max()) <= 1e-6
        assert torch.equal(a, b)  # in fact bit for bit: the same operations in the same order
    k1, k2 = list(s1), list(s2)
    for p1, p2 in zip(k1, k2, strict=True):
        assert set(s1[p1]) == set(s2[p2]) == {"step", "exp_avg", "exp_avg_sq"}
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert s1[p1][key].dtype == s2[p2][key].dtype
            assert torch.equal(s1[p1][key], s2[p2][key])
    assert float(s1[k1[1]]["step"]) == 39.0


def test_adam_resumes_from_a_saved_state_like_torch():
    """The keyframe solver carries Adam's moments from one run to the next (``optimize._adam``)."""
    x1 = torch.tensor([1.0, -2.0], requires_grad=True)
    x2 = x1.detach().clone().requires_grad_()
    a, b = Adam([x1], lr=0.05), torch.optim.Adam([x2], lr=0.05)
    for opt, x in ((a, x1), (b, x2)):
        for _ in range(5):
            opt.zero_grad()
            (x - 3).square().sum().backward()
            opt.step()
    saved = {k: v.clone() for k, v in a.state[x1].items()}
    a2, b2 = Adam([x1], lr=0.05), torch.optim.Adam([x2], lr=0.05)
    a2.state[x1] = saved
    b2.state[x2] = {k: v.clone() for k, v in b.state[x2].items()}
    for opt, x in ((a2, x1), (b2, x2)):
        for _ in range(5):
            opt.zero_grad()
            (x - 3).square().sum().backward()
            opt.step()
    assert torch.equal(x1, x2)
    assert float(a2.state[x1]["step"]) == 10.0


def test_adam_minimises_and_refuses_bad_settings():
    x = torch.tensor([5.0, -4.0], requires_grad=True)
    opt = Adam([x], lr=0.1)
    for _ in range(300):
        opt.zero_grad()
        (x - 1).square().sum().backward()
        opt.step()
    assert torch.allclose(x.detach(), torch.ones(2), atol=1e-2)
    opt.zero_grad()
    assert x.grad is None
    with pytest.raises(ValueError, match="invalid Adam"):
        Adam([x], lr=-1.0)
    with pytest.raises(ValueError, match="invalid Adam"):
        Adam([x], betas=(1.0, 0.999))
    with pytest.raises(ValueError, match="empty"):
        Adam([])
