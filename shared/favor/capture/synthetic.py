"""Synthetic captures with ground truth: markers placed on a posed body and on objects, written as C3D.

Used by the tests and by ``favor eval ingest``: a known motion -> markers on the body surface
(:func:`markers_from_body`) and on the moved object (:func:`markers_from_object`) -> noise and
dropped runs -> :func:`write_c3d` -> the reader and the fit, whose result is compared with the motion.

- A body marker is the skin vertex of its landmark (:func:`favor.capture.landmarks.landmark_vertices`)
  pushed ``offset_m`` along that vertex's posed normal (area-weighted over its faces).
- Noise: independent Gaussian per axis with standard deviation ``noise_mm``.
- Dropped samples come in runs (occlusions), 0.1-0.5 s long, placed at random until about
  ``drop_fraction`` of each marker's samples are gone; a run never hides every marker of a frame
  unless the caller asks for more than that.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from favor.body.base import BodyModel, BodyParams
from favor.capture import c3d
from favor.capture.landmarks import landmark_vertices
from favor.capture.types import MarkerCapture, MarkerMap, TrackedObject

MARKER_RADIUS_M = 0.0075
"""How far an object marker's centre stands off the object's surface."""
_CHUNK = 64


def _vertex_normals(vertices: torch.Tensor, faces: np.ndarray, targets: np.ndarray) -> torch.Tensor:
    """``(B, N, 3)`` unit area-weighted normals at vertex ids ``targets`` of ``(B, V', 3)`` vertices.

    ``faces`` index into ``vertices``' second axis; ``targets`` too.
    """
    f = torch.as_tensor(faces, dtype=torch.long, device=vertices.device)
    tri = vertices[:, f]  # (B, F, 3, 3)
    face_n = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1)
    acc = torch.zeros_like(vertices)
    for k in range(3):
        acc.index_add_(1, f[:, k], face_n)
    normals = acc[:, torch.as_tensor(targets, dtype=torch.long, device=vertices.device)]
    return normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)


_SIGNS: dict[str, float] = {}


def _normal_sign(body: BodyModel) -> float:
    """+1 when the model's faces wind outward (normals point away from the body), else -1 (cached)."""
    if body.cache_key not in _SIGNS:
        _SIGNS[body.cache_key] = _winding(body)
    return _SIGNS[body.cache_key]


def _winding(body: BodyModel) -> float:
    verts = torch.as_tensor(body.template_vertices, dtype=torch.float64)[None]
    ids = np.arange(body.num_vertices)
    normals = _vertex_normals(verts, body.faces, ids)[0].numpy()
    joints = body.template_joints
    nearest = joints[np.argmin(np.linalg.norm(body.template_vertices[:, None] - joints[None, :22], axis=-1), axis=1)]
    return 1.0 if np.mean(np.sum(normals * (body.template_vertices - nearest), axis=1)) >= 0 else -1.0


def surface_markers(body: BodyModel, params: BodyParams, marker_map: MarkerMap) -> np.ndarray:
    """``(T, M, 3)`` float64 exact marker positions (metres, the params' frame) of ``marker_map`` on ``body``."""
    ids = landmark_vertices(body, [m.landmark for m in marker_map.markers])
    faces = np.asarray(body.faces)
    touching = faces[np.isin(faces, ids).any(axis=1)]
    local_ids, local_faces = np.unique(touching, return_inverse=True)
    local_faces = local_faces.reshape(touching.shape)
    targets = np.searchsorted(local_ids, ids)
    offsets = torch.as_tensor([m.offset_m for m in marker_map.markers], dtype=torch.float64)
    sign = _normal_sign(body)
    out = []
    with torch.no_grad():
        for start in range(0, params.batch_size, _CHUNK):
            chunk = params.index(slice(start, start + _CHUNK)).to(torch.float64)
            verts = body.forward_vertices(chunk, local_ids).vertices
            normals = sign * _vertex_normals(verts, local_faces, targets)
            out.append((verts[:, targets] + offsets[None, :, None] * normals).numpy())
    return np.concatenate(out, axis=0) if out else np.zeros((0, len(ids), 3))


def drop_runs(frames: int, markers: int, fraction: float, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """``(T, M)`` bool mask of dropped samples: runs of 0.1-0.5 s, about ``fraction`` of each marker's frames."""
    dropped = np.zeros((frames, markers), dtype=bool)
    if fraction <= 0 or frames == 0:
        return dropped
    shortest, longest = max(1, round(0.1 * rate_hz)), max(2, round(0.5 * rate_hz))
    for m in range(markers):
        target = round(fraction * frames)
        for _ in range(10 * frames):  # bounded: runs may overlap
            if dropped[:, m].sum() >= target:
                break
            length = int(rng.integers(shortest, longest + 1))
            length = min(length, target - int(dropped[:, m].sum()) + 1, frames)
            start = int(rng.integers(0, frames - length + 1))
            dropped[start : start + length, m] = True
    return dropped


def _degrade(
    positions: np.ndarray, noise_mm: float, drop_fraction: float, rate_hz: float, rng: np.random.Generator
) -> np.ndarray:
    noisy = positions + rng.normal(scale=noise_mm / 1000.0, size=positions.shape)
    noisy[drop_runs(positions.shape[0], positions.shape[1], drop_fraction, rate_hz, rng)] = np.nan
    return noisy


def markers_from_body(
    body: BodyModel,
    params: BodyParams,
    marker_map: MarkerMap,
    noise_mm: float = 3.0,
    drop_fraction: float = 0.1,
    seed: int = 0,
    *,
    rate_hz: float = 30.0,
    prefix: str = "",
) -> MarkerCapture:
    """A marker capture of ``params`` (``T`` frames, z-up world) with ``marker_map``'s markers on ``body``.

    Args:
        noise_mm: per-axis Gaussian noise, millimetres.
        drop_fraction: share of each marker's samples dropped, in runs (see :func:`drop_runs`).
        rate_hz: the frame rate of ``params``.
        prefix: a subject prefix for every label (``"Subject"`` -> ``Subject:LASI`` in a C3D).
    """
    rng = np.random.default_rng(seed)
    exact = surface_markers(body, params, marker_map)
    positions = _degrade(exact, noise_mm, drop_fraction, rate_hz, rng)
    labels = tuple(m.label for m in marker_map.markers)
    return MarkerCapture(labels, (prefix,) * len(labels), positions, float(rate_hz), "synthetic", "z")


def object_marker_layout(shape: dict) -> np.ndarray:
    """``(K, 3)`` marker positions in the object frame (origin at the bottom centre) for a primitive shape.

    A box gets its 8 corners, a cylinder 4 points on each rim, a sphere its 6 axis points; each centre
    :data:`MARKER_RADIUS_M` off the surface.  Other shapes are not supported (``ValueError``).
    """
    kind = shape.get("type")
    r = MARKER_RADIUS_M
    if kind == "box":
        hx, hy, sz = (float(v) for v in (shape["size"][0] / 2, shape["size"][1] / 2, shape["size"][2]))
        d = r / np.sqrt(3.0)  # out along the corner's diagonal
        return np.array([[sx * (hx + d), sy * (hy + d), z] for sx in (-1, 1) for sy in (-1, 1) for z in (-d, sz + d)])
    if kind == "cylinder":
        rad, h = float(shape["radius"]) + r, float(shape["height"])
        angles = np.arange(4) * np.pi / 2 + np.pi / 4
        rim = np.stack([rad * np.cos(angles), rad * np.sin(angles)], axis=1)
        return np.concatenate([np.c_[rim, np.full(4, z)] for z in (0.0, h)])
    if kind == "sphere":
        rad = float(shape["radius"])
        centre = np.array([0.0, 0.0, rad])
        return centre + (rad + r) * np.concatenate([np.eye(3), -np.eye(3)])
    raise ValueError(f"no marker layout for shape type {kind!r}; use box, cylinder or sphere")


def markers_from_object(
    obj: TrackedObject, rate_hz: float, noise_mm: float = 3.0, drop_fraction: float = 0.1, seed: int = 0
) -> MarkerCapture:
    """Markers on ``obj``'s shape following its ``(T, 4, 4)`` poses, labelled ``m1..mK`` with prefix ``object_id``."""
    rng = np.random.default_rng(seed)
    layout = object_marker_layout(obj.shape)
    exact = np.einsum("tij,kj->tki", obj.poses[:, :3, :3], layout) + obj.poses[:, None, :3, 3]
    positions = _degrade(exact, noise_mm, drop_fraction, rate_hz, rng)
    labels = tuple(f"m{k + 1}" for k in range(len(layout)))
    return MarkerCapture(labels, (obj.object_id,) * len(labels), positions, float(rate_hz), "synthetic", "z")


def combine(*captures: MarkerCapture) -> MarkerCapture:
    """One capture with the markers of several captures of the same frames and rate, in order."""
    if not captures or len({(c.num_frames, c.rate_hz) for c in captures}) != 1:
        raise ValueError("combine needs captures of the same frame count and rate")
    return MarkerCapture(
        tuple(label for c in captures for label in c.labels),
        tuple(p for c in captures for p in c.prefixes),
        np.concatenate([c.positions for c in captures], axis=1),
        captures[0].rate_hz,
        captures[0].source,
        "z",
        [w for c in captures for w in c.warnings],
    )


def write_c3d(path: str | Path, capture: MarkerCapture) -> None:
    """Write ``capture`` as a C3D file (millimetres, z up, ``prefix:label`` labels, NaN where missing)."""
    labels = [f"{p}:{lbl}" if p else lbl for p, lbl in zip(capture.prefixes, capture.labels, strict=True)]
    c3d.write_c3d(path, labels, capture.positions, capture.rate_hz)
