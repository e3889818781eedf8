"""Detector registry, box helpers and the `scene-labels` backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from favor.errors import FavorError
from favor.grounding.detect import (
    Detection2D,
    DetectionQuery,
    Detector,
    DetectSettings,
    box_iou,
    create_detector,
    detector_names,
    mask_box,
    nms,
    register_detector,
    resolve_backend,
)
from favor.grounding.detect_labels import SceneLabelDetector
from favor.grounding.render import RenderSettings, render_views
from favor.schemas.validate import load_scene

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def kitchen_views():
    scene = load_scene(EXAMPLES / "kitchen_counter.json")
    try:
        return scene, render_views(scene, RenderSettings(resolution=192, color=False))
    except FavorError as e:  # pragma: no cover - machines without Mesa EGL
        pytest.skip(f"no off-screen renderer here: {e}")


def test_registry_lists_both_backends_and_defaults_to_scene_labels() -> None:
    assert {"owlvit", "scene-labels"} <= set(detector_names())
    assert resolve_backend(DetectSettings()) == "scene-labels"
    assert resolve_backend(DetectSettings(owlvit_model=Path("m.onnx"))) == "owlvit"
    assert isinstance(create_detector(DetectSettings()), SceneLabelDetector)


def test_invalid_backend_names_the_valid_choices() -> None:
    with pytest.raises(ValidationError) as e:
        DetectSettings(backend="yolo")  # type: ignore[arg-type]
    assert "scene-labels" in str(e.value) and "owlvit" in str(e.value)


def test_configured_owlvit_without_a_model_file_is_an_error_not_a_fallback(tmp_path: Path) -> None:
    with pytest.raises(FavorError) as e:
        create_detector(DetectSettings(backend="owlvit", owlvit_model=tmp_path / "missing.onnx"))
    assert e.value.type == "detector-unavailable" and "missing.onnx" in e.value.detail
    with pytest.raises(FavorError) as e:
        create_detector(DetectSettings(backend="owlvit"))
    assert "FAVOR_DETECT_OWLVIT_MODEL" in e.value.detail


def test_register_a_custom_backend() -> None:
    class Nothing(Detector):
        name = "nothing"

        def detect(self, views, queries):  # type: ignore[no-untyped-def]
            return []

    register_detector("nothing-test", lambda s: Nothing())
    assert "nothing-test" in detector_names()


def test_box_iou_and_nms() -> None:
    a = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]], dtype=float)
    iou = box_iou(a, a)
    np.testing.assert_allclose(np.diag(iou), 1.0)
    assert iou[0, 1] == pytest.approx(50 / 150)
    assert iou[0, 2] == 0.0
    keep = nms(a, np.array([0.9, 0.8, 0.7]), iou_threshold=0.3)
    assert keep.tolist() == [0, 2]  # the second overlaps the first by 1/3 > 0.3
    keep = nms(a, np.array([0.9, 0.8, 0.7]), iou_threshold=0.5)
    assert keep.tolist() == [0, 1, 2]


def test_mask_box_is_tight_in_pixel_edges() -> None:
    m = np.zeros((10, 12), dtype=bool)
    m[2:5, 3:9] = True
    np.testing.assert_array_equal(mask_box(m), [3, 2, 9, 5])
    assert mask_box(np.zeros((4, 4), dtype=bool)) is None


def test_scene_labels_boxes_are_the_masks_of_the_matched_objects(kitchen_views) -> None:
    _, views = kitchen_views
    queries = [
        DetectionQuery("wine bottle", "wine_bottle"),
        DetectionQuery("rack", "rack"),
        DetectionQuery("unicorn", None),
    ]
    dets = SceneLabelDetector().detect(views, queries)
    assert {d.query_index for d in dets} == {0, 1}  # the unmatched query finds nothing
    for d in dets:
        assert isinstance(d, Detection2D) and d.mask is not None
        v = views[d.view_index]
        np.testing.assert_array_equal(d.mask, v.mask(d.object_id))
        np.testing.assert_array_equal(d.box_xyxy, mask_box(d.mask))
        assert 0.0 < d.score <= 1.0
    # the bottle stands free on the counter: every view sees it
    assert len([d for d in dets if d.query_index == 0]) == len(views)


def test_scene_labels_skips_views_where_the_object_is_hidden(kitchen_views) -> None:
    _, views = kitchen_views
    det = SceneLabelDetector(DetectSettings(min_mask_pixels=10**9))
    assert det.detect(views, [DetectionQuery("mug", "mug")]) == []
