"""Keyframe samples for KNET: random scenes -> grounding -> the optimizer's grasp and place keyframes.

``favor data keyframes --count N -o DIR`` makes samples ``0 .. N-1`` of a seed.  A sample is the
scene and task of :func:`favor.datagen.sample.make_plan` (its own random stream, so not the
sequences' scenes), the template instruction grounded by the product's grounding stage, and
:func:`favor.keyframes.grasp_keyframes` on it: two keyframes (grasp, place) per step, each with the
optimizer's measures (:class:`favor.keyframes.KeyframeMetrics`) so a reader keeps the ones within
the gates (:func:`favor.dataset.keyframes.passes_gates`).  No in-betweening: a keyframe sample costs
the keyframe optimizer and the scene, about a third less than a sequence.

Output (:mod:`favor.dataset.keyframes`): ``DIR/keyframes-XXXX.npz`` shards of
:data:`~favor.dataset.keyframes.SHARD_SIZE` samples, ``DIR/failures.jsonl`` (one line per failed
sample) and ``DIR/keyframes.json`` (the run's summary).  Finished samples are appended to
``DIR/parts/keyframes-XXXX.jsonl`` as they arrive and packed into their shard when the shard is
complete and at the end of the run, so a killed run loses nothing it had finished and a rerun
with the same seed (a larger count extends it) skips what is done.  The outcome of a sample depends
only on ``(seed, index)``.
"""

from __future__ import annotations

import functools
import json
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from favor.dataset.index import write_json_atomic
from favor.dataset.keyframes import (
    GRASP,
    LEFT,
    PLACE,
    RIGHT,
    SHARD_SIZE,
    KeyframeTable,
    passes_gates,
    read_shard,
    shard_files,
    shard_path,
    write_shard,
)
from favor.errors import FavorError

STREAM = 1
"""The keyframe samples' random stream: ``default_rng([seed, index, STREAM])`` (the sequences use ``[seed, index]``)."""
FAILURES_FILE = "failures.jsonl"
SUMMARY_FILE = "keyframes.json"
PARTS_DIR = "parts"
CRASHED = "worker-crashed"


@dataclass
class KeyframeSampleConfig:
    """How keyframe samples are made."""

    clutter: bool = False
    """Enrich the support with clutter first (the keyframes then also avoid it; KNET does not see it)."""
    dtype: type = np.float16
    """Storage of the pose columns (:func:`favor.dataset.keyframes.write_shard`)."""
    sampler: Callable[[int, int, KeyframeSampleConfig], KeyframeResult] | None = None
    """Makes one sample ``(seed, index, config)``; ``None``: :func:`keyframe_sample` (tests give a fake)."""


@dataclass
class KeyframeResult:
    index: int
    ok: bool
    rows: list[dict[str, Any]] = field(default_factory=list)
    scene: str = ""
    problem: str | None = None
    detail: str | None = None
    seconds: dict[str, float] = field(default_factory=dict)


def keyframe_row(
    *,
    sample: int,
    step: int,
    kind: int,
    hand: str,
    spot: tuple[float, float, float],
    params: Any,
    T_world_object: np.ndarray,
    obj: Any,
    grasp_type: str,
    hand_object_mm: float,
    siv_cm3: float,
    static_penetration_mm: float,
    seconds: float = 0.0,
    iterations: int = 0,
    scene_index: int = 0,
    name: str | None = None,
) -> dict[str, Any]:
    """One row of :class:`favor.dataset.keyframes.KeyframeTable`: a body pose (``BodyParams``, batch 1) holding
    ``obj`` (a scene object; posed here at ``T_world_object``) at a standing spot ``(x, y, yaw)``."""
    from favor.geometry.primitives import world_aabb
    from favor.geometry.transforms import pose_from_T

    pos, quat = pose_from_T(T_world_object)
    posed = obj.model_copy(update={"position": pos.tolist(), "rotation": quat.tolist()})
    p = params.detach()
    row = {
        "sample": sample, "step": step, "kind": kind, "hand": RIGHT if hand == "right" else LEFT,
        "spot": [float(v) for v in spot],
        "betas": p.betas[0].tolist(), "global_orient": p.global_orient[0].tolist(), "transl": p.transl[0].tolist(),
        "body_pose": p.body_pose[0].tolist(), "left_hand_pose": p.left_hand_pose[0].tolist(),
        "right_hand_pose": p.right_hand_pose[0].tolist(), "object_pose": np.asarray(T_world_object).tolist(),
        "support_height": float(world_aabb(posed)[0][2]), "grasp_type": grasp_type,
        "object": posed.model_dump_json(exclude_none=True), "hand_object_mm": float(hand_object_mm),
        "siv_cm3": float(siv_cm3), "static_penetration_mm": max(float(static_penetration_mm), 0.0),
        "seconds": float(seconds), "iterations": int(iterations), "scene_index": scene_index,
    }  # fmt: skip
    if name is not None:
        row["name"] = name
    return row


def _pose_rows(index: int, step_no: int, step: Any, scene_json: str, model: Any) -> list[dict[str, Any]]:
    """The grasp and place rows of one solved step (:class:`favor.keyframes.StepKeyframes`)."""
    from favor.schemas.scene import Scene

    obj = Scene.model_validate_json(scene_json).object(step.object_id)
    m = step.metrics
    spot = (step.spot.x, step.spot.y, step.spot.yaw)
    common = {"sample": index, "step": step_no, "hand": step.hand, "spot": spot, "obj": obj,
              "grasp_type": step.grasp_type, "static_penetration_mm": m.static_penetration_mm}  # fmt: skip
    return [
        keyframe_row(
            **common, kind=GRASP, params=step.grasp, T_world_object=step.T_world_object_start,
            hand_object_mm=m.hand_object_distance_mm, siv_cm3=m.siv_cm3,
            seconds=step.grasp_solution.seconds, iterations=step.grasp_solution.iterations,
        ),
        keyframe_row(
            **common, kind=PLACE, params=step.place, T_world_object=step.T_world_object_target,
            hand_object_mm=m.place_hand_object_distance_mm, siv_cm3=float("nan"),
            seconds=step.place_solution.seconds, iterations=step.place_solution.iterations,
        ),
    ]  # fmt: skip


def keyframe_sample(seed: int, index: int, config: KeyframeSampleConfig | None = None) -> KeyframeResult:
    """Make keyframe sample ``index`` of ``seed`` (never raises: a problem is a failed result)."""
    from favor.body import get_body_model
    from favor.datagen.instructions import make_instruction
    from favor.datagen.sample import _check_grounding, _clutter, make_plan, sample_name
    from favor.datagen.scenes import object_centre, reaches
    from favor.keyframes import KeyframeOptions, grasp_keyframes
    from favor.pipeline import StageInput, get_stage
    from favor.schemas.api import Options
    from favor.schemas.motion import Grounding
    from favor.schemas.scene import Scene

    cfg = config or KeyframeSampleConfig()
    res = KeyframeResult(index, ok=False)
    rng = np.random.default_rng([seed, index, STREAM])
    t = time.perf_counter()

    def lap(key: str) -> None:
        nonlocal t
        now = time.perf_counter()
        res.seconds[key] = round(now - t, 4)
        t = now

    try:
        name = sample_name(seed, index)
        plan = make_plan(rng, name)
        lap("scene")
        instruction = make_instruction(plan, rng, None, 0.0)
        options = Options(seed=index % 2**31)
        grounding = get_stage("grounding")(StageInput(plan.model, instruction.text, options, job_id=name))
        step = _check_grounding(plan, grounding["grounding"])
        target = object_centre(plan, plan.task.object, step["target_pose"]["position"])
        if not reaches(plan.model, [object_centre(plan, plan.task.object), target]):
            raise FavorError("unreachable", "no standing spot reaches both the object and its target")
        scene_doc, _ = _clutter(plan, step, rng) if cfg.clutter else (plan.scene, {})
        scene = Scene.model_validate(scene_doc)
        lap("grounding")
        model = get_body_model()
        steps = grasp_keyframes(
            scene, Grounding.model_validate(grounding["grounding"]), KeyframeOptions(seed=index % 2**31), model
        )
        lap("keyframe")
        res.scene = scene.model_dump_json(exclude_none=True)
        for i, s in enumerate(steps):
            res.rows += _pose_rows(index, i, s, res.scene, model)
        lap("rows")
        res.ok = True
    except FavorError as e:
        res.problem, res.detail = e.type, e.detail
    except Exception as e:  # a bug deep in a stage: logged, never fatal to a long run
        res.problem, res.detail = "internal-error", f"{type(e).__name__}: {e}"
    return res


# -- the run --------------------------------------------------------------------------------------


@dataclass
class KeyframeRunSummary:
    seed: int
    count: int
    jobs: int
    existing: int = 0
    generated: int = 0
    failed: int = 0
    skipped_failed: int = 0
    keyframes: int = 0
    """Keyframe rows made by this run (two per step)."""
    passed: int = 0
    """Of them, within the gates (:func:`favor.dataset.keyframes.passes_gates`)."""
    problems: dict[str, int] = field(default_factory=dict)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    total_keyframes: int = 0
    total_passed: int = 0

    def as_dict(self) -> dict[str, Any]:
        per_min = 60.0 * self.keyframes / self.wall_s if self.wall_s > 0 else 0.0
        return {**self.__dict__, "keyframes_per_minute": round(per_min, 2)}


_config: KeyframeSampleConfig | None = None


def _init_worker(config: KeyframeSampleConfig) -> None:
    global _config
    _config = config
    if config.sampler is not None:
        return
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from favor.body import get_body_model
    from favor.pipeline import stage_names

    stage_names()
    get_body_model()


def _sample(seed: int, index: int, config: KeyframeSampleConfig) -> KeyframeResult:
    return (config.sampler or keyframe_sample)(seed, index, config)


def _run_one(seed: int, index: int) -> KeyframeResult:
    assert _config is not None
    return _sample(seed, index, _config)


def _results(pending: list[int], seed: int, jobs: int, config: KeyframeSampleConfig) -> Iterator[KeyframeResult]:
    from favor.datagen.runner import map_samples

    return map_samples(
        functools.partial(_run_one, seed), pending, jobs, _init_worker, (config,),
        lambda i, why: KeyframeResult(i, ok=False, problem=CRASHED, detail=why),
    )  # fmt: skip


def _part_path(out_dir: Path, shard: int) -> Path:
    return out_dir / PARTS_DIR / f"keyframes-{shard:04d}.jsonl"


def _read_part(path: Path) -> list[dict[str, Any]]:
    """The finished samples of a part file (a torn last line, from a kill, is dropped)."""
    out = []
    if path.exists():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out


def _pack(out_dir: Path, shard: int, seed: int, dtype: type) -> int:
    """Merge shard ``shard``'s part file into its npz (written atomically, the part then removed); its rows."""
    part = _part_path(out_dir, shard)
    lines = _read_part(part)
    path = out_dir / f"keyframes-{shard:04d}.npz"
    tables, samples = [], []
    if path.exists():
        old, old_samples = read_shard(path)
        tables.append(old)
        samples += old_samples.tolist()
    done = set(samples)
    for doc in lines:
        if doc["index"] in done:
            continue
        done.add(doc["index"])
        samples.append(doc["index"])
        rows = [r | {"scene_index": 0} for r in doc["rows"]]
        tables.append(KeyframeTable.from_rows(rows, [doc["scene"]], seed))
    table = KeyframeTable.concat(tables) if tables else KeyframeTable.empty(seed)
    if lines or not path.exists():
        order = np.argsort(table.sample, kind="stable")
        write_shard(path, table.select(order), np.asarray(samples), dtype=dtype)
    part.unlink(missing_ok=True)
    return len(table)


def _repair_parts(out_dir: Path) -> None:
    """Rewrite each part file with its whole lines only: a line torn by a kill would swallow the next append."""
    for part in sorted((out_dir / PARTS_DIR).glob("keyframes-*.jsonl")):
        text = part.read_text(encoding="utf-8")
        if text and not text.endswith("\n"):
            good = "".join(json.dumps(doc) + "\n" for doc in _read_part(part))
            tmp = part.with_suffix(".jsonl.tmp")
            tmp.write_text(good, encoding="utf-8")
            tmp.replace(part)


def _done_samples(out_dir: Path, seed: int) -> set[int]:
    done: set[int] = set()
    for p in shard_files(out_dir):
        table, samples = read_shard(p)
        if table.seed == seed or not len(table):
            done |= set(int(s) for s in samples)
    for part in sorted((out_dir / PARTS_DIR).glob("keyframes-*.jsonl")):
        done |= {int(d["index"]) for d in _read_part(part)}
    return done


def _sigterm_as_interrupt() -> Any:
    """SIGTERM raises KeyboardInterrupt in the run, so a ``kill`` packs the part files like Ctrl-C does (a
    shell's background job ignores SIGINT).  Returns the previous handler (None off the main thread)."""
    import signal

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread
        return None


def _restore_sigterm(previous: Any) -> None:
    import signal

    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


def generate_keyframes(
    out_dir: Path,
    count: int,
    seed: int = 0,
    jobs: int = 1,
    config: KeyframeSampleConfig | None = None,
    *,
    progress: bool = True,
) -> KeyframeRunSummary:
    """Make keyframe samples ``0 .. count-1`` of ``seed`` under ``out_dir`` (see the module docstring)."""
    from favor.datagen.runner import check_run, progress_bar
    from favor.datagen.sample import load_failures

    check_run(count, jobs, seed)
    cfg = config or KeyframeSampleConfig()
    out_dir = Path(out_dir)
    (out_dir / PARTS_DIR).mkdir(parents=True, exist_ok=True)
    others = [p.name for p in shard_files(out_dir) if (t := read_shard(p)[0]).seed != seed and len(t)]
    if others:
        raise FavorError("invalid-request", f"{out_dir} holds keyframes of another seed ({', '.join(others)})")
    _repair_parts(out_dir)
    summary = KeyframeRunSummary(seed, count, jobs)
    failures_path = out_dir / FAILURES_FILE
    done = _done_samples(out_dir, seed)
    failed = {i for i, doc in load_failures(failures_path).items() if doc.get("seed") == seed}
    pending = [i for i in range(count) if i not in done and i not in failed]
    summary.existing = sum(1 for i in range(count) if i in done)
    summary.skipped_failed = sum(1 for i in range(count) if i in failed and i not in done)
    remaining: Counter[int] = Counter(i // SHARD_SIZE for i in pending)
    problems: Counter[str] = Counter()
    stages: dict[str, float] = {}
    bar = progress_bar(count, count - len(pending), progress, unit="sample")
    t0 = time.perf_counter()
    previous = _sigterm_as_interrupt()
    try:
        with failures_path.open("a", encoding="utf-8") as log:
            for res in _results(pending, seed, jobs, cfg):
                for k, v in res.seconds.items():
                    stages[k] = stages.get(k, 0.0) + v
                shard = res.index // SHARD_SIZE
                if res.ok:
                    summary.generated += 1
                    with _part_path(out_dir, shard).open("a", encoding="utf-8") as part:
                        part.write(json.dumps({"index": res.index, "scene": res.scene, "rows": res.rows}) + "\n")
                    table = KeyframeTable.from_rows(res.rows, [res.scene], seed)
                    summary.keyframes += len(table)
                    summary.passed += int(passes_gates(table).sum())
                else:
                    summary.failed += 1
                    problems[res.problem or "unknown"] += 1
                    if res.problem != CRASHED:
                        doc = {"seed": seed, "index": res.index, "problem": res.problem, "detail": res.detail,
                               "seconds": res.seconds}  # fmt: skip
                        log.write(json.dumps(doc) + "\n")
                        log.flush()
                remaining[shard] -= 1
                if remaining[shard] == 0:
                    _pack(out_dir, shard, seed, cfg.dtype)
                bar.set_postfix(ok=summary.generated, failed=summary.failed, kf=summary.passed, refresh=False)
                bar.update(1)
    finally:
        bar.close()
        for leftover in sorted((out_dir / PARTS_DIR).glob("keyframes-*.jsonl")):
            _pack(out_dir, int(leftover.stem.split("-")[1]), seed, cfg.dtype)
        _restore_sigterm(previous)
    summary.wall_s = round(time.perf_counter() - t0, 3)
    summary.problems = dict(problems.most_common())
    summary.stage_seconds = {k: round(v, 3) for k, v in sorted(stages.items())}
    total = [read_shard(p)[0] for p in shard_files(out_dir)]
    summary.total_keyframes = sum(len(t) for t in total)
    summary.total_passed = sum(int(passes_gates(t).sum()) for t in total)
    write_json_atomic(out_dir / SUMMARY_FILE, summary.as_dict())
    return summary


__all__ = ["KeyframeResult", "KeyframeRunSummary", "KeyframeSampleConfig", "generate_keyframes", "keyframe_sample",
           "shard_path"]  # fmt: skip
