"""Metric timings on realistic sizes; one JSON line per case (medians of time.perf_counter).

The body is the open wooden mannequin at rest (24,256 vertices, 48,396 faces, 29 overlapping
closed parts glued into one mesh, the same kind of mesh the product's default body produces).

    .venv/bin/python bench/bench_metrics.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import trimesh
from mannequin import Mannequin

from favor.metrics import (
    average_pairwise_distance,
    in_contact,
    min_distance,
    points_inside,
    pskl_j,
    solid_intersection_volume,
)


def _median_ms(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    out = fn()  # warm-up, and the value to report
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, out


def _emit(case: str, ms: float, **extra: Any) -> None:
    print(json.dumps({"bench": "metrics", "case": case, "median_ms": round(ms, 2), **extra}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    body = Mannequin("wooden")
    verts = np.asarray(body.vertices(body.rest_pose()), dtype=np.float64)
    faces = np.asarray(body.faces, dtype=np.int64)
    size = {"body_vertices": len(verts), "body_faces": len(faces)}

    # SIV worst case: 10k voxel centres spread over the body's bounding box, none pre-filtered.
    box_voxels = rng.uniform(verts.min(0), verts.max(0), size=(10_000, 3))
    for exact, repeat in ((False, args.repeat), (True, 1)):
        ms, cm3 = _median_ms(
            lambda e=exact: solid_intersection_volume(verts, faces, box_voxels, 0.002, exact=e), repeat
        )
        _emit("siv_10k_voxels_in_body_aabb", ms, exact=exact, voxels=len(box_voxels), cm3=round(cm3, 4), **size)

    # SIV per keyframe as used: a 2 mm voxelized mug-sized cylinder overlapping the hand.
    hand_tip = verts[np.argmin(verts[:, 0])]
    mug = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=64)
    mug.apply_translation(hand_tip + np.array([0.02, 0.0, 0.0]))
    mug_voxels = mug.voxelized(0.002).fill().points
    ms, cm3 = _median_ms(lambda: solid_intersection_volume(verts, faces, mug_voxels, 0.002), args.repeat)
    _emit("siv_keyframe_mug_at_hand", ms, voxels=len(mug_voxels), cm3=round(cm3, 3), **size)

    # Why not ray parity: trimesh's contains against the winding-number union on the same points.
    inside = points_inside(box_voxels, verts, faces)
    ms, parity = _median_ms(lambda: trimesh.Trimesh(verts, faces, process=False).contains(box_voxels), 1)
    _emit(
        "inside_parity_vs_winding",
        ms,
        points=len(box_voxels),
        inside_winding=int(inside.sum()),
        inside_parity=int(parity.sum()),
        disagree=int((parity != inside).sum()),
    )

    # Contact: every body vertex against a 5,120-face object (exact AABB distances), and the
    # pre-filtered 5 mm test a contact-ratio keyframe needs.
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    ball.apply_translation(hand_tip + np.array([0.045, 0.0, 0.0]))
    ms, d = _median_ms(lambda: min_distance(verts, ball), args.repeat)
    _emit("min_distance_body_vs_5k_faces", ms, object_faces=len(ball.faces), min_m=round(float(d.min()), 5), **size)
    ms, touching = _median_ms(lambda: in_contact(verts, ball), args.repeat)
    _emit("in_contact_body_vs_5k_faces", ms, object_faces=len(ball.faces), in_contact=bool(touching), **size)

    # Set-level measures at evaluation sizes.
    samples = verts[None] + rng.normal(0.0, 0.02, size=(10, 1, 3))
    ms, apd = _median_ms(lambda: average_pairwise_distance(samples), args.repeat)
    _emit("apd_10_samples", ms, samples=10, vertices=len(verts), apd_m=round(apd, 5))
    joints = np.cumsum(rng.normal(0.0, 0.001, size=(2, 300, 55, 3)), axis=1)
    ms, score = _median_ms(lambda: pskl_j(joints[0], joints[1], 30), args.repeat)
    _emit("pskl_j_300_frames_55_joints", ms, gt_to_pred=round(score.gt_to_pred, 4))


if __name__ == "__main__":
    main()
