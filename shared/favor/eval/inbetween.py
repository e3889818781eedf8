"""``favor eval inbetween``: the in-between engines side by side -- Motion I gates, fallback rate, PSKL-J.

The grounding and keyframe stages do not depend on the in-between engine, so their outputs are
computed once per case and cached as JSON (``--cache DIR``); each engine then runs only the
``inbetween`` stage, ungated (a broken bound is measured, and for ``inet`` counted as a fallback:
in the product that motion is replaced by the synthesizer's).

PSKL-J (:func:`favor.metrics.spectrum.pskl_j`: the KL divergence between the power spectra of the
joint accelerations, both directions) is computed per segment as the paper reports it: ``0g`` (start
to the grasp event) and ``gp`` (grasp to release), over the 22 body joints, generated set against
the reference set -- a dataset split's sequences (:mod:`favor.inet.windows` cuts them the same way).
Segments of a set are padded to one length by holding their last frame (no acceleration), so the
spectra share one frequency grid.

Two protocols (``favor eval inbetween`` without / with ``--on-sequences``):

- **cases** (:func:`run_inbetween_eval`): the motions of the grounding cases (their own scenes and
  keyframes), against the reference split's sequences -- two different sets of tasks, so even the
  synthesizer that made the reference scores far from zero;
- **sequences** (:func:`run_sequence_eval`, the paper's protocol): each engine in-betweens the reference
  split's *own* keyframes (the start at the standing spot fitted from the soles, the grasp and release
  frames; :func:`sequence_keyframes`) in the sequence's scene, and its segments are compared with the
  sequences' -- like against like.  The synthesizer made those sequences from the same keyframes, so
  its score is a floor (the code may have moved since the data was made), not a competitor's.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.body import BodyParams, get_body_model
from favor.errors import FavorError
from favor.metrics.spectrum import pskl_j
from favor.motion.kinematics import PoseKinematics
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

JOINTS = 22


def _joints(model: Any, params: BodyParams) -> np.ndarray:
    kin = PoseKinematics(model, params.betas[0])
    with torch.no_grad():
        return kin.pose(params).positions[:, :JOINTS].double().numpy()


def motion_segments(motion: Motion) -> dict[str, np.ndarray]:
    """``{"0g": (T, 22, 3), "gp": ...}`` joint positions of a motion's first grasp and release."""
    grasp = next((e.frame for e in motion.events if e.type == "grasp"), None)
    release = next((e.frame for e in motion.events if e.type == "release"), None)
    if grasp is None or release is None or release <= grasp:
        return {}
    model = get_body_model(motion.body.model, betas=motion.body.betas)
    j = _joints(model, BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas))
    return {"0g": j[: grasp + 1], "gp": j[grasp : release + 1]}


def dataset_segments(root: Path, split: str, limit: int | None = None) -> dict[str, list[np.ndarray]]:
    """Every ``0g`` / ``gp`` segment's joints of the index's ``split`` sequences under ``root``."""
    from favor.dataset.index import load_index

    entries = [e for e in load_index(root)["sequences"] if e.get("split") == split][:limit]
    return sequence_segments([Path(root) / e["path"] for e in entries])


def sequence_segments(paths: list[Path]) -> dict[str, list[np.ndarray]]:
    """The ``0g`` / ``gp`` segments' joints of sequence files (e.g. ingested captures)."""
    from favor.dataset.sequence import read_sequence

    return record_segments([read_sequence(p) for p in paths])


def record_segments(records: list[Any]) -> dict[str, list[np.ndarray]]:
    """The ``0g`` / ``gp`` segments' joints of sequences in memory."""
    from favor.inet.windows import segments

    out: dict[str, list[np.ndarray]] = {"0g": [], "gp": []}
    for rec in records:
        betas = torch.as_tensor(rec.betas)
        params = BodyParams.from_full_pose(torch.as_tensor(rec.poses), torch.as_tensor(rec.trans), betas)
        j = _joints(get_body_model(rec.body_model), params)
        for s in segments(rec):
            out[s.kind].append(j[s.start : s.goal + 1])
    return out


def _stack(segs: list[np.ndarray]) -> np.ndarray:
    n = max(len(s) for s in segs)
    return np.stack([np.concatenate([s, np.repeat(s[-1:], n - len(s), axis=0)]) for s in segs])


UPPER = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)
"""Spine, neck, head, collars, shoulders, elbows, wrists: what an upper-body capture measures."""


def pskl_sets(
    pred: dict[str, list[np.ndarray]],
    ref: dict[str, list[np.ndarray]],
    fps: float,
    joints: tuple[int, ...] | None = None,
) -> dict[str, Any]:
    """``{kind: {"gt_to_pred", "pred_to_gt", "n_pred", "n_ref"}}`` (None where a set is empty).

    ``joints``: only these of the 22 (e.g. :data:`UPPER` against an upper-body capture).
    """
    out: dict[str, Any] = {}
    sel = list(joints) if joints is not None else slice(None)
    for kind in ("0g", "gp"):
        p = [s[:, sel] for s in pred.get(kind, []) if len(s) >= 5]
        r = [s[:, sel] for s in ref.get(kind, []) if len(s) >= 5]
        if not p or not r:
            out[kind] = {"gt_to_pred": None, "pred_to_gt": None, "n_pred": len(p), "n_ref": len(r)}
            continue
        v = pskl_j(_stack(p), _stack(r), fps)
        out[kind] = {"gt_to_pred": v.gt_to_pred, "pred_to_gt": v.pred_to_gt, "n_pred": len(p), "n_ref": len(r)}
    return out


def cached_keyframes(scene: Scene, instruction: str, options: Options, cache: Path, key: str) -> dict[str, Any]:
    """The grounding and keyframe stages' outputs for a case, from ``cache/<key>.json`` or computed and stored."""
    from favor.pipeline import StageInput, run_all

    path = cache / f"{key}.json"
    if path.is_file():
        return json.loads(path.read_text())
    inp = StageInput(scene, instruction, options)
    previous = run_all(inp, until="keyframe")
    if "keyframe" not in previous:
        raise FavorError("stage-unavailable", "this build cannot run the grounding and keyframe stages", 503)
    cache.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({k: previous[k] for k in ("grounding", "keyframe") if k in previous}))
    return dict(previous)


def engine_pipeline(engine: str, cache: Path) -> tuple[Callable[[Scene, str, Options], Motion], list[Motion]]:
    """An ungated ``(scene, instruction, options) -> Motion`` running ``engine`` on cached keyframes; its motions."""
    from favor.motion.stage import _engine_motion
    from favor.pipeline import StageInput

    made: list[Motion] = []

    def run(scene: Scene, instruction: str, options: Options) -> Motion:
        digest = hashlib.sha256(json.dumps([scene.dump(), instruction, options.model_dump()]).encode()).hexdigest()
        key = f"{scene.name}-{digest[:12]}"
        previous = cached_keyframes(scene, instruction, options, cache, key)
        inp = StageInput(scene, instruction, options.model_copy(update={"inbetween_engine": engine}))
        inp.previous = {k: v for k, v in previous.items() if k in ("grounding", "keyframe")}
        motion = _engine_motion(inp, enforce=False)
        made.append(motion)
        return motion

    return run, made


def run_inbetween_eval(
    engines: tuple[str, ...],
    *,
    cases: Path = Path("tests/data/grounding_cases.json"),
    scenes_dir: Path = Path("examples"),
    limit: int | None = None,
    data: Path | None = None,
    split: str = "test",
    cache: Path = Path("out/eval-inbetween"),
    real: list[Path] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Per engine: the motion eval's pass rates, fallback rate, seconds, and PSKL-J against ``data``'s ``split``.

    ``real``: sequence files of ingested captures; PSKL-J against them over the :data:`UPPER` joints.
    """
    from favor.motion.evaluate import run_motion_eval

    ref = dataset_segments(data, split) if data is not None else None
    real_ref = sequence_segments(real) if real else None
    report: dict[str, Any] = {"cases": str(cases), "limit": limit, "reference": None, "engines": {}}
    if real_ref is not None:
        report["real"] = {"files": [str(p) for p in real or []], "segments": {k: len(v) for k, v in real_ref.items()}}
    if ref is not None:
        report["reference"] = {"data": str(data), "split": split, "segments": {k: len(v) for k, v in ref.items()}}
    for engine in engines:
        t0 = time.perf_counter()
        run, made = engine_pipeline(engine, cache)
        r = run_motion_eval(cases, limit=limit, scenes_dir=scenes_dir, pipeline=run, progress=progress)
        entry: dict[str, Any] = {
            "total": r["total"], "errors": r["errors"], "passed": r["passed"], "pass_rate": r["pass_rate"],
            "checks": {c: v["rate"] for c, v in r["checks"].items()}, "engines": r["engines"],
            "seconds": r["seconds"], "wall_s": round(time.perf_counter() - t0, 1),
            "inbetween_ms": _ms(made), "failures": r["failures"],
        }  # fmt: skip
        pred: dict[str, list[np.ndarray]] = {"0g": [], "gp": []}
        for m in made:
            for k, v in motion_segments(m).items():
                pred[k].append(v)
        if ref is not None:
            entry["pskl_j"] = pskl_sets(pred, ref, 30.0)
        if real_ref is not None:
            entry["pskl_j_real_upper"] = pskl_sets(pred, real_ref, 30.0, UPPER)
        report["engines"][engine] = entry
    return report


def _ms(motions: list[Motion]) -> dict[str, float | None]:
    ms = [
        m.generator.inbetween.ms for m in motions if m.generator and m.generator.inbetween and m.generator.inbetween.ms
    ]
    if not ms:
        return {"p50": None, "max": None}
    return {"p50": float(np.percentile(ms, 50)), "max": float(max(ms))}


def sequence_keyframes(record: Any, model: Any) -> tuple[Scene, dict[str, Any], Motion] | None:
    """``(scene, grounding, keyframe document)`` of a dataset sequence: per step the rest pose at the spot
    fitted from the soles at the grasp, the grasp frame's pose and the release frame's pose; None when the
    sequence has no scene, grounding or grasp and release per grounding step."""
    from favor.body.poses import standing_at
    from favor.datagen.sequence_keyframes import fit_spot, frame_params
    from favor.inet.windows import segments
    from favor.motion.examples import keyframe_document

    if not record.scene or not record.grounding or not record.grounding.get("steps"):
        return None
    steps = record.grounding["steps"]
    pairs = [s for s in segments(record) if s.kind == "gp"]
    if len(pairs) != len(steps) or any(p.object != st["object"] for p, st in zip(pairs, steps, strict=True)):
        return None
    betas = torch.as_tensor(np.asarray(record.betas, dtype=np.float32))
    at = frame_params(record)

    frames: list[BodyParams] = []
    for p in pairs:
        grasp = at(p.start)
        spot = fit_spot(model, grasp, betas)
        frames += [standing_at(model, betas, spot.x, spot.y, spot.yaw), grasp, at(p.goal)]
    doc = keyframe_document(frames, record.grounding, [(p.object, p.side) for p in pairs])
    doc = doc.model_copy(update={"body": doc.body.model_copy(update={"betas": [float(b) for b in record.betas]})})
    return Scene.model_validate_json(record.scene), dict(record.grounding), doc


def run_sequence_eval(
    engines: tuple[str, ...],
    data: Path,
    *,
    split: str = "test",
    limit: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Per engine: the in-between of ``data``'s ``split`` sequences' own keyframes -- the Motion I checks,
    fallback rate and PSKL-J (see the module docstring).

    PSKL-J is reported twice: ``pskl_j`` against the stored sequences, and ``pskl_j_resynth`` against the
    synthesizer's motions on the same keyframes (float32).  A float16 dataset's joints carry a ~1 mm
    quantization noise whose accelerations fill the high frequencies: rounding a motion's poses to float16
    alone scores ~0.4 / 0.1 against the motion itself, a floor no engine can pass against the stored set.
    """
    from favor.dataset.index import load_index
    from favor.dataset.sequence import read_sequence
    from favor.motion.bounds import check_motion
    from favor.motion.stage import _engine_motion
    from favor.pipeline import StageInput

    model = get_body_model()
    entries = [e for e in load_index(data)["sequences"] if e.get("split") == split][:limit]
    inputs: list[tuple[str, Scene, dict[str, Any], Motion]] = []
    skipped: list[str] = []
    used = []
    for e in entries:
        record = read_sequence(Path(data) / e["path"])
        got = sequence_keyframes(record, model)
        if got is None:
            skipped.append(record.name)
            continue
        inputs.append((record.name, *got))
        used.append(record)
    ref = record_segments(used)
    report: dict[str, Any] = {
        "protocol": "sequences", "reference": {"data": str(data), "split": split, "sequences": len(inputs),
                                               "segments": {k: len(v) for k, v in ref.items()}},
        "skipped": skipped, "engines": {},
    }  # fmt: skip
    motions: dict[str, list[Motion | None]] = {}
    for engine in dict.fromkeys(("synth", *engines)):  # the synthesizer first: its motions are the float32 reference
        t0 = time.perf_counter()
        made: list[Motion | None] = []
        for k, (name, scene, grounding, doc) in enumerate(inputs):
            inp = StageInput(scene, "", Options(inbetween_engine=engine))
            inp.previous = {
                "grounding": {"grounding": grounding},
                "keyframe": {"motion": doc.model_dump(by_alias=True)},
            }
            try:
                made.append(_engine_motion(inp, enforce=False))
            except FavorError as err:
                made.append(None)
                sys.stderr.write(f"[{engine} {k + 1}/{len(inputs)}] {name} {err.type}: {err.detail}\n")
                continue
            if progress:
                sys.stderr.write(f"[{engine} {k + 1}/{len(inputs)}] {name}\n")
        motions[engine] = made
        if engine in engines:
            report["engines"][engine] = _sequence_entry(inputs, made, ref, motions["synth"], check_motion)
            report["engines"][engine]["wall_s"] = round(time.perf_counter() - t0, 1)
    return report


def _sequence_entry(
    inputs: list[tuple[str, Scene, dict[str, Any], Motion]],
    made: list[Motion | None],
    ref: dict[str, list[np.ndarray]],
    resynth: list[Motion | None],
    check: Callable[[Scene, Motion], dict[str, dict[str, Any]]],
) -> dict[str, Any]:
    """One engine's line of :func:`run_sequence_eval`: checks, fallbacks (an ungated learned motion that breaks
    a bound would be replaced in the product), milliseconds and PSKL-J against both references."""
    pred: dict[str, list[np.ndarray]] = {"0g": [], "gp": []}
    floor: dict[str, list[np.ndarray]] = {"0g": [], "gp": []}
    passed, fallbacks, ms = 0, 0, []
    failures: list[dict[str, Any]] = []
    for (name, scene, _g, _doc), motion, base in zip(inputs, made, resynth, strict=True):
        if motion is None:
            failures.append({"sequence": name, "error": "no motion"})
            continue
        checks = check(scene, motion)
        ok = all(c["passed"] for c in checks.values())
        passed += ok
        if not ok:
            failures.append(
                {"sequence": name, "reasons": {c: v["reason"] for c, v in checks.items() if not v["passed"]}}
            )
        info = motion.generator.inbetween if motion.generator is not None else None
        learned = info is not None and info.engine != "synth"
        fallbacks += bool(info is not None and (info.fallback or (learned and not ok)))
        if info is not None and info.ms:
            ms.append(info.ms)
        for kind, v in motion_segments(motion).items():
            pred[kind].append(v)
        if base is not None:
            for kind, v in motion_segments(base).items():
                floor[kind].append(v)
    n = len(inputs)
    return {
        "total": n, "passed": passed, "pass_rate": passed / n if n else 0.0,
        "fallback_rate": fallbacks / n if n else None, "failures": failures,
        "inbetween_ms": {"p50": float(np.median(ms)) if ms else None, "max": float(max(ms)) if ms else None},
        "pskl_j": pskl_sets(pred, ref, 30.0), "pskl_j_resynth": pskl_sets(pred, floor, 30.0),
        # the 13 joints that move in a standing carry: the hips, knees and feet of both engines hold still there,
        # and a still joint's spectrum is its rounding noise's, which PSKL-J normalises to weigh as much
        "pskl_j_upper": pskl_sets(pred, ref, 30.0, UPPER), "pskl_j_resynth_upper": pskl_sets(pred, floor, 30.0, UPPER),
    }  # fmt: skip
