"""``favor eval … --report DIR``: the HTML page, its plots and a failing case's contact sheet."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from PIL import Image

from favor.eval.report import write_grounding_report, write_motion_report
from favor.motion import MotionOptions, synthesize_motion
from favor.motion.bounds import CHECKS
from favor.motion.evaluate import run_motion_eval
from favor.motion.examples import make_case
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

pytest.importorskip("matplotlib", reason="the report extra (matplotlib) is not installed")
pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def case():  # type: ignore[no-untyped-def]
    scene, grounding, doc = make_case()
    return scene, synthesize_motion(scene, grounding, doc, replace(MotionOptions(fps=10).fast(), avoid=False))


def test_motion_report_plots_every_check_and_shows_the_failing_case(case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    bad = motion.model_copy(deep=True)
    bad.objects["can"].position[-1][2] += 0.05  # left in the air: the relation fails
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "t.json").write_text(json.dumps(scene.dump()))
    expect = {"steps": [{"object": "can", "relation": "on", "reference": "table"}]}
    cases = [
        {"id": "good", "scene": "t", "instruction": "move the can", "expect": expect},
        {"id": "air<1>", "scene": "t", "instruction": "drop the can", "expect": expect},
    ]
    path = tmp_path / "cases.json"
    path.write_text(json.dumps({"schema": "favor.grounding-cases/v1", "cases": cases}))

    def pipeline(s: Scene, instruction: str, options: Options) -> Motion:
        return bad if instruction.startswith("drop") else motion

    report = run_motion_eval(path, scenes_dir=tmp_path / "scenes", pipeline=pipeline, progress=False)
    assert report["passed"] == 1
    page = write_motion_report(report, tmp_path / "out", {"air<1>": (scene, bad)})
    text = page.read_text()
    assert "1 of 2 cases pass" in text and "air&lt;1&gt;" in text and "air<1>" not in text  # escaped
    for check in CHECKS:
        png = tmp_path / "out" / "plots" / f"{check}.png"
        assert Image.open(png).size[0] > 100 and f"plots/{check}.png" in text
    sheets = list((tmp_path / "out" / "cases").glob("*_sheet.png")) if (tmp_path / "out" / "cases").exists() else []
    if "no contact sheet" not in text:  # a machine without a GL context says why instead
        [sheet] = sheets
        assert Image.open(sheet).size[0] > 200 and f"cases/{sheet.name}" in text
        assert not list((tmp_path / "out" / "cases").glob("*.gif"))


def test_grounding_report_has_the_accuracy_plot_and_the_failures(tmp_path: Path) -> None:
    report = {
        "total": 3, "passed": 2, "accuracy": 2 / 3, "latency_ms": {"p50": 10.0, "p95": 20.0, "max": 30.0},
        "by_tag": {"relation": {"total": 2, "passed": 2, "accuracy": 1.0},
                   "walk": {"total": 1, "passed": 0, "accuracy": 0.0}},
        "failures": [{"id": "w-1", "got": "unreachable"}],
    }  # fmt: skip
    page = write_grounding_report(report, tmp_path)
    text = page.read_text()
    assert "2 of 3 cases" in text and "w-1" in text and "p50 10 ms" in text
    assert Image.open(tmp_path / "plots" / "by_tag.png").size[0] > 100
