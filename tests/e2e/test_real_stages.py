"""The real stages behind the gateway: a stack whose grounding, keyframe, in-between and ingest
workers run the library's own stage functions (no fake plugged in), the way ``make up`` runs them.

- an example scene (examples/office_desk.json, "put the cup on the desk": the cheapest example that
  runs every stage, ~3 s of compute warm) goes through ``POST /rearrange``; every stage's output and
  the motion must equal an in-process run of :func:`favor.pipeline.run_all` on the same request, and
  the motion must be real (frames, grasp and release of the cup, the bounds of
  :mod:`favor.motion.bounds` met);
- a real C3D (``../shared/data/c3d/ezc3d-Qualisys.c3d``, skipped when the folder is absent) goes
  through ``POST /captures`` to the real ingest worker; report, sequence and motion must equal the
  in-process ``ingest`` stage's;
- kill -9 of the keyframe and of the in-between worker while it computes that job: the restarted
  replica takes the entry back, the job completes exactly once, and its motion equals the
  undisturbed run's.

The stages are deterministic for a fixed request and seed except for wall-clock provenance: the
milliseconds each keyframe and the in-betweening took (``generator.keyframes[].ms``,
``generator.inbetween.ms``) and the keyframe stage's ``metrics.keyframe_seconds_max``.  Those are
compared for presence only (:func:`tests.integration.payloads.comparable`); everything else must be equal to the bit.

Each worker is told to refuse to start without the capabilities its stage uses
(``FAVOR_<STAGE>_REQUIRE``: renderer and embeddings for grounding, the body model for the others),
so a worker that cannot render or load a model fails this test instead of quietly running without.
Set ``FAVOR_TEST_DATA_DIR`` to use a data folder other than ``../shared/data``.
"""

from __future__ import annotations

import base64
import copy
import hashlib
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.integration.ledger import assert_exactly_once, ledger
from tests.integration.payloads import EXAMPLE, as_json, comparable, example_body, torch_threads
from tests.integration.stack import ROOT, Stack

pytestmark = [pytest.mark.e2e, pytest.mark.slow, pytest.mark.timeout(600)]

SCENE_FILE = ROOT / "examples" / f"{EXAMPLE[0]}.json"
DATA = Path(os.environ.get("FAVOR_TEST_DATA_DIR") or ROOT.parent / "shared" / "data") / "c3d"
CAPTURE = DATA / "ezc3d-Qualisys.c3d"
CAPTURE_OPTIONS = {"fps": 30, "markers": "auto"}

REQUIRE = {
    "FAVOR_GROUNDING_REQUIRE": "renderer,embeddings",
    "FAVOR_KEYFRAME_REQUIRE": "body_model",
    "FAVOR_INBETWEEN_REQUIRE": "body_model",
    "FAVOR_INGEST_REQUIRE": "body_model",
}
WORKER_THREADS = 1
"""Torch threads of each worker (docker-compose.yml's OMP_NUM_THREADS); the in-process run uses the same."""


def request_body() -> dict[str, Any]:
    return example_body(seed=5)


def assert_timed(motion: dict[str, Any]) -> None:
    """The wall-clock fields :func:`comparable` drops are there (dropping them hides nothing else)."""
    gen = motion["generator"]
    assert gen["keyframes"] and all(k["ms"] > 0 for k in gen["keyframes"]), gen
    assert gen["inbetween"]["ms"] > 0, gen


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    # the stages this build has: no plug-in
    s = Stack(Path(tmp_path_factory.mktemp("real-stages")), environ={"FAVOR_STAGE_MODULES": "", **REQUIRE})
    s.up()
    try:
        yield s
    finally:
        s.down()


@pytest.fixture(scope="module")
def in_process() -> dict[str, dict[str, Any]]:
    """Every rearrange stage's output, run in this process on the same request (no services)."""
    from favor import pipeline
    from favor.schemas.validate import request_from_obj

    assert pipeline.stage_names() == pipeline.ORDER, "this build lacks a rearrange stage"
    with torch_threads(WORKER_THREADS):
        out = pipeline.run_all(pipeline.StageInput.from_request(request_from_obj(request_body())))
    return as_json(out)


def run_job(stack: Stack, kill: str | None = None) -> dict[str, Any]:
    """One job of :func:`request_body` through the gateway; with ``kill``, that stage's worker is
    killed (SIGKILL) while it computes the job.  Returns status, outputs, motion and the kill's pid."""
    b = request_body()
    with stack.client(timeout=30) as c:
        job = stack.submit(c, copy.deepcopy(b))
        killed = None
        if kill:
            stack.wait_stage_running(c, job["job_id"], kill, timeout=180)
            killed = stack.kill(kill)
            stack.wait_restarted(kill, killed, timeout=120)
        st = stack.wait_done(c, job["job_id"], timeout=300)
        assert st["status"] == "succeeded", st
        outputs = {s: c.get(f"/jobs/{job['job_id']}/outputs/{s}").json() for s in st["stages"]}
        resp = c.get(job["motion_url"])
        assert resp.status_code == 200, resp.text
        return {"job": job, "status": st, "outputs": outputs, "motion": resp.json(), "killed": killed}


@pytest.fixture(scope="module")
def undisturbed(stack: Stack) -> dict[str, Any]:
    return run_job(stack)


def test_the_real_workers_run_the_example_as_the_library_does_in_process(
    stack: Stack, undisturbed: dict[str, Any], in_process: dict[str, dict[str, Any]]
) -> None:
    from favor.motion.bounds import CHECKS, check_motion
    from favor.schemas.validate import load_scene, motion_from_obj

    for name in ("grounding-1", "keyframe-1", "inbetween-1"):
        log = stack.log(name)
        assert "registered by configuration" not in log, f"{name} runs plugged-in stages:\n{log[-2000:]}"
    st = undisturbed["status"]
    assert list(st["stages"]) == ["grounding", "keyframe", "inbetween"]
    assert all(s["attempts"] == 1 for s in st["stages"].values()), st

    # real content: a validated motion of the cup's grasp and release within the product's bounds
    doc = undisturbed["motion"]
    motion = motion_from_obj(doc)
    assert motion.job_id == undisturbed["job"]["job_id"]
    assert motion.num_frames > 60 and len(motion.frames.body_pose) == motion.num_frames
    assert [(e.type, e.object) for e in motion.events] == [("grasp", "cup"), ("release", "cup")]
    assert set(motion.objects) == {"cup"}
    assert motion.grounding is not None and motion.grounding.steps[0].reference == "desk"
    report = check_motion(load_scene(SCENE_FILE), motion, base_dir=SCENE_FILE.parent)
    assert set(report) == set(CHECKS)
    failed = {k: v["reason"] for k, v in report.items() if not v["passed"]}
    assert not failed, failed
    assert_timed(doc)

    # and the same, output by output, as the stages called in-process
    for stage in ("grounding", "keyframe", "inbetween"):
        assert comparable(undisturbed["outputs"][stage]) == comparable(in_process[stage]), stage
    want = in_process["inbetween"].get("motion", in_process["inbetween"])
    assert comparable(doc) == comparable(want)
    assert_exactly_once(ledger(stack, [undisturbed["job"]["job_id"]]))


@pytest.mark.skipif(not CAPTURE.is_file(), reason=f"real captures not found at {DATA} (../shared/data)")
def test_a_real_c3d_through_the_real_ingest_worker_matches_the_in_process_stage(stack: Stack) -> None:
    from favor import pipeline
    from favor.schemas.captures import capture_request_from_obj

    data = CAPTURE.read_bytes()
    with stack.client(timeout=60) as c:
        files: dict[str, Any] = {
            "file": (CAPTURE.name, data, "application/octet-stream"),
            "options": (None, json.dumps(CAPTURE_OPTIONS), "application/json"),
        }
        resp = c.post("/captures", files=files)
        assert resp.status_code == 202, resp.text
        acc = resp.json()
        deadline = time.monotonic() + 300
        while (st := c.get(acc["status_url"]).json())["status"] not in ("succeeded", "failed"):
            assert time.monotonic() < deadline, st
            time.sleep(0.5)
        assert st["status"] == "succeeded", st
        sequence = c.get(acc["sequence_url"])
        motion = c.get(acc["motion_url"])
    assert sequence.status_code == 200 and motion.status_code == 200

    digest = hashlib.sha256(data).hexdigest()
    request = capture_request_from_obj(
        {"filename": CAPTURE.name, "size": len(data), "sha256": digest, "options": CAPTURE_OPTIONS}
    )
    with torch_threads(WORKER_THREADS):
        want = as_json(pipeline.get_stage("ingest")(pipeline.CaptureInput(request, data)))
    report = st["report"]
    assert report["preset"] == "qualisys-full-body" and report["frames"] > 30
    assert report["marker_rms_mm"] is not None and report["marker_rms_mm"] < 30
    assert report == want["report"]
    assert sequence.content == base64.b64decode(want["sequence"]["data"])
    assert comparable(motion.json()) == comparable(want["motion"])


@pytest.mark.parametrize("stage", ["keyframe", "inbetween"])
def test_kill_9_of_a_real_worker_mid_stage_completes_once_with_the_undisturbed_motion(
    stack: Stack, undisturbed: dict[str, Any], stage: str
) -> None:
    run = run_job(stack, kill=stage)
    st = run["status"]
    # the killed attempt never committed: the restarted replica ran the stage again, once
    assert st["stages"][stage]["attempts"] == 2, st
    assert all(s["attempts"] == 1 for name, s in st["stages"].items() if name != stage), st
    assert run["killed"] != stack.pid(stage)
    assert_exactly_once(ledger(stack, [run["job"]["job_id"]]))
    assert_timed(run["motion"])
    assert comparable(run["motion"]) == comparable(undisturbed["motion"])
    for name in ("grounding", "keyframe", "inbetween"):
        assert comparable(run["outputs"][name]) == comparable(undisturbed["outputs"][name]), name
