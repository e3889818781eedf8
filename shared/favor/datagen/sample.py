"""One synthetic sample: scene -> instruction -> grounding -> clutter -> keyframes -> motion -> checks -> file.

:func:`generate_sample` is a pure function of ``(seed, index)``: its generator is
``numpy.random.default_rng([seed, index])`` and the pipeline is deterministic, so the result does
not depend on how many workers run or in which order.  The pipeline's stages come through the
small :class:`Stages` interface (:class:`PipelineStages` runs :mod:`favor.pipeline`'s in-process
stages; tests give a fake), and every problem is returned as a failure with its problem type,
never raised.

Stage timings (seconds) are recorded per sample under ``scene`` (layout + MuJoCo settling +
reachability), ``grounding``, ``clutter`` (voxels + settling), ``keyframe``, ``inbetween``,
``checks`` (:func:`favor.motion.bounds.check_motion`) and ``write``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from favor.datagen.clutter import enrich
from favor.datagen.instructions import Paraphraser, make_instruction
from favor.datagen.scenes import ScenePlan, is_reachable, object_centre, random_layout, reaches
from favor.datagen.settle import settle_scene
from favor.dataset.convert import record_from_motion
from favor.dataset.index import sample_name, write_json_atomic
from favor.dataset.sequence import write_sequence
from favor.errors import FavorError
from favor.pipeline import StageInput
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

LAYOUT_TRIES = 8
SHARD_SIZE = 100
"""Samples per shard folder (``shard-0000`` holds indices 0-99)."""
GENERATOR_VERSION = 1


class Stages(Protocol):
    """Runs one named pipeline stage (``grounding``, ``keyframe``, ``inbetween``) on a stage input."""

    def run(self, name: str, inp: StageInput) -> dict[str, Any]: ...


class PipelineStages:
    """The product's own stages, in-process (models load on first use and stay loaded)."""

    def run(self, name: str, inp: StageInput) -> dict[str, Any]:
        from favor.pipeline import get_stage

        return get_stage(name)(inp)


Checker = Callable[[Scene, Motion], dict[str, dict[str, Any]]]
"""``(scene, motion) -> {check: {"passed", "reason", ...}}``, as :func:`favor.motion.bounds.check_motion`."""


@dataclass
class SampleConfig:
    """How samples are made (the same for every sample of a run)."""

    fps: int = 30
    dtype: type = np.float32
    clutter: bool = True
    paraphrase_p: float = 0.7
    paraphraser: Paraphraser | None = None
    stages: Stages = field(default_factory=PipelineStages)
    checker: Checker | None = None
    """``None``: :func:`favor.motion.bounds.check_motion`; a callable replaces it."""


@dataclass
class SampleResult:
    """What became of one sample index (``problem`` is a problem type when it failed)."""

    index: int
    name: str
    ok: bool
    path: str | None = None
    problem: str | None = None
    detail: str | None = None
    relation: str | None = None
    seconds: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items()}


def sample_path(out_dir: Path, seed: int, index: int) -> Path:
    """``DIR/shard-XXXX/synth-sS-IIIIII.npz``."""
    return Path(out_dir) / f"shard-{index // SHARD_SIZE:04d}" / f"{sample_name(seed, index)}.npz"


def make_plan(rng: np.random.Generator, name: str) -> ScenePlan:
    """A settled, reachable scene and its task (up to :data:`LAYOUT_TRIES` layouts; the last problem raised)."""
    last: FavorError | None = None
    for _ in range(LAYOUT_TRIES):
        try:
            plan = random_layout(rng, name)
            settled, _ = settle_scene(plan.scene)
            plan = ScenePlan(settled, plan.task)
            if not is_reachable(plan):
                raise FavorError("unreachable", f"no standing spot reaches {plan.task.object}")
            return plan
        except FavorError as e:
            last = e
    if last is None:  # pragma: no cover - LAYOUT_TRIES >= 1
        raise FavorError("scene-generation-failed", "no layout tried")
    raise last


def _check_grounding(plan: ScenePlan, grounding: dict[str, Any]) -> dict[str, Any]:
    steps = grounding.get("steps") or []
    t = plan.task
    if len(steps) != 1:
        raise FavorError("grounding-mismatch", f"grounding found {len(steps)} steps, the task has 1")
    s = steps[0]
    want = (t.object, t.relation, t.region) if t.relation == "at" else (t.object, t.relation, t.reference)
    got = (
        (s["object"], s["relation"], s.get("region"))
        if t.relation == "at"
        else (s["object"], s["relation"], s.get("reference"))
    )
    if got != want:
        raise FavorError("grounding-mismatch", f"grounding read {got}, the task is {want}")
    return s


def _clutter(plan: ScenePlan, step: dict[str, Any], rng: np.random.Generator) -> tuple[dict, dict[str, Any]]:
    res = enrich(plan.scene, plan.task.object, step["target_pose"]["position"], rng)
    info: dict[str, Any] = {"free_cells": res.free_cells, "filled_cells": res.filled_cells, "added": res.added}
    if not res.added:
        return plan.scene, info
    try:
        settled, _ = settle_scene(res.scene)
    except FavorError as e:
        info.update(added=[], dropped=e.detail)
        return plan.scene, info
    return settled, info


def clutter_distance_m(scene_doc: dict, motion: Motion, moved: str, added: list[str]) -> float | None:
    """Closest horizontal approach (metres) of the moved object's origin to a clutter object's origin."""
    if not added or moved not in motion.objects:
        return None
    path = np.asarray(motion.objects[moved].position)[:, :2]
    where = {o["id"]: np.asarray(o["position"][:2]) for o in scene_doc["objects"] if o["id"] in added}
    return round(float(min(np.linalg.norm(path - xy, axis=1).min() for xy in where.values())), 4)


def _quality(scene: Scene, motion: Motion, checker: Checker | None) -> None:
    if checker is None:
        from favor.motion.bounds import check_motion

        checker = check_motion
    checks = checker(scene, motion)
    failed = [name for name, c in checks.items() if not c["passed"]]
    if failed:
        reasons = "; ".join(f"{n}: {checks[n].get('reason')}" for n in failed)
        raise FavorError(f"quality-{failed[0].replace('_', '-')}", reasons)


def generate_sample(seed: int, index: int, out_dir: Path, config: SampleConfig | None = None) -> SampleResult:
    """Make sample ``index`` of run ``seed`` and write it under ``out_dir`` (see the module docstring)."""
    cfg = config or SampleConfig()
    name = sample_name(seed, index)
    result = SampleResult(index, name, ok=False)
    timings = result.seconds
    rng = np.random.default_rng([seed, index])
    t = time.perf_counter()

    def lap(key: str) -> None:
        nonlocal t
        now = time.perf_counter()
        timings[key] = round(now - t, 4)
        t = now

    try:
        plan = make_plan(rng, name)
        result.relation = plan.task.relation
        lap("scene")
        instruction = make_instruction(plan, rng, cfg.paraphraser, cfg.paraphrase_p)
        options = Options(fps=cfg.fps, seed=index % 2**31)
        inp = StageInput(plan.model, instruction.text, options, job_id=name)
        grounding = cfg.stages.run("grounding", inp)
        step = _check_grounding(plan, grounding["grounding"])
        target = object_centre(plan, plan.task.object, step["target_pose"]["position"])
        if not reaches(plan.model, [object_centre(plan, plan.task.object), target]):
            # the keyframe stage's own test, made before its optimizer spends tens of seconds
            raise FavorError("unreachable", "no standing spot reaches both the object and its target")
        lap("grounding")
        scene_doc, clutter = _clutter(plan, step, rng) if cfg.clutter else (plan.scene, {})
        scene = Scene.model_validate(scene_doc)
        lap("clutter")
        inp = StageInput(scene, instruction.text, options, job_id=name, previous={"grounding": grounding})
        inp.previous["keyframe"] = cfg.stages.run("keyframe", inp)
        lap("keyframe")
        inp.previous["inbetween"] = cfg.stages.run("inbetween", inp)
        motion = Motion.model_validate(inp.previous["inbetween"]["motion"])
        lap("inbetween")
        _quality(scene, motion, cfg.checker)
        lap("checks")
        if clutter.get("added"):
            clutter["closest_approach_m"] = clutter_distance_m(scene_doc, motion, plan.task.object, clutter["added"])
        generator = {
            "version": GENERATOR_VERSION, "seed": seed, "index": index, "task": asdict(plan.task),
            "template": instruction.template, "paraphrase": instruction.paraphrase, "clutter": clutter,
        }  # fmt: skip
        record = record_from_motion(motion, scene_doc, instruction.text, name, source="synthetic", generator=generator)
        path = sample_path(out_dir, seed, index)
        write_json_atomic(path.with_suffix(".scene.json"), scene_doc)
        write_sequence(path, record, dtype=cfg.dtype)
        lap("write")
        result.ok, result.path = True, str(path)
    except FavorError as e:
        result.problem, result.detail = e.type, e.detail
    except Exception as e:
        # a bug or a numerical failure deep in a stage: counted and logged, never fatal to a long run
        result.problem, result.detail = "internal-error", f"{type(e).__name__}: {e}"
    return result


def load_failures(path: Path) -> dict[int, dict[str, Any]]:
    """The failures logged in ``failures.jsonl`` by index (bad lines are ignored)."""
    out: dict[int, dict[str, Any]] = {}
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            doc = json.loads(line)
            out[int(doc["index"])] = doc
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
    return out
