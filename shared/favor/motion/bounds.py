"""The bounds every motion the product returns must meet, and the gate that enforces them.

One place for the numbers (STYLE: "every user-visible promise checked before it is returned"): the
``inbetween`` stage gates each motion with :func:`enforce_bounds` before it is returned (CLI, API),
``favor eval motion`` and the held-out check report :func:`check_motion` against the same
:class:`MotionBounds`, and the tests read them from here.

The checks (Motion I's quality list):

- ``hand_object``: hand-object distance at every grasp and release frame <= 5 mm;
- ``static_penetration``: body penetration into static objects <= 1 cm in every frame;
- ``foot_skating``: mean horizontal sole speed while planted <= 1 cm/s;
- ``feet_on_floor``: the lowest sole point within +-2 cm of the floor in every frame;
- ``object_penetration``: a moved object never deeper than 5 mm in the table or another object
  (a resting contact reads a few millimetres on the sampled surface; a real collision far more);
- ``vertex_speed``: no (probed) vertex faster than 3 m/s;
- ``free_arm_height``, ``free_arm_behind``, ``free_arm_swing``: the free (non-grasping) hand hangs:
  its wrist never more than 65 cm above the pelvis joint (the face's height: never over the head),
  never more than 45 cm behind the plane across the body through the pelvis, and its swing while
  walking (the range of its offset ahead of the pelvis) at most 35 cm
  (:func:`favor.motion.measure.free_arm_measures`);
- ``relation``: every step's relation holds on the final frame
  (:func:`favor.grounding.physics.verify_step` on the world at the last frame) and every moved
  object ends within 1 mm of its grounding target.

The numbers come from the motion's own ``metrics`` (:mod:`favor.motion.measure`, measured once when
the motion is made) except the relation, measured here on the last frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.errors import FavorError
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

CHECKS = (
    "hand_object", "static_penetration", "foot_skating", "feet_on_floor", "object_penetration", "vertex_speed",
    "free_arm_height", "free_arm_behind", "free_arm_swing", "relation",
)  # fmt: skip


@dataclass(frozen=True)
class MotionBounds:
    """The limits a returned motion keeps (units in the names)."""

    hand_object_mm: float = 5.0
    """Hand-object distance at every grasp and release frame."""
    static_penetration_mm: float = 10.0
    """Deepest body point inside a static object, over all frames."""
    foot_skating_cm_per_s: float = 1.0
    """Mean horizontal speed of a planted sole."""
    floor_mm: float = 20.0
    """How far the lowest sole point may be from the floor (either way) in any frame."""
    object_penetration_mm: float = 5.0
    """Deepest point of a moved object inside the table or another object."""
    vertex_speed_m_s: float = 3.0
    """Fastest probed body vertex."""
    target_mm: float = 1.0
    """How far a moved object may end from its grounding target."""
    free_wrist_rise_m: float = 0.65
    """Highest the free wrist may get above the pelvis joint (a hanging arm: about -0.1 m; the shoulders +0.45 m,
    the face +0.65 m, over the head +0.7 m and more)."""
    free_wrist_behind_m: float = 0.45
    """Farthest the free wrist may get behind the plane across the body through the pelvis joint."""
    free_arm_swing_m: float = 0.35
    """Largest range of the free wrist's offset ahead of the pelvis over a walk (the counter-swing)."""


def _final_world_problems(scene: Scene, motion: Motion, base_dir: Path | None, limit_mm: float) -> list[str]:
    """Violations of the steps' relations on the last frame, and moved objects off their targets."""
    from favor.grounding.physics import verify_step
    from favor.grounding.solids import World

    if motion.grounding is None:
        return ["the motion has no grounding to check the relation against"]
    world = World(scene, base_dir)
    for oid, tr in motion.objects.items():
        world.move(oid, tr.position[-1], tr.rotation[-1])
    problems: list[str] = []
    steps = motion.grounding.steps
    last_target = {s.object: s.target_pose for s in steps}
    for oid, pose in last_target.items():
        if oid not in motion.objects:
            problems.append(f"'{oid}' is moved by the grounding but has no track")
            continue
        err = 1000.0 * float(np.linalg.norm(np.subtract(motion.objects[oid].position[-1], pose.position)))
        if err > limit_mm:
            problems.append(f"'{oid}' ends {err:.1f} mm from its target")
    moved_later: set[str] = set()
    for k in range(len(steps) - 1, -1, -1):  # a later step may move the object or its reference again
        s = steps[k]
        refs = set(s.references or ([s.reference] if s.reference else []))
        if s.object not in moved_later and not refs & moved_later:
            second = s.references[1] if s.references and len(s.references) > 1 else None
            found = verify_step(world, s.object, s.relation, s.reference, s.region, second=second, part=s.part)
            problems += [f"step {k + 1}: {v}" for v in found]
        moved_later.add(s.object)
    return problems


def _floor_offsets_mm(motion: Motion) -> tuple[float, float]:
    """(lowest, highest) per-frame height of the lowest sole point, mm (from the metrics when they carry it)."""
    m = motion.metrics or {}
    lo, hi = m.get("floor_lowest_min_mm"), m.get("floor_lowest_max_mm")
    if lo is not None and hi is not None:
        return float(lo), float(hi)
    from favor.body import BodyParams, get_body_model
    from favor.motion.kinematics import PoseKinematics

    model = get_body_model(motion.body.model, betas=motion.body.betas)
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    kin = PoseKinematics(model, params.betas[0])
    with torch.no_grad():
        soles = kin.skin(kin.pose(params), model.regions.soles).double().numpy()
    lowest = 1000.0 * soles[..., 2].min(axis=1)
    return float(lowest.min()), float(lowest.max())


def _free_arm(motion: Motion) -> dict[str, float]:
    """The free arm's measures (from the metrics when they carry them)."""
    m = motion.metrics or {}
    keys = ("free_wrist_rise_m", "free_wrist_behind_m", "free_arm_swing_m")
    known = {k: m.get(k) for k in keys}
    if all(v is not None for v in known.values()):
        return {k: float(v or 0.0) for k, v in known.items()}
    from favor.body import BodyParams, get_body_model
    from favor.motion.kinematics import PoseKinematics
    from favor.motion.measure import free_arm_measures

    model = get_body_model(motion.body.model, betas=motion.body.betas)
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    kin = PoseKinematics(model, params.betas[0])
    with torch.no_grad():
        joints = kin.pose(params).positions.double().numpy()
    return free_arm_measures(joints, motion)


def check_motion(
    scene: Scene, motion: Motion, bounds: MotionBounds | None = None, base_dir: Path | None = None
) -> dict[str, dict[str, Any]]:
    """``{check: {"passed", "value", "limit", "reason"}}`` for one motion (see the module docstring).

    A motion without ``metrics`` (one read from disk, say) is measured first.
    """
    b = bounds or MotionBounds()
    m = motion.metrics
    if not m:
        from favor.body import get_body_model
        from favor.motion.measure import metrics_of

        m = metrics_of(get_body_model(motion.body.model, betas=motion.body.betas), scene, motion)
        motion = motion.model_copy(update={"metrics": m})
    out: dict[str, dict[str, Any]] = {}

    def at_most(name: str, value: float | None, limit: float, what: str, unit: str) -> None:
        ok = value is not None and value <= limit
        reason = None if ok else f"{what} {value if value is None else round(value, 3)} {unit} > {limit} {unit}"
        out[name] = {"passed": ok, "value": value, "limit": limit, "reason": reason}

    hand = max(
        float(m.get("hand_object_distance_grasp_mm") or 0.0), float(m.get("hand_object_distance_release_mm") or 0.0)
    )
    at_most("hand_object", hand, b.hand_object_mm, "hand-object distance at grasp/release", "mm")
    at_most("static_penetration", m.get("max_penetration_mm"), b.static_penetration_mm, "penetration", "mm")
    at_most("foot_skating", m.get("foot_skating_cm_per_s"), b.foot_skating_cm_per_s, "foot skating", "cm/s")
    lo, hi = _floor_offsets_mm(motion)
    worst = max(abs(lo), abs(hi))
    at_most("feet_on_floor", worst, b.floor_mm, f"lowest sole point spans [{lo:.1f}, {hi:.1f}] mm:", "mm")
    at_most("object_penetration", m.get("object_penetration_mm"), b.object_penetration_mm, "object penetration", "mm")
    at_most("vertex_speed", m.get("max_vertex_speed_m_s"), b.vertex_speed_m_s, "vertex speed", "m/s")
    arm = _free_arm(motion)
    at_most("free_arm_height", arm["free_wrist_rise_m"], b.free_wrist_rise_m, "free wrist above the pelvis", "m")
    at_most("free_arm_behind", arm["free_wrist_behind_m"], b.free_wrist_behind_m, "free wrist behind the body", "m")
    at_most("free_arm_swing", arm["free_arm_swing_m"], b.free_arm_swing_m, "free arm swing while walking", "m")
    problems = _final_world_problems(scene, motion, base_dir, b.target_mm)
    out["relation"] = {
        "passed": not problems, "value": len(problems), "limit": 0, "reason": "; ".join(problems) or None
    }  # fmt: skip
    return out


def violations(checks: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The failed checks of :func:`check_motion` as ``[{"check", "value", "limit", "reason"}]``."""
    return [
        {"check": name, "value": c["value"], "limit": c["limit"], "reason": c["reason"]}
        for name, c in checks.items()
        if not c["passed"]
    ]


def enforce_bounds(
    scene: Scene, motion: Motion, bounds: MotionBounds | None = None, base_dir: Path | None = None
) -> dict[str, dict[str, Any]]:
    """The gate: :func:`check_motion`, and a ``motion-infeasible`` problem when any bound is broken.

    Returns the checks of a motion that passes.

    Raises:
        FavorError: ``motion-infeasible`` (422) whose ``violations`` list every broken bound with its
            value and limit, and ``bounds`` the limits in force.
    """
    b = bounds or MotionBounds()
    checks = check_motion(scene, motion, b, base_dir)
    broken = violations(checks)
    if broken:
        raise FavorError(
            "motion-infeasible",
            "the motion breaks the bounds the product promises: " + "; ".join(str(v["reason"]) for v in broken),
            422,
            "Motion infeasible",
            extra={"violations": broken, "bounds": asdict(b)},
        )
    return checks
