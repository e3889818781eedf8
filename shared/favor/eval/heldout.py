"""The held-out motion check (``favor eval heldout``): held-out cases, checked on our body and on Anny.

The motion code was tuned on ``tests/data/grounding_cases.json``; ``tests/data/heldout_cases.json``
holds instructions that are not in it.  Each case runs through the same pipeline as
``favor eval motion`` (:func:`favor.motion.evaluate.run_motion_eval`, whose report is the "ours"
column: the checks on the body the motion was made for), and every motion is then re-posed on
Anny (:class:`favor.body.anny_body.AnnyRetarget`) and the body-dependent checks are measured again
on Anny's mesh with the same thresholds and the same metric functions:

- ``hand_object``: the grasping hand's vertices (Anny's hand region) to the object at every grasp
  and release frame (<= 5 mm);
- ``static_penetration``: collision sample + every 4th hand vertex into the static objects (<= 1 cm);
- ``foot_skating``: planted-sole speed (<= 1 cm/s); ``feet_on_floor``: lowest sole point per frame
  within +-2 cm; ``vertex_speed``: the probed vertices (<= 3 m/s).

``object_penetration`` and ``relation`` depend only on the object tracks, which are the same for
both bodies: Anny's column repeats ours for them.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.body.anny_body import RootAlign
from favor.errors import FavorError
from favor.motion.bounds import CHECKS, MotionBounds
from favor.motion.evaluate import Pipeline, _progress, run_motion_eval, ungated_rearrange
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

BODY_INDEPENDENT = ("object_penetration", "relation")
"""Checks that read only the object tracks: the same for every body."""
SKELETON_LEVEL = ("free_arm_height", "free_arm_behind", "free_arm_swing")
"""Checks on the joint positions of our skeleton (where the free wrist goes): Anny is re-posed by the same
global rotations, so they are taken from our body's check."""


def anny_metrics(retarget: Any, scene: Scene, motion: Motion) -> dict[str, float]:
    """The body-dependent numbers of :func:`favor.motion.measure.measure_motion`, measured on Anny.

    Returns ``hand_object_mm`` (worst grasp/release), ``static_penetration_mm``,
    ``foot_skating_cm_per_s``, ``floor_low_mm``/``floor_high_mm`` (lowest sole point per frame: min, max)
    and ``vertex_speed_m_s``.  Two diagnostics, reported and not checked: ``wrist_offset_mm`` (worst
    grasp/release distance between Anny's wrist and ours: how far the skeletons' proportions move the
    hand) and ``hand_object_wrist_matched_mm`` (the same hand-object distance with Anny's hand moved by
    that offset onto our wrist: what Anny's own hand shape, posed by our fingers, leaves).
    """
    from favor.body import SMPLX_JOINT_NAMES, BodyParams
    from favor.geometry.primitives import world_mesh
    from favor.geometry.sdf import PrimitiveSet
    from favor.geometry.transforms import T_from_pose
    from favor.metrics import foot_skating, hand_object_distance, max_vertex_speed, penetration_depth
    from favor.motion.measure import _posed

    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    v, j = retarget.forward(params)
    verts = v.double().numpy()  # (T, V, 3) z-up world
    with torch.no_grad():
        ours_joints = retarget.source(params).joints.double().numpy()
    regions = retarget.regions
    soles = verts[:, regions.soles]
    probe_ids = np.unique(
        np.concatenate([regions.collision_vertices, regions.right_hand.vertices[::4], regions.left_hand.vertices[::4]])
    )
    probe = verts[:, probe_ids]
    static = PrimitiveSet.from_scene(scene, static_only=True)

    def static_sdf(p: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return static(torch.as_tensor(p, dtype=torch.float32)).double().numpy()

    objects = {o.id: o for o in scene.objects}
    hand = wrist = matched = 0.0
    for e in motion.events:
        if e.type not in ("grasp", "release"):
            continue
        tr = motion.objects[e.object]
        T = T_from_pose(tr.position[e.frame], tr.rotation[e.frame])
        mesh = world_mesh(_posed(objects[e.object], T))
        hand_verts = verts[e.frame][regions.hand(e.hand).vertices]
        hand = max(hand, hand_object_distance(hand_verts, mesh))
        w = SMPLX_JOINT_NAMES.index(f"{e.hand}_wrist")
        shift = ours_joints[e.frame, w] - j[e.frame, w].double().numpy()
        wrist = max(wrist, float(np.linalg.norm(shift)))
        matched = max(matched, hand_object_distance(hand_verts + shift, mesh))
    lowest = soles[..., 2].min(axis=1)
    return {
        "hand_object_mm": 1000.0 * hand,
        "static_penetration_mm": 1000.0 * (penetration_depth(probe, static_sdf) if len(static) else 0.0),
        "foot_skating_cm_per_s": foot_skating(soles, motion.fps).cm_per_s,
        "floor_low_mm": 1000.0 * float(lowest.min()),
        "floor_high_mm": 1000.0 * float(lowest.max()),
        "vertex_speed_m_s": max_vertex_speed(probe, motion.fps),
        "wrist_offset_mm": 1000.0 * wrist,
        "hand_object_wrist_matched_mm": 1000.0 * matched,
    }


def check_on_anny(
    retarget: Any, scene: Scene, motion: Motion, ours: dict[str, dict[str, Any]], thresholds: MotionBounds
) -> dict[str, dict[str, Any]]:
    """``{check: {"passed", "value", "limit", "reason"}}`` on Anny; body-independent checks copied from ``ours``."""
    m = anny_metrics(retarget, scene, motion)
    th = thresholds
    out: dict[str, dict[str, Any]] = {}

    def at_most(name: str, value: float, limit: float, what: str, unit: str) -> None:
        ok = value <= limit
        out[name] = {"passed": ok, "value": value, "limit": limit,
                     "reason": None if ok else f"{what} {round(value, 3)} {unit} > {limit} {unit}"}  # fmt: skip

    at_most("hand_object", m["hand_object_mm"], th.hand_object_mm, "hand-object distance at grasp/release", "mm")
    at_most("static_penetration", m["static_penetration_mm"], th.static_penetration_mm, "penetration", "mm")
    at_most("foot_skating", m["foot_skating_cm_per_s"], th.foot_skating_cm_per_s, "foot skating", "cm/s")
    lo, hi = m["floor_low_mm"], m["floor_high_mm"]
    at_most(
        "feet_on_floor", max(abs(lo), abs(hi)), th.floor_mm, f"lowest sole point spans [{lo:.1f}, {hi:.1f}] mm:", "mm"
    )
    for name in BODY_INDEPENDENT + SKELETON_LEVEL:
        out[name] = dict(ours[name])
    at_most("vertex_speed", m["vertex_speed_m_s"], th.vertex_speed_m_s, "vertex speed", "m/s")
    checks = {c: out[c] for c in CHECKS}
    checks["hand_object"]["wrist_offset_mm"] = m["wrist_offset_mm"]
    checks["hand_object"]["wrist_matched_mm"] = m["hand_object_wrist_matched_mm"]
    return checks


def _measured(
    results: list[dict[str, Any]], calls: list[tuple[str, Scene, Motion]]
) -> list[tuple[dict[str, Any], tuple[Scene | None, Motion | None]]]:
    """Each per-case result with the (scene, motion) its pipeline call returned; ``(None, None)`` where it raised.

    A call that returned is the next one with the case's instruction; its motion is used only when the
    case has no error (a check that raised leaves the case failed on both bodies).
    """
    out: list[tuple[dict[str, Any], tuple[Scene | None, Motion | None]]] = []
    pos = 0
    for r in results:
        hit: tuple[Scene | None, Motion | None] = (None, None)
        if pos < len(calls) and calls[pos][0] == r["instruction"]:
            if r["error"] is None:
                hit = (calls[pos][1], calls[pos][2])
            pos += 1
        out.append((r, hit))
    return out


def _rates(results: list[dict[str, Any]], key: str) -> dict[str, dict[str, Any]]:
    measured = [r for r in results if r.get(key)]
    out = {}
    for c in CHECKS:
        n = sum(r[key][c]["passed"] for r in measured)
        out[c] = {"passed": n, "total": len(measured), "rate": n / len(measured) if measured else 0.0}
    return out


def _medians(results: list[dict[str, Any]], key: str) -> dict[str, dict[str, float | None]]:
    out: dict[str, dict[str, float | None]] = {}
    for c in CHECKS:
        v = [float(r[key][c]["value"]) for r in results if r.get(key) and r[key][c]["value"] is not None]
        out[c] = {"median": float(np.median(v)) if v else None, "max": float(np.max(v)) if v else None}
    return out


def run_heldout_eval(
    cases_path: Path = Path("tests/data/heldout_cases.json"),
    *,
    limit: int | None = None,
    scenes_dir: Path = Path("examples"),
    options: Options | None = None,
    thresholds: MotionBounds | None = None,
    pipeline: Pipeline | None = None,
    progress: bool = True,
    anny_root: RootAlign = "shoulders",
    motions_dir: Path | None = None,
) -> dict[str, Any]:
    """Run the held-out cases and check every motion on our body and on Anny; the report.

    Args:
        cases_path, limit, scenes_dir, options, thresholds, pipeline, progress: as
            :func:`favor.motion.evaluate.run_motion_eval` (its defaults; the held-out case file).
        anny_root: where Anny's root goes (:data:`favor.body.anny_body.ROOT_ALIGNS`).
        motions_dir: also write each case's motion there as ``<id>.json`` (``favor.motion/v1``).

    Returns:
        ``{"cases", "thresholds", "ours": <run_motion_eval's report without its per-case results>,
        "anny": {"body", "root", "fit", "passed", "total", "pass_rate", "checks", "values",
        "diagnostics"}, "ours_values", "seconds": {"pipeline", "anny"}, "results": [{"id",
        "instruction", "ours", "anny"}]}``; ``values`` are the median and max of each check's value.

    Raises:
        FavorError: ``body-model-unavailable`` (before running anything) when ``anny`` is not installed.
    """
    from favor.body import get_body_model
    from favor.body.anny_body import ANNY_VERSION, AnnyRetarget, anny_unavailable_reason

    reason = anny_unavailable_reason()
    if reason is not None:
        raise FavorError("body-model-unavailable", reason, 503, "Body model unavailable")
    th = thresholds or MotionBounds()
    run = pipeline or ungated_rearrange()
    calls: list[tuple[str, Scene, Motion]] = []  # in call order: run_motion_eval runs each case once, in order

    def keep(scene: Scene, instruction: str, opts: Options) -> Motion:
        motion = run(scene, instruction, opts)
        calls.append((instruction, scene, motion))
        return motion

    t0 = time.perf_counter()
    ours = run_motion_eval(
        cases_path, limit=limit, scenes_dir=scenes_dir, options=options, thresholds=th, pipeline=keep,
        progress=progress,
    )  # fmt: skip
    t_pipeline = time.perf_counter() - t0
    t0 = time.perf_counter()
    retargets: dict[str, AnnyRetarget] = {}
    results: list[dict[str, Any]] = []
    for r, (scene, motion) in _measured(ours["results"], calls):
        row: dict[str, Any] = {"id": r["id"], "instruction": r["instruction"], "ours": r["checks"], "anny": {}}
        if scene is not None and motion is not None:
            key = f"{motion.body.model}:{motion.body.betas}"
            if key not in retargets:
                source = get_body_model(motion.body.model, betas=motion.body.betas)
                retargets[key] = AnnyRetarget(source, root=anny_root)
            row["anny"] = check_on_anny(retargets[key], scene, motion, r["checks"], th)
            if motions_dir is not None:
                Path(motions_dir).mkdir(parents=True, exist_ok=True)
                (Path(motions_dir) / f"{r['id']}.json").write_text(motion.model_dump_json())
            if progress:
                failed = [c for c, v in row["anny"].items() if not v["passed"]]
                _progress(f"anny {r['id']}: {'ok' if not failed else 'FAIL ' + ','.join(failed)}")
        results.append(row)
    t_anny = time.perf_counter() - t0
    anny_passed = sum(bool(row["anny"]) and all(v["passed"] for v in row["anny"].values()) for row in results)
    fit = next(iter(retargets.values())).fit if retargets else None
    return {
        "cases": str(cases_path),
        "thresholds": asdict(th),
        "ours": {k: v for k, v in ours.items() if k != "results"},
        "anny": {
            "body": f"anny=={ANNY_VERSION} (rig anny, topology anny, dense LBS), retargeted",
            "root": anny_root,
            "fit": asdict(fit) if fit else None,
            "passed": anny_passed,
            "total": len(results),
            "pass_rate": anny_passed / len(results) if results else 0.0,
            "checks": _rates(results, "anny"),
            "values": _medians(results, "anny"),
            "diagnostics": _diagnostics(results),
        },
        "ours_values": _medians(results, "ours"),
        "seconds": {"pipeline": t_pipeline, "anny": t_anny},
        "results": results,
    }


def write_report(report: dict[str, Any], path: Path) -> None:
    """Write ``report`` as JSON (for docs and CI artefacts)."""
    path.write_text(json.dumps(report, indent=2) + "\n")


def _diagnostics(results: list[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Median and max of the hand diagnostics over the cases Anny was measured on (mm), and how many
    cases the wrist-matched hand would pass the hand-object limit."""
    out: dict[str, dict[str, float | None]] = {}
    for name in ("wrist_offset_mm", "wrist_matched_mm"):
        v = [float(r["anny"]["hand_object"][name]) for r in results if r.get("anny")]
        out[name] = {"median": float(np.median(v)) if v else None, "max": float(np.max(v)) if v else None}
    n = sum(r["anny"]["hand_object"]["wrist_matched_mm"] <= r["anny"]["hand_object"]["limit"]
            for r in results if r.get("anny"))  # fmt: skip
    out["wrist_matched_within_limit"] = {"passed": float(n), "total": float(sum(bool(r.get("anny")) for r in results))}
    return out


def summary_lines(report: dict[str, Any]) -> list[str]:
    """A side-by-side table of the per-check pass counts (ours | anny), for the terminal."""
    lines = [f"{'check':20s} {'ours':>9s} {'anny':>9s}"]
    for c in CHECKS:
        o, a = report["ours"]["checks"][c], report["anny"]["checks"][c]
        lines.append(f"{c:20s} {o['passed']:>4d}/{o['total']:<4d} {a['passed']:>4d}/{a['total']:<4d}")
    o, a = report["ours"], report["anny"]
    lines.append(f"{'all checks':20s} {o['passed']:>4d}/{o['total']:<4d} {a['passed']:>4d}/{a['total']:<4d}")
    return lines
