"""The steps of a rearrangement as the synthesizer plans them: what each moves, and its phases.

:func:`read_steps` reads the grounding steps against the keyframe document (three keys per step:
start, grasp, place); :func:`plan_step` appends one step's phases to the timeline -- reach and
approach (a minimum-jerk wrist path with a clearance detour, then straight onto the grasp), the
fingers closing, lift / carry / place along the object's own path (the wrist follows through the
grasp binding), the fingers opening, retreat and return to rest (see :mod:`favor.motion.phases`).
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import numpy as np
import torch
from pydantic import TypeAdapter

from favor.body import SMPLX_JOINT_NAMES, BodyParams
from favor.errors import FavorError
from favor.geometry.primitives import shape_mesh
from favor.geometry.sdf import PrimitiveSet
from favor.geometry.symmetry import same_rest
from favor.geometry.transforms import T_from_pose, invert_T, rotmat_to_quat_wxyz
from favor.motion.config import MotionOptions
from favor.motion.kinematics import PoseKinematics
from favor.motion.phases import Timeline
from favor.motion.trajectories import (
    Detour,
    clearance_path,
    detour_positions,
    frames_for,
    headroom,
    horizontal_unit,
    minimum_jerk,
    move_seconds,
    path_gap,
    phase_taus,
    slerp_rotmats,
    via_path,
)
from favor.schemas.motion import Grounding, Motion
from favor.schemas.scene import Scene, SceneObject, Shape

UP = np.array([0.0, 0.0, 1.0])


def hand_side(side: str) -> Literal["right", "left"]:
    """The contract's hand literal for a step's side string."""
    return "left" if side == "left" else "right"


@dataclass
class StepInfo:
    """One grounding step as the synthesizer sees it."""

    index: int
    object_id: str
    side: str
    key_start: int
    key_grasp: int
    key_place: int
    key_end: int
    T_start: np.ndarray
    T_target: np.ndarray
    obstacles: PrimitiveSet
    """Static objects and every other object where this step finds it (not the carried one)."""
    start_pose: tuple[list[float], list[float]]
    target_pose: tuple[list[float], list[float]]
    key_stand: int | None = None
    """Rest key standing at the place keyframe's spot when the step carries its object there from the grasp's
    spot (:mod:`favor.motion.carrying`); None when it places from where it grasped."""

    @property
    def key_rest(self) -> int:
        """The rest key the step ends standing on (its start key, or the place spot's)."""
        return self.key_start if self.key_stand is None else self.key_stand


def posed_object(obj: SceneObject, T: np.ndarray) -> SceneObject:
    q = rotmat_to_quat_wxyz(T[:3, :3])
    return obj.model_copy(update={"position": T[:3, 3].tolist(), "rotation": np.asarray(q).tolist()})


def read_steps(scene: Scene, grounding: Grounding, kf: Motion) -> list[StepInfo]:
    n = len(grounding.steps)
    if kf.num_frames != 3 * n:
        raise FavorError(
            "invalid-request",
            f"the keyframe document has {kf.num_frames} frames; {n} grounding steps need {3 * n} (start, grasp, place)",
        )
    grasps = {e.frame: e for e in kf.events if e.type == "grasp"}
    state = {o.id: o for o in scene.objects}
    out = []
    for i, step in enumerate(grounding.steps):
        event = grasps.get(3 * i + 1)
        if event is None or event.object != step.object:
            raise FavorError(
                "invalid-request", f"the keyframe document lacks the grasp event of step {i} at frame {3 * i + 1}"
            )
        if step.object not in state:
            raise FavorError("invalid-request", f"step {i} moves {step.object!r}, which is not in the scene")
        T_start = T_from_pose(step.start_pose.position, step.start_pose.rotation)
        target = (list(step.target_pose.position), list(step.target_pose.rotation))
        placed = _placed_pose(kf, step.object, 3 * i + 2)
        if placed is not None and same_rest(state[step.object].shape, T_from_pose(*target), T_from_pose(*placed)):
            # the keyframes placed it turned about its axis by a symmetry of its shape (the hand carries it
            # rigidly and need not twist): where the grounding puts it, as the hand leaves it
            target = placed
        T_target = T_from_pose(*target)
        others = [o for oid, o in state.items() if oid != step.object]
        out.append(
            StepInfo(
                i, step.object, event.hand, 3 * i, 3 * i + 1, 3 * i + 2, 3 * (i + 1), T_start, T_target,
                PrimitiveSet.from_objects(others),
                (list(step.start_pose.position), list(step.start_pose.rotation)),
                target,
            )
        )  # fmt: skip
        state[step.object] = posed_object(state[step.object], T_target)
    return out


def _placed_pose(kf: Motion, object_id: str, frame: int) -> tuple[list[float], list[float]] | None:
    """The object's pose at the keyframe document's place frame, None when it has no track there."""
    track = kf.objects.get(object_id)
    if track is None or frame >= min(len(track.position), len(track.rotation)):
        return None
    return list(track.position[frame]), list(track.rotation[frame])


def steps_of(steps: list[StepInfo]) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(object id, hand, start pose, target pose) per step, for the metrics."""
    return [(s.object_id, s.side, s.T_start, s.T_target) for s in steps]


def wrist_joint(side: str) -> int:
    """SMPL-X index of a side's wrist joint."""
    return SMPLX_JOINT_NAMES.index(f"{side}_wrist")


def object_points(obj: SceneObject, count: int = 200) -> np.ndarray:
    """``(count, 3)`` surface samples of the object in its own frame (a new array).  The samples of a shape are
    made once per process (a motion asks for them several times a step; a mesh costs ~5 ms to build)."""
    return _shape_points(obj.shape.model_dump_json(), count).copy()


@lru_cache(maxsize=256)
def _shape_points(shape_json: str, count: int) -> np.ndarray:
    shape = TypeAdapter(Shape).validate_json(shape_json)
    return np.asarray(shape_mesh(shape).sample(count, seed=0), dtype=np.float64)


def _with_position(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = p
    return out


def _wrist_path(T_a: np.ndarray, T_b: np.ndarray, s: np.ndarray, detour: Detour) -> np.ndarray:
    out = np.tile(np.eye(4), (len(s), 1, 1))
    out[:, :3, :3] = slerp_rotmats(T_a[:3, :3], T_b[:3, :3], s)
    out[:, :3, 3] = detour_positions(T_a[:3, 3], T_b[:3, 3], s, detour)
    return out


def towards_body(body_xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Horizontal unit vector from the middle of a path towards the body's axis."""
    return horizontal_unit(np.array([*(body_xy - (a[:2] + b[:2]) / 2), 0.0]))


@dataclass
class CarryWalk:
    """How a step that carries its object to another spot walks (:mod:`favor.motion.carrying`)."""

    walk: Callable[[Timeline, np.ndarray], None]
    """Appends the walk phases from the grasp spot's rest key to the place spot's, the grasp fingers held."""
    headings: np.ndarray
    """``(K, 4, 4)`` heading frame of every key."""
    route: np.ndarray
    """``(R, 4, 4)`` heading frames along the walk (from :func:`favor.motion.carrying.route_headings`)."""


def plan_step(
    tl: Timeline,
    info: StepInfo,
    key_wrist: dict[str, np.ndarray],
    keys: BodyParams,
    kin: PoseKinematics,
    palm_normal: np.ndarray,
    hand_local: np.ndarray,
    object_local: np.ndarray,
    reach_obstacles: PrimitiveSet,
    return_obstacles: PrimitiveSet,
    body_xy: np.ndarray,
    options: MotionOptions,
    carry: CarryWalk | None = None,
    straight: Collection[str] = (),
) -> None:
    """Append the phases of one step to ``tl`` (see :mod:`favor.motion.phases`); ``carry`` when the step walks
    its object from the grasp spot to the place spot (``info.key_stand``).  The phases named in ``straight`` get
    their straight minimum-jerk paths, without the clearance search (a learned engine makes their frames; their
    lengths do not depend on the search)."""
    side, fps, timing = info.side, options.fps, options.timing
    share = options.reach_share  # of the rest->grasp joint interpolation done by the end of the reach
    Tw = key_wrist[side]
    T_rest, T_grasp, T_end = Tw[info.key_start], Tw[info.key_grasp], Tw[info.key_end]
    hand = (keys.right_hand_pose if side == "right" else keys.left_hand_pose).detach().double().numpy()
    mean = kin.hand_mean[15:] if side == "right" else kin.hand_mean[:15]
    f_open = -options.open_hand * mean.double().numpy()
    f_start, f_grasp, f_end = hand[info.key_start], hand[info.key_grasp], hand[info.key_end]
    normal_g = T_grasp[:3, :3] @ palm_normal
    T_pre = _with_position(T_grasp, T_grasp[:3, 3] - options.approach_m * normal_g + options.approach_rise_m * UP)
    T_wo = invert_T(T_grasp) @ info.T_start
    T_ow = invert_T(T_wo)
    T_place = info.T_target @ T_ow
    normal_p = T_place[:3, :3] @ palm_normal
    T_post = _with_position(T_place, T_place[:3, 3] - options.approach_m * normal_p + options.approach_rise_m * UP)
    sdf = reach_obstacles if len(reach_obstacles) else None
    carry_sdf = info.obstacles if len(info.obstacles) else None
    back_sdf = return_obstacles if len(return_obstacles) else None
    hold = lambda a, n: np.repeat(a[None], n, axis=0)  # noqa: E731
    lerp = lambda a, b, s: a[None] + (b - a)[None] * s[:, None, None]  # noqa: E731
    step, ks, kg, kp, ke = info.index, info.key_start, info.key_grasp, info.key_place, info.key_end

    def move(
        Ta: np.ndarray,
        Tb: np.ndarray,
        seconds: float,
        points: np.ndarray,
        obst: Any,
        bend: float | None = None,
        body: np.ndarray | None = None,
        through: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Wrist path; ``bend`` caps the detour's rise and swerve (metres; the options' when None); ``body``: the
        pelvis's floor point the swerve keeps to (``body_xy`` when None); ``through``: when no one bulge keeps the
        points out of ``obst`` along the path, a path through a waypoint may (:func:`via_path`: a carry into or
        out of a shelf's compartment)."""
        at = body_xy if body is None else body
        n = frames_for(seconds, fps)
        s = minimum_jerk(phase_taus(n))
        rise = options.max_arc_m if bend is None else min(bend, options.max_arc_m)
        swerve = options.max_swerve_m if bend is None else min(bend, options.max_swerve_m)
        margin = options.clearance_search_m
        detour = clearance_path(
            obst, Ta, Tb, points, options.clearance_m, rise, back=towards_body(at, Ta[:3, 3], Tb[:3, 3]), body_xy=at,
            max_offset=swerve, search_margin_m=margin,
        )  # fmt: skip
        path = _wrist_path(Ta, Tb, s, detour)
        if not through or obst is None:
            return s, path
        gap = path_gap(obst, path, points)
        if min(detour.gap, gap) < 0.0:
            # no one bulge keeps it out: through a waypoint in front of an end
            via = via_path(
                obst, Ta, Tb, points, options.clearance_m, rise, at, max_offset=swerve, search_margin_m=margin
            )
            if via is not None:
                routed = via.poses(Ta, Tb, s)
                if path_gap(obst, routed, points) > gap:
                    return s, routed
        return s, path

    # reach and approach: rest -> pre-grasp (arc) -> grasp (straight)
    d = float(np.linalg.norm(T_pre[:3, 3] - T_rest[:3, 3]))
    s, wrist = move(T_rest, T_pre, move_seconds(d, timing), hand_local, None if "reach" in straight else sdf)
    tl.add("reach", step, ks, kg, share * s, wrist=wrist, fingers=lerp(f_start, f_open, s), side=side)
    s, wrist = move(T_pre, T_grasp, timing.approach_s, hand_local, None)
    tl.add(
        "approach",
        step,
        ks,
        kg,
        share + (1 - share) * s,
        wrist=wrist,
        fingers=hold(f_open, len(s)),
        side=side,
    )
    n = frames_for(timing.fingers_s, fps)
    s = minimum_jerk(phase_taus(n))
    tl.add("grasp", step, kg, kg, np.zeros(n), wrist=hold(T_grasp, n), fingers=lerp(f_open, f_grasp, s), side=side)

    # lift, carry, place: the object's path; the wrist follows through the binding
    hand_in_object = (T_ow[:3, :3] @ hand_local.T).T + T_ow[:3, 3]
    carried_points = np.concatenate([object_local, hand_in_object])
    # straight up off the support and down onto the target: as far as the space above lets the object and the
    # hand go (a shelf's lower board: a few centimetres, then out or in through the front)
    margin = options.headroom_margin_m
    O_lift, O_above = (
        _with_position(T, T[:3, 3] + UP * headroom(carry_sdf, T, carried_points, options.lift_m, margin))
        for T in (info.T_start, info.T_target)
    )  # fmt: skip
    shares = (0.15, 0.85)
    if carry is not None and info.key_stand is not None:
        _carry_walk(tl, info, carry, O_lift, O_above, T_ow, f_grasp, carried_points, object_local, hand_local,
                    move, options)  # fmt: skip
        pin = info.key_stand
        body_xy = carry.headings[info.key_stand][:2, 3]  # the retreat and return stand at the place spot
    else:
        for name, Oa, Ob, seconds, s0, s1, obst in (
            ("lift", info.T_start, O_lift, timing.lift_s, 0.0, shares[0], None),
            ("carry", O_lift, O_above, None, shares[0], shares[1], carry_sdf),
            ("place", O_above, info.T_target, timing.lift_s, shares[1], 1.0, None),
        ):
            if seconds is None:
                seconds = move_seconds(float(np.linalg.norm(Ob[:3, 3] - Oa[:3, 3])), timing, carrying=True)
            s, obj_path = move(
                Oa, Ob, seconds, carried_points, None if name in straight else obst, through=name == "carry"
            )
            tl.add(
                name, step, kg, kp, s0 + (s1 - s0) * s, wrist=obj_path @ T_ow, fingers=hold(f_grasp, len(s)),
                side=side, carried=info.object_id, object_pose=obj_path,
            )  # fmt: skip
        pin = -1
    n = frames_for(timing.fingers_s, fps)
    s = minimum_jerk(phase_taus(n))
    tl.add(
        "release", step, kp, kp, np.zeros(n), wrist=hold(T_place, n), fingers=lerp(f_grasp, f_open, s), side=side,
        pin_key=pin,
    )  # fmt: skip

    # retreat and return to rest; the retreat keeps the open hand off what stands beside the placed object
    # (the wanted gap ramps up from the release's own contact, as at every path end), bending by no more
    # than its own length so it stays as slow as the approach
    s, wrist = move(T_place, T_post, timing.approach_s, hand_local, back_sdf, bend=options.approach_m)
    tl.add(
        "retreat", step, kp, ke, (1 - share) * s, wrist=wrist, fingers=hold(f_open, len(s)), side=side,
        pin_key=pin,
    )  # fmt: skip
    d = float(np.linalg.norm(T_end[:3, 3] - T_post[:3, 3]))
    s, wrist = move(T_post, T_end, move_seconds(d, timing), hand_local, back_sdf)
    # a next step that stands elsewhere gets a walk (and this return ends here); one closer than the gait's
    # min_move_m is reached without one, the feet shifting with the interpolation
    kr = info.key_rest
    same_spot = bool(torch.allclose(keys.transl[kr], keys.transl[ke], atol=1e-3)) and bool(
        torch.allclose(keys.global_orient[kr], keys.global_orient[ke], atol=1e-3)
    )
    tl.add(
        "return", step, kp, ke, (1 - share) + share * s, wrist=wrist, fingers=lerp(f_open, f_end, s),
        side=side, pinned=same_spot, pin_key=pin,
    )  # fmt: skip


def _carry_walk(
    tl: Timeline,
    info: StepInfo,
    carry: CarryWalk,
    O_lift: np.ndarray,
    O_above: np.ndarray,
    T_ow: np.ndarray,
    f_grasp: np.ndarray,
    carried_points: np.ndarray,
    object_local: np.ndarray,
    hand_local: np.ndarray,
    move: Callable[..., tuple[np.ndarray, np.ndarray]],
    options: MotionOptions,
) -> None:
    """lift -> stow -> walk -> carry -> place of a step that carries its object to another spot."""
    from favor.motion.carrying import hold_pose, interpolate_heading

    assert info.key_stand is not None
    side, timing = info.side, options.timing
    step, ks, kg, kp, kst = info.index, info.key_start, info.key_grasp, info.key_place, info.key_stand
    hold = lambda a, n: np.repeat(a[None], n, axis=0)  # noqa: E731
    H_a, H_b = carry.headings[ks], carry.headings[kst]
    lowest = max(float((object_local @ T[:3, :3].T)[:, 2].min() + T[2, 3]) for T in (O_lift, O_above))
    O_hold = hold_pose(
        O_lift, lowest, H_a, side, object_local, T_ow, hand_local, carry.route,
        info.obstacles, options.hold,
    )  # fmt: skip
    O_hold_b = H_b @ np.linalg.inv(H_a) @ O_hold
    carry_sdf = info.obstacles if len(info.obstacles) else None
    # lift off the support, bring the object in to the hold as the trunk straightens up
    s, path = move(info.T_start, O_lift, timing.lift_s, carried_points, None)
    tl.add(
        "lift", step, kg, ks, 0.15 * s, wrist=path @ T_ow, fingers=hold(f_grasp, len(s)), side=side,
        carried=info.object_id, object_pose=path,
    )  # fmt: skip
    d = float(np.linalg.norm(O_hold[:3, 3] - O_lift[:3, 3]))
    s, path = move(O_lift, O_hold, move_seconds(d, timing, carrying=True), carried_points, carry_sdf, through=True)
    tl.add(
        "stow", step, kg, ks, 0.15 + 0.85 * s, wrist=path @ T_ow, fingers=hold(f_grasp, len(s)), side=side,
        carried=info.object_id, object_pose=path,
    )  # fmt: skip
    # walk over with the object held in the body's heading frame
    first = tl.num_frames
    carry.walk(tl, f_grasp)
    W_hold = O_hold @ T_ow
    inv_H_a = np.linalg.inv(H_a)
    for f in range(first, tl.num_frames):
        H = interpolate_heading(carry.headings[tl.key_a[f]], carry.headings[tl.key_b[f]], tl.s[f])
        tl.wrist[f] = H @ inv_H_a @ W_hold
        tl.object_pose[f] = H @ inv_H_a @ O_hold
        tl.carried[f] = info.object_id
    # from the hold to above the target, and down onto it, standing at the place spot
    d = float(np.linalg.norm(O_above[:3, 3] - O_hold_b[:3, 3]))
    for name, Oa, Ob, seconds, s0, s1, obst in (
        ("carry", O_hold_b, O_above, move_seconds(d, timing, carrying=True), 0.0, 0.85, carry_sdf),
        ("place", O_above, info.T_target, timing.lift_s, 0.85, 1.0, None),
    ):
        s, path = move(Oa, Ob, seconds, carried_points, obst, body=H_b[:2, 3], through=name == "carry")
        tl.add(
            name, step, kst, kp, s0 + (s1 - s0) * s, wrist=path @ T_ow, fingers=hold(f_grasp, len(s)), side=side,
            carried=info.object_id, object_pose=path, pin_key=kst,
        )  # fmt: skip


def hold_phase(
    tl: Timeline,
    name: str,
    step: int,
    key: int,
    seconds: float,
    fps: int,
    side: str,
    fingers: np.ndarray,
    pinned: bool = True,
    pin_key: int = -1,
) -> None:
    n = frames_for(seconds, fps)
    tl.add(
        name, step, key, key, np.zeros(n), fingers=np.repeat(fingers[None], n, axis=0), side=side, pinned=pinned,
        pin_key=pin_key,
    )  # fmt: skip
