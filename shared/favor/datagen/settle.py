"""Settle a generated scene with MuJoCo: every movable object dropped together onto the support.

Static objects (the support, furniture) are fixed bodies; every other object is a free body made
of its asset's collision boxes (:func:`favor.geometry.assets.asset_collision_boxes`), lifted by
:data:`DROP_M` and simulated for :data:`DURATION_S`.  An object that moves more than
:data:`MAX_SHIFT_M` or tilts more than :data:`MAX_TILT_DEG` makes the scene unstable
(``unstable-scene``); otherwise each object's settled position and rotation replace the planned
ones, so the scene the pipeline sees is at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from favor.errors import FavorError
from favor.geometry.assets import asset_collision_boxes

DROP_M = 0.002
DURATION_S = 0.6
TIMESTEP_S = 0.002
MAX_SHIFT_M = 0.01
MAX_TILT_DEG = 5.0
DENSITY = 600.0


@dataclass(frozen=True)
class Settled:
    """Per movable object: how far (metres) it moved and how much (degrees) it tilted while settling."""

    shift_m: dict[str, float]
    tilt_deg: dict[str, float]


def _fmt(v: object) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.asarray(v, dtype=np.float64).reshape(-1))


def _geoms(obj: dict, density: float | None) -> str:
    shape = obj["shape"]
    extra = f' density="{density:g}"' if density is not None else ""
    if shape["type"] == "box":
        sx, sy, sz = shape["size"]
        return f'<geom type="box" size="{sx / 2:.6g} {sy / 2:.6g} {sz / 2:.6g}" pos="0 0 {sz / 2:.6g}"{extra}/>'
    if shape["type"] != "asset":
        raise FavorError("scene-generation-failed", f"cannot settle a {shape['type']} shape")
    return "".join(
        f'<geom type="box" size="{_fmt(np.asarray(e) / 2)}" pos="{_fmt(c)}"{extra}/>'
        for c, e in asset_collision_boxes(shape["name"], shape.get("scale", 1.0))
    )


def scene_xml(scene: dict) -> str:
    """The MJCF world of a scene dict: static objects fixed, the others free and lifted by :data:`DROP_M`."""
    parts = [
        f'<mujoco><option timestep="{TIMESTEP_S:g}" gravity="0 0 -9.81"/>',
        '<default><geom friction="0.9 0.005 0.0001" solref="0.004 1" condim="4"/></default>',
        '<worldbody><geom type="plane" size="10 10 0.1"/>',
    ]
    for obj in scene["objects"]:
        if obj.get("static"):
            parts.append(
                f'<body pos="{_fmt(obj["position"])}" quat="{_fmt(obj["rotation"])}">{_geoms(obj, None)}</body>'
            )
        else:
            pos = np.asarray(obj["position"], dtype=np.float64) + np.array([0.0, 0.0, DROP_M])
            parts.append(
                f'<body name="{obj["id"]}" pos="{_fmt(pos)}" quat="{_fmt(obj["rotation"])}"><freejoint/>'
                f"{_geoms(obj, DENSITY)}</body>"
            )
    parts.append("</worldbody></mujoco>")
    return "".join(parts)


def _tilt_deg(q0: np.ndarray, q1: np.ndarray) -> float:
    import mujoco

    R0, R1 = np.zeros(9), np.zeros(9)
    mujoco.mju_quat2Mat(R0, q0)
    mujoco.mju_quat2Mat(R1, q1)
    z0, z1 = R0.reshape(3, 3)[:, 2], R1.reshape(3, 3)[:, 2]
    return math.degrees(math.acos(float(np.clip(z0 @ z1, -1.0, 1.0))))


def settle_scene(scene: dict) -> tuple[dict, Settled]:
    """The scene with every movable object at its simulated rest pose, and how much each moved.

    Raises ``unstable-scene`` when an object moves more than :data:`MAX_SHIFT_M` or tilts more
    than :data:`MAX_TILT_DEG` (it fell, toppled or slid), ``physics-unavailable`` without MuJoCo.
    """
    try:
        import mujoco
    except ImportError as e:
        raise FavorError("physics-unavailable", "settling scenes needs MuJoCo (the grounding extra)", 503) from e
    model = mujoco.MjModel.from_xml_string(scene_xml(scene))
    data = mujoco.MjData(model)
    for _ in range(round(DURATION_S / TIMESTEP_S)):
        mujoco.mj_step(model, data)
    out = {**scene, "objects": []}
    shifts: dict[str, float] = {}
    tilts: dict[str, float] = {}
    for obj in scene["objects"]:
        if obj.get("static"):
            out["objects"].append(obj)
            continue
        bid = model.body(obj["id"]).id
        pos = np.asarray(data.xpos[bid], dtype=np.float64)
        quat = np.asarray(data.xquat[bid], dtype=np.float64)
        quat = quat / np.linalg.norm(quat)
        shifts[obj["id"]] = float(np.linalg.norm(pos - np.asarray(obj["position"])))
        tilts[obj["id"]] = _tilt_deg(np.asarray(obj["rotation"], dtype=np.float64), quat)
        if shifts[obj["id"]] > MAX_SHIFT_M or tilts[obj["id"]] > MAX_TILT_DEG or not np.isfinite(pos).all():
            raise FavorError(
                "unstable-scene",
                f"{obj['id']} moved {shifts[obj['id']] * 100:.1f} cm and tilted {tilts[obj['id']]:.1f} deg settling",
            )
        out["objects"].append(
            {**obj, "position": [round(float(v), 5) for v in pos], "rotation": [float(q) for q in quat]}
        )
    return out, Settled(shifts, tilts)
