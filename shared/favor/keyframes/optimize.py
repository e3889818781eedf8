"""Torch optimization of one keyframe: body pose, hand pose and translation (Adam, early stop).

:func:`solve_grasp` minimizes eq. 4 (penetration + contact + L_reg) plus the palm-to-target,
joint-limit, feet, static-collision, balance and gaze terms of :mod:`favor.keyframes.losses`,
starting from the rest pose at the standing spot.  :func:`solve_place` keeps the grasp's
hand pose and moves the body so the wrist carries the object rigidly to its target pose.
Both are side-generic; left-hand requests go through :mod:`favor.keyframes.mirror`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyModel, BodyOutput, BodyParams, standing_at
from favor.body.limits import absolute_full_pose
from favor.body.regions import JointLimits
from favor.keyframes import closing, losses, place_ik
from favor.keyframes.config import KeyframeOptions, PhaseStops, WristFollow
from favor.keyframes.grasp_choice import GraspPlan
from favor.keyframes.standing import StandingSpot
from favor.optim import Adam

_J = SMPLX_JOINT_NAMES.index
_LEGS = [f"{s}_{n}" for s in ("left", "right") for n in ("hip", "knee", "ankle", "foot")]
_UPPER_BODY = torch.tensor([[0.0 if name in _LEGS else 1.0] for name in SMPLX_JOINT_NAMES[1:22]])
"""``(21, 1)`` mask of the body-pose rows that the refine phase moves (all but the legs)."""


_HAND_SETS = ("vertices", "anchors", "palm", "collision", "forearm")
"""The vertex-index fields of :class:`HandFrame`."""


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
    collision: torch.Tensor
    """The body's collision vertices on this hand (the static-collision term's density)."""
    forearm: torch.Tensor
    """Vertices skinned mostly to this side's elbow: they must stay out of the grasped object too (a side
    grasp can lay the forearm into a glass with every hand vertex outside it: SIV of several cm^3)."""

    @classmethod
    def of(cls, model: BodyModel, side: str) -> HandFrame:
        key = (model.cache_key, side)
        if key not in _HAND_FRAMES:
            _HAND_FRAMES[key] = cls._of(model, side)
        return _HAND_FRAMES[key]

    @classmethod
    def _of(cls, model: BodyModel, side: str) -> HandFrame:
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
            collision=torch.as_tensor(np.intersect1d(model.regions.collision_vertices, hand.vertices)),
            forearm=torch.as_tensor(
                np.flatnonzero(np.argmax(np.asarray(model.skin_weights), axis=1) == _J(f"{side}_elbow"))
            ),
        )

    def palm_pose(self, out: BodyOutput) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Palm centre ``(3,)``, palm normal and hand axis (unit ``(3,)``) of batch item 0."""
        R = out.joint_rotmats[0, self.wrist]
        return out.vertices[0, self.palm].mean(dim=0), R @ self.normal_c, R @ self.axis_c

    def within(self, skinned: VertexRows, sets: Sequence[str] = _HAND_SETS) -> HandFrame:
        """The vertex ``sets`` as rows of ``skinned``'s posed subset (:meth:`VertexRows.pose`); the other
        sets of :data:`_HAND_SETS` empty (a reach reads the palm alone)."""
        empty = torch.zeros(0, dtype=torch.long)
        mapped: dict[str, Any] = {k: skinned.rows(getattr(self, k)) if k in sets else empty for k in _HAND_SETS}
        return replace(self, **mapped)


_HAND_FRAMES: dict[tuple[str, str], HandFrame] = {}


@dataclass(frozen=True)
class VertexRows:
    """The skin vertices an objective reads, posed alone (:meth:`BodyModel.forward_vertices`).

    The objectives read a few vertex sets — the hand, the forearm, the soles, the collision
    vertices: a fifth of the skin at most; skinning only those is the same values for less work
    in every forward and backward pass.  ``ids`` is sorted; :meth:`rows` maps model vertex
    indices to rows of the posed subset.
    """

    ids: np.ndarray

    @classmethod
    def union(cls, *sets: np.ndarray | torch.Tensor) -> VertexRows:
        return cls(np.unique(np.concatenate([np.asarray(s, dtype=np.int64).reshape(-1) for s in sets])))

    def rows(self, vertex_ids: np.ndarray | torch.Tensor) -> torch.Tensor:
        ids = np.asarray(vertex_ids, dtype=np.int64)
        rows = np.searchsorted(self.ids, ids)
        if ids.size and (rows.max() >= len(self.ids) or not np.array_equal(self.ids[rows], ids)):
            raise ValueError("vertices outside the posed subset")
        return torch.as_tensor(rows, dtype=torch.long)

    def pose(self, model: BodyModel, params: BodyParams) -> BodyOutput:
        return model.forward_vertices(params, self.ids)


@dataclass(frozen=True)
class BodyRows:
    """The rows of a posed subset that the body terms read: soles and collision vertices."""

    skinned: VertexRows
    soles: torch.Tensor
    collision: torch.Tensor

    @classmethod
    def of(cls, model: BodyModel, *extra: np.ndarray | torch.Tensor, collision: bool = True) -> BodyRows:
        """Soles, collision vertices (unless ``collision`` is false) and ``extra`` sets posed together."""
        regions = model.regions
        sets = [regions.soles, *extra] + ([regions.collision_vertices] if collision else [])
        skinned = VertexRows.union(*sets)
        coll = skinned.rows(regions.collision_vertices) if collision else torch.zeros(0, dtype=torch.long)
        return cls(skinned, skinned.rows(regions.soles), coll)


@dataclass
class Solution:
    """One optimized keyframe."""

    params: BodyParams
    iterations: int
    seconds: float
    loss: float
    terms: dict[str, float] = field(default_factory=dict)
    candidate: int = 0
    """Grasp keyframes: the index of the palm-pose candidate kept."""


def object_penetration(
    out: BodyOutput, hand: HandFrame, object_sdf: losses.SdfFn, hand_sdf: torch.Tensor | None = None
) -> torch.Tensor:
    """eq. 1 over the hand and the forearm of batch item 0: summed depth (metres) inside the grasped object.

    ``hand_sdf``: the object SDF at ``hand.vertices`` when already computed.
    """
    if hand_sdf is None:
        hand_sdf = object_sdf(out.vertices[0, hand.vertices])
    return losses.penetration(hand_sdf) + losses.penetration(object_sdf(out.vertices[0, hand.forearm]))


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
    carry: torch.Tensor | None = None
    """``(4, 4)`` the grasped object's move ``T_world_object_target @ inv(T_world_object_start)``: the
    grasp's hand, carried by it, must clear the static objects at the place too."""


Objective = Callable[[], tuple[torch.Tensor, dict[str, torch.Tensor]]]


Groups = list[tuple[list[torch.Tensor], float]]
"""Adam parameter groups: (tensors, learning rate)."""


AdamMoments = list[dict[str, torch.Tensor]]
"""Adam's per-tensor state (``step``, ``exp_avg``, ``exp_avg_sq``), in the order of the groups' tensors."""


def _adam(
    groups: Groups,
    objective: Objective,
    iters: int,
    options: KeyframeOptions,
    lr_end: float = 1.0,
    done: Callable[[dict[str, torch.Tensor]], bool] | None = None,
    moments: AdamMoments | None = None,
    warmup: int = 0,
) -> tuple[int, float, dict[str, float]]:
    """Adam with an exponential lr decay to ``lr_end`` x the start and an early stop; (iterations, loss, terms).

    Stops when the loss improved by less than ``options.tol`` over ``options.patience`` iterations
    (after ``options.min_iters``), or as soon as ``done(terms)`` holds.  ``moments``: Adam's state to
    start from (a continued run) instead of zero moments; it is updated in place with the final state.
    ``warmup``: the learning rates ramp up linearly over this many first iterations.
    """
    opt = Adam([{"params": v, "lr": lr} for v, lr in groups])
    tensors = [v for vs, _ in groups for v in vs]
    if moments:
        for v, state in zip(tensors, moments, strict=True):
            opt.state[v] = {k: x.clone() for k, x in state.items()}
    decay = lr_end ** (1.0 / max(iters, 1))
    scheduled = [g["lr"] for g in opt.param_groups]
    history: list[float] = []
    it = 0
    for it in range(1, iters + 1):
        for g, lr in zip(opt.param_groups, scheduled, strict=True):
            g["lr"] = lr * min(1.0, it / warmup) if warmup else lr
        opt.zero_grad()
        loss, terms = objective()
        if done is not None and done(terms):
            # judged on the parameters as they are: a step now would move them past the state that
            # passed (Adam's first step kicks every parameter by its learning rate, the root's too)
            break
        loss.backward()
        opt.step()
        scheduled = [lr * decay for lr in scheduled]
        history.append(float(loss.detach()))
        if it >= max(options.min_iters, options.patience + 1):
            old = history[-options.patience - 1]
            if old - history[-1] <= options.tol * max(abs(old), 1e-9):
                break
    if moments is not None:
        moments[:] = [dict(opt.state[v]) for v in tensors]
    with torch.no_grad():
        loss, terms = objective()
    return it, float(loss), {k: float(v) for k, v in terms.items()}


def _groups(params: BodyParams, options: KeyframeOptions, lr: float, hand_field: str | None = None) -> Groups:
    """Root (orientation, translation) at ``options.root_lr_scale`` x ``lr``, the joints at ``lr``."""
    joints = [params.body_pose] + ([getattr(params, hand_field)] if hand_field else [])
    return [([params.global_orient, params.transl], lr * options.root_lr_scale), (joints, lr)]


def _body_terms(
    model: BodyModel,
    out: BodyOutput,
    params: BodyParams,
    rest: BodyParams,
    side: str,
    soles_ref: torch.Tensor,
    scenery: Scenery,
    options: KeyframeOptions,
    rows: BodyRows,
    limits: JointLimits,
) -> dict[str, torch.Tensor]:
    """The body terms of batch item 0 of ``out`` (posed with ``rows.skinned``); without collision and gaze
    when ``rows`` has no collision vertices (the reach: the resting hand starts below the table top)."""
    soles = out.vertices[0, rows.soles]
    terms = {
        "reg_body": losses.pose_regularizer(params.body_pose[0], rest.body_pose[0], body_reg_weights(side))
        + (params.global_orient[0] - rest.global_orient[0]).abs().sum(),
        "joint_limits": limits.excess(absolute_full_pose(params, model.hand_mean)).sum(),
        "feet": losses.feet_on_floor(soles, soles_ref),
        "balance": losses.balance(out.joints[0], soles_ref[:, :2].mean(dim=0), options.balance_radius_m),
    }
    if len(rows.collision):
        collision = out.vertices[0, rows.collision]
        terms["collision"] = losses.static_collision(collision, scenery.obstacles, margin=0.004)
        terms["gaze"] = losses.gaze(out.joints[0], out.joint_rotmats[0], scenery.gaze_target)
    return terms


def start_params(model: BodyModel, spot: StandingSpot, betas: torch.Tensor | None) -> BodyParams:
    """The rest pose standing at the spot (the step's start keyframe)."""
    return standing_at(model, betas, spot.x, spot.y, spot.yaw)


def _soles(model: BodyModel, params: BodyParams) -> torch.Tensor:
    with torch.no_grad():
        return model(params).vertices[0, torch.as_tensor(model.regions.soles)].clone()


def _settled(num_soles: int, stops: PhaseStops) -> Callable[[dict[str, torch.Tensor]], bool]:
    """Early-stop test of the reach and place phases: the soles back within ``stops.settled_feet_m`` (RMS).

    Adam's first steps kick every parameter, the root included; stopping as soon as the hand
    arrives would leave the feet where the kick put them.
    """
    limit = num_soles * stops.settled_feet_m**2
    return lambda terms: float(terms["feet"].detach()) < limit


def _in_rows(out: BodyOutput, skinned: VertexRows) -> BodyOutput:
    """A full posed body as the subset ``skinned`` would have posed it."""
    return BodyOutput(out.vertices[:, torch.as_tensor(skinned.ids)], out.joints, out.joint_rotmats)


def _item(out: BodyOutput, b: int) -> BodyOutput:
    return BodyOutput(out.vertices[b : b + 1], out.joints[b : b + 1], out.joint_rotmats[b : b + 1])


def _targets(plan: GraspPlan) -> list[torch.Tensor]:
    return [torch.as_tensor(a, dtype=torch.float32) for a in (plan.palm_position, plan.palm_normal, plan.hand_axis)]


def _reach_candidates(
    model: BodyModel,
    rest: BodyParams,
    plans: Sequence[GraspPlan],
    hand: HandFrame,
    start: BodyParams,
    scenery: Scenery,
    options: KeyframeOptions,
    side: str,
    iters: int,
    moments: AdamMoments | None = None,
) -> tuple[int, BodyParams, int, AdamMoments]:
    """The reach phase for every candidate palm pose at once (one batched body), the best kept.

    Adam's update is elementwise, so a batch of candidates is as many independent problems for
    the price of one batched forward pass; ``iters`` iterations at most.  The best candidate has
    the lowest reach objective plus its static collision at the grasp and, carried with the
    object, at the place.  ``moments``: Adam's state of a batch-1 run to continue (the best
    candidate's, from the ranking run).
    Returns (index of the best plan, its parameters (batch 1, detached), iterations, the best
    candidate's Adam state).
    """
    w = options.weights
    soles_ref = _soles(model, rest)
    n = len(plans)
    params = start.index([0] * n)
    for v in params.tensors().values():
        v.requires_grad_(False)
    for v in (params.global_orient, params.transl, params.body_pose):
        v.requires_grad_(True)
    targets = [_targets(p) for p in plans]
    # no static collision (from the rest pose the hand starts below the table top: let it pass), no gaze
    rows = BodyRows.of(model, hand.palm, collision=False)
    posed_hand = hand.within(rows.skinned, ["palm"])
    limits = model.joint_limits

    def item_terms(out: BodyOutput, b: int) -> dict[str, torch.Tensor]:
        one = _item(out, b)
        centre, normal, axis = posed_hand.palm_pose(one)
        palm_pos, palm_rot = losses.palm_target(centre, normal, axis, *targets[b])
        terms = {"palm": palm_pos, "palm_rotation": palm_rot}
        terms |= _body_terms(model, one, params.index(b), rest, side, soles_ref, scenery, options, rows, limits)
        return terms

    def objective() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = rows.skinned.pose(model, params)
        per = [item_terms(out, b) for b in range(n)]
        loss = torch.stack([sum(getattr(w, k) * v for k, v in t.items()) for t in per]).sum()
        worst = {k: torch.stack([t[k] for t in per]).max() for k in ("palm", "palm_rotation", "feet")}
        return loss, worst

    stops = options.stops
    settled = _settled(len(soles_ref), stops)

    def reached(terms: dict[str, torch.Tensor]) -> bool:
        palm, rot = float(terms["palm"].detach()), float(terms["palm_rotation"].detach())
        return palm < stops.reached_m**2 and rot < stops.reached_rotation and settled(terms)

    state: AdamMoments = list(moments or [])
    iters, _, _ = _adam(
        _groups(params, options, options.reach_lr), objective, iters, replace(options, min_iters=iters),
        options.reach_lr_end, done=reached, moments=state,
    )  # fmt: skip
    if n == 1:
        return 0, params.detach(), iters, state
    with torch.no_grad():
        out = model(params)
        scores = []
        collision_ids = torch.as_tensor(model.regions.collision_vertices)
        for b in range(n):
            terms = item_terms(_in_rows(out, rows.skinned), b)
            score = sum(getattr(w, k) * float(v) for k, v in terms.items())
            clash = losses.static_collision(out.vertices[b, collision_ids], scenery.obstacles, margin=0.004)
            if scenery.carry is not None:
                carried = out.vertices[b, hand.collision] @ scenery.carry[:3, :3].T + scenery.carry[:3, 3]
                clash = clash + losses.static_collision(carried, scenery.obstacles, margin=0.004)
            scores.append(score + w.collision * float(clash))
    best = int(np.argmin(scores))
    # the best row's moments: its run goes on where the ranking left it, without a fresh Adam's first
    # step (every parameter kicked by its learning rate, the root's too: the soles ~6 cm off)
    row = [{k: x if x.ndim == 0 else x[best : best + 1].clone() for k, x in st.items()} for st in state]
    return best, params.index(best).detach(), iters, row


def _lift_out(
    model: BodyModel, params: BodyParams, object_sdf: losses.SdfFn, side: str, stops: PhaseStops
) -> tuple[BodyParams, int]:
    """``params`` with the hand moved rigidly out of the object if the reach left it inside; (params, evaluations).

    An accurate reach puts the palm on its target on the surface, and so fingers or the palm's edge
    centimetres inside the object (the reach has no object terms).  Adam cannot start there: the
    penetration's gradient spike fills its second moment, the momentum carries the hand out and on,
    and the touch term's pull is then too small a step to bring it back (a box: 335 mm from it after
    the refine).  So the deepest point (vertices and samples on the large faces,
    :class:`closing.HandSurface`) is lifted ``stops.lift_clearance_m`` out along the SDF gradient first, by the arm
    (:func:`closing.move_wrist`, the wrist's world rotation restored), up to ``stops.lift_rounds`` times.
    """
    surface = closing.HandSurface.of(model, side)
    evaluations = 0
    for _ in range(stops.lift_rounds):
        with torch.no_grad():
            points = surface.points(model.forward_vertices(params, surface.vertices).vertices[0])
            hand_sdf = object_sdf(points)
        evaluations += 1
        k = int(torch.argmin(hand_sdf))
        depth = -float(hand_sdf[k])
        if depth <= 0.0:
            break
        g = closing.unit_gradient(object_sdf, points[k : k + 1])[0]
        T = wrist_pose(model, params, side)
        moved, k_evals = closing.move_wrist(model, params, T[:3, 3] + (depth + stops.lift_clearance_m) * g, side)
        params = set_wrist_rotation(model, moved, T[:3, :3], side)
        evaluations += k_evals
    return params, evaluations


def solve_grasp(
    model: BodyModel,
    rest: BodyParams,
    plan: GraspPlan | Sequence[GraspPlan],
    object_sdf: losses.SdfFn,
    object_points: torch.Tensor,
    scenery: Scenery,
    hand_preshape: torch.Tensor,
    options: KeyframeOptions,
    side: str = "right",
) -> Solution:
    """Grasp keyframe from the rest pose ``rest`` (batch 1, world frame, standing at the spot).

    Three phases: *reach* (Adam on the smooth terms: palm to its target, L_reg, limits, feet,
    balance; every candidate ``plan`` at once, the best kept), *refine* (Adam on everything,
    eq. 1-4 included, decaying lr) and *close* (:mod:`favor.keyframes.closing`: the hand onto
    the surface, then the fingers).  ``Solution.candidate`` is the index of the plan kept.
    """
    t0 = time.perf_counter()
    plans = [plan] if isinstance(plan, GraspPlan) else list(plan)
    hand = HandFrame.of(model, side)
    hand_field = f"{side}_hand_pose"
    start = replace(rest.clone(), **{hand_field: hand_preshape[None].clone().to(rest.dtype)})
    # every candidate for a few iterations (enough to rank them), then the best one to the end
    rank = options.rank_iters if len(plans) > 1 else 0
    best, params, evals, moments = _reach_candidates(model, rest, plans, hand, start, scenery, options, side, rank)
    if options.reach_iters > rank:
        _, params, more, _ = _reach_candidates(
            model, rest, [plans[best]], hand, params, scenery, options, side, options.reach_iters - rank, moments
        )
        evals += more
    refined = refine_grasp(
        model, rest, params, _targets(plans[best]), object_sdf, object_points, scenery, hand_preshape, options, side
    )
    refined.iterations += evals
    refined.seconds = time.perf_counter() - t0
    refined.candidate = best
    return refined


def refine_grasp(
    model: BodyModel,
    rest: BodyParams,
    start: BodyParams,
    target: Sequence[torch.Tensor],
    object_sdf: losses.SdfFn,
    object_points: torch.Tensor,
    scenery: Scenery,
    hand_preshape: torch.Tensor,
    options: KeyframeOptions,
    side: str = "right",
    reference: BodyParams | None = None,
    whole_body: bool = False,
    done: Callable[[dict[str, torch.Tensor]], bool] | None = None,
) -> Solution:
    """The refine and closing phases of a grasp from ``start`` (batch 1, world frame): the hand lifted out of
    the object (:func:`_lift_out`), Adam on every term (eq. 1-4 and the body terms, ``options.max_iters`` at
    most, decaying lr), then :func:`close_contact`.

    :func:`solve_grasp` calls it from its reach; a keyframe engine from its own start pose (the network's).
    ``target``: the palm centre, normal and hand axis to aim for (:class:`GraspPlan`'s).  ``reference``: the
    pose L_reg (eq. 4) pulls toward (default ``rest``: the optimizer's; an engine's start pose, as the
    paper's refinement keeps to the network's pose); ``hand_preshape`` the hand pose's.  The soles stay on
    ``rest``'s.  ``whole_body``: the root and the legs move too (default: the upper body and the hand only,
    the stance being the reach's).  ``done(terms)``: Adam stops as soon as it holds (an engine's start that
    already touches the object needs no more).  ``Solution.seconds`` counts this call only; ``candidate`` is 0.
    """
    t0 = time.perf_counter()
    w = options.weights
    hand = HandFrame.of(model, side)
    hand_field = f"{side}_hand_pose"
    soles_ref = _soles(model, rest)
    reference = rest if reference is None else reference
    params, evals = _lift_out(model, start, object_sdf, side, options.stops)
    for v in (params.global_orient, params.transl, params.body_pose, getattr(params, hand_field)):
        v.requires_grad_(True)

    rows = BodyRows.of(model, hand.vertices, hand.forearm, hand.palm, hand.anchors)
    posed_hand = hand.within(rows.skinned)
    limits = model.joint_limits

    def objective() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = rows.skinned.pose(model, params)
        centre, normal, axis = posed_hand.palm_pose(out)
        palm_pos, palm_rot = losses.palm_target(centre, normal, axis, *target)
        anchors = out.vertices[0, posed_hand.anchors]
        hand_sdf = object_sdf(out.vertices[0, posed_hand.vertices])
        terms = {
            "penetration": object_penetration(out, posed_hand, object_sdf, hand_sdf),
            "touch": losses.touch(hand_sdf),
            "contact": losses.contact(anchors, object_points, options.contact_radius_m)
            + losses.anchor_attraction(anchors, object_sdf, options.contact_radius_m),
            "palm": palm_pos,
            "palm_rotation": palm_rot,
            "reg_hand": (getattr(params, hand_field)[0] - hand_preshape).abs().sum(),
            **_body_terms(model, out, params, reference, side, soles_ref, scenery, options, rows, limits),
        }
        if scenery.carry is not None:
            carried = out.vertices[0, posed_hand.collision] @ scenery.carry[:3, :3].T + scenery.carry[:3, 3]
            terms["collision"] = terms["collision"] + losses.static_collision(carried, scenery.obstacles, margin=0.004)
        return sum(getattr(w, k) * v for k, v in terms.items()), terms

    joints = [params.body_pose, getattr(params, hand_field)]
    if whole_body:
        iters, loss, terms = _adam(
            _groups(params, options, options.lr, hand_field), objective, options.max_iters, options, options.lr_end,
            done=done, warmup=options.stops.refine_warmup,
        )  # fmt: skip
    else:
        # the stance is settled by the reach: refining moves the upper body and the hand, so the feet
        # stay where the reach left them instead of drifting to buy millimetres at the hand
        hook = params.body_pose.register_hook(lambda g: g * _UPPER_BODY.to(g))
        iters, loss, terms = _adam(
            [(joints, options.lr)], objective, options.max_iters, options, options.lr_end, done=done,
            warmup=options.stops.refine_warmup,
        )  # fmt: skip
        hook.remove()
    result = params.detach()
    closing_evals = 0
    if options.close_contact:
        result, closing_evals = close_contact(model, rest, result, object_sdf, scenery, options, side)
    return Solution(result, iters + evals + closing_evals, time.perf_counter() - t0, loss, terms)


def close_contact(
    model: BodyModel,
    rest: BodyParams,
    params: BodyParams,
    object_sdf: losses.SdfFn,
    scenery: Scenery,
    options: KeyframeOptions,
    side: str = "right",
) -> tuple[BodyParams, int]:
    """The closing phase: fingers curl onto the object; if the hand still misses (or sinks in), the
    arm carries the rigid hand along the SDF gradient and the fingers close again.  (params, evaluations)."""
    fingers = closing.FingerSets.of(model, side)
    mean = np.asarray(model.hand_mean, dtype=np.float64).reshape(30, 3)
    curl = torch.as_tensor(mean[15:] if side == "right" else mean[:15], dtype=params.dtype)
    surface = closing.HandSurface.of(model, side)
    hand = HandFrame.of(model, side)
    gap = 1e-3 * options.closing_gap_mm
    params, evals = closing.close_fingers(model, params, fingers, curl, object_sdf, side, options.closing)
    for _ in range(options.closing_rounds):
        with torch.no_grad():
            # the faces' insides too: a palm face can cut into a convex object with its vertices outside
            points = surface.points(model.forward_vertices(params, surface.vertices).vertices[0])
            hand_sdf = object_sdf(points)
        T = None
        if float(hand_sdf.min()) >= 0.0:
            shift = closing.hand_offset(hand_sdf, object_sdf, points, gap, config=options.closing)
        else:
            # inside: the whole hand out if a translation does it, else the palm (the fingers are the
            # closing's: a thumb on the far side of a glass would hold the palm in)
            T = wrist_pose(model, params, side)
            back = -(T[:3, :3] @ hand.normal_c.double().numpy())
            shift, deepest = closing.lift(hand_sdf, object_sdf, points, gap, back, options.closing)
            palm = surface.palm
            if deepest < 0.0 and float(hand_sdf[palm].min()) < 0.0:
                shift, _ = closing.lift(hand_sdf[palm], object_sdf, points[palm], gap, back, options.closing)
        if float(np.linalg.norm(shift)) < 0.5 * gap:
            break
        T = wrist_pose(model, params, side) if T is None else T
        moved, k = closing.move_wrist(model, params, T[:3, 3] + shift, side)
        moved = set_wrist_rotation(model, moved, T[:3, :3], side)
        params, n = closing.close_fingers(model, moved, fingers, curl, object_sdf, side, options.closing)
        evals += k + n
    return params, evals


def wrist_pose(model: BodyModel, params: BodyParams, side: str) -> np.ndarray:
    """``(4, 4)`` world pose of the wrist joint frame (rotation from its canonical bind frame)."""
    with torch.no_grad():
        out = model(params)
    j = _J(f"{side}_wrist")
    T = np.eye(4)
    T[:3, :3] = out.joint_rotmats[0, j].double().numpy()
    T[:3, 3] = out.joints[0, j].double().numpy()
    return T


def set_wrist_rotation(model: BodyModel, params: BodyParams, R_world_wrist: np.ndarray, side: str) -> BodyParams:
    """``params`` with the wrist joint's local rotation chosen so its world frame is ``R_world_wrist`` ``(3, 3)``.

    The wrist is a leaf of the arm chain: its world rotation is its parent's times its own, so
    this is exact and moves nothing but the hand (the wrist joint's position stays).
    """
    from scipy.spatial.transform import Rotation

    j = _J(f"{side}_wrist")
    with torch.no_grad():
        R_parent = model(params).joint_rotmats[0, model.parents[j]].double().numpy()
    local = Rotation.from_matrix(R_parent.T @ np.asarray(R_world_wrist, dtype=np.float64)).as_rotvec()
    out = params.detach().clone()
    out.body_pose[0, j - 1] = torch.as_tensor(local, dtype=out.dtype)
    return out


def _reach_key(r: place_ik.ReachResult, follow: WristFollow) -> tuple[bool, bool, float]:
    """Order of place results: clear of the static objects first, then on target, then the misfit."""
    return (r.collision_mm >= follow.clear_mm, r.position_mm >= follow.reached_mm, r.position_mm + r.rotation_deg)


def follow_wrist(
    model: BodyModel,
    rest: BodyParams,
    start: BodyParams,
    T_world_wrist: np.ndarray,
    scenery: Scenery,
    options: KeyframeOptions,
    side: str = "right",
    iters: int | None = None,
) -> Solution:
    """The body (not the hand) from ``start`` so the wrist reaches ``T_world_wrist`` ``(4, 4)``.

    First :func:`favor.keyframes.place_ik.reach_wrist` alone (the trunk and the arm, inside the joint
    limits, out of the static objects, the legs and the root kept); when that does not hold the
    wrist within ``options.follow.reached_mm`` and ``exact_deg`` clear of the static objects, up to
    ``options.follow.attempts`` rounds of Adam on the body terms followed by ``reach_wrist``, the best
    result of all kept.  The wrist rotation is then set exactly (:func:`set_wrist_rotation`).
    ``Solution.terms`` gets the final ``place_position_mm``, ``place_rotation_deg`` and ``place_collision_mm``.
    """
    t0 = time.perf_counter()
    w = options.weights
    soles_ref = _soles(model, rest)
    params = start.clone()
    for v in (params.global_orient, params.transl, params.body_pose):
        v.requires_grad_(True)
    j = _J(f"{side}_wrist")
    R_t = torch.as_tensor(T_world_wrist[:3, :3], dtype=torch.float32)
    p_t = torch.as_tensor(T_world_wrist[:3, 3], dtype=torch.float32)

    boost = [1.0]
    """Wrist position and soles weight multiplier of the current attempt (raised when an attempt ends short)."""

    rows = BodyRows.of(model)
    limits = model.joint_limits

    def objective() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = rows.skinned.pose(model, params)
        terms = {
            "wrist": (out.joints[0, j] - p_t).square().sum(),
            "wrist_rotation": losses.rotation_misfit(out.joint_rotmats[0, j], R_t),
            **_body_terms(model, out, params, rest, side, soles_ref, scenery, options, rows, limits),
        }
        scale = {"wrist": boost[0], "feet": boost[0]}
        return sum(scale.get(k, 1.0) * getattr(w, k) * v for k, v in terms.items()), terms

    follow = options.follow
    settled = _settled(len(soles_ref), options.stops)

    def arrived(terms: dict[str, torch.Tensor]) -> bool:
        return float(terms["wrist"].detach()) < follow.arrived_m**2 and settled(terms)

    n = options.place_iters if iters is None else iters
    # the trunk and the arm alone first: from the grasp stance they usually hold the object at its
    # target (the legs and the root stay, so do the feet), in a fraction of the body's Adam
    best = place_ik.reach_wrist(
        model, start.detach(), T_world_wrist, scenery.obstacles, side, iterations=follow.direct_iters,
        balance_radius=options.balance_radius_m, config=options.place_ik,
    )  # fmt: skip
    done = best.evaluations
    direct = (
        best.position_mm < follow.reached_mm
        and best.collision_mm < follow.clear_mm
        and best.rotation_deg <= follow.exact_deg
    )
    for attempt in range(0 if direct else follow.attempts):
        # Adam brings the whole body (stance, lean) near the target; the constrained least squares
        # finishes on the trunk and the arm, inside the joint limits and out of the static objects.
        # When the wrist ends short, the body gets another go with the wrist position and the soles
        # weighted up together: the target pulls harder and the stance holds as hard (boosting the
        # wrist alone dragged the feet).  A rotation the limits cannot give is not chased.
        boost[0] = follow.boost**attempt
        it, loss, terms = _adam(
            _groups(params, options, options.place_lr), objective, n // (1 + attempt),
            replace(options, min_iters=n), 0.2, done=arrived,
        )  # fmt: skip
        reached = place_ik.reach_wrist(
            model, params.detach(), T_world_wrist, scenery.obstacles, side, config=options.place_ik
        )
        done += it + reached.evaluations
        if _reach_key(reached, follow) < _reach_key(best, follow):
            best = reached
        if reached.position_mm < follow.reached_mm and reached.collision_mm < follow.clear_mm:
            break
        with torch.no_grad():
            for name, value in reached.params.tensors().items():
                getattr(params, name).copy_(value)
    if direct:
        with torch.no_grad():
            for name, value in best.params.tensors().items():
                getattr(params, name).copy_(value)
            loss_t, terms_t = objective()
        loss, terms = float(loss_t), {k: float(v) for k, v in terms_t.items()}
    terms |= {
        "place_position_mm": best.position_mm,
        "place_rotation_deg": best.rotation_deg,
        "place_collision_mm": best.collision_mm,
    }
    # within follow.exact_deg this is a tidy-up; beyond, the carry turns the object more than the trunk,
    # arm and wrist can inside their ranges, and the hold wins: the wrist leaves its range by the rest
    result = set_wrist_rotation(model, best.params, T_world_wrist[:3, :3], side)
    return Solution(result, done, time.perf_counter() - t0, loss, terms)


def solve_place(
    model: BodyModel,
    rest: BodyParams,
    grasp: BodyParams,
    T_world_wrist: np.ndarray,
    scenery: Scenery,
    options: KeyframeOptions,
    side: str = "right",
) -> Solution:
    """Place keyframe: the body (not the hand) moves so the wrist reaches ``T_world_wrist`` ``(4, 4)``.

    The hand pose is the grasp's and the wrist rotation is set exactly, so the hand-to-object
    transform differs from the grasp's only by the wrist position's residual.
    """
    return follow_wrist(model, rest, grasp, T_world_wrist, scenery, options, side)
