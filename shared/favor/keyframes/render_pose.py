"""Look at keyframes: PNG views of each keyframe of a motion with the scene (``favor render-pose``).

For every frame of a keyframe motion (:mod:`favor.keyframes.motion`: start, grasp and place per
step) two views are written: ``overview`` — beside the avatar on its grasping side, a little in
front, framing the avatar and the table — and ``hand`` — a close-up of the grasping hand and the
object, from the side the hand comes from.  Moving objects are drawn at their pose of that frame.

Rendering is :class:`favor.grounding.render.SceneRenderer`'s (EGL by default,
``FAVOR_RENDER_PLATFORM``); the avatar is one more mesh in the scene it draws.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from favor.body import BodyParams, get_body_model
from favor.body.poses import facing_yaw
from favor.errors import FavorError
from favor.grounding.cameras import Camera, intrinsics_from_fov, look_at
from favor.grounding.render import RenderSettings, SceneRenderer, scene_meshes
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene, SceneObject

if TYPE_CHECKING:
    import trimesh

AVATAR_ID = "avatar"
AVATAR_RGB = (0.45, 0.62, 0.85)
FOV_DEG = 40.0
OVERVIEW_AZIMUTH_DEG = 70.0
"""Overview camera: this far from the avatar's facing towards its grasping side, degrees."""
OVERVIEW_ELEVATION_DEG = 22.0
HAND_DISTANCE_M = 0.5
HAND_AZIMUTH_DEG = 35.0
"""Hand close-up: in front of the avatar, this far towards its grasping side, looking back and down."""
HAND_ELEVATION_DEG = 50.0
FRAME_LABELS = ("start", "grasp", "place")


def frame_label(motion: Motion, frame: int) -> str:
    """``start`` / ``grasp`` / ``place`` from the motion's events (``frame`` otherwise)."""
    for e in motion.events:
        if e.frame == frame:
            return "grasp" if e.type == "grasp" else "place"
    if any(e.frame == frame + 1 and e.type == "grasp" for e in motion.events):
        return "start"
    return "frame"


def _scene_at(
    scene: Scene, motion: Motion, frame: int, vertices: np.ndarray, faces: np.ndarray, base_dir: Path | None
) -> tuple[Scene, dict[str, trimesh.Trimesh]]:
    """The scene with moving objects at their frame pose plus the avatar; and its meshes by id."""
    import trimesh as tm

    objects = []
    for obj in scene.objects:
        track = motion.objects.get(obj.id)
        if track is not None:
            obj = obj.model_copy(update={"position": track.position[frame], "rotation": track.rotation[frame]})
        objects.append(obj)
    avatar = SceneObject(
        id=AVATAR_ID, category="person", color=[*AVATAR_RGB, 1.0], shape={"type": "sphere", "radius": 0.1},
        position=[0.0, 0.0, 0.0],
    )  # fmt: skip
    posed = scene.model_copy(update={"objects": [*objects, avatar]})
    meshes = scene_meshes(posed.model_copy(update={"objects": objects}), base_dir)
    meshes[AVATAR_ID] = tm.Trimesh(vertices, faces, process=False)
    return posed, meshes


def _fit(points: np.ndarray, target: np.ndarray, direction: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> Camera:
    """The camera on ``target + d * direction`` nearest the target that sees every point (5 % margin)."""
    width, height = size
    near, far = 0.2, 30.0
    for _ in range(40):
        d = 0.5 * (near + far)
        cam = Camera(K, look_at(target + d * direction, target), width, height)
        uv, z = cam.project(points)
        inside = bool((z > 0.1).all()) and bool(
            ((uv[:, 0] >= 0.05 * width) & (uv[:, 0] <= 0.95 * width) & (uv[:, 1] >= 0.05 * height)
             & (uv[:, 1] <= 0.95 * height)).all()
        )  # fmt: skip
        near, far = (near, d) if inside else (d, far)
    return Camera(K, look_at(target + far * direction, target), width, height, 0.05, 30.0)


def _direction(azimuth: float, elevation: float) -> np.ndarray:
    return np.array([
        math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)
    ])  # fmt: skip


def keyframe_cameras(
    vertices: np.ndarray,
    hand_vertices: np.ndarray,
    object_points: np.ndarray,
    yaw: float,
    side: str,
    table_points: np.ndarray,
    size: tuple[int, int],
) -> dict[str, Camera]:
    """The ``overview`` and ``hand`` cameras of one keyframe (all points world frame, metres).

    ``vertices (V, 3)``: the avatar; ``hand_vertices``: its grasping hand; ``object_points``: the
    grasped object (bounds corners suffice); ``table_points``: the static objects' bounds.
    """
    K = intrinsics_from_fov(size[0], size[1], FOV_DEG)
    sign = -1.0 if side == "right" else 1.0  # the avatar's right is -90 degrees from its facing
    points = np.concatenate([vertices[:: max(1, len(vertices) // 3000)], table_points])
    target = 0.5 * (points.min(axis=0) + points.max(axis=0))
    az = yaw + sign * math.radians(OVERVIEW_AZIMUTH_DEG)
    overview = _fit(points, target, _direction(az, math.radians(OVERVIEW_ELEVATION_DEG)), K, size)
    near = np.concatenate([hand_vertices, object_points])
    centre = 0.5 * (near.min(axis=0) + near.max(axis=0))
    az_hand = yaw + sign * math.radians(HAND_AZIMUTH_DEG)
    hand = _fit(near, centre, _direction(az_hand, math.radians(HAND_ELEVATION_DEG)), K, size)
    return {"overview": overview, "hand": hand}


def render_pose(
    motion: Motion,
    scene: Scene,
    out_dir: str | Path,
    *,
    size: int = 480,
    frames: list[int] | None = None,
    base_dir: Path | None = None,
) -> list[Path]:
    """Write ``<out_dir>/f<frame>_<label>_<view>.png`` for every keyframe (or ``frames``); the paths.

    Args:
        motion: a keyframe ``favor.motion/v1`` document (its body model must be available here).
        scene: the scene in its start state.
        out_dir: folder, created if missing.
        size: image height in pixels (width 4:3).
        frames: which motion frames; all of them by default.
        base_dir: folder that mesh URIs of the scene are relative to.

    Raises:
        FavorError: ``invalid-request`` (a frame out of range, a moving object missing from the
            scene), ``render-unavailable`` (no GL context), ``body-model-unavailable``.
    """
    missing = sorted(set(motion.objects) - {o.id for o in scene.objects})
    if missing:
        raise FavorError("invalid-request", f"the motion moves {', '.join(missing)}, which the scene lacks")
    chosen = list(range(motion.num_frames)) if frames is None else list(frames)
    bad = [f for f in chosen if not 0 <= f < motion.num_frames]
    if bad:
        raise FavorError("invalid-request", f"frames {bad} are outside 0..{motion.num_frames - 1}")
    model = get_body_model(motion.body.model, betas=motion.body.betas)
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    with torch.no_grad():
        out = model(params.index(chosen))
    verts = out.vertices.double().numpy()
    hands = {"right": model.regions.right_hand.vertices, "left": model.regions.left_hand.vertices}
    yaws = facing_yaw(out.joints).double().numpy()
    faces = np.asarray(model.faces)
    out_path = Path(out_dir)
    out_path.mkdir(parents=True, exist_ok=True)
    size_wh = (2 * round(size * 4 / 6), size)
    static = [m for o, m in scene_meshes(scene, base_dir).items() if scene.object(o).static]
    table_points = np.concatenate([np.asarray(m.bounds) for m in static]) if static else np.zeros((0, 3))
    paths: list[Path] = []
    with SceneRenderer(size_wh[0], size_wh[1], RenderSettings().platform) as renderer:
        for k, frame in enumerate(chosen):
            side = _hand_of(motion, frame)
            posed, meshes = _scene_at(scene, motion, frame, verts[k], faces, base_dir)
            held = _object_of(motion, frame)
            obj_points = np.asarray(meshes[held].bounds) if held in meshes else verts[k, hands[side]][:1]
            cams = keyframe_cameras(
                verts[k], verts[k, hands[side]], obj_points, float(yaws[k]), side, table_points, size_wh
            )
            views = renderer.render(posed, list(cams.values()), meshes)
            from PIL import Image

            for name, view in zip(cams, views, strict=True):
                if view.color is None:  # the renderer draws colour unless told not to
                    raise FavorError("render-unavailable", "the renderer returned no colour image", 503)
                p = out_path / f"f{frame:03d}_{frame_label(motion, frame)}_{name}.png"
                Image.fromarray(view.color).save(p, optimize=True)
                paths.append(p)
    return paths


def _hand_of(motion: Motion, frame: int) -> str:
    """The hand of the step that ``frame`` belongs to (the next grasp event's, else the last one's)."""
    grasps = sorted((e for e in motion.events if e.type == "grasp"), key=lambda e: e.frame)
    for e in grasps:
        if e.frame >= frame - 1:
            return e.hand or "right"
    return (grasps[-1].hand or "right") if grasps else "right"


def _object_of(motion: Motion, frame: int) -> str | None:
    """The id of the object of the step that ``frame`` belongs to."""
    grasps = sorted((e for e in motion.events if e.type == "grasp"), key=lambda e: e.frame)
    for e in grasps:
        if e.frame >= frame - 1:
            return e.object
    return grasps[-1].object if grasps else None


def render_pose_command(motion_path: str | Path, scene_path: str | Path, out_dir: str | Path) -> list[Path]:
    """``favor render-pose OUT.json --scene SCENE.json --out DIR``: read both files, render; the paths.

    Raises :class:`FavorError` (``invalid-scene``, ``invalid-motion``, ``render-unavailable``) for the CLI.
    """
    import json

    from pydantic import ValidationError

    from favor.schemas.validate import load_scene

    scene_file = Path(scene_path)
    scene = load_scene(scene_file)
    try:
        motion = Motion.model_validate(json.loads(Path(motion_path).read_text()))
    except (OSError, ValueError, ValidationError) as e:
        raise FavorError("invalid-motion", f"{motion_path}: not a readable favor.motion/v1 document: {e}") from e
    return render_pose(motion, scene, out_dir, base_dir=scene_file.resolve().parent)
