"""Body-surface landmarks resolved on the mannequin: each lands where its anatomical name says."""

from __future__ import annotations

import numpy as np
import pytest

from favor.body import SMPLX_JOINT_NAMES, MannequinBody, get_body_model
from favor.capture.landmarks import LANDMARKS, REFERENCE_STATURE_M, landmark_vertices, resolve_landmark
from favor.errors import FavorError

pytestmark = pytest.mark.unit

X, Y, Z = 0, 1, 2  # canonical frame: left +x, up +y, front +z


@pytest.fixture(scope="module")
def body() -> MannequinBody:
    model = get_body_model("mannequin")
    assert isinstance(model, MannequinBody)
    return model


def _point(body: MannequinBody, name: str) -> np.ndarray:
    return body.template_vertices[landmark_vertices(body, [name])[0]]


def _joint(body: MannequinBody, name: str) -> np.ndarray:
    return body.template_joints[SMPLX_JOINT_NAMES.index(name)]


def test_every_landmark_resolves_to_a_distinct_skin_vertex(body: MannequinBody) -> None:
    ids = landmark_vertices(body, list(LANDMARKS))
    assert ids.dtype == np.int64 and ids.shape == (len(LANDMARKS),)
    assert len(LANDMARKS) >= 100
    assert ((ids >= 0) & (ids < body.num_vertices)).all()
    assert len(np.unique(ids)) == len(ids)


def test_asis_is_left_front_and_above_the_pelvis(body: MannequinBody) -> None:
    pelvis = _joint(body, "pelvis")
    left, right = _point(body, "left_asis"), _point(body, "right_asis")
    assert left[X] > pelvis[X] + 0.05 and right[X] < pelvis[X] - 0.05
    for p in (left, right):
        assert p[Z] > pelvis[Z] + 0.03 and p[Y] > pelvis[Y]
    psis = _point(body, "left_psis")
    assert psis[Z] < pelvis[Z] - 0.05 and psis[X] > pelvis[X] and psis[Y] > pelvis[Y]


def test_heel_is_behind_and_below_the_ankle_and_the_toe_in_front(body: MannequinBody) -> None:
    for side in ("left", "right"):
        ankle = _joint(body, f"{side}_ankle")
        heel, toe = _point(body, f"{side}_heel"), _point(body, f"{side}_toe_tip")
        assert heel[Z] < ankle[Z] - 0.03 and heel[Y] < ankle[Y] - 0.03
        assert toe[Z] > ankle[Z] + 0.1 and toe[Y] < ankle[Y]


def test_lateral_points_are_farther_out_than_medial_ones(body: MannequinBody) -> None:
    for side, sign in (("left", 1.0), ("right", -1.0)):
        for lateral, medial in (("knee_lateral", "knee_medial"), ("malleolus_lateral", "malleolus_medial")):
            assert sign * _point(body, f"{side}_{lateral}")[X] > sign * _point(body, f"{side}_{medial}")[X] + 0.05
            assert sign * _point(body, f"{side}_metatarsal5")[X] > sign * _point(body, f"{side}_metatarsal1")[X]
        # T-pose, palms down: the lateral epicondyle faces up, the thumb side faces the front
        assert _point(body, f"{side}_elbow_lateral")[Y] > _point(body, f"{side}_elbow_medial")[Y] + 0.05
        assert _point(body, f"{side}_radial_styloid")[Z] > _point(body, f"{side}_ulnar_styloid")[Z] + 0.04
        assert _point(body, f"{side}_acromion")[Y] > _joint(body, f"{side}_shoulder")[Y] + 0.03


def test_trunk_and_head_landmarks(body: MannequinBody) -> None:
    neck, head = _joint(body, "neck"), _joint(body, "head")
    c7, clav, strn = _point(body, "c7"), _point(body, "jugular_notch"), _point(body, "xiphoid")
    assert c7[Z] < neck[Z] - 0.05 and clav[Z] > neck[Z] + 0.05
    assert _point(body, "t10")[Y] < c7[Y] - 0.15 and strn[Y] < clav[Y] - 0.1
    assert _point(body, "left_head_front")[Z] > head[Z] + 0.05 and _point(body, "left_head_front")[X] > 0.02
    assert _point(body, "right_head_back")[Z] < head[Z] - 0.05 and _point(body, "right_head_back")[X] < -0.02
    assert _point(body, "head_top")[Y] == pytest.approx(body.template_vertices[:, Y].max(), abs=0.01)


def test_sides_mirror_each_other(body: MannequinBody) -> None:
    for name in LANDMARKS:
        if name.startswith("left_"):
            left, right = _point(body, name), _point(body, "right_" + name[5:])
            assert left[X] > 0 > right[X], name
            # within the skeleton's own asymmetry (its neck joint sits 1.4 cm off the midline)
            assert np.linalg.norm(left * [-1, 1, 1] - right) < 0.035, name


def test_a_scaled_skin_resolves_to_the_same_vertices(body: MannequinBody) -> None:
    verts, joints = body.template_vertices * 1.15, body.template_joints * 1.15
    dominant = np.argmax(body.skin_weights, axis=1)
    scale = np.ptp(verts[:, Y]) / REFERENCE_STATURE_M
    ids = [resolve_landmark(LANDMARKS[n], verts, joints, dominant, scale) for n in ("left_asis", "c7", "right_heel")]
    assert ids == list(landmark_vertices(body, ["LEFT_ASIS", "c7", "Right_Heel"]))


def test_unknown_landmark_lists_close_names(body: MannequinBody) -> None:
    with pytest.raises(FavorError) as err:
        landmark_vertices(body, ["left_asis", "left_asys"])
    assert err.value.type == "unknown-landmark" and err.value.status == 422
    assert "left_asis" in err.value.extra["closest"] and "left_asys" in err.value.detail


def test_the_docs_list_every_landmark() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "ingest.md").read_text(encoding="utf-8")
    for name in LANDMARKS:
        if name.startswith("left_"):
            assert f"`left_/right_{name[5:]}`" in text, name
        elif not name.startswith("right_"):
            assert f"`{name}`" in text, name
