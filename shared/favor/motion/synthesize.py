"""In-between motion from keyframes: :func:`synthesize_motion`, the motion stage's library entry point.

Input: the scene, the grounding and the keyframe document (``favor.motion/v1`` with three
frames per step: start, grasp, place, and the grasp / release events).  Output: the full
``favor.motion/v1`` motion at ``options.fps``:

1. plan the phases of every step (:mod:`favor.motion.phases`): minimum-jerk wrist paths with
   clearance arcs, durations from distances;
2. interpolate the key poses on SO(3) (:mod:`favor.motion.interpolate`);
3. IK the grasping arm onto its wrist path and the legs onto the planted feet
   (:mod:`favor.motion.ik`, :mod:`favor.motion.feet`);
4. obstacle avoidance, eq. 5 (:mod:`favor.motion.avoidance`);
5. the carried object bound to the hand, eq. 6 (:mod:`favor.motion.carry`);
6. the document and its metrics (:mod:`favor.motion.measure`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyModel, BodyParams, facing_yaw, get_body_model, standing_at, t_pose
from favor.errors import FavorError
from favor.geometry.primitives import world_mesh
from favor.geometry.sdf import PrimitiveSet
from favor.geometry.transforms import T_from_pose, invert_T, rotmat_to_quat_wxyz
from favor.motion.avoidance import AvoidanceReport, avoid_obstacles
from favor.motion.carry import CarryReport, object_frame_sdf, ramp_to, refine_binding
from favor.motion.config import MotionOptions
from favor.motion.feet import pin_feet
from favor.motion.fingers import FingerReport, limit_opening
from favor.motion.free_arm import FreeArmReport, plan_free_arm
from favor.motion.ik import arm_chain, ease_jumps, solve_chain
from favor.motion.interpolate import PoseTrack, interpolate_keys
from favor.motion.kinematics import Posed, PoseKinematics, transform_of_joint
from favor.motion.phases import PhaseSpan, Timeline
from favor.motion.trajectories import (
    Detour,
    clearance_path,
    detour_positions,
    frames_for,
    horizontal_unit,
    minimum_jerk,
    move_seconds,
    phase_taus,
    slerp_rotmats,
)
from favor.motion.walk import ANKLE, SIDES, WalkPlan, clearance_detour, needs_walk, plan_walk, solve_legs
from favor.schemas.motion import Event, Frames, Grounding, Motion, ObjectTrack
from favor.schemas.scene import Scene, SceneObject

UP = np.array([0.0, 0.0, 1.0])
REACH_SHARE = 0.85
"""Share of the rest->grasp joint interpolation done by the end of the reach (the rest in the approach)."""


def _side(side: str) -> Literal["right", "left"]:
    """The contract's hand literal for a step's side string."""
    return "left" if side == "left" else "right"


MAX_JOINT_STEP_RAD_S = 8.0
"""An arm joint turning faster than this (rad/s) between two IK'd frames has flipped branch."""
EASE_S = 0.15
"""A branch flip is spread over this long either side, seconds."""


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


@dataclass
class Synthesis:
    """A synthesized motion with its diagnostics."""

    motion: Motion
    timeline: Timeline
    track: PoseTrack
    seconds: dict[str, float] = field(default_factory=dict)
    """Wall time per part (plan, interpolate, ik, feet, free_arm, avoidance, carry, assemble, metrics, total)."""
    avoidance: list[AvoidanceReport] = field(default_factory=list)
    carry: list[CarryReport] = field(default_factory=list)
    object_tracks: dict[str, np.ndarray] = field(default_factory=dict)
    """``(T, 4, 4)`` world pose of every moved object per frame."""
    fingers: list[FingerReport] = field(default_factory=list)
    free_arm: list[FreeArmReport] = field(default_factory=list)


def _posed(obj: SceneObject, T: np.ndarray) -> SceneObject:
    q = rotmat_to_quat_wxyz(T[:3, :3])
    return obj.model_copy(update={"position": T[:3, 3].tolist(), "rotation": np.asarray(q).tolist()})


def _keys(model: BodyModel, kf: Motion, steps: int, options: MotionOptions) -> BodyParams:
    keys = BodyParams.from_frames(kf.frames.model_dump(), kf.body.betas)
    if options.start_pose == "t-pose":
        with torch.no_grad():
            joints = model(keys).joints
        for i in range(steps):
            k = 3 * i
            pelvis = joints[k, 0]
            yaw = float(facing_yaw(joints[k : k + 1])[0])
            tp = standing_at(model, keys.betas[k], float(pelvis[0]), float(pelvis[1]), yaw, pose=t_pose(1))
            for name, value in tp.tensors().items():
                getattr(keys, name)[k] = value[0]
    return BodyParams.cat([keys, keys.index(3 * (steps - 1))])  # the final rest pose is the last start


def _steps(scene: Scene, grounding: Grounding, kf: Motion) -> list[StepInfo]:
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
        T_target = T_from_pose(step.target_pose.position, step.target_pose.rotation)
        others = [o for oid, o in state.items() if oid != step.object]
        out.append(
            StepInfo(
                i, step.object, event.hand, 3 * i, 3 * i + 1, 3 * i + 2, 3 * (i + 1), T_start, T_target,
                PrimitiveSet.from_objects(others),
                (list(step.start_pose.position), list(step.start_pose.rotation)),
                (list(step.target_pose.position), list(step.target_pose.rotation)),
            )
        )  # fmt: skip
        state[step.object] = _posed(state[step.object], T_target)
    return out


def _with_position(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = p
    return out


def _wrist_path(T_a: np.ndarray, T_b: np.ndarray, s: np.ndarray, detour: Detour) -> np.ndarray:
    out = np.tile(np.eye(4), (len(s), 1, 1))
    out[:, :3, :3] = slerp_rotmats(T_a[:3, :3], T_b[:3, :3], s)
    out[:, :3, 3] = detour_positions(T_a[:3, 3], T_b[:3, 3], s, detour)
    return out


def _towards(body_xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Horizontal unit vector from the middle of a path towards the body's axis."""
    return horizontal_unit(np.array([*(body_xy - (a[:2] + b[:2]) / 2), 0.0]))


def _plan_step(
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
) -> None:
    """Append the phases of one step to ``tl`` (see :mod:`favor.motion.phases`)."""
    side, fps, timing = info.side, options.fps, options.timing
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
    hold = lambda a, n: np.repeat(a[None], n, axis=0)  # noqa: E731
    lerp = lambda a, b, s: a[None] + (b - a)[None] * s[:, None, None]  # noqa: E731
    step, ks, kg, kp, ke = info.index, info.key_start, info.key_grasp, info.key_place, info.key_end

    def move(
        Ta: np.ndarray, Tb: np.ndarray, seconds: float, points: np.ndarray, obst: Any
    ) -> tuple[np.ndarray, np.ndarray]:
        n = frames_for(seconds, fps)
        s = minimum_jerk(phase_taus(n))
        detour = clearance_path(
            obst, Ta, Tb, points, options.clearance_m, options.max_arc_m,
            back=_towards(body_xy, Ta[:3, 3], Tb[:3, 3]), body_xy=body_xy, max_offset=options.max_swerve_m,
        )  # fmt: skip
        return s, _wrist_path(Ta, Tb, s, detour)

    # reach and approach: rest -> pre-grasp (arc) -> grasp (straight)
    d = float(np.linalg.norm(T_pre[:3, 3] - T_rest[:3, 3]))
    s, wrist = move(T_rest, T_pre, move_seconds(d, timing), hand_local, sdf)
    tl.add("reach", step, ks, kg, REACH_SHARE * s, wrist=wrist, fingers=lerp(f_start, f_open, s), side=side)
    s, wrist = move(T_pre, T_grasp, timing.approach_s, hand_local, None)
    tl.add(
        "approach",
        step,
        ks,
        kg,
        REACH_SHARE + (1 - REACH_SHARE) * s,
        wrist=wrist,
        fingers=hold(f_open, len(s)),
        side=side,
    )
    n = frames_for(timing.fingers_s, fps)
    s = minimum_jerk(phase_taus(n))
    tl.add("grasp", step, kg, kg, np.zeros(n), wrist=hold(T_grasp, n), fingers=lerp(f_open, f_grasp, s), side=side)

    # lift, carry, place: the object's path; the wrist follows through the binding
    up = options.lift_m * UP
    O_lift, O_above = (
        _with_position(info.T_start, info.T_start[:3, 3] + up),
        _with_position(info.T_target, info.T_target[:3, 3] + up),
    )
    hand_in_object = (T_ow[:3, :3] @ hand_local.T).T + T_ow[:3, 3]
    carried_points = np.concatenate([object_local, hand_in_object])
    shares = (0.15, 0.85)
    for name, Oa, Ob, seconds, s0, s1, obst in (
        ("lift", info.T_start, O_lift, timing.lift_s, 0.0, shares[0], None),
        ("carry", O_lift, O_above, None, shares[0], shares[1], carry_sdf),
        ("place", O_above, info.T_target, timing.lift_s, shares[1], 1.0, None),
    ):
        if seconds is None:
            seconds = move_seconds(float(np.linalg.norm(Ob[:3, 3] - Oa[:3, 3])), timing, carrying=True)
        s, obj_path = move(Oa, Ob, seconds, carried_points, obst)
        tl.add(
            name, step, kg, kp, s0 + (s1 - s0) * s, wrist=obj_path @ T_ow, fingers=hold(f_grasp, len(s)), side=side,
            carried=info.object_id, object_pose=obj_path,
        )  # fmt: skip
    n = frames_for(timing.fingers_s, fps)
    s = minimum_jerk(phase_taus(n))
    tl.add("release", step, kp, kp, np.zeros(n), wrist=hold(T_place, n), fingers=lerp(f_grasp, f_open, s), side=side)

    # retreat and return to rest
    s, wrist = move(T_place, T_post, timing.approach_s, hand_local, None)
    tl.add("retreat", step, kp, ke, (1 - REACH_SHARE) * s, wrist=wrist, fingers=hold(f_open, len(s)), side=side)
    d = float(np.linalg.norm(T_end[:3, 3] - T_post[:3, 3]))
    s, wrist = move(
        T_post, T_end, move_seconds(d, timing), hand_local, return_obstacles if len(return_obstacles) else None
    )
    # a next step that stands elsewhere gets a walk (and this return ends here); one closer than the gait's
    # min_move_m is reached without one, the feet shifting with the interpolation
    same_spot = bool(torch.allclose(keys.transl[ks], keys.transl[ke], atol=1e-3)) and bool(
        torch.allclose(keys.global_orient[ks], keys.global_orient[ke], atol=1e-3)
    )
    tl.add(
        "return", step, kp, ke, (1 - REACH_SHARE) + REACH_SHARE * s, wrist=wrist, fingers=lerp(f_open, f_end, s),
        side=side, pinned=same_spot,
    )  # fmt: skip


@dataclass(frozen=True)
class Walk:
    """A walk phase of the timeline: its frames, its footsteps, the key it starts from."""

    frames: np.ndarray
    plan: WalkPlan
    key_from: int
    start: dict[str, np.ndarray]
    end: dict[str, np.ndarray]
    """Ankle transforms per side at the walk's two ends."""
    obstacles: PrimitiveSet


def _with_human(model: BodyModel, scene: Scene, keys: BodyParams) -> tuple[BodyParams, int | None]:
    """``keys`` plus the first key's pose standing where ``scene.human`` puts the avatar (its index), if given."""
    if scene.human is None:
        return keys, None
    x, y = scene.human.position
    first = keys.index(0)
    start = standing_at(model, keys.betas[0], float(x), float(y), float(scene.human.yaw), pose=first)
    return BodyParams.cat([keys, start]), keys.batch_size


def _walk(
    tl: Timeline,
    step: int,
    key_a: int,
    key_b: int,
    key_posed: Posed,
    side: str,
    fingers: np.ndarray,
    obstacles: PrimitiveSet,
    options: MotionOptions,
) -> Walk:
    """Append a walk from key ``key_a``'s spot to ``key_b``'s (:mod:`favor.motion.walk`)."""
    ankles = {s: transform_of_joint(key_posed, ANKLE[s]).double().numpy() for s in SIDES}
    start, end = {s: ankles[s][key_a] for s in SIDES}, {s: ankles[s][key_b] for s in SIDES}
    plan = plan_walk(start, end, options.fps, options.gait)
    n = plan.num_frames
    span = tl.add(
        "walk", step, key_a, key_b, plan.progress, fingers=np.repeat(fingers[None], n, axis=0), side=side, pinned=False
    )
    return Walk(np.arange(span.first, span.last + 1), plan, key_a, start, end, obstacles)


def _hold(
    tl: Timeline,
    name: str,
    step: int,
    key: int,
    seconds: float,
    fps: int,
    side: str,
    fingers: np.ndarray,
    pinned: bool = True,
) -> None:
    n = frames_for(seconds, fps)
    tl.add(name, step, key, key, np.zeros(n), fingers=np.repeat(fingers[None], n, axis=0), side=side, pinned=pinned)


def _object_points(obj: SceneObject, count: int = 200) -> np.ndarray:
    """``(count, 3)`` surface samples of the object in its own frame."""
    at_origin = obj.model_copy(update={"position": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]})
    return np.asarray(world_mesh(at_origin).sample(count, seed=0), dtype=np.float64)


def synthesize_detailed(
    scene: Scene,
    grounding: Grounding | dict[str, Any] | None,
    keyframes: Motion | dict[str, Any],
    options: MotionOptions | None = None,
    *,
    model: BodyModel | None = None,
    job_id: str | None = None,
    measure: bool = True,
) -> Synthesis:
    """:func:`synthesize_motion` with its timeline, per-part timings and optimizer reports."""
    from favor.motion.measure import measure_motion

    options = options or MotionOptions()
    clock = {"start": time.perf_counter()}
    seconds: dict[str, float] = {}

    def lap(name: str) -> None:
        now = time.perf_counter()
        seconds[name] = now - clock["start"]
        clock["start"] = now

    kf = keyframes if isinstance(keyframes, Motion) else Motion.model_validate(keyframes)
    g_raw = grounding if grounding is not None else kf.grounding
    if g_raw is None:
        raise FavorError("invalid-request", "no grounding: pass one or use a keyframe document that carries it")
    g = g_raw if isinstance(g_raw, Grounding) else Grounding.model_validate(g_raw)
    model = model or get_body_model()
    with torch.inference_mode(False):
        steps = _steps(scene, g, kf)
        keys = _keys(model, kf, len(steps), options)
        keys, human_key = _with_human(model, scene, keys)
        kin = PoseKinematics(model, keys.betas[0])
        key_local = kin.local_rotmats(keys)
        key_posed = kin.pose(keys)
        key_wrist = {s: transform_of_joint(key_posed, kin_index(s)).double().numpy() for s in ("left", "right")}
        regions = model.regions
        objects = {o.id: o for o in scene.objects}
        pelvis_T = transform_of_joint(key_posed, 0).double().numpy()

        tl = Timeline()
        around: dict[int, tuple[PrimitiveSet, PrimitiveSet]] = {}
        walks: list[Walk] = []
        first = steps[0]
        f0 = _fingers(keys, first.side, first.key_start)
        if human_key is not None and needs_walk(pelvis_T[human_key], pelvis_T[first.key_start], options.gait):
            # the avatar starts where the scene puts it and walks to the first standing spot
            _hold(tl, "hold", 0, human_key, options.timing.hold_s, options.fps, first.side, f0, pinned=False)
            walks.append(_walk(tl, 0, human_key, first.key_start, key_posed, first.side, f0, first.obstacles, options))
        else:
            _hold(tl, "hold", 0, first.key_start, options.timing.hold_s, options.fps, first.side, f0)
        for info in steps:
            walk_after = info.index < len(steps) - 1 and needs_walk(
                pelvis_T[info.key_start], pelvis_T[info.key_end], options.gait
            )
            obj = objects[info.object_id]
            hand_ids = regions.hand(_side(info.side)).vertices[::8]
            with torch.no_grad():
                hv = kin.skin(key_posed, hand_ids)[info.key_grasp].double().numpy()
            Tg = key_wrist[info.side][info.key_grasp]
            hand_local = (hv - Tg[:3, 3]) @ Tg[:3, :3]
            others = list(info.obstacles.primitives)
            reach = PrimitiveSet(others + PrimitiveSet.from_objects([_posed(obj, info.T_start)]).primitives)
            back = PrimitiveSet(others + PrimitiveSet.from_objects([_posed(obj, info.T_target)]).primitives)
            around[info.index] = (reach, back)
            _plan_step(
                tl, replace(info, key_end=info.key_start) if walk_after else info, key_wrist, keys, kin,
                np.asarray(regions.hand(_side(info.side)).palm_normal), hand_local, _object_points(obj), reach, back,
                pelvis_T[info.key_start, :2, 3], options,
            )  # fmt: skip
            if walk_after:  # back to rest where it stands, then over to the next step's spot
                f_rest = _fingers(keys, info.side, info.key_start)
                nxt = steps[info.index + 1]
                walks.append(
                    _walk(
                        tl, info.index, info.key_start, info.key_end, key_posed, info.side, f_rest, nxt.obstacles,
                        options,
                    )
                )  # fmt: skip
        last = steps[-1]
        _hold(
            tl,
            "hold",
            last.index,
            last.key_end,
            options.timing.hold_s,
            options.fps,
            last.side,
            _fingers(keys, last.side, last.key_end),
        )
        arrays = tl.arrays()
        lap("plan")

        track = interpolate_keys(kin, keys, arrays.key_a, arrays.key_b, arrays.s)
        sides = np.asarray(tl.side)
        for side in ("left", "right"):
            rows = torch.as_tensor(np.flatnonzero(sides == side))
            track.hand(side)[rows] = torch.as_tensor(arrays.fingers, dtype=kin.dtype)[rows]
        track.refresh_hands(kin.hand_mean)
        lap("interpolate")

        wrist_targets: dict[str, torch.Tensor] = {}
        has_target = ~np.isnan(arrays.wrist[:, 0, 0])
        for side in ("left", "right"):
            mask = has_target & (sides == side)
            target = torch.as_tensor(arrays.wrist, dtype=kin.dtype)
            pos = torch.where(torch.as_tensor(mask)[:, None], target[:, :3, 3], torch.nan)
            wrist_targets[side] = pos
            if not mask.any():
                continue
            result = solve_chain(
                kin, track.local, track.transl, arm_chain(side), torch.nan_to_num(target[:, :3, 3]),
                torch.nan_to_num(target[:, :3, :3]), iters=options.ik_iters, damping=options.ik_damping,
                active=torch.as_tensor(mask),
            )  # fmt: skip
            eased, _ = ease_jumps(
                result.local, arm_chain(side).joints, torch.as_tensor(mask),
                max_step_rad=MAX_JOINT_STEP_RAD_S / options.fps, radius=round(EASE_S * options.fps),
            )  # fmt: skip
            track.local = eased
        lap("ik")

        for info in steps:
            frames = np.flatnonzero(arrays.pinned_step == info.index)
            anchor = kin.pose_rotmats(
                key_local[info.key_start : info.key_start + 1], keys.transl[info.key_start : info.key_start + 1]
            )
            pin_feet(kin, track, frames, anchor, key_local[info.key_start : info.key_start + 1])
        for walk in walks:
            rows = torch.as_tensor(walk.frames)
            straight = track.local[rows].clone(), track.transl[rows].clone()
            solve_legs(kin, track, walk.frames, walk.plan, key_local[walk.key_from])
            away = clearance_detour(kin, track, walk.frames, walk.obstacles, regions.collision_vertices)
            if away is not None:  # the legs or hips brush a table edge: bow the walk out and solve again
                track.local[rows], track.transl[rows] = straight
                plan = plan_walk(walk.start, walk.end, options.fps, options.gait, away)
                solve_legs(kin, track, walk.frames, plan, key_local[walk.key_from])
        lap("feet")

        free_reports = _free_arm(kin, track, tl, steps, around, options) if options.free_arm else []
        lap("free_arm")

        reports: list[AvoidanceReport] = []
        finger_reports: list[FingerReport] = []
        if options.avoid:
            for info in steps:
                frozen: set[int] = set()
                for name in ("grasp", "release"):
                    span = tl.span(name, info.index)
                    frozen.update(range(span.first - 1, span.last + 1))
                frames = np.asarray(
                    [f for f in range(tl.num_frames) if _step_of(tl, f) == info.index and f not in frozen]
                )
                reports.append(
                    avoid_obstacles(
                        kin, track, frames, info.obstacles, regions.collision_vertices, wrist_targets, options
                    )
                )
        for info in steps:
            finger_reports += _limit_fingers(kin, track, tl, info, keys, regions, around[info.index])
        lap("avoidance")

        object_tracks, carry_reports = _objects(tl, steps, kin, track, objects, regions, options)
        lap("carry")

        motion = _assemble(kf, g, tl, track, steps, object_tracks, job_id, options)
        lap("assemble")
        if measure:
            motion.metrics.update(measure_motion(model, scene, motion, steps_of(steps), object_tracks))
        lap("metrics")
    seconds["total"] = sum(seconds.values())
    return Synthesis(motion, tl, track, seconds, reports, carry_reports, object_tracks, finger_reports, free_reports)


def _free_arm(
    kin: PoseKinematics,
    track: PoseTrack,
    tl: Timeline,
    steps: list[StepInfo],
    around: dict[int, tuple[PrimitiveSet, PrimitiveSet]],
    options: MotionOptions,
) -> list[FreeArmReport]:
    """:func:`plan_free_arm` over the timeline: the object is an obstacle where it rests, not while carried."""
    regions = kin.model.regions
    sides = tl.side

    def obstacles(ph: PhaseSpan) -> PrimitiveSet:
        reach, back = around[ph.step]
        if ph.first <= tl.span("grasp", ph.step).last:
            return reach
        if ph.first <= tl.span("release", ph.step).last:
            return steps[ph.step].obstacles
        return back

    collision = np.asarray(regions.collision_vertices)
    dominant = kin.skin_joints[torch.as_tensor(collision), 0].numpy()
    arm_ids = {}
    for s in ("left", "right"):
        forearm = np.isin(dominant, [SMPLX_JOINT_NAMES.index(f"{s}_elbow"), SMPLX_JOINT_NAMES.index(f"{s}_wrist")])
        arm_ids[s] = np.unique(np.concatenate([collision[forearm], regions.hand(_side(s)).vertices[::4]]))
    return plan_free_arm(
        kin, track, tl.phases, lambda ph: sides[ph.first], obstacles,
        lambda s: regions.hand(_side(s)).vertices[::8], arm_ids.__getitem__, options,
    )  # fmt: skip


def _limit_fingers(
    kin: PoseKinematics,
    track: PoseTrack,
    tl: Timeline,
    info: StepInfo,
    keys: BodyParams,
    regions: Any,
    around: tuple[PrimitiveSet, PrimitiveSet],
) -> list[FingerReport]:
    """Keep the opening hand out of the scene around the grasp (object at its start) and the release (at its target)."""
    side = _side(info.side)
    hand = keys.right_hand_pose if side == "right" else keys.left_hand_pose
    ids = regions.hand(side).vertices[::2]
    out = []
    for phases, obstacles in ((("approach", "grasp"), around[0]), (("release", "retreat"), around[1])):
        first, last = tl.span(phases[0], info.index).first, tl.span(phases[1], info.index).last
        out.append(limit_opening(kin, track, np.arange(first, last + 1), side, hand[info.key_grasp], obstacles, ids))
    return out


def kin_index(side: str) -> int:
    from favor.body import SMPLX_JOINT_NAMES

    return SMPLX_JOINT_NAMES.index(f"{side}_wrist")


def _fingers(keys: BodyParams, side: str, key: int) -> np.ndarray:
    hand = keys.right_hand_pose if side == "right" else keys.left_hand_pose
    return hand[key].detach().double().numpy()


def _step_of(tl: Timeline, frame: int) -> int:
    for p in tl.phases:
        if p.first <= frame <= p.last:
            return p.step
    return -1


def steps_of(steps: list[StepInfo]) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(object id, hand, start pose, target pose) per step, for the metrics."""
    return [(s.object_id, s.side, s.T_start, s.T_target) for s in steps]


def _objects(
    tl: Timeline,
    steps: list[StepInfo],
    kin: PoseKinematics,
    track: PoseTrack,
    objects: dict[str, SceneObject],
    regions: Any,
    options: MotionOptions,
) -> tuple[dict[str, np.ndarray], list[CarryReport]]:
    """World pose per frame of every moved object: static, carried (eq. 6), then exactly at its target."""
    n = tl.num_frames
    out: dict[str, np.ndarray] = {}
    reports = []
    for info in steps:
        if info.object_id not in out:
            out[info.object_id] = np.repeat(info.T_start[None], n, axis=0)
        grasp, place = tl.span("grasp", info.index), tl.span("place", info.index)
        frames = np.arange(grasp.last, place.last + 1)  # the grasp frame to the release frame
        idx = torch.as_tensor(frames)
        with torch.no_grad():
            posed = kin.pose_rotmats(track.local[idx], track.transl[idx])
            T_wrist = transform_of_joint(posed, kin_index(info.side)).double()
            hand = kin.skin(posed, regions.hand(_side(info.side)).vertices[::6]).double()
        T_wo = invert_T(T_wrist[0].numpy()) @ info.T_start
        ramp_in = np.clip(np.arange(len(frames)) / max(1.0, 0.15 * options.fps), 0.0, 1.0)
        window = torch.as_tensor(np.minimum(ramp_in, ramp_in[::-1]))
        sdf = object_frame_sdf(objects[info.object_id])
        D, before, after, refined = refine_binding(
            T_wrist, hand, T_wo, sdf, window, options.carry_iters if options.carry_refine else 0
        )
        poses = (T_wrist @ torch.as_tensor(T_wo) @ D).numpy()
        poses[0] = info.T_start
        place_frames = np.arange(place.first, place.last + 1) - frames[0]
        ramp = minimum_jerk(np.linspace(0.0, 1.0, len(place_frames) + 1)[1:])
        residual = float(np.linalg.norm(poses[-1][:3, 3] - info.T_target[:3, 3]))
        poses[place_frames] = ramp_to(poses[place_frames], info.T_target, ramp)
        samples = _object_points(objects[info.object_id], 150)
        lift = np.arange(grasp.last, tl.span("lift", info.index).last + 1) - frames[0]
        poses[lift] = _above_support(poses[lift], info.obstacles, samples, rest=0)
        poses[place_frames] = _above_support(poses[place_frames], info.obstacles, samples, rest=-1)
        track_T = out[info.object_id]
        track_T[frames] = poses
        track_T[place.last :] = info.T_target
        reports.append(CarryReport(len(frames), refined, before, after, residual))
    return out, reports


def _above_support(poses: np.ndarray, obstacles: PrimitiveSet, points_local: np.ndarray, rest: int) -> np.ndarray:
    """Raise ``(F, 4, 4)`` object poses so the object sinks no deeper into the obstacles than at rest.

    While it leaves or reaches its support the object follows the wrist, and the wrist may sit a
    few millimetres low where the arm gave way to an obstacle (eq. 5): a hand does not press an
    object into the table, so the object rises by the excess depth instead.  ``rest`` is the
    row resting on the support (the grasp frame, or the release frame); it is left as it is, and
    its own reading (a resting contact, or a mesh's primitive approximation) is the allowance.
    """
    if len(obstacles) == 0:
        return poses
    world = np.einsum("fij,kj->fki", poses[:, :3, :3], points_local) + poses[:, None, :3, 3]
    with torch.no_grad():
        depth = (-obstacles(torch.as_tensor(world, dtype=torch.float32)).min(dim=1).values).clamp(min=0.0)
    excess = (depth - depth[rest]).clamp(min=0.0).double().numpy()
    out = poses.copy()
    out[:, 2, 3] += excess
    return out


def _quats(R: np.ndarray) -> np.ndarray:
    q = np.asarray(rotmat_to_quat_wxyz(R), dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _assemble(
    kf: Motion,
    g: Grounding,
    tl: Timeline,
    track: PoseTrack,
    steps: list[StepInfo],
    object_tracks: dict[str, np.ndarray],
    job_id: str | None,
    options: MotionOptions,
) -> Motion:
    n = tl.num_frames
    frames = Frames(**track.to_params().to_frames())
    tracks = {}
    for oid, T in object_tracks.items():
        pos = T[:, :3, 3].tolist()
        rot = _quats(T[:, :3, :3]).tolist()
        # untouched and placed frames carry the grounding's poses verbatim (no round-off drift)
        for info in steps:
            if info.object_id != oid:
                continue
            grasp, place = tl.span("grasp", info.index).last, tl.span("place", info.index).last
            for f in range(n):
                if f <= grasp and info.index == min(s.index for s in steps if s.object_id == oid):
                    pos[f], rot[f] = list(info.start_pose[0]), list(info.start_pose[1])
                if f >= place:
                    pos[f], rot[f] = list(info.target_pose[0]), list(info.target_pose[1])
        tracks[oid] = ObjectTrack(position=pos, rotation=rot)
    events = []
    for info in steps:
        grasp, place = tl.span("grasp", info.index).last, tl.span("place", info.index).last
        events.append(Event(frame=grasp, type="grasp", object=info.object_id, hand=_side(info.side)))
        events.append(Event(frame=place, type="release", object=info.object_id, hand=_side(info.side)))
    return Motion(
        job_id=job_id if job_id is not None else kf.job_id,
        fps=options.fps,
        num_frames=n,
        body=kf.body,
        frames=frames,
        objects=tracks,
        events=events,
        grounding=g,
        metrics={},
    )


def synthesize_motion(
    scene: Scene,
    grounding: Grounding | dict[str, Any] | None,
    keyframes: Motion | dict[str, Any],
    options: MotionOptions | None = None,
    *,
    model: BodyModel | None = None,
    job_id: str | None = None,
) -> Motion:
    """The full ``favor.motion/v1`` rearrangement motion from the keyframe document.

    Args:
        scene: the scene (objects where the instruction finds them).
        grounding: the grounding (its steps' start and target poses); the keyframe document's when None.
        keyframes: ``favor.motion/v1`` with three frames per step (start, grasp, place) and grasp events.
        options: timing, paths and optimizer budgets (``fps`` 30 by default).
        model: the body model; the configured one when None.
        job_id: written to the document.

    Raises:
        FavorError: ``invalid-request`` when the keyframe document does not match the grounding.
    """
    return synthesize_detailed(scene, grounding, keyframes, options, model=model, job_id=job_id).motion
