"""The ``knet`` keyframe engine: the cVAE's samples, scored, the best refined by the optimizer's phases.

Per step, from the first ranked standing spot (:func:`favor.keyframes.solve._spots_for`):

1. **Decode**: the grasp problem (object where it stands) and the place problem (object at its
   target pose), K samples each (``options.knet.samples``, default ``settings.knet_samples``), in
   one batch through the runtime (:class:`favor.knet.runtime.KnetRuntime`, onnxruntime).  ``seed``
   picks the latents (``runtime.latents(seed, K)``: seed 0 holds the mode, other seeds others).
   Left hands are mirrored by the features (:mod:`favor.knet.features`).
2. **Score** every sample at once (:func:`score_grasps`): the nearest hand vertex's gap to the
   object, hand and forearm depth inside it, body depth inside the static objects, palm centre to
   the surface, joint limits and the soles off the stance, weighted like the optimizer's terms.
3. **Refine** the best grasp with eq. 1-4 for a small fixed budget
   (:func:`favor.keyframes.optimize.refine_grasp`: lift out, Adam with L_reg to the network's
   pose, then the closing phase).
4. **Place**: the decoded place samples (and the refined grasp itself) get the grasp's hand pose,
   are scored on the wrist's misfit to the pose that carries the object rigidly
   (:func:`score_places`), and the best follows the wrist there
   (:func:`favor.keyframes.optimize.follow_wrist`).
5. **Gates** (:func:`gate_failures`): hand-object > 5 mm, SIV > 2 cm^3, static penetration > 5 mm or a
   place wrist more than ``options.solve.place_miss_mm`` off its held pose fall back to the
   full optimizer (:func:`favor.keyframes.solve.solve_step`), reported as ``fallback``.

``StepKeyframes.extra`` holds the seconds of each part (``knet_decode_s``, ``knet_score_s``,
``knet_refine_s``, ``knet_place_s``, ``knet_gate_s``, ``fallback_s``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol

import numpy as np
import torch

from favor.body import BodyModel, BodyOutput, BodyParams
from favor.body.limits import absolute_full_pose
from favor.geometry.primitives import world_mesh
from favor.geometry.sdf import PrimitiveSet
from favor.geometry.transforms import T_from_pose, invert_T
from favor.keyframes.config import KeyframeOptions, KnetOptions
from favor.keyframes.engines import KeyframeEngine, register_engine
from favor.keyframes.evaluate_metrics import KeyframeMetrics, measure
from favor.keyframes.grasp_choice import grasp_candidates
from favor.keyframes.losses import SdfFn
from favor.keyframes.mirror import SagittalMirror
from favor.keyframes.optimize import (
    HandFrame,
    Scenery,
    Solution,
    VertexRows,
    follow_wrist,
    refine_grasp,
    start_params,
    wrist_pose,
)
from favor.keyframes.solve import (
    StepKeyframes,
    _centre,
    _contact_targets,
    _posed,
    moved_to,
    object_sdf,
    solve_step,
    step_problem,
    step_spots,
    within_wrist_range,
)
from favor.keyframes.standing import StandingSpot, unreachable

if TYPE_CHECKING:
    from favor.schemas.motion import GroundingStep
    from favor.schemas.scene import Scene, SceneObject


class Decoder(Protocol):
    """What the engine needs of :class:`favor.knet.runtime.KnetRuntime`."""

    def sample(self, conditions: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``(N, CONDITION_DIM)`` conditions and ``(N, LATENT_DIM)`` latents -> ``(N, POSE_DIM)`` poses."""
        ...

    def latents(self, seed: int, k: int) -> np.ndarray:
        """``(k, LATENT_DIM)`` latents of ``seed`` (seed 0: the mode first)."""
        ...


def load_default_runtime() -> Decoder:
    """The weights of the ``knet_weights`` setting, else the shipped ones, loaded once per process
    (:meth:`favor.knet.runtime.KnetRuntime.load`; ``model-unavailable`` when they are missing)."""
    from favor.knet.runtime import KnetRuntime

    return KnetRuntime.load()


@dataclass(frozen=True)
class Scores:
    """Per-sample score parts of a batch (``(K,)`` tensors, units in the names) and their weighted sum."""

    total: torch.Tensor
    parts: dict[str, torch.Tensor]


def _static_depth(points: torch.Tensor, obstacles: SdfFn | None, margin_m: float) -> torch.Tensor:
    """``(K, P, 3)`` -> ``(K,)`` summed depth (metres) of the points inside the obstacles (with ``margin_m``)."""
    if obstacles is None or (isinstance(obstacles, PrimitiveSet) and len(obstacles) == 0):
        return torch.zeros(points.shape[0], dtype=points.dtype)
    k, p, _ = points.shape
    sdf = obstacles(points.reshape(-1, 3)).reshape(k, p)
    return torch.relu(margin_m - sdf).sum(dim=1)


def _common(
    model: BodyModel, params: BodyParams, soles: torch.Tensor, soles_ref: torch.Tensor
) -> dict[str, torch.Tensor]:
    excess = model.joint_limits.excess(absolute_full_pose(params, model.hand_mean)).sum(dim=(1, 2))
    return {"joint_limits": excess, "feet": (soles - soles_ref[None]).square().sum(dim=(1, 2))}


def score_grasps(
    model: BodyModel,
    params: BodyParams,
    side: str,
    sdf: SdfFn,
    obstacles: SdfFn | None,
    soles_ref: torch.Tensor,
    options: KeyframeOptions,
    carry: tuple[np.ndarray, torch.Tensor, torch.Tensor] | None = None,
) -> Scores:
    """Cheap batched terms of ``K`` grasp samples (``params`` batch K): lower is better.

    ``gap`` (m, the nearest hand vertex outside the object; 0 touching or inside), ``penetration``
    (m, summed depth of the hand and forearm vertices inside it), ``collision`` (m, summed depth of
    the collision vertices in the static objects), ``palm`` (m, the palm centre's distance to the
    surface), ``joint_limits`` (rad), ``feet`` (m^2), weighted by the optimizer's
    ``touch`` / ``penetration`` / ``collision`` / ``palm`` / ``joint_limits`` / ``feet``.  Only the vertex
    sets these read are skinned.

    ``carry``: ``(T_carry (4, 4), place wrist positions (J, 3), rotations (J, 3, 3))``, the object's move and
    the decoded place samples' wrists: ``carry`` (the wrist term's units) is how far the sample's wrist, moved
    rigidly with the object, ends from the nearest place sample's (``wrist`` / ``wrist_rotation`` weights) —
    a grasp that no natural place pose can hold (a turn past the wrist's range) scores worse.
    """
    w = options.weights
    hand = HandFrame.of(model, side)
    regions = model.regions
    skinned = VertexRows.union(hand.vertices, hand.forearm, hand.palm, regions.collision_vertices, regions.soles)
    with torch.no_grad():
        V = skinned.pose(model, params).vertices
        k = V.shape[0]

        def rows(ids: np.ndarray | torch.Tensor) -> torch.Tensor:
            return V[:, skinned.rows(ids)]

        hand_sdf = sdf(rows(hand.vertices).reshape(-1, 3)).reshape(k, -1)
        forearm_sdf = sdf(rows(hand.forearm).reshape(-1, 3)).reshape(k, -1)
        parts = {
            "gap": hand_sdf.min(dim=1).values.clamp(min=0.0),
            "penetration": torch.relu(-hand_sdf).sum(dim=1) + torch.relu(-forearm_sdf).sum(dim=1),
            "collision": _static_depth(rows(regions.collision_vertices), obstacles, options.knet.collision_margin_m),
            "palm": sdf(rows(hand.palm).mean(dim=1)).abs(),
            **_common(model, params, rows(regions.soles), soles_ref),
        }
        if carry is not None:
            parts["carry"] = _carry_misfit(model, skinned.pose(model, params), side, carry, options)
    total = (
        w.touch * parts["gap"].square()
        + w.penetration * parts["penetration"]
        + w.collision * parts["collision"]
        + w.palm * parts["palm"].square()
        + w.joint_limits * parts["joint_limits"]
        + w.feet * parts["feet"]
        + parts.get("carry", torch.zeros_like(parts["gap"]))
    )
    return Scores(total, parts)


def _carry_misfit(
    model: BodyModel,
    out: BodyOutput,
    side: str,
    carry: tuple[np.ndarray, torch.Tensor, torch.Tensor],
    options: KeyframeOptions,
) -> torch.Tensor:
    """``(K,)`` weighted misfit of each grasp's carried wrist to the nearest place sample's wrist."""
    T, p_place, R_place = carry
    w = options.weights
    j = HandFrame.of(model, side).wrist
    R = torch.as_tensor(T[:3, :3], dtype=torch.float32)
    t = torch.as_tensor(T[:3, 3], dtype=torch.float32)
    p = out.joints[:, j] @ R.T + t
    Rg = R @ out.joint_rotmats[:, j]
    d2 = (p[:, None] - p_place[None]).square().sum(dim=-1)
    rot = (Rg[:, None] - R_place[None]).square().sum(dim=(-1, -2))
    return (w.wrist * d2 + w.wrist_rotation * rot).min(dim=1).values


def score_places(
    model: BodyModel,
    params: BodyParams,
    side: str,
    T_world_wrist: np.ndarray,
    obstacles: SdfFn | None,
    soles_ref: torch.Tensor,
    options: KeyframeOptions,
) -> Scores:
    """Cheap batched terms of ``K`` place samples: ``wrist`` (m, the wrist joint to its held pose),
    ``wrist_rotation`` (squared Frobenius misfit), ``collision``, ``joint_limits``, ``feet``."""
    w = options.weights
    j = HandFrame.of(model, side).wrist
    R_t = torch.as_tensor(T_world_wrist[:3, :3], dtype=torch.float32)
    p_t = torch.as_tensor(T_world_wrist[:3, 3], dtype=torch.float32)
    regions = model.regions
    skinned = VertexRows.union(regions.collision_vertices, regions.soles)
    with torch.no_grad():
        out = skinned.pose(model, params)
        parts = {
            "wrist": (out.joints[:, j] - p_t).norm(dim=1),
            "wrist_rotation": (out.joint_rotmats[:, j] - R_t).square().sum(dim=(1, 2)),
            "collision": _static_depth(
                out.vertices[:, skinned.rows(regions.collision_vertices)], obstacles, options.knet.collision_margin_m
            ),
            **_common(model, params, out.vertices[:, skinned.rows(regions.soles)], soles_ref),
        }
    total = (
        w.wrist * parts["wrist"].square()
        + w.wrist_rotation * parts["wrist_rotation"]
        + w.collision * parts["collision"]
        + w.joint_limits * parts["joint_limits"]
        + w.feet * parts["feet"]
    )
    return Scores(total, parts)


def gate_failures(metrics: KeyframeMetrics, place: Solution, options: KeyframeOptions) -> list[str]:
    """Why refined keyframes cannot stand (empty: they pass)."""
    out = []
    knet = options.knet
    if not metrics.hand_object_distance_mm <= knet.hand_object_gate_mm:
        out.append(f"hand-object {metrics.hand_object_distance_mm:.1f} mm")
    if not metrics.siv_cm3 <= knet.siv_gate_cm3:
        out.append(f"SIV {metrics.siv_cm3:.2f} cm^3")
    if not metrics.static_penetration_mm <= knet.static_gate_mm:
        out.append(f"static penetration {metrics.static_penetration_mm:.1f} mm")
    miss = place.terms.get("place_position_mm", 0.0)
    if not miss < options.solve.place_miss_mm:
        out.append(f"place wrist {miss:.1f} mm off")
    return out


def _refined(knet: KnetOptions) -> Callable[[dict[str, torch.Tensor]], bool]:
    """The refine's early stop: the hand on the object, not in it, the body out of the static objects."""
    return lambda terms: (
        float(terms["touch"].detach()) < knet.refined_gap_m**2
        and float(terms["penetration"].detach()) < knet.refined_depth_m
        and float(terms["collision"].detach()) == 0.0
    )


def approach_of(obj: SceneObject, spot: StandingSpot, hand: str, T_carry: np.ndarray, options: KeyframeOptions) -> str:
    """The grasp plan's type as the optimizer plans it (right-handed; a left problem mirrored first)."""
    mirrored = obj
    if hand != "right":
        mirror = SagittalMirror(spot)
        mirrored = _posed(obj, mirror.pose(T_from_pose(obj.position, obj.rotation)))
        T_carry = mirror.M @ T_carry @ mirror.M
    turned = T_carry if options.split_turn else None
    return grasp_candidates(mirrored, spot.shoulder("right"), "right", options.seed, 1, turned, config=options.grasp)[
        0
    ].type


def _with_hand(params: BodyParams, side: str, hand_pose: torch.Tensor) -> BodyParams:
    field = f"{side}_hand_pose"
    out = params.detach().clone()
    getattr(out, field).copy_(hand_pose.expand_as(getattr(out, field)))
    return out


@register_engine("knet")
class KnetEngine(KeyframeEngine):
    """Learned keyframes (see the module docstring).  ``runtime``: the decoder (default: the shipped
    weights, :func:`load_default_runtime`, loaded on first use and kept)."""

    def __init__(self, runtime: Decoder | None = None) -> None:
        self._runtime = runtime
        self._lock = threading.Lock()

    @property
    def runtime(self) -> Decoder:
        with self._lock:
            if self._runtime is None:
                self._runtime = load_default_runtime()
            return self._runtime

    def solve_step(
        self,
        model: BodyModel,
        scene: Scene,
        step: GroundingStep,
        options: KeyframeOptions,
        betas: torch.Tensor | None = None,
        previous_spot: StandingSpot | None = None,
    ) -> StepKeyframes:
        runtime = self.runtime  # a missing model fails the request (model-unavailable), not a fallback
        obj, posed_scene, T_start, T_target = step_problem(scene, step)
        # no single spot reaching both, the first pair grasps from one, carries the object over and places there
        spots = step_spots(posed_scene, obj, T_target, options, previous_spot)
        if not spots:
            raise unreachable("no standing spot reaches the object")
        spot, hand, place_spot = spots[0]
        t0 = time.perf_counter()
        result = self._solve(
            runtime, model, posed_scene, step, obj, spot, hand, betas, options, T_start, T_target, place_spot
        )
        # a place past the wrist's range: turned the other way, then the other hand, as the optimizer does
        result, tried = within_wrist_range(
            result, obj, T_start, T_target, options,
            lambda h, T: self._solve(runtime, model, posed_scene, step, obj, spot, h, betas, options, T_start, T,
                                     place_spot),
        )  # fmt: skip
        result.extra |= {f"knet_{k}": v for k, v in tried.items()}
        failures = gate_failures(result.metrics, result.place_solution, options)
        if not failures or not options.knet.fallback:
            return result
        spent = time.perf_counter() - t0
        t1 = time.perf_counter()
        fallback = solve_step(model, scene, step, options, betas, previous_spot)
        fallback.extra |= {k: v for k, v in result.extra.items() if k.startswith("knet_")}
        fallback.extra["fallback_s"] = time.perf_counter() - t1
        # what the keyframes cost: the engine's try and the optimizer's solve
        fallback.grasp_solution.seconds += result.grasp_solution.seconds
        fallback.place_solution.seconds += spent - result.grasp_solution.seconds
        fallback.engine, fallback.fallback, fallback.requested = "optimize", True, self.name
        fallback.gate_failures = tuple(failures)
        return fallback

    def _solve(
        self,
        runtime: Decoder,
        model: BodyModel,
        scene: Scene,
        step: GroundingStep,
        obj: SceneObject,
        spot: StandingSpot,
        hand: str,
        betas: torch.Tensor | None,
        options: KeyframeOptions,
        T_start: np.ndarray,
        T_target: np.ndarray,
        place_spot: StandingSpot | None = None,
    ) -> StepKeyframes:
        """One step's keyframes from ``spot``; the place from ``place_spot`` when the object is carried there."""
        from favor.knet.features import KeyframeProblem, condition, decode
        from favor.settings import get_settings

        k = options.knet.samples or get_settings().knet_samples
        betas_np = None if betas is None else betas.detach().double().numpy()
        T_carry = T_target @ invert_T(T_start)
        t0 = time.perf_counter()
        approach = approach_of(obj, spot, hand, T_carry, options)
        grasp_problem = KeyframeProblem(obj, T_start, spot, hand, betas_np, approach)
        place_problem = KeyframeProblem(obj, T_target, place_spot or spot, hand, betas_np, approach)
        conditions = np.stack([condition(grasp_problem), condition(place_problem)]).repeat(k, axis=0)
        z = np.asarray(runtime.latents(options.seed, k), dtype=np.float32)
        poses = np.asarray(runtime.sample(conditions, np.concatenate([z, z])), dtype=np.float32)
        grasps, places = decode(model, grasp_problem, poses[:k]), decode(model, place_problem, poses[k:])
        t_decode = time.perf_counter() - t0

        t0 = time.perf_counter()
        rest = start_params(model, spot, betas)
        place_rest = rest if place_spot is None else start_params(model, place_spot, betas)
        with torch.no_grad():
            soles_ref = model(rest).vertices[0, torch.as_tensor(model.regions.soles)]
            place_soles = model(place_rest).vertices[0, torch.as_tensor(model.regions.soles)]
        sdf = object_sdf(obj, grasp_type=approach, config=options.solve)
        obstacles = PrimitiveSet.from_scene(scene, exclude=[obj.id])
        j = HandFrame.of(model, hand).wrist
        with torch.no_grad():
            placed = model.forward_vertices(places, model.regions.soles)
        carry = (T_carry, placed.joints[:, j], placed.joint_rotmats[:, j])
        scores = score_grasps(model, grasps, hand, sdf, obstacles, soles_ref, options, carry)
        order = [int(i) for i in torch.argsort(scores.total)]
        points = _contact_targets(obj, world_mesh(obj), sdf, approach, options)
        gaze = torch.as_tensor(_centre(obj), dtype=torch.float32)
        scenery = Scenery(obstacles, gaze, torch.as_tensor(T_carry, dtype=torch.float32))
        target_centre = torch.as_tensor(_centre(_posed(obj, T_target)), dtype=torch.float32)
        t_score = time.perf_counter() - t0
        knet = options.knet
        budget = replace(
            options, max_iters=knet.refine_iters, min_iters=min(knet.refine_min_iters, knet.refine_iters),
            lr=knet.refine_lr,
        )  # fmt: skip
        hand_field = f"{hand}_hand_pose"
        t_refine = t_place = t_gate = 0.0
        tries = 0
        for best in order[: max(knet.attempts, 1)]:
            # the best-scored sample, then (when its refined keyframes fail the gates) the next
            tries += 1
            t0 = time.perf_counter()
            start = grasps.index(best)
            with torch.no_grad():
                centre, normal, axis = HandFrame.of(model, hand).palm_pose(model(start))
            grasp = refine_grasp(
                model, rest, start, [centre, normal, axis], sdf, points, scenery,
                getattr(start, hand_field)[0].detach(), budget, hand, reference=start, whole_body=True,
                done=_refined(knet),
            )  # fmt: skip
            grasp.candidate = best
            grasp.terms["knet_sample_score"] = float(scores.total[best])
            t_refine += time.perf_counter() - t0

            t0 = time.perf_counter()
            T_wrist = T_target @ invert_T(T_start) @ wrist_pose(model, grasp.params, hand)
            held = getattr(grasp.params, hand_field)
            held_pose = grasp.params.detach().clone()
            if place_spot is not None:  # the grasp pose carried over to the place spot
                held_pose = moved_to(model, held_pose, spot, place_spot)
            candidates = BodyParams.cat([_with_hand(places, hand, held), held_pose])
            place_scores = score_places(model, candidates, hand, T_wrist, obstacles, place_soles, options)
            chosen = int(torch.argmin(place_scores.total))
            # the hand pose is the grasp's, the wrist rotation set exactly: the object moves rigidly with the hand
            place = follow_wrist(
                model, place_rest, candidates.index(chosen), T_wrist, Scenery(obstacles, target_centre), options, hand
            )
            place.candidate = chosen
            t_place += time.perf_counter() - t0

            t0 = time.perf_counter()
            metrics = measure(model, scene, obj, T_target, rest, grasp.params, place.params, hand, place_rest)
            t_gate += time.perf_counter() - t0
            if not gate_failures(metrics, place, options):
                break
        # the decode made both keyframes: half its time is each one's
        grasp.seconds = t_decode / 2 + t_score + t_refine
        place.seconds = t_decode / 2 + t_place
        extra = {
            "knet_decode_s": t_decode, "knet_score_s": t_score, "knet_refine_s": t_refine,
            "knet_place_s": t_place, "knet_gate_s": t_gate, "knet_samples": float(k),
            "knet_place_from_grasp": float(chosen == k), "knet_attempts": float(tries),
        }  # fmt: skip
        return StepKeyframes(
            step.object, hand, spot, approach, rest, grasp.params, place.params, T_start, T_target, grasp, place,
            metrics, extra, engine=self.name, place_spot=place_spot,
        )  # fmt: skip
