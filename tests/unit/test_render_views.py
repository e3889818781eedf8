"""Off-screen rendering: camera ring, colour/depth/instance views and the PNGs of `favor render`."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest

from favor.grounding.cameras import intrinsics_from_fov, look_at, scene_cameras
from favor.grounding.render import (
    BACKGROUND,
    RenderSettings,
    SceneRenderer,
    instance_palette,
    render_to_dir,
    render_views,
    scene_meshes,
)
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
RES = 160  # small views keep llvmpipe quick; the maths does not depend on size


def small_scene() -> Scene:
    return Scene.model_validate(
        {
            "schema": "favor.scene/v1",
            "name": "render-test",
            "human": {"position": [0.0, -0.9], "yaw": 1.5708},
            "objects": [
                {
                    "id": "table",
                    "category": "table",
                    "static": True,
                    "color": [0.8, 0.7, 0.6],
                    "shape": {"type": "box", "size": [1.0, 0.6, 0.75]},
                    "position": [0, 0, 0],
                },
                {
                    "id": "bottle",
                    "category": "wine bottle",
                    "color": [0.1, 0.5, 0.2],
                    "shape": {"type": "cylinder", "radius": 0.04, "height": 0.3},
                    "position": [0.2, 0.1, 0.75],
                },
                {
                    "id": "ball",
                    "category": "ball",
                    "color": [0.9, 0.1, 0.1],
                    "shape": {"type": "sphere", "radius": 0.05},
                    "position": [-0.2, -0.1, 0.75],
                },
                {
                    "id": "book",
                    "category": "book",
                    "shape": {"type": "box", "size": [0.2, 0.14, 0.03]},
                    "position": [0.0, 0.15, 0.75],
                    "rotation": [0.9238795, 0, 0, 0.3826834],
                },
            ],
        }
    )


@pytest.fixture(scope="module")
def settings() -> RenderSettings:
    return RenderSettings(resolution=RES)


@pytest.fixture(scope="module")
def views(settings: RenderSettings):
    try:
        return render_views(small_scene(), settings)
    except Exception as e:  # pragma: no cover - machines without Mesa EGL
        pytest.skip(f"no EGL off-screen context here: {e}")


def test_ring_has_six_cameras_all_looking_at_the_support_top(settings: RenderSettings) -> None:
    cams = scene_cameras(small_scene(), settings)
    assert len(cams) == 6
    target = np.array([0.0, 0.025, 0.75])  # region centre: table top plus the objects' extent
    for cam in cams:
        uv, z = cam.project(target[None])
        assert z[0] > 0
        # the support-top centre is at (or very near) the principal point
        assert np.linalg.norm(uv[0] - cam.K[:2, 2]) < 0.15 * RES
        assert cam.position[2] > 0.75  # above the table, looking down
    # view 0 stands on the avatar's side (-y), and the ring is evenly spaced
    az = [np.arctan2(c.position[1], c.position[0]) for c in cams]
    assert cams[0].position[1] < -0.5
    steps = np.diff(np.unwrap(az))
    np.testing.assert_allclose(steps, 2 * np.pi / 6, atol=1e-6)


def test_views_carry_colour_depth_instances_and_cameras(views) -> None:
    assert len(views) == 6
    for v in views:
        assert v.color is not None and v.color.shape == (RES, RES, 3) and v.color.dtype == np.uint8
        assert v.depth.shape == (RES, RES) and v.depth.dtype == np.float32
        assert v.instance.shape == (RES, RES)
        assert v.object_ids == ("table", "bottle", "ball", "book")
        assert v.camera.K.shape == (3, 3) and v.camera.T_world_camera.shape == (4, 4)
        assert v.support_id == "table" and v.support_z == pytest.approx(0.75)
        # every object pixel has depth; sky has none
        assert np.all(v.depth[v.instance != BACKGROUND] > 0)
        assert np.std(v.color.astype(float)) > 5  # shaded, not blank
    seen = {oid: sum(int(v.mask(oid).sum()) for v in views) for oid in views[0].object_ids}
    assert all(n > 50 for n in seen.values()), seen


def test_object_pixels_back_project_onto_the_object(views) -> None:
    """Depth + intrinsics + pose put every masked pixel on the right object's surface."""
    for v in views:
        for oid, check in (
            ("bottle", lambda p: np.abs(np.hypot(p[:, 0] - 0.2, p[:, 1] - 0.1) - 0.04) * (p[:, 2] < 1.049)),
            ("ball", lambda p: np.abs(np.linalg.norm(p - np.array([-0.2, -0.1, 0.8]), axis=1) - 0.05)),
        ):
            m = v.mask(oid)
            if m.sum() < 10:
                continue
            rows, cols = np.nonzero(m)
            pts = v.camera.backproject(cols, rows, v.depth[rows, cols])
            # tops of the bottle are a disc, so only the side is checked radially (z below the top)
            err = check(pts)
            assert np.median(err) < 0.004, (v.index, oid, float(np.median(err)))


def test_projection_of_the_object_centre_falls_in_its_mask(views) -> None:
    centre = np.array([[-0.2, -0.1, 0.8]])  # the ball's centre
    for v in views:
        m = v.mask("ball")
        if m.sum() < 30:
            continue
        uv, _ = v.camera.project(centre)
        u, vv = np.rint(uv[0]).astype(int)
        assert m[vv, u], (v.index, uv)


def test_seg_masks_respect_occlusion() -> None:
    """A camera looking through the bottle at the ball sees the bottle in front."""
    scene = small_scene()
    meshes = scene_meshes(scene)
    ball = np.array([-0.2, -0.1, 0.8])
    bottle = np.array([0.2, 0.1, 0.85])
    eye = bottle + (bottle - ball) / np.linalg.norm(bottle - ball) * 0.6
    from favor.grounding.cameras import Camera

    cam = Camera(intrinsics_from_fov(RES, RES, 30.0), look_at(eye, ball), RES, RES)
    try:
        (v,) = render_views(scene, RenderSettings(resolution=RES), meshes=meshes, cameras=[cam])
    except Exception as e:  # pragma: no cover
        pytest.skip(f"no EGL off-screen context here: {e}")
    c = RES // 2
    assert v.object_ids[v.instance[c, c]] == "bottle"


def test_palette_is_unique_on_red_and_never_black() -> None:
    pal = instance_palette(65)
    assert len(set(pal[:, 0].tolist())) == 65
    assert not np.any(np.all(pal == 0, axis=1))


def test_renderer_refuses_other_threads(views) -> None:
    r = SceneRenderer(32, 32)
    errors: list[BaseException] = []

    def use() -> None:
        try:
            r.render(small_scene(), [], {})
        except RuntimeError as e:
            errors.append(e)

    t = threading.Thread(target=use)
    t.start()
    t.join()
    r.close()
    assert errors and "thread" in str(errors[0])


def test_render_views_works_in_a_worker_thread(settings: RenderSettings, views) -> None:
    """Each thread gets its own context; results match the main thread's."""
    out: list = []
    t = threading.Thread(target=lambda: out.append(render_views(small_scene(), settings)))
    t.start()
    t.join()
    assert len(out) == 1
    np.testing.assert_array_equal(out[0][2].instance, views[2].instance)


def test_render_to_dir_writes_pngs_and_cameras(tmp_path: Path, views) -> None:
    from PIL import Image

    paths = render_to_dir(small_scene(), tmp_path, RenderSettings(resolution=RES, num_views=6))
    names = sorted(p.name for p in paths)
    assert "cameras.json" in names and "view_05_depth.png" in names and "view_00_color.png" in names
    depth = np.asarray(Image.open(tmp_path / "view_02_depth.png"))
    assert depth.dtype in (np.uint16, np.int32) and depth.max() > 1000  # millimetres
    np.testing.assert_allclose(depth, np.rint(views[2].depth * 1000), atol=1)
    mask = np.asarray(Image.open(tmp_path / "view_02_mask.png"))
    np.testing.assert_array_equal(mask.astype(int) - 1, views[2].instance)
    meta = json.loads((tmp_path / "cameras.json").read_text())
    assert meta["objects"]["2"] == "bottle" and len(meta["views"]) == 6
    np.testing.assert_allclose(meta["views"][2]["K"], views[2].camera.K)


def test_example_scene_renders_every_movable_object(views) -> None:
    from favor.schemas.validate import load_scene

    scene = load_scene(EXAMPLES / "kitchen_counter.json")
    vs = render_views(scene, RenderSettings(resolution=RES, color=False))
    assert all(v.color is None for v in vs)
    for obj in scene.objects:
        assert sum(int(v.mask(obj.id).sum()) for v in vs) > 20, obj.id


def test_osmesa_fallback_renders_the_same_masks(tmp_path: Path, views) -> None:
    """The platform is per process, so OSMesa runs in a child; its masks match EGL's pixel for pixel."""
    import ctypes.util
    import os
    import subprocess
    import sys

    if ctypes.util.find_library("OSMesa") is None:
        pytest.skip("libOSMesa is not installed (Debian: libosmesa6)")
    code = (
        "import sys, numpy as np\n"
        "from tests.unit.test_render_views import small_scene, RES\n"
        "from favor.grounding.render import RenderSettings, render_views\n"
        "vs = render_views(small_scene(), RenderSettings(resolution=RES))\n"
        "np.save(sys.argv[1], np.stack([v.instance for v in vs]))\n"
    )
    env = {**os.environ, "FAVOR_RENDER_PLATFORM": "osmesa"}
    env.pop("PYOPENGL_PLATFORM", None)
    out = tmp_path / "osmesa.npy"
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", code, str(out)], check=True, env=env, cwd=root, timeout=120)
    inst = np.load(out)
    egl = np.stack([v.instance for v in views])
    assert (inst == egl).mean() > 0.999  # rasterizers may differ on a few edge pixels


def test_switching_platform_in_one_process_is_refused(views) -> None:
    from favor.errors import FavorError
    from favor.grounding.render import load_pyrender

    with pytest.raises(FavorError) as e:
        load_pyrender("osmesa")
    assert e.value.type == "render-unavailable" and "egl" in e.value.detail
