"""A minimal Adam for the request path (the keyframe solver, eq. 6's carry correction, obstacle
avoidance): the update rule and defaults of ``torch.optim.Adam`` on CPU tensors (its single-tensor,
non-foreach path; no weight decay, AMSGrad or ``maximize``).

Why not ``torch.optim.Adam``: the cold-start target (issue 16 item 5).  Every ``torch.optim``
optimizer's constructor goes through ``Optimizer.add_param_group``, which torch wraps with
``torch._disable_dynamo``; its first call imports ``torch._dynamo`` (with sympy and
``torch.distributed``), 1.4 s of CPU on the idle dev machine and more under load, whatever
``foreach``/``fused`` say, and torch has no switch that keeps it out.  A request process never
compiles anything, so favor's loops use this class; ``tests/unit/test_optim.py`` checks it
against ``torch.optim.Adam`` step by step.  Training (``favor.knet.train``, ``favor.inet.train``)
and the capture fit keep torch's optimizers: they are not on the request path.

The interface is the part of torch's the loops use: ``param_groups`` (dicts with ``params`` and
``lr``, settable between steps), ``state`` (per tensor: ``step`` a 0-d tensor, ``exp_avg``,
``exp_avg_sq``, torch's names, so a saved state can be put back), ``zero_grad()`` and ``step()``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch


class Adam:
    """Adam (Kingma & Ba 2015) with torch's defaults ``betas=(0.9, 0.999)``, ``eps=1e-8``.

    Per tensor ``p`` with gradient ``g`` at step ``t``: ``m ← β1 m + (1-β1) g``,
    ``v ← β2 v + (1-β2) g²``, ``p ← p - lr/(1-β1^t) · m / (sqrt(v)/sqrt(1-β2^t) + eps)``;
    tensors whose ``grad`` is ``None`` are skipped (their step count does not advance).
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict[str, Any]],
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        if lr < 0.0 or eps < 0.0 or not (0.0 <= betas[0] < 1.0 and 0.0 <= betas[1] < 1.0):
            raise ValueError(f"invalid Adam settings lr={lr}, betas={betas}, eps={eps}")
        items = list(params)
        if not items:
            raise ValueError("Adam got an empty parameter list")
        groups = items if isinstance(items[0], dict) else [{"params": items}]
        self.param_groups: list[dict[str, Any]] = []
        for g in groups:
            if not isinstance(g, dict):
                raise TypeError("Adam takes tensors or parameter-group dicts, not a mixture")
            group = {"lr": lr, "betas": betas, "eps": eps, **g}
            ps = group["params"]
            group["params"] = [ps] if isinstance(ps, torch.Tensor) else list(ps)
            self.param_groups.append(group)
        self.state: dict[torch.Tensor, dict[str, torch.Tensor]] = {}

    def zero_grad(self) -> None:
        """Drop every gradient (``grad = None``, as torch's default ``set_to_none=True``)."""
        for g in self.param_groups:
            for p in g["params"]:
                p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One Adam update of every tensor that has a gradient."""
        for g in self.param_groups:
            lr, (beta1, beta2), eps = g["lr"], g["betas"], g["eps"]
            for p in g["params"]:
                if p.grad is None:
                    continue
                grad = p.grad
                state = self.state.get(p)
                if not state:
                    # torch keeps the count as a 0-d tensor in the default float dtype's width
                    dtype = torch.float64 if torch.get_default_dtype() == torch.float64 else torch.float32
                    state = {
                        "step": torch.tensor(0.0, dtype=dtype),
                        "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                        "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format),
                    }
                    self.state[p] = state
                m, v, t = state["exp_avg"], state["exp_avg_sq"], state["step"]
                t += 1
                m.lerp_(grad, 1 - beta1)
                v.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                n = float(t.item())
                step_size = lr / (1 - beta1**n)
                denom = (v.sqrt() / (1 - beta2**n) ** 0.5).add_(eps)
                p.addcdiv_(m, denom, value=-step_size)


__all__ = ["Adam"]
