"""`make demo` (scripts/demo_stack.py): the stack starts, the example job runs, results are saved,
and everything the script started is stopped again — also when it is interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from favor import pipeline
from favor.schemas.validate import motion_from_obj
from tests.integration.stack import ROOT, wait_for

pytestmark = pytest.mark.e2e

DEMO = ROOT / "scripts" / "demo_stack.py"
FAKES = {"FAVOR_STAGE_MODULES": "tests.integration.fake_stage_plugin", "FAVOR_STAGES": "grounding,keyframe,inbetween"}


def demo_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FAVOR_")}
    return {**env, "PYTHONPATH": str(ROOT), **extra}


def nothing_left_running(run_dir: Path) -> None:
    """The stack did run from this folder, and no pid file (supervisor's or replica's) is left."""
    assert (run_dir / "logs" / "gateway-1.log").exists()
    assert not list(run_dir.glob("*.pid")), sorted(p.name for p in run_dir.glob("*.pid"))


def test_demo_runs_the_example_through_the_stack_and_saves_the_motion(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, str(DEMO), "--out", str(out), "--timeout", "60"],
        cwd=ROOT,
        env=demo_env(**FAKES),
        capture_output=True,
        text=True,
        timeout=110,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for stage in ("grounding", "keyframe", "inbetween"):
        assert f"{stage:<10} succeeded" in proc.stdout  # followed over SSE, one line per change
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "succeeded" and summary["stages_run"] == ["grounding", "keyframe", "inbetween"]
    assert summary["instruction"] == "please put the wine bottle on top of the rack"
    assert set(summary["files"]) == {
        "status.json",
        "events.jsonl",
        "grounding.json",
        "keyframe.json",
        "motion.json",
        "motion.glb",
        "summary.json",
    }
    assert (out / "motion.glb").read_bytes()[:4] == b"glTF"
    assert summary["viewer"].endswith(f"/viewer?job={summary['job_id']}") and "viewer: http://" in proc.stdout
    motion = motion_from_obj(json.loads((out / "motion.json").read_text()))
    assert motion.job_id == summary["job_id"] and [e.type for e in motion.events] == ["grasp", "release"]
    assert json.loads((out / "grounding.json").read_text())["steps"][0]["object"] == "wine_bottle"
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert events[0]["status"] == "queued" and events[-1]["status"] == "succeeded"
    assert json.loads((out / "status.json").read_text()) == {
        k: v for k, v in events[-1].items() if k not in ("id", "t_s")
    }
    assert f"files in {out}/" in proc.stdout
    nothing_left_running(out / "run")


def test_ctrl_c_stops_everything_the_demo_started(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.Popen(
        [sys.executable, str(DEMO), "--out", str(out), "--instruction", "slow=30 put the wine bottle on the rack"],
        cwd=ROOT,
        env=demo_env(**FAKES),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        lines: list[str] = []

        def running() -> bool:
            line = proc.stdout.readline() if proc.stdout else ""
            lines.append(line)
            return "grounding  running" in line or proc.poll() is not None

        wait_for(running, 90, "the job to start", poll=0)
        pids = [int(p.read_text()) for p in (out / "run").glob("*-*.pid")]
        assert len(pids) >= 4, lines
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, "".join(lines) + rest
    assert "interrupted: stopping the stack" in rest
    assert time.monotonic() - t0 < 60
    nothing_left_running(out / "run")
    assert not [pid for pid in pids if alive(pid)]


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.skipif(not pipeline.stage_names(), reason="this build has no pipeline stage")
def test_demo_with_the_stages_this_build_has(tmp_path: Path) -> None:
    """The real science, whichever stages exist: the last one's result is saved."""
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, str(DEMO), "--out", str(out), "--timeout", "600"],
        cwd=ROOT,
        env=demo_env(),
        capture_output=True,
        text=True,
        timeout=840,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    stages = list(pipeline.stage_names())
    assert summary["stages_run"] == stages
    assert summary["stages_missing_in_this_build"] == [s for s in pipeline.ORDER if s not in stages]
    if stages[-1] == "inbetween":
        motion = motion_from_obj(json.loads((out / "motion.json").read_text()))
        assert motion.num_frames > 3 and "wine_bottle" in motion.objects
        assert [e.type for e in motion.events] == ["grasp", "release"]
    else:
        assert (out / f"{stages[-1]}.json").exists() and summary["motion"] is None
    nothing_left_running(out / "run")
