"""``favor rearrange`` end to end on the reference 6-object scene, time per stage (issue 5's ≤ 5 s target).

    .venv/bin/python bench/bench_rearrange.py [--repeat 5] [--threads 1,2] [--cold]

Runs grounding -> keyframe -> inbetween in-process on examples/kitchen_counter.json with
"please put the wine bottle on top of the rack", warm (one dropped call first), for each torch
thread count in ``--threads`` interleaved run by run so both see the same machine load.  Prints
one JSON line per thread count: p50 / p95 of the whole and p50 per stage, the p50 CPU seconds of the process
(close to the wall time on an idle machine, and much less inflated on a busy one), with the load
average.
``--cold`` also times one ``favor rearrange`` process (imports, model loading and all).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from favor.pipeline import StageInput, get_stage, stage_names
from favor.schemas.api import Options
from favor.schemas.validate import load_scene

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "examples" / "kitchen_counter.json"
INSTRUCTION = "please put the wine bottle on top of the rack"


def run_once(scene, threads: int) -> dict[str, float]:
    torch.set_num_threads(threads)
    previous: dict[str, dict] = {}
    seconds: dict[str, float] = {}
    cpu0 = time.process_time()
    for name in stage_names():
        t0, c0 = time.perf_counter(), time.process_time()
        previous[name] = get_stage(name)(StageInput(scene, INSTRUCTION, Options(), None, previous=dict(previous)))
        seconds[name] = time.perf_counter() - t0
        seconds[f"cpu_{name}"] = time.process_time() - c0
    seconds["total"] = sum(seconds[name] for name in stage_names())
    seconds["cpu"] = time.process_time() - cpu0
    return seconds


def p95(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(0.95 * (len(xs) - 1)))]


def cold_cli() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run(
            [str(Path(sys.executable).parent / "favor"), "rearrange", str(SCENE), INSTRUCTION, "-o", f"{tmp}/m.json"],
            check=True,
            capture_output=True,
        )
        return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", default="1,2", help="torch intra-op thread counts to compare")
    ap.add_argument("--cold", action="store_true", help="also time one cold `favor rearrange` process")
    args = ap.parse_args()
    counts = [int(t) for t in args.threads.split(",")]
    scene = load_scene(SCENE)
    for t in counts:
        run_once(scene, t)  # warm: GL context, MuJoCo, embeddings, body model caches
    runs: dict[int, list[dict[str, float]]] = {t: [] for t in counts}
    for _ in range(args.repeat):
        for t in counts:
            runs[t].append(run_once(scene, t))
    for t in counts:
        totals = [r["total"] for r in runs[t]]
        line = {
            "bench": "rearrange",
            "scene": SCENE.name,
            "torch_threads": t,
            "p50_s": round(statistics.median(totals), 3),
            "p95_s": round(p95(totals), 3),
            "p50_per_stage_s": {k: round(statistics.median(r[k] for r in runs[t]), 3) for k in stage_names()},
            # CPU seconds of this process: on a loaded machine the wall time waits for a core, this does not
            "cpu_p50_s": round(statistics.median(r["cpu"] for r in runs[t]), 3),
            "cpu_p50_per_stage_s": {
                k: round(statistics.median(r[f"cpu_{k}"] for r in runs[t]), 3) for k in stage_names()
            },
            "n": len(totals),
            "target_s": 5.0,
            "loadavg": os.getloadavg()[0],
        }
        print(json.dumps(line), flush=True)
    if args.cold:
        print(json.dumps({"bench": "rearrange", "case": "cold favor rearrange process", "s": round(cold_cli(), 3)}))


if __name__ == "__main__":
    main()
