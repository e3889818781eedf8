"""Basis Point Set (BPS) encoding of point clouds, as GOAL's KNET input.

A fixed set of basis points is sampled uniformly inside a ball (1024 points,
radius 0.15 m by default, seeded so every process gets the same set); a point
cloud is encoded by, for each basis point, the distance to its nearest cloud
point (``dists``) and the offset from the basis point to it (``deltas``,
``nearest − basis``).  Clouds are expressed in the frame the basis is centred
in — usually the object frame shifted to the object's centre; the encoding is
not rotation invariant, exactly as in GOAL.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

DEFAULT_N_POINTS = 1024
DEFAULT_RADIUS = 0.15
DEFAULT_SEED = 13
_CHUNK = 256  # basis points per cdist call: bounds memory at B × 256 × N


@lru_cache(maxsize=8)
def _ball(n_points: int, radius: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    directions = rng.standard_normal((n_points, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    # r = R·u^(1/3) makes the density uniform in volume
    r = radius * rng.random(n_points) ** (1.0 / 3.0)
    out = directions * r[:, None]
    out.flags.writeable = False
    return out


def bps_basis(n_points: int = DEFAULT_N_POINTS, radius: float = DEFAULT_RADIUS, seed: int = DEFAULT_SEED) -> np.ndarray:
    """``(n_points, 3)`` float64 basis points uniform in a ball of ``radius`` metres about the origin.

    Deterministic for a given ``(n_points, radius, seed)``; the array is read-only.
    """
    if n_points <= 0 or radius <= 0:
        raise ValueError(f"n_points and radius must be positive, got {n_points} and {radius}")
    return _ball(int(n_points), float(radius), int(seed))


@dataclass(frozen=True)
class BPSEncoding:
    """A BPS encoding; leading batch shape ``(...)`` follows the input cloud's."""

    dists: np.ndarray | torch.Tensor
    """``(..., K)`` distance from each basis point to its nearest cloud point, metres."""
    deltas: np.ndarray | torch.Tensor
    """``(..., K, 3)`` offset ``nearest − basis``, metres."""
    indices: np.ndarray | torch.Tensor
    """``(..., K)`` index of the nearest cloud point."""

    def __getitem__(self, key: str) -> np.ndarray | torch.Tensor:
        """Dict-style access (``enc["dists"]``), as GOAL's code reads its BPS features."""
        if key not in ("dists", "deltas", "indices"):
            raise KeyError(f"{key!r}; a BPS encoding has 'dists', 'deltas' and 'indices'")
        return getattr(self, key)


def bps_encode(points: np.ndarray | torch.Tensor, basis: np.ndarray | torch.Tensor | None = None) -> BPSEncoding:
    """Encode clouds ``(N, 3)`` or ``(B, N, 3)`` against ``basis`` ``(K, 3)`` (default :func:`bps_basis`).

    torch in → torch out (differentiable w.r.t. the cloud through ``dists`` and ``deltas``; same
    dtype and device); numpy in → numpy float64 out.
    """
    was_numpy = not isinstance(points, torch.Tensor)
    pts = points if isinstance(points, torch.Tensor) else torch.from_numpy(np.array(points, dtype=np.float64))
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise ValueError(f"points must be (N, 3) or (B, N, 3), got shape {tuple(pts.shape)}")
    if pts.shape[-2] == 0:
        raise ValueError("cannot encode an empty point cloud")
    b = bps_basis() if basis is None else basis
    base = (b if isinstance(b, torch.Tensor) else torch.from_numpy(np.array(b, dtype=np.float64))).to(pts)
    batched = pts if pts.ndim == 3 else pts[None]
    # nearest cloud point for each basis point, in chunks of basis points to bound memory
    idx = torch.cat(
        [torch.cdist(base[None, i : i + _CHUNK].expand(len(batched), -1, -1), batched).argmin(-1)
         for i in range(0, len(base), _CHUNK)],
        dim=-1,
    )  # fmt: skip
    nearest = torch.gather(batched, 1, idx[..., None].expand(-1, -1, 3))
    deltas = nearest - base[None]
    dists = torch.sqrt((deltas * deltas).sum(-1).clamp(min=1e-24))
    if pts.ndim == 2:
        dists, deltas, idx = dists[0], deltas[0], idx[0]
    if was_numpy:
        return BPSEncoding(dists.numpy(), deltas.numpy(), idx.numpy())
    return BPSEncoding(dists, deltas, idx)
