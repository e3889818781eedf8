"""Exports of a ``favor.motion/v1`` to the formats animation tools play: glTF (GLB), AMASS npz, BVH, USDZ."""

from __future__ import annotations

FORMATS = ("glb", "npz", "bvh", "usdz")
"""The export formats, by file extension."""

WITH_SCENE = ("glb", "usdz")
"""The formats that can carry the static scene."""

MEDIA_TYPES = {
    "glb": "model/gltf-binary",
    "npz": "application/octet-stream",
    "bvh": "application/octet-stream",
    "usdz": "model/vnd.usdz+zip",
}
"""The media type each format is served as."""

__all__ = ["FORMATS", "MEDIA_TYPES"]
