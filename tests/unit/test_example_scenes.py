"""The shipped example scenes are physically consistent: no two objects interpenetrate.

A scene that starts with, say, a plate sunk into a rack makes every later check of that
scene (placement, penetration, the motion eval) measure the data, not the product.
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path

import numpy as np
import pytest

from favor.geometry.primitives import world_mesh
from favor.schemas.validate import load_scene

pytestmark = pytest.mark.unit

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.json"))
#: A resting contact reads as a hair of overlap on a sampled surface; anything deeper is a data bug.
TOLERANCE_M = 0.002


def _depth_inside(points: np.ndarray, mesh) -> float:
    """Deepest penetration (m) of ``points`` into the closed ``mesh``; 0 when none is inside."""
    inside = mesh.contains(points)
    if not inside.any():
        return 0.0
    _, dist, _ = mesh.nearest.on_surface(points[inside])
    return float(dist.max())


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_objects_do_not_interpenetrate(path: Path) -> None:
    scene = load_scene(path)
    meshes = {o.id: world_mesh(o, base_dir=path.parent) for o in scene.objects}
    rng = np.random.default_rng(0)
    worst = []
    for a, b in combinations(meshes, 2):
        ma, mb = meshes[a], meshes[b]
        lo = np.maximum(ma.bounds[0], mb.bounds[0])
        hi = np.minimum(ma.bounds[1], mb.bounds[1])
        if np.any(hi - lo <= TOLERANCE_M):
            continue  # boxes do not overlap by more than the tolerance
        pts_a = ma.sample(2000, seed=int(rng.integers(1 << 31)))
        pts_b = mb.sample(2000, seed=int(rng.integers(1 << 31)))
        depth = max(_depth_inside(pts_a, mb), _depth_inside(pts_b, ma))
        if depth > TOLERANCE_M:
            worst.append((a, b, round(depth * 1000, 1)))
    assert not worst, f"{path.name}: interpenetrating objects (id, id, mm): {worst}"
