"""Walking routes and the bounds gate (issue 16): one JSON line per case, medians in milliseconds.

Run: ``.venv/bin/python bench/bench_route.py [--repeat 21]``.
Cases: the floor of each example scene (footprints, grown zones) and a route from the avatar's
start to the far side of its support (the walk that used to cross the table; target <= 20 ms per
walk), and the gate (:func:`favor.motion.bounds.enforce_bounds`) on the hand-made motion of
:mod:`favor.motion.examples` beside the synthesis that made it (target: the gate <= 10 % of it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from favor.geometry.primitives import world_aabb
from favor.motion import MotionOptions
from favor.motion.bounds import enforce_bounds
from favor.motion.examples import make_case
from favor.motion.route import Floor, plan_route
from favor.motion.synthesize import synthesize_motion
from favor.schemas.validate import load_scene

ROOT = Path(__file__).resolve().parents[1]


def timed(fn: Callable[[], object], repeat: int) -> dict[str, float]:
    fn()  # warm-up: lazy imports, caches
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        runs.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": round(statistics.median(runs), 3), "min_ms": round(min(runs), 3), "repeat": repeat}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=21)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for path in sorted((ROOT / "examples").glob("*.json")):
        scene = load_scene(path)
        floor = Floor.of(scene)
        start = np.asarray(scene.human.position if scene.human else [0.0, -1.0])
        table = max((o for o in scene.objects if o.static), key=lambda o: float(np.prod(np.ptp(world_aabb(o), 0)[:2])))
        box = world_aabb(table)
        centre = box.mean(axis=0)[:2]
        far = 2 * centre - start  # mirrored through the support's centre: the far side
        far = centre + (far - centre) * (1.0 + 0.3 / max(float(np.linalg.norm(far - centre)), 1e-6))
        via = plan_route(start, far, floor)
        result = timed(lambda s=scene: Floor.of(s), args.repeat)
        print(json.dumps({"case": "floor", "scene": path.stem, "zones": len(floor.route), **result}))
        result = timed(lambda f=floor, a=start, b=far: plan_route(a, b, f), args.repeat)
        print(json.dumps({"case": "route_far_side", "scene": path.stem, "waypoints": len(via), **result}))
    scene, grounding, doc = make_case()
    options = MotionOptions(fps=30)
    t0 = time.perf_counter()
    motion = synthesize_motion(scene, grounding, doc, options)
    synth_ms = (time.perf_counter() - t0) * 1e3
    result = timed(lambda: enforce_bounds(scene, motion), args.repeat)
    share = result["median_ms"] / synth_ms
    print(json.dumps({"case": "gate", "frames": motion.num_frames, "synthesis_ms": round(synth_ms, 1),
                      "share_of_synthesis": round(share, 4), **result}))  # fmt: skip


if __name__ == "__main__":
    main()
