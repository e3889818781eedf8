"""Marker maps as data (``favor.marker-map/v1``) and choosing the one a capture was recorded with.

A marker map ties each capture label to a body-surface landmark (:mod:`favor.capture.landmarks`)
and the marker's distance from the skin::

    {"schema": "favor.marker-map/v1", "name": "my-lab", "description": "...",
     "markers": [{"label": "LASI", "landmark": "left_asis", "offset_m": 0.0095}, ...]}

Built-in presets live as JSON files in ``favor/capture/presets/`` (package data).
:func:`resolve_marker_map` takes ``"auto"`` (the preset whose labels match the capture's best),
a preset name, a path to a JSON map, or an inline dict.  Labels match case-insensitively and
without their subject prefix; capture labels the map does not know are ignored with a warning.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from favor.capture.landmarks import LANDMARKS, unknown_landmark
from favor.capture.types import MarkerCapture, MarkerMap, MarkerSpec
from favor.errors import FavorError, FieldError
from favor.schemas.common import StrictModel

MARKER_MAP_SCHEMA = "favor.marker-map/v1"
MIN_FIT_MARKERS = 6
"""Fewest mapped markers a body fit accepts (``too-few-markers`` below)."""
AUTO_MIN_SHARE = 0.3
"""``auto`` accepts a preset when it matches at least this share of the preset's labels (and 6 labels)."""


class MarkerEntry(StrictModel):
    label: str = Field(min_length=1, max_length=64, description="the marker label, without a subject prefix")
    landmark: str = Field(description="a landmark name of favor.capture.landmarks.LANDMARKS")
    offset_m: float = Field(0.0095, ge=0.0, le=0.1, description="marker centre's distance from the skin, metres")

    @field_validator("landmark")
    @classmethod
    def _known(cls, value: str) -> str:
        if value.lower() not in LANDMARKS:
            raise ValueError(unknown_landmark(value).detail)
        return value.lower()


class MarkerMapDocument(StrictModel):
    """``favor.marker-map/v1``: a marker set as label -> landmark with a skin offset."""

    schema_: Literal["favor.marker-map/v1"] = Field("favor.marker-map/v1", alias="schema")
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")
    description: str = Field("", max_length=2000)
    markers: list[MarkerEntry] = Field(min_length=1, max_length=1024)

    model_config = StrictModel.model_config | {"populate_by_name": True}

    @model_validator(mode="after")
    def _unique_labels(self) -> MarkerMapDocument:
        seen: set[str] = set()
        for entry in self.markers:
            if entry.label.lower() in seen:
                raise ValueError(f"label {entry.label!r} appears twice (labels match case-insensitively)")
            seen.add(entry.label.lower())
        return self

    def to_map(self) -> MarkerMap:
        specs = tuple(MarkerSpec(m.label, m.landmark, m.offset_m) for m in self.markers)
        return MarkerMap(self.name, self.description, specs)


def parse_marker_map(doc: Any, where: str = "marker map") -> MarkerMap:
    """Validate a ``favor.marker-map/v1`` document (a dict) into a :class:`MarkerMap`.

    Raises:
        FavorError: ``invalid-marker-map`` (422) listing each offending field.
    """
    try:
        return MarkerMapDocument.model_validate(doc).to_map()
    except ValidationError as e:
        errors = [FieldError(".".join(str(p) for p in err["loc"]), err["msg"]) for err in e.errors()]
        raise FavorError(
            "invalid-marker-map",
            f"{where} is not a valid {MARKER_MAP_SCHEMA} document: {errors[0].loc}: {errors[0].msg}",
            422,
            "Invalid marker map",
            errors,
        ) from e


@lru_cache(maxsize=1)
def presets() -> dict[str, MarkerMap]:
    """The built-in marker maps by name (package data ``favor/capture/presets/*.json``)."""
    out: dict[str, MarkerMap] = {}
    for entry in sorted(files("favor.capture").joinpath("presets").iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".json"):
            marker_map = parse_marker_map(json.loads(entry.read_text(encoding="utf-8")), f"preset {entry.name}")
            out[marker_map.name] = marker_map
    return out


@dataclass(frozen=True)
class PresetMatch:
    """How well a marker map fits a capture's labels."""

    name: str
    matched: int
    size: int

    def as_dict(self) -> dict[str, Any]:
        return {"preset": self.name, "matched": self.matched, "markers": self.size}


def match_presets(capture: MarkerCapture) -> list[PresetMatch]:
    """Every preset with the number of its labels the capture has, best first."""
    labels = {label.lower() for label in capture.labels}
    scores = [
        PresetMatch(n, sum(1 for s in m.markers if s.label.lower() in labels), len(m.markers))
        for n, m in presets().items()
    ]
    return sorted(scores, key=lambda s: (-s.matched, -s.matched / s.size, s.name))


def _load_spec(
    spec: str | dict[str, Any] | MarkerMap, capture: MarkerCapture, allow_paths: bool
) -> tuple[MarkerMap, list[str]]:
    if isinstance(spec, MarkerMap):
        return spec, []
    if isinstance(spec, dict):
        return parse_marker_map(spec, "the inline marker map"), []
    by_name = {name.lower(): m for name, m in presets().items()}
    if spec.lower() == "auto":
        ranked = match_presets(capture)
        best = ranked[0] if ranked else None
        if best is None or best.matched < max(MIN_FIT_MARKERS, AUTO_MIN_SHARE * best.size):
            closest = [r.as_dict() for r in ranked[:3]]
            summary = ", ".join(f"{r.name} ({r.matched}/{r.size})" for r in ranked[:3])
            raise FavorError(
                "unknown-marker-set",
                f"no built-in marker set matches this capture's labels well enough; closest: {summary}. "
                f"Pass a {MARKER_MAP_SCHEMA} map (docs/ingest.md)",
                422,
                "Unknown marker set",
                extra={"closest": closest, "presets": sorted(presets())},
            )
        note = f"markers auto: preset {best.name!r} matched {best.matched} of its {best.size} labels"
        return presets()[best.name], [note]
    if spec.lower() in by_name:
        return by_name[spec.lower()], []
    path = Path(spec)
    if allow_paths and (path.suffix.lower() == ".json" or path.is_file()):
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise FavorError("invalid-marker-map", f"cannot read the marker map {path.name}: {e}") from e
        return parse_marker_map(doc, path.name), []
    raise FavorError(
        "unknown-marker-set",
        f"{spec!r} is neither 'auto', a preset ({', '.join(sorted(presets()))})"
        + (" nor a .json marker map" if allow_paths else " nor an inline marker map"),
        422,
        "Unknown marker set",
        extra={"closest": [r.as_dict() for r in match_presets(capture)[:3]], "presets": sorted(presets())},
    )


def resolve_marker_map(
    capture: MarkerCapture,
    spec: str | dict[str, Any] | MarkerMap = "auto",
    min_markers: int = MIN_FIT_MARKERS,
    *,
    allow_paths: bool = True,
) -> tuple[MarkerMap, list[int], list[str]]:
    """The marker map of ``capture`` and which of its markers it covers.

    Args:
        spec: ``"auto"``, a preset name (case-insensitive), a path to a ``favor.marker-map/v1`` file,
            an inline document (dict) or a :class:`MarkerMap`.
        min_markers: fewest covered markers accepted.
        allow_paths: whether a string may name a file; a service passes False so that a client's
            ``markers`` option can never make it read its own files.

    Returns:
        ``(marker_map, used_indices, warnings)``: the map restricted to the covered labels, in the order
        of ``used_indices`` (capture marker indices, ascending), so ``marker_map.markers[i]`` is the
        spec of ``capture.positions[:, used_indices[i]]``; warnings name the preset chosen by ``auto``
        and the labels ignored.  When a label occurs under several prefixes (two subjects), the first
        occurrence is used.

    Raises:
        FavorError: ``unknown-marker-set`` (no preset fits; ``extra.closest`` lists the best three with
            their match counts), ``invalid-marker-map``, ``too-few-markers``.
    """
    marker_map, warnings = _load_spec(spec, capture, allow_paths)
    by_label = marker_map.by_label()
    used: list[int] = []
    specs: list[MarkerSpec] = []
    ignored: list[str] = []
    taken: set[str] = set()
    for i, label in enumerate(capture.labels):
        key = label.lower()
        if key in by_label and key not in taken:
            used.append(i)
            specs.append(by_label[key])
            taken.add(key)
        else:
            prefix = capture.prefixes[i]
            ignored.append(f"{prefix}:{label}" if prefix else label)
    if ignored:
        shown = ", ".join(ignored[:12]) + (f" and {len(ignored) - 12} more" if len(ignored) > 12 else "")
        warnings.append(f"{len(ignored)} labels are not in marker map {marker_map.name!r} and are ignored: {shown}")
    if len(used) < min_markers:
        raise FavorError(
            "too-few-markers",
            f"only {len(used)} of the capture's labels are in marker map {marker_map.name!r}; "
            f"a body fit needs at least {min_markers}",
            422,
            "Too few markers",
            extra={"matched": [capture.labels[i] for i in used], "needed": min_markers},
        )
    return MarkerMap(marker_map.name, marker_map.description, tuple(specs)), used, warnings
