"""Synthetic captures: markers on the posed body and on objects, noise, dropped runs, C3D round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from favor.body import BodyParams, get_body_model, standing_at
from favor.capture.events import detect_events
from favor.capture.landmarks import landmark_vertices
from favor.capture.markers import presets, resolve_marker_map
from favor.capture.objects import track_objects
from favor.capture.readers import read_capture
from favor.capture.synthetic import (
    combine,
    drop_runs,
    markers_from_body,
    markers_from_object,
    object_marker_layout,
    surface_markers,
    write_c3d,
)
from favor.capture.types import MarkerCapture, TrackedObject

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def walk() -> BodyParams:
    """60 frames: standing, facing +x, swinging the arms and walking 0.6 m along +x."""
    body = get_body_model("mannequin")
    params = BodyParams.cat([standing_at(body, None, 0.0, 0.0, 0.0)] * 60)
    phase = torch.linspace(0, 2 * np.pi, 60)
    params.body_pose[:, 15, 2] = -1.2 + 0.3 * torch.sin(phase)  # left shoulder
    params.body_pose[:, 0, 0] = 0.3 * torch.sin(phase)  # left hip
    params.transl[:, 0] += torch.linspace(0, 0.6, 60)
    return params


def test_markers_sit_on_the_skin_along_the_normal(walk: BodyParams) -> None:
    body = get_body_model("mannequin")
    pig = presets()["vicon-plug-in-gait"]
    exact = surface_markers(body, walk, pig)
    skin = body(walk.to(torch.float64)).vertices.numpy()[:, landmark_vertices(body, [m.landmark for m in pig.markers])]
    gap = np.linalg.norm(exact - skin, axis=-1)
    np.testing.assert_allclose(gap, np.broadcast_to([m.offset_m for m in pig.markers], gap.shape), atol=1e-9)
    labels = [m.label for m in pig.markers]
    first = dict(zip(labels, exact[0], strict=True))
    # facing +x, left is +y: front head markers ahead of the back ones, left ones on the left
    assert first["LFHD"][0] > first["LBHD"][0] + 0.1 and first["LFHD"][1] > first["RFHD"][1] + 0.05
    assert first["LHEE"][0] < first["LTOE"][0] - 0.1 and first["LHEE"][2] < 0.12
    assert first["CLAV"][0] > first["C7"][0] + 0.1  # the sternum is in front of the spine
    assert exact[-1, labels.index("LASI"), 0] - exact[0, labels.index("LASI"), 0] == pytest.approx(0.6, abs=0.01)


def test_noise_and_dropped_runs(walk: BodyParams) -> None:
    body = get_body_model("mannequin")
    pig = presets()["vicon-plug-in-gait"]
    exact = surface_markers(body, walk, pig)
    cap = markers_from_body(body, walk, pig, noise_mm=3.0, drop_fraction=0.1, seed=4, rate_hz=30.0, prefix="S")
    assert cap.labels == tuple(m.label for m in pig.markers) and set(cap.prefixes) == {"S"}
    missing = ~cap.visible
    assert 0.08 <= missing.mean() <= 0.12
    runs = np.sum(np.diff(missing.astype(int), axis=0) == 1) + missing[0].sum()
    assert missing.sum() / runs >= 3  # runs of frames, not isolated samples
    err = (cap.positions - exact)[cap.visible]
    assert 2.7 < err.std() * 1000 < 3.3
    again = markers_from_body(body, walk, pig, noise_mm=3.0, drop_fraction=0.1, seed=4, rate_hz=30.0, prefix="S")
    np.testing.assert_array_equal(again.positions, cap.positions)  # seeded


def test_drop_runs_lengths() -> None:
    mask = drop_runs(1000, 3, 0.2, 100.0, np.random.default_rng(0))
    assert np.allclose(mask.mean(axis=0), 0.2, atol=0.01)
    edges = np.diff(np.r_[0, mask[:, 0].astype(int), 0])
    lengths = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert lengths.min() >= 1 and np.median(lengths) >= 10  # 0.1-0.5 s runs at 100 Hz (merged when they touch)


def test_c3d_round_trip_and_auto_detection(tmp_path: Path, walk: BodyParams) -> None:
    body = get_body_model("mannequin")
    cap = markers_from_body(body, walk, presets()["vicon-plug-in-gait"], seed=1, rate_hz=30.0, prefix="Subject")
    write_c3d(tmp_path / "walk.c3d", cap)
    back = read_capture(tmp_path / "walk.c3d")
    assert isinstance(back, MarkerCapture)
    assert back.labels == cap.labels and back.prefixes == cap.prefixes and back.rate_hz == 30.0
    np.testing.assert_array_equal(back.visible, cap.visible)
    np.testing.assert_allclose(back.positions, cap.positions, atol=1e-6)  # float32 millimetres
    marker_map, used, _ = resolve_marker_map(back)
    assert marker_map.name == "vicon-plug-in-gait" and len(used) == 40


@pytest.mark.parametrize("shape", [{"type": "box", "size": [0.3, 0.2, 0.1]},
                                   {"type": "cylinder", "radius": 0.05, "height": 0.2},
                                   {"type": "sphere", "radius": 0.1}])  # fmt: skip
def test_object_layouts_stand_off_the_surface(shape: dict) -> None:
    from favor.capture.events import surface_distance

    layout = object_marker_layout(shape)
    assert len(layout) >= 6
    np.testing.assert_allclose(surface_distance(shape, layout), 0.0075, atol=1e-9)


def test_synthetic_lift_tracks_and_gives_events(tmp_path: Path) -> None:
    frames, rate = 200, 100.0
    s = np.clip((np.arange(frames) - 60) / 80.0, 0, 1)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, 3] = np.array([0.6, 0.0, 0.75]) + np.outer(s * s * (3 - 2 * s), [0.0, 0.2, 0.3])
    truth = TrackedObject("crate", {"type": "box", "size": [0.3, 0.2, 0.1]}, poses, (), 1.0)
    obj_cap = markers_from_object(truth, rate, noise_mm=1.0, drop_fraction=0.1, seed=2)
    hand = np.zeros((frames, 2, 3))
    hand[:, 0] = np.array([0.6, -0.125, 0.8]) + (poses[:, :3, 3] - poses[0, :3, 3])
    hand[:, 1] = hand[:, 0] + [0.0, 0.0, 0.03]
    hand[:50] += [0.0, -0.5, 0.0]  # away before the grasp, away after the release
    hand[160:] += [0.0, -0.5, 0.0]
    hand_cap = MarkerCapture(("h1", "h2"), ("S", "S"), hand, rate, "synthetic")
    write_c3d(tmp_path / "lift.c3d", combine(obj_cap, hand_cap))
    cap = read_capture(tmp_path / "lift.c3d")
    assert isinstance(cap, MarkerCapture)
    [crate] = track_objects(cap, {"crate": "box"})
    np.testing.assert_allclose(crate.shape["size"], [0.3, 0.2, 0.1], atol=0.01)  # markers at the corners
    np.testing.assert_allclose(crate.poses[:, :3, 3], poses[:, :3, 3], atol=0.01)
    events = detect_events({"right": cap.positions[:, 8:]}, [crate], rate)
    assert [(e.type, abs(e.frame - f) <= 3) for e, f in zip(events, (60, 140), strict=True)] == [
        ("grasp", True),
        ("release", True),
    ]
