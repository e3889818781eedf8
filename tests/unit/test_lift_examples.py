"""Lifting against scene truth on every example scene (render → scene-labels → multi-view lift)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from favor.errors import FavorError
from favor.grounding.detect import DetectionQuery
from favor.grounding.detect_labels import SceneLabelDetector
from favor.grounding.lift import associate, lift_detections, object_box
from favor.grounding.render import RenderSettings, render_views
from favor.schemas.validate import load_scene

pytestmark = pytest.mark.unit

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.json"))
# kitchen_counter's plate reaches 2 cm under the rack, so part of it is never visible
MASK_TOL_CM = 1.5
BOX_TOL_CM = 3.0


def _lift(path: Path, *, masks: bool):
    scene = load_scene(path)
    try:
        views = render_views(scene, RenderSettings(resolution=256, color=False))
    except FavorError as e:  # pragma: no cover - machines without Mesa EGL
        pytest.skip(f"no off-screen renderer here: {e}")
    support = views[0].support_id
    objs = [o for o in scene.objects if o.id != support]
    queries = [DetectionQuery(o.category, o.id) for o in objs]
    dets = SceneLabelDetector().detect(views, queries)
    if not masks:  # what a box-only detector (OWL-ViT) hands over, with perfect boxes
        dets = [dataclasses.replace(d, mask=None) for d in dets]
    return scene, objs, lift_detections(views, dets)


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_mask_lifting_matches_scene_truth(path: Path) -> None:
    scene, objs, lifted = _lift(path, masks=True)
    for qi, obj in enumerate(objs):
        assert qi in lifted, f"{obj.id} was not lifted"
        truth = object_box(obj)
        err_cm = float(np.linalg.norm(lifted[qi].box.center - truth.center)) * 100
        assert err_cm < MASK_TOL_CM, (obj.id, err_cm)
        if not obj.static:
            assert associate(lifted[qi], scene)[0].object_id == obj.id
            assert lifted[qi].confidence > 0.5


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_box_only_lifting_carves_out_neighbours(path: Path) -> None:
    scene, objs, lifted = _lift(path, masks=False)
    for qi, obj in enumerate(objs):
        if obj.static:
            continue  # furniture boxes include whatever stands on it; only movable objects are asked for
        truth = object_box(obj)
        err_cm = float(np.linalg.norm(lifted[qi].box.center - truth.center)) * 100
        assert err_cm < BOX_TOL_CM, (obj.id, err_cm)
        assert associate(lifted[qi], scene)[0].object_id == obj.id
