"""Options of the in-betweening synthesizer: timing, path shapes, optimizer budgets.

Every tuning value of the in-between stage is a field here, reached through the :class:`MotionOptions`
passed down (the INET engine's own in :class:`favor.inet.rollout.RolloutConfig`).  Names follow the one
unit-suffix rule of :mod:`favor.units` (``step_m: Metres``; no suffix: dimensionless).  The defaults are the
product's; :meth:`MotionOptions.fast` is a small optimizer budget for unit tests.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from favor.units import Metres, MetresPerSecond, Radians, RadiansPerSecond, Seconds, SquareMetres

StartPose = Literal["rest", "t-pose"]


@dataclass(frozen=True)
class Timing:
    """How long each phase lasts: ``max(minimum, base + distance / speed)`` for moving phases."""

    base_s: Seconds = 0.35
    """Fixed part of a reach or carry, seconds (reaction and settling)."""
    hand_speed_m_s: MetresPerSecond = 0.55
    """Mean wrist speed of a reach, m/s (minimum-jerk peaks at 1.875 times this)."""
    carry_speed_m_s: MetresPerSecond = 0.45
    """Mean wrist speed while carrying, m/s."""
    min_move_s: Seconds = 0.5
    """Shortest reach, carry or return, seconds."""
    approach_s: Seconds = 0.45
    """Pre-grasp point to the grasp (and the retreat after the release), seconds."""
    fingers_s: Seconds = 0.35
    """Fingers closing at the grasp or opening at the release, seconds."""
    lift_s: Seconds = 0.45
    """Lifting the object off its support and lowering it onto the target, seconds each."""
    hold_s: Seconds = 0.3
    """Standing still at the start and at the end, seconds."""


@dataclass(frozen=True)
class Gait:
    """How the avatar walks."""

    step_m: Metres = 0.25
    """Longest distance a foot may land ahead of the other; a stride is twice this, metres."""
    turn_rad: Radians = 0.6
    """Largest turn of a foot in one step, radians."""
    swing_s: Seconds = 0.6
    """One foot in the air, seconds."""
    double_support_s: Seconds = 0.12
    """Both feet on the floor between steps, seconds."""
    lift_m: Metres = 0.07
    """Peak height of a swinging foot above its path, metres."""
    min_move_m: Metres = 0.02
    """Spots closer than this (and turns under 3 degrees) need no walk, metres."""
    arm_swing_rad: Radians = 0.2
    """A hanging arm's counter-swing while walking: the shoulder turns it back by up to this as the leg on its
    side leads, forward as the other leg leads (about the body's left-right axis; 0 = none)."""
    arm_swing_margin_m: Metres = 0.02
    """A swinging arm keeps this much beyond the free-arm planning's trigger and eq. 5's culling distance off the
    obstacles, so neither of them has to move it (both then leave the walk as it was without the swing)."""
    penetration_ok_m: Metres = 0.005
    """A walk that keeps every collision vertex within this depth of the obstacles needs no detour."""
    detour_clearance_m: Metres = 0.02
    """Gap a walk's detour leaves beyond the deepest penetration."""
    knee_hint_rad: Radians = 0.5
    """Knee flexion (about its local x axis) the leg IK starts from at mid-swing."""


@dataclass(frozen=True)
class Hold:
    """Where a carried object is held while the avatar walks (:mod:`favor.motion.carrying`)."""

    ahead_m: Metres = 0.32
    """The held object's centre ahead of the pelvis (forearm forward, elbow at the side)."""
    side_m: Metres = 0.14
    """... and out to the grasping side of the body's midline."""
    centre_m: Metres = 1.0
    """Lowest height of the held object's centre (about the navel)."""
    top_m: Metres = 1.3
    """Highest the hold is raised to clear what stands along the route (object centre)."""
    clear_m: Metres = 0.03
    """Gap the held object and hand keep to every obstacle along the route."""
    route_sample_m: Metres = 0.05
    """Spacing of the heading frames the hold is checked at."""


@dataclass(frozen=True)
class FingerLimit:
    """How an opening hand is kept out of obstacles near a grasp or release (:mod:`favor.motion.fingers`)."""

    levels: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25, 0.0)
    """Shares of the planned opening tried per frame, most open first."""
    margin_m: Metres = 0.002
    """Finger vertices may come this close to (this deep into) an obstacle."""
    smooth_frames: int = 2
    """Radius of the erosion and of the box average of the chosen share over time, frames."""


@dataclass(frozen=True)
class RouteConfig:
    """How walking routes are planned (metres)."""

    inflate_m: Metres = 0.30
    """A route's pelvis line keeps this far from every footprint: body radius 0.25 + 5 cm clearance."""
    near_m: Metres = 0.12
    """No pelvis line, straight or routed, comes closer to a footprint than this."""
    floor_contact_m: Metres = 0.05
    """An object whose lowest point is at most this high stands on the floor and blocks walks."""
    simplify_m: Metres = 0.05
    """Footprints are simplified to this tolerance (a round table keeps ~8 corners: a small graph, few turns)."""


@dataclass(frozen=True)
class MotionOptions:
    """How the in-between motion is synthesized."""

    fps: int = 30
    """Frames per second of the output (FAVOR captures at 120)."""
    start_pose: StartPose = "rest"
    """Pose the avatar starts (and ends) in: arms relaxed, or the paper's T-pose."""
    timing: Timing = Timing()
    hold: Hold = Hold()
    """Where a carried object is held on a walk."""
    fingers: FingerLimit = FingerLimit()
    """Fingers kept out of obstacles as the hand opens and closes."""
    route: RouteConfig = RouteConfig()
    """How walks between standing spots go round the furniture (:mod:`favor.motion.route`)."""
    gait: Gait = Gait()
    """How the avatar walks between standing spots (from ``scene.human`` to the first, between steps)."""
    approach_m: Metres = 0.08
    """Pre-grasp offset of the wrist from the grasp, against the palm normal, metres."""
    approach_rise_m: Metres = 0.04
    """Extra height of the pre-grasp point above the grasp, metres."""
    lift_m: Metres = 0.08
    """Height the object is lifted above its support before it travels, metres."""
    headroom_margin_m: Metres = 0.02
    """The lift off the support and the descent onto the target stop this far below what is above (a shelf's
    board): the object and the hand then leave or enter level, through the front
    (:func:`favor.motion.trajectories.headroom`)."""
    clearance_m: Metres = 0.05
    """Wanted gap between the moving hand (and carried object) and obstacles along a path, metres."""
    max_arc_m: Metres = 0.45
    """Highest clearance arc a path may take, metres."""
    max_swerve_m: Metres = 0.4
    """Largest horizontal detour of a path (towards the body, or sideways), metres."""
    clearance_search_m: Metres = 0.05
    """The clearance search of a path looks at the obstacles within ``clearance_m`` + this of its candidates."""
    reach_share: float = 0.85
    """Share of the rest->grasp joint interpolation done by the end of the reach (the rest in the approach)."""
    open_hand: float = 0.6
    """Finger opening before a grasp / after a release: the share of the mean hand's curl removed."""
    ik_iters: int = 8
    """Damped least-squares iterations of the arm (and leg) IK per frame batch."""
    ik_damping_m2: SquareMetres = 1e-3
    """Damping lambda^2 of the least-squares IK."""
    ik_max_joint_step_rad_s: RadiansPerSecond = 8.0
    """An arm joint turning faster than this between two IK'd frames has flipped branch."""
    ik_ease_s: Seconds = 0.15
    """A branch flip is spread over this long either side."""
    avoid: bool = True
    """Run eq. 5 obstacle avoidance."""
    avoid_iters: int = 25
    """Adam iterations of eq. 5 on the frames near obstacles."""
    avoid_lr: float = 0.01
    """Adam's step size of eq. 5 (on the joints' axis-angle values)."""
    avoid_margin_m: Metres = 0.005
    """Vertices are pushed this far outside obstacles (eq. 5's min(SDF, 0) shifted by the margin), metres."""
    cull_m: Metres = 0.03
    """Spatial culling: only vertices within this distance of an obstacle take part in eq. 5, metres."""
    avoid_free_wrist_phases: tuple[str, ...] = ()
    """Phases in which an empty hand's wrist may leave its path during eq. 5 (``reach``, ``retreat``, ``return``):
    where the planned wrist path itself leaves no room for the elbow (a wall shelf just above the hand), the whole
    arm gives way.  None by default; the ``yielding`` plan frees the three."""
    avoid_reg: float = 0.02
    """Weight of eq. 5's L1 term to the predicted pose, per radian (penetration per metre is 1)."""
    avoid_smooth: float = 2.0
    """Weight of the frame-to-frame change of eq. 5's corrections, per radian^2."""
    avoid_ease_s: Seconds = 0.2
    """Frames this close (seconds) to one near an obstacle join eq. 5, so corrections ease in and out."""
    avoid_trunk_reg: float = 10.0
    """How much more eq. 5's L1 term costs on the spine, neck and head than on the collars and arms.

    The penetration term sums over vertices and a spine rotation moves every vertex above it, so
    without this a forearm grazing the table is escaped by bending the whole torso."""
    avoid_coarse_m: Metres = 0.25
    """A frame whose joints are all farther than this from every obstacle cannot touch one (limb radius bound)."""
    avoid_wrist_weight: float = 20000.0
    """Per m^2 of wrist displacement from its target during avoidance."""
    free_arm: bool = True
    """Plan the free (non-grasping) arm around obstacles where the interpolation takes its hand near one."""
    free_arm_trigger_m: Metres = 0.02
    """A phase whose free forearm or hand comes closer than this to an obstacle gets a planned wrist path, metres."""
    free_arm_coarse_m: Metres = 0.15
    """Every forearm or hand vertex lies within this distance of its elbow, wrist or a finger joint (the coarse
    test: the middle of a 25 cm forearm is ~13 cm from both ends)."""
    free_arm_leash_m: Metres = 0.2
    """On a walk, a re-planned free wrist stays within this of where the interpolation holds it relative to the
    pelvis (see :func:`favor.motion.free_arm.plan_free_arm`)."""
    carry_refine: bool = True
    """Run eq. 6 (hand-to-object transform against hand penetration) per carried frame."""
    carry_iters: int = 20
    """Adam iterations of eq. 6."""
    carry_reg: float = 10.0
    """Pull of eq. 6's correction to the identity, per (m^2 + rad^2)."""
    carry_cull_m: Metres = 0.02
    """Hand vertices farther than this outside the object in every refined frame are left out of eq. 6's loop
    (spatial culling; :func:`favor.motion.carry.refine_binding`)."""

    def avoid_ease_frames(self, fps: int) -> int:
        """:attr:`avoid_ease_s` in frames at ``fps``."""
        return round(self.avoid_ease_s * fps)

    def cautious(self) -> MotionOptions:
        """The fallback plan when a motion breaks a bound: slower hands and steps, wider walks, more eq. 5."""
        t, g, r = self.timing, self.gait, self.route
        return replace(
            self,
            timing=replace(t, hand_speed_m_s=0.7 * t.hand_speed_m_s, carry_speed_m_s=0.7 * t.carry_speed_m_s),
            gait=replace(g, swing_s=1.3 * g.swing_s, step_m=0.8 * g.step_m),
            route=replace(r, inflate_m=r.inflate_m + 0.1, near_m=r.near_m + 0.08),
            avoid_iters=2 * self.avoid_iters,
        )

    def yielding(self) -> MotionOptions:
        """The last plan: :meth:`cautious`, and eq. 5 may move an empty hand off its path in the reach, the
        retreat and the return, so the whole arm gives way where the planned wrist path leaves the elbow no room."""
        return replace(self.cautious(), avoid_free_wrist_phases=("reach", "retreat", "return"))

    def fast(self) -> MotionOptions:
        """A smaller optimizer budget for tests."""
        return replace(self, ik_iters=6, avoid_iters=15, carry_iters=10)
