"""Options of the keyframe optimizer: loss weights, iteration budgets, thresholds.

Every tuning value of the keyframe stage is a field here (or of :class:`~favor.keyframes.standing.ReachModel`
and :class:`~favor.keyframes.standing.SpotSearch`), reached through the :class:`KeyframeOptions` passed down.
Names follow the one unit-suffix rule of :mod:`favor.units` (``contact_radius_m: Metres``; no suffix:
dimensionless).  The defaults are the product's, ``fast()`` is a small preset for unit tests and quick looks.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from favor.keyframes.standing import ReachModel, SpotSearch
from favor.units import CubicCentimetres, Degrees, Metres, Millimetres, Radians

HandChoice = Literal["right", "left", "auto"]


@dataclass(frozen=True)
class LossWeights:
    """Weights of the terms of the keyframe objective (paper eq. 1-4 plus the body terms)."""

    penetration: float = 500.0
    """eq. 1, per metre of hand-vertex depth inside the object (summed over vertices)."""
    contact: float = 3000.0
    """eq. 2, per m^2 of mean squared anchor-to-object distance (pairs within 3 cm)."""
    touch: float = 30000.0
    """The hand vertex nearest the object onto its surface, per m^2 (what CR's 5 mm test needs)."""
    palm: float = 1000.0
    """Palm centre to its target position, per m^2."""
    palm_rotation: float = 5.0
    """Palm normal and finger axis to their targets, per unit of (1 - cosine)."""
    reg_body: float = 0.05
    """L_reg (eq. 4): L1 of the body pose to the rest pose, per radian (weighted per joint)."""
    reg_hand: float = 0.1
    """L1 of the hand pose to its pre-shape, per radian."""
    joint_limits: float = 300.0
    """Per radian outside the body model's anatomical joint limits (summed; strong enough that the bend
    goes to the hips rather than past the spine's range)."""
    feet: float = 3000.0
    """Soles on the floor at the standing spot, per m^2 (summed over sole vertices)."""
    collision: float = 3000.0
    """Per metre of body-vertex depth inside static objects (summed)."""
    balance: float = 200.0
    """Centre of mass beyond ``balance_radius_m`` from the feet centre, per m^2."""
    gaze: float = 0.2
    """Head forward axis toward the object, per unit of (1 - cosine)."""
    wrist: float = 5000.0
    """Place keyframe: wrist position to the held pose, per m^2."""
    wrist_rotation: float = 30.0
    """Place keyframe: wrist rotation to the held pose, per unit of squared Frobenius norm."""


@dataclass(frozen=True)
class GraspConfig:
    """Where the palm aims before contact takes over (:mod:`favor.keyframes.grasp_choice`)."""

    palm_gap_m: Metres = 0.006
    """Palm centre to the object surface at the target (the palm's soft thickness)."""
    pinch_lift_m: Metres = 0.035
    """Extra height of the palm over a pinched object."""
    preshape_curl_side: float = 0.35
    """Pre-shape of a side grasp: the model's mean hand scaled by ``1 + curl`` (the mean hand is relaxed, half
    closed)."""
    preshape_curl_top: float = 0.2
    """Pre-shape of a top grasp, as ``preshape_curl_side``."""
    preshape_curl_pinch: float = 0.5
    """Pre-shape of a pinch, as ``preshape_curl_side``."""
    max_turn_deg: Degrees = 35.0
    """Largest turn of a seeded approach from the canonical one."""
    max_split_deg: Degrees = 50.0
    """Largest turn of the grasp approach taken over from the place
    (:func:`~favor.keyframes.grasp_choice.place_twist`)."""
    max_regrasp_deg: Degrees = 90.0
    """Largest turn of the grasp approach when it takes over the whole of the carry's turn (``fraction`` 1)."""

    def preshape_curl(self, kind: str) -> float:
        """The pre-shape curl of grasp type ``kind`` (side, top, pinch)."""
        return {"side": self.preshape_curl_side, "top": self.preshape_curl_top, "pinch": self.preshape_curl_pinch}[kind]


@dataclass(frozen=True)
class ClosingConfig:
    """The closing phase's search (:mod:`favor.keyframes.closing`)."""

    curl_range: tuple[float, float] = (-0.6, 1.6)
    """Finger curl amounts searched, first to last (0: the hand as it is; 1: one mean hand's curl added)."""
    curl_steps: int = 23
    """Curl amounts in ``curl_range``, evenly spaced, posed in one batched forward pass."""
    touch_mm: Millimetres = 1.5
    """A finger touches when its nearest vertex is within this of the surface."""
    max_depth_mm: Millimetres = 1.5
    """No finger vertex may end deeper than this inside the object."""
    lift_distances_mm: tuple[Millimetres, ...] = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0)
    """Trial translations of a hand that is inside the object, along each direction."""
    lift_directions: int = 12
    """SDF-gradient directions (at the deepest hand points) a trapped hand is lifted along."""


@dataclass(frozen=True)
class PhaseStops:
    """When the reach and refine phases stop, and the lift between them (:mod:`favor.keyframes.optimize`)."""

    reached_m: Metres = 0.002
    """Reach phase: done once the palm centre is this close to its target ..."""
    reached_rotation: float = 0.005
    """... and the palm orientation misfit below this (1 - cos, summed over normal and axis)."""
    settled_feet_m: Metres = 0.002
    """The reach and place phases stop early only once the soles are this close (RMS) to the stance."""
    refine_warmup: int = 5
    """Refine: Adam's learning rate ramps up over this many iterations.  Its first step moves every joint and
    finger by the full rate whatever the gradient: from a reach that ends with the hand 2 mm from an apple,
    that pressed it 3 cm in (see :func:`favor.keyframes.optimize._lift_out` for what Adam does next)."""
    lift_clearance_m: Metres = 0.002
    """Before the refine, a hand that the reach left inside the object (the reach has no object terms) is
    lifted rigidly out along the SDF gradient until its deepest vertex is this far outside."""
    lift_rounds: int = 3
    """Before the refine: lifts at most (each along the gradient at the then deepest point)."""


@dataclass(frozen=True)
class WristFollow:
    """The place keyframe's wrist following (:func:`favor.keyframes.optimize.follow_wrist`)."""

    arrived_m: Metres = 0.01
    """Adam stops once the wrist is this close; least squares finishes."""
    attempts: int = 3
    """Adam + constrained least squares rounds at most (each with fewer Adam iterations)."""
    boost: float = 10.0
    """Each further round multiplies the wrist position and soles weights by this."""
    direct_iters: int = 30
    """Levenberg-Marquardt iterations of the first try, the trunk and the arm alone from the start."""
    exact_deg: Degrees = 0.5
    """The wrist rotation counts as exact within this."""
    reached_mm: Millimetres = 1.0
    """The wrist position counts as reached within this."""
    clear_mm: Millimetres = 1.0
    """The body counts as clear of the static objects when no vertex is this deep in one (the place gates too)."""


@dataclass(frozen=True)
class PlaceIkConfig:
    """The wrist least squares of the place keyframe (:mod:`favor.keyframes.place_ik`): residual weights."""

    position_weight: float = 10.0
    """Residual per millimetre of wrist position misfit."""
    collision_weight: float = 30.0
    """Residual per millimetre of a body vertex inside ``margin`` of a static object."""
    rotation_weight: float = 1.0
    """Residual per degree of wrist rotation misfit (a degree costs what 0.1 mm does: the position is what
    holds the object where it goes; a rotation the limits cannot give is made up at the wrist afterwards)."""
    balance_weight: float = 10.0
    """Residual per millimetre of the centre of mass (mean of the 22 body joints) beyond the balance radius from
    the feet centre (horizontal): the trunk may lean for the target only as far as the body's Adam lets it."""
    regularizer: float = 2.0
    """Residual per radian of change from the starting pose (picks the nearest pose among the solutions)."""
    stall: float = 1e-3
    """Stop once a step lowers the cost by less than this fraction."""
    fd_step_rad: Radians = 1e-3
    """Forward-difference step of the Jacobian."""


@dataclass(frozen=True)
class SolveConfig:
    """How a step is solved from its spots and grasps (:mod:`favor.keyframes.solve`)."""

    exact_within_m: Metres = 0.05
    """A grasp reads the object's mesh SDF exactly within this of the object's box (the contact radius is
    3 cm), a lower bound farther out (:class:`~favor.geometry.sdf.MeshSDF`)."""
    hull_span_m: Metres = 0.10
    """An open container this narrow (its smaller horizontal extent) is grasped by its hull from above too:
    the palm spans the opening and rests on the rim (:func:`~favor.keyframes.solve.grasp_shell`)."""
    regrasp_fractions: tuple[float, ...] = (1.0,)
    """Shares of the carry's turn a regrasp's approach takes (:func:`favor.keyframes.grasp_choice.place_twist`),
    in the order tried: the whole turn at the grasp (none at the grasp only moves the misfit to the place)."""
    shell_depth_m: Metres = 0.001
    """A container's surface samples deeper than this inside its hull are its inside: no contact target."""
    turned_miss_m: Metres = 0.003
    """A grasp whose approach was turned for the place (``split_turn``) and whose hand ends farther than
    this from the object is solved again with the plain approach; the nearer of the two is kept."""
    place_miss_mm: Millimetres = 2.0
    """A place whose wrist ends farther than this from its held pose is tried from another spot (and fails
    the knet engine's gate)."""
    other_turn: bool = True
    """When the place leaves the wrist's range (``KeyframeOptions.regrasp_deg``) and the object rests the same
    half turned, the step is solved again turned the other way (+90° for -90°) and the better kept
    (:func:`favor.geometry.symmetry.other_half_turn`)."""
    other_hand: bool = True
    """When the place still leaves the wrist's range and the hand is the solver's choice (``hand`` auto), the
    step is solved again with the other hand from the same spot and the better kept."""


@dataclass(frozen=True)
class KnetOptions:
    """The ``knet`` engine's budget (:mod:`favor.keyframes.engines.knet`)."""

    samples: int | None = None
    """Latent samples decoded per keyframe in one batch (the best is refined); None: ``settings.knet_samples``."""
    refine_iters: int = 20
    """Adam iterations of the grasp's refine phase (eq. 1-4 from the network's pose) at most."""
    refine_min_iters: int = 10
    """Refine iterations before early stopping may trigger."""
    refine_lr: float = 0.005
    """Refine learning rate of the joints (the network's pose is close: half the optimizer's)."""
    attempts: int = 2
    """Samples refined at most, best score first: the next is tried when one's keyframes fail the gates."""
    fallback: bool = True
    """Solve the step with the full optimizer when the refined keyframes fail the gates."""
    hand_object_gate_mm: Millimetres = 5.0
    """Gate: the grasp's nearest hand vertex at most this far from the object."""
    siv_gate_cm3: CubicCentimetres = 2.0
    """Gate: the object's volume inside the body at the grasp at most this."""
    static_gate_mm: Millimetres = 5.0
    """Gate: no body vertex deeper than this inside a static object, grasp and place."""
    refined_gap_m: Metres = 0.002
    """Refine: Adam stops once the hand's nearest vertex is this close to the object ..."""
    refined_depth_m: Metres = 0.002
    """... the hand and forearm's summed depth inside it below this and no body vertex in a static object
    (the closing phase does the last millimetres)."""
    collision_margin_m: Metres = 0.004
    """Scoring: body vertices closer than this to a static object count as inside (the optimizer's margin)."""


@dataclass(frozen=True)
class KeyframeOptions:
    """How keyframes are produced."""

    hand: HandChoice = "auto"
    """Grasping hand; ``auto`` takes the hand nearer the object."""
    engine: str = "optimize"
    """The keyframe engine (:func:`favor.keyframes.engines.get_engine`): ``optimize`` or ``knet``.  The
    keyframe stage fills it from the request's ``options.keyframe_engine`` or ``FAVOR_KEYFRAME_ENGINE``."""
    seed: int = 0
    """Picks the set of palm-pose candidates (seed 0 holds the canonical one) and the surface sample."""
    split_turn: bool = True
    """When the target turns the object, approach the grasp turned by half of the turn the place would need
    (:func:`favor.keyframes.grasp_choice.place_twist`), so neither keyframe's wrist leaves its range."""
    regrasp: bool = True
    """When the place still leaves the wrist's range by more than ``regrasp_deg`` (the carry turns the object
    more than the trunk, arm and wrist give), solve the grasp again with the approach taking the whole turn
    (``solve.regrasp_fractions``) and keep the grasp whose place fits best: the grasp is
    chosen for both keyframes."""
    regrasp_deg: Degrees = 10.0
    """The place rotation misfit inside the joint limits (degrees) above which ``regrasp`` tries other grasps."""
    spot_attempts: int = 2
    """Standing spots a step may be solved from: another is tried when the place cannot hold the object."""
    carry_attempts: int = 1
    """When no single standing spot's keyframes hold the object at its target, this many (grasp spot, place
    spot) pairs are tried, the avatar carrying the object between them (:func:`favor.keyframes.solve.carry_spots`)."""
    palm_candidates: int = 4
    """Palm poses on the object surface tried at once in the reach phase; the best is refined."""
    rank_iters: int = 30
    """Reach iterations that all candidates get before the best is kept (the rest go to it alone)."""
    reach_iters: int = 80
    """Adam iterations of the reach phase at most (palm to its target, no object terms)."""
    reach_lr: float = 0.04
    """Reach phase learning rate of the joints (Adam's step size on their axis-angle values)."""
    reach_lr_end: float = 0.3
    """The reach learning rate decays exponentially to this fraction (per stage: ranking, then the best)."""
    root_lr_scale: float = 0.3
    """The root's (global orientation, translation) learning rate relative to the joints'."""
    max_iters: int = 80
    """Adam iterations of the refine phase (all terms) at most."""
    min_iters: int = 30
    """Refine iterations before early stopping may trigger."""
    lr: float = 0.01
    """Refine phase learning rate of the joints."""
    lr_end: float = 0.2
    """The refine learning rate decays exponentially to this fraction of ``lr``."""
    tol: float = 1e-3
    """Early stop when the loss improved by less than this fraction over ``patience`` iterations."""
    patience: int = 15
    """Window of the early-stop test, iterations."""
    close_contact: bool = True
    """Run the closing phase (fingers onto the object, the hand along the SDF gradient)."""
    closing_gap_mm: Millimetres = 1.0
    """Closing phase: the hand's nearest vertex ends this far from the surface, millimetres."""
    closing_rounds: int = 2
    """Closing phase: hand translations at most (each followed by the fingers)."""
    place_iters: int = 100
    """Place keyframe (and closing moves): Adam iterations of the body to the wrist target at most."""
    place_lr: float = 0.02
    """Place keyframe learning rate of the joints."""
    contact_radius_m: Metres = 0.03
    """eq. 2's indicator: anchor-object pairs within this distance."""
    balance_radius_m: Metres = 0.08
    """Centre of mass allowed this far (horizontal) from the middle of the feet."""
    object_samples: int = 1500
    """Points sampled on the object surface for eq. 2."""
    reach: ReachModel = field(default_factory=ReachModel)
    """What a standing body reaches (the standing-spot search; shoulder, forward bend, arm)."""
    spots: SpotSearch = field(default_factory=SpotSearch)
    """Which standing spots are tried and how they are ranked (:mod:`favor.keyframes.standing`)."""
    weights: LossWeights = LossWeights()
    knet: KnetOptions = KnetOptions()
    grasp: GraspConfig = GraspConfig()
    closing: ClosingConfig = ClosingConfig()
    stops: PhaseStops = PhaseStops()
    follow: WristFollow = WristFollow()
    place_ik: PlaceIkConfig = PlaceIkConfig()
    solve: SolveConfig = SolveConfig()

    def fast(self) -> KeyframeOptions:
        """A small budget for tests: fewer iterations and samples."""
        return replace(self, max_iters=60, min_iters=20, object_samples=400)
