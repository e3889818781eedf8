"""The metrics a synthesized motion carries (``Motion.metrics``), from :mod:`favor.metrics`.

Computed on the model's own vertices at the grasp and release frames (contact, hand-object
distance, SIV) and on vertex subsets over all frames (collision vertices and hands for the
penetration into static objects and the vertex speed, the soles for foot skating and the
floor offset), so a 600-frame motion is measured in well under a second.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from favor.body import BodyModel, BodyParams
from favor.geometry.primitives import world_mesh
from favor.geometry.sdf import PrimitiveSet
from favor.geometry.transforms import pose_from_T
from favor.metrics import foot_skating, hand_object_distance, in_contact, max_vertex_speed, penetration_depth
from favor.metrics.intersection import solid_intersection_volume
from favor.metrics.motion_quality import floor_offset
from favor.motion.kinematics import PoseKinematics
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene, SceneObject


def _posed(obj: SceneObject, T: np.ndarray) -> SceneObject:
    pos, q = pose_from_T(T)
    return obj.model_copy(update={"position": pos.tolist(), "rotation": q.tolist()})


def _object_penetration(scene: Scene, motion: Motion, tracks: dict[str, np.ndarray]) -> float:
    """Deepest point of a moved object inside the static scene or another object, over the motion, metres."""
    worst = 0.0
    objects = {o.id: o for o in scene.objects}
    for oid, T in tracks.items():
        obj = objects[oid]
        local = obj.model_copy(update={"position": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]})
        pts = np.asarray(world_mesh(local).sample(300, seed=1))
        world = np.einsum("tij,kj->tki", T[:, :3, :3], pts) + T[:, None, :3, 3]
        others = PrimitiveSet.from_objects([o for o in scene.objects if o.id != oid and o.id not in tracks])
        if len(others):
            with torch.no_grad():
                d = others(torch.as_tensor(world, dtype=torch.float32))
            worst = max(worst, float((-d.min()).clamp(min=0.0)))
    return worst


def measure_motion(
    model: BodyModel,
    scene: Scene,
    motion: Motion,
    steps: list[tuple[str, str, np.ndarray, np.ndarray]],
    object_tracks: dict[str, np.ndarray],
) -> dict[str, float | int | None]:
    """``Motion.metrics`` of a synthesized motion (metres, cm/s, m/s, cm^3; names carry the unit)."""
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    kin = PoseKinematics(model, params.betas[0])
    regions = model.regions
    with torch.no_grad():
        posed = kin.pose(params)
        soles = kin.skin(posed, regions.soles).double().numpy()
        probe_ids = np.unique(
            np.concatenate(
                [regions.collision_vertices, regions.right_hand.vertices[::4], regions.left_hand.vertices[::4]]
            )
        )
        probe = kin.skin(posed, probe_ids).double().numpy()
    fps = motion.fps
    skating = foot_skating(soles, fps)
    static = PrimitiveSet.from_scene(scene, static_only=True)

    def static_sdf(p: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return static(torch.as_tensor(p, dtype=torch.float32)).double().numpy()

    depth = 0.0
    if len(static):
        lo, hi = static.bounds()  # only a point inside the obstacles' box can be inside an obstacle
        inside_box = probe[np.all((probe >= lo) & (probe <= hi), axis=-1)]
        depth = penetration_depth(inside_box, static_sdf) if len(inside_box) else 0.0
    grasp_frames = [e.frame for e in motion.events if e.type == "grasp"]
    release_frames = [e.frame for e in motion.events if e.type == "release"]
    objects = {o.id: o for o in scene.objects}
    grasp_d: list[float] = []
    release_d: list[float] = []
    contact: list[bool] = []
    siv: list[float] = []
    with torch.no_grad():
        full = model(params.index(grasp_frames + release_frames)).vertices.double().numpy()
    faces = model.faces
    for i, (oid, side, _T0, _T1) in enumerate(steps):
        hand = regions.hand(side).vertices  # type: ignore[arg-type]
        for frame, store, row in ((grasp_frames[i], grasp_d, i), (release_frames[i], release_d, len(grasp_frames) + i)):
            mesh = world_mesh(_posed(objects[oid], object_tracks[oid][frame]))
            store.append(hand_object_distance(full[row][hand], mesh))
            if store is grasp_d:
                contact.append(in_contact(full[row], mesh))
                siv.append(_siv(full[row], faces, objects[oid], object_tracks[oid][frame]))
    return {
        "contact_ratio": float(np.mean(contact)),
        "penetration_cm3": float(np.mean(siv)),
        "siv_cm3": float(np.mean(siv)),
        "hand_object_distance_grasp_mm": 1000.0 * float(max(grasp_d)),
        "hand_object_distance_release_mm": 1000.0 * float(max(release_d)),
        "max_penetration_mm": 1000.0 * depth,
        "object_penetration_mm": 1000.0 * _object_penetration(scene, motion, object_tracks),
        "foot_skating_cm_per_s": skating.cm_per_s,
        "foot_skating_cm_per_frame": skating.cm_per_frame,
        "floor_offset_mm": 1000.0 * floor_offset(soles),
        "floor_lowest_min_mm": 1000.0 * float(soles[..., 2].min(axis=1).min()),
        "floor_lowest_max_mm": 1000.0 * float(soles[..., 2].min(axis=1).max()),
        "max_vertex_speed_m_s": max_vertex_speed(probe, fps),
        "duration_s": motion.num_frames / fps,
    }


def _siv(vertices: np.ndarray, faces: np.ndarray, obj: SceneObject, T: np.ndarray) -> float:
    from favor.geometry.voxels import voxelize_object

    vox = voxelize_object(obj)
    centres = vox.centres @ T[:3, :3].T + T[:3, 3]
    return float(solid_intersection_volume(vertices, faces, centres, vox.pitch))


def metrics_of(model: BodyModel, scene: Scene, motion: Motion) -> dict[str, Any]:
    """Measure any ``favor.motion/v1`` document (e.g. one read from disk) against its scene."""
    steps: list[tuple[str, str, np.ndarray, np.ndarray]] = []
    tracks: dict[str, np.ndarray] = {}
    from favor.geometry.transforms import T_from_pose

    for oid, tr in motion.objects.items():
        tracks[oid] = np.stack([T_from_pose(p, q) for p, q in zip(tr.position, tr.rotation, strict=True)])
    grasps = [e for e in motion.events if e.type == "grasp"]
    for e in grasps:
        steps.append((e.object, e.hand, tracks[e.object][0], tracks[e.object][-1]))
    return measure_motion(model, scene, motion, steps, tracks)
