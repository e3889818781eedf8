"""Watch a motion: an MP4 or GIF of the avatar and the scene, plus a contact sheet (``favor render-motion``).

One fixed camera stands beside the avatar on the side of its grasping hand, a little in front of
it, looking down at the table, so the reach, the grasp, the carry and the place are all in view.
Per rendered frame the body model's vertices (skinned in batches of :data:`SKIN_CHUNK` frames)
replace the avatar mesh and every moving object's node takes its pose of that frame; the static
scene, the floor and the lights are uploaded once.

The GL context is :class:`favor.grounding.render.SceneRenderer`'s (EGL by default,
``FAVOR_RENDER_PLATFORM``): it is created in the calling thread, used only there and closed at
the end.  Frames are written as they are rendered (MP4) or quantized to one shared palette
(GIF), so memory stays small for long motions; ``every`` renders every N-th frame.

The contact sheet ``<stem>_sheet.png`` holds :data:`SHEET_FRAMES` frames in a grid: the first,
every grasp and release event frame, the last, and evenly spaced frames between; each tile is
labelled with its frame number, time and phase (from the events).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.body import BodyParams, get_body_model
from favor.body.poses import facing_yaw
from favor.errors import FavorError
from favor.geometry.primitives import world_mesh
from favor.geometry.transforms import T_from_pose
from favor.grounding.cameras import CV_TO_GL, Camera, intrinsics_from_fov, look_at, pyrender_intrinsics
from favor.grounding.render import DEFAULT_RGB, FLOOR_RGB, FLOOR_SIZE_M, RenderSettings, SceneRenderer
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

SKIN_CHUNK = 64
"""Frames skinned per body-model call."""
SHEET_FRAMES = 8
SHEET_COLUMNS = 4
BODY_RGB = (0.45, 0.62, 0.85)
FOV_DEG = 40.0
ELEVATION_DEG = 28.0
AZIMUTH_DEG = 75.0
"""Camera direction from the scene centre: this far from the avatar's facing towards its grasping side."""
SUFFIXES = (".mp4", ".gif")
MARKER_RADIUS_M = 0.018
MARKER_RGB = (0.95, 0.1, 0.05)
"""Capture markers (an ingested sequence's ``marker_positions``) are drawn as red spheres of this radius."""


@dataclass(frozen=True)
class FramePlan:
    """Which motion frames become video frames and which sheet tiles, and at what playback rate."""

    video: list[int]
    sheet: list[int]
    fps: float


def plan_frames(motion: Motion, *, every: int = 1, fps: float | None = None, sheet: int = SHEET_FRAMES) -> FramePlan:
    """Every ``every``-th frame (and the last) for the video; ``sheet`` frames incl. every event for the sheet.

    The playback rate defaults to ``motion.fps / every`` (real time).
    """
    if every < 1:
        raise FavorError("invalid-request", f"every must be >= 1, got {every}")
    n = motion.num_frames
    video = list(range(0, n, every))
    if video[-1] != n - 1:
        video.append(n - 1)
    required = sorted({0, n - 1, *(e.frame for e in motion.events)})
    chosen = set(required)
    # fill the remaining tiles with the frames farthest from any chosen one (evenly spread)
    while len(chosen) < min(sheet, n):
        picked = sorted(chosen)
        gaps = [(b - a, a, b) for a, b in itertools.pairwise(picked)]
        width, a, b = max(gaps)
        if width < 2:
            break
        chosen.add((a + b) // 2)
    rate = float(fps) if fps is not None else motion.fps / every
    if rate <= 0:
        raise FavorError("invalid-request", f"fps must be > 0, got {rate}")
    return FramePlan(video, sorted(chosen), rate)


def phase_label(motion: Motion, frame: int) -> str:
    """A short phase name for ``frame`` from the motion's grasp / release events."""
    for e in motion.events:
        if e.frame == frame:
            return f"{e.type} {e.object}"
    if frame == 0:
        return "start"
    if frame == motion.num_frames - 1:
        return "end"
    holding = None
    last_release = -1
    for e in sorted(motion.events, key=lambda e: e.frame):
        if e.frame > frame:
            if e.type == "release" and holding:
                return f"carry {holding}"
            return "reach" if last_release < 0 else "return / reach"
        holding = e.object if e.type == "grasp" else None
        last_release = e.frame if e.type == "release" else last_release
    return "return" if motion.events else "motion"


# --------------------------------------------------------------------------- geometry


def skinned_vertices(motion: Motion, frames: Sequence[int]) -> Iterator[tuple[int, np.ndarray]]:
    """``(frame, (V, 3) float32 world vertices)`` for ``frames``, skinned ``SKIN_CHUNK`` at a time."""
    model = get_body_model(motion.body.model, betas=motion.body.betas)
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    frames = list(frames)
    for start in range(0, len(frames), SKIN_CHUNK):
        idx = frames[start : start + SKIN_CHUNK]
        with torch.no_grad():
            verts = model(params.index(idx)).vertices.float().numpy()
        yield from zip(idx, verts, strict=True)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(V, 3)`` unit area-weighted vertex normals of one mesh."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = np.zeros_like(vertices)
    for k in range(3):
        for c in range(3):
            out[:, c] += np.bincount(faces[:, k], weights=fn[:, c], minlength=len(vertices))
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return (out / np.maximum(norm, 1e-12)).astype(np.float32)


def motion_camera(motion: Motion, scene: Scene, width: int, height: int, base_dir: Path | None = None) -> Camera:
    """The fixed camera: beside the avatar (grasping side), a little in front, framing avatar and table."""
    from favor.grounding.cameras import region_of_interest

    model = get_body_model(motion.body.model, betas=motion.body.betas)
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    probe = sorted({0, motion.num_frames - 1, *(e.frame for e in motion.events)})
    with torch.no_grad():
        out = model(params.index(probe))
    yaw = float(facing_yaw(out.joints[:1])[0])
    verts = out.vertices.float().numpy().reshape(-1, 3)
    roi = region_of_interest(scene, base_dir)
    points = np.concatenate([verts[:: max(1, len(verts) // 4000)], roi.corners])
    for tr in motion.objects.values():
        points = np.concatenate([points, np.asarray(tr.position)])
    pelvis = out.joints[0, 0].float().numpy()
    lo, hi = points.min(axis=0), points.max(axis=0)
    # half-way between the box centre and the avatar, at the height of the box centre: the avatar stays in frame
    target = 0.5 * (lo + hi) / 2 + 0.5 * np.array([pelvis[0], pelvis[1], (lo[2] + hi[2]) / 2])
    hands = [e.hand for e in motion.events]
    side = 1.0 if hands and hands[0] == "left" else -1.0  # the avatar's right is -90° from its facing
    az = yaw + side * math.radians(AZIMUTH_DEG)
    el = math.radians(ELEVATION_DEG)
    direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    K = intrinsics_from_fov(width, height, FOV_DEG)
    eye = _fit_distance(points, target, direction, K, width, height)
    return Camera(K, look_at(eye, target), width, height, 0.05, 30.0)


def _fit_distance(
    points: np.ndarray, target: np.ndarray, direction: np.ndarray, K: np.ndarray, width: int, height: int
) -> np.ndarray:
    """The eye on ``target + d * direction`` nearest the target that still sees every point (5 % margin)."""
    near, far = 0.3, 30.0
    for _ in range(40):
        d = 0.5 * (near + far)
        cam = Camera(K, look_at(target + d * direction, target), width, height)
        uv, z = cam.project(points)
        inside = (z > 0.1).all() and (
            (uv[:, 0] >= 0.05 * width).all() and (uv[:, 0] <= 0.95 * width).all()
            and (uv[:, 1] >= 0.05 * height).all() and (uv[:, 1] <= 0.95 * height).all()
        )  # fmt: skip
        near, far = (near, d) if inside else (d, far)
    return target + far * direction


# --------------------------------------------------------------------------- renderer


class MotionRenderer(SceneRenderer):
    """A :class:`SceneRenderer` that keeps one pyrender scene and moves its nodes frame by frame."""

    def setup(self, scene: Scene, motion: Motion, camera: Camera, faces: np.ndarray, base_dir: Path | None) -> None:
        """Upload the static scene, the moving objects (in their own frames), the floor, lights and camera."""
        self._check_thread()
        pr = self._pr
        import trimesh

        prs = pr.Scene(bg_color=[1.0, 1.0, 1.0, 1.0], ambient_light=[0.35, 0.35, 0.35])
        self._moving: dict[str, tuple[Any, list[np.ndarray]]] = {}
        for obj in scene.objects:
            rgb = obj.color[:3] if obj.color else DEFAULT_RGB
            mat = pr.MetallicRoughnessMaterial(baseColorFactor=[*rgb, 1.0], metallicFactor=0.0, roughnessFactor=0.7)
            if obj.id in motion.objects:
                local = obj.model_copy(update={"position": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]})
                node = prs.add(pr.Mesh.from_trimesh(world_mesh(local, base_dir), material=mat, smooth=False))
                tr = motion.objects[obj.id]
                self._moving[obj.id] = (
                    node, [T_from_pose(p, q) for p, q in zip(tr.position, tr.rotation, strict=True)]
                )  # fmt: skip
            else:
                prs.add(pr.Mesh.from_trimesh(world_mesh(obj, base_dir), material=mat, smooth=False))
        plane = trimesh.creation.box(extents=(FLOOR_SIZE_M, FLOOR_SIZE_M, 0.01))
        plane.apply_translation((0.0, 0.0, -0.005))
        floor = pr.MetallicRoughnessMaterial(baseColorFactor=[*FLOOR_RGB, 1.0], metallicFactor=0.0, roughnessFactor=0.9)
        prs.add(pr.Mesh.from_trimesh(plane, material=floor, smooth=False))
        pose_gl = camera.T_world_camera @ CV_TO_GL
        fx, fy, cx, cy = pyrender_intrinsics(camera.K)
        prs.add(pr.IntrinsicsCamera(fx, fy, cx, cy, znear=camera.znear, zfar=camera.zfar), pose=pose_gl)
        key = np.eye(4)
        c, s = math.cos(math.radians(-25.0)), math.sin(math.radians(-25.0))
        key[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        prs.add(pr.DirectionalLight(color=np.ones(3), intensity=2.0), pose=key)
        prs.add(pr.DirectionalLight(color=np.ones(3), intensity=1.5), pose=pose_gl)
        self._body_material = pr.MetallicRoughnessMaterial(
            baseColorFactor=[*BODY_RGB, 1.0], metallicFactor=0.0, roughnessFactor=0.6
        )
        self._faces = np.ascontiguousarray(faces, dtype=np.uint32)
        self._prs = prs
        self._body: Any = None
        self._markers: np.ndarray | None = None
        self._marker_node: Any = None

    def set_markers(self, markers: np.ndarray | None) -> None:
        """Draw ``(T, M, 3)`` capture markers (world, metres, NaN unseen) as small spheres, frame by frame."""
        self._markers = None if markers is None else np.asarray(markers, dtype=np.float64)

    def frame(self, index: int, vertices: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB of motion frame ``index`` with the avatar at ``vertices (V, 3)``."""
        self._check_thread()
        pr, prs = self._pr, self._prs
        for node, poses in self._moving.values():
            prs.set_pose(node, poses[index])
        if self._body is not None:
            prs.remove_node(self._body)  # pyrender frees the old buffers on the next render
        prim = pr.Primitive(
            positions=vertices, normals=vertex_normals(vertices, self._faces), indices=self._faces,
            material=self._body_material,
        )  # fmt: skip
        self._body = prs.add(pr.Mesh([prim]))
        if self._marker_node is not None:
            prs.remove_node(self._marker_node)
            self._marker_node = None
        if self._markers is not None and index < len(self._markers):
            seen = self._markers[index][np.isfinite(self._markers[index]).all(axis=1)]
            if len(seen):
                import trimesh

                at = np.tile(np.eye(4), (len(seen), 1, 1))
                at[:, :3, 3] = seen
                ball = trimesh.creation.icosphere(subdivisions=1, radius=MARKER_RADIUS_M)
                mat = pr.MetallicRoughnessMaterial(baseColorFactor=[*MARKER_RGB, 1.0], metallicFactor=0.0)
                self._marker_node = prs.add(pr.Mesh.from_trimesh(ball, material=mat, poses=at))
        color, _ = self._renderer.render(prs)
        return np.ascontiguousarray(color[..., :3])


def _label(image: np.ndarray, text: str) -> np.ndarray:
    import cv2

    out = image.copy()
    scale = max(0.4, image.shape[0] / 900)
    thick = max(1, round(scale * 2))
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    cv2.rectangle(out, (4, 4), (12 + w, 12 + h + base), (255, 255, 255), -1)
    cv2.putText(out, text, (8, 8 + h), cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), thick, cv2.LINE_AA)
    return out


def contact_sheet(tiles: Sequence[np.ndarray], columns: int = SHEET_COLUMNS) -> np.ndarray:
    """The tiles (all one size) in a grid, row by row, with a 4 px white gutter."""
    h, w = tiles[0].shape[:2]
    cols = min(columns, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    gap = 4
    sheet = np.full((rows * h + (rows + 1) * gap, cols * w + (cols + 1) * gap, 3), 255, dtype=np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, cols)
        y, x = gap + r * (h + gap), gap + c * (w + gap)
        sheet[y : y + h, x : x + w] = tile
    return sheet


class _Writer:
    """MP4 (OpenCV, mp4v) or GIF (Pillow, one palette from the first frame) by ``path``'s suffix."""

    def __init__(self, path: Path, fps: float, width: int, height: int) -> None:
        self.path, self.fps = path, fps
        self.kind = path.suffix.lower()
        self._gif: list[Any] = []
        self._palette: Any = None
        if self.kind == ".mp4":
            import cv2

            self._cv = cv2
            self._video = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), float(fps), (width, height))
            if not self._video.isOpened():
                raise FavorError("render-unavailable", f"OpenCV cannot write an mp4v video to {path}", 503)

    def add(self, rgb: np.ndarray) -> None:
        if self.kind == ".mp4":
            self._video.write(self._cv.cvtColor(rgb, self._cv.COLOR_RGB2BGR))
            return
        from PIL import Image

        img = Image.fromarray(rgb, "RGB")
        if self._palette is None:
            self._palette = img.quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        self._gif.append(img.quantize(palette=self._palette, dither=Image.Dither.NONE))

    def close(self) -> None:
        if self.kind == ".mp4":
            self._video.release()
            return
        if not self._gif:  # nothing rendered (an error upstream): write nothing
            return
        duration = max(20, round(1000.0 / self.fps / 10) * 10)  # GIF delays are centiseconds; browsers clamp < 20 ms
        first, *rest = self._gif
        first.save(self.path, save_all=True, append_images=rest, duration=duration, loop=0, optimize=False)


def render_motion(
    motion: Motion,
    scene: Scene,
    out: Path,
    *,
    fps: float | None = None,
    size: int = 480,
    every: int = 1,
    base_dir: Path | None = None,
    markers: np.ndarray | None = None,
) -> list[Path]:
    """Write ``out`` (``.mp4`` or ``.gif``) and ``<stem>_sheet.png`` beside it; the two paths.

    Args:
        motion: a ``favor.motion/v1`` document (its body model must be available here).
        scene: the scene in its start state (moving objects are drawn at their per-frame poses).
        out: the video path; the suffix picks the format.
        fps: playback rate; ``motion.fps / every`` (real time) when None.
        size: image height in pixels (width 4:3, even).
        every: render every ``every``-th frame (the last frame always).
        base_dir: folder that mesh URIs of the scene are relative to.
        markers: ``(T, M, 3)`` capture markers per motion frame (NaN unseen), drawn as red spheres.

    Raises:
        FavorError: ``invalid-request`` (suffix, ``every``, a moving object missing from the scene),
            ``render-unavailable`` (no GL context, no video writer), ``body-model-unavailable``.
    """
    out = Path(out)
    if out.suffix.lower() not in SUFFIXES:
        raise FavorError(
            "invalid-request", f"cannot write {out.name!r}: the suffix must be one of {', '.join(SUFFIXES)}"
        )
    missing = sorted(set(motion.objects) - {o.id for o in scene.objects})
    if missing:
        raise FavorError("invalid-request", f"the motion moves {', '.join(missing)}, which the scene lacks")
    if size < 32:
        raise FavorError("invalid-request", f"size must be >= 32 pixels, got {size}")
    height = size + size % 2
    width = 2 * round(size * 4 / 3 / 2)
    plan = plan_frames(motion, every=every, fps=fps)
    camera = motion_camera(motion, scene, width, height, base_dir)
    model = get_body_model(motion.body.model, betas=motion.body.betas)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet_path = out.with_name(f"{out.stem}_sheet.png")
    wanted = sorted(set(plan.video) | set(plan.sheet))
    video, sheet = set(plan.video), set(plan.sheet)
    tiles: dict[int, np.ndarray] = {}
    writer = _Writer(out, plan.fps, width, height)
    try:
        renderer = MotionRenderer(width, height, RenderSettings().platform)
        try:
            renderer.setup(scene, motion, camera, np.asarray(model.faces), base_dir)
            renderer.set_markers(markers)
            for index, verts in skinned_vertices(motion, wanted):
                image = renderer.frame(index, verts)
                if index in video:
                    writer.add(image)
                if index in sheet:
                    tiles[index] = _label(image, f"f{index} {index / motion.fps:.2f}s {phase_label(motion, index)}")
        finally:
            renderer.close()
    finally:
        writer.close()
    from PIL import Image

    Image.fromarray(contact_sheet([tiles[i] for i in plan.sheet])).save(sheet_path, optimize=True)
    return [out, sheet_path]


def render_motion_command(
    motion_path: str | Path, scene_path: str | Path | None, out: str | Path, *, fps: float | None = None,
    size: int = 480, every: int = 1,
) -> list[Path]:  # fmt: skip
    """``favor render-motion MOTION --scene SCENE.json --out FILE``: read both files, render; the paths written.

    ``MOTION`` is a ``favor.motion/v1`` JSON or a dataset sequence ``.npz`` (``favor ingest``'s output):
    a sequence is drawn with its capture markers, in its stored scene unless ``--scene`` is given (a
    floor alone when it has none).  A JSON motion needs ``--scene``.

    Raises :class:`FavorError` (``invalid-scene``, ``invalid-motion``, ``invalid-sequence``,
    ``render-unavailable``) for the CLI.
    """
    import json

    from pydantic import ValidationError

    from favor.schemas.validate import load_scene

    markers = None
    base_dir = Path(scene_path).resolve().parent if scene_path is not None else None
    scene = load_scene(Path(scene_path)) if scene_path is not None else None
    if Path(motion_path).suffix.lower() == ".npz":
        from favor.capture.output import floor_scene, record_motion, record_scene
        from favor.dataset.sequence import read_sequence

        record = read_sequence(motion_path)
        motion = record_motion(record)
        markers = record.marker_positions
        if scene is None:
            span = np.ptp(record.trans[:, :2], axis=0).max() if record.num_frames else 0.0
            centre = record.trans[:, :2].mean(axis=0) if record.num_frames else np.zeros(2)
            scene = record_scene(record) or floor_scene((centre[0], centre[1]), float(span) + 2.0)
    else:
        if scene is None:
            raise FavorError("invalid-request", "--scene is required for a favor.motion/v1 JSON motion")
        try:
            motion = Motion.model_validate(json.loads(Path(motion_path).read_text()))
        except (OSError, ValueError, ValidationError) as e:
            raise FavorError("invalid-motion", f"{motion_path}: not a readable favor.motion/v1 document: {e}") from e
    return render_motion(motion, scene, Path(out), fps=fps, size=size, every=every, base_dir=base_dir, markers=markers)
