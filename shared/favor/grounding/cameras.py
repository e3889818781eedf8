"""Virtual pinhole cameras around the support surface, and their projection maths.

Conventions
-----------
- ``K`` is the OpenCV intrinsic matrix: pixel ``(u, v)`` = column, row, with the
  *centre* of pixel ``(i, j)`` at ``u = i, v = j`` (so the image centre of a
  512-pixel image is 255.5).  pyrender's ``IntrinsicsCamera`` puts pixel centres
  at ``i + 0.5``; :func:`pyrender_intrinsics` converts.
- ``T_world_camera`` maps camera-frame points into the world, camera frame in the
  OpenCV convention: x right, y down, z forward (optical axis).  OpenGL's
  camera (x right, y up, looking down −z) is ``T_world_camera @ CV_TO_GL``.
- Depth is the z coordinate in the camera frame (metres), not the ray length.

Placement (:func:`ring_cameras`): the cameras sit on a ring around the region of
interest — the support surface the movable objects rest on plus those objects —
all looking at the centre of the support's top.  View 0 stands on the avatar's
side of the table (behind the avatar's start position when the scene has a
``human``, otherwise on −y), the others follow counter-clockwise at equal
azimuth steps; every camera looks down at ``elevation_deg``.  The distance is
chosen so that the bounding sphere of the region fits the vertical field of view
with ``margin``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from favor.grounding.render import RenderSettings
    from favor.schemas.scene import Scene

CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiply an OpenCV camera pose by this to get the OpenGL (pyrender) camera pose."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: intrinsics, pose and image size.

    ``K``: ``(3, 3)`` float64, OpenCV convention (pixel centres at integers), pixels.
    ``T_world_camera``: ``(4, 4)`` float64, OpenCV camera frame → world, metres.
    """

    K: np.ndarray
    T_world_camera: np.ndarray
    width: int
    height: int
    znear: float = 0.05
    zfar: float = 20.0

    @property
    def T_camera_world(self) -> np.ndarray:
        """``(4, 4)`` world → camera (OpenCV frame)."""
        R = self.T_world_camera[:3, :3]
        t = self.T_world_camera[:3, 3]
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ t
        return T

    @property
    def position(self) -> np.ndarray:
        """``(3,)`` camera centre in the world, metres."""
        return self.T_world_camera[:3, 3].copy()

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``(N, 3)`` → pixel coordinates ``(N, 2)`` (u, v) and depths ``(N,)`` metres."""
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        T = self.T_camera_world
        pc = p @ T[:3, :3].T + T[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc[:, :2] / z[:, None]) * np.array([self.K[0, 0], self.K[1, 1]]) + self.K[:2, 2]
        return uv, z

    def backproject(self, u: np.ndarray, v: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixel coordinates and camera-z depths (metres), each ``(N,)`` → world points ``(N, 3)``."""
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        d = np.asarray(depth, dtype=np.float64)
        x = (u - self.K[0, 2]) / self.K[0, 0] * d
        y = (v - self.K[1, 2]) / self.K[1, 1] * d
        pc = np.stack([x, y, d], axis=-1)
        return pc @ self.T_world_camera[:3, :3].T + self.T_world_camera[:3, 3]

    def as_dict(self) -> dict[str, object]:
        """JSON-friendly description (written beside rendered PNGs)."""
        return {
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "T_world_camera": self.T_world_camera.tolist(),
            "convention": "opencv: x right, y down, z forward; pixel centres at integer coordinates",
            "znear": self.znear,
            "zfar": self.zfar,
        }


def intrinsics_from_fov(width: int, height: int, fov_y_deg: float) -> np.ndarray:
    """``(3, 3)`` K with square pixels, vertical field of view ``fov_y_deg`` and the principal point centred."""
    fy = (height / 2.0) / math.tan(math.radians(fov_y_deg) / 2.0)
    return np.array([[fy, 0.0, (width - 1) / 2.0], [0.0, fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def pyrender_intrinsics(K: np.ndarray) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` for ``pyrender.IntrinsicsCamera`` (its pixel centres sit at ``i + 0.5``)."""
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """``(4, 4)`` OpenCV camera pose at ``eye`` whose optical axis passes through ``target``.

    Image "up" is as close to world ``up`` (default +z) as the view direction allows.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight along up: pick any horizontal x
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # OpenCV y points down in the image
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def ring_cameras(
    target: np.ndarray,
    radius: float,
    *,
    num_views: int,
    resolution: int,
    fov_y_deg: float,
    elevation_deg: float,
    start_azimuth: float,
    margin: float = 1.15,
    znear: float = 0.05,
) -> list[Camera]:
    """``num_views`` cameras on a ring, all looking at ``target`` ``(3,)`` (world, metres).

    ``radius`` is the region's bounding-sphere radius (metres); the camera distance
    is ``margin * radius / sin(fov/2)`` so that sphere fits the vertical field of
    view.  ``start_azimuth`` (radians about +z, 0 = camera on +x of the target) is
    view 0's direction; later views step counter-clockwise by ``2π / num_views``.
    """
    if num_views < 1:
        raise ValueError(f"num_views must be at least 1, got {num_views}")
    half_fov = math.radians(fov_y_deg) / 2.0
    distance = max(margin * radius / math.sin(half_fov), 4.0 * znear)
    elev = math.radians(elevation_deg)
    K = intrinsics_from_fov(resolution, resolution, fov_y_deg)
    cams = []
    for i in range(num_views):
        az = start_azimuth + 2.0 * math.pi * i / num_views
        offset = np.array([math.cos(elev) * math.cos(az), math.cos(elev) * math.sin(az), math.sin(elev)])
        eye = np.asarray(target, dtype=np.float64) + distance * offset
        zfar = distance + 4.0 * radius + 1.0
        cams.append(
            Camera(
                K=K.copy(),
                T_world_camera=look_at(eye, target),
                width=resolution,
                height=resolution,
                znear=znear,
                zfar=zfar,
            )
        )
    return cams


# --------------------------------------------------------------------------- the ring for a scene


def _world_aabbs(scene: Scene, base_dir: Path | None) -> dict[str, np.ndarray]:
    from favor.geometry.primitives import world_aabb

    return {o.id: world_aabb(o, base_dir) for o in scene.objects}


@dataclass(frozen=True)
class RegionOfInterest:
    """What the cameras frame: ``target`` ``(3,)`` (support-top centre, metres) and ``corners`` ``(N, 3)``."""

    target: np.ndarray
    corners: np.ndarray
    support_id: str | None


def region_of_interest(scene: Scene, base_dir: Path | None = None) -> RegionOfInterest:
    """The support surface and the objects on it.

    The support is the static object under most of the movable objects (its
    top at or below their bottoms, footprints overlapping; ties go to the larger
    footprint); the region is its top face plus every movable object's bounds.
    """
    boxes = _world_aabbs(scene, base_dir)
    movable = [o.id for o in scene.objects if not o.static]
    static = [o.id for o in scene.objects if o.static]

    def overlap_xy(a: np.ndarray, b: np.ndarray) -> float:
        w = min(a[1, 0], b[1, 0]) - max(a[0, 0], b[0, 0])
        h = min(a[1, 1], b[1, 1]) - max(a[0, 1], b[0, 1])
        return max(w, 0.0) * max(h, 0.0)

    def support_score(sid: str) -> tuple[int, float]:
        s = boxes[sid]
        under = sum(1 for m in movable if overlap_xy(s, boxes[m]) > 0 and s[1, 2] <= boxes[m][0, 2] + 0.02)
        area = (s[1, 0] - s[0, 0]) * (s[1, 1] - s[0, 1])
        return under, area

    support_id = max(static, key=support_score) if static else None
    support = boxes[support_id or scene.objects[0].id]
    top = support[1, 2]
    corners = [np.array([x, y, top]) for x in support[:, 0] for y in support[:, 1]]
    for m in movable:
        b = boxes[m]
        corners += [np.array([x, y, z]) for x in b[:, 0] for y in b[:, 1] for z in b[:, 2]]
    pts = np.asarray(corners)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    target = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, top])
    return RegionOfInterest(target, pts, support_id)


def scene_cameras(
    scene: Scene,
    settings: RenderSettings,
    base_dir: Path | None = None,
    *,
    roi: RegionOfInterest | None = None,
) -> list[Camera]:
    """The ring of cameras for ``scene`` with ``settings``' count, size, field of view and elevation."""
    s = settings
    roi = roi or region_of_interest(scene, base_dir)
    target, corners = roi.target, roi.corners
    radius = float(np.max(np.linalg.norm(corners - target, axis=1)))
    if scene.human is not None:
        hx, hy = scene.human.position
        start = float(np.arctan2(hy - target[1], hx - target[0]))
    else:
        start = -np.pi / 2
    return ring_cameras(
        target,
        max(radius, 0.05),
        num_views=s.num_views,
        resolution=s.resolution,
        fov_y_deg=s.fov_deg,
        elevation_deg=s.elevation_deg,
        start_azimuth=start,
        margin=s.margin,
    )
