"""`favor render-pose`: PNG views of each keyframe with the scene."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from favor.errors import FavorError
from favor.keyframes import KeyframeOptions, keyframes_motion
from favor.keyframes.render_pose import AVATAR_RGB, frame_label, render_pose
from favor.schemas.motion import Grounding, Motion
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def case() -> tuple[Scene, Motion]:
    scene = Scene.model_validate(json.loads((EXAMPLES / "kitchen_counter.json").read_text()))
    apple = scene.object("apple")
    grounding = Grounding.model_validate(
        {"program": "locate('apple')", "steps": [{
            "object": "apple", "relation": "on", "reference": "counter",
            "start_pose": {"position": apple.position, "rotation": apple.rotation},
            "target_pose": {"position": [-0.05, -0.22, 0.9], "rotation": [1, 0, 0, 0]}}]}
    )  # fmt: skip
    return scene, keyframes_motion(scene, grounding, KeyframeOptions(hand="right").fast())


def test_labels_follow_the_events(case: tuple[Scene, Motion]) -> None:
    _, motion = case
    assert [frame_label(motion, f) for f in range(3)] == ["start", "grasp", "place"]


def test_every_keyframe_gets_an_overview_and_a_hand_view(case: tuple[Scene, Motion], tmp_path: Path) -> None:
    scene, motion = case
    try:
        paths = render_pose(motion, scene, tmp_path, size=96)
    except FavorError as e:
        if e.type == "render-unavailable":
            pytest.skip(f"no off-screen GL context here: {e}")
        raise
    names = sorted(p.name for p in paths)
    assert names == sorted(f"f{f:03d}_{lab}_{v}.png" for f, lab in enumerate(("start", "grasp", "place"))
                           for v in ("overview", "hand"))  # fmt: skip
    avatar = np.array(AVATAR_RGB) * 255
    for p in paths:
        img = np.asarray(Image.open(p).convert("RGB")).astype(float)
        assert img.shape[0] == 96 and img.std() > 10  # not blank
        # the avatar is in every view: pixels of its (shaded) blue, bluer than red
        blue = (img[..., 2] > img[..., 0] + 40) & (np.abs(img - avatar).sum(axis=-1) < 200)
        assert blue.mean() > 0.01, p.name


def test_frames_out_of_range_are_refused(case: tuple[Scene, Motion], tmp_path: Path) -> None:
    scene, motion = case
    with pytest.raises(FavorError) as err:
        render_pose(motion, scene, tmp_path, frames=[7])
    assert err.value.type == "invalid-request"
