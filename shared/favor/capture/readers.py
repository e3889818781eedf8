"""Capture files in: C3D markers, AMASS-style ``.npz`` body parameters, ``favor.motion/v1`` JSON.

:func:`read_capture` takes a path or the file's bytes, recognises the format from its first bytes
(the file name's extension only breaks ties), and returns

- a :class:`~favor.capture.types.MarkerCapture` for a C3D file: labels split into subject prefix and
  label (``"Daphnee:LASI"`` -> ``"Daphnee"``, ``"LASI"``), positions in metres from ``POINT:UNITS``
  (mm, cm, m), missing samples (residual < 0, NaN, exactly (0, 0, 0)) as NaN, turned to z up;
- a :class:`BodyCapture` for files that carry body parameters (AMASS ``poses``/``trans``/``betas``/
  ``mocap_framerate``, SMPL-H's 156-wide poses padded to SMPL-X's 165; or a ``favor.motion/v1``).

Up axis: ``up="y"`` or ``"z"`` says what the file uses; ``"auto"`` reads a C3D's ``POINT:Y_SCREEN``
(its axis letter: ``+Y``/``-Y`` -> y up, ``+Z``/``-Z`` -> z up; the sign describes the viewer, not
gravity, in the files seen); when a C3D does not say, y is taken as up if the markers of a frame spread
1.3 times more along y than along z (a body is taller than deep), else z (C3D labs, AMASS and the
motion contract all use z).  A y-up file is turned with ``(x, y, z) -> (x, -z, y)``.

Every failure is a :class:`~favor.errors.FavorError` (422, CLI exit 2) with a stable type:
``invalid-capture``, ``truncated-capture``, ``empty-capture``, ``unlabelled-capture``,
``capture-too-large``, ``unknown-capture-format``.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from favor.body.base import NUM_BETAS, BodyModel, BodyParams
from favor.capture.c3d import invalid_capture, read_raw_c3d
from favor.capture.types import MarkerCapture
from favor.errors import FavorError

Up = Literal["auto", "y", "z"]
FORMATS = ("c3d", "npz (AMASS)", "json (favor.motion/v1)")
_UNITS = {"mm": 0.001, "millimeters": 0.001, "millimetres": 0.001, "cm": 0.01, "m": 1.0, "meters": 1.0, "metres": 1.0}
# y-up -> z-up: a +90 degree turn about x
Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class CaptureLimits(BaseSettings):
    """Bounds on what a capture reader accepts (env prefix ``FAVOR_CAPTURE_``)."""

    model_config = SettingsConfigDict(env_prefix="FAVOR_CAPTURE_", extra="forbid")

    max_bytes: int = Field(256 * 1024 * 1024, gt=0, description="largest capture file accepted, bytes")
    max_frames: int = Field(360_000, gt=0, description="most frames (an hour at 100 Hz)")
    max_markers: int = Field(1024, gt=0, description="most points in a C3D file")
    parse_timeout_s: float = Field(5.0, gt=0, description="C3D parse time allowed beyond the size-based part, s")
    parse_bytes_per_s: float = Field(
        1e6, gt=0, description="slowest parse speed accepted (ezc3d reads ~10 MB/s); a corrupt file is stopped"
    )


@dataclass
class BodyCapture:
    """A capture that already carries body parameters (AMASS ``.npz``, ``favor.motion/v1``).

    Attributes:
        params: ``T`` frames of SMPL-X parameters in the z-up world, float32 (``betas`` repeated per frame).
        rate_hz: frames per second.
        betas: ``(10,)`` float64 shape of the whole sequence.
        source: ``"npz"`` or ``"motion"``.
        gender: ``"neutral"``, ``"male"`` or ``"female"`` when the file says, else ``"neutral"``.
        warnings: what the reader noticed.
    """

    params: BodyParams
    rate_hz: float
    betas: np.ndarray
    source: str
    gender: str = "neutral"
    warnings: list[str] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return self.params.batch_size


def _too_large(detail: str) -> FavorError:
    return FavorError("capture-too-large", detail, 422, "Capture too large")


def _sniff(data: bytes, filename: str) -> str:
    suffix = Path(filename).suffix.lower()
    head = data[:64].lstrip()
    if data[:4] == b"PK\x03\x04":
        return "npz"
    if head[:1] in (b"{", b"["):
        return "json"
    if (len(data) > 1 and data[1] == 0x50) or suffix == ".c3d":
        return "c3d"
    if suffix in (".npz", ".json"):
        return suffix[1:]
    raise FavorError(
        "unknown-capture-format",
        f"cannot tell the format of {filename or 'the upload'!r}; supported: {', '.join(FORMATS)}",
        422,
        "Unknown capture format",
        extra={"formats": list(FORMATS)},
    )


def read_capture(
    source: str | Path | bytes,
    filename: str | None = None,
    up: Up = "auto",
    *,
    limits: CaptureLimits | None = None,
    body: BodyModel | None = None,
) -> MarkerCapture | BodyCapture:
    """Read a capture file (a path or its bytes) into markers or body parameters, z up, metres.

    Args:
        source: a path, or the file's bytes (an upload).
        filename: the upload's name (its extension helps when the content is ambiguous).
        up: the file's up axis, or ``"auto"`` (see the module docstring).
        limits: size bounds (default :class:`CaptureLimits` from the environment).
        body: the body model whose pelvis joint turns a y-up ``.npz`` exactly (default: the configured one).

    Raises:
        FavorError: 422 with the types listed in the module docstring.
    """
    limits = limits or CaptureLimits()
    if isinstance(source, (str, Path)):
        path = Path(source)
        filename = filename or path.name
        try:
            size = path.stat().st_size
            if size > limits.max_bytes:
                raise _too_large(f"{path.name} is {size} bytes; the limit is {limits.max_bytes}")
            data = path.read_bytes()
        except OSError as e:
            raise invalid_capture(f"cannot read {path.name}: {e.strerror or e}") from e
    else:
        data = bytes(source)
    filename = filename or ""
    if len(data) > limits.max_bytes:
        raise _too_large(f"the capture is {len(data)} bytes; the limit is {limits.max_bytes}")
    if not data:
        raise invalid_capture("the capture file is empty", "empty-capture")
    kind = _sniff(data, filename)
    if kind == "c3d":
        return _read_c3d(data, up, limits)
    if kind == "npz":
        return _read_npz(data, up, limits, body)
    return _read_motion(data, limits)


def _up_axis(y_screen: str, up: Up, positions: np.ndarray, warnings: list[str]) -> Literal["y", "z"]:
    if up != "auto":
        return up
    axis = y_screen.strip().lstrip("+-").upper()
    if axis in ("Y", "Z"):
        return "y" if axis == "Y" else "z"
    # the file is silent: a standing body spans more height than depth, so the taller of y and z is up
    seen = np.isfinite(positions).all(axis=-1)
    frames = seen.sum(axis=1) >= 3
    hi = np.where(seen[..., None], positions, -np.inf).max(axis=1)[frames]
    lo = np.where(seen[..., None], positions, np.inf).min(axis=1)[frames]
    spread = np.median(hi - lo, axis=0) if frames.any() else np.zeros(3)
    if spread[1] > 1.3 * spread[2]:
        warnings.append("the file does not say which axis is up (POINT:Y_SCREEN); y guessed from the markers' spread")
        return "y"
    warnings.append("the file does not say which axis is up (POINT:Y_SCREEN); z assumed (use up='y' otherwise)")
    return "z"


def _split_label(raw: str, index: int) -> tuple[str, str]:
    prefix, _, label = raw.rpartition(":")
    return prefix.strip(), (label.strip() or f"point{index + 1}")


def _read_c3d(data: bytes, up: Up, limits: CaptureLimits) -> MarkerCapture:
    raw = read_raw_c3d(data, limits.parse_timeout_s + len(data) / limits.parse_bytes_per_s)
    num_frames, num_markers = raw.positions.shape[:2]
    if num_frames > limits.max_frames:
        raise _too_large(f"the capture has {num_frames} frames; the limit is {limits.max_frames}")
    if num_markers > limits.max_markers:
        raise _too_large(f"the capture has {num_markers} points; the limit is {limits.max_markers}")
    warnings: list[str] = []
    units = raw.units.strip().lower()
    if not units:
        warnings.append("POINT:UNITS is missing; millimetres assumed")
        units = "mm"
    if units not in _UNITS:
        raise invalid_capture(f"POINT:UNITS is {raw.units!r}; supported: mm, cm, m")
    positions = raw.positions * _UNITS[units]
    missing = (
        (raw.residuals < 0)
        | ~np.isfinite(positions).all(axis=-1)
        | (raw.positions == 0.0).all(axis=-1)
        | (np.abs(positions) > 1e4).any(axis=-1)  # farther than 10 km: garbage, not a marker
    )
    positions[missing] = np.nan
    axis = _up_axis(raw.y_screen, up, positions, warnings)
    if axis == "y":
        positions = positions @ Y_TO_Z.T
    split = [_split_label(label, i) for i, label in enumerate(raw.labels)]
    prefixes, labels = tuple(p for p, _ in split), tuple(lbl for _, lbl in split)
    unnamed = sum(1 for raw_label in raw.labels if not raw_label.rpartition(":")[2].strip())
    if unnamed:
        warnings.append(f"{unnamed} points have no label; named point<N>")
    return MarkerCapture(labels, prefixes, positions, raw.rate_hz, "c3d", axis, warnings)


def _array(npz: np.lib.npyio.NpzFile, key: str) -> np.ndarray:
    try:
        return np.asarray(npz[key])
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise invalid_capture(f"the .npz entry {key!r} cannot be read ({e})") from e


def _check_npz_sizes(data: bytes, limits: CaptureLimits) -> None:
    """Reject members whose ``.npy`` headers announce more than the frame limit allows (a zip bomb)."""
    budget = limits.max_frames * 165 * 8  # the largest poses array accepted, bytes
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            for info in archive.infolist():
                if info.file_size > budget + 4096:
                    raise _too_large(f"the .npz member {info.filename} unpacks to {info.file_size} bytes")
                with archive.open(info) as member:
                    version = np.lib.format.read_magic(member)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(member)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(member)
                if int(np.prod(shape, dtype=np.float64)) * dtype.itemsize > budget:
                    raise _too_large(f"the .npz member {info.filename} holds an array of shape {shape}")
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, NotImplementedError) as e:
        raise invalid_capture(f"not a readable .npz file ({e})") from e


def _read_npz(data: bytes, up: Up, limits: CaptureLimits, body: BodyModel | None) -> BodyCapture:
    _check_npz_sizes(data, limits)
    try:
        npz = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise invalid_capture(f"not a readable .npz file ({e})") from e
    with npz:
        missing = [k for k in ("poses", "trans") if k not in npz.files]
        rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate", "fps") if k in npz.files), None)
        if missing or rate_key is None:
            need = [*missing, *([] if rate_key else ["mocap_framerate"])]
            raise invalid_capture(
                f"the .npz lacks {need}; an AMASS-style file has poses, trans, betas, mocap_framerate"
            )
        poses, trans = _array(npz, "poses"), _array(npz, "trans")
        rate_arr = _array(npz, rate_key)
        betas_raw = _array(npz, "betas") if "betas" in npz.files else np.zeros(NUM_BETAS)
        raw_gender = _array(npz, "gender").ravel() if "gender" in npz.files else np.array(["neutral"])
    first = raw_gender[0] if raw_gender.size else "neutral"
    gender = (first.decode(errors="replace") if isinstance(first, bytes) else str(first)).strip().lower()
    if poses.ndim != 2 or poses.shape[1] not in (156, 165) or trans.shape != (poses.shape[0], 3):
        raise invalid_capture(f"poses must be (T, 156|165) and trans (T, 3); got {poses.shape} and {trans.shape}")
    if poses.shape[0] == 0:
        raise invalid_capture("the .npz has zero frames", "empty-capture")
    if poses.shape[0] > limits.max_frames:
        raise _too_large(f"the capture has {poses.shape[0]} frames; the limit is {limits.max_frames}")
    try:
        rate = float(np.ravel(rate_arr)[0])
        poses, trans = poses.astype(np.float64), trans.astype(np.float64)
        betas = np.ravel(betas_raw).astype(np.float64)
    except (ValueError, TypeError, IndexError) as e:
        raise invalid_capture(f"the .npz holds non-numeric poses, trans, betas or frame rate ({e})") from e
    if not (np.isfinite(rate) and rate > 0) or not (np.isfinite(poses).all() and np.isfinite(trans).all()):
        raise invalid_capture("the .npz has a non-positive frame rate or non-finite poses / trans")
    warnings: list[str] = []
    if poses.shape[1] == 156:  # SMPL-H: 22 body joints and 2 x 15 hand joints, no jaw or eyes
        poses = np.concatenate([poses[:, :66], np.zeros((len(poses), 9)), poses[:, 66:]], axis=1)
        warnings.append("SMPL-H poses (156): jaw and eyes set to zero")
    betas = np.concatenate([betas, np.zeros(max(0, NUM_BETAS - betas.size))])
    if betas.size > NUM_BETAS:
        warnings.append(f"{betas.size} betas; the first {NUM_BETAS} kept")
    betas = np.nan_to_num(betas[:NUM_BETAS])
    params = BodyParams.from_full_pose(
        torch.as_tensor(poses, dtype=torch.float32),
        torch.as_tensor(trans, dtype=torch.float32),
        torch.as_tensor(betas, dtype=torch.float32),
    )
    if up == "y":
        params = _turn_y_up(params, body)
    gender = gender if gender in ("male", "female", "neutral") else "neutral"
    return BodyCapture(params, rate, betas, "npz", gender, warnings)


def _turn_y_up(params: BodyParams, body: BodyModel | None) -> BodyParams:
    """World-frame params of y-up ``params``: the global turn and the translation about the pelvis joint."""
    from favor.body.registry import get_body_model
    from favor.geometry import rotations

    model = body or get_body_model()
    # the pelvis joint of this shape at zero pose and translation (what global_orient turns about)
    rest = BodyParams.zeros(1, dtype=params.dtype)
    rest.betas = params.betas[:1].clone()
    with torch.no_grad():
        pelvis = model(rest).joints[0, 0]
    turn = torch.as_tensor(Y_TO_Z, dtype=params.dtype)
    out = params.clone()
    out.global_orient = rotations.rotmat_to_rotvec(turn @ rotations.rotvec_to_rotmat(params.global_orient))
    # a vertex is R (v - j) + j + t; turned, R' (v - j) + turn (j + t): so t' = turn (j + t) - j
    out.transl = (params.transl + pelvis) @ turn.T - pelvis
    return out


def _read_motion(data: bytes, limits: CaptureLimits) -> BodyCapture:
    from favor.schemas.motion import Motion

    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise invalid_capture(f"not a readable JSON document ({e})") from e
    if not isinstance(doc, dict) or doc.get("schema") != "favor.motion/v1":
        raise FavorError(
            "unknown-capture-format",
            "a JSON capture must be a favor.motion/v1 document (its 'schema' says otherwise)",
            422,
            "Unknown capture format",
            extra={"formats": list(FORMATS)},
        )
    try:
        motion = Motion.model_validate(doc)
    except ValidationError as e:
        raise invalid_capture(f"not a valid favor.motion/v1 document: {e.errors()[0]['msg']}") from e
    if motion.num_frames > limits.max_frames:
        raise _too_large(f"the motion has {motion.num_frames} frames; the limit is {limits.max_frames}")
    betas = np.asarray(motion.body.betas, dtype=np.float64)
    params = BodyParams.from_frames(motion.frames, betas=torch.as_tensor(betas))
    return BodyCapture(params, float(motion.fps), betas, "motion", motion.body.gender, [])
