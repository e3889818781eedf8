"""Benchmark of the in-between engines side by side: ``synth`` and ``inet`` on the same keyframes.

    .venv/bin/python bench/bench_inet.py [--repeat 3] [--steps 1,3,13] [--weights DIR]

The hand-made can case of :mod:`favor.motion.examples`, chained into 1, 3 and 13 steps (the can
moved there and back) -- about 150-200, 600 and 2,400 frames at 30 fps, INET's rate -- with eq. 5
on, single-threaded torch and onnxruntime, metrics off (they are the same code for both engines).
Prints JSON lines: per engine and length, the frames, p50 wall and CPU seconds, milliseconds per
frame, INET's chunks, and the load average (the wall times of a loaded machine are inflated; the
ratio between the engines, run side by side, is the number to read).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch

from favor.body import BodyParams
from favor.inet.runtime import get_runtime
from favor.motion import MotionOptions, synthesize_detailed
from favor.motion.examples import keyframe_document, make_case
from favor.motion.inet_engine import InetHook


def chained(n: int):  # type: ignore[no-untyped-def]
    scene, grounding, doc = make_case()
    params = BodyParams.from_frames(doc.frames.model_dump(), doc.body.betas)
    step = grounding["steps"][0]
    back = {**step, "start_pose": step["target_pose"], "target_pose": step["start_pose"]}
    steps = [step if i % 2 == 0 else back for i in range(n)]
    poses = [params.index(i) for k in range(n) for i in ((0, 1, 2) if k % 2 == 0 else (0, 2, 1))]
    g = {"program": grounding["program"], "steps": steps}
    return scene, g, keyframe_document(poses, g, [("can", "right")] * n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--steps", default="1,3,13")
    ap.add_argument("--weights", type=Path, default=None, help="INET weights folder (default: the shipped ones)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    runtime = get_runtime(args.weights)
    options = MotionOptions(fps=30)
    for n in (int(s) for s in args.steps.split(",")):
        scene, g, doc = chained(n)
        row: dict = {"steps": n}
        for engine in ("synth", "inet"):
            wall, cpu, frames, chunks = [], [], 0, 0
            repeat = args.repeat if n < 10 else 1
            for k in range(repeat + 1):
                hook = InetHook(runtime) if engine == "inet" else None
                t0, c0 = time.perf_counter(), time.process_time()
                syn = synthesize_detailed(scene, g, doc, options, measure=False, inbetween=hook)
                if k:  # the first run warms caches and sessions
                    wall.append(time.perf_counter() - t0)
                    cpu.append(time.process_time() - c0)
                frames, chunks = syn.motion.num_frames, hook.chunks if hook else 0
            w, c = statistics.median(wall), statistics.median(cpu)
            row[engine] = {
                "frames": frames, "p50_s": round(w, 3), "cpu_p50_s": round(c, 3),
                "ms_per_frame": round(1000 * w / frames, 3), "cpu_ms_per_frame": round(1000 * c / frames, 3),
                "chunks": chunks,
            }  # fmt: skip
        row["inet_over_synth_cpu"] = round(row["inet"]["cpu_p50_s"] / row["synth"]["cpu_p50_s"], 3)
        row["loadavg"] = os.getloadavg()[0]
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
