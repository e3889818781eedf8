"""Keyframes of a grounding: for each step the start, grasp and place body poses.

:func:`grasp_keyframes` is the library entry point (the CLI, the keyframe worker and the
evaluation call it).  Per step: choose the standing spot and hand, plan the grasp from the
object's geometry, optimize the grasp keyframe, carry the object rigidly to the target with
the place keyframe, and measure the result.  Left hands are solved mirrored
(:mod:`favor.keyframes.mirror`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import torch

from favor.body import BodyModel, BodyParams, get_body_model
from favor.errors import FavorError
from favor.geometry import rotations
from favor.geometry.assets import asset_spec
from favor.geometry.primitives import shape_local_aabb, world_aabb, world_mesh
from favor.geometry.sdf import MeshSDF, PrimitiveSet, object_primitives
from favor.geometry.symmetry import least_turn, other_half_turn
from favor.geometry.transforms import T_from_pose, invert_T, pose_from_T
from favor.keyframes.config import KeyframeOptions, SolveConfig
from favor.keyframes.evaluate_metrics import KeyframeMetrics, measure
from favor.keyframes.grasp_choice import GraspPlan, grasp_candidates, preshape
from favor.keyframes.losses import SdfFn
from favor.keyframes.mirror import SagittalMirror
from favor.keyframes.optimize import (
    Scenery,
    Solution,
    close_contact,
    follow_wrist,
    solve_grasp,
    solve_place,
    start_params,
    wrist_pose,
)
from favor.keyframes.standing import StandingSpot, ranked_standing_spots, unreachable
from favor.schemas.motion import Grounding, GroundingStep, KeyframeProvenance
from favor.schemas.scene import Scene, SceneObject

if TYPE_CHECKING:
    import trimesh

    from favor.keyframes.engines import KeyframeEngine


@dataclass
class StepKeyframes:
    """The three keyframes of one grounding step (world frame, batch 1 each)."""

    object_id: str
    hand: str
    spot: StandingSpot
    grasp_type: str
    start: BodyParams
    grasp: BodyParams
    place: BodyParams
    T_world_object_start: np.ndarray
    T_world_object_target: np.ndarray
    grasp_solution: Solution
    place_solution: Solution
    metrics: KeyframeMetrics
    extra: dict[str, float] = field(default_factory=dict)
    """Engine-specific timings and counts (the ``knet`` engine's decode, scoring, refine, gate seconds)."""
    engine: str = "optimize"
    """The engine that made the keyframes (``optimize`` when another engine fell back to it)."""
    fallback: bool = False
    """The engine asked for (``requested``) failed its gates and the optimizer made the keyframes."""
    requested: str | None = None
    """The engine the options named, when it is not ``engine`` (a fallback)."""
    gate_failures: tuple[str, ...] = ()
    """Why the requested engine's keyframes failed its gates (a fallback), e.g. ``"SIV 2.40 cm^3"``."""
    place_spot: StandingSpot | None = None
    """Where the avatar stands for the place when it carries the object there from the grasp's ``spot``
    (no single spot reaches both, :func:`carry_spots`); None when it places from ``spot``."""

    @property
    def end_spot(self) -> StandingSpot:
        """Where the avatar stands when the step ends (the next step starts from there)."""
        return self.spot if self.place_spot is None else self.place_spot

    def provenance(self, step: int) -> list[KeyframeProvenance]:
        """The motion document's ``generator.keyframes`` entries of this step (grasp, place)."""
        return [
            KeyframeProvenance(
                step=step,
                kind=kind,
                engine=self.engine,
                fallback=self.fallback,
                iterations=max(int(sol.iterations), 0),
                ms=round(max(1e3 * sol.seconds, 0.0), 3),
            )
            for kind, sol in (("grasp", self.grasp_solution), ("place", self.place_solution))
        ]


def object_sdf(
    obj: SceneObject,
    mesh: trimesh.Trimesh | None = None,
    grasp_type: str | None = None,
    config: SolveConfig = SolveConfig(),
) -> SdfFn:
    """The SDF a grasping hand keeps out of: exact analytic for box / cylinder / sphere objects, the
    mesh SDF for meshes and assets (``mesh``, world frame, replaces the object's own), the convex
    hull's for an open container grasped from the side (:func:`grasp_shell`); exact within
    ``config.exact_within_m`` of the object."""
    if mesh is None and obj.shape.type in ("box", "cylinder", "sphere"):
        return PrimitiveSet(object_primitives(obj))
    mesh = world_mesh(obj) if mesh is None else mesh
    shell = grasp_shell(obj, grasp_type, config)
    return MeshSDF(mesh.convex_hull if shell else mesh, exact_within=config.exact_within_m)


def grasp_shell(obj: SceneObject, grasp_type: str | None, config: SolveConfig = SolveConfig()) -> bool:
    """Whether the hand grasps ``obj`` by its convex hull rather than its surface: an open container
    grasped from the side, or one narrower than ``config.hull_span_m`` (a glass, a cup, a mug) from above.

    Container walls are 2.5-6 mm thin, and inside a wall the SDF's gradient flips at the wall's
    middle: a palm pressed in that far is pushed on through the wall by every gradient step, and
    grasps ended stuck half a wall deep over the palm and the thumb (2.4-5 cm^3 of solid intersection:
    glasses from the side, a cup and a mug from above).  The hull's inside points out of the outer face
    everywhere.  Not for a wide container from above: the hull's cap over its opening is no surface,
    and a palm laid on it over a pot or a bowl ended 2-4 cm from anything real (the real surface lets
    the fingers reach the rim or the inside).
    """
    if obj.shape.type != "asset" or not asset_spec(obj.shape.name).is_container:
        return False
    lo, hi = shape_local_aabb(obj.shape)
    return grasp_type == "side" or float(min(hi[:2] - lo[:2])) <= config.hull_span_m


def _contact_targets(
    obj: SceneObject, mesh: trimesh.Trimesh, sdf: SdfFn, grasp_type: str, options: KeyframeOptions
) -> torch.Tensor:
    """eq. 2's object points: samples of the surface; of its outside only when the hand grasps the hull
    (the samples on a container's inner walls and floor lie inside it)."""
    points = torch.as_tensor(np.asarray(mesh.sample(options.object_samples, seed=options.seed)), dtype=torch.float32)
    if grasp_shell(obj, grasp_type, options.solve):
        points = points[sdf(points) > -options.solve.shell_depth_m]
    return points


def _posed(obj: SceneObject, T: np.ndarray) -> SceneObject:
    pos, quat = pose_from_T(T)
    return obj.model_copy(update={"position": pos.tolist(), "rotation": quat.tolist()})


def _centre(obj: SceneObject) -> np.ndarray:
    box = world_aabb(obj)
    return (box[0] + box[1]) / 2


def _solve_right(
    model: BodyModel,
    scene: Scene,
    obj: SceneObject,
    T_target: np.ndarray,
    spot: StandingSpot,
    betas: torch.Tensor | None,
    options: KeyframeOptions,
    mesh: trimesh.Trimesh | None = None,
    place_spot: StandingSpot | None = None,
) -> tuple[GraspPlan, BodyParams, Solution, Solution]:
    """Right-handed grasp and place for ``obj`` at its pose in ``scene``.

    ``mesh`` (world frame) replaces the object's own surface when given: the exact reflection of
    an asymmetric asset in the mirrored problem.  ``place_spot``: the place is solved standing there
    (the avatar carries the object over from ``spot``), starting from the grasp pose moved there
    rigidly (:func:`moved_to`).
    """
    T_obj = T_from_pose(obj.position, obj.rotation)
    T_carry = T_target @ invert_T(T_obj)
    surface = world_mesh(obj) if mesh is None else mesh
    obstacles = PrimitiveSet.from_scene(scene, exclude=[obj.id])
    rest = start_params(model, spot, betas)
    carry = torch.as_tensor(T_carry, dtype=torch.float32)
    hand_ids = torch.as_tensor(model.regions.right_hand.vertices)

    # the object's SDF and eq. 2's samples per grasp type: a turned and a plain grasp share them
    prepared: dict[str, tuple[SdfFn, torch.Tensor]] = {}

    def grasp_with(turned: bool, fraction: float = 0.5) -> tuple[list[GraspPlan], Solution, float]:
        plans = grasp_candidates(
            obj, spot.shoulder("right"), "right", options.seed, options.palm_candidates, T_carry if turned else None,
            fraction, options.grasp,
        )  # fmt: skip
        centre = torch.as_tensor(plans[0].object_centre, dtype=torch.float32)
        kind = plans[0].type
        if kind not in prepared:
            shell = object_sdf(obj, mesh, kind, options.solve)
            prepared[kind] = shell, _contact_targets(obj, surface, shell, kind, options)
        sdf, points = prepared[kind]
        solution = solve_grasp(
            model, rest, plans, sdf, points, Scenery(obstacles, centre, carry),
            preshape(plans[0].type, model.hand_mean, "right", options.grasp), options, "right",
        )  # fmt: skip
        with torch.no_grad():
            gap = float(sdf(model(solution.params).vertices[0, hand_ids]).min())
        return plans, solution, gap

    plans, grasp, gap = grasp_with(options.split_turn)
    fraction = 0.5 if options.split_turn else 0.0
    if options.split_turn and gap > options.solve.turned_miss_m:
        # the approach turned for the place could not be reached at the grasp: the plain one instead
        plain_plans, plain, plain_gap = grasp_with(False)
        if plain_gap < gap:
            plain.seconds += grasp.seconds
            plain.iterations += grasp.iterations
            plans, grasp, fraction = plain_plans, plain, 0.0

    place_rest = rest if place_spot is None else start_params(model, place_spot, betas)

    def place_for(plans: list[GraspPlan], grasp: Solution) -> tuple[GraspPlan, Solution]:
        plan = plans[grasp.candidate]
        T_object_wrist = invert_T(T_obj) @ wrist_pose(model, grasp.params, "right")
        target_centre = torch.as_tensor(
            T_target[:3, :3] @ (invert_T(T_obj)[:3, :3] @ plan.object_centre + invert_T(T_obj)[:3, 3])
            + T_target[:3, 3],
            dtype=torch.float32,
        )
        # standing elsewhere for the place, the avatar carries the object over: the grasp pose moved there rigidly
        place_from = grasp.params if place_spot is None else moved_to(model, grasp.params, spot, place_spot)
        place = solve_place(
            model, place_rest, place_from, T_target @ T_object_wrist, Scenery(obstacles, target_centre), options,
            "right",
        )  # fmt: skip
        return plan, place

    plan, place = place_for(plans, grasp)
    tried, extra_grasp_s, extra_place_s = 0, 0.0, 0.0
    if options.regrasp and place.terms.get("place_rotation_deg", 0.0) > options.regrasp_deg and _turns(T_carry):
        # the place leaves the wrist's range: the grasp is chosen for both keyframes, so grasp again with
        # the approach taking the whole turn, and keep the grasp whose place fits best
        for other in options.solve.regrasp_fractions:
            if other == fraction:
                continue
            tried += 1
            o_plans, o_grasp, o_gap = grasp_with(other > 0.0, other)
            if o_gap > options.solve.turned_miss_m:  # the hand does not reach the object with that approach
                extra_grasp_s += o_grasp.seconds
                continue
            o_plan, o_place = place_for(o_plans, o_grasp)
            if _place_fit(o_place, options) < _place_fit(place, options):
                (plan, grasp, place, fraction), (o_grasp, o_place) = (o_plan, o_grasp, o_place, other), (grasp, place)
            extra_grasp_s += o_grasp.seconds  # the solutions not kept still cost their time
            extra_place_s += o_place.seconds
            if place.terms.get("place_rotation_deg", 0.0) <= options.regrasp_deg:
                break
    grasp.seconds += extra_grasp_s
    place.seconds += extra_place_s
    place.terms["regrasps"] = float(tried)
    place.terms["grasp_twist_fraction"] = fraction
    return plan, rest, grasp, place


def _turns(T_carry: np.ndarray, min_deg: float = 1.0) -> bool:
    """Whether the carry turns the object about the vertical by more than ``min_deg``."""
    return abs(math.degrees(math.atan2(T_carry[1, 0], T_carry[0, 0]))) > min_deg


def _place_fit(place: Solution, options: KeyframeOptions) -> tuple[bool, bool, float]:
    """Order of place solutions for one step: clear of the static objects, on target, then the rotation
    misfit (the smaller position miss when both miss their target)."""
    t = place.terms
    miss = t.get("place_position_mm", 0.0)
    limit = options.solve.place_miss_mm
    return (
        t.get("place_collision_mm", 0.0) >= options.follow.clear_mm,
        miss >= limit,
        miss if miss >= limit else t.get("place_rotation_deg", 0.0),
    )


def moved_to(model: BodyModel, params: BodyParams, a: StandingSpot, b: StandingSpot) -> BodyParams:
    """``params`` (batch 1) moved rigidly on the floor from standing spot ``a`` to ``b``: the pose relative to
    the spot kept (turned by ``b.yaw - a.yaw`` about the vertical, the pelvis carried along)."""
    turn = b.yaw - a.yaw
    c, s_ = math.cos(turn), math.sin(turn)
    R = torch.tensor([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]], dtype=params.dtype)
    with torch.no_grad():
        pelvis = model(params).joints[0, 0].to(params.dtype)
    spot_a = torch.tensor([a.x, a.y, 0.0], dtype=params.dtype)
    spot_b = torch.tensor([b.x, b.y, 0.0], dtype=params.dtype)
    moved = R @ (pelvis - spot_a) + spot_b
    out = params.clone()
    with torch.no_grad():
        out.global_orient = rotations.rotmat_to_rotvec(R @ rotations.rotvec_to_rotmat(params.global_orient[0]))[
            None
        ].clone()
        out.transl = (params.transl + (moved - pelvis)[None]).clone()
    return out


def _settle_left(
    model: BodyModel,
    scene: Scene,
    obj: SceneObject,
    T_target: np.ndarray,
    start: BodyParams,
    grasp: BodyParams,
    place: BodyParams,
    options: KeyframeOptions,
    grasp_type: str,
    place_rest: BodyParams | None = None,
) -> tuple[BodyParams, Solution]:
    """Mirrored-back left-hand keyframes, finished in the original scene: (grasp, place solution).

    Joint mirroring of the body model is not exact to the millimetre (the skin is not perfectly
    symmetric), which is what contact is about: the closing phase runs again on the left hand,
    and the place follows the object rigidly from the settled grasp.
    """
    obstacles = PrimitiveSet.from_scene(scene, exclude=[obj.id])
    centre = torch.as_tensor(_centre(obj), dtype=torch.float32)
    if options.close_contact:
        sdf = object_sdf(obj, grasp_type=grasp_type, config=options.solve)
        grasp, _ = close_contact(model, start, grasp, sdf, Scenery(obstacles, centre), options, "left")
    T_obj = T_from_pose(obj.position, obj.rotation)
    T_wrist = T_target @ invert_T(T_obj) @ wrist_pose(model, grasp, "left")
    target_centre = torch.as_tensor(_centre(_posed(obj, T_target)), dtype=torch.float32)
    place = replace(place.clone(), left_hand_pose=grasp.left_hand_pose.clone())
    rest = start if place_rest is None else place_rest
    settled = follow_wrist(model, rest, place, T_wrist, Scenery(obstacles, target_centre), options, "left")
    return grasp, settled


def _spots_for(
    scene: Scene, obj: SceneObject, T_target: np.ndarray, options: KeyframeOptions, start: StandingSpot | None = None
) -> list[tuple[StandingSpot, str]]:
    grasp_point = _centre(obj)
    place_point = _centre(_posed(obj, T_target))
    return ranked_standing_spots(
        scene, [grasp_point, place_point], options.hand, options.reach, start=start, spots=options.spots
    )


def carry_spots(
    scene: Scene, obj: SceneObject, T_target: np.ndarray, options: KeyframeOptions, start: StandingSpot | None = None
) -> list[tuple[StandingSpot, StandingSpot, str]]:
    """(grasp spot, place spot, hand) for a step no single spot reaches, cheapest grasp spot first.

    The avatar grasps from a spot that reaches the object (ranked from where it stands, ``start``), carries it
    and places from the spot that reaches the target cheapest from there, with the same hand.  Raises
    ``unreachable`` when no spot reaches the object, or none reaches its target.
    """
    grasps = ranked_standing_spots(scene, [_centre(obj)], options.hand, options.reach, start=start, spots=options.spots)
    place_point = _centre(_posed(obj, T_target))
    out: list[tuple[StandingSpot, StandingSpot, str]] = []
    for spot, hand in grasps[: max(options.spot_attempts, 1)]:
        place, _ = ranked_standing_spots(scene, [place_point], hand, options.reach, start=spot, spots=options.spots)[0]
        out.append((spot, place, hand))
    return out


def _place_key(step: StepKeyframes, options: KeyframeOptions) -> tuple[bool, bool, bool, float]:
    """Order of a step's results: a grasp in contact with the object, then the place clear of the static
    objects, then holding the object, then the miss.  (A place that misses by less is no use when the
    hand never closed on the object: the motion would carry it without touching it.)"""
    terms = step.place_solution.terms
    miss = terms.get("place_position_mm", 0.0)
    return (
        not step.metrics.contact,
        terms.get("place_collision_mm", 0.0) >= options.follow.clear_mm,
        miss >= options.solve.place_miss_mm,
        miss,
    )


def _solve_at(
    model: BodyModel,
    scene: Scene,
    step: GroundingStep,
    obj: SceneObject,
    spot: StandingSpot,
    hand: str,
    betas: torch.Tensor | None,
    options: KeyframeOptions,
    T_target: np.ndarray,
    place_spot: StandingSpot | None = None,
) -> StepKeyframes:
    T_start = T_from_pose(step.start_pose.position, step.start_pose.rotation)
    place_rest = None if place_spot is None else start_params(model, place_spot, betas)
    if hand == "right":
        plan, rest, grasp, place = _solve_right(model, scene, obj, T_target, spot, betas, options, None, place_spot)
        start, g, p = rest, grasp.params, place.params
    else:
        mirror = SagittalMirror(spot)
        m_obj = _posed(obj, mirror.pose(T_start))
        m_scene = mirror.scene(scene)
        m_mesh = None if obj.shape.type in ("box", "cylinder", "sphere") else mirror.mesh(world_mesh(obj))
        m_place = None if place_spot is None else mirror.spot(place_spot)
        plan, rest, grasp, place = _solve_right(
            model, m_scene, m_obj, mirror.pose(T_target), spot, betas, options, m_mesh, m_place
        )
        start, g, p = (mirror.params(x, model) for x in (rest, grasp.params, place.params))
        t0 = time.perf_counter()
        g, settled = _settle_left(model, scene, obj, T_target, start, g, p, options, plan.type, place_rest)
        p = settled.params
        # the settle is part of the keyframes' cost: its closing to the grasp, its follow to the place
        closing_s = time.perf_counter() - t0 - settled.seconds
        grasp = replace(grasp, seconds=grasp.seconds + closing_s)
        place = replace(
            place,
            seconds=place.seconds + settled.seconds,
            iterations=place.iterations + settled.iterations,
            terms=place.terms | {k: v for k, v in settled.terms.items() if k.startswith("place_")},
        )
    metrics = measure(model, scene, obj, T_target, start, g, p, hand, place_rest)
    return StepKeyframes(
        step.object, hand, spot, plan.type, start, g, p, T_start, T_target, grasp, place, metrics, place_spot=place_spot
    )


def step_problem(scene: Scene, step: GroundingStep) -> tuple[SceneObject, Scene, np.ndarray, np.ndarray]:
    """``(object, scene, T_start, T_target)`` of a step: the object posed where the step starts (in the scene
    returned too) and its target turned least by the shape's symmetry (:func:`favor.geometry.symmetry.least_turn`)."""
    obj = scene.object(step.object)
    T_start = T_from_pose(step.start_pose.position, step.start_pose.rotation)
    T_target = least_turn(obj.shape, T_start, T_from_pose(step.target_pose.position, step.target_pose.rotation))
    obj = _posed(obj, T_start)
    scene = scene.model_copy(update={"objects": [obj if o.id == obj.id else o for o in scene.objects]})
    return obj, scene, T_start, T_target


def step_spots(
    scene: Scene,
    obj: SceneObject,
    T_target: np.ndarray,
    options: KeyframeOptions,
    previous_spot: StandingSpot | None = None,
) -> list[tuple[StandingSpot, str, StandingSpot | None]]:
    """``(spot, hand, place_spot)`` cheapest first: one spot for grasp and place (``place_spot`` None), or, when
    no single spot reaches both, a grasp spot and the spot the object is carried to (:func:`carry_spots`)."""
    try:
        return [(spot, hand, None) for spot, hand in _spots_for(scene, obj, T_target, options, previous_spot)]
    except FavorError as e:
        if e.type != "unreachable":
            raise
        return [(a, hand, b) for a, b, hand in carry_spots(scene, obj, T_target, options, previous_spot)]


def solve_step(
    model: BodyModel,
    scene: Scene,
    step: GroundingStep,
    options: KeyframeOptions,
    betas: torch.Tensor | None = None,
    previous_spot: StandingSpot | None = None,
) -> StepKeyframes:
    """The start, grasp and place keyframes of one step in ``scene`` (objects where the step starts).

    ``previous_spot``: where the avatar stands before the step (the previous step's spot); ``scene.human``
    when None (see :func:`favor.keyframes.standing.choose_standing_spot`).  The step is solved from
    the cheapest standing spot; when its grasp is not in contact or its place cannot hold the object
    there (the wrist ends more than ``options.solve.place_miss_mm`` from its held pose inside the joint limits and
    out of the static objects), from the next of :func:`~favor.keyframes.standing.ranked_standing_spots`, up to
    ``options.spot_attempts`` spots, then (when none of them held it) grasping from one spot and placing from
    another (:func:`carry_spots`, up to ``options.carry_attempts`` pairs); the best result is kept.

    The object is placed at the target pose turned about its own vertical axis by the symmetry of its
    shape that turns it least from its start (:func:`favor.geometry.symmetry.least_turn`): a glass
    whose target is 150 degrees turned rests the same unturned, and the hand carrying it rigidly
    need not twist the wrist past its range.  ``StepKeyframes.T_world_object_target`` is that pose.
    """
    obj, scene, _T_start, T_target = step_problem(scene, step)
    best: StepKeyframes | None = None
    ranked = step_spots(scene, obj, T_target, options, previous_spot)
    tries = ranked[: max(options.spot_attempts, 1)]
    k = 0
    while k < len(tries):
        spot, hand, place_spot = tries[k]
        k += 1
        result = _solve_at(model, scene, step, obj, spot, hand, betas, options, T_target, place_spot)
        if best is None or _place_key(result, options) < _place_key(best, options):
            best = result
        if not any(_place_key(result, options)[:3]):
            break
        if k == len(tries) and all(p is None for _, _, p in tries) and options.carry_attempts > 0:
            # no spot that reaches both holds the object at its target (the target at the edge of the reach
            # model's range: the arm ends short): grasp there and place from a spot beside the target
            try:
                tries += [(a, h, b) for a, b, h in carry_spots(scene, obj, T_target, options, previous_spot)][
                    : options.carry_attempts
                ]
            except FavorError as e:
                if e.type != "unreachable":
                    raise
    if best is None:  # ranked_standing_spots raises rather than returning none
        raise unreachable("no standing spot reaches the object")

    spot, place_spot = best.spot, best.place_spot
    best, _ = within_wrist_range(
        best, obj, _T_start, T_target, options,
        lambda hand, T: _solve_at(model, scene, step, obj, spot, hand, betas, options, T, place_spot),
    )  # fmt: skip
    return best


def within_wrist_range(
    best: StepKeyframes,
    obj: SceneObject,
    T_start: np.ndarray,
    T_target: np.ndarray,
    options: KeyframeOptions,
    solve: Callable[[str, np.ndarray], StepKeyframes],
) -> tuple[StepKeyframes, dict[str, float]]:
    """``best`` or, when its place leaves the wrist's range (``options.regrasp_deg``), the better of it and the step
    solved again by ``solve(hand, T_target)`` from the same spot: turned the other way when the object rests the
    same half turned (``options.solve.other_turn``), then, still past the range, with the other hand when the
    request left the hand to the solver (``options.solve.other_hand``).  The result kept is charged with the time
    of every solve.  Returns it and, per alternative tried (``other_turn``, ``other_hand``), 1.0 when it was kept.
    """
    tried: dict[str, float] = {}

    def misfit(result: StepKeyframes) -> bool:
        return result.place_solution.terms.get("place_rotation_deg", 0.0) > options.regrasp_deg

    def better(a: StepKeyframes, b: StepKeyframes, name: str) -> StepKeyframes:
        kept, dropped = (b, a) if _turn_key(b, options) < _turn_key(a, options) else (a, b)
        kept.grasp_solution.seconds += dropped.grasp_solution.seconds
        kept.place_solution.seconds += dropped.place_solution.seconds
        tried[name] = float(kept is b)
        return kept

    if options.solve.other_turn and misfit(best):
        # the place leaves the wrist's range: a shape that rests the same half turned may be turned the other way
        other = other_half_turn(obj.shape, T_start, T_target)
        if other is not None:
            best = better(best, solve(best.hand, other), "other_turn")
    if options.solve.other_hand and options.hand == "auto" and misfit(best):
        # still past the range (an object without the half-turn symmetry: a stapler): the other hand turns it
        # the other way round its own wrist, as the mirror image of the opposite turn
        hand = "left" if best.hand == "right" else "right"
        best = better(best, solve(hand, best.T_world_object_target), "other_hand")
    return best, tried


def _turn_key(step: StepKeyframes, options: KeyframeOptions) -> tuple[bool, bool, bool, float]:
    """Order of a step's results turned either way: as :func:`_place_key`, then the wrist's rotation misfit."""
    return (*_place_key(step, options)[:3], step.place_solution.terms.get("place_rotation_deg", 0.0))


def grasp_keyframes(
    scene: Scene,
    grounding: Grounding,
    options: KeyframeOptions | None = None,
    model: BodyModel | None = None,
    engine: KeyframeEngine | None = None,
) -> list[StepKeyframes]:
    """Start, grasp and place keyframes for every step of ``grounding``, in order.

    Each step sees the scene as the earlier steps left it.  ``engine`` solves each step (default
    ``get_engine(options.engine)``; the ``optimize`` engine is :func:`solve_step`).  Raises
    :class:`~favor.errors.FavorError` ``unreachable`` when no standing spot reaches a step's grasp and
    place points, ``invalid-request`` for an unknown engine name.
    """
    from favor.keyframes.engines import get_engine

    options = options or KeyframeOptions()
    engine = engine or get_engine(options.engine)
    model = model or get_body_model()
    betas = torch.as_tensor(scene.human.betas, dtype=torch.float32) if scene.human is not None else None
    out: list[StepKeyframes] = []
    with torch.inference_mode(False):
        for step in grounding.steps:
            result = engine.solve_step(model, scene, step, options, betas, out[-1].end_spot if out else None)
            out.append(result)
            moved = _posed(scene.object(step.object), result.T_world_object_target)
            scene = scene.model_copy(update={"objects": [moved if o.id == moved.id else o for o in scene.objects]})
    return out
