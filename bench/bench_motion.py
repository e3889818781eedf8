"""Benchmark of the in-between synthesizer: a ~600-frame motion with avoidance, time per part.

    .venv/bin/python bench/bench_motion.py [--fps 30] [--repeat 5]

Uses the hand-made two-step keyframe case of :mod:`favor.motion.examples` (no keyframe
optimizer), single-threaded torch, and prints JSON: p50 seconds per part, the p50 CPU seconds of
the whole call (metrics included; less inflated than wall time on a busy machine), the load
average and the metrics.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch

from favor.body import BodyParams
from favor.motion import MotionOptions, synthesize_detailed
from favor.motion.examples import keyframe_document, make_case


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--fps", type=int, default=52, help="52 fps makes the two-step case about 600 frames")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    scene, grounding, doc = make_case()
    params = BodyParams.from_frames(doc.frames.model_dump(), doc.body.betas)
    step = grounding["steps"][0]
    g2 = {
        "program": grounding["program"],
        "steps": [step, {**step, "start_pose": step["target_pose"], "target_pose": step["start_pose"]}],
    }
    poses = [params.index(i) for i in (0, 1, 2, 0, 2, 1)]
    doc2 = keyframe_document(poses, g2, [("can", "right"), ("can", "right")])
    options = MotionOptions(fps=args.fps)
    runs, cpu = [], []
    for _ in range(args.repeat + 1):
        c0 = time.process_time()
        runs.append(synthesize_detailed(scene, g2, doc2, options))
        cpu.append(time.process_time() - c0)
    runs, cpu = runs[1:], cpu[1:]  # the first warms caches
    parts = runs[0].seconds.keys()
    p50 = {k: round(statistics.median(r.seconds[k] for r in runs), 4) for k in parts}
    p50["synthesis_without_metrics"] = round(
        statistics.median(r.seconds["total"] - r.seconds["metrics"] for r in runs), 4
    )
    out = {
        "frames": runs[0].motion.num_frames,
        "fps": args.fps,
        "p50_seconds": p50,
        "cpu_p50_seconds": round(statistics.median(cpu), 4),
        "loadavg": os.getloadavg()[0],
        "metrics": runs[0].motion.metrics,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
