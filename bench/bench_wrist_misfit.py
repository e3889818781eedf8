"""The place wrist's misfit over the grounding cases whose target turns the object (issue 16 item 4).

    .venv/bin/python bench/bench_wrist_misfit.py [--limit N] [--modes plain,regrasp,turn] [--min-turn 10]

Grounds every feasible case of ``tests/data/grounding_cases.json`` (visual check off), keeps the
first step of each whose target turns the moved object by more than ``--min-turn`` degrees about
the vertical (after the symmetry of its shape that turns it least; one per scene, object and
target), and solves its keyframes with the ``optimize`` engine once per mode:

- ``plain``: ``KeyframeOptions(regrasp=False)``, the grasp chosen for the grasp keyframe (with the
  approach turned by half of the carry's turn, ``split_turn``);
- ``regrasp``: a grasp whose place leaves the wrist's range is solved again with the approach turned by
  the whole carry turn, and the better place kept (the target turned one way only);
- ``turn``: the default, the regrasp and, when the place still leaves the wrist's range and the object
  rests the same half turned, the step solved again turned the other way (``SolveConfig.other_turn``).

Prints one JSON line per mode: the distributions (p50 / p90 / max) of ``follow_deg``,
``out_of_range_deg`` and ``position_mm`` (:mod:`favor.keyframes.wrist_misfit`), the keyframe
seconds, and one line per step with every mode's numbers side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from favor.body import get_body_model
from favor.errors import FavorError
from favor.grounding import GroundingOptions, ground_detailed
from favor.grounding.evaluate import load_cases
from favor.keyframes.config import KeyframeOptions, SolveConfig
from favor.keyframes.solve import solve_step, step_problem
from favor.keyframes.wrist_misfit import distribution, measure_step, yaw_turn_deg
from favor.schemas.scene import Scene

ROOT = Path(__file__).resolve().parents[1]


def turned_steps(min_turn: float, limit: int | None) -> list[tuple[str, Scene, object, float]]:
    doc = load_cases(ROOT / "tests" / "data" / "grounding_cases.json")
    scenes: dict[str, Scene] = {}
    seen: set[tuple] = set()
    out = []
    for case in doc["cases"]:
        if "steps" not in case["expect"]:
            continue
        name = case["scene"]
        if name not in scenes:
            scenes[name] = Scene.model_validate(json.loads((ROOT / "examples" / f"{name}.json").read_text()))
        scene = scenes[name]
        opts = GroundingOptions(base_dir=ROOT / "examples", visual="off")
        try:
            step = ground_detailed(scene, case["instruction"], opts).grounding.steps[0]
        except FavorError:  # a case grounding refuses is not a keyframe case
            continue
        obj = scene.object(step.object)
        start = (step.start_pose.position, step.start_pose.rotation)
        target = (step.target_pose.position, step.target_pose.rotation)
        turn = yaw_turn_deg(obj.shape, start, target)
        key = (name, step.object, tuple(round(x, 3) for x in step.target_pose.position))
        if turn <= min_turn or key in seen:
            continue
        seen.add(key)
        out.append((case["id"], scene, step, turn))
        if limit is not None and len(out) >= limit:
            break
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--modes", default="plain,regrasp,turn")
    ap.add_argument("--min-turn", type=float, default=10.0)
    args = ap.parse_args()
    one_way = replace(SolveConfig(), other_turn=False)
    modes = {
        "plain": KeyframeOptions(regrasp=False, solve=one_way),
        "regrasp": KeyframeOptions(solve=one_way),
        "turn": KeyframeOptions(),
    }
    chosen = [m for m in args.modes.split(",") if m]
    model = get_body_model()
    steps = turned_steps(args.min_turn, args.limit)
    results: dict[str, list] = {m: [] for m in chosen}
    seconds: dict[str, list[float]] = {m: [] for m in chosen}
    load0 = os.getloadavg()
    for case_id, scene, step, turn in steps:
        row: dict[str, object] = {"case": case_id, "object": step.object, "turn_deg": round(turn, 1)}
        for m in chosen:
            t0 = time.perf_counter()
            solved = solve_step(model, scene, step, replace(modes[m]))
            least = step_problem(scene, step)[3]  # the target turned least, where the step places by default
            seconds[m].append(time.perf_counter() - t0)
            w = measure_step(model, solved, turn)
            results[m].append(w)
            row[m] = {
                "follow_deg": round(w.follow_deg, 1),
                "out_of_range_deg": round(w.out_of_range_deg, 1),
                "position_mm": round(w.position_mm, 2),
                "regrasps": w.regrasps,
                "twist_fraction": solved.place_solution.terms.get("grasp_twist_fraction"),
                "contact": bool(solved.metrics.contact),
                "other_turn": not np.allclose(solved.T_world_object_target, least, atol=1e-6),
            }
        print(json.dumps(row), flush=True)
    for m in chosen:
        r = results[m]
        print(
            json.dumps(
                {
                    "bench": "wrist_misfit",
                    "mode": m,
                    "steps": len(r),
                    "follow_deg": distribution([w.follow_deg for w in r]),
                    "out_of_range_deg": distribution([w.out_of_range_deg for w in r]),
                    "position_mm": distribution([w.position_mm for w in r]),
                    "regrasped": sum(w.regrasps > 0 for w in r),
                    "keyframe_s": distribution(seconds[m]),
                    "load_before": [round(x, 2) for x in load0],
                    "load_after": [round(x, 2) for x in os.getloadavg()],
                }
            )
        )


if __name__ == "__main__":
    main()
