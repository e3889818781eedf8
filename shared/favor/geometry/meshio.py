"""Mesh input for ``mesh`` shapes: ``data:`` URIs or files beside the scene, treated as hostile.

A :class:`~favor.schemas.scene.MeshShape` names its bytes by ``uri``: a
``data:`` URI (RFC 2397, base64 or percent-encoded) or a path relative to the
scene file's folder.  Everything that could hurt a server is refused with a
:class:`MeshInputError` naming the shape field: oversized payloads
(``Limits.max_mesh_bytes``, ``Limits.max_mesh_faces``), undecodable data,
unparsable, empty or non-finite meshes, absolute paths, paths that leave the
scene folder (``..``, symlinks), paths where there is no folder (HTTP requests),
and every other URI scheme.  Nothing here opens a network connection: trimesh
only ever sees a byte buffer and a resolver that serves files from inside the
scene folder (a glTF's external buffers) and refuses the rest.

The mesh comes back in its file's own frame (metres), times the shape's scale.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import io
import re
import threading
import urllib.parse
from collections import OrderedDict
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np
import trimesh

from favor.schemas.scene import MeshShape
from favor.settings import Limits, get_limits

_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]*):")
_MEDIA_FORMATS = {
    "model/gltf-binary": "glb",
    "model/gltf+json": "gltf",
    "model/obj": "obj",
    "model/stl": "stl",
    "model/x.stl-binary": "stl",
    "model/x.stl-ascii": "stl",
    "application/sla": "stl",
    "model/ply": "ply",
    "application/ply": "ply",
}
"""Media types that name one mesh format; any other media type is ignored."""

MAX_COORDINATE = 1000.0
"""Metres; a vertex farther from the mesh origin is a unit mistake (or an attack on voxelization)."""
_CACHE_SIZE = 16
_cache: OrderedDict[tuple[str, str], trimesh.Trimesh] = OrderedDict()
_cache_lock = threading.Lock()


class MeshInputError(ValueError):
    """A mesh shape that cannot be used; ``field`` is the MeshShape field at fault (``uri``, ``format``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def _limit_text(n: int) -> str:
    return f"{n / 1024 / 1024:.1f} MiB" if n >= 1024 * 1024 else f"{n} bytes"


def _decode_data_uri(uri: str, fmt: str, limits: Limits) -> bytes:
    head, sep, payload = uri.partition(",")
    if not sep:
        raise MeshInputError("uri", "malformed data: URI: no ',' separates the header from the data")
    params = [p.strip().lower() for p in head[len("data:") :].split(";")]
    is_b64 = params[-1] == "base64"
    media = params[0] if params and "/" in params[0] else ""
    if media in _MEDIA_FORMATS and _MEDIA_FORMATS[media] != fmt:
        raise MeshInputError(
            "format", f"the data: URI's media type {media!r} is a {_MEDIA_FORMATS[media]} mesh but format is {fmt!r}"
        )
    max_bytes = limits.max_mesh_bytes
    if is_b64:
        compact = re.sub(r"\s+", "", payload)
        # refuse by the encoded length first: no 16 MB allocation to learn a payload is too big
        if len(compact) * 3 // 4 - compact.count("=") > max_bytes:
            raise MeshInputError(
                "uri", f"the embedded mesh is larger than the limit of {_limit_text(max_bytes)} once decoded"
            )
        try:
            if "-" in compact or "_" in compact:
                data = base64.urlsafe_b64decode(compact + "=" * (-len(compact) % 4))
            else:
                data = base64.b64decode(compact, validate=True)
        except (binascii.Error, ValueError) as e:
            raise MeshInputError("uri", f"the data: URI's base64 payload cannot be decoded: {e}") from e
    else:
        data = urllib.parse.unquote_to_bytes(payload)
    if len(data) > max_bytes:
        raise MeshInputError(
            "uri", f"the embedded mesh is {_limit_text(len(data))}; the limit is {_limit_text(max_bytes)}"
        )
    if not data:
        raise MeshInputError("uri", "the data: URI holds no data")
    return data


def _is_absolute(uri: str) -> bool:
    return PurePosixPath(uri).is_absolute() or PureWindowsPath(uri).is_absolute() or uri.startswith(("\\", "~"))


def _resolve_inside(relative: str, base_dir: Path, what: str = "the mesh path") -> Path:
    """``base_dir / relative`` with symlinks resolved, refused unless it stays inside ``base_dir``."""
    if "\x00" in relative:
        raise MeshInputError("uri", f"{what} contains a NUL character")
    if _is_absolute(relative) or PureWindowsPath(relative).drive:
        raise MeshInputError("uri", f"{what} {relative!r} is absolute; give it relative to the scene file's folder")
    root = base_dir.resolve()
    try:
        target = (root / relative).resolve()
    except (OSError, RuntimeError) as e:  # symlink loops
        raise MeshInputError("uri", f"{what} {relative!r} cannot be resolved: {e}") from e
    if not target.is_relative_to(root):
        raise MeshInputError("uri", f"{what} {relative!r} leaves the scene file's folder (via '..' or a symlink)")
    return target


def _read_file(path: Path, shown: str, limits: Limits) -> bytes:
    if not path.is_file():
        raise MeshInputError("uri", f"mesh file {shown!r} is not a file in the scene file's folder")
    max_bytes = limits.max_mesh_bytes
    try:
        with path.open("rb") as fh:
            data = fh.read(max_bytes + 1)  # never more than the limit, whatever stat said
    except OSError as e:
        raise MeshInputError("uri", f"cannot read mesh file {shown!r}: {e.strerror or e}") from e
    if len(data) > max_bytes:
        raise MeshInputError("uri", f"mesh file {shown!r} is larger than the limit of {_limit_text(max_bytes)}")
    if not data:
        raise MeshInputError("uri", f"mesh file {shown!r} is empty")
    return data


class _FolderResolver(trimesh.resolvers.Resolver):
    """Serves a glTF's external buffers from inside the scene folder, refuses everything else."""

    def __init__(self, base_dir: Path | None, limits: Limits) -> None:
        self.base_dir = base_dir
        self.limits = limits
        self.refusal: MeshInputError | None = None
        self.reads = 0
        self.bytes_read = 0

    def get(self, key: str) -> bytes:
        try:
            name = urllib.parse.unquote(str(key))
            if _SCHEME.match(name) and not PureWindowsPath(name).drive:
                raise MeshInputError("uri", f"the mesh references {name[:80]!r}; external URLs are not fetched")
            if self.base_dir is None:
                raise MeshInputError(
                    "uri", f"the mesh references an external file {name[:80]!r}; embed it (data: URI or .glb)"
                )
            data = _read_file(_resolve_inside(name, self.base_dir, "a referenced file"), name, self.limits)
            self.bytes_read += len(data)
            if self.bytes_read > self.limits.max_mesh_bytes:  # the limit covers the mesh and all it references
                raise MeshInputError(
                    "uri", f"the mesh and its referenced files exceed {_limit_text(self.limits.max_mesh_bytes)}"
                )
        except MeshInputError as e:
            self.refusal = self.refusal or e
            raise
        self.reads += 1
        return data

    def write(self, name: str, data: bytes) -> None:
        raise MeshInputError("uri", "mesh loading never writes files")

    def namespaced(self, namespace: str) -> _FolderResolver:
        return self

    def keys(self) -> list[str]:
        return []


def _ply_declared_counts(data: bytes) -> dict[str, int]:
    """Element counts a PLY header declares (checked before trimesh allocates anything)."""
    end = data.find(b"end_header", 0, 65536)
    counts: dict[str, int] = {}
    if end < 0:
        return counts
    for line in data[:end].decode("ascii", "replace").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element" and parts[2].isdigit():
            counts[parts[1]] = int(parts[2])
    return counts


def _parse(data: bytes, fmt: str, resolver: _FolderResolver, limits: Limits) -> trimesh.Trimesh:
    if fmt == "ply":
        declared = _ply_declared_counts(data)
        if declared.get("face", 0) > limits.max_mesh_faces:
            raise MeshInputError(
                "uri", f"the mesh declares {declared['face']} faces; the limit is {limits.max_mesh_faces}"
            )
        if declared.get("vertex", 0) > 3 * limits.max_mesh_faces:
            raise MeshInputError("uri", f"the mesh declares {declared['vertex']} vertices; too many to be read")
    try:
        # process=False keeps NaN vertices visible to the checks (processing would silently drop them)
        loaded = trimesh.load_scene(
            io.BytesIO(data), file_type=fmt, resolver=resolver, skip_materials=True, process=False
        )
        mesh = loaded.to_mesh()
    except MeshInputError:
        raise
    except Exception as e:  # any parser failure on hostile bytes is the user's input, not our bug
        if resolver.refusal is not None:
            raise resolver.refusal from e
        raise MeshInputError("uri", f"the data is not a readable {fmt} mesh: {type(e).__name__}: {e}"[:400]) from e
    # a refused optional reference (an OBJ's material library) was skipped; the geometry stands
    return mesh


def _check_mesh(mesh: trimesh.Trimesh, fmt: str, limits: Limits) -> None:
    faces = np.asarray(mesh.faces)
    vertices = np.asarray(mesh.vertices)
    if faces.ndim != 2 or len(faces) == 0:
        raise MeshInputError("uri", f"the {fmt} data contains no triangles (an empty mesh or only points/lines)")
    if len(faces) > limits.max_mesh_faces:
        raise MeshInputError("uri", f"the mesh has {len(faces)} faces; the limit is {limits.max_mesh_faces}")
    if not np.isfinite(vertices).all():
        raise MeshInputError("uri", "the mesh has vertices that are NaN or infinite")
    if np.abs(vertices).max() > MAX_COORDINATE:
        raise MeshInputError(
            "uri", f"the mesh has vertices farther than {MAX_COORDINATE:g} m from its origin; meshes are in metres"
        )
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshInputError("uri", "the mesh has faces that index vertices it does not have")


def _source_bytes(shape: MeshShape, base_dir: Path | None, limits: Limits) -> tuple[bytes, Path | None]:
    """The mesh file's bytes and the folder its references resolve in (``None`` for ``data:`` URIs)."""
    uri = shape.uri.strip()
    match = _SCHEME.match(uri)
    if match and not PureWindowsPath(uri).drive:
        scheme = match.group(1).lower()
        if scheme == "data":
            return _decode_data_uri(uri, shape.format, limits), None
        raise MeshInputError(
            "uri", f"URI scheme {scheme!r} is not accepted; give a data: URI or a path relative to the scene file"
        )
    if base_dir is None:
        raise MeshInputError(
            "uri",
            "mesh file paths are not accepted here (there is no scene folder, e.g. in an HTTP request); "
            "embed the mesh as a data: URI",
        )
    path = _resolve_inside(uri, Path(base_dir))
    return _read_file(path, uri, limits), path.parent


def _apply_scale(mesh: trimesh.Trimesh, scale: float | list[float]) -> trimesh.Trimesh:
    s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,))
    if not np.allclose(s, 1.0):
        if np.abs(mesh.vertices).max() * s.max() > MAX_COORDINATE:
            raise MeshInputError("scale", f"the scaled mesh reaches beyond {MAX_COORDINATE:g} m from its origin")
        mesh.apply_transform(np.diag([*s, 1.0]))
    return mesh


def _load(shape: MeshShape, base_dir: Path | None, limits: Limits, use_cache: bool) -> trimesh.Trimesh:
    data, folder = _source_bytes(shape, base_dir, limits)
    key = (hashlib.sha256(data).hexdigest(), shape.format)
    if use_cache:
        with _cache_lock:
            if key in _cache:
                _cache.move_to_end(key)
                return _apply_scale(_cache[key].copy(), shape.scale)
    resolver = _FolderResolver(folder, limits)
    mesh = _parse(data, shape.format, resolver, limits)
    _check_mesh(mesh, shape.format, limits)
    mesh.process()  # merge duplicate vertices (STL is a triangle soup) so watertightness means something
    # a glTF that read external buffers is keyed by more than its own bytes: do not cache it
    if use_cache and resolver.reads == 0:
        with _cache_lock:
            _cache[key] = mesh.copy()
            while len(_cache) > _CACHE_SIZE:
                _cache.popitem(last=False)
    return _apply_scale(mesh, shape.scale)


def check_mesh_shape(shape: MeshShape, base_dir: Path | None, limits: Limits | None = None) -> None:
    """Validate a mesh shape fully (decode, parse, count) and keep nothing.

    Raises :class:`MeshInputError` with the offending field and a message for the user.
    """
    _load(shape, base_dir, limits or get_limits(), use_cache=False)


def load_mesh_shape(shape: MeshShape, base_dir: Path | None = None, limits: Limits | None = None) -> trimesh.Trimesh:
    """The shape's mesh in its file's frame, metres, times ``shape.scale``; a fresh copy per call.

    Parsed meshes are kept in a small LRU cache keyed by the SHA-256 of their bytes.
    Raises :class:`MeshInputError` like :func:`check_mesh_shape`.
    """
    return _load(shape, base_dir, limits or get_limits(), use_cache=True)


def mesh_data_uri(mesh: trimesh.Trimesh, fmt: str = "glb") -> str:
    """A mesh as a base64 ``data:`` URI (for tests, examples and clients building scenes)."""
    media = {v: k for k, v in reversed(_MEDIA_FORMATS.items())}.get(fmt, "application/octet-stream")
    if fmt == "gltf":
        files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh), embed_buffers=True)
        raw = files["model.gltf"]
    else:
        payload = mesh.export(file_type=fmt)
        raw = payload.encode() if isinstance(payload, str) else payload
    return f"data:{media};base64,{base64.b64encode(raw).decode('ascii')}"


def clear_cache() -> None:
    """Drop every cached mesh."""
    with _cache_lock:
        _cache.clear()
