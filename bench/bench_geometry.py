"""Geometry micro-benchmarks: one JSON line per case (median and min of repeated runs, milliseconds).

Run: ``.venv/bin/python bench/bench_geometry.py [--repeat 7] [--threads 1]``.
Cases: analytic SDF of 10k points against 8 primitives (forward + backward), mesh SDF of
10k points against a 5k-face mesh (numpy query and torch forward + backward), solid
voxelization of the bottle asset at 2 mm (uncached), BPS encoding of a 2k-point cloud.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
import trimesh

from favor.geometry.assets import asset_mesh
from favor.geometry.bps import bps_basis, bps_encode
from favor.geometry.sdf import MeshSDF, Primitive, PrimitiveSet
from favor.geometry.transforms import T_from_pose
from favor.geometry.voxels import voxelize


def timed(fn: Callable[[], object], repeat: int) -> dict[str, float]:
    fn()  # warm-up: caches, allocator, lazy imports
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        runs.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": round(statistics.median(runs), 3), "min_ms": round(min(runs), 3), "repeat": repeat}


def report(case: str, result: dict[str, float], **info: object) -> None:
    print(json.dumps({"case": case, **info, **result}))


def eight_primitives() -> PrimitiveSet:
    rng = np.random.default_rng(0)
    prims = []
    for i in range(8):
        q = rng.standard_normal(4)
        T = T_from_pose(rng.uniform(-0.5, 0.5, 3), q / np.linalg.norm(q))
        kind = ("box", "box", "box", "box", "cylinder", "cylinder", "sphere", "sphere")[i]
        dims = {"box": (0.3, 0.2, 0.4), "cylinder": (0.1, 0.3, 0.0), "sphere": (0.15, 0.0, 0.0)}[kind]
        prims.append(Primitive(kind, T, dims, f"p{i}"))
    return PrimitiveSet(prims)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)

    prims = eight_primitives()
    pts = torch.tensor(rng.uniform(-0.8, 0.8, (10_000, 3)), dtype=torch.float32)

    def analytic() -> None:
        p = pts.clone().requires_grad_(True)
        prims(p).sum().backward()

    report("sdf_analytic_fwd_bwd", timed(analytic, args.repeat), points=10_000, primitives=8, dtype="float32")

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    mesh = trimesh.Trimesh(sphere.vertices * [1.0, 0.7, 1.3], sphere.faces)  # an ellipsoid, 5120 faces
    t0 = time.perf_counter()
    field = MeshSDF(mesh)
    build_ms = (time.perf_counter() - t0) * 1e3
    qpts = rng.uniform(-0.2, 0.2, (10_000, 3))
    report("sdf_mesh_query_numpy", timed(lambda: field.query(qpts), args.repeat), points=10_000,
           faces=len(mesh.faces), build_ms=round(build_ms, 3))  # fmt: skip
    tq = torch.tensor(qpts, dtype=torch.float32)

    def mesh_torch() -> None:
        p = tq.clone().requires_grad_(True)
        field(p).sum().backward()

    report("sdf_mesh_fwd_bwd_torch", timed(mesh_torch, args.repeat), points=10_000, faces=len(mesh.faces))

    bottle = asset_mesh("bottle")
    vox = voxelize(bottle, 0.002, use_cache=False)
    report("voxelize_bottle_2mm", timed(lambda: voxelize(bottle, 0.002, use_cache=False), args.repeat),
           faces=len(bottle.faces), voxels=len(vox.centres), volume_cm3=round(vox.volume * 1e6, 2),
           mesh_volume_cm3=round(bottle.volume * 1e6, 2))  # fmt: skip

    basis = torch.tensor(bps_basis(), dtype=torch.float32)
    cloud = torch.tensor(bottle.sample(2000, seed=0) - bottle.centroid, dtype=torch.float32)
    report("bps_encode_2k", timed(lambda: bps_encode(cloud, basis), args.repeat), points=2000, basis=len(basis))
    batch = cloud.expand(16, -1, -1).contiguous()
    report("bps_encode_16x2k", timed(lambda: bps_encode(batch, basis), args.repeat), points=2000, batch=16)


if __name__ == "__main__":
    main()
