"""Motion quality over the grounding case set (``favor eval motion``).

Every case of the grounding case file (:mod:`favor.grounding.evaluate`'s format) whose
expectation is a motion (``expect.steps``; cases that expect a grounding problem are skipped) is
run through :func:`favor.motion.stage.rearrange` and its motion checked against the quality list
of Motion I (thresholds in :class:`MotionThresholds`):

- ``hand_object``: hand-object distance at every grasp and release frame <= 5 mm;
- ``static_penetration``: body penetration into static objects <= 1 cm in every frame;
- ``foot_skating``: mean horizontal sole speed while planted <= 1 cm/s;
- ``feet_on_floor``: the lowest sole point within +-2 cm of the floor in every frame;
- ``object_penetration``: a moved object never deeper than 5 mm in the table or another object
  (a resting contact reads a few millimetres on the sampled surface; a real collision far more);
- ``vertex_speed``: no (probed) vertex faster than 3 m/s;
- ``relation``: every step's relation holds on the final frame
  (:func:`favor.grounding.physics.verify_step` on the world at the last frame) and every moved
  object ends within 1 mm of its grounding target.

The numbers come from the motion's own ``metrics`` (:mod:`favor.motion.measure`) except the
per-frame floor test and the relation, measured here.  A case whose pipeline raises a
:class:`FavorError` counts as failed with the problem as its ``error``; the per-check rates are
over the cases that produced a motion.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.errors import FavorError
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

Pipeline = Callable[[Scene, str, Options], Motion]
CHECKS = (
    "hand_object", "static_penetration", "foot_skating", "feet_on_floor", "object_penetration", "vertex_speed",
    "relation",
)  # fmt: skip


@dataclass(frozen=True)
class MotionThresholds:
    """Pass limits of the checks (units in the names)."""

    hand_object_mm: float = 5.0
    static_penetration_mm: float = 10.0
    foot_skating_cm_per_s: float = 1.0
    floor_mm: float = 20.0
    object_penetration_mm: float = 5.0
    vertex_speed_m_s: float = 3.0
    target_mm: float = 1.0


def _progress(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def _final_world_problems(scene: Scene, motion: Motion, base_dir: Path | None, limit_mm: float) -> list[str]:
    """Violations of the steps' relations on the last frame, and moved objects off their targets."""
    from favor.grounding.physics import verify_step
    from favor.grounding.solids import World

    if motion.grounding is None:
        return ["the motion has no grounding to check the relation against"]
    world = World(scene, base_dir)
    for oid, tr in motion.objects.items():
        world.move(oid, tr.position[-1], tr.rotation[-1])
    problems: list[str] = []
    steps = motion.grounding.steps
    last_target = {s.object: s.target_pose for s in steps}
    for oid, pose in last_target.items():
        if oid not in motion.objects:
            problems.append(f"'{oid}' is moved by the grounding but has no track")
            continue
        err = 1000.0 * float(np.linalg.norm(np.subtract(motion.objects[oid].position[-1], pose.position)))
        if err > limit_mm:
            problems.append(f"'{oid}' ends {err:.1f} mm from its target")
    moved_later: set[str] = set()
    for k in range(len(steps) - 1, -1, -1):  # a later step may move the object or its reference again
        s = steps[k]
        if s.object not in moved_later and (s.reference is None or s.reference not in moved_later):
            problems += [f"step {k + 1}: {v}" for v in verify_step(world, s.object, s.relation, s.reference, s.region)]
        moved_later.add(s.object)
    return problems


def _floor_offsets_mm(motion: Motion) -> tuple[float, float]:
    """(lowest, highest) per-frame height of the lowest sole point, mm."""
    from favor.body import BodyParams, get_body_model
    from favor.motion.kinematics import PoseKinematics

    model = get_body_model(motion.body.model, betas=motion.body.betas)
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    kin = PoseKinematics(model, params.betas[0])
    with torch.no_grad():
        soles = kin.skin(kin.pose(params), model.regions.soles).double().numpy()
    lowest = 1000.0 * soles[..., 2].min(axis=1)
    return float(lowest.min()), float(lowest.max())


def check_motion(
    scene: Scene, motion: Motion, thresholds: MotionThresholds | None = None, base_dir: Path | None = None
) -> dict[str, dict[str, Any]]:
    """``{check: {"passed", "value", "limit", "reason"}}`` for one motion (see the module docstring)."""
    th = thresholds or MotionThresholds()
    m = motion.metrics
    if not m:
        from favor.body import get_body_model
        from favor.motion.measure import metrics_of

        m = metrics_of(get_body_model(motion.body.model, betas=motion.body.betas), scene, motion)
    out: dict[str, dict[str, Any]] = {}

    def at_most(name: str, value: float | None, limit: float, what: str, unit: str) -> None:
        ok = value is not None and value <= limit
        reason = None if ok else f"{what} {value if value is None else round(value, 3)} {unit} > {limit} {unit}"
        out[name] = {"passed": ok, "value": value, "limit": limit, "reason": reason}

    hand = max(
        float(m.get("hand_object_distance_grasp_mm") or 0.0), float(m.get("hand_object_distance_release_mm") or 0.0)
    )
    at_most("hand_object", hand, th.hand_object_mm, "hand-object distance at grasp/release", "mm")
    at_most("static_penetration", m.get("max_penetration_mm"), th.static_penetration_mm, "penetration", "mm")
    at_most("foot_skating", m.get("foot_skating_cm_per_s"), th.foot_skating_cm_per_s, "foot skating", "cm/s")
    lo, hi = _floor_offsets_mm(motion)
    worst = max(abs(lo), abs(hi))
    at_most("feet_on_floor", worst, th.floor_mm, f"lowest sole point spans [{lo:.1f}, {hi:.1f}] mm:", "mm")
    at_most("object_penetration", m.get("object_penetration_mm"), th.object_penetration_mm, "object penetration", "mm")
    at_most("vertex_speed", m.get("max_vertex_speed_m_s"), th.vertex_speed_m_s, "vertex speed", "m/s")
    problems = _final_world_problems(scene, motion, base_dir, th.target_mm)
    out["relation"] = {
        "passed": not problems, "value": len(problems), "limit": 0, "reason": "; ".join(problems) or None
    }  # fmt: skip
    return out


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p95": None, "max": None}
    a = np.asarray(values)
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _rearrange() -> Pipeline:
    from favor.motion.stage import rearrange  # the whole in-process pipeline, imported on use

    return rearrange


def run_motion_eval(
    cases_path: Path = Path("tests/data/grounding_cases.json"),
    *,
    limit: int | None = None,
    scenes_dir: Path = Path("examples"),
    options: Options | None = None,
    thresholds: MotionThresholds | None = None,
    pipeline: Pipeline | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Rearrange every feasible case (the first ``limit``) and check its motion; the report.

    Args:
        cases_path: a ``favor.grounding-cases/v1`` file.
        limit: run at most this many feasible cases (in file order).
        scenes_dir: folder of ``<scene>.json`` files the cases name.
        options: request options of every case (fps 30, hand auto, seed 0 by default).
        thresholds: pass limits; :class:`MotionThresholds` by default.
        pipeline: ``(scene, instruction, options) -> Motion``; :func:`favor.motion.stage.rearrange`
            by default (tests pass a cheaper one).
        progress: one line per case on stderr.

    Returns:
        ``{"cases", "thresholds", "total", "skipped", "errors", "passed", "pass_rate", "checks":
        {check: {"passed", "total", "rate"}}, "seconds": {p50, p95, max} (cases with a motion),
        "failures": [{"id", "instruction", "error", "reasons"}], "results": [...]}``.
    """
    from favor.grounding.evaluate import load_cases

    run = pipeline or _rearrange()
    th = thresholds or MotionThresholds()
    opts = options or Options()
    doc = load_cases(Path(cases_path))
    feasible = [c for c in doc["cases"] if "steps" in c["expect"]]
    skipped = len(doc["cases"]) - len(feasible)
    if limit is not None:
        feasible = feasible[: max(0, limit)]
    scenes: dict[str, Scene] = {}
    results: list[dict[str, Any]] = []
    for k, case in enumerate(feasible):
        name = case["scene"]
        if name not in scenes:
            scenes[name] = Scene.model_validate(json.loads((Path(scenes_dir) / f"{name}.json").read_text()))
        scene = scenes[name]
        t0 = time.perf_counter()
        error: str | None = None
        checks: dict[str, dict[str, Any]] = {}
        frames: int | None = None
        try:
            motion = run(scene, case["instruction"], opts)
            seconds = time.perf_counter() - t0
            checks = check_motion(scene, motion, th, Path(scenes_dir))
            frames = motion.num_frames
        except FavorError as e:
            seconds = time.perf_counter() - t0
            error = f"{e.type}: {e.detail}"
        ok = error is None and all(c["passed"] for c in checks.values())
        results.append(
            {"id": case.get("id"), "scene": name, "instruction": case["instruction"], "passed": ok,
             "error": error, "seconds": seconds, "num_frames": frames, "checks": checks}
        )  # fmt: skip
        if progress:
            failed = [c for c, r in checks.items() if not r["passed"]]
            status = "ok" if ok else f"ERROR {error}" if error else "FAIL " + ",".join(failed)
            _progress(f"[{k + 1}/{len(feasible)}] {case.get('id')} {seconds:.1f} s {status}")
    total = len(results)
    passed = sum(r["passed"] for r in results)
    measured = [r for r in results if r["error"] is None]
    per_check = {}
    for c in CHECKS:
        n = sum(r["checks"][c]["passed"] for r in measured)
        per_check[c] = {"passed": n, "total": len(measured), "rate": n / len(measured) if measured else 0.0}
    return {
        "cases": str(cases_path),
        "thresholds": asdict(th),
        "total": total,
        "skipped": skipped,
        "errors": total - len(measured),
        "passed": passed,
        "pass_rate": passed / total if total else 0.0,
        "checks": per_check,
        "seconds": _percentiles([r["seconds"] for r in measured]),
        "failures": [
            {
                "id": r["id"],
                "instruction": r["instruction"],
                "error": r["error"],
                "reasons": {c: v["reason"] for c, v in r["checks"].items() if not v["passed"]},
            }
            for r in results
            if not r["passed"]
        ],
        "results": results,
    }
