"""In-between motion from keyframes: :func:`synthesize_motion`, the motion stage's library entry point.

Input: the scene, the grounding and the keyframe document (``favor.motion/v1`` with three
frames per step: start, grasp, place, and the grasp / release events).  Output: the full
``favor.motion/v1`` motion at ``options.fps``:

1. plan the phases of every step (:mod:`favor.motion.steps`, :mod:`favor.motion.phases`):
   minimum-jerk wrist paths with clearance arcs, durations from distances, walks between
   standing spots (:mod:`favor.motion.walk`);
2. interpolate the key poses on SO(3) (:mod:`favor.motion.interpolate`);
3. IK the grasping arm onto its wrist path and the legs onto the planted feet
   (:mod:`favor.motion.ik`, :mod:`favor.motion.feet`), then the free arm around obstacles
   (:mod:`favor.motion.free_arm`);
4. obstacle avoidance, eq. 5 (:mod:`favor.motion.avoidance`), and the finger opening held back
   by the scene (:mod:`favor.motion.fingers`);
5. the carried object bound to the hand, eq. 6 (:mod:`favor.motion.carry`, :mod:`favor.motion.objects`);
6. the document and its metrics (:mod:`favor.motion.measure`).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from favor.body import BodyModel, BodyParams, facing_yaw, get_body_model, standing_at, t_pose
from favor.errors import FavorError
from favor.geometry.sdf import PrimitiveSet
from favor.geometry.transforms import rotmat_to_quat_wxyz
from favor.motion.avoidance import AvoidanceReport, avoid_obstacles
from favor.motion.carry import CarryReport
from favor.motion.carrying import key_headings, place_stands, route_headings
from favor.motion.config import MotionOptions
from favor.motion.feet import pin_feet
from favor.motion.fingers import FingerReport, limit_opening
from favor.motion.free_arm import FreeArmReport, plan_free_arms, swing_arms
from favor.motion.ik import arm_chain, ease_branch_flips, solve_chain
from favor.motion.interpolate import PoseTrack, interpolate_keys
from favor.motion.kinematics import Posed, PoseKinematics, transform_of_joint
from favor.motion.objects import object_poses
from favor.motion.phases import Timeline
from favor.motion.route import Floor, plan_route, route_yaws
from favor.motion.steps import (
    CarryWalk,
    StepInfo,
    hand_side,
    hold_phase,
    object_points,
    plan_step,
    posed_object,
    read_steps,
    steps_of,
    wrist_joint,
)
from favor.motion.walk import Walk, add_walk, clearance_detour, needs_walk, plan_walk, solve_legs
from favor.schemas.motion import Event, Frames, Grounding, Motion, ObjectTrack
from favor.schemas.scene import Scene


@dataclass
class Synthesis:
    """A synthesized motion with its diagnostics."""

    motion: Motion
    timeline: Timeline
    track: PoseTrack
    seconds: dict[str, float] = field(default_factory=dict)
    """Wall time per part (plan, interpolate, ik, feet, inbetween, free_arm, avoidance, carry, assemble, metrics,
    total)."""
    avoidance: list[AvoidanceReport] = field(default_factory=list)
    carry: list[CarryReport] = field(default_factory=list)
    object_tracks: dict[str, np.ndarray] = field(default_factory=dict)
    """``(T, 4, 4)`` world pose of every moved object per frame."""
    fingers: list[FingerReport] = field(default_factory=list)
    free_arm: list[FreeArmReport] = field(default_factory=list)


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


def _with_human(model: BodyModel, scene: Scene, keys: BodyParams) -> tuple[BodyParams, int | None]:
    """``keys`` plus the first key's pose standing where ``scene.human`` puts the avatar (its index), if given."""
    if scene.human is None:
        return keys, None
    x, y = scene.human.position
    first = keys.index(0)
    start = standing_at(model, keys.betas[0], float(x), float(y), float(scene.human.yaw), pose=first)
    return BodyParams.cat([keys, start]), keys.batch_size


def _with_routes(
    model: BodyModel,
    kin: PoseKinematics,
    scene: Scene,
    keys: BodyParams,
    pairs: list[tuple[int, int]],
    options: MotionOptions,
) -> tuple[BodyParams, dict[tuple[int, int], list[int]]]:
    """``keys`` plus a standing key at each waypoint of the floor route of each walk ``(key_a, key_b)``.

    Returns the keys and, per walk, the indices of its waypoint keys in order (empty: the straight walk
    is clear).  A waypoint key stands like ``key_a`` at the waypoint, facing along the route.
    """
    if not pairs:
        return keys, {}
    floor = Floor.of(scene, options.route)
    with torch.no_grad():
        pelvis = kin.pose(keys).positions[:, 0].double().numpy()  # joints only: no skinning
    extra: list[BodyParams] = []
    routes: dict[tuple[int, int], list[int]] = {}
    for a, b in pairs:
        via = plan_route(pelvis[a, :2], pelvis[b, :2], floor)
        yaws = route_yaws(pelvis[a, :2], via, pelvis[b, :2])
        routes[(a, b)] = []
        for p, yaw in zip(via, yaws, strict=True):
            extra.append(standing_at(model, keys.betas[a], float(p[0]), float(p[1]), yaw, pose=keys.index(a)))
            routes[(a, b)].append(keys.batch_size + len(extra) - 1)
    return (BodyParams.cat([keys, *extra]) if extra else keys), routes


def _route_walks(
    tl: Timeline,
    step: int,
    key_a: int,
    key_b: int,
    via: list[int],
    key_posed: Posed,
    side: str,
    fingers: np.ndarray,
    obstacles: PrimitiveSet,
    options: MotionOptions,
) -> list[Walk]:
    """The walk from ``key_a`` to ``key_b`` by way of the waypoint keys ``via``: one straight walk a leg."""
    chain = [key_a, *via, key_b]
    return [
        add_walk(tl, step, k0, k1, key_posed, side, fingers, obstacles, options) for k0, k1 in itertools.pairwise(chain)
    ]


def _with_stands(
    model: BodyModel, kin: PoseKinematics, keys: BodyParams, steps: list[StepInfo], options: MotionOptions
) -> tuple[BodyParams, list[StepInfo]]:
    """``keys`` plus a rest key at the place spot of each step that carries its object there
    (:func:`favor.motion.carrying.place_stands`), and the steps knowing it; a last such step ends (the final
    rest key) standing there."""
    keys, stands = place_stands(
        model, kin, keys, [s.key_start for s in steps], [s.key_place for s in steps], options.gait
    )
    out = [replace(s, key_stand=stands.get(s.key_place)) for s in steps]
    last = out[-1]
    if last.key_stand is not None:
        for name, value in keys.index(last.key_stand).tensors().items():
            getattr(keys, name)[last.key_end] = value[0]
    return keys, out


def _carry_walker(
    walks: list[Walk], info: StepInfo, via: list[int], key_posed: Posed, options: MotionOptions
) -> Callable[[Timeline, np.ndarray], None]:
    """The walk of a step that carries its object from its start key to its place spot's rest key."""

    def walk(tl: Timeline, fingers: np.ndarray) -> None:
        assert info.key_stand is not None
        walks.extend(
            _route_walks(
                tl,
                info.index,
                info.key_start,
                info.key_stand,
                via,
                key_posed,
                info.side,
                fingers,
                info.obstacles,
                options,
            )
        )

    return walk


def synthesize_detailed(
    scene: Scene,
    grounding: Grounding | dict[str, Any] | None,
    keyframes: Motion | dict[str, Any],
    options: MotionOptions | None = None,
    *,
    model: BodyModel | None = None,
    job_id: str | None = None,
    measure: bool = True,
    inbetween: Callable[..., tuple[Timeline, PoseTrack]] | None = None,
) -> Synthesis:
    """:func:`synthesize_motion` with its timeline, per-part timings and optimizer reports.

    Args:
        inbetween: a learned in-between engine's hook (:class:`favor.motion.inet_engine.InetHook`):
            called with the planned timeline and track after the feet are solved (and ``objects``, the
            scene's objects by id), it returns a new timeline and track (its own frames for some phases);
            eq. 5, eq. 6 and the metrics then run on those.  The phases named in its ``replaces`` (if it has
            one) are planned straight (no clearance search) and get no arm IK and no feet here: the hook makes their
            frames.
    """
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
        steps = read_steps(scene, g, kf)
        keys = _keys(model, kf, len(steps), options)
        keys, human_key = _with_human(model, scene, keys)
        kin = PoseKinematics(model, keys.betas[0])  # one shape for every key, waypoints included
        keys, steps = _with_stands(model, kin, keys, steps, options)
        carrying = [s.index for s in steps if s.key_stand is not None]
        if inbetween is not None and carrying:
            # the learned rollouts run from the grasp to the place standing still: the stage falls back to
            # the synthesizer (favor.motion.stage), which walks the object over
            raise FavorError(
                "motion-infeasible",
                f"the INET rollouts do not carry an object while walking (step {carrying[0] + 1} grasps and places "
                "from different spots)",
                422,
                "Motion infeasible",
                extra={"violations": [], "carrying_steps": carrying},
            )
        pairs = [(s.key_start, s.key_stand) for s in steps if s.key_stand is not None]
        pairs += [(s.key_rest, s.key_end) for s in steps[:-1]]
        if human_key is not None:
            pairs.insert(0, (human_key, steps[0].key_start))
        keys, routes = _with_routes(model, kin, scene, keys, pairs, options)
        key_local = kin.local_rotmats(keys)
        key_posed = kin.pose(keys)
        key_wrist = {s: transform_of_joint(key_posed, wrist_joint(s)).double().numpy() for s in ("left", "right")}
        regions = model.regions
        objects = {o.id: o for o in scene.objects}
        pelvis_T = transform_of_joint(key_posed, 0).double().numpy()
        headings = key_headings(kin, keys) if any(s.key_stand is not None for s in steps) else np.zeros((0, 4, 4))

        # the phases a learned in-between engine makes itself: planned straight, no arm IK, no feet here
        replaces: Collection[str] = getattr(inbetween, "replaces", ()) if inbetween is not None else ()
        tl = Timeline()
        around: dict[int, tuple[PrimitiveSet, PrimitiveSet]] = {}
        walks: list[Walk] = []
        first = steps[0]
        f0 = _fingers(keys, first.side, first.key_start)
        if human_key is not None and needs_walk(pelvis_T[human_key], pelvis_T[first.key_start], options.gait):
            # the avatar starts where the scene puts it and walks to the first standing spot
            hold_phase(tl, "hold", 0, human_key, options.timing.hold_s, options.fps, first.side, f0, pinned=False)
            walks += _route_walks(
                tl, 0, human_key, first.key_start, routes[(human_key, first.key_start)], key_posed, first.side, f0,
                first.obstacles, options,
            )  # fmt: skip
        else:
            hold_phase(tl, "hold", 0, first.key_start, options.timing.hold_s, options.fps, first.side, f0)
        for info in steps:
            walk_after = info.index < len(steps) - 1 and needs_walk(
                pelvis_T[info.key_rest], pelvis_T[info.key_end], options.gait
            )
            obj = objects[info.object_id]
            hand_ids = regions.hand(hand_side(info.side)).vertices[::8]
            with torch.no_grad():
                hv = kin.skin(key_posed, hand_ids)[info.key_grasp].double().numpy()
            Tg = key_wrist[info.side][info.key_grasp]
            hand_local = (hv - Tg[:3, 3]) @ Tg[:3, :3]
            others = list(info.obstacles.primitives)
            reach = PrimitiveSet(others + PrimitiveSet.from_objects([posed_object(obj, info.T_start)]).primitives)
            back = PrimitiveSet(others + PrimitiveSet.from_objects([posed_object(obj, info.T_target)]).primitives)
            around[info.index] = (reach, back)
            carry = None
            if info.key_stand is not None:
                via = routes[(info.key_start, info.key_stand)]
                route = [headings[k] for k in (info.key_start, *via, info.key_stand)]
                carry = CarryWalk(
                    _carry_walker(walks, info, via, key_posed, options),
                    headings, route_headings(route, options.hold.route_sample_m),
                )  # fmt: skip
            plan_step(
                tl, replace(info, key_end=info.key_rest) if walk_after else info, key_wrist, keys, kin,
                np.asarray(regions.hand(hand_side(info.side)).palm_normal), hand_local, object_points(obj), reach, back,
                pelvis_T[info.key_start, :2, 3], options, carry, straight=replaces,
            )  # fmt: skip
            if walk_after:  # back to rest where it stands, then over to the next step's spot
                f_rest = _fingers(keys, info.side, info.key_start)
                nxt = steps[info.index + 1]
                walks += _route_walks(
                    tl, info.index, info.key_rest, info.key_end, routes[(info.key_rest, info.key_end)], key_posed,
                    info.side, f_rest, nxt.obstacles, options,
                )  # fmt: skip
        last = steps[-1]
        hold_phase(
            tl,
            "hold",
            last.index,
            last.key_end,
            options.timing.hold_s,
            options.fps,
            last.side,
            _fingers(keys, last.side, last.key_end),
            pin_key=-1 if last.key_stand is None else last.key_stand,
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

        replaced = _replaced_rows(tl, replaces)
        wrist_targets: dict[str, torch.Tensor] = {}
        has_target = ~np.isnan(arrays.wrist[:, 0, 0])
        for side in ("left", "right"):
            mask = has_target & (sides == side) & ~replaced
            target = torch.as_tensor(arrays.wrist, dtype=kin.dtype)
            pos = torch.where(torch.as_tensor(mask)[:, None], target[:, :3, 3], torch.nan)
            wrist_targets[side] = pos
            if not mask.any():
                continue
            result = solve_chain(
                kin, track.local, track.transl, arm_chain(side), torch.nan_to_num(target[:, :3, 3]),
                torch.nan_to_num(target[:, :3, :3]), iters=options.ik_iters, damping=options.ik_damping_m2,
                active=torch.as_tensor(mask),
            )  # fmt: skip
            track.local, _ = ease_branch_flips(
                result.local, arm_chain(side), torch.as_tensor(mask), options, kin=kin, transl=track.transl,
                target_rot=target[:, :3, :3],
            )  # fmt: skip
        lap("ik")

        for info in steps:
            for key, pin in ((info.key_start, -1), (info.key_stand, info.key_stand)):
                if key is None:
                    continue
                frames = np.flatnonzero((arrays.pinned_step == info.index) & (arrays.pin_key == pin) & ~replaced)
                anchor = kin.pose_rotmats(key_local[key : key + 1], keys.transl[key : key + 1])
                pin_feet(kin, track, frames, anchor, key_local[key : key + 1])
        for walk in walks:
            rows = torch.as_tensor(walk.frames)
            straight = track.local[rows].clone(), track.transl[rows].clone()
            solve_legs(kin, track, walk.frames, walk.plan, key_local[walk.key_from], options.gait.knee_hint_rad)
            away = clearance_detour(kin, track, walk.frames, walk.obstacles, regions.collision_vertices, options.gait)
            if away is not None:  # the legs or hips brush a table edge: bow the walk out and solve again
                track.local[rows], track.transl[rows] = straight
                plan = plan_walk(walk.start, walk.end, options.fps, options.gait, away)
                solve_legs(kin, track, walk.frames, plan, key_local[walk.key_from], options.gait.knee_hint_rad)
            # the hanging arms counter-swing (not the one carrying the object)
            holding = any(tl.carried[int(f)] is not None for f in walk.frames)
            free = [s for s in ("left", "right") if not (holding and s == tl.side[int(walk.frames[0])])]
            swing_arms(
                kin, track, walk.frames, walk.plan.lead, free, options.gait.arm_swing_rad, walk.obstacles,
                max(options.free_arm_trigger_m, options.cull_m) + options.gait.arm_swing_margin_m,
            )  # fmt: skip
        lap("feet")

        if inbetween is not None:
            tl, track = inbetween(tl, track, steps, kin, key_local, keys.transl, regions, options, objects=objects)
            sides = np.asarray(tl.side)
            wrist = torch.as_tensor(tl.arrays().wrist, dtype=kin.dtype)
            wrist_targets = {
                side: torch.where(torch.as_tensor(sides == side)[:, None], wrist[:, :3, 3], torch.nan)
                for side in ("left", "right")
            }
        lap("inbetween")

        free_reports = plan_free_arms(kin, track, tl, steps, around, options) if options.free_arm else []
        lap("free_arm")

        reports: list[AvoidanceReport] = []
        finger_reports: list[FingerReport] = []
        if options.avoid:
            wrist_targets = _free_wrists(wrist_targets, tl, options.avoid_free_wrist_phases)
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
            finger_reports += _limit_fingers(kin, track, tl, info, keys, regions, around[info.index], options)
        lap("avoidance")

        object_tracks, carry_reports = object_poses(tl, steps, kin, track, objects, regions, options)
        lap("carry")

        motion = _assemble(kf, g, tl, track, steps, object_tracks, job_id, options)
        lap("assemble")
        if measure:
            motion.metrics.update(measure_motion(model, scene, motion, steps_of(steps), object_tracks))
        lap("metrics")
    seconds["total"] = sum(seconds.values())
    return Synthesis(motion, tl, track, seconds, reports, carry_reports, object_tracks, finger_reports, free_reports)


def _limit_fingers(
    kin: PoseKinematics,
    track: PoseTrack,
    tl: Timeline,
    info: StepInfo,
    keys: BodyParams,
    regions: Any,
    around: tuple[PrimitiveSet, PrimitiveSet],
    options: MotionOptions,
) -> list[FingerReport]:
    """Keep the opening hand out of the scene around the grasp (object at its start) and the release (at its target)."""
    side = hand_side(info.side)
    hand = keys.right_hand_pose if side == "right" else keys.left_hand_pose
    ids = regions.hand(side).vertices[::2]
    out = []
    for phases, obstacles in ((("approach", "grasp"), around[0]), (("release", "retreat"), around[1])):
        first, last = tl.span(phases[0], info.index).first, tl.span(phases[1], info.index).last
        frames = np.arange(first, last + 1)
        out.append(limit_opening(kin, track, frames, side, hand[info.key_grasp], obstacles, ids, options.fingers))
    return out


def _fingers(keys: BodyParams, side: str, key: int) -> np.ndarray:
    hand = keys.right_hand_pose if side == "right" else keys.left_hand_pose
    return hand[key].detach().double().numpy()


def _replaced_rows(tl: Timeline, names: Collection[str]) -> np.ndarray:
    """``(T,)`` bool: the frames of the phases named ``names`` (those a learned in-between engine replaces)."""
    rows = np.zeros(tl.num_frames, dtype=bool)
    for p in tl.phases:
        if p.name in names:
            rows[p.first : p.last + 1] = True
    return rows


def _free_wrists(targets: dict[str, torch.Tensor], tl: Timeline, phases: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """``targets`` without the frames of the named phases in which the hand holds nothing (NaN: free for eq. 5)."""
    if not phases:
        return targets
    free = np.zeros(tl.num_frames, dtype=bool)
    for p in tl.phases:
        if p.name in phases:
            free[p.first : p.last + 1] = True
    free &= np.asarray([c is None for c in tl.carried])
    mask = torch.as_tensor(free)[:, None]
    return {side: torch.where(mask, torch.nan, t) for side, t in targets.items()}


def _step_of(tl: Timeline, frame: int) -> int:
    for p in tl.phases:
        if p.first <= frame <= p.last:
            return p.step
    return -1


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
        events.append(Event(frame=grasp, type="grasp", object=info.object_id, hand=hand_side(info.side)))
        events.append(Event(frame=place, type="release", object=info.object_id, hand=hand_side(info.side)))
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
