"""The body fit (MoSh++-style, our own): marker trajectories -> SMPL-X parameters per frame.

Stage 1 (calibration) fits the shape and the per-marker offsets on a window of frames that see most
markers: shape by a gradient-free search on ``betas[0]`` (the mannequin's shape preparation is not
differentiable), the offsets jointly with the window's poses by Adam, pulled to the preset skin offset.
Stage 2 fits the pose of every internal frame (the capture subsampled to ``FitConfig.internal_hz``) in
chunks, each a batch warm-started from the previous chunk's last pose, minimising

    data      sum over visible markers of |marker(theta) - observed|^2 (cm^2, per marker of the set)
  + prior     w_j |theta_j - theta_standing_j|^2, w_j large for a joint no visible marker moves with
  + limits    squared excess over ``body.joint_limits`` (absolute pose)
  + smooth    squared pose / root velocity between internal frames (and to the previous chunk)
  + floor     squared sole penetration below z = 0 on frames whose leg markers are seen

The root is initialised per frame by Kabsch on the trunk markers.  The internal frames are then slerped
to every capture frame and the residuals measured there.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from favor.body.base import NUM_BETAS, BodyModel, BodyParams
from favor.body.limits import absolute_full_pose
from favor.capture.config import FitConfig
from favor.capture.fit_init import (
    LEG_JOINTS,
    MarkerRig,
    build_rig,
    kabsch_root,
    marker_points,
    standing_pose,
)
from favor.capture.resample import resample_params
from favor.capture.types import FittedSequence
from favor.errors import FavorError
from favor.geometry import rotations

MIN_MARKERS = 4
"""Fewer markers than this in the whole set cannot fix a root pose (6 DoF) with a body hanging off it."""
_CM = 100.0
DTYPE = torch.float32
"""The optimisation's dtype: a mannequin forward + backward at batch 60 takes 19 ms in float32, 28 in float64."""
_SOLES_KEPT = 48
FLOOR_WARNING_M = 0.05
"""Standing legs (no leg marker seen) whose soles end deeper than this below z = 0 are warned about."""


@dataclass
class _Problem:
    """What every Adam run of one capture shares."""

    body: BodyModel
    rig: MarkerRig
    rows: np.ndarray  # skinned rows: the markers' vertices then a few sole vertices
    lower: torch.Tensor  # (21, 3) body-joint limits, radians
    upper: torch.Tensor
    standing: torch.Tensor  # (21, 3) the prior's target
    legs_seen: np.ndarray  # (T,) bool: frames where a leg marker is visible
    config: FitConfig


def _problem(body: BodyModel, rig: MarkerRig, visible: np.ndarray, config: FitConfig) -> _Problem:
    soles = np.asarray(body.regions.soles, dtype=np.int64)
    soles = soles[np.linspace(0, len(soles) - 1, min(_SOLES_KEPT, len(soles))).astype(np.int64)]
    limits = body.joint_limits
    leg_markers = np.isin(rig.joints, LEG_JOINTS)
    return _Problem(
        body=body,
        rig=rig,
        rows=np.concatenate([rig.vertex_ids, soles]),
        lower=torch.as_tensor(limits.lower[1:22], dtype=DTYPE),
        upper=torch.as_tensor(limits.upper[1:22], dtype=DTYPE),
        standing=standing_pose(1).body_pose[0].to(DTYPE),
        legs_seen=np.asarray(
            visible[:, leg_markers].any(axis=1) if leg_markers.any() else np.zeros(len(visible), bool)
        ),
        config=config,
    )


def _params(orient: torch.Tensor, pose: torch.Tensor, transl: torch.Tensor, betas: torch.Tensor) -> BodyParams:
    base = BodyParams.zeros(orient.shape[0], DTYPE)
    return replace(base, global_orient=orient, body_pose=pose, transl=transl, betas=betas.expand(orient.shape[0], -1))


def _solve(
    prob: _Problem,
    frames: np.ndarray,
    obs: np.ndarray,
    init: BodyParams,
    offsets: torch.Tensor,
    iters: int,
    *,
    fit_offsets: bool = False,
    anchor: BodyParams | None = None,
    smooth: bool = True,
) -> tuple[BodyParams, torch.Tensor, float]:
    """Adam on the pose of ``frames`` (capture indices, ``obs (B, M, 3)`` NaN where unseen).

    Returns the fitted params (detached), the offsets and the final mean squared marker error (cm^2).
    """
    cfg, rig = prob.config, prob.rig
    vis = torch.as_tensor(np.isfinite(obs).all(axis=-1), dtype=DTYPE)  # (B, M)
    target = torch.as_tensor(np.nan_to_num(obs), dtype=DTYPE)
    observed = torch.as_tensor(np.isfinite(obs).all(axis=-1) @ rig.subtree_observers[1:22].T > 0)  # (B, 21)
    missing = 1.0 - vis.mean(dim=1, keepdim=True)
    w_prior = torch.where(observed, cfg.prior_observed * (1.0 + 4.0 * missing), torch.tensor(cfg.prior_unobserved))
    floor_on = torch.as_tensor(prob.legs_seen[frames], dtype=DTYPE)
    betas = init.betas[:1]
    orient = init.global_orient.clone().requires_grad_(True)
    pose = init.body_pose.clone().requires_grad_(True)
    transl = init.transl.clone().requires_grad_(True)
    base = torch.as_tensor(rig.base_offsets, dtype=DTYPE)
    delta = (offsets - base).clone().requires_grad_(fit_offsets)
    variables = [orient, pose, transl, *([delta] if fit_offsets else [])]
    opt = torch.optim.LBFGS(
        variables,
        lr=1.0,
        max_iter=iters,
        history_size=20,
        line_search_fn="strong_wolfe",
        tolerance_grad=1e-9,
        tolerance_change=1e-12,
    )
    hand_mean = prob.body.hand_mean
    m = rig.num_markers
    last = [float("nan")]

    def objective() -> torch.Tensor:
        opt.zero_grad()
        params = _params(orient, pose, transl, betas)
        out = prob.body.forward_vertices(params, prob.rows)
        points = marker_points(replace(out, vertices=out.vertices[:, :m]), rig, base + delta)
        err2 = ((points - target) * _CM).square().sum(dim=-1) * vis  # (B, M) cm^2
        data = err2.sum() / m
        prior = (w_prior[..., None] * (pose - prob.standing).square()).sum()
        absolute = absolute_full_pose(params, hand_mean)[:, 1:22]
        limits = (
            cfg.limit_weight * (torch.relu(prob.lower - absolute) + torch.relu(absolute - prob.upper)).square().sum()
        )
        lowest = out.vertices[:, m:, 2].amin(dim=1) * _CM
        floor = cfg.floor_weight * (floor_on * torch.relu(-lowest - cfg.floor_tolerance_m * _CM).square()).sum()
        loss = data + prior + limits + floor
        if smooth:
            R = rotations.rotvec_to_rotmat(orient)
            seq_pose, seq_R, seq_t = pose, R, transl * _CM / 10
            if anchor is not None:
                seq_pose = torch.cat([anchor.body_pose, pose])
                seq_R = torch.cat([rotations.rotvec_to_rotmat(anchor.global_orient), R])
                seq_t = torch.cat([anchor.transl * _CM / 10, seq_t])
            if seq_pose.shape[0] > 1:
                vel = (seq_pose[1:] - seq_pose[:-1]).square().sum() + (seq_R[1:] - seq_R[:-1]).square().sum()
                loss = loss + cfg.smooth_weight * (vel + (seq_t[1:] - seq_t[:-1]).square().sum())
        if fit_offsets:
            loss = loss + cfg.offset_reg * delta.square().sum()
        loss.backward()
        last[0] = float(err2.detach().sum() / vis.sum().clamp(min=1.0))
        return loss

    opt.step(objective)
    if fit_offsets:
        with torch.no_grad():
            norm = delta.norm(dim=1, keepdim=True).clamp(min=1e-12)
            delta.mul_(torch.clamp(cfg.max_offset_change_m / norm, max=1.0))
    fitted = _params(orient.detach(), pose.detach(), transl.detach(), betas)
    return fitted, (base + delta).detach(), last[0]


def _init(
    frames: np.ndarray, orient: torch.Tensor, transl: torch.Tensor, pose: torch.Tensor, betas: torch.Tensor
) -> BodyParams:
    picked = (orient[frames].to(DTYPE), pose.expand(len(frames), -1, -1).to(DTYPE), transl[frames].to(DTYPE))
    return _params(picked[0].clone(), picked[1].clone(), picked[2].clone(), betas)


def _calibrate(
    prob: _Problem, positions: np.ndarray, window: np.ndarray, start: BodyParams
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stage 1 on the ``window`` frames (posed ``start``): ``(1, 10)`` betas and ``(M, 3)`` offsets.

    The first ``FitConfig.shape_coefficients`` shape coefficients are searched one after the other (three
    probes, then parabolic steps through the best three), each candidate scored by the window's marker
    error after a pose fit warm-started from the nearest candidate's; the offsets are then fitted jointly
    with the window's poses.
    """
    cfg = prob.config
    base = torch.as_tensor(prob.rig.base_offsets, dtype=DTYPE)
    obs = positions[window]
    shape = torch.zeros(NUM_BETAS, dtype=DTYPE)
    best_pose = start
    for coefficient in range(cfg.shape_coefficients):
        shape, best_pose = _search(prob, window, obs, base, best_pose, shape, coefficient)
    fitted, offsets, _ = _solve(prob, window, obs, best_pose, base, cfg.calib_iters, fit_offsets=True, smooth=False)
    return fitted.betas[:1], offsets


def _search(
    prob: _Problem,
    window: np.ndarray,
    obs: np.ndarray,
    base: torch.Tensor,
    start: BodyParams,
    shape: torch.Tensor,
    coefficient: int,
) -> tuple[torch.Tensor, BodyParams]:
    """The best value of ``shape[coefficient]`` (the others fixed) and the window's poses with it."""
    cfg = prob.config
    scores: dict[float, float] = {}
    poses: dict[float, BodyParams] = {}

    def evaluate(value: float) -> None:
        value = float(np.clip(round(value, 3), *cfg.beta_range))
        if value in scores:
            return
        betas = shape.clone()
        betas[coefficient] = value
        near = min(poses, key=lambda k: abs(k - value)) if poses else None
        init = replace(start if near is None else poses[near], betas=betas.expand(len(window), -1).clone())
        fitted, _, err = _solve(prob, window, obs, init, base, cfg.calib_iters, smooth=False)
        scores[value], poses[value] = err, fitted

    lo, hi = cfg.beta_range
    current = float(shape[coefficient])
    probes = [current, lo / 2, hi / 2] if cfg.shape_search >= 3 else [current]
    for value in probes:
        evaluate(value)
    for _ in range(max(0, cfg.shape_search - len(probes))):
        keys = sorted(scores)
        best = min(keys, key=scores.__getitem__)
        i = keys.index(best)
        if 0 < i < len(keys) - 1:
            x = np.array(keys[i - 1 : i + 2])
            a, b, _c = np.polyfit(x, np.array([scores[k] for k in x]), 2)
            step = float(-b / (2 * a)) if a > 1e-12 else best
        else:
            step = best + (keys[1] - keys[0]) * (-1 if i == 0 else 1)
        evaluate(step)
    best = min(scores, key=scores.__getitem__)
    out = shape.clone()
    out[coefficient] = best
    return out, poses[best]


def internal_frames(num_frames: int, rate_hz: float, internal_hz: float) -> np.ndarray:
    """Capture frames fitted in stage 2: every ``round(rate / internal_hz)``-th and the last one."""
    step = max(1, round(rate_hz / internal_hz))
    frames = np.arange(0, num_frames, step)
    return frames if frames[-1] == num_frames - 1 else np.append(frames, num_frames - 1)


def _chunks(prob: _Problem, positions: np.ndarray, frames: np.ndarray, init: BodyParams, iters: int) -> BodyParams:
    """Fit ``frames`` (with per-frame ``init``) in chunks, each smoothed onto the previous chunk's last frame."""
    size = prob.config.chunk_frames
    fitted: list[BodyParams] = []
    anchor: BodyParams | None = None
    offsets = torch.as_tensor(prob.rig.base_offsets, dtype=DTYPE)
    for s in range(0, len(frames), size):
        chunk = frames[s : s + size]
        start = init.index(slice(s, s + size))
        if anchor is not None:
            # carry the previous chunk's end correction (its fit vs its start) into this chunk's start
            prev = init.index(s - 1)
            fix = (
                rotations.rotvec_to_rotmat(anchor.global_orient[0])
                @ rotations.rotvec_to_rotmat(prev.global_orient[0]).T
            )
            start.global_orient = rotations.rotmat_to_rotvec(fix @ rotations.rotvec_to_rotmat(start.global_orient))
            start.transl = start.transl + (anchor.transl - prev.transl)
        out, _, _ = _solve(prob, chunk, positions[chunk], start, offsets, iters, anchor=anchor)
        fitted.append(out)
        anchor = out.index(-1)
    return BodyParams.cat(fitted)


def _spread(params: BodyParams, at: np.ndarray, frames: np.ndarray) -> BodyParams:
    """``params`` known at capture frames ``at`` slerped to capture frames ``frames``."""
    return resample_params(params, np.interp(frames, at, np.arange(len(at))))


def fit_body(
    positions: np.ndarray,
    rate_hz: float,
    vertex_ids: np.ndarray,
    skin_offsets_m: np.ndarray,
    body: BodyModel,
    labels: tuple[str, ...],
    config: FitConfig | None = None,
) -> FittedSequence:
    """Fit the body to ``(T, M, 3)`` marker positions (metres, z up, NaN unseen) at ``rate_hz``.

    The order of work: Kabsch roots; key frames (``FitConfig.key_hz``) fitted cold from the standing pose;
    stage 1 on the best-seen key frames; every internal frame fitted from the key frames' slerp, in chunks;
    the internal frames slerped to every capture frame.

    Args:
        vertex_ids: ``(M,)`` skin vertex of each marker (:func:`favor.capture.landmarks.landmark_vertices`).
        skin_offsets_m: ``(M,)`` marker centre distance from the skin, metres.
        labels: ``(M,)`` the markers' labels (kept in the result).

    Returns:
        A :class:`FittedSequence` at ``rate_hz`` with per-frame residuals (mm).

    Raises:
        FavorError: ``too-few-markers`` when fewer than :data:`MIN_MARKERS` markers are ever seen.
    """
    cfg = config or FitConfig()
    positions = np.asarray(positions, dtype=np.float64)
    T = positions.shape[0]
    visible = np.isfinite(positions).all(axis=-1)
    ever = visible.any(axis=0) if T else np.zeros(positions.shape[1], bool)
    if T == 0 or int(ever.sum()) < MIN_MARKERS:
        raise FavorError(
            "too-few-markers",
            f"only {int(ever.sum())} of the map's markers are ever seen; the fit needs at least {MIN_MARKERS}",
        )
    warnings: list[str] = []
    empty = np.flatnonzero(~visible.any(axis=1))
    if len(empty):
        warnings.append(f"{len(empty)} frame(s) see no marker (first {int(empty[0])}); their pose is interpolated")
    rig = build_rig(body, vertex_ids, skin_offsets_m)
    prob = _problem(body, rig, visible, cfg)
    betas = torch.zeros(1, NUM_BETAS, dtype=DTYPE)
    orient, transl, solved = kabsch_root(positions, body, rig, betas[0])
    if not solved.any():
        warnings.append("no frame sees 3 trunk markers: the root starts at the origin")

    frames = internal_frames(T, rate_hz, min(cfg.internal_hz, rate_hz))
    keys = frames[:: max(1, round(len(frames) / max(1.0, T / rate_hz * cfg.key_hz)))]
    keys = keys if keys[-1] == frames[-1] else np.append(keys, frames[-1])
    key_fit = _chunks(prob, positions, keys, _init(keys, orient, transl, prob.standing[None], betas), cfg.key_iters)

    seen = visible[keys].sum(axis=1)
    window = np.sort(np.argsort(-seen, kind="stable")[: cfg.calib_frames])
    betas, offsets = _calibrate(prob, positions, keys[window], key_fit.index(window.tolist()))
    prob.rig = rig = replace(rig, base_offsets=offsets.numpy())

    start = _spread(replace(key_fit, betas=betas.expand(len(keys), -1).clone()), keys, frames)
    internal = _chunks(prob, positions, frames, start, cfg.chunk_iters)
    params = _spread(internal, frames, np.arange(T))
    residual = marker_residuals_mm(body, rig, offsets, params, positions)
    if not prob.legs_seen.any():
        warnings.extend(_floor_warning(body, internal, prob.rows[rig.num_markers :]))
    return FittedSequence(
        params=params.to(torch.float32),
        rate_hz=float(rate_hz),
        marker_labels=tuple(labels),
        residual_mm=residual,
        marker_offsets_m=offsets.numpy(),
        warnings=warnings,
    )


@torch.no_grad()
def _floor_warning(body: BodyModel, params: BodyParams, soles: np.ndarray) -> list[str]:
    """A warning when no leg marker is seen and the standing legs the prior gives end below the floor."""
    lowest = body.forward_vertices(params, soles).vertices[..., 2].amin(dim=1)
    depth = -float(lowest.median())
    if depth <= FLOOR_WARNING_M:
        return []
    return [
        f"no leg marker is seen: the legs are the standing pose, and they reach {depth:.2f} m below z = 0 "
        "(the subject sits, or the capture's floor is not at z = 0)"
    ]


@torch.no_grad()
def marker_residuals_mm(
    body: BodyModel, rig: MarkerRig, offsets: torch.Tensor, params: BodyParams, positions: np.ndarray, chunk: int = 512
) -> np.ndarray:
    """``(T, M)`` distance in mm between each observed marker and the fitted one (NaN where unseen)."""
    out = np.full(positions.shape[:2], np.nan)
    for s in range(0, positions.shape[0], chunk):
        p = params.index(slice(s, s + chunk)).to(DTYPE)
        points = marker_points(body.forward_vertices(p, rig.vertex_ids), rig, offsets).double().numpy()
        out[s : s + chunk] = np.linalg.norm(points - positions[s : s + chunk], axis=-1) * 1000.0
    return out
