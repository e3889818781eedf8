"""A capture through the whole stack with the real ingest worker: a small C3D written here with
ezc3d (Plug-in Gait labels on the body model's own surface landmarks, 3 mm noise), uploaded to
``POST /captures``, fitted by ``services.ingest`` (``favor.capture.ingest``), fetched back.

Skipped until the build has the whole ingest library (readers and marker maps included).
"""

from __future__ import annotations

import io
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from favor.capture.stage import library_present
from tests.integration.stack import Stack

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(not library_present(), reason="this build lacks the ingest library (readers, marker maps)"),
]

# Vicon Plug-in Gait full body, label -> the body-surface landmark it sits on
PLUG_IN_GAIT = {
    "LFHD": "left_head_front", "RFHD": "right_head_front", "LBHD": "left_head_back", "RBHD": "right_head_back",
    "C7": "c7", "T10": "t10", "CLAV": "jugular_notch", "STRN": "xiphoid", "RBAK": "right_scapula",
    "LSHO": "left_acromion", "RSHO": "right_acromion", "LUPA": "left_upper_arm", "RUPA": "right_upper_arm",
    "LELB": "left_elbow_lateral", "RELB": "right_elbow_lateral", "LFRM": "left_forearm", "RFRM": "right_forearm",
    "LWRA": "left_radial_styloid", "RWRA": "right_radial_styloid", "LWRB": "left_ulnar_styloid",
    "RWRB": "right_ulnar_styloid", "LFIN": "left_index_metacarpal", "RFIN": "right_index_metacarpal",
    "LASI": "left_asis", "RASI": "right_asis", "LPSI": "left_psis", "RPSI": "right_psis", "LTHI": "left_thigh",
    "RTHI": "right_thigh", "LKNE": "left_knee_lateral", "RKNE": "right_knee_lateral", "LTIB": "left_shank",
    "RTIB": "right_shank", "LANK": "left_malleolus_lateral", "RANK": "right_malleolus_lateral",
    "LHEE": "left_heel", "RHEE": "right_heel", "LTOE": "left_toe", "RTOE": "right_toe",
}  # fmt: skip
RATE, FRAMES = 50.0, 60


def write_c3d(path: Path) -> bytes:
    """A 1.2 s standing capture with a swinging right arm, markers in mm, z up, 3 mm noise."""
    import ezc3d
    import torch

    from favor.body import SMPLX_JOINT_NAMES, get_body_model, standing_at
    from favor.capture.landmarks import landmark_vertices

    body = get_body_model()
    p = standing_at(body, None, 0.0, 0.0, 0.0).index([0] * FRAMES).clone()
    t = torch.arange(FRAMES, dtype=torch.float32) / RATE
    p.body_pose[:, SMPLX_JOINT_NAMES.index("right_shoulder") - 1, 2] += 0.6 * torch.sin(2.0 * t)
    ids = landmark_vertices(body, list(PLUG_IN_GAIT.values()))
    with torch.no_grad():
        pts = body.forward_vertices(p, ids).vertices.double().numpy()  # (T, M, 3) metres, z up
    pts = pts + np.random.default_rng(7).normal(0.0, 0.003, pts.shape)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [RATE]
    c["parameters"]["POINT"]["LABELS"]["value"] = [f"Subject:{k}" for k in PLUG_IN_GAIT]
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    points = np.ones((4, len(PLUG_IN_GAIT), FRAMES))
    points[:3] = np.transpose(pts * 1000.0, (2, 1, 0))
    c["data"]["points"] = points
    c.write(str(path))
    return path.read_bytes()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    # the rearrange workers run fakes; the ingest worker runs the real stage
    s = Stack(
        Path(tmp_path_factory.mktemp("ingest-e2e")), FAVOR_STAGE_MODULES="tests.integration.fake_rearrange_plugin"
    )
    s.up()
    try:
        yield s
    finally:
        s.down()


def _seconds(stage: dict[str, Any]) -> float:
    from datetime import datetime

    start, end = (datetime.fromisoformat(stage[k].replace("Z", "+00:00")) for k in ("started_at", "finished_at"))
    return (end - start).total_seconds()


def test_a_c3d_is_ingested_by_the_real_worker(stack: Stack, tmp_path: Path, record_property: Any) -> None:
    data = write_c3d(tmp_path / "trial.c3d")
    # the worker imported the library and built the body model before it served
    assert "warmed up in" in stack.log("ingest-1")
    with stack.client(timeout=30) as c:
        files = {
            "file": ("trial.c3d", data, "application/octet-stream"),
            "options": (None, json.dumps({"fps": 30, "markers": "auto"}), "application/json"),
        }
        resp = c.post("/captures", files=files)
        assert resp.status_code == 202, resp.text
        acc: dict[str, Any] = resp.json()
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            st = c.get(acc["status_url"]).json()
            if st["status"] in ("succeeded", "failed"):
                break
            time.sleep(0.5)
        assert st["status"] == "succeeded", st
        record_property("ingest_stage_s", _seconds(st["job"]["stages"]["ingest"]))
        report = st["report"]
        assert report["schema"] == "favor.ingest-report/v1" and report["fps"] == 30
        assert report["frames"] == 36  # 1.18 s at 30 fps
        assert report["marker_rms_mm"] is not None and report["marker_rms_mm"] < 15
        seq = c.get(acc["sequence_url"])
        assert seq.status_code == 200 and seq.headers["content-type"] == "application/octet-stream"
        with np.load(io.BytesIO(seq.content), allow_pickle=False) as z:
            assert z["poses"].shape == (36, 165) and str(z["source"]) == "capture"
        motion = c.get(acc["motion_url"])
        assert motion.status_code == 200 and motion.json()["schema"] == "favor.motion/v1"

        bad = c.post("/captures", files={"file": ("junk.c3d", b"\x00" * 2048, "application/octet-stream")})
        assert bad.status_code == 202
        deadline = time.monotonic() + 60
        while (st := c.get(bad.json()["status_url"]).json())["status"] not in ("succeeded", "failed"):
            assert time.monotonic() < deadline
            time.sleep(0.2)
        assert st["status"] == "failed" and st["error"]["status"] == 422, st
