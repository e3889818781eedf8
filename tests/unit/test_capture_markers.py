"""Marker maps: the favor.marker-map/v1 format, the presets, and picking one for a capture."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from favor.capture.c3d import write_c3d
from favor.capture.landmarks import LANDMARKS
from favor.capture.markers import MarkerMapDocument, match_presets, parse_marker_map, presets, resolve_marker_map
from favor.capture.readers import read_capture
from favor.capture.types import MarkerCapture
from favor.errors import FavorError

pytestmark = pytest.mark.unit

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "c3d"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real captures not found at {DATA} (../shared/data)")

PIG = [
    "LFHD",
    "RFHD",
    "LBHD",
    "RBHD",
    "C7",
    "T10",
    "CLAV",
    "STRN",
    "RBAK",
    "LSHO",
    "LUPA",
    "LELB",
    "LFRM",
    "LWRA",
    "LWRB",
    "LFIN",
    "RSHO",
    "RUPA",
    "RELB",
    "RFRM",
    "RWRA",
    "RWRB",
    "RFIN",
    "LASI",
    "RASI",
    "LPSI",
    "RPSI",
    "LTHI",
    "LKNE",
    "LTIB",
    "LANK",
    "LHEE",
    "LTOE",
    "RTHI",
    "RKNE",
    "RTIB",
    "RANK",
    "RHEE",
    "RTOE",
]


def _capture(tmp_path: Path, labels: list[str]) -> MarkerCapture:
    pos = np.random.default_rng(0).uniform(0.0, 1.5, (12, len(labels), 3))
    write_c3d(tmp_path / "c.c3d", labels, pos, 100.0)
    cap = read_capture(tmp_path / "c.c3d")
    assert isinstance(cap, MarkerCapture)
    return cap


def test_presets_load_and_use_known_landmarks() -> None:
    maps = presets()
    assert set(maps) == {
        "vicon-plug-in-gait",
        "qualisys-full-body",
        "vicon-upper-body-right-arm",
        "lower-body-clusters",
        "cmu-41",
    }
    assert [len(maps[n].markers) for n in sorted(maps)] == [41, 26, 47, 40, 43]
    for marker_map in maps.values():
        assert all(m.landmark in LANDMARKS and 0 <= m.offset_m <= 0.05 for m in marker_map.markers)
    pig = maps["vicon-plug-in-gait"].by_label()
    assert set(label.lower() for label in PIG) <= set(pig)
    assert pig["lasi"].landmark == "left_asis" and pig["rhee"].landmark == "right_heel"


def test_auto_picks_plug_in_gait_and_ignores_unknown_labels(tmp_path: Path) -> None:
    labels = [f"Subject:{label.lower()}" for label in PIG] + ["Subject:EXTRA1", "wand:W1"]
    cap = _capture(tmp_path, labels)
    marker_map, used, warnings = resolve_marker_map(cap, "auto")
    assert marker_map.name == "vicon-plug-in-gait" and len(used) == len(PIG) == len(marker_map.markers)
    assert [cap.labels[i].lower() for i in used] == [m.label.lower() for m in marker_map.markers]
    assert any("vicon-plug-in-gait" in w and "39" in w for w in warnings)
    assert any("EXTRA1" in w and "wand:W1" in w for w in warnings)


def test_auto_tells_plug_in_gait_from_the_cmu_set(tmp_path: Path) -> None:
    cmu = [m.label for m in presets()["cmu-41"].markers]
    assert len(set(cmu) & set(PIG)) >= 30  # the two sets share most labels
    marker_map, used, _ = resolve_marker_map(_capture(tmp_path, cmu), "auto")
    assert marker_map.name == "cmu-41" and len(used) == 41
    marker_map, used, _ = resolve_marker_map(_capture(tmp_path, PIG), "auto")
    assert marker_map.name == "vicon-plug-in-gait" and len(used) == 39


def test_a_named_preset_a_file_and_an_inline_map(tmp_path: Path) -> None:
    cap = _capture(tmp_path, ["A1", "B1", "C1", "D1", "E1", "F1", "LASI"])
    landmarks = ["left_asis", "right_asis", "c7", "left_heel", "right_heel", "xiphoid"]
    markers = [
        {"label": lbl, "landmark": lm} for lbl, lm in zip(["a1", "b1", "c1", "d1", "e1", "f1"], landmarks, strict=True)
    ]
    inline = {"schema": "favor.marker-map/v1", "name": "lab", "description": "six", "markers": markers}
    marker_map, used, _ = resolve_marker_map(cap, inline)
    assert marker_map.name == "lab" and used == [0, 1, 2, 3, 4, 5]
    assert marker_map.markers[0].offset_m == pytest.approx(0.0095)
    (tmp_path / "lab.json").write_text(json.dumps(inline))
    from_file, used_file, _ = resolve_marker_map(cap, str(tmp_path / "lab.json"))
    assert from_file == marker_map and used_file == used
    with pytest.raises(FavorError) as err:  # a service never reads a path a client names
        resolve_marker_map(cap, str(tmp_path / "lab.json"), allow_paths=False)
    assert err.value.type == "unknown-marker-set" and "inline" in err.value.detail
    with pytest.raises(FavorError) as err:
        resolve_marker_map(cap, "Vicon-Plug-In-Gait")  # a preset by name, case-insensitive: only LASI matches
    assert err.value.type == "too-few-markers" and err.value.extra["matched"] == ["LASI"]


def test_unknown_marker_set_lists_the_closest_presets(tmp_path: Path) -> None:
    cap = _capture(tmp_path, ["Foo", "Bar", "Baz", "LASI", "RASI", "C7", "T10"])
    with pytest.raises(FavorError) as err:
        resolve_marker_map(cap, "auto")
    assert err.value.type == "unknown-marker-set" and err.value.status == 422
    closest = err.value.extra["closest"]
    assert closest[0] == {"preset": "vicon-plug-in-gait", "matched": 4, "markers": 40}
    assert "vicon-plug-in-gait (4/40)" in err.value.detail
    with pytest.raises(FavorError) as err:
        resolve_marker_map(cap, "no-such-preset")
    assert err.value.type == "unknown-marker-set" and "vicon-plug-in-gait" in err.value.detail


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"markers": [{"label": "A", "landmark": "left_asys"}]}, "left_asis"),
        ({"markers": [{"label": "A", "landmark": "c7"}, {"label": "a", "landmark": "t10"}]}, "twice"),
        ({"colour": "red"}, "colour"),
        ({"schema": "favor.marker-map/v2"}, "schema"),
        ({"markers": [{"label": "A", "landmark": "c7", "offset_m": -0.01}]}, "offset_m"),
    ],
)
def test_invalid_maps(change: dict, needle: str) -> None:
    doc = {"schema": "favor.marker-map/v1", "name": "bad", "markers": [{"label": "A", "landmark": "c7"}], **change}
    with pytest.raises(FavorError) as err:
        parse_marker_map(doc)
    assert err.value.type == "invalid-marker-map"
    assert needle in err.value.detail or any(needle in e.loc or needle in e.msg for e in err.value.errors)


def test_the_document_round_trips() -> None:
    marker_map = presets()["qualisys-full-body"]
    doc = MarkerMapDocument.model_validate(
        {"schema": "favor.marker-map/v1", "name": marker_map.name, "description": marker_map.description,
         "markers": [{"label": m.label, "landmark": m.landmark, "offset_m": m.offset_m} for m in marker_map.markers]}
    )  # fmt: skip
    assert doc.to_map() == marker_map


@needs_data
@pytest.mark.parametrize(
    ("name", "preset", "used", "ignored"),
    [
        ("ezc3d-Qualisys.c3d", "qualisys-full-body", 47, "L_WAND1"),
        ("ezc3d-Vicon.c3d", "vicon-upper-body-right-arm", 43, "boite:gauche_ext"),
        ("pyc3d-my-motion.c3d", "lower-body-clusters", 26, None),
    ],
)
def test_auto_detects_the_real_recordings(name: str, preset: str, used: int, ignored: str | None) -> None:
    cap = read_capture(DATA / name)
    assert isinstance(cap, MarkerCapture)
    marker_map, indices, warnings = resolve_marker_map(cap)
    assert marker_map.name == preset and len(indices) == used
    assert match_presets(cap)[1].matched <= 1  # no other preset comes close
    if ignored:
        assert any(ignored in w for w in warnings)
