"""Motion smoothness: power-spectrum KL divergence of joint accelerations (PSKL-J).

As in SAGA (Wu et al. 2022), after Hernandez et al. 2019: for every joint and axis, take the joint's
acceleration over time, its power spectrum ``|FFT|^2`` over the time axis, summed over the
sequences of a set, normalised to a distribution over frequency; then the KL divergence between
the predicted and reference distributions, averaged over joints and axes.  KL is asymmetric, so
both directions are reported: ``KL(gt || pred)`` is large when the prediction lacks frequencies the
reference has (over-smoothed), ``KL(pred || gt)`` when it has frequencies the reference lacks
(jitter).  Lower is better; identical sequences give 0.

Choices, and why:

* Acceleration is the second central difference of positions times ``fps^2`` (m/s^2).  The scale
  cancels in the normalisation, so the metric does not depend on units.
* The full two-sided FFT is used, as in the reference implementations; for real signals it mirrors
  the one-sided spectrum.
* ``eps`` is added to the *normalised* distribution (then renormalised), so it means the same thing
  for metres and millimetres; a joint with no acceleration at all gets the uniform distribution.
* Different frame rates: the reference is resampled onto the prediction's frame rate by linear
  interpolation in time, so frequency bins mean the same Hz in both.
* Different lengths (``align``): ``"pad"`` (default) zero-pads the shorter acceleration signal to
  the longer one's length, which samples both spectra on the same frequency grid and keeps every
  frame of both motions; ``"crop"`` truncates both to the shorter length, comparing only the first
  frames (useful when one sequence is a prefix of the other).  Equal lengths are untouched.
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

import numpy as np

from favor.metrics._arrays import FloatArray, as_points, metric_input_error, positive

Align = Literal["pad", "crop"]
ALIGN_CHOICES: tuple[Align, ...] = ("pad", "crop")
MIN_FRAMES = 3
"""A second difference needs three frames."""


class PSKL(NamedTuple):
    """PSKL-J in both directions (nats, averaged over joints and axes)."""

    gt_to_pred: float
    """``KL(P_gt || P_pred)``: high when the prediction misses reference frequencies."""
    pred_to_gt: float
    """``KL(P_pred || P_gt)``: high when the prediction has frequencies the reference lacks."""


def joint_accelerations(joints: Any, fps: float) -> FloatArray:
    """Second central difference of joint positions, m/s^2.

    Args:
        joints: ``(T, J, 3)`` or ``(B, T, J, 3)`` joint positions, metres.
        fps: frames per second.

    Returns:
        ``(T - 2, J, 3)`` or ``(B, T - 2, J, 3)``: ``(x[t+1] - 2 x[t] + x[t-1]) * fps^2``.
    """
    arr = as_points(joints, "joints", ndims=(3, 4))
    x = _as_batch(arr, "joints")
    rate = positive(fps, "fps")
    acc = (x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2]) * rate**2
    return acc if arr.ndim == 4 else acc[0]


def power_spectra(accelerations: Any, n_fft: int | None = None, eps: float = 1e-8) -> FloatArray:
    """Normalised power spectrum of each joint axis over a set of sequences.

    Args:
        accelerations: ``(T, J, 3)`` or ``(B, T, J, 3)`` accelerations (any unit).
        n_fft: FFT length; ``T`` by default, zero-padded when larger, truncated when smaller.
        eps: probability mass added to every frequency bin before renormalising (> 0, so KL is finite).

    Returns:
        ``(J * 3, n_fft)`` float64; each row is a distribution over frequency bins (sums to 1).
    """
    a = _as_batch(accelerations, "accelerations", min_frames=1)
    n = a.shape[1] if n_fft is None else int(n_fft)
    if n < 1:
        raise metric_input_error(f"n_fft must be >= 1, got {n_fft!r}")
    flat = a.reshape(a.shape[0], a.shape[1], -1)  # (B, T, D)
    power = (np.abs(np.fft.fft(flat, n=n, axis=1)) ** 2).sum(axis=0).T  # (D, n)
    total = power.sum(axis=1, keepdims=True)
    dist = np.divide(power, total, out=np.full_like(power, 1.0 / n), where=total > 0)
    return (dist + eps) / (1.0 + n * eps)


def kl_divergence(p: Any, q: Any) -> FloatArray:
    """``KL(p || q) = sum_k p_k log(p_k / q_k)`` along the last axis, nats.

    Args:
        p, q: ``(..., K)`` strictly positive distributions of the same shape.

    Returns:
        ``(...)`` float64.
    """
    pp = np.asarray(p, dtype=np.float64)
    qq = np.asarray(q, dtype=np.float64)
    if pp.shape != qq.shape:
        raise metric_input_error(f"p and q must have the same shape, got {pp.shape} and {qq.shape}")
    if np.any(pp <= 0) or np.any(qq <= 0):
        raise metric_input_error("p and q must be strictly positive (add eps before the KL divergence)")
    return np.sum(pp * np.log(pp / qq), axis=-1)


def pskl_j(
    pred_joints: Any,
    gt_joints: Any,
    fps: float,
    *,
    gt_fps: float | None = None,
    align: Align = "pad",
    eps: float = 1e-8,
) -> PSKL:
    """PSKL-J between a predicted and a reference motion, both directions.

    Args:
        pred_joints: ``(T, J, 3)`` predicted joint positions, metres, or ``(B, T, J, 3)`` for a set
            of sequences (their spectra are summed, as when scoring a test set).
        gt_joints: ``(T', J, 3)`` or ``(B', T', J, 3)`` reference joint positions, the same joints.
        fps: frame rate of ``pred_joints``.
        gt_fps: frame rate of ``gt_joints`` when it differs; the reference is then resampled to ``fps``.
        align: how to compare different lengths, ``"pad"`` or ``"crop"`` (module docstring).
        eps: smoothing mass per frequency bin.

    Returns:
        ``PSKL(gt_to_pred=KL(gt || pred), pred_to_gt=KL(pred || gt))``, nats, >= 0.
    """
    if align not in ALIGN_CHOICES:
        raise metric_input_error(f"align must be one of {', '.join(ALIGN_CHOICES)}; got {align!r}")
    rate = positive(fps, "fps")
    if not eps > 0:
        raise metric_input_error(f"eps must be > 0, got {eps!r}")
    pred = _as_batch(pred_joints, "pred_joints")
    gt = _as_batch(gt_joints, "gt_joints")
    if pred.shape[2] != gt.shape[2]:
        raise metric_input_error(f"pred_joints has {pred.shape[2]} joints, gt_joints {gt.shape[2]}; they must match")
    if gt_fps is not None and positive(gt_fps, "gt_fps") != rate:
        gt = _resample(gt, float(gt_fps), rate)
        if gt.shape[1] < MIN_FRAMES:
            raise metric_input_error(f"gt_joints is shorter than {MIN_FRAMES} frames at {rate} fps")
    acc_pred = joint_accelerations(pred, rate)
    acc_gt = joint_accelerations(gt, rate)
    if align == "crop":
        n = min(acc_pred.shape[1], acc_gt.shape[1])
        acc_pred, acc_gt = acc_pred[:, :n], acc_gt[:, :n]
    else:
        n = max(acc_pred.shape[1], acc_gt.shape[1])
    p_pred = power_spectra(acc_pred, n_fft=n, eps=eps)
    p_gt = power_spectra(acc_gt, n_fft=n, eps=eps)
    # KL >= 0; the clamp only removes rounding residue (-1e-16) for identical spectra.
    return PSKL(
        gt_to_pred=max(0.0, float(kl_divergence(p_gt, p_pred).mean())),
        pred_to_gt=max(0.0, float(kl_divergence(p_pred, p_gt).mean())),
    )


def _as_batch(x: Any, name: str, min_frames: int = MIN_FRAMES) -> FloatArray:
    """``(T, J, 3)`` or ``(B, T, J, 3)`` as ``(B, T, J, 3)`` float64 with at least ``min_frames`` frames."""
    arr = as_points(x, name, ndims=(3, 4))
    if arr.ndim == 3:
        arr = arr[None]
    if arr.shape[0] == 0 or arr.shape[2] == 0:
        raise metric_input_error(f"{name} has no sequences or no joints: shape {arr.shape}")
    if arr.shape[1] < min_frames:
        raise metric_input_error(f"{name} needs at least {min_frames} frames, got {arr.shape[1]}")
    return arr


def _resample(x: FloatArray, src_fps: float, dst_fps: float) -> FloatArray:
    """Linear interpolation in time of ``(B, T, J, 3)`` from ``src_fps`` to ``dst_fps`` (same duration)."""
    duration = (x.shape[1] - 1) / src_fps
    t = np.arange(int(np.floor(duration * dst_fps + 1e-9)) + 1) / dst_fps
    pos = np.clip(t * src_fps, 0.0, x.shape[1] - 1)
    lo = np.minimum(np.floor(pos).astype(np.int64), x.shape[1] - 2)  # callers guarantee T >= 3
    w = (pos - lo)[None, :, None, None]
    return (1.0 - w) * x[:, lo] + w * x[:, lo + 1]
