"""Rigid objects from marker groups: Kabsch per frame, gaps filled, shape from the extent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from favor.capture.objects import group_indices, kabsch, track_objects
from favor.capture.readers import read_capture
from favor.capture.types import MarkerCapture
from favor.errors import FavorError
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "c3d"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real captures not found at {DATA} (../shared/data)")

# a 30 x 20 x 10 cm box's top corners and two side markers, box-local, origin at the bottom centre
LAYOUT = np.array([[0.15, 0.1, 0.1], [-0.15, 0.1, 0.1], [-0.15, -0.1, 0.1], [0.15, -0.1, 0.1],
                   [0.15, 0.0, 0.05], [-0.15, 0.0, 0.05]]) * 1.0  # fmt: skip


def _motion(frames: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """True ``(T, 3, 3)`` rotations and ``(T, 3)`` origins: rest, a lift with a turn, rest."""
    s = np.clip((np.arange(frames) - 50) / 100.0, 0.0, 1.0)
    smooth = s * s * (3 - 2 * s)
    rots = Rotation.from_rotvec(np.outer(smooth, [0.3, -0.2, 1.2])).as_matrix()
    origins = np.array([0.5, 0.2, 0.75]) + np.outer(smooth, [0.1, -0.3, 0.35])
    return rots, origins


def _capture(noise_m: float = 0.001, gaps: bool = True, seed: int = 0, extra: tuple[str, ...] = ()) -> MarkerCapture:
    rots, origins = _motion()
    rng = np.random.default_rng(seed)
    world = np.einsum("tij,kj->tki", rots, LAYOUT) + origins[:, None]
    world += rng.normal(scale=noise_m, size=world.shape)
    if gaps:
        world[20:60, 0] = np.nan  # one marker away for 40 frames
        world[100:110, 1:5] = np.nan  # only 2 left: a gap to fill
        world[:5, 2:] = np.nan  # not tracked at the start: held
    labels = tuple(f"m{i}" for i in range(len(LAYOUT))) + extra
    body = np.zeros((len(world), len(extra), 3))
    positions = np.concatenate([world, body], axis=1)
    return MarkerCapture(labels, ("box",) * len(LAYOUT) + ("Subj",) * len(extra), positions, 100.0)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(Rotation.from_matrix(np.swapaxes(a, -1, -2) @ b).as_rotvec(), axis=-1))


def test_kabsch_recovers_a_rotation() -> None:
    rot = Rotation.from_rotvec([0.4, -1.0, 0.3]).as_matrix()
    est, t = kabsch(LAYOUT, LAYOUT @ rot.T + [1.0, 2.0, 3.0])
    np.testing.assert_allclose(est, rot, atol=1e-12)
    np.testing.assert_allclose(t, [1.0, 2.0, 3.0], atol=1e-12)


def test_noisy_rigid_motion_with_gaps_is_tracked_within_a_degree() -> None:
    rots, origins = _motion()
    [obj] = track_objects(_capture(noise_m=0.001), {"box": "box"})
    assert obj.poses.shape == (200, 4, 4) and obj.visible_fraction == pytest.approx(1 - 15 / 200)
    # the object frame is the tool's choice: compare motion relative to the first frame
    est_rel = obj.poses[:, :3, :3] @ obj.poses[0, :3, :3].T
    true_rel = rots @ rots[0].T
    assert _angle_deg(est_rel, true_rel).max() < 1.0
    # the markers carried by the tracked motion from frame 0 land on their true positions
    true_markers = np.einsum("tij,kj->tki", rots, LAYOUT) + origins[:, None]
    carry = obj.poses @ np.linalg.inv(obj.poses[0])
    moved = np.einsum("tij,kj->tki", carry[:, :3, :3], true_markers[0]) + carry[:, None, :3, 3]
    error = np.linalg.norm(moved - true_markers, axis=-1).max(axis=1)
    tracked = np.ones(200, bool)
    tracked[100:110] = False
    assert error[tracked].max() < 0.004 and error[~tracked].max() < 0.02  # the 10-frame gap is interpolated
    size = np.array(obj.shape["size"])  # marker extent less the marker radius: 28.5 x 18.5 x 3.5 cm
    np.testing.assert_allclose(np.sort(size), [0.035, 0.185, 0.285], atol=0.01)
    assert abs(obj.poses[0, 2, 3] - 0.75 - 0.05) < 0.01  # bottom of the markers' extent, world z up
    assert obj.poses[0, 2, 2] == pytest.approx(1.0, abs=1e-3)


def test_gaps_are_interpolated_and_ends_held() -> None:
    [obj] = track_objects(_capture(noise_m=0.0), {"box": "box"})
    rots, _ = _motion()
    rel = obj.poses[:, :3, :3] @ obj.poses[10, :3, :3].T
    assert _angle_deg(rel[100:110], (rots @ rots[10].T)[100:110]).max() < 0.5  # slerp over a smooth turn
    np.testing.assert_allclose(obj.poses[:5], np.broadcast_to(obj.poses[5], (5, 4, 4)), atol=1e-12)


def test_scene_object_gives_shape_and_start_pose() -> None:
    scene = Scene.model_validate(
        {"schema": "favor.scene/v1", "name": "s", "objects": [
            {"id": "table", "category": "table", "static": True, "shape": {"type": "box", "size": [1, 1, 0.75]},
             "position": [0.5, 0.2, 0.0], "rotation": [1, 0, 0, 0]},
            {"id": "crate", "category": "box", "shape": {"type": "box", "size": [0.3, 0.2, 0.1]},
             "position": [0.5, 0.2, 0.75], "rotation": [1, 0, 0, 0]}]}
    )  # fmt: skip
    [obj] = track_objects(_capture(noise_m=0.0, gaps=False), {"box": "crate"}, scene)
    assert obj.shape == {"type": "box", "size": [0.3, 0.2, 0.1]}
    start = np.eye(4)
    start[:3, 3] = [0.5, 0.2, 0.75]
    np.testing.assert_allclose(obj.poses[0], start, atol=1e-9)
    rots, origins = _motion()
    np.testing.assert_allclose(obj.poses[:, :3, 3], origins, atol=1e-6)  # the scene frame is the true frame
    np.testing.assert_allclose(obj.poses[:, :3, :3], rots, atol=1e-6)


def test_groups_match_prefix_or_label_and_need_three_markers() -> None:
    cap = _capture(extra=("boxlid", "LASI"))
    assert group_indices(cap, "BOX") == [0, 1, 2, 3, 4, 5, 6]
    with pytest.raises(FavorError) as err:
        track_objects(cap, {"LAS": "box"})
    assert err.value.type == "object-markers" and err.value.extra["markers"] == ["LASI"]
    with pytest.raises(FavorError) as err:
        track_objects(cap, {"box": "teapot"})
    assert err.value.type == "object-markers" and "teapot" in err.value.detail
    hidden = _capture()
    hidden.positions[:, :4] = np.nan
    with pytest.raises(FavorError) as err:
        track_objects(hidden, {"box": "box"})
    assert err.value.type == "object-markers"


@pytest.mark.parametrize("shape", ["cylinder", "sphere"])
def test_other_primitive_shapes(shape: str) -> None:
    [obj] = track_objects(_capture(noise_m=0.0, gaps=False), {"box": shape})
    assert obj.shape["type"] == shape and all(v > 0 for k, v in obj.shape.items() if k != "type")


@needs_data
def test_the_real_vicon_box_rises() -> None:
    cap = read_capture(DATA / "ezc3d-Vicon.c3d")
    assert isinstance(cap, MarkerCapture)
    [box] = track_objects(cap, {"boite": "box"})
    assert len(box.marker_labels) == 8 and box.visible_fraction > 0.95
    z = box.poses[:, 2, 3]
    assert z[:100].std() < 0.005  # at rest first
    assert z.max() - z[:100].mean() > 0.15  # lifted by more than 15 cm
    assert np.all(np.diff(box.poses[:, :3, 3], axis=0).__abs__().max(axis=1) < 0.05)  # no jumps at 100 Hz
