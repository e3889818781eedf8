"""Settings of the capture body fit and the grasp refine, with the reasons for their values.

One frozen dataclass; :func:`favor.capture.fit.fit_body` takes it, tests and the bench override
single fields with :func:`dataclasses.replace`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FitConfig:
    """How the two MoSh-style stages run.

    Attributes:
        internal_hz: pose is fitted at this rate (or the capture's, when lower) and interpolated to every
            capture frame: human motion has little above 10 Hz, and fitting 30 frames per second instead of
            100-200 is what makes the fit faster than real time on one core.
        key_hz, key_iters: key frames at this rate are fitted first, cold from the standing pose, with this
            many L-BFGS iterations: they start stage 1 and, slerped, every internal frame (L-BFGS from a
            far start needs many iterations; from a near one few).
        chunk_frames: this many frames are fitted at once (one batch), each chunk's velocity term tied to
            the previous chunk's last fitted frame and its root corrected by that frame's fit.
        chunk_iters: L-BFGS iterations of each internal-frame chunk.
        calib_frames: stage 1's calibration window: the key frames that see the most markers.
        calib_iters: L-BFGS iterations of stage 1's pose fit per shape candidate and of the offset fit.
        shape_search: golden-section steps on each searched shape coefficient (``betas[0]`` then
            ``betas[1]``; the mannequin's shape is not differentiable, so the search is gradient-free).
        beta_range: the searched interval of each shape coefficient.
        offset_reg: weight of the per-marker offsets' pull to their preset skin offset (per m^2 of change,
            against the data term in cm^2): offsets absorb landmark placement error, not pose.
        max_offset_change_m: the fitted offsets stay within this distance of the preset ones.
        prior_observed, prior_unobserved: weight of the pull to the standing pose of a joint whose chain
            has visible markers, and of one that has none (an upper-body recording's legs stand).
        limit_weight: weight of the squared joint-limit violation (rad^2).
        smooth_weight: weight of the squared pose and translation velocity between internal frames.
        floor_weight: weight of the squared penetration (cm^2) of the lowest sole vertex below z = 0, on frames
            whose leg markers are seen.
        floor_tolerance_m: penetration up to this depth is free: a lab's floor is rarely exactly at z = 0 and
            the sole's lowest vertex is not the shoe's (on the Qualisys recording a strict floor raised the
            marker RMS from 11.8 to 14.5 mm).
    """

    internal_hz: float = 30.0
    key_hz: float = 3.0
    key_iters: int = 120
    chunk_frames: int = 60
    chunk_iters: int = 30
    calib_frames: int = 8
    calib_iters: int = 25
    shape_search: int = 5
    beta_range: tuple[float, float] = (-2.5, 2.5)
    offset_reg: float = 5.0
    max_offset_change_m: float = 0.08
    prior_observed: float = 0.02
    prior_unobserved: float = 4.0
    limit_weight: float = 20.0
    smooth_weight: float = 2.0
    floor_weight: float = 1.0
    floor_tolerance_m: float = 0.02
