"""Boundary validation: bytes/JSON/files → contract models, or a field-precise problem.

Every entry point (CLI, gateway, workers) goes through these functions, so a
malformed scene is refused the same way everywhere: a :class:`FavorError`
of type ``invalid-scene`` (or ``invalid-request``) whose ``errors`` name the
offending fields as dotted paths (``objects.2.shape.radius``).
"""

from __future__ import annotations

import json
from array import array
from itertools import accumulate
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from favor.errors import FavorError, FieldError, invalid_request, invalid_scene
from favor.schemas.api import RearrangeRequest
from favor.schemas.exports import ExportRequest
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene
from favor.settings import Limits, get_limits

M = TypeVar("M", bound=BaseModel)


def _loc(parts: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in parts)


def field_errors(exc: ValidationError, prefix: str = "") -> list[FieldError]:
    """Pydantic errors as dotted-path field errors (custom errors may carry their own ``loc``)."""
    out: list[FieldError] = []
    for err in exc.errors(include_url=False):
        ctx = err.get("ctx") or {}
        custom = ctx.get("loc")
        loc: str = custom if isinstance(custom, str) else _loc(tuple(err["loc"]))
        # discriminated unions append the tag to the path: "shape.box.size" -> "shape.size"
        loc = _strip_union_tags(loc)
        if prefix:
            loc = f"{prefix}.{loc}" if loc else prefix
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "union_tag_invalid":
            msg = f"unknown shape type {ctx.get('tag')!r}; allowed: {ctx.get('expected_tags')}"
        elif err["type"] == "literal_error" and loc.endswith("schema"):
            msg = f"unknown schema version {err.get('input')!r}; expected {ctx.get('expected')}"
        elif err["type"] == "extra_forbidden":
            msg = "unknown field (not part of the contract)"
        out.append(FieldError(loc or "(root)", msg))
    return out


_UNION_TAGS = {"box", "cylinder", "sphere", "mesh", "asset"}


def _strip_union_tags(loc: str) -> str:
    parts = loc.split(".")
    kept = [p for i, p in enumerate(parts) if not (p in _UNION_TAGS and i > 0 and parts[i - 1] == "shape")]
    # scale is float | vec3: pydantic reports "scale.float" / "scale.list[...]"
    cleaned: list[str] = []
    for p in kept:
        if (
            cleaned
            and cleaned[-1] == "scale"
            and (p in ("float", "function-after[_positive(), float]") or p.startswith(("list[", "function-after[")))
        ):
            continue
        cleaned.append(p)
    return ".".join(cleaned)


def _json_depth(obj: Any, limit: int) -> int:
    """Nesting depth of a decoded document, computed iteratively (no recursion on hostile input):
    the reference that :func:`_text_depth`, the fast path, is tested against."""
    depth = 0
    stack: list[tuple[Any, int]] = [(obj, 1)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, (dict, list)):
            depth = max(depth, d)
            if depth > limit:
                return depth
            children = node.values() if isinstance(node, dict) else node
            stack.extend((c, d + 1) for c in children if isinstance(c, (dict, list)))
    return depth


_NOT_BRACKET = bytes(sorted(set(range(256)) - set(b"[]{}")))
_BRACKET_STEP = bytes.maketrans(b"[{]}", b"\x01\x01\xff\xff")


def _text_depth(text: bytes) -> int:
    """:func:`_json_depth` of a valid JSON text, read off the text: its strings cut out (outside
    them valid JSON has no backslash, so escapes are dropped first and the quotes left delimit
    the strings), the brackets left, each opening one a step in and each closing one a step out.
    C-speed passes over the bytes instead of a Python walk over every container (a request:
    ~4 against ~18 µs)."""
    if b"\\" in text:
        text = text.replace(b"\\\\", b"").replace(b'\\"', b"")
    outside = b"".join(text.split(b'"')[::2])
    return max(accumulate(array("b", outside.translate(_BRACKET_STEP, _NOT_BRACKET))), default=0)


def parse_json(data: bytes | str, *, what: str = "scene", limits: Limits | None = None) -> Any:
    """Decode a JSON document with size and depth limits; errors are problems."""
    limits = limits or get_limits()
    make = invalid_scene if what == "scene" else invalid_request
    size = len(data)
    if size > limits.max_scene_bytes:
        raise FavorError(
            "payload-too-large" if what != "scene" else "invalid-scene",
            f"the {what} is {size} bytes; the limit is {limits.max_scene_bytes} bytes",
            413 if what != "scene" else 422,
        )
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        obj = json.loads(text)
    except UnicodeDecodeError as e:
        raise make(f"the {what} is not UTF-8 text: {e}") from e
    except json.JSONDecodeError as e:
        raise make(
            f"the {what} is not valid JSON: {e.msg} at line {e.lineno} column {e.colno}",
            [FieldError("(root)", e.msg)],
        ) from e
    except RecursionError as e:
        raise make(f"the {what} is nested too deeply") from e
    depth = _text_depth(data if isinstance(data, bytes) else text.encode())
    if depth > limits.max_json_depth:
        raise make(f"the {what} is nested deeper than {limits.max_json_depth} levels")
    return obj


def _validate(model: type[M], obj: Any, make: Any, what: str, prefix: str = "") -> M:
    if not isinstance(obj, dict):
        raise make(
            f"the {what} must be a JSON object, got {type(obj).__name__}",
            [FieldError(prefix or "(root)", "expected an object")],
        )
    try:
        return model.model_validate(obj)
    except ValidationError as e:
        errors = field_errors(e, prefix)
        first = errors[0]
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise make(f"{first.loc}: {first.msg}{more}", errors) from e


def check_scene_content(scene: Scene, base_dir: Path | None, limits: Limits, prefix: str = "") -> None:
    """Checks that need more than the model: object count limit, mesh data, asset names."""
    pre = f"{prefix}." if prefix else ""
    if len(scene.objects) > limits.max_objects:
        raise invalid_scene(
            f"the scene has {len(scene.objects)} objects; the limit is {limits.max_objects}",
            [FieldError(f"{pre}objects", f"at most {limits.max_objects} objects")],
        )
    errors: list[FieldError] = []
    for i, obj in enumerate(scene.objects):
        shape = obj.shape
        if shape.type == "mesh":
            from favor.geometry.meshio import MeshInputError, check_mesh_shape

            try:
                check_mesh_shape(shape, base_dir, limits)
            except MeshInputError as e:
                errors.append(FieldError(f"{pre}objects.{i}.shape.{e.field}", e.message))
        elif shape.type == "asset":
            from favor.geometry.assets import asset_names

            names = asset_names()
            if shape.name not in names:
                errors.append(
                    FieldError(
                        f"{pre}objects.{i}.shape.name",
                        f"unknown asset {shape.name!r}; the library has: {', '.join(sorted(names))}",
                    )
                )
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise invalid_scene(f"{errors[0].loc}: {errors[0].msg}{more}", errors)


def scene_from_obj(obj: Any, base_dir: Path | None = None, limits: Limits | None = None) -> Scene:
    limits = limits or get_limits()
    scene = _validate(Scene, obj, invalid_scene, "scene")
    check_scene_content(scene, base_dir, limits)
    return scene


def scene_from_bytes(data: bytes | str, base_dir: Path | None = None, limits: Limits | None = None) -> Scene:
    return scene_from_obj(parse_json(data, what="scene", limits=limits), base_dir, limits)


def load_scene(path: str | Path, limits: Limits | None = None) -> Scene:
    """Read and validate a scene file; relative mesh paths resolve beside it."""
    path = Path(path)
    limits = limits or get_limits()
    try:
        size = path.stat().st_size
        if size > limits.max_scene_bytes:
            raise invalid_scene(f"{path} is {size} bytes; the limit is {limits.max_scene_bytes} bytes")
        data = path.read_bytes()
    except FavorError:
        raise
    except IsADirectoryError as e:
        raise invalid_scene(f"{path} is a directory, not a scene file") from e
    except OSError as e:
        raise invalid_scene(f"cannot read {path}: {e.strerror or e}") from e
    return scene_from_bytes(data, path.resolve().parent, limits)


def request_from_obj(obj: Any, limits: Limits | None = None) -> RearrangeRequest:
    """A POST /rearrange body; mesh paths are refused (no scene folder over HTTP)."""
    limits = limits or get_limits()
    req = _validate(RearrangeRequest, obj, invalid_request, "request")
    try:
        check_scene_content(req.scene, None, limits, prefix="scene")
    except FavorError as e:
        raise invalid_request(e.detail, e.errors) from e
    return req


def export_request_from_obj(obj: Any) -> ExportRequest:
    """A stored ``export`` job request (:mod:`favor.schemas.exports`), validated again (Redis is a boundary)."""
    return _validate(ExportRequest, obj, invalid_request, "export request")


def motion_from_obj(obj: Any) -> Motion:
    return _validate(
        Motion, obj, lambda d, errs=None: FavorError("invalid-motion", d, 422, "Invalid motion", errs or []), "motion"
    )
