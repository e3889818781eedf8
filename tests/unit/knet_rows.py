"""Synthetic keyframe rows for the KNET tests: random bodies near random boxes and cylinders.

Not grasps (no optimizer runs): what the feature, data and training code needs is rows in the
shard format with varied spots, hands, objects and poses; the gate metrics are set per row.
"""

from __future__ import annotations

import numpy as np
import torch

from favor.body import get_body_model, standing_at
from favor.dataset.keyframes import GRASP, LEFT, PLACE, RIGHT, KeyframeTable
from favor.geometry.transforms import T_from_pose
from favor.schemas.scene import SceneObject


def _object(rng: np.random.Generator, i: int, spot: np.ndarray) -> tuple[SceneObject, np.ndarray]:
    x, y, yaw = spot
    d = rng.uniform(0.35, 0.55)
    pos = [x + d * np.cos(yaw), y + d * np.sin(yaw), rng.uniform(0.7, 0.9)]
    a = rng.uniform(-np.pi, np.pi)
    quat = [np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)]
    if i % 2:
        shape = {"type": "box", "size": rng.uniform(0.04, 0.12, 3).tolist()}
    else:
        shape = {"type": "cylinder", "radius": float(rng.uniform(0.02, 0.05)), "height": float(rng.uniform(0.08, 0.2))}
    obj = SceneObject.model_validate({"id": f"obj_{i}", "category": shape["type"], "shape": shape,
                                      "position": pos, "rotation": quat})  # fmt: skip
    return obj, T_from_pose(np.asarray(pos), np.asarray(quat))


def synthetic_table(samples: int = 6, seed: int = 0, failing: int = 1) -> KeyframeTable:
    """``2 * samples`` rows (a grasp and a place per sample); the last ``failing`` rows outside the gates."""
    rng = np.random.default_rng(seed)
    model = get_body_model()
    rows = []
    for s in range(samples):
        spot = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi)])
        hand = RIGHT if s % 2 == 0 else LEFT
        grasp_type = ("side", "top", "pinch")[s % 3]
        for kind in (GRASP, PLACE):
            obj, T = _object(rng, 2 * s + kind, spot)
            p = standing_at(model, None, float(spot[0]), float(spot[1]), float(spot[2]))
            body = p.body_pose[0].numpy() + rng.normal(0, 0.15, (21, 3))
            # the acting hand varies; the other keeps the rest pose's, as the optimizer's keyframes do
            rh, lh = p.right_hand_pose[0].numpy(), p.left_hand_pose[0].numpy()
            if hand == RIGHT:
                rh = rh + rng.normal(0, 0.2, (15, 3))
            else:
                lh = lh + rng.normal(0, 0.2, (15, 3))
            go = torch.as_tensor(p.global_orient[0]).numpy() + rng.normal(0, 0.05, 3)
            transl = p.transl[0].numpy() + rng.normal(0, 0.03, 3)
            rows.append({
                "sample": s, "step": 0, "kind": kind, "hand": hand, "spot": spot.tolist(), "betas": [0.0] * 10,
                "global_orient": go, "transl": transl, "body_pose": body, "left_hand_pose": lh,
                "right_hand_pose": rh, "object_pose": T, "support_height": float(T[2, 3]) - 0.05,
                "grasp_type": grasp_type, "object": obj.model_dump_json(exclude_none=True),
                "hand_object_mm": 1.0, "siv_cm3": 0.5 if kind == GRASP else float("nan"),
                "static_penetration_mm": 0.0, "seconds": 1.0, "iterations": 100, "scene_index": 0,
            })  # fmt: skip
    for r in rows[len(rows) - failing :]:
        r["hand_object_mm"] = 9.0
    return KeyframeTable.from_rows(rows, ['{"schema": "favor.scene/v1", "objects": []}'], seed=0)
