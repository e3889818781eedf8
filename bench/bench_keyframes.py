"""Keyframe engines side by side (issue 12), and the keyframe evaluation runner (issue 4).

    .venv/bin/python bench/bench_keyframes.py [--count 20] [--engines optimize,knet] [--rearrange 3]
    .venv/bin/python bench/bench_keyframes.py --eval [--engine knet] --count 200 --seeds 10 --out keyframes_eval.json

Default (the benchmark): every generated configuration is solved by each engine in turn, so both
see the same machine load, single-threaded torch and onnxruntime.  Prints one JSON line per engine:
seconds per keyframe p50 / p95 (grasp and place; a knet keyframe is decode + scoring + refine, a
fallback's includes the failed try and the optimizer's solve), their ratio to the first engine's p50
(the baseline, ``optimize``), the CPU seconds of a whole step p50 (on a loaded machine the wall time
waits for a core, this does not), the knet engine's decode, scoring, refine, place and gate seconds
p50, its fallback rate and the fallbacks' seconds; then, with ``--rearrange N``, the kitchen example's whole
rearrangement (grounding, keyframes, in-between) p50 warm per engine, interleaved run by run.

``--eval``: the evaluation report of one engine (CR, SIV, penetration, feet, hand-object distance,
seconds per keyframe, iterations, fallback rate, APD over ``--seeds`` seeds on the first
``--diversity-count`` configurations) on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from favor.body import get_body_model
from favor.errors import FavorError
from favor.keyframes import KeyframeOptions
from favor.keyframes.evaluate import Configuration, evaluate_keyframes, generate_configurations
from favor.keyframes.solve import StepKeyframes, grasp_keyframes

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "examples" / "kitchen_counter.json"
INSTRUCTION = "please put the wine bottle on top of the rack"
PARTS = ("knet_decode_s", "knet_score_s", "knet_refine_s", "knet_place_s", "knet_gate_s")


def _p(xs: list[float], q: float) -> float:
    """The median for ``q = 0.5``, else the nearest-rank quantile (``nan`` of nothing)."""
    if not xs:
        return float("nan")
    if q == 0.5:
        return float(statistics.median(xs))
    return float(sorted(xs)[min(len(xs) - 1, round(q * (len(xs) - 1)))])


def _single_thread() -> None:
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def compare(args: argparse.Namespace) -> None:
    engines = args.engines.split(",")
    model = get_body_model()
    configs = generate_configurations(args.count, args.seed)
    steps: dict[str, list[StepKeyframes]] = {e: [] for e in engines}
    cpu: dict[str, list[float]] = {e: [] for e in engines}
    for e in engines:  # warm: models, caches, the ONNX session
        grasp_keyframes(configs[0].scene, configs[0].grounding, KeyframeOptions(engine=e, hand=args.hand), model)
    for config in configs:
        for e in engines:
            try:
                options = KeyframeOptions(engine=e, hand=args.hand)
                c0 = time.process_time()
                steps[e].extend(grasp_keyframes(config.scene, config.grounding, options, model))
                cpu[e].append(time.process_time() - c0)
            except FavorError as err:
                if err.type != "unreachable":
                    raise
    base = None
    for e in engines:
        per_key = [x.seconds for s in steps[e] for x in (s.grasp_solution, s.place_solution)]
        p50 = _p(per_key, 0.5)
        base = p50 if base is None else base
        fallbacks = [s for s in steps[e] if s.fallback]
        line = {
            "bench": "keyframes",
            "engine": e,
            "steps": len(steps[e]),
            "keyframe_p50_s": round(p50, 4),
            "keyframe_p95_s": round(_p(per_key, 0.95), 4),
            "ratio_to_" + engines[0]: round(p50 / base, 3) if base else None,
            # CPU seconds of a whole step (both keyframes, the gates, a fallback): a loaded machine's wall
            # time waits for a core, this does not
            "step_cpu_p50_s": round(_p(cpu[e], 0.5), 4),
            "contact_ratio": round(statistics.mean(s.metrics.contact for s in steps[e]), 3) if steps[e] else None,
            "fallback_rate": round(len(fallbacks) / len(steps[e]), 3) if steps[e] else None,
            "parts_p50_s": {
                k: round(_p([s.extra[k] for s in steps[e] if k in s.extra], 0.5), 4)
                for k in PARTS
                if any(k in s.extra for s in steps[e])
            },
            "fallback_p50_s": round(_p([s.extra["fallback_s"] for s in fallbacks], 0.5), 4) if fallbacks else None,
            "torch_threads": torch.get_num_threads(),
            "loadavg": os.getloadavg()[0],
        }
        print(json.dumps(line), flush=True)
    if args.rearrange:
        rearrange(engines, args.rearrange)


def rearrange(engines: list[str], repeat: int) -> None:
    from favor.pipeline import StageInput, get_stage, stage_names
    from favor.schemas.api import Options
    from favor.schemas.validate import load_scene

    scene = load_scene(SCENE)

    def once(engine: str) -> dict[str, float]:
        previous: dict[str, dict] = {}
        out: dict[str, float] = {}
        options = Options(keyframe_engine=engine)  # type: ignore[arg-type]
        c0 = time.process_time()
        for name in stage_names():
            t0 = time.perf_counter()
            previous[name] = get_stage(name)(StageInput(scene, INSTRUCTION, options, None, previous=dict(previous)))
            out[name] = time.perf_counter() - t0
        out["total"] = sum(out.values())
        out["cpu"] = time.process_time() - c0
        keyframes = previous["keyframe"]["motion"].get("generator") or {}
        out["fallbacks"] = float(sum(k["fallback"] for k in keyframes.get("keyframes", [])))
        return out

    for e in engines:
        once(e)  # warm
    runs: dict[str, list[dict[str, float]]] = {e: [] for e in engines}
    for _ in range(repeat):
        for e in engines:
            runs[e].append(once(e))
    for e in engines:
        line = {
            "bench": "rearrange",
            "engine": e,
            "scene": SCENE.name,
            "p50_s": round(statistics.median(r["total"] for r in runs[e]), 3),
            "p50_per_stage_s": {k: round(statistics.median(r[k] for r in runs[e]), 3) for k in stage_names()},
            "cpu_p50_s": round(statistics.median(r["cpu"] for r in runs[e]), 3),
            "fallback_keyframes": [int(r["fallbacks"]) for r in runs[e]],
            "n": repeat,
            "loadavg": os.getloadavg()[0],
        }
        print(json.dumps(line), flush=True)


def run_eval(args: argparse.Namespace) -> None:
    cases = open(args.cases, "w") if args.cases else None  # noqa: SIM115 -- closed below

    def on_step(index: int, config: Configuration, step: StepKeyframes) -> None:
        if cases is None:
            return
        row = {
            "index": index, "label": config.label, "hand": step.hand, "grasp_type": step.grasp_type,
            "engine": step.engine, "fallback": step.fallback, "gate_failures": list(step.gate_failures),
            **step.metrics.as_dict(),
            "grasp_seconds": step.grasp_solution.seconds, "place_seconds": step.place_solution.seconds,
            "grasp_iterations": step.grasp_solution.iterations, "place_iterations": step.place_solution.iterations,
            **{k: v for k, v in step.place_solution.terms.items() if k.startswith("place_")}, **step.extra,
        }  # fmt: skip
        cases.write(json.dumps(row) + "\n")
        cases.flush()

    options = KeyframeOptions(hand=args.hand)
    options = replace(options, engine=args.engine) if args.engine else options
    try:
        report = evaluate_keyframes(
            args.count,
            args.seeds,
            seed=args.seed,
            diversity_count=args.diversity_count,
            options=options,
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eval", action="store_true", help="the evaluation report of one engine instead")
    parser.add_argument("--count", type=int, default=None, help="configurations (default 20; --eval: 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the generated configurations")
    parser.add_argument("--engines", default="optimize,knet", help="engines side by side, the baseline first")
    parser.add_argument("--rearrange", type=int, default=3, help="kitchen rearrangements per engine (0: none)")
    parser.add_argument("--engine", default=None, choices=["optimize", "knet"], help="--eval: the engine")
    parser.add_argument("--first", type=int, default=0, help="--eval: skip the first configurations")
    parser.add_argument("--seeds", type=int, default=10, help="--eval: solver seeds per configuration for APD")
    parser.add_argument("--diversity-count", type=int, default=20, help="--eval: configurations of the APD run")
    parser.add_argument("--budget", type=float, default=None, help="--eval: stop starting cases after this many s")
    parser.add_argument("--hand", default="auto", choices=["right", "left", "auto"])
    parser.add_argument("--out", default=None)
    parser.add_argument("--cases", default=None, help="--eval: one JSON line per solved configuration here")
    args = parser.parse_args()
    _single_thread()
    if args.eval:
        args.count = 200 if args.count is None else args.count
        run_eval(args)
    else:
        args.count = 20 if args.count is None else args.count
        compare(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
