"""Motion quality over the grounding case set (``favor eval motion``).

Every case of the grounding case file (:mod:`favor.grounding.evaluate`'s format) whose
expectation is a motion (``expect.steps``; cases that expect a grounding problem are skipped) is
run through :func:`favor.motion.stage.rearrange` and its motion checked with
:func:`favor.motion.bounds.check_motion` against :class:`~favor.motion.bounds.MotionBounds` — the
same checks and bounds the ``inbetween`` stage gates every returned motion with.  The pipeline runs
here with that gate off: the stage's plans are tried in order as the product tries them, and the first
passing plan's motion — or, when none passes, the last plan's — is measured, so a case that breaks a bound
is reported with its values rather than as a ``motion-infeasible`` error.  A case whose pipeline raises a
:class:`FavorError` counts as failed with the problem as its ``error``; the per-check rates are over the
cases that produced a motion.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from favor.errors import FavorError
from favor.motion.bounds import CHECKS, MotionBounds, check_motion
from favor.motion.engines import engine_for
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

Pipeline = Callable[[Scene, str, Options], Motion]


def _progress(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p95": None, "max": None}
    a = np.asarray(values)
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _engines(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Which engine made the motions, and the learned engine's fallback rate.

    Ungated (the eval's pipeline) an ``inet`` motion is INET's own; it *would* fall back in the
    product when it breaks a bound, so its fallback rate is the share of its motions that fail.
    """
    made = [r for r in results if r["error"] is None and r.get("inbetween")]
    by: dict[str, int] = {}
    for r in made:
        by[r["inbetween"]["engine"]] = by.get(r["inbetween"]["engine"], 0) + 1
    inet = [r for r in made if r["inbetween"]["engine"] == "inet"]
    fallback = sum(not r["passed"] for r in inet) + sum(
        bool(r["inbetween"].get("fallback")) for r in made if r not in inet
    )
    chunks = [r["inbetween"].get("chunks") or 0 for r in inet]
    return {
        "by_engine": by,
        "inet_fallback_rate": fallback / len(made) if made and inet else None,
        "inet_chunks_mean": float(np.mean(chunks)) if chunks else None,
    }


def _keyframe_engines(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Which engine made the keyframes (counted per keyframe), and how many fell back to the optimizer."""
    rows = [k for r in results for k in r.get("keyframes", [])]
    by: dict[str, int] = {}
    for k in rows:
        by[k["engine"]] = by.get(k["engine"], 0) + 1
    fallback = sum(bool(k.get("fallback")) for k in rows)
    return {
        "by_engine": by,
        "keyframes": len(rows),
        "fallbacks": fallback,
        "fallback_rate": fallback / len(rows) if rows else None,
    }


def ungated_rearrange() -> Pipeline:
    """The in-process pipeline with the stage's gate off: a broken bound is measured, not raised."""
    from favor.motion.stage import rearrange  # the whole in-process pipeline, imported on use

    def ungated(scene: Scene, instruction: str, options: Options) -> Motion:
        return rearrange(scene, instruction, options, enforce_bounds=False)

    return ungated


def run_motion_eval(
    cases_path: Path = Path("tests/data/grounding_cases.json"),
    *,
    limit: int | None = None,
    scenes_dir: Path = Path("examples"),
    options: Options | None = None,
    thresholds: MotionBounds | None = None,
    pipeline: Pipeline | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Rearrange every feasible case (the first ``limit``) and check its motion; the report.

    Args:
        cases_path: a ``favor.grounding-cases/v1`` file.
        limit: run at most this many feasible cases (in file order).
        scenes_dir: folder of ``<scene>.json`` files the cases name.
        options: request options of every case (fps 30, hand auto, seed 0 by default).
        thresholds: pass limits; :class:`MotionBounds` by default.
        pipeline: ``(scene, instruction, options) -> Motion``; :func:`favor.motion.stage.rearrange`
            by default (tests pass a cheaper one).
        progress: one line per case on stderr.

    Returns:
        ``{"cases", "thresholds", "total", "skipped", "errors", "passed", "pass_rate", "checks":
        {check: {"passed", "total", "rate"}}, "seconds": {p50, p95, max} (cases with a motion),
        "failures": [{"id", "instruction", "error", "reasons"}], "results": [...]}``.
    """
    from favor.grounding.evaluate import load_cases

    run = pipeline or ungated_rearrange()
    th = thresholds or MotionBounds()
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
        made: dict[str, Any] = {}
        keyframes: list[dict[str, Any]] = []
        try:
            motion = run(scene, case["instruction"], opts)
            seconds = time.perf_counter() - t0
            checks = check_motion(scene, motion, th, Path(scenes_dir))
            frames = motion.num_frames
            if motion.generator is not None and motion.generator.inbetween is not None:
                made = motion.generator.inbetween.model_dump(exclude_none=True)
            if motion.generator is not None:
                keyframes = [k.model_dump(exclude_none=True) for k in motion.generator.keyframes]
        except FavorError as e:
            seconds = time.perf_counter() - t0
            error = f"{e.type}: {e.detail}"
        ok = error is None and all(c["passed"] for c in checks.values())
        results.append(
            {"id": case.get("id"), "scene": name, "instruction": case["instruction"], "passed": ok,
             "error": error, "seconds": seconds, "num_frames": frames, "checks": checks, "inbetween": made,
             "keyframes": keyframes}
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
        "engine": engine_for(opts.inbetween_engine),
        "engines": _engines(results),
        "keyframe_engines": _keyframe_engines(results),
        "results": results,
    }
