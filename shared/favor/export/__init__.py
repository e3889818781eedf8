"""Exports of a ``favor.motion/v1`` to the formats animation tools play: glTF (GLB), AMASS npz, BVH."""

from __future__ import annotations

FORMATS = ("glb", "npz", "bvh")
"""The export formats, by file extension."""

MEDIA_TYPES = {"glb": "model/gltf-binary", "npz": "application/octet-stream", "bvh": "application/octet-stream"}
"""The media type each format is served as."""

__all__ = ["FORMATS", "MEDIA_TYPES"]
