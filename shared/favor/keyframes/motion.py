"""Keyframes as a ``favor.motion/v1`` document: three frames per step (start, grasp, place).

Frame ``3 i`` is step ``i``'s start (rest pose at the standing spot), ``3 i + 1`` its grasp
(event ``grasp``) and ``3 i + 2`` its place (event ``release``).  ``objects`` tracks every
object a step moves, at every frame: at its start pose until it is placed, at its target
pose from the place frame on.  ``generator.keyframes`` says which engine made each grasp and
place keyframe, whether it fell back, its iterations and milliseconds.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from favor.body import BodyModel, BodyParams, get_body_model
from favor.geometry.transforms import pose_from_T
from favor.keyframes.config import KeyframeOptions
from favor.keyframes.solve import StepKeyframes, grasp_keyframes
from favor.schemas.motion import BodyInfo, Event, Frames, Generator, Grounding, Motion, ObjectTrack
from favor.schemas.scene import Scene

FRAMES_PER_STEP = 3


def _aggregate(steps: list[StepKeyframes]) -> dict[str, float | int | None]:
    ms = [s.metrics for s in steps]
    sols = [x for s in steps for x in (s.grasp_solution, s.place_solution)]
    return {
        "contact_ratio": float(np.mean([m.contact for m in ms])),
        "penetration_cm3": float(max(m.siv_cm3 for m in ms)),
        "siv_cm3": float(max(m.siv_cm3 for m in ms)),
        "hand_object_distance_mm": float(max(m.hand_object_distance_mm for m in ms)),
        "hand_penetration_mm": float(max(m.hand_penetration_mm for m in ms)),
        "static_penetration_mm": float(max(m.static_penetration_mm for m in ms)),
        "feet_offset_mm": float(max(m.feet_offset_mm for m in ms)),
        "place_contact_ratio": float(np.mean([m.place_contact for m in ms])),
        "keyframe_seconds_max": float(max(s.seconds for s in sols)),
        "keyframe_iterations_max": int(max(s.iterations for s in sols)),
    }


def steps_to_motion(
    scene: Scene,
    grounding: Grounding,
    steps: list[StepKeyframes],
    model: BodyModel,
    fps: int = 30,
    job_id: str | None = None,
) -> Motion:
    """The motion document of solved steps (see the module docstring for the frame layout)."""
    params = BodyParams.cat([p for s in steps for p in (s.start, s.grasp, s.place)])
    num = FRAMES_PER_STEP * len(steps)
    tracks: dict[str, dict[str, list[list[float]]]] = {}
    for i, step in enumerate(steps):
        if step.object_id not in tracks:
            obj = scene.object(step.object_id)
            tracks[step.object_id] = {"position": [list(obj.position)] * num, "rotation": [list(obj.rotation)] * num}
        track = tracks[step.object_id]
        pos0, q0 = pose_from_T(step.T_world_object_start)
        pos1, q1 = pose_from_T(step.T_world_object_target)
        for f in range(FRAMES_PER_STEP * i, num):
            placed = f >= FRAMES_PER_STEP * i + 2
            track["position"][f] = (pos1 if placed else pos0).tolist()
            track["rotation"][f] = (q1 if placed else q0).tolist()
    events = []
    for i, step in enumerate(steps):
        events.append(Event(frame=FRAMES_PER_STEP * i + 1, type="grasp", object=step.object_id, hand=step.hand))
        events.append(Event(frame=FRAMES_PER_STEP * i + 2, type="release", object=step.object_id, hand=step.hand))
    betas = params.betas[0].double().tolist()
    return Motion(
        job_id=job_id,
        fps=fps,
        num_frames=num,
        body=BodyInfo(model="mannequin" if model.name == "mannequin" else "smplx", betas=betas),
        frames=Frames(**params.to_frames()),
        objects={k: ObjectTrack(**v) for k, v in tracks.items()},
        events=events,
        grounding=grounding,
        metrics=_aggregate(steps),
        generator=Generator(keyframes=[p for i, s in enumerate(steps) for p in s.provenance(i)]),
    )


def keyframes_motion(
    scene: Scene,
    grounding: Grounding | dict[str, Any],
    options: KeyframeOptions | None = None,
    *,
    fps: int = 30,
    job_id: str | None = None,
    model: BodyModel | None = None,
) -> Motion:
    """What ``favor keyframes SCENE.json "INSTRUCTION" -o OUT.json`` writes, given the grounding."""
    g = grounding if isinstance(grounding, Grounding) else Grounding.model_validate(grounding)
    model = model or get_body_model()
    steps = grasp_keyframes(scene, g, options, model)
    return steps_to_motion(scene, g, steps, model, fps, job_id)
