"""`favor eval heldout`: the motion checks on our body and on Anny, side by side (favor.eval.heldout)."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import replace
from pathlib import Path

import pytest

from favor.errors import FavorError
from favor.eval.heldout import BODY_INDEPENDENT, run_heldout_eval, summary_lines
from favor.motion import MotionOptions, synthesize_motion
from favor.motion.evaluate import CHECKS
from favor.motion.examples import make_case
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

pytestmark = [
    pytest.mark.unit,
    pytest.mark.timeout(900),  # the first Anny build on a machine fills its cache (minutes, once)
    pytest.mark.skipif(importlib.util.find_spec("anny") is None, reason="anny is not installed (.[heldout] extra)"),
]
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def case():  # type: ignore[no-untyped-def]
    scene, grounding, doc = make_case()
    options = replace(MotionOptions(fps=10).fast(), avoid=False, carry_refine=False)
    return scene, synthesize_motion(scene, grounding, doc, options)


def test_report_has_both_bodies_per_check(case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "motion-test.json").write_text(json.dumps(scene.dump()))
    cases = [
        {"id": "breaks", "scene": "motion-test", "instruction": "juggle the can",
         "expect": {"steps": [{"object": "can", "relation": "on", "reference": "table"}]}},
        {"id": "nothing", "scene": "motion-test", "instruction": "put the banana on the plate",
         "expect": {"problem": "object-not-found"}},
        {"id": "ok", "scene": "motion-test", "instruction": "move the can to the right",
         "expect": {"steps": [{"object": "can", "relation": "on", "reference": "table"}]}},
    ]  # fmt: skip
    path = tmp_path / "cases.json"
    path.write_text(json.dumps({"schema": "favor.grounding-cases/v1", "cases": cases}))

    def pipeline(s: Scene, instruction: str, options: Options) -> Motion:
        if instruction.startswith("juggle"):
            raise FavorError("unreachable", "the avatar cannot juggle")
        return motion

    report = run_heldout_eval(path, scenes_dir=tmp_path / "scenes", pipeline=pipeline, progress=False)
    assert (report["ours"]["total"], report["ours"]["errors"], report["anny"]["total"]) == (2, 1, 2)
    broken, ok = report["results"]
    assert broken["id"] == "breaks" and broken["anny"] == {}  # no motion: nothing to re-pose
    assert set(ok["anny"]) == set(CHECKS) == set(report["anny"]["checks"])
    for name in BODY_INDEPENDENT:  # the object tracks are the same for both bodies
        assert ok["anny"][name] == ok["ours"][name]
    for name in set(CHECKS) - set(BODY_INDEPENDENT):  # same limits, measured on Anny's own mesh
        assert ok["anny"][name]["limit"] == ok["ours"][name]["limit"]
    for name in ("feet_on_floor", "vertex_speed"):  # never exactly 0 on either body
        assert ok["anny"][name]["value"] != ok["ours"][name]["value"]
    # the standing avatar: Anny's feet stay put and near the floor, nothing moves at 3 m/s
    assert ok["anny"]["foot_skating"]["passed"] and ok["anny"]["feet_on_floor"]["passed"]
    assert ok["anny"]["vertex_speed"]["passed"]
    assert report["anny"]["checks"]["foot_skating"] == {"passed": 1, "total": 1, "rate": 1.0}
    assert 1.6 < report["anny"]["fit"]["stature_m"][1] < 1.85
    assert ok["anny"]["hand_object"]["wrist_offset_mm"] >= 0.0
    lines = summary_lines(report)
    assert lines[0].split() == ["check", "ours", "anny"] and len(lines) == len(CHECKS) + 2
