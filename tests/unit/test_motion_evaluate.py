"""`favor eval motion`: the quality checks of Motion I over a case set."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from favor.errors import FavorError
from favor.motion import MotionOptions, synthesize_motion
from favor.motion.bounds import CHECKS, MotionBounds, check_motion, enforce_bounds
from favor.motion.evaluate import run_motion_eval
from favor.motion.examples import make_case
from favor.pipeline import StageInput, get_stage
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def case():  # type: ignore[no-untyped-def]
    scene, grounding, doc = make_case()
    options = replace(MotionOptions(fps=10).fast(), avoid=False, carry_refine=False)
    return scene, synthesize_motion(scene, grounding, doc, options)


def _cases_file(tmp_path: Path, scene: Scene) -> Path:
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "motion-test.json").write_text(json.dumps(scene.dump()))
    cases = [
        {"id": "ok", "scene": "motion-test", "instruction": "move the can to the right",
         "expect": {"steps": [{"object": "can", "relation": "on", "reference": "table"}]}},
        {"id": "nothing", "scene": "motion-test", "instruction": "put the banana on the plate",
         "expect": {"problem": "object-not-found"}},
        {"id": "breaks", "scene": "motion-test", "instruction": "juggle the can",
         "expect": {"steps": [{"object": "can", "relation": "on", "reference": "table"}]}},
    ]  # fmt: skip
    path = tmp_path / "cases.json"
    path.write_text(json.dumps({"schema": "favor.grounding-cases/v1", "cases": cases}))
    return path


def test_report_counts_checks_skips_infeasible_and_reports_errors(case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    seen = []

    def pipeline(s: Scene, instruction: str, options: Options) -> Motion:
        seen.append(instruction)
        if instruction.startswith("juggle"):
            raise FavorError("unreachable", "the avatar cannot juggle")
        return motion

    cases = _cases_file(tmp_path, scene)
    report = run_motion_eval(cases, scenes_dir=tmp_path / "scenes", pipeline=pipeline, progress=False)
    assert seen == ["move the can to the right", "juggle the can"]  # the object-not-found case is skipped
    assert (report["total"], report["skipped"], report["errors"], report["passed"]) == (2, 1, 1, 1)
    assert report["pass_rate"] == 0.5
    assert set(report["checks"]) == set(CHECKS)
    assert all(c == {"passed": 1, "total": 1, "rate": 1.0} for c in report["checks"].values())
    [failure] = report["failures"]
    assert failure["id"] == "breaks" and failure["error"] == "unreachable: the avatar cannot juggle"
    assert report["seconds"]["p50"] is not None and report["seconds"]["p95"] >= report["seconds"]["p50"]

    limited = run_motion_eval(cases, scenes_dir=tmp_path / "scenes", pipeline=pipeline, progress=False, limit=1)
    assert limited["total"] == 1 and limited["passed"] == 1


def test_a_good_motion_passes_every_check(case) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    checks = check_motion(scene, motion)
    assert {k: v["passed"] for k, v in checks.items()} == dict.fromkeys(CHECKS, True)


def test_an_object_left_in_the_air_fails_the_relation(case) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    bad = motion.model_copy(deep=True)
    bad.objects["can"].position[-1][2] += 0.05
    checks = check_motion(scene, bad)
    assert not checks["relation"]["passed"]
    assert "from its target" in checks["relation"]["reason"] and "from the surface" in checks["relation"]["reason"]
    assert checks["hand_object"]["passed"]


def test_a_teleporting_body_fails_speed_and_skating(case) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    bad = motion.model_copy(deep=True)
    mid = motion.num_frames // 2
    bad.frames.transl[mid][0] += 0.3  # one frame jumps 30 cm sideways and back
    bad.metrics = {}  # measured again from the frames
    checks = check_motion(scene, bad)
    assert not checks["vertex_speed"]["passed"] and checks["vertex_speed"]["value"] > 3.0
    assert not checks["foot_skating"]["passed"]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_two_real_cases_end_to_end() -> None:
    report = run_motion_eval(ROOT / "tests/data/grounding_cases.json", scenes_dir=ROOT / "examples", limit=2)
    assert report["total"] == 2
    assert all(r["num_frames"] and r["num_frames"] > 30 for r in report["results"])
    assert report["checks"]["relation"]["passed"] == 2


def test_the_gate_passes_a_good_motion_and_lists_every_broken_bound(case) -> None:  # type: ignore[no-untyped-def]
    scene, motion = case
    assert set(enforce_bounds(scene, motion)) == set(CHECKS)
    bad = motion.model_copy(deep=True)
    bad.frames.transl[motion.num_frames // 2][0] += 0.3
    bad.metrics = {}
    with pytest.raises(FavorError) as e:
        enforce_bounds(scene, bad)
    problem = e.value.problem()
    assert e.value.type == "motion-infeasible" and problem["status"] == 422
    broken = {v["check"]: v for v in problem["violations"]}
    assert {"vertex_speed", "foot_skating"} <= set(broken)
    assert broken["vertex_speed"]["value"] > broken["vertex_speed"]["limit"] == MotionBounds().vertex_speed_m_s
    assert problem["bounds"]["static_penetration_mm"] == 10.0
    # the bounds are a parameter: the same good motion fails a 1 cm/s vertex speed bound
    with pytest.raises(FavorError, match="vertex speed"):
        enforce_bounds(scene, motion, MotionBounds(vertex_speed_m_s=0.01))


def test_the_stage_fails_a_motion_that_breaks_a_bound_instead_of_returning_it(case, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The gate sits in the stage: a broken bound makes the next plan; when every plan breaks one, a problem."""
    import favor.motion.stage as stage

    scene, motion = case
    bad = motion.model_copy(deep=True)
    bad.frames.transl[motion.num_frames // 2][0] += 0.3
    bad.metrics = {}
    plans: list[MotionOptions] = []

    def synth(results):  # type: ignore[no-untyped-def]
        def fake(inp, options):  # type: ignore[no-untyped-def]
            plans.append(options)
            return results[len(plans) - 1]

        return fake

    inp = StageInput(scene, "move the can", Options(fps=10), job_id="job-gate")
    monkeypatch.setattr(stage, "_synthesize", synth([bad, bad, bad]))
    with pytest.raises(FavorError) as e:
        get_stage("inbetween")(inp)
    assert e.value.type == "motion-infeasible" and e.value.extra["plans"] == ["default", "cautious", "yielding"]
    assert "vertex_speed" in {v["check"] for v in e.value.extra["violations"]}
    slow, fast = plans[1].timing.hand_speed_m_s, plans[0].timing.hand_speed_m_s
    assert slow < fast and plans[1].route.inflate_m > plans[0].route.inflate_m  # the second plan is the cautious one
    # the third is the cautious one with an empty hand free to leave its path in eq. 5
    assert plans[0].avoid_free_wrist_phases == plans[1].avoid_free_wrist_phases == ()
    assert set(plans[2].avoid_free_wrist_phases) == {"reach", "retreat", "return"}
    assert plans[2].timing == plans[1].timing and plans[2].avoid_iters == plans[1].avoid_iters

    # ungated (favor eval motion) the stage measures what it would return: here the last plan's motion
    plans.clear()
    monkeypatch.setattr(stage, "_synthesize", synth([bad, bad, bad]))
    last = stage._gated(inp, enforce=False)
    assert len(plans) == 3 and last.generator is not None and last.generator.inbetween is not None
    assert (last.generator.inbetween.plan, last.generator.inbetween.fallback) == ("yielding", True)
    plans.clear()
    monkeypatch.setattr(stage, "_synthesize", synth([bad, motion, bad]))
    passed = stage._gated(inp, enforce=False)
    assert len(plans) == 2 and passed.generator is not None and passed.generator.inbetween is not None
    assert passed.generator.inbetween.plan == "cautious" and passed.num_frames == motion.num_frames

    plans.clear()
    monkeypatch.setattr(stage, "_synthesize", synth([bad, motion]))
    out = Motion.model_validate(get_stage("inbetween")(inp)["motion"])
    assert out.num_frames == motion.num_frames and len(plans) == 2
    assert out.generator is not None and out.generator.inbetween is not None
    assert (out.generator.inbetween.plan, out.generator.inbetween.fallback) == ("cautious", True)


def test_report_counts_the_keyframe_engines_and_their_fallbacks(case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from favor.schemas.motion import Generator, KeyframeProvenance

    scene, motion = case
    made = Generator(
        keyframes=[
            KeyframeProvenance(step=0, kind="grasp", engine="knet"),
            KeyframeProvenance(step=0, kind="place", engine="optimize", fallback=True),
        ]
    )
    provenance = motion.model_copy(update={"generator": made})

    def pipeline(s: Scene, instruction: str, options: Options) -> Motion:
        if instruction.startswith("juggle"):
            raise FavorError("unreachable", "the avatar cannot juggle")
        return provenance

    report = run_motion_eval(
        _cases_file(tmp_path, scene), scenes_dir=tmp_path / "scenes", pipeline=pipeline, progress=False
    )
    assert report["keyframe_engines"] == {
        "by_engine": {"knet": 1, "optimize": 1}, "keyframes": 2, "fallbacks": 1, "fallback_rate": 0.5,
    }  # fmt: skip
    assert [k["engine"] for k in report["results"][0]["keyframes"]] == ["knet", "optimize"]
    assert report["results"][1]["keyframes"] == []  # the failed case made none
