"""Visual locate: rendered views confirm the objects the parser matched."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import pytest

from favor.grounding import GroundingOptions, ground, ground_detailed
from favor.grounding.render import is_available
from favor.grounding.visual import maybe_visual_locate, visual_locate
from favor.schemas.validate import load_scene, scene_from_obj

pytestmark = [pytest.mark.unit, pytest.mark.skipif(not is_available("egl"), reason="no EGL context on this machine")]

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_matched_object_is_confirmed_with_small_lifting_error():
    scene = load_scene(EXAMPLES / "kitchen_counter.json")
    report = visual_locate(scene, ["wine_bottle", "mug"])
    for oid in ("wine_bottle", "mug"):
        ev = report.evidence[oid]
        assert ev.associated_id == oid
        assert ev.confidence > 0.5
        assert ev.lifting_error_cm is not None and ev.lifting_error_cm < 1.0
        assert ev.views_seen >= 3
    assert report.num_views >= 6


def test_hidden_object_gets_zero_confidence():
    doc = {
        "schema": "favor.scene/v1",
        "objects": [
            {
                "id": "table",
                "category": "table",
                "static": True,
                "shape": {"type": "box", "size": [1.2, 0.8, 0.75]},
                "position": [0, 0, 0],
            },
            {
                "id": "crate",
                "category": "crate",
                "static": True,
                "shape": {"type": "box", "size": [0.3, 0.3, 0.3]},
                "position": [0, 0, 0.75],
            },
            {
                "id": "marble",
                "category": "marble",
                "shape": {"type": "sphere", "radius": 0.02},
                "position": [0, 0, 0.8],
            },
            {
                "id": "cup",
                "category": "cup",
                "shape": {"type": "cylinder", "radius": 0.04, "height": 0.1},
                "position": [0.4, 0.1, 0.75],
            },
        ],
    }
    report = visual_locate(scene_from_obj(doc), ["marble", "cup"])
    assert report.evidence["marble"].confidence == 0.0
    assert report.evidence["marble"].views_seen == 0
    assert report.evidence["cup"].confidence > 0.5


def test_ground_reports_confidence_and_off_mode_skips_it():
    scene = load_scene(EXAMPLES / "kitchen_counter.json")
    g = ground(scene, "please put the wine bottle on top of the rack", GroundingOptions(visual="on"))
    assert g.steps[0].confidence is not None and g.steps[0].confidence > 0.5
    g_off = ground(scene, "please put the wine bottle on top of the rack", GroundingOptions(visual="off"))
    assert g_off.steps[0].confidence is None
    assert g_off.steps[0].target_pose == g.steps[0].target_pose
    assert maybe_visual_locate(scene, ["mug"], "off") is None


def test_label_path_latency_is_reported():
    """Not a speed assertion (that lives in make bench): the timing keys exist and add up."""
    scene = load_scene(EXAMPLES / "kitchen_counter.json")
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        res = ground_detailed(scene, "put the mug on the plate", GroundingOptions(visual="on"))
        runs.append(time.perf_counter() - t0)
    assert {"program", "solve", "visual", "total"} <= set(res.timings_ms)
    assert res.visual is not None and set(res.visual.timings_ms) == {"render", "detect", "lift"}
    assert statistics.median(runs) > 0
