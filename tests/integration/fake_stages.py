"""Fake stage functions behind the real :mod:`favor.pipeline` interface, for service tests.

Importing this module registers nothing (tests compute reference outputs with these functions
in-process); workers get them only when told to, through
``FAVOR_<STAGE>_STAGE_MODULES=tests.integration.fake_stage_plugin``.
Outputs are deterministic in (request, seed, previous outputs), so a run disturbed by crashes must
give the same motion as an undisturbed one.  The instruction steers behaviour:

- ``slow=<seconds>``: every stage sleeps that long (to be killed mid-stage);
- ``poison=<stage>``: that stage kills its own process (a payload that crashes the worker);
- ``missing``: grounding raises ``object-not-found``;
- ``frames=<n>``: the motion has ``n`` frames (default 12; the benchmark asks for realistic sizes);
- ``wrap``: inbetween answers ``{"motion": <document>}``, as the library's stage does.

The fake ``ingest`` stage (:func:`fake_ingest`) reads a fake capture file (:data:`FAKE_CAPTURE`).
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from favor.errors import FavorError
from favor.pipeline import StageInput

if TYPE_CHECKING:
    from favor.pipeline import CaptureInput


def _knobs(inp: StageInput) -> dict[str, str]:
    return dict(re.findall(r"(\w+)=([\w.]+)", inp.instruction))


def _behave(stage: str, inp: StageInput) -> None:
    knobs = _knobs(inp)
    if knobs.get("poison") == stage:
        os._exit(3)
    if "slow" in knobs:
        time.sleep(float(knobs["slow"]))


def _digest(*parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def fake_grounding(inp: StageInput) -> dict[str, Any]:
    _behave("grounding", inp)
    if "missing" in inp.instruction.split():
        raise FavorError("object-not-found", "the instruction names nothing in the scene", 422, "Object not found")
    obj = next(o for o in inp.scene.objects if not o.static)
    target = [obj.position[0] + 0.1, obj.position[1], obj.position[2]]
    return {
        "program": f"locate('{obj.id}', 'on', 'table')",
        "steps": [
            {
                "object": obj.id,
                "relation": "on",
                "reference": "table",
                "region": None,
                "start_pose": {"position": obj.position, "rotation": obj.rotation},
                "target_pose": {"position": target, "rotation": obj.rotation},
            }
        ],
    }


def fake_keyframe(inp: StageInput) -> dict[str, Any]:
    _behave("keyframe", inp)
    rng = random.Random(f"{inp.options.seed}-{_digest(inp.previous['grounding'])}")
    return {"grasp_body_pose": [round(rng.uniform(-1, 1), 6) for _ in range(63)], "seed": inp.options.seed}


def _rows(rng: random.Random, n: int, width: int, scale: float) -> list[list[float]]:
    """``n`` rows of ``width`` full-precision floats: a random first row, then a cheap drift (a motion
    of hundreds of frames must not cost the fake more than the services it is meant to measure)."""
    first = [rng.uniform(-scale, scale) for _ in range(width)]
    return [[v + 1e-3 * i for v in first] for i in range(n)]


def fake_inbetween(inp: StageInput) -> dict[str, Any]:
    _behave("inbetween", inp)
    n = max(2, int(_knobs(inp).get("frames", "12").split(".")[0]))
    rng = random.Random(f"{inp.options.seed}-{_digest(inp.previous)}")
    step = inp.previous["grounding"]["steps"][0]
    a, b = step["start_pose"]["position"], step["target_pose"]["position"]
    track = [[a[k] + (b[k] - a[k]) * i / (n - 1) for k in range(3)] for i in range(n)]
    body_pose = (
        [[round(rng.uniform(-0.2, 0.2), 6) for _ in range(63)] for _ in range(n)] if n == 12 else _rows(rng, n, 63, 0.2)
    )
    hands = [[0.0] * 45] * n if n == 12 else _rows(rng, n, 45, 0.5)
    motion = {
        "schema": "favor.motion/v1",
        "job_id": inp.job_id,
        "fps": inp.options.fps,
        "num_frames": n,
        "frames": {
            "transl": [[0.0, -0.9, 0.0]] * n,
            "global_orient": [[1.5708, 0.0, 0.0]] * n,
            "body_pose": body_pose,
            "left_hand_pose": hands,
            "right_hand_pose": hands,
            "jaw_pose": [[0.0] * 3] * n,
            "leye_pose": [[0.0] * 3] * n,
            "reye_pose": [[0.0] * 3] * n,
        },
        "objects": {step["object"]: {"position": track, "rotation": [[1.0, 0.0, 0.0, 0.0]] * n}},
        "events": [
            {"frame": 3, "type": "grasp", "object": step["object"], "hand": "right"},
            {"frame": n - 2, "type": "release", "object": step["object"], "hand": "right"},
        ],
        "grounding": {"program": inp.previous["grounding"]["program"], "steps": inp.previous["grounding"]["steps"]},
        "metrics": {"keyframe_digest_len": len(inp.previous["keyframe"]["grasp_body_pose"])},
    }
    return {"motion": motion} if "wrap" in inp.instruction.split() else motion


FAKE_CAPTURE = b"FAKE-CAPTURE"
"""A fake capture file starts with this, then ``frames=<n>`` (and the instruction's knobs)."""


def fake_ingest(inp: CaptureInput) -> dict[str, Any]:
    """The ``ingest`` stage's interface with no fitting: the real frame check and output encoder
    (:mod:`favor.capture.stage`), a sequence of ``frames`` still frames; anything that is not a
    fake capture is the real stage's ``invalid-capture`` problem."""
    from favor.capture.stage import check_frames, stage_output
    from favor.capture.types import IngestResult
    from favor.dataset.sequence import SequenceRecord
    from favor.schemas.ingest import IngestReport

    check_frames(inp)
    if not inp.data.startswith(FAKE_CAPTURE):
        raise FavorError("invalid-capture", f"{inp.request.filename} is not a capture file", 422, "Invalid capture")
    knobs = dict(re.findall(rb"(\w+)=([\w.]+)", inp.data[:200]))
    if b"slow" in knobs:
        time.sleep(float(knobs[b"slow"]))
    opts = inp.request.options
    n = int(knobs.get(b"frames", b"10"))
    name = opts.name or inp.request.filename.rsplit(".", 1)[0]
    record = SequenceRecord(
        name=name,
        poses=np.zeros((n, 165), np.float32),
        trans=np.tile(np.array([0.0, 0.0, 0.9], np.float32), (n, 1)),
        betas=np.zeros(10, np.float32),
        fps=float(opts.fps),
        source="capture",
        instruction=opts.instruction or "",
    )
    report = IngestReport(
        sequence=name,
        frames=n,
        fps=float(opts.fps),
        preset="fake",
        markers_used=["LASI", "RASI"],
        missing_fraction=0.0,
        marker_rms_mm=1.5,
        marker_max_mm=3.0,
        events=[],
        objects=[],
        warnings=[f"sha256 {inp.request.sha256[:12]}"],
    )
    motion = {
        "schema": "favor.motion/v1",
        "job_id": inp.job_id,
        "fps": opts.fps,
        "num_frames": n,
        "frames": {"transl": record.trans.tolist(), "body_pose": [[0.0] * 63] * n},
        "objects": {},
        "events": [],
    }
    return stage_output(IngestResult(report, record, motion))


FAKES = {"grounding": fake_grounding, "keyframe": fake_keyframe, "inbetween": fake_inbetween, "ingest": fake_ingest}


def reference(body: dict[str, Any], job_id: str | None = None) -> dict[str, dict[str, Any]]:
    """Outputs of an undisturbed in-process run of the fakes (what the services must match)."""
    from favor.schemas.validate import request_from_obj

    inp = StageInput.from_request(request_from_obj(body), job_id)
    for name in ("grounding", "keyframe", "inbetween"):
        inp.previous[name] = FAKES[name](inp)
    return inp.previous
