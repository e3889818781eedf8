"""Off-screen rendering of a scene from virtual cameras: colour, depth and instance masks.

pyrender draws the scene's meshes (``favor.geometry.primitives.world_mesh``)
plus a floor at z = 0 from the cameras of :func:`scene_cameras`.  Each
:class:`View` carries the colour image, the metric depth, an instance map
decoded from pyrender's ``RenderFlags.SEG`` pass (every node gets its own
colour from :func:`instance_palette`; the floor gets one too so it occludes
like everything else) and the camera that made it.

OpenGL platform
    ``PYOPENGL_PLATFORM`` decides, once per process and before ``OpenGL`` is
    first imported, which platform PyOpenGL binds: EGL (default; surfaceless
    Mesa llvmpipe on a CPU machine, the GPU driver where there is one) or OSMesa
    (pure software, slower).  :func:`load_pyrender` is the one place that sets
    it and the numpy-2 ``np.infty`` alias pyrender 0.1.45 still uses.

Threads
    A GL context is current in the thread that created it and nowhere else.
    :class:`SceneRenderer` records its owner thread and refuses calls from any
    other; :func:`render_views` keeps one renderer per thread (thread-local), so
    a worker pool gets one context per worker thread.  The returned views are
    plain numpy arrays, safe to hand to any thread.
"""

from __future__ import annotations

import colorsys
import contextlib
import os
import sys
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from favor.errors import FavorError
from favor.grounding.cameras import CV_TO_GL, Camera, pyrender_intrinsics, region_of_interest, scene_cameras
from favor.schemas.scene import Scene

if TYPE_CHECKING:
    import trimesh

FLOOR_SIZE_M = 30.0
BACKGROUND = -1
"""Instance value of pixels that show no scene object (sky or floor)."""


class RenderSettings(BaseSettings):
    """How the grounding stage renders a scene (env prefix ``FAVOR_RENDER_``)."""

    model_config = SettingsConfigDict(env_prefix="FAVOR_RENDER_", extra="forbid")

    platform: Literal["egl", "osmesa"] = Field("egl", description="PyOpenGL platform; osmesa is the software fallback")
    resolution: int = Field(512, ge=32, le=4096, description="square image side, pixels")
    num_views: int = Field(6, ge=6, le=64, description="cameras on the ring around the support (at least 6)")
    fov_deg: float = Field(45.0, gt=5.0, lt=150.0, description="vertical field of view, degrees")
    elevation_deg: float = Field(40.0, ge=0.0, le=89.0, description="camera pitch below the horizon, degrees")
    margin: float = Field(1.1, ge=1.0, le=4.0, description="bounding sphere of the region × this fits the view")
    color: bool = Field(True, description="render the shaded colour pass (depth and masks always come)")
    floor: bool = Field(True, description="draw a floor plane at z = 0")


def render_unavailable(detail: str) -> FavorError:
    return FavorError("render-unavailable", detail, 503, "Renderer unavailable")


# --------------------------------------------------------------------------- pyrender loading

_PYRENDER: Any = None
_LOAD_LOCK = threading.Lock()


def load_pyrender(platform: str = "egl") -> Any:
    """Import pyrender bound to ``platform`` (``egl`` or ``osmesa``); the module.

    The platform is process-wide: once OpenGL is imported under one platform a
    request for another fails with ``render-unavailable`` rather than silently
    rendering with the first.
    """
    global _PYRENDER
    with _LOAD_LOCK:
        bound = os.environ.get("PYOPENGL_PLATFORM")
        if "OpenGL" in sys.modules or _PYRENDER is not None:
            if bound != platform:
                raise render_unavailable(
                    f"OpenGL is already loaded with PYOPENGL_PLATFORM={bound!r}; cannot switch to {platform!r} "
                    "in the same process (set FAVOR_RENDER_PLATFORM before start-up)"
                )
        else:
            os.environ["PYOPENGL_PLATFORM"] = platform
        if _PYRENDER is None:
            if not hasattr(np, "infty"):
                np.infty = np.inf  # type: ignore[attr-defined]  # removed in numpy 2, used by pyrender 0.1.45
            try:
                import pyrender
            except (ImportError, OSError) as e:
                raise render_unavailable(f"pyrender/PyOpenGL cannot be loaded for {platform}: {e}") from e
            _PYRENDER = pyrender
        return _PYRENDER


# --------------------------------------------------------------------------- views


@dataclass(frozen=True)
class View:
    """One rendered view.

    ``color``: ``(H, W, 3)`` uint8 RGB, or ``None`` when the colour pass is off.
    ``depth``: ``(H, W)`` float32, camera-z in metres; 0 where the ray hits nothing.
    ``instance``: ``(H, W)`` int16, index into ``object_ids``; ``BACKGROUND`` (-1) for floor and sky.
    """

    index: int
    camera: Camera
    color: np.ndarray | None
    depth: np.ndarray
    instance: np.ndarray
    object_ids: tuple[str, ...]
    static_ids: frozenset[str] = field(default_factory=frozenset)
    support_id: str | None = None
    """The static object the cameras look at (the table); see :func:`region_of_interest`."""
    support_z: float | None = None
    """Height of that support's top, metres (objects resting on it have their bottom there)."""

    def mask(self, object_id: str) -> np.ndarray:
        """``(H, W)`` bool: pixels where ``object_id`` is the visible surface (all False if unknown)."""
        try:
            k = self.object_ids.index(object_id)
        except ValueError:
            return np.zeros(self.instance.shape, dtype=bool)
        return self.instance == k

    def support_mask(self) -> np.ndarray:
        """``(H, W)`` bool: pixels of the support surface or the floor — never part of an object on it."""
        out = (self.instance == BACKGROUND) & (self.depth > 0)
        if self.support_id in self.object_ids:
            out |= self.instance == self.object_ids.index(self.support_id)
        return out


def instance_palette(n: int) -> np.ndarray:
    """``(n, 3)`` uint8 distinct, saturated colours (golden-ratio hues); at most 255.

    The SEG pass's per-node colour map and the mask PNG palette.  The red channel
    alone is unique and never 0 (black is the SEG background), so decoding is a
    256-entry lookup on one channel.
    """
    if n > 255:
        raise ValueError(f"at most 255 instance colours, asked for {n}")
    out = np.zeros((n, 3), dtype=np.uint8)
    used_r: set[int] = {0}
    for k in range(n):
        hue = (k * 0.6180339887) % 1.0
        value = (1.0, 0.8, 0.6)[(k // 7) % 3]
        rgb = [round(c * 255) for c in colorsys.hsv_to_rgb(hue, 0.85, value)]
        # nearest unused red value: invisible to a person, exact for decoding
        r = min((v for v in range(1, 256) if v not in used_r), key=lambda v: abs(v - rgb[0]))
        used_r.add(r)
        out[k] = (r, rgb[1], rgb[2])
    return out


def _decode_seg(seg: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """SEG image ``(H, W, 3)`` uint8 → instance indices ``(H, W)`` int16 (row of ``palette``, or -1)."""
    lut = np.full(256, BACKGROUND, dtype=np.int16)
    lut[palette[:, 0]] = np.arange(len(palette), dtype=np.int16)
    return lut[seg[..., 0]]


def scene_meshes(scene: Scene, base_dir: Path | None = None) -> dict[str, trimesh.Trimesh]:
    """World-frame meshes of every object, by id."""
    from favor.geometry.primitives import world_mesh

    return {o.id: world_mesh(o, base_dir) for o in scene.objects}


# --------------------------------------------------------------------------- renderer


DEFAULT_RGB = (0.7, 0.7, 0.7)
FLOOR_RGB = (0.55, 0.55, 0.58)


class SceneRenderer:
    """An off-screen GL context of one size, owned by the thread that created it."""

    def __init__(self, width: int, height: int, platform: str = "egl") -> None:
        self._pr = load_pyrender(platform)
        self._owner = threading.get_ident()
        self.width, self.height, self.platform = width, height, platform
        self._renderer: Any = None
        try:
            self._renderer = self._pr.OffscreenRenderer(width, height)
        except Exception as e:  # PyOpenGL raises a zoo of types when no display/driver exists
            raise render_unavailable(f"cannot create a {platform} off-screen context: {e}") from e

    def _check_thread(self) -> None:
        if self._renderer is None:
            raise RuntimeError("SceneRenderer used after close()")
        if threading.get_ident() != self._owner:
            raise RuntimeError(
                "SceneRenderer used from a thread that did not create it; GL contexts are per-thread "
                "(use render_views, which keeps one renderer per thread)"
            )

    def close(self) -> None:
        """Free the context (idempotent).  Must run in the owner thread."""
        if self._renderer is None:
            return
        self._check_thread()
        self._release()

    def _release(self) -> None:
        r = self._renderer
        if r is None:
            return
        self._renderer = None
        platform = r._platform
        # pyrender's own delete() ends with eglTerminate, which kills *every* context of the process's
        # shared EGL display (other threads' renderers included): free ours without terminating.
        try:
            platform.make_current()
            r._renderer.delete()
        finally:
            if self.platform == "egl":
                from OpenGL import EGL

                display, context = platform._egl_display, platform._egl_context
                EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
                EGL.eglDestroyContext(display, context)
                platform._egl_context = platform._egl_display = None
            else:
                platform.delete_context()
            r._renderer = r._platform = None

    def __del__(self) -> None:
        if getattr(self, "_renderer", None) is None:
            return
        if threading.get_ident() == self._owner:
            with contextlib.suppress(Exception):  # interpreter shutdown: GL may already be gone
                self._release()
        else:  # another thread cannot touch this context: leak it rather than terminate the display
            platform = self._renderer._platform
            if self.platform == "egl":
                platform._egl_context = platform._egl_display = None
            self._renderer._platform = None
            self._renderer = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def render(
        self,
        scene: Scene,
        cameras: Sequence[Camera],
        meshes: Mapping[str, trimesh.Trimesh],
        *,
        color: bool = True,
        floor: bool = True,
        support_id: str | None = None,
        support_z: float | None = None,
    ) -> list[View]:
        """Render ``cameras`` (all of this renderer's size) over world-frame ``meshes`` keyed by object id."""
        self._check_thread()
        pr = self._pr
        ids = tuple(o.id for o in scene.objects if o.id in meshes)
        palette = instance_palette(len(ids) + 1)  # last colour: the floor
        prs = pr.Scene(bg_color=[1.0, 1.0, 1.0, 1.0], ambient_light=[0.3, 0.3, 0.3])
        seg_map: dict[Any, np.ndarray] = {}
        by_id = {o.id: o for o in scene.objects}
        for k, oid in enumerate(ids):
            given = by_id[oid].color
            rgb = given[:3] if given else DEFAULT_RGB
            mat = pr.MetallicRoughnessMaterial(baseColorFactor=[*rgb, 1.0], metallicFactor=0.0, roughnessFactor=0.7)
            node = prs.add(pr.Mesh.from_trimesh(meshes[oid], material=mat, smooth=False), name=oid)
            seg_map[node] = palette[k]
        if floor:
            import trimesh as tm

            plane = tm.creation.box(extents=(FLOOR_SIZE_M, FLOOR_SIZE_M, 0.01))
            plane.apply_translation((0.0, 0.0, -0.005))
            mat = pr.MetallicRoughnessMaterial(
                baseColorFactor=[*FLOOR_RGB, 1.0], metallicFactor=0.0, roughnessFactor=0.9
            )
            seg_map[prs.add(pr.Mesh.from_trimesh(plane, material=mat, smooth=False), name="__floor__")] = palette[-1]
        # key light from above, a head-light that follows the camera
        key = np.eye(4)
        key[:3, :3] = _rot_x(np.radians(-20.0))
        prs.add(pr.DirectionalLight(color=np.ones(3), intensity=1.8), pose=key)
        head = prs.add(pr.DirectionalLight(color=np.ones(3), intensity=1.2), pose=np.eye(4))
        cam_node = None
        views = []
        static_ids = frozenset(o.id for o in scene.objects if o.static)
        for i, cam in enumerate(cameras):
            if (cam.width, cam.height) != (self.width, self.height):
                raise ValueError(f"camera {i} is {cam.width}×{cam.height}; this renderer is {self.width}×{self.height}")
            pose_gl = cam.T_world_camera @ CV_TO_GL
            fx, fy, cx, cy = pyrender_intrinsics(cam.K)
            pr_cam = pr.IntrinsicsCamera(fx, fy, cx, cy, znear=cam.znear, zfar=cam.zfar)
            if cam_node is not None:
                prs.remove_node(cam_node)
            cam_node = prs.add(pr_cam, pose=pose_gl)
            prs.set_pose(head, pose_gl)
            image: np.ndarray | None = None
            if color:
                shaded, _ = self._renderer.render(prs)
                image = np.ascontiguousarray(shaded[..., :3])
            seg, depth = self._renderer.render(prs, flags=pr.RenderFlags.SEG, seg_node_map=seg_map)
            inst = _decode_seg(np.asarray(seg), palette[:-1]) if ids else np.full(depth.shape, BACKGROUND, np.int16)
            views.append(
                View(i, cam, image, np.asarray(depth, dtype=np.float32), inst, ids, static_ids, support_id, support_z)
            )
        return views


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


_LOCAL = threading.local()


def thread_renderer(settings: RenderSettings) -> SceneRenderer:
    """This thread's renderer for ``settings``' size and platform (created on first use, then reused)."""
    cache: dict[tuple[int, str], SceneRenderer] = getattr(_LOCAL, "renderers", None) or {}
    _LOCAL.renderers = cache
    key = (settings.resolution, settings.platform)
    if key not in cache:
        cache[key] = SceneRenderer(settings.resolution, settings.resolution, settings.platform)
    return cache[key]


def render_views(
    scene: Scene,
    settings: RenderSettings | None = None,
    *,
    base_dir: Path | None = None,
    meshes: Mapping[str, trimesh.Trimesh] | None = None,
    cameras: Sequence[Camera] | None = None,
) -> list[View]:
    """Render ``scene`` from its camera ring; one :class:`View` per camera, in ring order.

    ``meshes`` (world-frame, by object id) defaults to the scene's own shapes;
    ``cameras`` defaults to :func:`scene_cameras`.  Raises ``render-unavailable``
    when no GL context can be made.
    """
    s = settings or RenderSettings()
    meshes = scene_meshes(scene, base_dir) if meshes is None else meshes
    roi = region_of_interest(scene, base_dir)
    cams = list(cameras) if cameras is not None else scene_cameras(scene, s, base_dir, roi=roi)
    return thread_renderer(s).render(
        scene,
        cams,
        meshes,
        color=s.color,
        floor=s.floor,
        support_id=roi.support_id,
        support_z=float(roi.target[2]) if roi.support_id else None,
    )


def is_available(platform: str = "egl") -> bool:
    """Whether an off-screen context can be created here for ``platform``."""
    try:
        SceneRenderer(8, 8, platform).close()
    except (FavorError, RuntimeError):
        return False
    return True


# --------------------------------------------------------------------------- files


def write_view_pngs(view: View, out_dir: Path, prefix: str | None = None) -> list[Path]:
    """Write ``view`` as PNGs into ``out_dir``; the paths written.

    ``*_color.png``: RGB8.  ``*_depth.png``: 16-bit grey, camera-z in millimetres
    (0 = no surface; clipped at 65.535 m).  ``*_mask.png``: palette PNG whose
    pixel value is the object's index in ``object_ids`` plus one (0 = background).
    """
    from PIL import Image

    out_dir.mkdir(parents=True, exist_ok=True)
    stem = prefix or f"view_{view.index:02d}"
    paths = []
    if view.color is not None:
        p = out_dir / f"{stem}_color.png"
        Image.fromarray(view.color, "RGB").save(p)
        paths.append(p)
    depth_mm = np.clip(np.rint(view.depth * 1000.0), 0, 65535).astype(np.uint16)
    p = out_dir / f"{stem}_depth.png"
    Image.fromarray(depth_mm).save(p)  # uint16 arrays become 16-bit grey ("I;16") PNGs
    paths.append(p)
    mask = Image.fromarray((view.instance.astype(np.int32) + 1).astype(np.uint8), "P")
    pal = np.zeros((256, 3), dtype=np.uint8)
    pal[1 : len(view.object_ids) + 1] = instance_palette(len(view.object_ids))
    mask.putpalette(pal.reshape(-1).tolist())
    p = out_dir / f"{stem}_mask.png"
    mask.save(p)
    paths.append(p)
    return paths


def render_to_dir(
    scene: Scene,
    out_dir: str | Path,
    settings: RenderSettings | None = None,
    *,
    base_dir: Path | None = None,
) -> list[Path]:
    """Render ``scene`` and write every view's PNGs plus ``cameras.json``; the paths written.

    ``cameras.json`` lists each view's intrinsics and pose (:meth:`Camera.as_dict`)
    and the mask legend (pixel value → object id).  Used by ``favor render``.
    """
    import json

    out = Path(out_dir)
    views = render_views(scene, settings, base_dir=base_dir)
    paths: list[Path] = []
    for v in views:
        paths += write_view_pngs(v, out)
    legend = {str(i + 1): oid for i, oid in enumerate(views[0].object_ids)} if views else {}
    meta = {
        "scene": scene.name,
        "depth_png": "uint16 millimetres, camera z; 0 = no surface",
        "mask_png": "value = index into objects + 1; 0 = floor/background",
        "objects": legend,
        "views": [{"index": v.index, **v.camera.as_dict()} for v in views],
    }
    p = out / "cameras.json"
    p.write_text(json.dumps(meta, indent=2))
    return [*paths, p]


def render_command(scene_path: str | Path, out_dir: str | Path, settings: RenderSettings | None = None) -> list[Path]:
    """``favor render SCENE.json --out DIR``: validate the scene file, render it, write the PNGs.

    Raises :class:`FavorError` (``invalid-scene``, ``render-unavailable``) for the CLI to print.
    """
    from favor.schemas.validate import load_scene

    path = Path(scene_path)
    scene = load_scene(path)
    return render_to_dir(scene, out_dir, settings, base_dir=path.resolve().parent)
