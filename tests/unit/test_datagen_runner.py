"""The generator's batch run: resumption, (seed, index) determinism, failures counted and never fatal.

The keyframe and in-between stages are replaced by a fake behind the ``Stages`` interface (a
3-frame motion from the grounding's poses) and the quality checks by a pass-through, so these
tests exercise the runner, the real scene generator and the real grounding, not the optimizers.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from favor.body import BodyParams
from favor.datagen.runner import FAILURES_FILE, generate
from favor.datagen.sample import PipelineStages, SampleConfig, generate_sample, sample_name, sample_path
from favor.dataset.sequence import read_sequence
from favor.errors import FavorError
from favor.motion.examples import keyframe_document
from favor.pipeline import StageInput
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit


class FakeStages:
    """Real grounding; keyframe/inbetween faked; ``fail`` maps a sample name to the exception to raise."""

    def __init__(self, fail: dict[str, Exception] | None = None) -> None:
        self.real = PipelineStages()
        self.fail = fail or {}
        self.calls: list[tuple[str, str | None]] = []

    def run(self, name: str, inp: StageInput) -> dict[str, Any]:
        self.calls.append((name, inp.job_id))
        if name == "grounding":
            return self.real.run(name, inp)
        if name == "keyframe" and inp.job_id in self.fail:
            raise self.fail[inp.job_id]
        grounding = inp.previous["grounding"]["grounding"]
        oid = grounding["steps"][0]["object"]
        doc = keyframe_document([BodyParams.zeros(1)] * 3, grounding, [(oid, "right")])
        return {"motion": doc.dump()}


def _pass_checks(scene: Any, motion: Any) -> dict[str, dict[str, Any]]:
    return {"fake": {"passed": True, "reason": None}}


def _config(stages: FakeStages) -> SampleConfig:
    return SampleConfig(stages=stages, checker=_pass_checks)


def _state(out: Path) -> dict[str, tuple[int, bytes]]:
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(out.rglob("shard-*/*"))}


def test_rerun_to_a_larger_count_skips_what_exists(tmp_path):
    first = generate(tmp_path, 2, seed=4, jobs=1, config=_config(FakeStages()), progress=False)
    assert first.generated + first.failed == 2
    before = _state(tmp_path)
    stages = FakeStages()
    second = generate(tmp_path, 3, seed=4, jobs=1, config=_config(stages), progress=False)
    assert second.existing == first.generated and second.skipped_failed == first.failed
    assert second.generated + second.failed == 1
    assert {job for _, job in stages.calls} == {sample_name(4, 2)}  # only the new sample ran
    after = _state(tmp_path)
    assert {k: after[k] for k in before} == before  # the first files untouched
    summary = json.loads((tmp_path / "generate.json").read_text())
    assert summary["count"] == 3 and summary["seed"] == 4
    for path in tmp_path.rglob("shard-*/*.npz"):
        rec = read_sequence(path)
        assert rec.source == "synthetic" and rec.instruction and rec.scene and rec.generator["seed"] == 4
        Scene.model_validate_json(path.with_suffix(".scene.json").read_text())  # every scene validates


def test_a_sample_depends_only_on_seed_and_index(tmp_path):
    a = generate_sample(9, 1, tmp_path / "a", _config(FakeStages()))
    b = generate_sample(9, 1, tmp_path / "b", _config(FakeStages()))
    assert (a.ok, a.problem, a.relation) == (b.ok, b.problem, b.relation)
    if a.ok:
        pa, pb = sample_path(tmp_path / "a", 9, 1), sample_path(tmp_path / "b", 9, 1)
        assert pa.with_suffix(".scene.json").read_text() == pb.with_suffix(".scene.json").read_text()
        assert read_sequence(pa).instruction == read_sequence(pb).instruction


def test_failures_are_counted_logged_and_not_fatal(tmp_path):
    fail = {
        sample_name(0, 0): FavorError("injected-failure", "the fake keyframe stage refused"),
        sample_name(0, 1): RuntimeError("a bug deep in a stage"),
    }
    stages = FakeStages(fail)
    summary = generate(tmp_path, 3, seed=0, jobs=1, config=_config(stages), progress=False)
    lines = [json.loads(x) for x in (tmp_path / FAILURES_FILE).read_text().splitlines()]
    reached = {job for name, job in stages.calls if name == "keyframe"}
    injected = {"injected-failure": sample_name(0, 0), "internal-error": sample_name(0, 1)}
    for problem, name in injected.items():
        if name in reached:  # the scene and grounding got that far
            assert summary.problems.get(problem) == 1
            assert any(x["problem"] == problem and x["name"] == name and x["seed"] == 0 for x in lines)
    assert summary.failed == len(lines) and summary.generated + summary.failed == 3
    assert reached, "no sample reached the keyframe stage"
    again = generate(tmp_path, 3, seed=0, jobs=1, config=_config(FakeStages()), progress=False)
    assert again.skipped_failed == summary.failed and again.generated == 0 and again.failed == 0


@pytest.mark.slow
def test_two_workers_write_what_one_writes(tmp_path):
    """``--jobs 2`` (spawned workers) and ``--jobs 1`` make the same files for the same seed."""
    one = generate(tmp_path / "one", 3, seed=2, jobs=1, config=_config(FakeStages()), progress=False)
    two = generate(tmp_path / "two", 3, seed=2, jobs=2, config=_config(FakeStages()), progress=False)
    assert (one.generated, one.failed, one.problems) == (two.generated, two.failed, two.problems)
    a = {p.relative_to(tmp_path / "one"): p.read_bytes() for p in (tmp_path / "one").rglob("shard-*/*.scene.json")}
    b = {p.relative_to(tmp_path / "two"): p.read_bytes() for p in (tmp_path / "two").rglob("shard-*/*.scene.json")}
    assert a == b and len(a) == one.generated
    for rel in a:
        npz = rel.with_name(rel.name.replace(".scene.json", ".npz"))
        ra, rb = read_sequence(tmp_path / "one" / npz), read_sequence(tmp_path / "two" / npz)
        assert ra.instruction == rb.instruction and (ra.poses == rb.poses).all()


@pytest.mark.slow
def test_one_real_sample_through_the_whole_pipeline(tmp_path):
    """The real stages and the real quality checks on one sample (slow: the keyframe optimizer)."""
    from favor.schemas.validate import load_scene

    res = generate_sample(0, 1, tmp_path)
    assert res.ok, (res.problem, res.detail)
    path = sample_path(tmp_path, 0, 1)
    rec = read_sequence(path)
    assert rec.num_frames > 30 and 0 <= rec.grasp_frame < rec.release_frame < rec.num_frames
    assert rec.grounding["steps"][0]["relation"] == res.relation and rec.object_id in rec.object_ids
    assert load_scene(path.with_suffix(".scene.json")).objects[0].id == "support"
    assert set(res.seconds) == {"scene", "grounding", "clutter", "keyframe", "inbetween", "checks", "write"}


def test_bad_arguments_are_problems(tmp_path):
    for kwargs in ({"count": 0}, {"count": 2, "jobs": 0}, {"count": 2, "seed": -1}):
        with pytest.raises(FavorError) as e:
            generate(tmp_path, progress=False, **kwargs)
        assert e.value.type == "invalid-request"


@pytest.mark.parametrize("argv", [["--count", "0"], ["--count", "2", "--fps", "500"], ["--count", "2", "--jobs", "0"]])
def test_cli_bad_arguments_exit_2_with_a_problem(tmp_path, capsys, argv):
    from favor.cli import main

    assert main(["data", "generate", *argv, "-o", str(tmp_path / "out"), "--quiet"]) == 2
    assert json.loads(capsys.readouterr().out)["type"].endswith("invalid-request")
    assert not list((tmp_path).rglob("*.npz"))
