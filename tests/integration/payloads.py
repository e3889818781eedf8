"""Request bodies shared by the service tests, and how results are compared."""

from __future__ import annotations

import contextlib
import copy
import json
from collections.abc import Iterator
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


WALL_CLOCK_METRICS = ("keyframe_seconds_max",)
"""Metrics that are wall-clock times (the keyframe stage's slowest solve), not results."""


def comparable(obj: Any, in_generator: bool = False) -> Any:
    """A real stage's output (or motion) without what differs between two runs of the same request
    and seed: the job's id and the wall-clock fields — the milliseconds in the motion's
    ``generator`` provenance (``keyframes[].ms``, ``inbetween.ms``) and
    :data:`WALL_CLOCK_METRICS`.  Everything else the stages make is deterministic."""
    if isinstance(obj, dict):
        return {
            k: comparable(v, in_generator or k == "generator")
            for k, v in obj.items()
            if k != "job_id" and k not in WALL_CLOCK_METRICS and not (in_generator and k == "ms")
        }
    if isinstance(obj, list):
        return [comparable(v, in_generator) for v in obj]
    return obj


EXAMPLE = ("office_desk", "put the cup on the desk")
"""The cheapest example that runs every real stage (~3 s of compute warm): the real-stage tests and
the benchmark's real jobs use it."""


def example_body(name: str = EXAMPLE[0], instruction: str = EXAMPLE[1], seed: int = 5, fps: int = 30) -> dict[str, Any]:
    """A request on one of examples/*.json."""
    from pathlib import Path

    scene = json.loads((Path(__file__).resolve().parents[2] / "examples" / f"{name}.json").read_text())
    return {"scene": scene, "instruction": instruction, "options": {"fps": fps, "seed": seed}}


def as_json(obj: Any) -> Any:
    """What a stage's output reads as once stored and fetched (tuples become lists ...)."""
    return json.loads(json.dumps(obj))


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the stages in-process with ``n`` torch threads, as a worker runs them (docker-compose.yml's
    OMP_NUM_THREADS=1)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
