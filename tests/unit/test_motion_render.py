"""`favor render-motion`: a GIF / MP4 of the avatar and the moving object, plus a contact sheet."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from favor.errors import FavorError
from favor.motion import MotionOptions, synthesize_motion
from favor.motion.examples import make_case
from favor.motion.render_motion import SHEET_FRAMES, phase_label, plan_frames, render_motion

pytestmark = pytest.mark.unit
SIZE = 96  # llvmpipe renders small frames quickly; the framing does not depend on size


@pytest.fixture(scope="module")
def case():  # type: ignore[no-untyped-def]
    scene, grounding, doc = make_case()
    options = replace(MotionOptions(fps=10).fast(), avoid=False, carry_refine=False)
    return scene, synthesize_motion(scene, grounding, doc, options)


def _gif_frames(path: Path) -> tuple[list[np.ndarray], int]:
    """The GIF's frames and its total play time, ms."""
    out, total = [], 0
    with Image.open(path) as im:
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB")))
            total += im.info["duration"]
    return out, total


def test_gif_and_sheet_show_the_motion(case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    every = 3
    paths = render_motion(motion, scene, tmp_path / "clip.gif", size=SIZE, every=every)
    assert paths == [tmp_path / "clip.gif", tmp_path / "clip_sheet.png"]
    assert all(p.stat().st_size > 0 for p in paths)

    frames, total_ms = _gif_frames(paths[0])
    plan = plan_frames(motion, every=every)
    assert len(plan.video) == len(range(0, motion.num_frames, every)) + 1  # every 3rd frame and the last
    # Pillow merges identical consecutive frames (the holds) and adds up their delays
    assert len(plan.video) // 2 < len(frames) <= len(plan.video)
    assert total_ms == len(plan.video) * round(1000 / plan.fps / 10) * 10
    assert frames[0].shape == (SIZE, 128, 3)
    # the avatar and the can move: the first and the middle frame differ visibly
    assert np.abs(frames[0].astype(int) - frames[len(frames) // 2].astype(int)).mean() > 0.5

    sheet = np.asarray(Image.open(paths[1]).convert("RGB"))
    assert sheet.std() > 10  # not blank
    tiles = [sheet[4 : 4 + SIZE, 4 + c * (128 + 4) : 4 + c * (128 + 4) + 128] for c in range(4)]
    assert np.abs(tiles[0].astype(int) - tiles[2].astype(int)).mean() > 0.5


def test_sheet_frames_include_the_events(case) -> None:  # type: ignore[no-untyped-def]
    _, motion = case
    plan = plan_frames(motion, every=5)
    events = [e.frame for e in motion.events]
    assert len(plan.sheet) == SHEET_FRAMES
    assert {0, motion.num_frames - 1, *events} <= set(plan.sheet)
    assert plan.fps == motion.fps / 5
    assert phase_label(motion, events[0]).startswith("grasp")
    assert phase_label(motion, (events[0] + events[1]) // 2).startswith("carry")
    assert phase_label(motion, events[1]).startswith("release")


def test_mp4_is_written(case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import cv2

    scene, motion = case
    out = tmp_path / "clip.mp4"
    render_motion(motion, scene, out, size=SIZE, every=10, fps=5)
    video = cv2.VideoCapture(str(out))
    try:
        assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == len(plan_frames(motion, every=10).video)
        assert video.get(cv2.CAP_PROP_FPS) == pytest.approx(5.0)
    finally:
        video.release()


def test_unknown_suffix_is_refused(case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    with pytest.raises(FavorError) as e:
        render_motion(motion, scene, tmp_path / "clip.webm")
    assert e.value.type == "invalid-request"
