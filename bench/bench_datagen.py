"""Benchmark of the synthetic generator: sequences per minute with ``--jobs`` workers, seconds per stage.

    .venv/bin/python bench/bench_datagen.py [--count 12] [--jobs 2] [--seed 0] [--out DIR]

Runs :func:`favor.datagen.runner.generate` into a fresh folder (a temporary one unless ``--out``)
and prints JSON lines: one per run with the throughput (successes per wall minute, model loading
in the workers included), the success rate, the failures by problem type and the mean seconds
per stage per sample (summed over the workers' samples, so per-stage CPU-ish time, not wall), plus
the load average so a busy machine shows.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from favor.datagen.runner import generate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--count", type=int, default=8, help="samples (0..count-1 of the seed)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a temporary one)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory(prefix="bench-datagen-") as tmp:
        out = args.out or Path(tmp)
        load0 = os.getloadavg()[0]
        summary = generate(out, args.count, args.seed, args.jobs, progress=False)
        attempted = summary.generated + summary.failed
        per_stage = {k: round(v / max(attempted, 1), 3) for k, v in summary.stage_seconds.items()}
        print(
            json.dumps(
                {
                    "bench": "datagen",
                    "count": args.count,
                    "jobs": args.jobs,
                    "seed": args.seed,
                    "generated": summary.generated,
                    "failed": summary.failed,
                    "success_rate": round(summary.generated / max(attempted, 1), 3),
                    "wall_s": summary.wall_s,
                    "sequences_per_minute": round(summary.sequences_per_minute, 3),
                    "attempts_per_minute": round(60.0 * attempted / summary.wall_s, 3) if summary.wall_s else 0.0,
                    "mean_stage_seconds_per_sample": per_stage,
                    "problems": summary.problems,
                    "relations": summary.relations,
                    "loadavg_start": round(load0, 2),
                    "loadavg_end": round(os.getloadavg()[0], 2),
                    "cpus": os.cpu_count(),
                }
            )
        )


if __name__ == "__main__":
    main()
