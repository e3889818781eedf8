"""Keyframe optimizer benchmark and evaluation on generated configurations (issue 4).

    .venv/bin/python bench/bench_keyframes.py --count 200 --seeds 10 --out keyframes_eval.json [--cases cases.jsonl]

Prints one JSON report (CR, SIV, penetration, feet, hand-object distance, seconds per keyframe
p50 / p95, iterations, APD over ``--seeds`` seeds on the first ``--diversity-count``
configurations) on stdout.  Single-threaded torch, as on the 2-core target.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from favor.keyframes import KeyframeOptions
from favor.keyframes.evaluate import Configuration, evaluate_keyframes
from favor.keyframes.solve import StepKeyframes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0, help="seed of the generated configurations")
    parser.add_argument("--first", type=int, default=0, help="skip the first configurations (a run split in parts)")
    parser.add_argument("--seeds", type=int, default=10, help="solver seeds per configuration for APD (< 2: no APD)")
    parser.add_argument("--diversity-count", type=int, default=20, help="configurations of the APD run")
    parser.add_argument("--budget", type=float, default=None, help="stop starting new cases after this many seconds")
    parser.add_argument("--hand", default="auto", choices=["right", "left", "auto"])
    parser.add_argument("--out", default=None)
    parser.add_argument("--cases", default=None, help="write one JSON line per solved configuration here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cases = open(args.cases, "w") if args.cases else None  # noqa: SIM115 -- closed below

    def on_step(index: int, config: Configuration, step: StepKeyframes) -> None:
        if cases is None:
            return
        row = {
            "index": index, "label": config.label, "hand": step.hand, "grasp_type": step.grasp_type,
            **step.metrics.as_dict(),
            "grasp_seconds": step.grasp_solution.seconds, "place_seconds": step.place_solution.seconds,
            "grasp_iterations": step.grasp_solution.iterations, "place_iterations": step.place_solution.iterations,
            **{k: v for k, v in step.place_solution.terms.items() if k.startswith("place_")},
        }  # fmt: skip
        cases.write(json.dumps(row) + "\n")
        cases.flush()

    try:
        report = evaluate_keyframes(
            args.count,
            args.seeds,
            seed=args.seed,
            diversity_count=args.diversity_count,
            options=KeyframeOptions(hand=args.hand),
            time_budget_s=args.budget,
            on_step=on_step,
            first=args.first,
        )
    finally:
        if cases is not None:
            cases.close()
    text = json.dumps(report.as_dict(), indent=2)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
