"""Options of the keyframe optimizer: loss weights, iteration budgets, thresholds.

Every field has a unit in its docstring; the defaults are the product's, ``fast()`` is a
small preset for unit tests and quick looks.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from favor.keyframes.standing import ReachModel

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
    """Centre of mass beyond ``balance_radius`` from the feet centre, per m^2."""
    gaze: float = 0.2
    """Head forward axis toward the object, per unit of (1 - cosine)."""
    wrist: float = 5000.0
    """Place keyframe: wrist position to the held pose, per m^2."""
    wrist_rotation: float = 30.0
    """Place keyframe: wrist rotation to the held pose, per unit of squared Frobenius norm."""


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
    (:data:`favor.keyframes.solve.REGRASP_FRACTIONS`) and keep the grasp whose place fits best: the grasp is
    chosen for both keyframes."""
    regrasp_deg: float = 10.0
    """The place rotation misfit inside the joint limits (degrees) above which ``regrasp`` tries other grasps."""
    spot_attempts: int = 2
    """Standing spots a step may be solved from: another is tried when the place cannot hold the object."""
    palm_candidates: int = 4
    """Palm poses on the object surface tried at once in the reach phase; the best is refined."""
    rank_iters: int = 30
    """Reach iterations that all candidates get before the best is kept (the rest go to it alone)."""
    reach_iters: int = 80
    """Adam iterations of the reach phase at most (palm to its target, no object terms)."""
    reach_lr: float = 0.04
    """Reach phase learning rate of the joints (radians per step, roughly)."""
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
    closing_gap_mm: float = 1.0
    """Closing phase: the hand's nearest vertex ends this far from the surface, millimetres."""
    closing_rounds: int = 2
    """Closing phase: hand translations at most (each followed by the fingers)."""
    place_iters: int = 100
    """Place keyframe (and closing moves): Adam iterations of the body to the wrist target at most."""
    place_lr: float = 0.02
    """Place keyframe learning rate of the joints."""
    contact_radius: float = 0.03
    """eq. 2's indicator: anchor-object pairs within this distance, metres."""
    balance_radius: float = 0.08
    """Centre of mass allowed this far (metres, horizontal) from the middle of the feet."""
    object_samples: int = 1500
    """Points sampled on the object surface for eq. 2."""
    reach: ReachModel = field(default_factory=ReachModel)
    """What a standing body reaches (the standing-spot search; shoulder, forward bend, arm)."""
    weights: LossWeights = LossWeights()
    knet: KnetOptions = KnetOptions()

    def fast(self) -> KeyframeOptions:
        """A small budget for tests: fewer iterations and samples."""
        return replace(self, max_iters=60, min_iters=20, object_samples=400)
