"""Torch optimization of one keyframe: body pose, hand pose and translation (Adam, early stop).

:func:`solve_grasp` minimizes eq. 4 (penetration + contact + L_reg) plus the palm-to-target,
joint-limit, feet, static-collision, balance and gaze terms of :mod:`favor.keyframes.losses`,
starting from the rest pose at the standing spot.  :func:`solve_place` keeps the grasp's
hand pose and moves the body so the wrist carries the object rigidly to its target pose.
Both are side-generic; left-hand requests go through :mod:`favor.keyframes.mirror`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyModel, BodyOutput, BodyParams, standing_at
from favor.keyframes import losses
from favor.keyframes.config import KeyframeOptions
from favor.keyframes.grasp_choice import GraspPlan
from favor.keyframes.standing import StandingSpot

_J = SMPLX_JOINT_NAMES.index


@dataclass(frozen=True)
class HandFrame:
    """Indices and canonical directions of one hand (from the body model's regions)."""

    side: str
    vertices: torch.Tensor
    anchors: torch.Tensor
    palm: torch.Tensor
    wrist: int
    normal_c: torch.Tensor
    axis_c: torch.Tensor

    @classmethod
    def of(cls, model: BodyModel, side: str) -> HandFrame:
        hand = model.regions.hand(side)  # type: ignore[arg-type]
        tj = np.asarray(model.template_joints, dtype=np.float64)
        axis = tj[_J(f"{side}_middle1")] - tj[_J(f"{side}_wrist")]
        return cls(
            side=side,
            vertices=torch.as_tensor(hand.vertices),
            anchors=torch.as_tensor(hand.anchor_vertices),
            palm=torch.as_tensor(np.concatenate(hand.region_vertices[:2])),
            wrist=_J(f"{side}_wrist"),
            normal_c=torch.as_tensor(hand.palm_normal, dtype=torch.float32),
            axis_c=torch.as_tensor(axis / np.linalg.norm(axis), dtype=torch.float32),
        )

    def palm_pose(self, out: BodyOutput) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Palm centre ``(3,)``, palm normal and hand axis (unit ``(3,)``) of batch item 0."""
        R = out.joint_rotmats[0, self.wrist]
        return out.vertices[0, self.palm].mean(dim=0), R @ self.normal_c, R @ self.axis_c


@dataclass
class Solution:
    """One optimized keyframe."""

    params: BodyParams
    iterations: int
    seconds: float
    loss: float
    terms: dict[str, float] = field(default_factory=dict)


def body_reg_weights(side: str) -> torch.Tensor:
    """``(21,)`` L_reg weight per body joint: the grasping arm moves freely, the legs little."""
    w = torch.ones(21)
    for name in ("spine1", "spine2", "spine3", "neck", "head"):
        w[_J(name) - 1] = 0.3
    for name in ("hip", "knee", "ankle", "foot"):
        for s in ("left", "right"):
            w[_J(f"{s}_{name}") - 1] = 0.6
    for name in ("collar", "shoulder", "elbow", "wrist"):
        w[_J(f"{side}_{name}") - 1] = 0.02
    return w


@dataclass(frozen=True)
class Scenery:
    """What the body must respect besides the grasped object."""

    obstacles: losses.SdfFn
    """Static objects' SDF (world)."""
    gaze_target: torch.Tensor
    """``(3,)`` world point the head turns to."""


Objective = Callable[[], tuple[torch.Tensor, dict[str, torch.Tensor]]]


def _reach(variables: list[torch.Tensor], objective: Objective, options: KeyframeOptions) -> int:
    """L-BFGS (strong Wolfe) on a smooth objective: gets the hand from the rest pose to its target."""
    opt = torch.optim.LBFGS(
        variables,
        lr=1.0,
        max_iter=options.reach_iters,
        history_size=20,
        line_search_fn="strong_wolfe",
        tolerance_change=1e-7,
    )

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss, _ = objective()
        loss.backward()
        return loss

    opt.step(closure)
    return int(opt.state[opt._params[0]].get("func_evals", 0))


def _run(
    variables: list[torch.Tensor], objective: Objective, options: KeyframeOptions
) -> tuple[int, float, dict[str, float]]:
    """Adam with early stop on convergence; returns (iterations, final loss, final terms)."""
    opt = torch.optim.Adam(variables, lr=options.lr)
    history: list[float] = []
    terms: dict[str, torch.Tensor] = {}
    it = 0
    for it in range(1, options.max_iters + 1):
        opt.zero_grad()
        loss, terms = objective()
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
        if it >= max(options.min_iters, options.patience + 1):
            old = history[-options.patience - 1]
            if old - history[-1] <= options.tol * max(abs(old), 1e-9):
                break
    with torch.no_grad():
        loss, terms = objective()
    return it, float(loss), {k: float(v) for k, v in terms.items()}


def _body_terms(
    model: BodyModel,
    out: BodyOutput,
    params: BodyParams,
    rest: BodyParams,
    side: str,
    soles_ref: torch.Tensor,
    scenery: Scenery,
    options: KeyframeOptions,
) -> dict[str, torch.Tensor]:
    regions = model.regions
    soles = out.vertices[0, torch.as_tensor(regions.soles)]
    collision = out.vertices[0, torch.as_tensor(regions.collision_vertices)]
    return {
        "reg_body": losses.pose_regularizer(params.body_pose[0], rest.body_pose[0], body_reg_weights(side))
        + (params.global_orient[0] - rest.global_orient[0]).abs().sum(),
        "joint_limits": model.joint_limits.excess(params.full_pose().reshape(1, 55, 3)).sum(),
        "feet": losses.feet_on_floor(soles, soles_ref),
        "collision": losses.static_collision(collision, scenery.obstacles, margin=0.004),
        "balance": losses.balance(out.joints[0], soles_ref[:, :2].mean(dim=0), options.balance_radius),
        "gaze": losses.gaze(out.joints[0], out.joint_rotmats[0], scenery.gaze_target),
    }


def start_params(model: BodyModel, spot: StandingSpot, betas: torch.Tensor | None) -> BodyParams:
    """The rest pose standing at the spot (the step's start keyframe)."""
    return standing_at(model, betas, spot.x, spot.y, spot.yaw)


def _soles(model: BodyModel, params: BodyParams) -> torch.Tensor:
    with torch.no_grad():
        return model(params).vertices[0, torch.as_tensor(model.regions.soles)].clone()


def solve_grasp(
    model: BodyModel,
    rest: BodyParams,
    plan: GraspPlan,
    object_sdf: losses.SdfFn,
    object_points: torch.Tensor,
    scenery: Scenery,
    hand_preshape: torch.Tensor,
    options: KeyframeOptions,
    side: str = "right",
) -> Solution:
    """Grasp keyframe from the rest pose ``rest`` (batch 1, world frame, standing at the spot)."""
    t0 = time.perf_counter()
    w = options.weights
    hand = HandFrame.of(model, side)
    hand_field = f"{side}_hand_pose"
    soles_ref = _soles(model, rest)
    params = replace(rest.clone(), **{hand_field: hand_preshape[None].clone().to(rest.dtype)})
    variables = [params.global_orient, params.transl, params.body_pose, getattr(params, hand_field)]
    for v in variables:
        v.requires_grad_(True)
    target = [torch.as_tensor(a, dtype=torch.float32) for a in (plan.palm_position, plan.palm_normal, plan.hand_axis)]

    def reach_objective() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = model(params)
        centre, normal, axis = hand.palm_pose(out)
        palm_pos, palm_rot = losses.palm_target(centre, normal, axis, *target)
        terms = {
            "palm": palm_pos,
            "palm_rotation": palm_rot,
            **_body_terms(model, out, params, rest, side, soles_ref, scenery, options),
        }
        terms.pop("gaze")
        terms.pop("collision")  # from the rest pose the hand starts below the table top: let it pass
        return sum(getattr(w, k) * v for k, v in terms.items()), terms

    evals = _reach(variables[:3], reach_objective, options)

    def objective() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = model(params)
        centre, normal, axis = hand.palm_pose(out)
        palm_pos, palm_rot = losses.palm_target(centre, normal, axis, *target)
        anchors = out.vertices[0, hand.anchors]
        hand_sdf = object_sdf(out.vertices[0, hand.vertices])
        terms = {
            "penetration": losses.penetration(hand_sdf),
            "touch": losses.touch(hand_sdf),
            "contact": losses.contact(anchors, object_points, options.contact_radius)
            + losses.anchor_attraction(anchors, object_sdf, options.contact_radius),
            "palm": palm_pos,
            "palm_rotation": palm_rot,
            "reg_hand": (getattr(params, hand_field)[0] - hand_preshape).abs().sum(),
            **_body_terms(model, out, params, rest, side, soles_ref, scenery, options),
        }
        return sum(getattr(w, k) * v for k, v in terms.items()), terms

    iters, loss, terms = _run(variables, objective, options)
    return Solution(params.detach(), iters + evals, time.perf_counter() - t0, loss, terms)


def wrist_pose(model: BodyModel, params: BodyParams, side: str) -> np.ndarray:
    """``(4, 4)`` world pose of the wrist joint frame (rotation from its canonical bind frame)."""
    with torch.no_grad():
        out = model(params)
    j = _J(f"{side}_wrist")
    T = np.eye(4)
    T[:3, :3] = out.joint_rotmats[0, j].double().numpy()
    T[:3, 3] = out.joints[0, j].double().numpy()
    return T


def solve_place(
    model: BodyModel,
    rest: BodyParams,
    grasp: BodyParams,
    T_world_wrist: np.ndarray,
    scenery: Scenery,
    options: KeyframeOptions,
    side: str = "right",
) -> Solution:
    """Place keyframe: the body (not the hand) moves so the wrist reaches ``T_world_wrist`` ``(4, 4)``."""
    t0 = time.perf_counter()
    w = options.weights
    soles_ref = _soles(model, rest)
    params = grasp.clone()
    variables = [params.global_orient, params.transl, params.body_pose]
    for v in variables:
        v.requires_grad_(True)
    j = _J(f"{side}_wrist")
    R_t = torch.as_tensor(T_world_wrist[:3, :3], dtype=torch.float32)
    p_t = torch.as_tensor(T_world_wrist[:3, 3], dtype=torch.float32)

    def objective() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = model(params)
        terms = {
            "wrist": (out.joints[0, j] - p_t).square().sum(),
            "wrist_rotation": losses.rotation_misfit(out.joint_rotmats[0, j], R_t),
            **_body_terms(model, out, params, rest, side, soles_ref, scenery, options),
        }
        return sum(getattr(w, k) * v for k, v in terms.items()), terms

    evals = _reach(variables, objective, options)
    iters, loss, terms = _run(variables, objective, replace(options, lr=options.lr / 5))
    return Solution(params.detach(), iters + evals, time.perf_counter() - t0, loss, terms)
