"""Request bodies shared by the service tests."""

from __future__ import annotations

import copy
from typing import Any

SCENE: dict[str, Any] = {
    "schema": "favor.scene/v1",
    "name": "kitchen-01",
    "objects": [
        {
            "id": "table",
            "category": "table",
            "static": True,
            "shape": {"type": "box", "size": [1.4, 0.8, 0.75]},
            "position": [0, 0, 0],
            "rotation": [1, 0, 0, 0],
        },
        {
            "id": "bottle_1",
            "category": "wine bottle",
            "description": "green glass",
            "shape": {"type": "cylinder", "radius": 0.04, "height": 0.3},
            "position": [0.2, 0.1, 0.75],
            "rotation": [1, 0, 0, 0],
        },
    ],
}


def body(instruction: str = "please put the wine bottle on the table", seed: int = 0, fps: int = 30) -> dict[str, Any]:
    return {
        "scene": copy.deepcopy(SCENE),
        "instruction": instruction,
        "options": {"fps": fps, "hand": "right", "seed": seed},
    }


def without_job_id(motion: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in motion.items() if k != "job_id"}
