"""summarize_motion on a cube "body" that reaches a box, slides on the floor and dips into a table."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from favor.errors import FavorError
from favor.metrics import GraspFrame, MotionMetrics, summarize_motion

pytestmark = pytest.mark.unit

FPS = 10


def _motion() -> tuple[np.ndarray, np.ndarray]:
    """(T, 8, 3) a 10 cm cube body moving +x at 1 cm per frame, resting on z = 0."""
    cube = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    base = cube.vertices + np.array([0.0, 0.0, 0.05])
    frames = np.stack([base + np.array([0.01 * t, 0.0, 0.0]) for t in range(11)])
    return frames, np.asarray(cube.faces)


def test_summary_of_a_known_motion() -> None:
    vertices, faces = _motion()
    obj = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    obj.apply_translation((0.2, 0.0, 0.05))  # its -x face at x = 0.15
    pitch = 0.01
    axis = np.arange(-0.045, 0.05, pitch)
    voxels = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3) + np.array([0.2, 0.0, 0.05])
    front = np.flatnonzero(vertices[0, :, 0] > 0)  # the "hand": the +x face
    grasps = [
        # frame 10: the body's +x face at x = 0.15, touching the object
        GraspFrame(10, obj, voxels, pitch, hand_vertex_ids=front),
        # frame 0: the whole body, 10 cm away
        GraspFrame(0, obj),
    ]
    soles = np.flatnonzero(vertices[0, :, 2] < 1e-9)
    m = summarize_motion(
        vertices,
        faces,
        FPS,
        grasps=grasps,
        sole_vertex_ids=soles,
        static_sdf=lambda p: p[:, 2] + 0.002,  # a floor at z = -2 mm: nothing below it
    )
    assert m.contact_ratio == pytest.approx(0.5)
    assert m.penetration_cm3 == pytest.approx(0.0)  # touching, not overlapping
    assert m.hand_object_distance_m == pytest.approx((0.0 + 0.1) / 2)
    assert m.foot_skating_cm_per_frame == pytest.approx(1.0)
    assert m.foot_skating_cm_per_s == pytest.approx(10.0)
    assert m.floor_offset_m == pytest.approx(0.0)
    assert m.max_penetration_m == 0.0
    assert m.max_vertex_speed_m_s == pytest.approx(0.1)
    d = m.as_dict()
    assert set(d) == set(MotionMetrics.__dataclass_fields__)
    assert d["contact_ratio"] == pytest.approx(0.5)


def test_siv_when_the_body_sinks_into_the_object() -> None:
    vertices, faces = _motion()
    obj = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    obj.apply_translation((0.15, 0.0, 0.05))  # overlaps the frame-10 body by 5 cm in x
    axis = np.arange(-0.045, 0.05, 0.01)
    voxels = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3) + np.array([0.15, 0.0, 0.05])
    m = summarize_motion(vertices, faces, FPS, grasps=[GraspFrame(10, obj, voxels, 0.01)])
    assert m.penetration_cm3 == pytest.approx(500.0)
    assert m.hand_object_distance_m == 0.0
    assert m.foot_skating_cm_per_s is None and m.max_penetration_m is None


def test_nothing_optional_given_and_bad_grasps() -> None:
    vertices, faces = _motion()
    m = summarize_motion(vertices, faces, FPS)
    assert m.contact_ratio is None and m.penetration_cm3 is None
    assert m.max_vertex_speed_m_s == pytest.approx(0.1)
    obj = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    with pytest.raises(FavorError, match="outside the motion"):
        summarize_motion(vertices, faces, FPS, grasps=[GraspFrame(11, obj)])
    with pytest.raises(FavorError, match="together"):
        summarize_motion(vertices, faces, FPS, grasps=[GraspFrame(0, obj, np.zeros((1, 3)))])
