"""USDZ (iOS / visionOS Quick Look) of a ``favor.motion/v1``, with usd-core's UsdSkel.

The same rig as the GLB (:mod:`favor.export.rig`): a ``SkelRoot`` ``/Root/Body`` turned from the
motion's z-up world to USD's y-up (``upAxis = Y``, ``metersPerUnit = 1``), holding the ``Skeleton``
(the 55 SMPL-X joints as joint paths ``pelvis/left_hip/...``; bind transforms = rest positions,
identity rotations), its ``SkelAnimation`` (per-frame joint rotations, the pelvis translation) and
the skinned ``Mesh`` (4 influences per vertex, ``primvars:skel:jointIndices``/``jointWeights``).
Moved objects are ``Xform`` prims under ``/Root/World`` with time-sampled translate and orient ops
and their meshes when the scene is known; ``include_static`` adds the static objects.  Materials
are ``UsdPreviewSurface``.  Time codes are frames (``timeCodesPerSecond = fps``); the last frame
is held at ``num_frames``, as in the GLB.  The package is written by ``UsdUtils.CreateNewUsdzPackage``
and the tests check it with usd-core's validators (:func:`validation_errors`).

Needs the optional ``usd`` extra (``usd-core``).
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

try:
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, UsdUtils, UsdValidation, Vt
except ImportError as e:  # the optional usd extra
    _MISSING: ImportError | None = e
else:
    _MISSING = None

from favor.errors import FavorError
from favor.export.rig import Animation, Rig, animation_of, build_rig, motion_body
from favor.schemas.motion import Motion, ObjectTrack
from favor.schemas.scene import Scene, SceneObject

_BODY_COLOR = (0.78, 0.62, 0.45)
_OBJECT_COLOR = (0.35, 0.55, 0.85)
_STATIC_COLOR = (0.7, 0.7, 0.68)


def _require_usd() -> None:
    if _MISSING is not None:
        raise FavorError(
            "export-format-unavailable", f"USDZ needs usd-core (the usd extra: usd-core==26.11): {_MISSING}", 503
        )


def joint_paths(rig: Rig) -> list[str]:
    """UsdSkel joint paths: each joint's ancestors' names and its own, ``/``-separated."""
    paths: list[str] = []
    for j, parent in enumerate(rig.parents):
        paths.append(rig.names[j] if parent < 0 else f"{paths[parent]}/{rig.names[j]}")
    return paths


def _translation_matrices(t: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` USD (row-vector) matrices translating by ``(N, 3)`` ``t``."""
    m = np.tile(np.eye(4), (len(t), 1, 1))
    m[:, 3, :3] = t
    return m


def _material(stage: Any, path: str, color: Sequence[float]) -> Any:
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*(float(c) for c in color[:3])))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def _mesh(
    stage: Any, path: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None, material: Any
) -> Any:
    """A triangle mesh prim (float32 points, vertex normals, extent) bound to ``material``."""
    from favor.export.rig import unit_normals

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(vertices, dtype=np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, dtype=np.int32).reshape(-1)))
    n = unit_normals(vertices, faces) if normals is None else normals
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(n, dtype=np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = np.min(vertices, axis=0), np.max(vertices, axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def _body(stage: Any, rig: Rig, anim: Animation, frames: int) -> None:
    """The SkelRoot: skeleton, animation (time codes 0..frames) and the skinned body mesh."""
    root = UsdSkel.Root.Define(stage, "/Root/Body")
    UsdGeom.Xformable(root).AddRotateXOp().Set(-90.0)  # the motion's z-up world -> y-up
    skel = UsdSkel.Skeleton.Define(stage, "/Root/Body/Skeleton")
    paths = joint_paths(rig)
    skel.CreateJointsAttr(paths)
    skel.CreateJointNamesAttr(list(rig.names))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(_translation_matrices(rig.rest_joints)))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(_translation_matrices(rig.offsets)))
    animation = UsdSkel.Animation.Define(stage, "/Root/Body/Skeleton/Motion")
    animation.CreateJointsAttr(paths)
    translations, rotations = animation.CreateTranslationsAttr(), animation.CreateRotationsAttr()
    animation.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((len(paths), 3), dtype=np.float16)))
    local = np.repeat(rig.offsets[None].astype(np.float32), anim.num_frames, axis=0)
    local[:, 0] = anim.root_translation
    quats = anim.quats_xyzw.astype(np.float32)
    for t in range(frames + 1):
        k = min(t, anim.num_frames - 1)
        translations.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(local[k])), t)
        rotations.Set(Vt.QuatfArray.FromNumpy(np.ascontiguousarray(quats[k])), t)
    binding = UsdSkel.BindingAPI.Apply(skel.GetPrim())
    binding.CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    mesh = _mesh(
        stage,
        "/Root/Body/Mesh",
        rig.vertices,
        rig.faces,
        rig.normals,
        _material(stage, "/Root/Materials/body", _BODY_COLOR),
    )
    mesh_binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    mesh_binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    mesh_binding.CreateJointIndicesPrimvar(False, 4).Set(
        Vt.IntArray.FromNumpy(rig.joint_ids.astype(np.int32).reshape(-1))
    )
    mesh_binding.CreateJointWeightsPrimvar(False, 4).Set(
        Vt.FloatArray.FromNumpy(rig.weights.astype(np.float32).reshape(-1))
    )
    mesh_binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    UsdSkel.BindingAPI.Apply(root.GetPrim())


def _object(
    stage: Any,
    obj: SceneObject | None,
    oid: str,
    color: Sequence[float],
    track: ObjectTrack | None = None,
    frames: int = 0,
) -> None:
    """An object's Xform (time-sampled when it moves) and, when its shape is known, its mesh."""
    xform = UsdGeom.Xform.Define(stage, f"/Root/World/{oid}")
    translate, orient = xform.AddTranslateOp(), xform.AddOrientOp()
    if track is None and obj is not None:
        translate.Set(Gf.Vec3d(*obj.position))
        orient.Set(Gf.Quatf(float(obj.rotation[0]), *(float(v) for v in obj.rotation[1:])))
    elif track is not None:
        for t in range(frames + 1):
            k = min(t, len(track.position) - 1)
            q = np.asarray(track.rotation[k], dtype=np.float64)
            q = q / np.linalg.norm(q)
            translate.Set(Gf.Vec3d(*track.position[k]), t)
            orient.Set(Gf.Quatf(float(q[0]), float(q[1]), float(q[2]), float(q[3])), t)
    if obj is not None:
        from favor.geometry.primitives import shape_mesh

        mesh = shape_mesh(obj.shape)
        material = _material(stage, f"/Root/Materials/{oid}", obj.color or color)
        _mesh(stage, f"/Root/World/{oid}/Mesh", np.asarray(mesh.vertices), np.asarray(mesh.faces), None, material)


def export_usdz(motion: Motion, scene: Scene | None = None, *, include_static: bool = False) -> bytes:
    """The USDZ package's bytes (a ``.usdc`` layer inside).

    Raises:
        FavorError: ``export-format-unavailable`` (503) without usd-core; ``export-scene-mismatch`` (422).
    """
    _require_usd()
    by_id = {o.id: o for o in scene.objects} if scene is not None else {}
    if scene is not None and set(motion.objects) - set(by_id):
        raise FavorError("export-scene-mismatch", "the motion moves objects the scene does not have", 422)
    model = motion_body(motion)
    rig = build_rig(model, motion.body.betas)
    anim = animation_of(motion, rig, model.hand_mean)
    with tempfile.TemporaryDirectory(prefix="favor-usdz-") as tmp:
        layer = Path(tmp) / "motion.usdc"
        stage = Usd.Stage.CreateNew(str(layer))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(motion.fps)
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(motion.num_frames)
        root = UsdGeom.Xform.Define(stage, "/Root")
        stage.SetDefaultPrim(root.GetPrim())
        Usd.ModelAPI(root.GetPrim()).SetKind("component")
        _body(stage, rig, anim, motion.num_frames)
        world = UsdGeom.Xform.Define(stage, "/Root/World")
        world.AddRotateXOp().Set(-90.0)
        for oid, track in motion.objects.items():
            _object(stage, by_id.get(oid), oid, _OBJECT_COLOR, track, motion.num_frames)
        if include_static and scene is not None:
            for obj in scene.objects:
                if obj.id not in motion.objects:
                    _object(stage, obj, obj.id, _STATIC_COLOR)
        stage.GetRootLayer().Save()
        package = Path(tmp) / "motion.usdz"
        if not UsdUtils.CreateNewUsdzPackage(str(layer), str(package)):
            raise FavorError("export-failed", "usd-core could not write the USDZ package", 500)
        return package.read_bytes()


def validation_errors(path: str | Path) -> list[str]:
    """usd-core's own validators (``UsdValidation``, what ``usdchecker`` runs) over the package: messages."""
    _require_usd()
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    stage = Usd.Stage.Open(str(path))
    return [f"{e.GetName()}: {e.GetMessage()}" for e in context.Validate(stage)]
