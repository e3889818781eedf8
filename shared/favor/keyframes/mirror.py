"""Left-hand keyframes by mirroring: reflect the problem about the body's sagittal plane, solve
right-handed, reflect the body back (SMPL-X joint mirroring, :func:`favor.body.mirror_params`).

The plane is vertical, through the standing spot, with the body's right as its normal, so the
standing spot and the facing yaw are their own mirror images.  Objects reflect as sets: a pose
``T`` becomes ``M T S`` (``M`` the world reflection, ``S`` a reflection of the object's local y),
which is a proper rigid pose and exact for boxes, cylinders and spheres (symmetric about their
local x-z plane); a mesh or asset that is not symmetric is approximated by its own pose there.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

from favor.body import BodyModel, BodyParams, mirror_params
from favor.geometry.transforms import T_from_pose, pose_from_T
from favor.keyframes.standing import StandingSpot
from favor.schemas.scene import Scene

if TYPE_CHECKING:
    import trimesh

_LOCAL_FLIP = np.diag([1.0, -1.0, 1.0, 1.0])


class SagittalMirror:
    """The reflection across the vertical plane through ``spot`` with normal ``spot.right``."""

    def __init__(self, spot: StandingSpot) -> None:
        self.normal = spot.right
        self.point = np.array([spot.x, spot.y, 0.0])
        n = self.normal
        M = np.eye(4)
        M[:3, :3] = np.eye(3) - 2.0 * np.outer(n, n)
        M[:3, 3] = 2.0 * (n @ self.point) * n
        self.M = M

    def point_(self, p: np.ndarray) -> np.ndarray:
        """Reflect ``(..., 3)`` world points."""
        return np.asarray(p, dtype=np.float64) @ self.M[:3, :3].T + self.M[:3, 3]

    def pose(self, T: np.ndarray) -> np.ndarray:
        """Reflect a ``(4, 4)`` rigid object pose (proper rotation kept, see the module docstring)."""
        return self.M @ np.asarray(T, dtype=np.float64) @ _LOCAL_FLIP

    def spot(self, spot: StandingSpot) -> StandingSpot:
        """Reflect a standing spot (its floor position and facing)."""
        x, y, _ = self.point_(np.array([spot.x, spot.y, 0.0]))
        fx, fy, _ = self.M[:3, :3] @ spot.forward
        return StandingSpot(float(x), float(y), math.atan2(float(fy), float(fx)), spot.chosen)

    def mesh(self, mesh: trimesh.Trimesh) -> trimesh.Trimesh:
        """The exact reflection of a world-frame mesh (faces re-wound so normals stay outward)."""
        import trimesh as tm

        faces = np.asarray(mesh.faces)[:, ::-1]
        return tm.Trimesh(self.point_(np.asarray(mesh.vertices)), faces, process=False)

    def scene(self, scene: Scene) -> Scene:
        """The scene with every object reflected (``human`` is on the plane and unchanged)."""
        objects = []
        for obj in scene.objects:
            pos, quat = pose_from_T(self.pose(T_from_pose(obj.position, obj.rotation)))
            objects.append(obj.model_copy(update={"position": pos.tolist(), "rotation": quat.tolist()}))
        return scene.model_copy(update={"objects": objects})

    def params(self, params: BodyParams, model: BodyModel) -> BodyParams:
        """Reflect world-frame body parameters: left and right swap and the posed body reflects."""
        n = torch.as_tensor(self.normal, dtype=params.dtype)
        out = mirror_params(params, normal=n, model=model)
        out.transl = out.transl + torch.as_tensor(self.M[:3, 3], dtype=params.dtype)
        return out
