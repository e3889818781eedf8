"""Mannequin posing + skinning speed: batch 1 and 64, forward and forward+backward.

    .venv/bin/python bench/bench_body.py [--runs 20] [--threads 1] [--dtype float32]

Prints one JSON line per case with the median wall time of ``--runs`` timed runs
(after two warm-up runs).  Poses are random (fixed seed); the loss for the backward
pass is a random projection of every vertex, with gradients on all pose fields and
``transl``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from favor.body import BodyParams, get_body_model


def random_params(batch: int, dtype: torch.dtype, seed: int = 0) -> BodyParams:
    gen = torch.Generator().manual_seed(seed)
    params = BodyParams.zeros(batch, dtype)
    for name, scale in (("global_orient", 1.0), ("body_pose", 0.4), ("left_hand_pose", 0.3), ("right_hand_pose", 0.3)):
        shape = getattr(params, name).shape
        setattr(params, name, (torch.randn(shape, generator=gen, dtype=torch.float64) * scale).to(dtype))
    return params


def time_case(model, batch: int, backward: bool, dtype: torch.dtype, runs: int) -> list[float]:
    params = random_params(batch, dtype)
    weights = torch.randn(batch, model.num_vertices, 3, dtype=dtype, generator=torch.Generator().manual_seed(1))
    times = []
    for i in range(runs + 2):
        p = params.detach().requires_grad_() if backward else params
        start = time.perf_counter()
        if backward:
            (model(p).vertices * weights).sum().backward()
        else:
            with torch.no_grad():
                model(p)
        elapsed = time.perf_counter() - start
        if i >= 2:
            times.append(elapsed)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    model = get_body_model("mannequin")
    model(random_params(1, dtype))  # build the per-dtype skin once, outside the timings
    for batch in (1, 64):
        for backward in (False, True):
            times = time_case(model, batch, backward, dtype, args.runs)
            record = {
                "bench": "body.mannequin",
                "case": "forward+backward" if backward else "forward",
                "batch": batch,
                "dtype": args.dtype,
                "threads": args.threads,
                "vertices": model.num_vertices,
                "runs": len(times),
                "median_ms": round(1e3 * statistics.median(times), 3),
                "min_ms": round(1e3 * min(times), 3),
            }
            print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
