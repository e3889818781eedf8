"""Keyframes of a grounding: for each step the start, grasp and place body poses.

:func:`grasp_keyframes` is the library entry point (the CLI, the keyframe worker and the
evaluation call it).  Per step: choose the standing spot and hand, plan the grasp from the
object's geometry, optimize the grasp keyframe, carry the object rigidly to the target with
the place keyframe, and measure the result.  Left hands are solved mirrored
(:mod:`favor.keyframes.mirror`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from favor.body import BodyModel, BodyParams, get_body_model
from favor.geometry.primitives import world_aabb, world_mesh
from favor.geometry.sdf import MeshSDF, PrimitiveSet, object_primitives
from favor.geometry.transforms import T_from_pose, invert_T, pose_from_T
from favor.keyframes.config import KeyframeOptions
from favor.keyframes.evaluate_metrics import KeyframeMetrics, measure
from favor.keyframes.grasp_choice import GraspPlan, plan_grasp, preshape
from favor.keyframes.losses import SdfFn
from favor.keyframes.mirror import SagittalMirror
from favor.keyframes.optimize import Scenery, Solution, solve_grasp, solve_place, start_params, wrist_pose
from favor.keyframes.standing import StandingSpot, choose_standing_spot
from favor.schemas.motion import Grounding, GroundingStep
from favor.schemas.scene import Scene, SceneObject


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


def object_sdf(obj: SceneObject) -> SdfFn:
    """Exact analytic SDF for box / cylinder / sphere objects, the mesh SDF for meshes and assets."""
    if obj.shape.type in ("box", "cylinder", "sphere"):
        return PrimitiveSet(object_primitives(obj))
    return MeshSDF(world_mesh(obj))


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
) -> tuple[GraspPlan, BodyParams, Solution, Solution]:
    """Right-handed grasp and place for ``obj`` at its pose in ``scene``."""
    rng = np.random.default_rng(options.seed)
    plan = plan_grasp(obj, spot.shoulder("right"), "right", rng, jitter=0.01 if options.seed else 0.0)
    mesh = world_mesh(obj)
    points = torch.as_tensor(np.asarray(mesh.sample(options.object_samples, seed=options.seed)), dtype=torch.float32)
    obstacles = PrimitiveSet.from_scene(scene, exclude=[obj.id])
    rest = start_params(model, spot, betas)
    centre = torch.as_tensor(plan.object_centre, dtype=torch.float32)
    grasp = solve_grasp(
        model, rest, plan, object_sdf(obj), points, Scenery(obstacles, centre),
        preshape(plan.type, model.hand_mean, "right"), options, "right",
    )  # fmt: skip
    T_obj = T_from_pose(obj.position, obj.rotation)
    T_object_wrist = invert_T(T_obj) @ wrist_pose(model, grasp.params, "right")
    target_centre = torch.as_tensor(
        T_target[:3, :3] @ (invert_T(T_obj)[:3, :3] @ plan.object_centre + invert_T(T_obj)[:3, 3]) + T_target[:3, 3],
        dtype=torch.float32,
    )
    place = solve_place(
        model, rest, grasp.params, T_target @ T_object_wrist, Scenery(obstacles, target_centre), options, "right"
    )
    return plan, rest, grasp, place


def _side_for(
    scene: Scene, obj: SceneObject, T_target: np.ndarray, options: KeyframeOptions
) -> tuple[StandingSpot, str]:
    grasp_point = _centre(obj)
    place_point = _centre(_posed(obj, T_target))
    return choose_standing_spot(scene, [grasp_point, place_point], options.hand, options.reach)


def solve_step(
    model: BodyModel, scene: Scene, step: GroundingStep, options: KeyframeOptions, betas: torch.Tensor | None = None
) -> StepKeyframes:
    """The start, grasp and place keyframes of one step in ``scene`` (objects where the step starts)."""
    obj = scene.object(step.object)
    T_start = T_from_pose(step.start_pose.position, step.start_pose.rotation)
    T_target = T_from_pose(step.target_pose.position, step.target_pose.rotation)
    obj = _posed(obj, T_start)
    scene = scene.model_copy(update={"objects": [obj if o.id == obj.id else o for o in scene.objects]})
    spot, hand = _side_for(scene, obj, T_target, options)
    if hand == "right":
        plan, rest, grasp, place = _solve_right(model, scene, obj, T_target, spot, betas, options)
        start, g, p = rest, grasp.params, place.params
    else:
        mirror = SagittalMirror(spot)
        m_obj = _posed(obj, mirror.pose(T_start))
        m_scene = mirror.scene(scene)
        plan, rest, grasp, place = _solve_right(model, m_scene, m_obj, mirror.pose(T_target), spot, betas, options)
        start, g, p = (mirror.params(x, model) for x in (rest, grasp.params, place.params))
    metrics = measure(model, scene, obj, T_target, start, g, p, hand)
    return StepKeyframes(step.object, hand, spot, plan.type, start, g, p, T_start, T_target, grasp, place, metrics)


def grasp_keyframes(
    scene: Scene,
    grounding: Grounding,
    options: KeyframeOptions | None = None,
    model: BodyModel | None = None,
) -> list[StepKeyframes]:
    """Start, grasp and place keyframes for every step of ``grounding``, in order.

    Each step sees the scene as the earlier steps left it.  Raises :class:`~favor.errors.FavorError`
    ``unreachable`` when no standing spot reaches a step's grasp and place points.
    """
    options = options or KeyframeOptions()
    model = model or get_body_model()
    betas = torch.as_tensor(scene.human.betas, dtype=torch.float32) if scene.human is not None else None
    out: list[StepKeyframes] = []
    with torch.inference_mode(False):
        for step in grounding.steps:
            result = solve_step(model, scene, step, options, betas)
            out.append(result)
            moved = _posed(scene.object(step.object), result.T_world_object_target)
            scene = scene.model_copy(update={"objects": [moved if o.id == moved.id else o for o in scene.objects]})
    return out
