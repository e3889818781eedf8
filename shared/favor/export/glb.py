"""glTF 2.0 binary (GLB) of a ``favor.motion/v1``: the skinned body, the moved objects, the events.

Layout of the asset (one scene):

- ``body`` — the body's skinned mesh (a root node without a transform, as glTF asks of skinned
  meshes), with ``JOINTS_0``/``WEIGHTS_0`` (at most 4 influences per vertex, renormalized) bound to
  the skin ``favor_skeleton``: the 55 SMPL-X joints by name, in SMPL-X order, with inverse bind
  matrices (pure translations: the rest pose has every joint at the identity, see
  :mod:`favor.export.rig`).
- ``favor_world`` — the motion's z-up world turned to glTF's y-up (a -90° rotation about x); the
  skeleton's root ``pelvis``, every moved object (node named by its id, with its mesh when a scene
  is given) and, optionally, the scene's static objects hang under it.
- one animation ``motion``: a rotation channel per joint, the pelvis translation, and translation and
  rotation channels per moved object; keyframes at ``t_i = i / fps``, linear interpolation, and the
  last frame held once more at ``num_frames / fps``: the animation lasts the motion's duration.
- ``extras``: the animation's ``markers`` (one per grasp/release event: name, type, object, hand, frame,
  time) and, on the asset's scene, ``favor`` (fps, num_frames, duration, job id, metrics, grounding
  program, instruction).

Units are metres and seconds; quaternions are glTF's ``[x, y, z, w]``.
"""

from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pygltflib as gl

from favor.errors import FavorError
from favor.export.rig import Animation, Rig, animation_of, build_rig, exported_body_name, motion_body, unit_normals
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene, SceneObject

GENERATOR = "favor.export.glb (pygltflib)"
MEDIA_TYPE = "model/gltf-binary"
# -90° about x: z-up world -> y-up glTF, [x, y, z, w]
_Y_UP = [-float(np.sqrt(0.5)), 0.0, 0.0, float(np.sqrt(0.5))]
_BODY_COLOR = (0.78, 0.62, 0.45, 1.0)
_OBJECT_COLOR = (0.35, 0.55, 0.85, 1.0)
_STATIC_COLOR = (0.7, 0.7, 0.68, 1.0)


class _Builder:
    """Accumulates one binary buffer and the glTF objects that view it."""

    def __init__(self) -> None:
        self.gltf = gl.GLTF2(asset=gl.Asset(version="2.0", generator=GENERATOR), scene=0)
        self._chunks: list[bytes] = []
        self._size = 0

    def _view(self, data: bytes, target: int | None) -> int:
        pad = (-self._size) % 4
        if pad:
            self._chunks.append(b"\0" * pad)
            self._size += pad
        self.gltf.bufferViews.append(
            gl.BufferView(buffer=0, byteOffset=self._size, byteLength=len(data), target=target)
        )
        self._chunks.append(data)
        self._size += len(data)
        return len(self.gltf.bufferViews) - 1

    def accessor(
        self, array: np.ndarray, kind: str, *, target: int | None = None, bounds: bool = False, normalized: bool = False
    ) -> int:
        """Store ``array`` (rows = elements) and return its accessor index; ``bounds`` writes min/max."""
        component = {
            np.dtype(np.float32): gl.FLOAT,
            np.dtype(np.uint8): gl.UNSIGNED_BYTE,
            np.dtype(np.uint16): gl.UNSIGNED_SHORT,
            np.dtype(np.uint32): gl.UNSIGNED_INT,
        }[array.dtype]
        flat = np.ascontiguousarray(array)
        count = int(flat.shape[0])
        acc = gl.Accessor(
            bufferView=self._view(flat.tobytes(), target),
            componentType=component,
            count=count,
            type=kind,
            normalized=normalized or None,
        )
        if bounds:
            rows = flat.reshape(count, -1)
            cast = float if component == gl.FLOAT else int
            acc.min = [cast(v) for v in rows.min(axis=0)]
            acc.max = [cast(v) for v in rows.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def material(self, name: str, color: tuple[float, ...] | list[float]) -> int:
        rgba = [float(c) for c in (*color[:3], color[3] if len(color) > 3 else 1.0)]
        pbr = gl.PbrMetallicRoughness(baseColorFactor=rgba, metallicFactor=0.0, roughnessFactor=0.8)
        self.gltf.materials.append(gl.Material(name=name, pbrMetallicRoughness=pbr, doubleSided=True))
        return len(self.gltf.materials) - 1

    def mesh(
        self,
        name: str,
        vertices: np.ndarray,
        faces: np.ndarray,
        material: int,
        normals: np.ndarray | None = None,
        **extra: int,
    ) -> int:
        """A triangle mesh with positions, unit normals (computed when None) and ``extra`` attribute accessors."""
        v = np.asarray(vertices, dtype=np.float32)
        normals = unit_normals(vertices, faces) if normals is None else normals
        index_type = np.uint16 if len(v) < 65535 else np.uint32
        attrs = gl.Attributes(
            POSITION=self.accessor(v, gl.VEC3, target=gl.ARRAY_BUFFER, bounds=True),
            NORMAL=self.accessor(normals, gl.VEC3, target=gl.ARRAY_BUFFER),
            **extra,
        )
        indices = self.accessor(
            np.asarray(faces, dtype=index_type).reshape(-1), gl.SCALAR, target=gl.ELEMENT_ARRAY_BUFFER
        )
        prim = gl.Primitive(attributes=attrs, indices=indices, material=material, mode=gl.TRIANGLES)
        self.gltf.meshes.append(gl.Mesh(name=name, primitives=[prim]))
        return len(self.gltf.meshes) - 1

    def node(self, **kwargs: Any) -> int:
        self.gltf.nodes.append(gl.Node(**kwargs))
        return len(self.gltf.nodes) - 1

    def finish(self) -> bytes:
        """The GLB container (glTF 2.0 §4.4): 12-byte header, the JSON chunk, the BIN chunk."""
        blob = b"".join(self._chunks)
        blob += b"\0" * ((-len(blob)) % 4)
        self.gltf.buffers.append(gl.Buffer(byteLength=len(blob)))
        text = json.dumps(_plain(self.gltf), separators=(",", ":"), ensure_ascii=False).encode()
        text += b" " * ((-len(text)) % 4)
        total = 12 + 8 + len(text) + 8 + len(blob)
        return b"".join(
            [
                struct.pack("<4sII", b"glTF", 2, total),
                struct.pack("<I4s", len(text), b"JSON"),
                text,
                struct.pack("<I4s", len(blob), b"BIN\0"),
                blob,
            ]
        )


def _plain(obj: Any) -> Any:
    """pygltflib's objects as JSON values, unset (None) and empty members left out (as pygltflib
    writes them, at a fifth of the cost: no deep copies; a motion has ~200 accessors and channels)."""
    if isinstance(obj, gl.Attributes):
        return {k: v for k, v in vars(obj).items() if v is not None}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if value is None or (isinstance(value, (list, dict, str)) and not value):
                continue
            out[f.name] = _plain(value)
        return out
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    return obj


def _skeleton(b: _Builder, rig: Rig, anim: Animation) -> list[int]:
    """Joint nodes (SMPL-X order) with their rest translations and first-frame rotations."""
    first = len(b.gltf.nodes)
    children: dict[int, list[int]] = {j: [] for j in range(len(rig.names))}
    for j, parent in enumerate(rig.parents):
        if parent >= 0:
            children[parent].append(first + j)
    for j, name in enumerate(rig.names):
        t = anim.root_translation[0] if j == 0 else rig.offsets[j]
        b.node(
            name=name,
            translation=[float(x) for x in t],
            rotation=[float(x) for x in anim.quats_xyzw[0, j]],
            children=children[j] or None,
        )
    return list(range(first, first + len(rig.names)))


def _body(b: _Builder, rig: Rig, anim: Animation, joints: list[int]) -> int:
    ibm = np.zeros((len(rig.names), 4, 4), dtype=np.float32)
    ibm[:] = np.eye(4, dtype=np.float32)
    ibm[:, :3, 3] = -rig.rest_joints
    # glTF matrices are column-major: the transpose of each row-major matrix, flattened
    ibm_acc = b.accessor(np.ascontiguousarray(ibm.transpose(0, 2, 1)).reshape(len(rig.names), 16), gl.MAT4)
    b.gltf.skins.append(gl.Skin(name="favor_skeleton", joints=joints, skeleton=joints[0], inverseBindMatrices=ibm_acc))
    mesh = b.mesh(
        "body",
        rig.vertices,
        rig.faces,
        b.material("body", _BODY_COLOR),
        rig.normals,
        JOINTS_0=b.accessor(rig.joint_ids.astype(np.uint8), gl.VEC4, target=gl.ARRAY_BUFFER),
        WEIGHTS_0=b.accessor(rig.weights.astype(np.float32), gl.VEC4, target=gl.ARRAY_BUFFER),
    )
    return b.node(name="body", mesh=mesh, skin=len(b.gltf.skins) - 1)


def _object_mesh(b: _Builder, obj: SceneObject, base_dir: Path | None, color: tuple[float, ...]) -> int:
    from favor.geometry.primitives import shape_mesh

    mesh = shape_mesh(obj.shape, base_dir)
    return b.mesh(obj.id, mesh.vertices, mesh.faces, b.material(obj.id, obj.color or color))


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    out = np.asarray(q, dtype=np.float64)[..., [1, 2, 3, 0]]
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _channels(b: _Builder, times: int, targets: list[tuple[int, str, np.ndarray]]) -> list[gl.AnimationChannel]:
    """One linear sampler per target; each ``(T, k)`` track gets its last frame again at ``T / fps``."""
    channels, samplers = [], b.gltf.animations[0].samplers
    for node, path, values in targets:
        kind = gl.VEC4 if path == "rotation" else gl.VEC3
        out = b.accessor(np.concatenate([values, values[-1:]]).astype(np.float32), kind)
        samplers.append(gl.AnimationSampler(input=times, output=out, interpolation=gl.ANIM_LINEAR))
        channels.append(
            gl.AnimationChannel(sampler=len(samplers) - 1, target=gl.AnimationChannelTarget(node=node, path=path))
        )
    return channels


def markers(motion: Motion) -> list[dict[str, Any]]:
    """The grasp/release events as named timeline markers (``time`` in seconds)."""
    return [
        {
            "name": f"{ev.type}:{ev.object}:{ev.hand}",
            "type": ev.type,
            "object": ev.object,
            "hand": ev.hand,
            "frame": ev.frame,
            "time": ev.frame / motion.fps,
        }
        for ev in motion.events
    ]


def export_glb(
    motion: Motion,
    scene: Scene | None = None,
    *,
    include_static: bool = False,
    base_dir: Path | None = None,
    instruction: str = "",
) -> bytes:
    """The GLB bytes of ``motion``.

    Args:
        motion: a validated ``favor.motion/v1``.
        scene: the job's scene: gives the moved objects their meshes (without it they are empty,
            animated nodes) and, with ``include_static``, the static objects.
        include_static: add the scene's objects that do not move as static mesh nodes.
        base_dir: folder that relative mesh paths in ``scene`` resolve against.
        instruction: the job's instruction, kept in the scene's ``extras.favor`` for viewers.

    Raises:
        FavorError: ``export-scene-mismatch`` (422) when ``include_static`` has no scene, or the
            motion moves an object the scene lacks; ``body-model-unavailable`` (503).
    """
    if include_static and scene is None:
        raise FavorError("export-scene-mismatch", "the static scene was asked for but no scene was given", 422)
    by_id = {o.id: o for o in scene.objects} if scene is not None else {}
    missing = sorted(set(motion.objects) - set(by_id)) if scene is not None else []
    if missing:
        raise FavorError("export-scene-mismatch", f"the motion moves {missing}, which the scene does not have", 422)
    model = motion_body(motion)
    rig = build_rig(model, motion.body.betas)
    anim = animation_of(motion, rig, model.hand_mean)

    b = _Builder()
    joints = _skeleton(b, rig, anim)
    body = _body(b, rig, anim, joints)
    world_children = [joints[0]]
    tracks: list[tuple[int, str, np.ndarray]] = [(joints[0], "translation", anim.root_translation)]
    tracks += [(node, "rotation", anim.quats_xyzw[:, j]) for j, node in enumerate(joints)]
    for oid, track in motion.objects.items():
        position = np.asarray(track.position, dtype=np.float64)
        rotation = _wxyz_to_xyzw(np.asarray(track.rotation))
        mesh = _object_mesh(b, by_id[oid], base_dir, _OBJECT_COLOR) if oid in by_id else None
        node = b.node(
            name=oid,
            mesh=mesh,
            translation=[float(x) for x in position[0]],
            rotation=[float(x) for x in rotation[0]],
            extras={"favor_object": oid, "moved": True},
        )
        world_children.append(node)
        tracks += [(node, "translation", position), (node, "rotation", rotation)]
    if include_static and scene is not None:
        for obj in scene.objects:
            if obj.id in motion.objects:
                continue
            q = _wxyz_to_xyzw(np.asarray(obj.rotation))
            world_children.append(
                b.node(
                    name=obj.id,
                    mesh=_object_mesh(b, obj, base_dir, _STATIC_COLOR),
                    translation=[float(x) for x in obj.position],
                    rotation=[float(x) for x in q],
                    extras={"favor_object": obj.id, "moved": False},
                )
            )
    world = b.node(name="favor_world", rotation=_Y_UP, children=world_children)

    b.gltf.animations.append(gl.Animation(name="motion", channels=[], samplers=[], extras={"markers": markers(motion)}))
    # frame i shows from i / fps for one frame: the last one is held until num_frames / fps, the
    # motion's duration (favor.metrics duration_s, SequenceRecord.duration_s)
    times = b.accessor(
        np.arange(motion.num_frames + 1, dtype=np.float32) / np.float32(motion.fps), gl.SCALAR, bounds=True
    )
    b.gltf.animations[0].channels = _channels(b, times, tracks)
    info = {
        "fps": motion.fps,
        "num_frames": motion.num_frames,
        "duration_s": motion.num_frames / motion.fps,
        "job_id": motion.job_id,
        "body": exported_body_name(motion),
        "motion_body": motion.body.model,
        "metrics": dict(motion.metrics),
        "program": motion.grounding.program if motion.grounding else None,
        "instruction": instruction or None,
        "up": "glTF y-up (the motion's z-up world under favor_world)",
    }
    b.gltf.scenes.append(gl.Scene(name="favor", nodes=[body, world], extras={"favor": json.loads(json.dumps(info))}))
    return b.finish()
