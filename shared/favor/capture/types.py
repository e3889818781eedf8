"""Typed data passed between the capture-ingest steps.

Conventions: world frame z up, metres, seconds; ``(T, M, 3)`` means frames × markers × xyz.
Missing marker samples are NaN (never zeros: a reader turns zeros and negative residuals into NaN).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from favor.body.base import BodyParams
from favor.dataset.sequence import SequenceRecord
from favor.schemas.ingest import IngestReport


@dataclass
class MarkerCapture:
    """Labelled marker trajectories as read from a capture file.

    Attributes:
        labels: ``(M,)`` marker labels with any subject prefix removed (``"Daphnee:LASI"`` -> ``"LASI"``).
        prefixes: ``(M,)`` the subject / group prefix of each label (``"Daphnee"``, ``"boite"``) or ``""``.
        positions: ``(T, M, 3)`` float64 metres in the z-up world; NaN where a marker is not seen.
        rate_hz: the capture's frame rate.
        source: what was read: ``"c3d"``.
        up_axis: the file's up axis before the turn to z up (``"y"`` or ``"z"``).
        warnings: things a user should know (unknown labels dropped, units guessed ...).
    """

    labels: tuple[str, ...]
    prefixes: tuple[str, ...]
    positions: np.ndarray
    rate_hz: float
    source: str = "c3d"
    up_axis: Literal["y", "z"] = "z"
    warnings: list[str] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_markers(self) -> int:
        return int(self.positions.shape[1])

    @property
    def visible(self) -> np.ndarray:
        """``(T, M)`` bool: the marker was seen in that frame."""
        return np.isfinite(self.positions).all(axis=-1)

    def select(self, indices: np.ndarray | list[int]) -> MarkerCapture:
        """The same capture restricted to markers ``indices`` (in that order)."""
        idx = np.asarray(indices, dtype=np.int64)
        return MarkerCapture(
            tuple(self.labels[i] for i in idx),
            tuple(self.prefixes[i] for i in idx),
            self.positions[:, idx],
            self.rate_hz,
            self.source,
            self.up_axis,
            list(self.warnings),
        )


@dataclass(frozen=True)
class MarkerSpec:
    """One marker of a marker map: which body-surface landmark it sits on.

    Attributes:
        label: the marker label in the capture (prefix-free, case as the preset writes it).
        landmark: a landmark name of :data:`favor.capture.landmarks.LANDMARKS`.
        offset_m: the marker centre's distance from the skin along the surface normal, metres.
    """

    label: str
    landmark: str
    offset_m: float = 0.0095


@dataclass(frozen=True)
class MarkerMap:
    """A marker set (``favor.marker-map/v1``): label -> landmark, with a skin offset each."""

    name: str
    description: str
    markers: tuple[MarkerSpec, ...]

    def by_label(self) -> dict[str, MarkerSpec]:
        return {m.label.lower(): m for m in self.markers}


@dataclass
class FittedSequence:
    """The body fit's result: one set of SMPL-X parameters per frame at the capture's rate.

    Attributes:
        params: ``T`` frames of world-frame (z-up) parameters, float32; one shared ``betas``.
        rate_hz: frame rate of ``params``.
        marker_labels: ``(M,)`` labels of the markers the fit used.
        residual_mm: ``(T, M)`` float64 distance in mm between each observed marker and its fitted
            position; NaN where the marker was not seen.
        marker_offsets_m: ``(M, 3)`` the per-marker offsets stage 1 fitted (body-local), metres.
        warnings: what the fit noticed (frames with no markers, a weak calibration window ...).
    """

    params: BodyParams
    rate_hz: float
    marker_labels: tuple[str, ...]
    residual_mm: np.ndarray
    marker_offsets_m: np.ndarray
    warnings: list[str] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return self.params.batch_size


@dataclass
class TrackedObject:
    """A rigid object tracked from its marker group.

    Attributes:
        object_id: the name given on the command line (``--object boite=box``).
        shape: a ``favor.scene/v1`` shape dict (``{"type": "box", "size": [...]}``), from the markers'
            extent or the given scene object; the object's origin is its bottom centre (docs/contracts.md#scene).
        poses: ``(T, 4, 4)`` float64 ``T_world_object`` per frame (gaps filled).
        marker_labels: the group's labels.
        visible_fraction: share of frames in which at least 3 of its markers were seen.
    """

    object_id: str
    shape: dict
    poses: np.ndarray
    marker_labels: tuple[str, ...]
    visible_fraction: float


@dataclass(frozen=True)
class CaptureEvent:
    """A key event: ``grasp`` or ``release`` of ``object`` by ``hand`` at ``frame``."""

    frame: int
    type: Literal["grasp", "release"]
    object: str
    hand: Literal["right", "left"]

    def as_dict(self) -> dict[str, int | str]:
        return {"frame": self.frame, "type": self.type, "object": self.object, "hand": self.hand}


@dataclass
class IngestResult:
    """What :func:`favor.capture.ingest.ingest_file` returns.

    Attributes:
        report: the ``favor.ingest-report/v1`` (printed by the CLI, served at ``GET /captures/{id}``).
        sequence: the dataset sequence (docs/contracts.md#dataset-sequence), ready for
            :func:`favor.dataset.sequence.write_sequence`.
        motion: the same as a ``favor.motion/v1`` document (a dict), or None when not asked for.
    """

    report: IngestReport
    sequence: SequenceRecord
    motion: dict | None = None
