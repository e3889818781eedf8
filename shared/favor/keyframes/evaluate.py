"""Evaluation of the keyframe optimizer on generated object/pose configurations (issue 4's test set).

:func:`generate_configurations` draws tables of random size and height with one graspable object
(primitives and the asset library) at a random reachable spot and a random target on the same
table; :func:`evaluate` solves each and :class:`EvalReport` summarizes CR, SIV, penetration,
feet, hand-object distance, time per keyframe (p50 / p95) and iterations; :func:`diversity`
measures APD over seeds (whole body, metres); :func:`evaluate_keyframes` is ``favor eval keyframes``,
for either keyframe engine (``KeyframeOptions.engine``: ``optimize`` or ``knet``, with its fallback rate).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch

from favor.body import BodyModel, get_body_model
from favor.errors import FavorError
from favor.geometry.assets import SPECS
from favor.keyframes.config import KeyframeOptions
from favor.keyframes.solve import StepKeyframes, grasp_keyframes
from favor.metrics import average_pairwise_distance
from favor.schemas.motion import Grounding
from favor.schemas.scene import Scene

MAX_OBJECT_EXTENT = 0.3
"""Assets larger than this (metres, any side) are left out: one hand does not grasp them."""


@dataclass(frozen=True)
class Configuration:
    """One generated case: a scene, the step to solve, and a label for reports."""

    scene: Scene
    grounding: Grounding
    label: str


def _graspable_assets() -> list[str]:
    return sorted(s.name for s in SPECS.values() if s.graspable and max(s.size) <= MAX_OBJECT_EXTENT)


def _shape(rng: np.random.Generator, assets: list[str]) -> tuple[dict, str]:
    kind = rng.choice(["asset", "asset", "cylinder", "box", "sphere"])
    if kind == "asset":
        name = str(rng.choice(assets))
        return {"type": "asset", "name": name}, name
    if kind == "cylinder":
        return {
            "type": "cylinder",
            "radius": float(rng.uniform(0.03, 0.05)),
            "height": float(rng.uniform(0.08, 0.3)),
        }, "cylinder"
    if kind == "box":
        size = [float(rng.uniform(0.04, 0.2)), float(rng.uniform(0.04, 0.2)), float(rng.uniform(0.02, 0.2))]
        return {"type": "box", "size": size}, "box"
    return {"type": "sphere", "radius": float(rng.uniform(0.03, 0.05))}, "sphere"


def generate_configurations(count: int, seed: int = 0) -> list[Configuration]:
    """``count`` deterministic configurations (table, object, start and target pose)."""
    rng = np.random.default_rng(seed)
    assets = _graspable_assets()
    out = []
    for i in range(count):
        sx, sy, h = float(rng.uniform(1.0, 1.6)), float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.7, 0.95))
        shape, label = _shape(rng, assets)
        # near half of the table, seen from the -y side; the target elsewhere on that half
        x0, y0 = float(rng.uniform(-0.35, 0.35)), -sy / 2 + float(rng.uniform(0.12, 0.35))
        for _ in range(20):
            x1, y1 = float(rng.uniform(-0.35, 0.35)), -sy / 2 + float(rng.uniform(0.12, 0.35))
            if math.hypot(x1 - x0, y1 - y0) > 0.2:
                break
        yaw0, yaw1 = float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(-math.pi, math.pi))
        q0 = [math.cos(yaw0 / 2), 0.0, 0.0, math.sin(yaw0 / 2)]
        q1 = [math.cos(yaw1 / 2), 0.0, 0.0, math.sin(yaw1 / 2)]
        scene = Scene.model_validate({
            "schema": "favor.scene/v1", "name": f"gen-{seed}-{i}",
            "objects": [
                {"id": "table", "category": "table", "static": True, "shape": {"type": "box", "size": [sx, sy, h]},
                 "position": [0.0, 0.0, 0.0]},
                {"id": "item", "category": label, "shape": shape, "position": [x0, y0, h], "rotation": q0},
            ],
        })  # fmt: skip
        grounding = Grounding.model_validate({
            "program": "locate('item')",
            "steps": [{"object": "item", "relation": "on", "reference": "table",
                       "start_pose": {"position": [x0, y0, h], "rotation": q0},
                       "target_pose": {"position": [x1, y1, h], "rotation": q1}}],
        })  # fmt: skip
        out.append(Configuration(scene, grounding, label))
    return out


StepCallback = Callable[[int, Configuration, StepKeyframes], None]
"""``(configuration index, configuration, solved step)`` -> None."""


@dataclass
class EvalReport:
    """Summary over the solved configurations (units in the names)."""

    engine: str = "optimize"
    """The keyframe engine evaluated (``KeyframeOptions.engine``)."""
    configurations: int = 0
    solved: int = 0
    unreachable: int = 0
    contact_ratio: float = float("nan")
    siv_cm3_mean: float = float("nan")
    siv_cm3_max: float = float("nan")
    hand_object_distance_mm_mean: float = float("nan")
    hand_object_distance_share_within_5mm: float = float("nan")
    hand_penetration_mm_p95: float = float("nan")
    static_penetration_share_over_5mm: float = float("nan")
    feet_share_within_10mm: float = float("nan")
    place_contact_ratio: float = float("nan")
    seconds_per_keyframe_p50: float = float("nan")
    seconds_per_keyframe_p95: float = float("nan")
    iterations_p50: float = float("nan")
    iterations_p95: float = float("nan")
    contact_ratio_by_grasp: dict[str, float] = field(default_factory=dict)
    fallback_rate: float = float("nan")
    """Share of the solved steps whose engine failed its gates and fell back to the optimizer."""
    engine_seconds_p50: dict[str, float] = field(default_factory=dict)
    """Median seconds per step of each part an engine reports (the knet engine's ``knet_decode_s``,
    ``knet_score_s``, ``knet_refine_s``, ``knet_place_s``, ``knet_gate_s``; ``fallback_s`` over the fallbacks)."""
    apd_seeds: int = 0
    """Seeds per configuration of the diversity run (0: not measured)."""
    apd_configurations: int = 0
    apd_grasp_m_mean: float = float("nan")
    """Mean over configurations of the APD (paper: mean per-vertex distance over seed pairs) of the grasp keyframe."""
    apd_place_m_mean: float = float("nan")
    apd_contact_ratio: float = float("nan")
    """Contact ratio over every seeded solve of the diversity run (diversity must not cost contact)."""
    wall_seconds: float = 0.0

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def summarize(steps: list[StepKeyframes], configurations: int, unreachable: int, wall: float) -> EvalReport:
    r = EvalReport(configurations=configurations, solved=len(steps), unreachable=unreachable, wall_seconds=wall)
    if not steps:
        return r
    m = [s.metrics for s in steps]
    sols = [x for s in steps for x in (s.grasp_solution, s.place_solution)]
    secs = np.array([s.seconds for s in sols])
    iters = np.array([s.iterations for s in sols])
    hod = np.array([x.hand_object_distance_mm for x in m])
    siv = np.array([x.siv_cm3 for x in m])
    r.contact_ratio = float(np.mean([x.contact for x in m]))
    r.siv_cm3_mean, r.siv_cm3_max = float(siv.mean()), float(siv.max())
    r.hand_object_distance_mm_mean = float(hod.mean())
    r.hand_object_distance_share_within_5mm = float(np.mean(hod <= 5.0))
    r.hand_penetration_mm_p95 = float(np.quantile([x.hand_penetration_mm for x in m], 0.95))
    r.static_penetration_share_over_5mm = float(np.mean([x.static_penetration_mm > 5.0 for x in m]))
    r.feet_share_within_10mm = float(np.mean([x.feet_offset_mm <= 10.0 for x in m]))
    r.place_contact_ratio = float(np.mean([x.place_contact for x in m]))
    r.seconds_per_keyframe_p50, r.seconds_per_keyframe_p95 = float(np.median(secs)), float(np.quantile(secs, 0.95))
    r.iterations_p50, r.iterations_p95 = float(np.median(iters)), float(np.quantile(iters, 0.95))
    r.fallback_rate = float(np.mean([s.fallback for s in steps]))
    parts = sorted({k for s in steps for k in s.extra if k.endswith("_s")})
    r.engine_seconds_p50 = {k: float(np.median([s.extra[k] for s in steps if k in s.extra])) for k in parts}
    for kind in sorted({s.grasp_type for s in steps}):
        r.contact_ratio_by_grasp[kind] = float(np.mean([s.metrics.contact for s in steps if s.grasp_type == kind]))
    return r


def diversity(
    configurations: Iterable[Configuration],
    seeds: int,
    options: KeyframeOptions | None = None,
    model: BodyModel | None = None,
    time_budget_s: float | None = None,
) -> dict[str, float]:
    """APD of the grasp and place keyframes over ``seeds`` seeds (0 .. seeds-1) per configuration.

    Returns ``apd_grasp_m_mean``, ``apd_place_m_mean`` (metres, the mean over configurations),
    ``apd_contact_ratio`` (over all seeded solves) and ``apd_configurations``.
    """
    options = options or KeyframeOptions()
    model = model or get_body_model()
    t0 = time.perf_counter()
    grasp_apd, place_apd, contacts = [], [], []
    for config in configurations:
        if time_budget_s is not None and time.perf_counter() - t0 > time_budget_s:
            break
        grasps, places = [], []
        try:
            for k in range(seeds):
                step = grasp_keyframes(config.scene, config.grounding, replace(options, seed=k), model)[0]
                with torch.no_grad():
                    grasps.append(model(step.grasp).vertices[0].double().numpy())
                    places.append(model(step.place).vertices[0].double().numpy())
                contacts.append(step.metrics.contact)
        except FavorError as e:
            if e.type != "unreachable":
                raise
            continue
        grasp_apd.append(average_pairwise_distance(np.stack(grasps)))
        place_apd.append(average_pairwise_distance(np.stack(places)))
    nan = float("nan")
    return {
        "apd_configurations": len(grasp_apd),
        "apd_grasp_m_mean": float(np.mean(grasp_apd)) if grasp_apd else nan,
        "apd_place_m_mean": float(np.mean(place_apd)) if place_apd else nan,
        "apd_contact_ratio": float(np.mean(contacts)) if contacts else nan,
    }


def evaluate_keyframes(
    count: int = 200,
    seeds: int = 10,
    *,
    seed: int = 0,
    diversity_count: int = 20,
    options: KeyframeOptions | None = None,
    model: BodyModel | None = None,
    time_budget_s: float | None = None,
    on_step: StepCallback | None = None,
    first: int = 0,
) -> EvalReport:
    """What ``favor eval keyframes [--count N] [--seeds K]`` prints (``report.as_dict()``).

    ``count`` generated configurations (:func:`generate_configurations` with ``seed``) are solved
    once each for the quality and timing numbers; the first ``diversity_count`` of them are solved
    again with seeds ``0 .. seeds-1`` for APD (``seeds < 2`` skips the diversity run).
    ``time_budget_s`` bounds the quality run (the diversity run gets the same budget again).
    ``on_step(index, configuration, step)`` sees every solved step of the quality run.  ``first``
    skips the first configurations of the quality run (a run split over processes; the diversity
    run still takes the first ``diversity_count``).
    """
    options = options or KeyframeOptions()
    model = model or get_body_model()
    configs = generate_configurations(count, seed)
    report, _ = evaluate(configs[first:], options, model, time_budget_s, _offset(on_step, first))
    report.engine = options.engine
    if seeds >= 2 and diversity_count > 0:
        t0 = time.perf_counter()
        apd = diversity(configs[:diversity_count], seeds, options, model, time_budget_s)
        report.apd_seeds = seeds
        report.apd_configurations = int(apd["apd_configurations"])
        report.apd_grasp_m_mean = apd["apd_grasp_m_mean"]
        report.apd_place_m_mean = apd["apd_place_m_mean"]
        report.apd_contact_ratio = apd["apd_contact_ratio"]
        report.wall_seconds += time.perf_counter() - t0
    return report


def _offset(on_step: StepCallback | None, first: int) -> StepCallback | None:
    if on_step is None or first == 0:
        return on_step
    return lambda index, config, step: on_step(first + index, config, step)


def evaluate(
    configurations: Iterable[Configuration],
    options: KeyframeOptions | None = None,
    model: BodyModel | None = None,
    time_budget_s: float | None = None,
    on_step: StepCallback | None = None,
) -> tuple[EvalReport, list[StepKeyframes]]:
    """Solve every configuration (until ``time_budget_s`` runs out) and summarize.

    ``on_step(index, configuration, step)`` is called with every solved step (per-case reports).
    """
    model = model or get_body_model()
    t0 = time.perf_counter()
    steps: list[StepKeyframes] = []
    seen = unreachable = 0
    for index, config in enumerate(configurations):
        if time_budget_s is not None and time.perf_counter() - t0 > time_budget_s:
            break
        seen += 1
        try:
            solved = grasp_keyframes(config.scene, config.grounding, options, model)
        except FavorError as e:
            if e.type != "unreachable":
                raise
            unreachable += 1
            continue
        steps.extend(solved)
        for step in solved:
            if on_step is not None:
                on_step(index, config, step)
    return summarize(steps, seen, unreachable, time.perf_counter() - t0), steps
