"""Multi-view lifting: 2D detections + depth → one oriented 3D box per query.

Per view (:func:`detection_points`): the detection's pixels are back-projected
with the view's intrinsics and camera pose into world points.  A detection with
a mask (``scene-labels``) uses exactly its mask; a box-only detection
(``owlvit``) drops the support surface and floor pixels inside the box, then
keeps the depth cluster that covers most of the box's central part (what the
box is centred on, not what peeks in at its edges).

Across views (:func:`fuse_views`): each view's evidence has a centroid; a
RANSAC-style consensus picks the hypothesis centroid that most (score-weighted)
views agree with, at most one detection per view, within a radius that grows
with the object's size; the others are rejected as outliers.  The inliers'
points are merged, radial outliers dropped (median + 3.5 MAD), and an oriented
box fitted (:func:`fit_oriented_box`): yaw from PCA of the xy points (from the
minimum-area rectangle when the footprint is nearly isotropic, where PCA's
axes are arbitrary), extents from trimmed quantiles in that frame, z from the
trimmed min / max.

Confidence = mean inlier score × min(1, inliers / 3) × inliers / views with
evidence: one agreeing view is weak, three or more that all agree are strong.

Association (:func:`associate`): the lifted box against each scene object's
box by 3D IoU (yaw-rotated footprint intersection × z overlap), ties broken by
centre distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from favor.grounding.detect import Detection2D
    from favor.grounding.render import View
    from favor.schemas.scene import Scene, SceneObject


@dataclass(frozen=True)
class LiftSettings:
    """Knobs of the lifting (defaults suit 512-pixel views of tabletop objects)."""

    max_points_per_view: int = 3000
    """Back-projected points kept per detection (evenly subsampled)."""
    min_points: int = 10
    """A detection with fewer valid depth pixels gives no evidence."""
    view_radius_m: float = 0.05
    """Smallest centroid distance at which two views still agree (grows to 0.6 × object size)."""
    depth_gap_m: float = 0.03
    """Box-only detections: a jump in sorted depth larger than this separates surfaces."""
    box_core: float = 0.5
    """Box-only detections: the central share of the box (per side) that votes for the depth cluster."""
    trim: float = 0.002
    """Quantile trimmed at each end when fitting extents."""
    carve_margin_px: float = 3.0
    """Box-only detections: a point survives carving if it projects inside this many pixels of a box."""
    carve_share: float = 0.75
    """Box-only detections: share of the agreeing views whose box must contain a point."""
    support_snap_m: float = 0.03
    """A box whose bottom is at most this far above the support top is extended down to it
    (the support hides the lowest part of round objects from every camera)."""
    outlier_mad: float = 3.5
    """Radial outlier cut: median + this × 1.4826 × MAD of the xy distance to the median."""
    full_support_views: int = 3
    """Agreeing views needed for full confidence."""


@dataclass(frozen=True)
class OrientedBox3D:
    """A box rotated about world z: ``center`` ``(3,)`` and ``size`` ``(3,)`` metres, ``yaw`` radians.

    ``size`` is along the box's own x (``(cos yaw, sin yaw, 0)``), y and world z.
    """

    center: np.ndarray
    size: np.ndarray
    yaw: float

    @property
    def bottom_center(self) -> np.ndarray:
        """``(3,)`` centre of the bottom face — the scene contract's origin for primitives."""
        return self.center - np.array([0.0, 0.0, self.size[2] / 2.0])

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))

    def footprint(self) -> np.ndarray:
        """``(4, 2)`` xy corners, counter-clockwise."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.size[0] / 2.0, self.size[1] / 2.0
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return local @ np.array([[c, s], [-s, c]]) + self.center[:2]

    def corners(self) -> np.ndarray:
        """``(8, 3)`` corners: the footprint at the bottom, then at the top."""
        fp = self.footprint()
        z0, z1 = self.center[2] - self.size[2] / 2.0, self.center[2] + self.size[2] / 2.0
        return np.vstack([np.c_[fp, np.full(4, z0)], np.c_[fp, np.full(4, z1)]])

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """``(position (3,), quat_wxyz (4,))`` of the box's bottom centre, rotated by yaw about z."""
        return self.bottom_center, np.array([math.cos(self.yaw / 2.0), 0.0, 0.0, math.sin(self.yaw / 2.0)])


@dataclass(frozen=True)
class ViewEvidence:
    """One detection's world points ``(N, 3)`` and their median ``centroid`` ``(3,)``."""

    detection: Detection2D
    points: np.ndarray
    centroid: np.ndarray


@dataclass(frozen=True)
class Lifted3D:
    """The fused 3D estimate for one query."""

    query_index: int
    box: OrientedBox3D
    confidence: float
    points: np.ndarray = field(repr=False)
    inlier_views: tuple[int, ...] = ()
    outlier_views: tuple[int, ...] = ()


@dataclass(frozen=True)
class Association:
    """How well a lifted box matches scene object ``object_id``."""

    object_id: str
    iou: float
    center_distance_m: float


# --------------------------------------------------------------------------- per view


def _subsample(idx: np.ndarray, n: int) -> np.ndarray:
    if idx.size <= n:
        return idx
    return idx[np.linspace(0, idx.size - 1, n).astype(np.int64)]


def _box_pixels(view: View, box: np.ndarray, s: LiftSettings) -> np.ndarray:
    """Flat pixel indices of the object a box-only detection is centred on."""
    h, w = view.depth.shape
    x0, y0, x1, y1 = box
    c0, c1 = int(np.clip(np.floor(x0), 0, w)), int(np.clip(np.ceil(x1), 0, w))
    r0, r1 = int(np.clip(np.floor(y0), 0, h)), int(np.clip(np.ceil(y1), 0, h))
    if c1 <= c0 or r1 <= r0:
        return np.empty(0, dtype=np.int64)
    depth = view.depth[r0:r1, c0:c1]
    keep = (depth > 0) & ~view.support_mask()[r0:r1, c0:c1]
    if not keep.any():
        return np.empty(0, dtype=np.int64)
    rr, cc = np.nonzero(keep)
    d = depth[rr, cc]
    order = np.argsort(d, kind="stable")
    cluster = np.empty(d.size, dtype=np.int64)
    cluster[order] = np.concatenate([[0], np.cumsum(np.diff(d[order]) > s.depth_gap_m)])
    # the central part of the box votes for the cluster it sees most of
    mx, my = (1.0 - s.box_core) / 2.0 * (c1 - c0), (1.0 - s.box_core) / 2.0 * (r1 - r0)
    core = (cc >= mx) & (cc < (c1 - c0) - mx) & (rr >= my) & (rr < (r1 - r0) - my)
    votes = np.bincount(cluster[core] if core.any() else cluster, minlength=int(cluster.max()) + 1)
    chosen = cluster == int(np.argmax(votes))
    return (rr[chosen] + r0) * w + (cc[chosen] + c0)


def detection_points(view: View, det: Detection2D, settings: LiftSettings | None = None) -> np.ndarray:
    """World points ``(N, 3)`` (metres) of ``det``'s object in ``view``."""
    s = settings or LiftSettings()
    if det.mask is not None:
        idx = np.flatnonzero((det.mask & (view.depth > 0)).reshape(-1))
    else:
        idx = _box_pixels(view, np.asarray(det.box_xyxy, dtype=np.float64), s)
    idx = _subsample(idx, s.max_points_per_view)
    w = view.depth.shape[1]
    v, u = np.divmod(idx, w)
    return view.camera.backproject(u, v, view.depth.reshape(-1)[idx])


# --------------------------------------------------------------------------- box fitting


def _pca_yaw(xy: np.ndarray) -> tuple[float, float]:
    """Yaw of the principal xy axis and the eigenvalue ratio (minor / major, 1 = isotropic)."""
    cov = np.cov((xy - xy.mean(axis=0)).T)
    evals, evecs = np.linalg.eigh(cov)
    major = evecs[:, 1]
    ratio = float(evals[0] / evals[1]) if evals[1] > 1e-12 else 1.0
    return math.atan2(major[1], major[0]), ratio


def _hull(xy: np.ndarray) -> np.ndarray:
    """``(H, 2)`` convex-hull vertices of ``xy``, counter-clockwise (all points if degenerate)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        return xy


def _min_area_yaw(hull: np.ndarray) -> float:
    """Yaw of the longer side of the minimum-area rectangle around a convex ``hull`` (rotating calipers)."""
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2.0)  # a rectangle repeats every 90°
    c, s = np.cos(angles), np.sin(angles)
    # hull in each candidate frame: (A, H) coordinates along the edge and across it
    u = hull[None, :, 0] * c[:, None] + hull[None, :, 1] * s[:, None]
    v = -hull[None, :, 0] * s[:, None] + hull[None, :, 1] * c[:, None]
    du, dv = np.ptp(u, axis=1), np.ptp(v, axis=1)
    k = int(np.argmin(du * dv))
    return float(angles[k] if du[k] >= dv[k] else angles[k] + np.pi / 2.0)


def _roundness(hull: np.ndarray, yaw: float) -> float:
    """Hull area over the area of the ``yaw``-aligned bounding rectangle (square 1, disc π/4)."""
    x, y = hull[:, 0], hull[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    c, s = math.cos(yaw), math.sin(yaw)
    local = hull @ np.array([[c, -s], [s, c]])
    rect = float(np.prod(local.max(axis=0) - local.min(axis=0)))
    return area / rect if rect > 0 else 1.0


def fit_oriented_box(
    points: np.ndarray, *, trim: float = 0.002, isotropic_ratio: float = 0.8, round_fill: float = 0.9
) -> OrientedBox3D:
    """Oriented box around world points ``(N, 3)``; ``trim`` quantile cut at each end of every axis.

    Near-isotropic footprints take their yaw from the minimum-area rectangle;
    round ones (hull fills less than ``round_fill`` of that rectangle: a disc
    fills π/4) get yaw 0.  The returned yaw is in ``(-π/2, π/2]`` and
    ``size[0] >= size[1]`` (up to round footprints, whose axes stay x, y).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] < 3:
        raise ValueError(f"need at least 3 points to fit a box, got {p.shape[0]}")
    xy = p[:, :2]
    yaw, ratio = _pca_yaw(xy)
    if ratio > isotropic_ratio:
        hull = _hull(xy)
        yaw = _min_area_yaw(hull)
        if _roundness(hull, yaw) < round_fill:
            yaw = 0.0  # a round footprint has no yaw of its own: report it axis-aligned
    c, s = math.cos(yaw), math.sin(yaw)
    local = xy @ np.array([[c, -s], [s, c]])  # world xy → box frame
    lo = np.quantile(local, trim, axis=0) if trim > 0 else local.min(axis=0)
    hi = np.quantile(local, 1.0 - trim, axis=0) if trim > 0 else local.max(axis=0)
    z0 = float(np.quantile(p[:, 2], trim)) if trim > 0 else float(p[:, 2].min())
    z1 = float(np.quantile(p[:, 2], 1.0 - trim)) if trim > 0 else float(p[:, 2].max())
    mid = (lo + hi) / 2.0
    center_xy = mid @ np.array([[c, s], [-s, c]])
    size = np.array([hi[0] - lo[0], hi[1] - lo[1], z1 - z0])
    if size[1] > size[0] and yaw != 0.0:  # canonical: box x is the longer side
        size[:2] = size[1::-1]
        yaw += math.pi / 2.0
    yaw = (yaw + math.pi / 2.0) % math.pi - math.pi / 2.0
    if yaw <= -math.pi / 2.0 + 1e-12:
        yaw += math.pi
    return OrientedBox3D(np.array([center_xy[0], center_xy[1], (z0 + z1) / 2.0]), size, float(yaw))


# --------------------------------------------------------------------------- fusion


def _agreeing(evidence: Sequence[ViewEvidence], centre: np.ndarray, radius: float) -> list[ViewEvidence]:
    """Per view, the best-scoring evidence within ``radius`` of ``centre``."""
    best: dict[int, ViewEvidence] = {}
    for e in evidence:
        if np.linalg.norm(e.centroid - centre) <= radius:
            cur = best.get(e.detection.view_index)
            if cur is None or e.detection.score > cur.detection.score:
                best[e.detection.view_index] = e
    return list(best.values())


def _radius(e: ViewEvidence, s: LiftSettings) -> float:
    extent = np.ptp(e.points, axis=0) if e.points.shape[0] else np.zeros(3)
    return max(s.view_radius_m, 0.6 * float(np.max(extent)))


def _carve(pts: np.ndarray, best: Sequence[ViewEvidence], views: dict[int, View], s: LiftSettings) -> np.ndarray:
    """Keep the points that project inside the agreeing views' boxes (box-only detections' visual hull)."""
    inside = np.zeros(pts.shape[0], dtype=np.int64)
    counted = 0
    for e in best:
        view = views.get(e.detection.view_index)
        if view is None:
            continue
        uv, z = view.camera.project(pts)
        x0, y0, x1, y1 = np.asarray(e.detection.box_xyxy, dtype=np.float64)
        m = s.carve_margin_px
        # box edges are pixel edges; projected pixel centres sit half a pixel inside them
        ok = (z > 0) & (uv[:, 0] >= x0 - 0.5 - m) & (uv[:, 0] <= x1 - 0.5 + m)
        ok &= (uv[:, 1] >= y0 - 0.5 - m) & (uv[:, 1] <= y1 - 0.5 + m)
        inside += ok
        counted += 1
    need = max(1, math.ceil(s.carve_share * counted))
    kept = pts[inside >= need]
    return kept if kept.shape[0] >= s.min_points else pts


def _snap_to_support(box: OrientedBox3D, support_z: float, snap_m: float) -> OrientedBox3D:
    bottom = box.center[2] - box.size[2] / 2.0
    top = box.center[2] + box.size[2] / 2.0
    if support_z - 0.01 <= bottom <= support_z + snap_m and top > support_z:
        centre = box.center.copy()
        centre[2] = (support_z + top) / 2.0
        size = box.size.copy()
        size[2] = top - support_z
        return OrientedBox3D(centre, size, box.yaw)
    return box


def fuse_views(
    evidence: Sequence[ViewEvidence],
    settings: LiftSettings | None = None,
    query_index: int = 0,
    *,
    views: dict[int, View] | None = None,
    support_z: float | None = None,
) -> Lifted3D | None:
    """Robustly fuse one query's per-view evidence into a :class:`Lifted3D` (None without evidence).

    ``views`` (by index) enables carving of box-only evidence; ``support_z``
    (support top, metres) enables the snap of :attr:`LiftSettings.support_snap_m`.
    """
    s = settings or LiftSettings()
    evidence = [e for e in evidence if e.points.shape[0] >= s.min_points]
    if not evidence:
        return None
    best: list[ViewEvidence] = []
    best_score = -1.0
    for hyp in evidence:
        inl = _agreeing(evidence, hyp.centroid, _radius(hyp, s))
        score = sum(e.detection.score for e in inl)
        if score > best_score + 1e-12:
            best, best_score = inl, score
    # one refinement: re-centre on the inliers' median centroid
    centre = np.median(np.stack([e.centroid for e in best]), axis=0)
    radius = max(_radius(e, s) for e in best)
    refined = _agreeing(evidence, centre, radius)
    if len(refined) >= len(best):
        best = refined
    pts = np.concatenate([e.points for e in best])
    if views is not None and len(best) >= 2 and any(e.detection.mask is None for e in best):
        pts = _carve(pts, best, views, s)
    med = np.median(pts[:, :2], axis=0)
    r = np.linalg.norm(pts[:, :2] - med, axis=1)
    mad = float(np.median(np.abs(r - np.median(r))))
    pts = pts[r <= np.median(r) + s.outlier_mad * 1.4826 * max(mad, 1e-4)]
    box = fit_oriented_box(pts, trim=s.trim)
    if support_z is not None:
        box = _snap_to_support(box, support_z, s.support_snap_m)
    views_with_evidence = {e.detection.view_index for e in evidence}
    inlier_views = tuple(sorted(e.detection.view_index for e in best))
    n_in = len(inlier_views)
    mean_score = float(np.mean([e.detection.score for e in best]))
    confidence = mean_score * min(1.0, n_in / s.full_support_views) * n_in / len(views_with_evidence)
    outliers = tuple(sorted(views_with_evidence - set(inlier_views)))
    return Lifted3D(query_index, box, float(confidence), pts, inlier_views, outliers)


def lift_detections(
    views: Sequence[View], detections: Sequence[Detection2D], settings: LiftSettings | None = None
) -> dict[int, Lifted3D]:
    """Lift every query's detections across ``views``; ``{query_index: Lifted3D}`` (queries with evidence)."""
    s = settings or LiftSettings()
    by_index = {v.index: v for v in views}
    per_query: dict[int, list[ViewEvidence]] = {}
    for det in detections:
        view = by_index.get(det.view_index)
        if view is None:
            continue
        pts = detection_points(view, det, s)
        if pts.shape[0] == 0:
            continue
        per_query.setdefault(det.query_index, []).append(ViewEvidence(det, pts, np.median(pts, axis=0)))
    support_z = next((v.support_z for v in views if v.support_z is not None), None)
    out = {}
    for qi, ev in per_query.items():
        lifted = fuse_views(ev, s, qi, views=by_index, support_z=support_z)
        if lifted is not None:
            out[qi] = lifted
    return out


# --------------------------------------------------------------------------- association


def box_iou_3d(a: OrientedBox3D, b: OrientedBox3D) -> float:
    """IoU of two z-rotated boxes: footprint intersection area × z overlap over the union volume."""
    from shapely import Polygon

    pa, pb = Polygon(a.footprint()), Polygon(b.footprint())
    inter_xy = pa.intersection(pb).area
    za = (a.center[2] - a.size[2] / 2.0, a.center[2] + a.size[2] / 2.0)
    zb = (b.center[2] - b.size[2] / 2.0, b.center[2] + b.size[2] / 2.0)
    inter = inter_xy * max(0.0, min(za[1], zb[1]) - max(za[0], zb[0]))
    union = a.volume + b.volume - inter
    return float(inter / union) if union > 0 else 0.0


def object_box(obj: SceneObject, base_dir: Path | None = None) -> OrientedBox3D:
    """The scene object's own oriented box (from its world mesh: exact footprint rectangle and z range)."""
    from favor.geometry.primitives import world_mesh

    return fit_oriented_box(np.asarray(world_mesh(obj, base_dir).vertices), trim=0.0)


def associate(
    lifted: Lifted3D,
    scene: Scene,
    *,
    base_dir: Path | None = None,
    boxes: dict[str, OrientedBox3D] | None = None,
) -> list[Association]:
    """Every scene object ranked against ``lifted``: highest IoU first, then nearest centre.

    ``boxes`` (by object id) saves recomputing :func:`object_box` across calls.
    """
    out = []
    for obj in scene.objects:
        ob = boxes[obj.id] if boxes is not None and obj.id in boxes else object_box(obj, base_dir)
        out.append(
            Association(obj.id, box_iou_3d(lifted.box, ob), float(np.linalg.norm(lifted.box.center - ob.center)))
        )
    out.sort(key=lambda a: (-round(a.iou, 6), a.center_distance_m))
    return out
