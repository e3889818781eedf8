"""The grounding case set (tests/data/grounding_cases.json): 100 % accuracy, and the pipeline stage."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from favor.grounding.evaluate import load_cases, run_cases
from favor.pipeline import StageInput, get_stage
from favor.schemas.api import Options
from favor.schemas.motion import Grounding
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
CASES = ROOT / "tests" / "data" / "grounding_cases.json"


def test_case_set_covers_every_kind_of_instruction() -> None:
    cases = load_cases(CASES)["cases"]
    assert len(cases) >= 80
    tags = {t for c in cases for t in c["tags"]}
    assert {"polite", "synonym", "attribute", "spatial", "multi", "impossible", "region"} <= tags
    assert {c["scene"] for c in cases} == {p.stem for p in (ROOT / "examples").glob("*.json")}
    problems = {c["expect"].get("problem") for c in cases} - {None}
    assert problems == {
        "object-not-found",
        "ambiguous-reference",
        "placement-infeasible",
        "static-object",
        "invalid-instruction",
    }


SECOND_VERSION_KINDS = {"by-place", "attributes", "best-match", "parts", "between", "coreference", "push"}


def test_case_set_covers_every_kind_of_the_second_version() -> None:
    cases = load_cases(CASES)["cases"]
    assert len(cases) >= 200
    kinds = [c.get("kind", "first-version") for c in cases]
    assert set(kinds) >= SECOND_VERSION_KINDS
    assert all(kinds.count(k) >= 8 for k in SECOND_VERSION_KINDS)
    assert any("part" in s for c in cases for s in c["expect"].get("steps", []))
    assert any("references" in s for c in cases for s in c["expect"].get("steps", []))


@pytest.mark.timeout(300)
def test_every_case_passes() -> None:
    report = run_cases(CASES)
    assert report["failures"] == []
    assert report["accuracy"] == 1.0
    assert report["total"] == len(load_cases(CASES)["cases"])
    assert set(report["latency_ms"]) == {"p50", "p95", "max"}
    assert SECOND_VERSION_KINDS | {"first-version"} == set(report["by_kind"])
    assert all(k["accuracy"] == 1.0 for k in report["by_kind"].values())


def test_a_wrong_expectation_is_reported(tmp_path: Path) -> None:
    doc = {
        "schema": "favor.grounding-cases/v1",
        "scenes_dir": str(ROOT / "examples"),
        "cases": [
            {
                "id": "w1",
                "scene": "kitchen_counter",
                "instruction": "put the mug on the plate",
                "expect": {"steps": [{"object": "apple", "relation": "on", "reference": "plate"}]},
            },
            {
                "id": "w2",
                "scene": "kitchen_counter",
                "instruction": "put the mug on the plate",
                "expect": {"problem": "object-not-found"},
            },
            {
                "id": "ok",
                "scene": "kitchen_counter",
                "instruction": "put the mug at the front edge",
                "expect": {"steps": [{"object": "mug", "relation": "at", "region": ["front_edge", "front"]}]},
            },
        ],
    }
    path = tmp_path / "cases.json"
    path.write_text(json.dumps(doc))
    report = run_cases(path)
    assert report["passed"] == 1 and [f["id"] for f in report["failures"]] == ["w1", "w2"]


def test_pipeline_stage_outputs_the_grounding_object() -> None:
    scene = Scene.model_validate(json.loads((ROOT / "examples" / "kitchen_counter.json").read_text()))
    out = get_stage("grounding")(StageInput(scene, "please put the wine bottle on top of the rack", Options()))
    assert set(out) == {"grounding"}
    g = Grounding.model_validate(out["grounding"])
    assert g.program.startswith('bottle = locate("wine bottle")')
    assert out["grounding"]["steps"][0]["object"] == "wine_bottle"
    json.dumps(out)  # JSON-able


def test_public_api_names_are_the_functions() -> None:
    import favor.grounding as fg
    import favor.grounding.engine  # noqa: F401  (importing the module must not shadow the function)

    assert callable(fg.ground) and fg.ground.__name__ == "ground"
    assert fg.GroundingOptions().hand == "auto"
