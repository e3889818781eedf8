"""``scene-labels``: 2D detections read off the renderer's instance masks.

When the parser has matched a query to a described scene object, the renderer
already knows which pixels show that object in each view.  This backend turns
those pixels into a box (tight around the visible mask) and hands the mask on,
so lifting can back-project exactly the object's pixels.  A query with no
matched object id, or an object hidden in a view (fewer than
``min_mask_pixels`` visible pixels), yields no detection there.

Score: 1.0 where the object is fully visible, lower when it is cut by the image
border (share of its mask pixels not touching the border), so the lifting's
confidence reflects truncated views.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from favor.grounding.detect import Detection2D, DetectionQuery, Detector, DetectSettings, mask_box

if TYPE_CHECKING:
    from favor.grounding.render import View


class SceneLabelDetector(Detector):
    name: ClassVar[str] = "scene-labels"
    needs_color: ClassVar[bool] = False

    def __init__(self, settings: DetectSettings | None = None) -> None:
        self.settings = settings or DetectSettings()

    def detect(self, views: Sequence[View], queries: Sequence[DetectionQuery]) -> list[Detection2D]:
        out: list[Detection2D] = []
        for v in views:
            index = {oid: k for k, oid in enumerate(v.object_ids)}
            for qi, q in enumerate(queries):
                if q.object_id is None or q.object_id not in index:
                    continue
                mask = v.instance == index[q.object_id]
                n = int(mask.sum())
                if n < self.settings.min_mask_pixels:
                    continue
                box = mask_box(mask)
                if box is None:
                    continue
                out.append(Detection2D(v.index, qi, box, _border_score(mask, n), mask, q.object_id))
        return out


def _border_score(mask: np.ndarray, n: int) -> float:
    """1 − share of mask pixels on the image border (a truncated object scores lower)."""
    on_border = int(mask[0].sum() + mask[-1].sum() + mask[1:-1, 0].sum() + mask[1:-1, -1].sum())
    side = max(int(np.sqrt(n)), 1)
    return float(max(0.0, 1.0 - on_border / side))
