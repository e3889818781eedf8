"""Timing and paths: minimum-jerk profiles, durations from distance, clearance arcs over obstacles.

A wrist (or carried-object) path between two poses is a straight line bent by a parabolic
detour, ``p(s) = a + (b - a) s + 4 s (1 - s) (h z + o)``, travelled with the minimum-jerk profile
``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (Flash & Hogan 1985), zero velocity and acceleration
at both ends.  The rise ``h`` and the horizontal swerve ``o`` (towards the body or sideways) are
the shortest that keep the moving points (hand and, while carrying, object surface samples
rigidly attached to the wrist) ``clearance`` away from the obstacles' SDF: a rise clears what
stands in the way, a swerve towards the body pulls an object out from under a shelf first.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from favor.geometry import rotations
from favor.geometry.sdf import PrimitiveSet
from favor.motion.config import MotionOptions, Timing

SdfFn = Callable[[torch.Tensor], torch.Tensor]
UP = np.array([0.0, 0.0, 1.0])


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress ``s`` in [0, 1] for normalized time ``tau`` in [0, 1]."""
    t = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    return t**3 * (10.0 - 15.0 * t + 6.0 * t * t)


def phase_taus(num_frames: int) -> np.ndarray:
    """Normalized times ``(1/n, 2/n, ..., 1)`` of a phase's frames (its start is the previous phase's end)."""
    return np.arange(1, num_frames + 1, dtype=np.float64) / num_frames


def frames_for(seconds: float, fps: int) -> int:
    """Frames of a phase lasting ``seconds`` at ``fps`` (at least 2, so every phase moves smoothly)."""
    return max(2, round(seconds * fps))


def move_seconds(distance_m: float, timing: Timing, carrying: bool = False) -> float:
    """Duration of a reach or carry over ``distance_m`` metres (a Fitts-like affine law)."""
    speed = timing.carry_speed_m_s if carrying else timing.hand_speed_m_s
    return max(timing.min_move_s, timing.base_s + distance_m / speed)


def slerp_rotmats(Ra: np.ndarray, Rb: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations from ``Ra`` to ``Rb`` (``(3, 3)`` each) at progress ``s`` ``(N,)``."""
    R0 = torch.as_tensor(Ra, dtype=torch.float64)[None]
    R1 = torch.as_tensor(Rb, dtype=torch.float64)[None]
    out = rotations.rotmat_slerp(R0, R1, torch.as_tensor(np.asarray(s, dtype=np.float64)))
    return out[:, 0].numpy()


@dataclass(frozen=True)
class Detour:
    """How a path leaves the straight line: its peak rise and its peak horizontal swerve (at mid-path)."""

    height: float
    """Peak rise above the straight line, metres."""
    offset: np.ndarray
    """``(3,)`` peak horizontal displacement (towards the body, or sideways), metres."""
    gap: float
    """Smallest distance of the moving points to the obstacles along the path (ends excluded), metres."""

    @property
    def vector(self) -> np.ndarray:
        return self.height * UP + self.offset


STRAIGHT = Detour(0.0, np.zeros(3), math.inf)


def bulged(a: np.ndarray, b: np.ndarray, s: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """``(C, N, 3)`` points of the paths from ``a`` to ``b`` at progress ``s`` ``(N,)``, one per bulge
    vector ``(C, 3)`` (the displacement at mid-path)."""
    s = np.asarray(s, dtype=np.float64)[None, :, None]
    return a + (b - a) * s + 4.0 * s * (1.0 - s) * np.asarray(vectors, dtype=np.float64)[:, None]


def detour_positions(a: np.ndarray, b: np.ndarray, s: np.ndarray, detour: Detour) -> np.ndarray:
    """``(N, 3)`` points of the path from ``a`` to ``b`` at progress ``s`` ``(N,)``, bulging by ``detour``."""
    return bulged(a, b, s, detour.vector[None])[0]


def horizontal_unit(v: np.ndarray) -> np.ndarray | None:
    """``v`` projected on the floor and normalized; None when it is (nearly) vertical."""
    h = np.array([v[0], v[1], 0.0])
    n = float(np.linalg.norm(h))
    return h / n if n > 1e-6 else None


def _candidates(
    a: np.ndarray, b: np.ndarray, max_height: float, back: np.ndarray | None, max_offset: float
) -> np.ndarray:
    """``(C, 3)`` bulge vectors: rises alone, then with swerves towards the body and to both sides.

    Sideways is across ``back`` (the body's left and right); with no body known, across the
    travel.  A path never swerves away from the body: the arm could not follow it.
    """
    heights = np.arange(0.0, max_height + 1e-9, 0.02)
    ref = back if back is not None else horizontal_unit(b - a)
    dirs: list[np.ndarray] = []
    if ref is not None:
        side = np.cross(UP, ref)
        dirs = [ref, side, -side] if back is not None else [side, -side]
    radii = np.arange(0.05, max_offset + 1e-9, 0.05)
    offsets = [np.zeros(3)] + [r * d for r in radii for d in dirs]
    return np.asarray([h * UP + o for h in heights for o in offsets])


def clearance_path(
    sdf: SdfFn | None,
    T_a: np.ndarray,
    T_b: np.ndarray,
    points_local: np.ndarray,
    clearance: float,
    max_height: float,
    *,
    back: np.ndarray | None = None,
    body_xy: np.ndarray | None = None,
    max_offset: float = 0.4,
    samples: int = 20,
    ramp: float = 0.15,
    max_points: int = 64,
    batch: int = 48,
    coarse: tuple[int, int] = (4, 8),
    search_margin_m: float = MotionOptions.clearance_search_m,
) -> Detour:
    """The shortest detour keeping rigid points ``clearance`` off the obstacles.

    Candidates rise in 2 cm steps up to ``max_height`` and may also swerve (5 cm steps up to
    ``max_offset``) towards the body -- to pull an object out from under a shelf before raising
    it -- or to either side; they are tried shortest first.  When none keeps the clearance the
    one that misses it by the least is returned.  Only the obstacles within ``clearance`` + 5 cm of
    some candidate are evaluated (the answer is the same); a gap beyond that reach is reported as
    measured to those obstacles alone.

    Args:
        sdf: obstacle SDF (positive outside); None means no obstacles.
        T_a, T_b: ``(4, 4)`` start and end poses of the moving frame (the wrist or the object).
        points_local: ``(K, 3)`` points attached to that frame (hand vertices, object samples).
        clearance: wanted gap, metres.
        max_height: the path never rises higher above the straight line, metres.
        back: horizontal unit vector from the path towards the body, if known.
        body_xy: the body's vertical axis (pelvis x, y): a swerve may not bring the path closer
            to it than 20 cm (or than the straight line comes), nor take it more than 5 cm
            farther than the straight line goes.
        max_offset: largest swerve, metres.
        samples: path samples checked (ends excluded).
        ramp: share of the path at each end over which the wanted gap grows from the gap the end
            itself has (a grasp or a placement touches things on purpose) to ``clearance``.
        max_points: the moving points are thinned to this many for the search.
        batch: candidates evaluated per SDF call.
        coarse: every how many samples and points the first pass looks at (``(1, 1)``: the first
            pass is the full one -- the exhaustive reference; the answer is the same).
        search_margin_m: the search looks at the obstacles within ``clearance`` + this of its candidates
            (``MotionOptions.clearance_search_m``).
    """
    if sdf is None or len(points_local) == 0:
        return STRAIGHT
    a, b = T_a[:3, 3], T_b[:3, 3]
    s = np.linspace(0.0, 1.0, samples + 2)[1:-1]
    R = torch.as_tensor(slerp_rotmats(T_a[:3, :3], T_b[:3, :3], s), dtype=torch.float64)
    step = max(1, math.ceil(len(points_local) / max_points))
    local = torch.as_tensor(points_local[::step], dtype=torch.float64)
    rotated = torch.einsum("nij,kj->nki", R, local)  # (S, K, 3)
    # near an end, ask only for a little more than the gap the end itself has
    gap_a = max(float(_gap(sdf, T_a[:3, :3][None], a[None], local)[0]), 0.0)
    gap_b = max(float(_gap(sdf, T_b[:3, :3][None], b[None], local)[0]), 0.0)
    rate = clearance / ramp
    want = np.minimum(clearance, np.minimum(gap_a + rate * s, gap_b + rate * (1.0 - s)))  # (S,)
    vecs = _candidates(a, b, max_height, back, max_offset)
    paths = bulged(a, b, np.linspace(0.0, 1.0, 17), vecs)  # (C, 17, 3)
    if isinstance(sdf, PrimitiveSet):
        # only the obstacles within reach of some candidate decide; a kitchen has many more
        reach = np.concatenate([bulged(a, b, s, vecs).reshape(-1, 3), a[None], b[None]])
        spread = rotated.reshape(-1, 3).numpy()
        lo = reach.min(axis=0) + np.minimum(spread.min(axis=0), 0.0)
        hi = reach.max(axis=0) + np.maximum(spread.max(axis=0), 0.0)
        sdf = sdf.near(lo, hi, clearance + search_margin_m)
    length = np.linalg.norm(np.diff(paths, axis=1), axis=-1).sum(axis=1)
    keep = np.ones(len(vecs), dtype=bool)
    if body_xy is not None:
        radial = np.linalg.norm(paths[..., :2] - body_xy, axis=-1)  # (C, 17)
        near = min(0.2, float(radial[0].min()))  # candidate 0 is the straight line
        far = float(radial[0].max()) + 0.05
        keep = (radial.min(axis=1) >= near - 1e-6) & (radial.max(axis=1) <= far + 1e-6)
        keep[0] = True  # the straight rise-free path is always allowed
    order = np.asarray([int(i) for i in np.argsort(length, kind="stable") if keep[i]])

    def evaluate(rows: np.ndarray, sample_rows: np.ndarray, point_step: int) -> tuple[np.ndarray, np.ndarray]:
        """Per candidate of ``rows`` (indices into ``order``): how much its worst sample beats the
        wanted gap, and its smallest gap, over ``sample_rows`` and every ``point_step``-th point."""
        out_gaps, out_min = np.empty(len(rows)), np.empty(len(rows))
        pts = rotated[sample_rows][:, ::point_step]
        for start in range(0, len(rows), batch):
            idx = order[rows[start : start + batch]]
            pos = bulged(a, b, s[sample_rows], vecs[idx])  # (B, S', 3)
            world = pts[None] + torch.as_tensor(pos, dtype=torch.float64)[:, :, None]  # (B, S', K', 3)
            with torch.no_grad():
                raw = sdf(world.reshape(-1, 3).float()).reshape(len(idx), len(sample_rows), -1)
                d = raw.min(dim=2).values.double().numpy()
            out_gaps[start : start + len(idx)] = (d - want[sample_rows]).min(axis=1)
            out_min[start : start + len(idx)] = d.min(axis=1)
        return out_gaps, out_min

    # Coarse pass over every candidate (by default every fourth sample, an eighth of the points): a
    # subset of the fine pass's points, so a coarse gap is never below the fine one.  A candidate failing
    # coarse fails fine; the fine pass then runs shortest first over the coarse survivors, and the
    # first to keep the clearance is the answer -- the same one the fine pass over all would give.
    every = np.arange(len(order))
    all_samples = np.arange(samples)
    coarse_gap, _ = evaluate(every, all_samples[:: coarse[0]], coarse[1])
    fine_gap: dict[int, tuple[float, float]] = {}
    survivors = every[coarse_gap >= 0.0]
    for start in range(0, len(survivors), batch):
        rows = survivors[start : start + batch]
        gaps, lows = evaluate(rows, all_samples, 1)
        fine_gap.update({int(r): (float(g), float(m)) for r, g, m in zip(rows, gaps, lows, strict=True)})
        ok = np.flatnonzero(gaps >= 0.0)
        if len(ok):
            return _detour(vecs[order[rows[ok[0]]]], float(lows[ok[0]]))
    # None keeps it: the one missing by the least (the shortest among equals).  Branch and bound
    # on the coarse gap, an upper bound of the fine one: candidates are refined best-bound first
    # until no remaining bound reaches the best fine gap found.
    best_row, best = -1, (-math.inf, -math.inf)
    by_bound = every[np.argsort(-coarse_gap, kind="stable")]
    for start in range(0, len(by_bound), batch):
        rows = by_bound[start : start + batch]
        if best_row >= 0 and coarse_gap[rows[0]] < best[0]:
            break
        todo = np.asarray([r for r in rows if int(r) not in fine_gap], dtype=np.int64)
        if len(todo):
            gaps, lows = evaluate(todo, all_samples, 1)
            fine_gap.update({int(r): (float(g), float(m)) for r, g, m in zip(todo, gaps, lows, strict=True)})
        for r in rows:
            g = fine_gap[int(r)]
            if g[0] > best[0] or (g[0] == best[0] and r < best_row):
                best_row, best = int(r), g
    return _detour(vecs[order[best_row]], best[1])


@dataclass(frozen=True)
class Via:
    """A path through a waypoint: two detoured legs travelled as one (no stop at the waypoint)."""

    waypoint: np.ndarray
    """``(4, 4)`` pose at the waypoint (its rotation the slerp at its share of the straight length)."""
    legs: tuple[Detour, Detour]
    share: float
    """Share of the straight length before the waypoint."""

    @property
    def gap(self) -> float:
        return min(self.legs[0].gap, self.legs[1].gap)

    def poses(self, T_a: np.ndarray, T_b: np.ndarray, s: np.ndarray, dense: int = 400) -> np.ndarray:
        """``(N, 4, 4)`` poses at progress ``s`` ``(N,)``: positions by arc length along both legs, the rotation
        slerped from ``T_a``'s to ``T_b``'s over the whole path."""
        u = np.linspace(0.0, 1.0, dense)
        w = self.waypoint[:3, 3]
        pts = np.concatenate([
            detour_positions(T_a[:3, 3], w, u, self.legs[0]), detour_positions(w, T_b[:3, 3], u, self.legs[1])[1:]
        ])  # fmt: skip
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        at = np.asarray(s, dtype=np.float64) * arc[-1]
        out = np.tile(np.eye(4), (len(at), 1, 1))
        out[:, :3, 3] = np.stack([np.interp(at, arc, pts[:, k]) for k in range(3)], axis=1)
        out[:, :3, :3] = slerp_rotmats(T_a[:3, :3], T_b[:3, :3], np.asarray(s, dtype=np.float64))
        return out


def via_path(
    sdf: SdfFn,
    T_a: np.ndarray,
    T_b: np.ndarray,
    points_local: np.ndarray,
    clearance: float,
    max_height: float,
    body_xy: np.ndarray,
    *,
    reach_m: tuple[float, ...] = (0.1, 0.15, 0.2, 0.25, 0.3),
    max_offset: float = 0.4,
    search_margin_m: float = MotionOptions.clearance_search_m,
) -> Via | None:
    """The shortest path through a waypoint in front of either end that keeps the clearance (at the searches'
    samples, and outside everything along the whole path), else the one closest to outside; None when neither
    end has a front (the body stands over it).

    One bulge cannot enter a shelf's compartment under the board above it: rising clears the front edge
    on the way up and cuts through the board on the way down.  A hand puts a mug in such a place by
    bringing it level in front of the opening first and sliding it in.  The waypoints lie level with an
    end, ``reach_m`` from it towards the body (``body_xy``: the side it stands on, the open one); each leg
    is a :func:`clearance_path` of its own (with ``max_offset`` and ``search_margin_m``).
    """
    a, b = T_a[:3, 3], T_b[:3, 3]
    straight = float(np.linalg.norm(b - a))
    tried: list[tuple[float, Via]] = []
    for end in (b, a):
        front = horizontal_unit(np.array([*(np.asarray(body_xy) - end[:2]), 0.0]))
        if front is None:
            continue
        for r in reach_m:
            w = end + r * front
            d_a, d_b = float(np.linalg.norm(w - a)), float(np.linalg.norm(b - w))
            share = d_a / max(d_a + d_b, 1e-9)
            T_w = np.eye(4)
            T_w[:3, :3] = slerp_rotmats(T_a[:3, :3], T_b[:3, :3], np.array([share]))[0]
            T_w[:3, 3] = w
            legs = tuple(
                clearance_path(
                    sdf, P, Q, points_local, clearance, max_height, body_xy=body_xy,
                    back=horizontal_unit(np.array([*(np.asarray(body_xy) - (P[:2, 3] + Q[:2, 3]) / 2), 0.0])),
                    max_offset=max_offset, search_margin_m=search_margin_m,
                )
                for P, Q in ((T_a, T_w), (T_w, T_b))
            )  # fmt: skip
            tried.append((d_a + d_b - straight, Via(T_w, (legs[0], legs[1]), share)))
    if not tried:
        return None
    # the legs' searches look at samples; a leg ending at its waypoint may cut a board's edge between the last
    # sample and the waypoint (the wanted gap ramps down at a leg's ends): each is checked along its whole path
    best: tuple[float, Via] | None = None
    for _, via in sorted(tried, key=lambda t: (t[1].gap < 0.0, t[0])):
        dense = path_gap(sdf, via.poses(T_a, T_b, np.linspace(0.0, 1.0, 61)[1:-1]), points_local)
        if via.gap >= 0.0 and dense > 0.0:
            return via
        if best is None or dense > best[0]:
            best = (dense, via)
    assert best is not None
    return best[1]


def path_gap(sdf: SdfFn, poses: np.ndarray, points_local: np.ndarray) -> float:
    """Smallest SDF value of the rigid points over the poses ``(N, 4, 4)`` (metres; negative: inside)."""
    local = torch.as_tensor(np.asarray(points_local), dtype=torch.float64)
    return float(_gap(sdf, poses[:, :3, :3], poses[:, :3, 3], local).min()) if len(poses) else math.inf


def headroom(
    sdf: SdfFn | None, T: np.ndarray, points_local: np.ndarray, up_to: float, margin: float, step: float = 0.01
) -> float:
    """How far (metres, at most ``up_to``) the rigid points at ``T`` ``(4, 4)`` rise straight up before they close in
    on something above within ``margin``.

    An object on the lower board of a shelf (and the hand holding it from above) has a few centimetres
    under the board above, not the lift a table gives it; lifting it the full height would put the hand
    into that board, and a path that then leaves level can only go out through the front.
    """
    if sdf is None or len(points_local) == 0 or up_to <= 0.0:
        return max(up_to, 0.0)
    rises = np.arange(1, math.floor(up_to / step + 1e-9) + 1) * step
    if len(rises) == 0 or rises[-1] < up_to - 1e-9:
        rises = np.append(rises, up_to)
    local = torch.as_tensor(np.asarray(points_local), dtype=torch.float64)
    rises = np.concatenate([[0.0], rises])
    gaps = _gap(sdf, np.repeat(T[None, :3, :3], len(rises), axis=0), T[:3, 3] + rises[:, None] * UP, local)
    # blocked where the gap closes in below the margin: something above (a neighbour beside the target keeps
    # its gap as the points rise, and the support's falls behind them)
    closing = np.diff(gaps) < -1e-4
    blocked = np.flatnonzero(closing & (gaps[1:] < margin))
    rises = rises[1:]
    if len(blocked) == 0:
        return float(up_to)
    return float(rises[blocked[0] - 1]) if blocked[0] > 0 else 0.0


def _detour(vec: np.ndarray, gap: float) -> Detour:
    return Detour(float(vec[2]), np.array([vec[0], vec[1], 0.0]), gap)


def _gap(sdf: SdfFn, Rs: np.ndarray, pos: np.ndarray, local: torch.Tensor) -> np.ndarray:
    """Per pose, the smallest SDF value of the rigid points."""
    R = torch.as_tensor(Rs, dtype=torch.float64)
    p = torch.as_tensor(pos, dtype=torch.float64)
    world = torch.einsum("nij,kj->nki", R, local) + p[:, None]
    with torch.no_grad():
        return sdf(world.float()).reshape(len(R), -1).min(dim=1).values.double().numpy()
