"""Walking routes round the furniture (issue 16): the planner, and a walk that no longer crosses the table."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from shapely.geometry import LineString, Point, box

from favor.body import BodyParams, get_body_model
from favor.errors import FavorError
from favor.motion import MotionOptions
from favor.motion.bounds import check_motion
from favor.motion.examples import make_case, scene_dict
from favor.motion.kinematics import PoseKinematics
from favor.motion.route import Floor, plan_route, route_yaws
from favor.motion.synthesize import synthesize_detailed
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit
TABLE = box(-0.7, -0.4, 0.7, 0.4)  # scene_dict's 1.4 x 0.8 m table at the origin


def _floor(objects: list[dict] | None = None) -> Floor:
    return Floor.of(Scene.model_validate(scene_dict(objects)))


def _polyline(a, via, b) -> LineString:  # type: ignore[no-untyped-def]
    return LineString([tuple(a), *(tuple(p) for p in via), tuple(b)])


def test_a_clear_straight_walk_needs_no_waypoints() -> None:
    assert plan_route(np.array([0.0, -0.65]), np.array([0.5, -0.65]), _floor()) == []
    assert plan_route(np.array([0.0, -0.65]), np.array([0.0, -0.65]), _floor()) == []


def test_from_behind_the_table_the_route_goes_round_it_with_clearance() -> None:
    a, b = np.array([0.0, 0.65]), np.array([0.0, -0.65])
    via = plan_route(a, b, _floor())
    assert 1 <= len(via) <= 3  # round one end of the table: its two corners, not a ring of stops
    path = _polyline(a, via, b)
    assert not path.intersects(TABLE)
    assert all(TABLE.distance(Point(p)) >= 0.30 - 1e-3 for p in via)  # corners keep body radius + 5 cm
    assert path.length < 2 * 1.01 + 1.41 + 0.05  # out to a corner 30 cm off the table, along it, back in
    yaws = route_yaws(a, via, b)
    assert len(yaws) == len(via) and all(math.isfinite(y) for y in yaws)


def test_furniture_beside_the_table_is_walked_round_too() -> None:
    cabinet = {"id": "cabinet", "category": "cabinet", "static": True,
               "shape": {"type": "box", "size": [0.5, 1.6, 0.9]},
               "position": [1.3, 0.0, 0.0], "rotation": [1, 0, 0, 0]}  # fmt: skip
    a, b = np.array([0.0, 0.65]), np.array([0.0, -0.65])
    via = plan_route(a, b, _floor([cabinet]))
    path = _polyline(a, via, b)
    assert not path.intersects(TABLE) and not path.intersects(box(1.05, -0.8, 1.55, 0.8))
    assert min(p[0] for p in via) < -0.9  # the gap between table and cabinet is too narrow: round the other end


def test_a_spot_walled_in_is_unreachable() -> None:
    walls = [
        {"id": f"wall{i}", "category": "wall", "static": True, "shape": {"type": "box", "size": size},
         "position": pos, "rotation": [1, 0, 0, 0]}
        for i, (size, pos) in enumerate([
            ([3.0, 0.1, 2.0], [0.0, 1.5, 0.0]), ([3.0, 0.1, 2.0], [0.0, 2.9, 0.0]),
            ([0.1, 1.5, 2.0], [-1.5, 2.2, 0.0]), ([0.1, 1.5, 2.0], [1.5, 2.2, 0.0]),
        ])
    ]  # fmt: skip
    with pytest.raises(FavorError) as e:
        plan_route(np.array([0.0, 2.2]), np.array([0.0, -0.65]), _floor(walls))
    assert e.value.type == "unreachable"


def test_an_avatar_starting_behind_the_table_walks_round_it() -> None:
    """Issue 16's report: the straight walk went 375 mm deep through the table; now it goes round."""
    scene, grounding, doc = make_case()
    behind = {"position": [0.0, 0.65], "yaw": -math.pi / 2, "betas": [0.0] * 10}
    far = scene.model_copy(update={"human": scene.human.model_copy(update=behind)})
    options = replace(MotionOptions(fps=15).fast(), carry_refine=False)
    syn = synthesize_detailed(far, grounding, doc, options)
    names = [p.name for p in syn.timeline.phases]
    assert names[0] == "hold" and names.count("walk") >= 2  # one leg per stretch of the route
    params = BodyParams.from_frames(syn.motion.frames.model_dump(), syn.motion.body.betas)
    with torch.no_grad():
        pelvis = PoseKinematics(get_body_model()).pose(params).positions[:, 0].double().numpy()
    assert all(TABLE.distance(Point(p[:2])) >= 0.1 for p in pelvis)  # never over the table's footprint
    checks = check_motion(far, syn.motion)
    assert checks["static_penetration"]["passed"], checks["static_penetration"]
    assert checks["relation"]["passed"], checks["relation"]
