"""``favor rearrange --batch``: many jobs in one process, failures recorded, reruns resume."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from favor.cli import main
from favor.errors import FavorError
from favor.motion import MotionOptions, synthesize_motion
from favor.motion.examples import make_case

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def motion():  # type: ignore[no-untyped-def]
    scene, grounding, doc = make_case()
    return synthesize_motion(scene, grounding, doc, replace(MotionOptions(fps=10).fast(), avoid=False))


def _jobs(tmp_path: Path, lines: list[object]) -> Path:
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "k.json").write_text((ROOT / "examples" / "kitchen_counter.json").read_text())
    path = tmp_path / "jobs.jsonl"
    path.write_text("\n".join(x if isinstance(x, str) else json.dumps(x) for x in lines) + "\n")
    return path


def test_batch_runs_every_job_records_failures_and_resumes(tmp_path, monkeypatch, motion, capsys) -> None:  # type: ignore[no-untyped-def]
    import favor.motion.stage as stage

    calls: list[str] = []

    def fake(scene, instruction, options, job_id=None):  # type: ignore[no-untyped-def]
        calls.append(job_id)
        if "juggle" in instruction:
            raise FavorError("unreachable", "nobody juggles")
        return motion.model_copy(update={"job_id": job_id})

    monkeypatch.setattr(stage, "rearrange", fake)
    jobs = _jobs(
        tmp_path,
        [
            {"id": "a", "scene": "scenes/k.json", "instruction": "put the mug on the plate"},
            {"id": "b", "scene": "scenes/k.json", "instruction": "juggle the mug"},
            "not json",
            {"id": "a", "scene": "scenes/k.json", "instruction": "again"},
            {"id": "bad id!", "scene": "scenes/k.json", "instruction": "x"},
            {"scene": "scenes/k.json", "instruction": "x", "options": {"fps": 0}},
            {"scene": "scenes/missing.json", "instruction": "x"},
        ],
    )
    out = tmp_path / "out"
    assert main(["rearrange", "--batch", str(jobs), "-o", str(out)]) == 2  # some failed
    report = json.loads(capsys.readouterr().out)
    assert (report["jobs"], report["succeeded"], report["failed"], report["skipped"]) == (7, 1, 6, 0)
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert [r["status"] for r in rows] == ["succeeded"] + ["failed"] * 6
    assert rows[1]["problem"]["type"].endswith("/unreachable")
    assert all(r["problem"]["type"].endswith(("/invalid-request", "/invalid-scene")) for r in rows[2:])
    assert "twice" in rows[3]["problem"]["detail"] and "fps" not in rows[3]["problem"]["detail"]
    assert json.loads((out / "a.json").read_text())["job_id"] == "a"
    assert calls == ["a", "b"]

    # a rerun skips what exists and runs what failed again
    assert main(["rearrange", "--batch", str(jobs), "-o", str(out)]) == 2
    again = json.loads(capsys.readouterr().out)
    assert (again["succeeded"], again["skipped"]) == (0, 1) and calls == ["a", "b", "b"]


def test_batch_arguments_are_checked(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    jobs = _jobs(tmp_path, [{"scene": "scenes/k.json", "instruction": "x"}])
    assert main(["rearrange", "--batch", str(jobs)]) == 2  # no -o DIR
    assert json.loads(capsys.readouterr().out)["type"].endswith("/invalid-request")
    assert main(["rearrange", "examples/kitchen_counter.json"]) == 2  # no instruction, no batch
    assert "INSTRUCTION" in json.loads(capsys.readouterr().out)["detail"]
    assert main(["rearrange", "--batch", str(tmp_path / "none.jsonl"), "-o", str(tmp_path / "o")]) == 2
    assert "cannot read" in json.loads(capsys.readouterr().out)["detail"]
