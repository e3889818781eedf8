"""C3D files through ``ezc3d``: a guarded reader and a writer.

``ezc3d`` (the maintained C3D library) parses a file from a path.  On corrupt headers it can crash
the process or loop forever (a few flipped bytes of a real recording are enough), so the parse runs
in a forked child with a time limit: a hostile upload costs a failed request, never a worker.  Before
that, a cheap look at the 512-byte header rejects what is plainly not a C3D, and after it the frame
count the header promises is checked against the frames the file holds (a truncated upload).

What is kept (:class:`RawC3D`): the point labels (``POINT:LABELS``, then ``LABELS2``, ``LABELS3`` ...
when a file has more than 255 points), ``POINT:UNITS``, ``POINT:RATE``, ``X_SCREEN``/``Y_SCREEN`` and
the ``(T, M, 3)`` positions in file units with residuals; analog channels are ignored.
"""

from __future__ import annotations

import multiprocessing
import os
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from favor.errors import FavorError

HEADER_BYTES = 512
_PARAMETER_MAGIC = 0x50
_PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}


def invalid_capture(detail: str, kind: str = "invalid-capture") -> FavorError:
    """A capture the readers cannot use (422); ``kind`` is the stable problem type."""
    return FavorError(kind, detail, 422, kind.replace("-", " ").capitalize())


@dataclass
class RawC3D:
    """What the reader needs from a C3D file (positions still in file units and axes).

    Attributes:
        labels: ``(M,)`` raw point labels, prefixes included (``"Daphnee:LASI"``), stripped of padding.
        units: ``POINT:UNITS`` (``"mm"``, ``"m"``, ``"cm"``) or ``""`` when absent.
        rate_hz: ``POINT:RATE`` (the header's rate when the parameter is missing).
        x_screen, y_screen: ``POINT:X_SCREEN`` / ``Y_SCREEN`` (``"+Z"`` ...) or ``""``.
        positions: ``(T, M, 3)`` float64 file units; NaN where ezc3d marks a point invalid.
        residuals: ``(T, M)`` float64 (negative = not reconstructed).
        expected_frames: the frame count the header and ``POINT:FRAMES`` promise.
    """

    labels: tuple[str, ...]
    units: str
    rate_hz: float
    x_screen: str
    y_screen: str
    positions: np.ndarray
    residuals: np.ndarray
    expected_frames: int


def check_header(data: bytes) -> None:
    """Reject bytes that cannot be a C3D file (from the first block and the parameter section header).

    Raises:
        FavorError: ``invalid-capture`` (what is wrong) or ``truncated-capture`` (the file stops
            before its parameter section).
    """
    if len(data) < HEADER_BYTES:
        raise invalid_capture(f"{len(data)} bytes is too short for a C3D file (its header alone is 512 bytes)")
    if data[1] != _PARAMETER_MAGIC:
        raise invalid_capture("not a C3D file: the second byte of the header is not 0x50")
    parameter_block = data[0]
    if parameter_block < 2:
        raise invalid_capture(f"not a C3D file: the parameter section starts at block {parameter_block}")
    start = (parameter_block - 1) * HEADER_BYTES
    if len(data) < start + 4:
        raise invalid_capture("the file ends before its parameter section", "truncated-capture")
    if data[start + 3] not in _PROCESSORS:
        raise invalid_capture(f"not a C3D file: unknown processor type {data[start + 3]} in the parameter section")


def _header_frames(data: bytes) -> int:
    processor = _PROCESSORS[data[(data[0] - 1) * HEADER_BYTES + 3]]
    first, last = struct.unpack((">" if processor == "mips" else "<") + "HH", data[6:10])
    return max(0, last - first + 1)


def check_data_size(data: bytes) -> None:
    """Reject a file shorter than the point and analog data its header announces (``truncated-capture``).

    The header's words: 2 points per frame, 3 analog samples per frame, 4-5 first and last frame,
    7-8 the scale (negative: 4-byte floats, else 2-byte integers), 9 the first data block.  This runs
    before ezc3d, which can spend minutes on a header promising far more data than the file holds.
    """
    processor = _PROCESSORS[data[(data[0] - 1) * HEADER_BYTES + 3]]
    order = ">" if processor == "mips" else "<"
    points, analogs, first, last = struct.unpack(order + "HHHH", data[2:10])
    data_block = struct.unpack(order + "H", data[16:18])[0]
    sign_byte = {"intel": 15, "dec": 13, "mips": 12}[processor]
    word = 4 if data[sign_byte] & 0x80 else 2
    frames = max(0, last - first + 1)
    start = (max(data_block, 1) - 1) * HEADER_BYTES
    frame_bytes = (4 * points + analogs) * word
    needed = start + frames * frame_bytes
    # one frame of slack: a writer's header of an empty file announces one (ezc3d checks the rest)
    if start > len(data) or (frames < 0xFFFF and needed - frame_bytes > len(data)):
        raise invalid_capture(
            f"the header announces {frames} frames of {points} points ({needed} bytes); the file has {len(data)}",
            "truncated-capture",
        )


def _value(group: dict[str, Any], name: str) -> Any:
    entry = group.get(name)
    return None if entry is None else entry.get("value")


def _text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        return str(value[0]).strip() if value else ""
    return str(value).strip()


def _parse(path: str) -> dict[str, Any]:
    """Parse ``path`` with ezc3d into plain arrays and strings (runs in the child)."""
    import ezc3d

    c3d = ezc3d.c3d(path, extract_forceplat_data=False)
    point = c3d["parameters"].get("POINT", {})
    labels: list[str] = []
    for key in ("LABELS", *(f"LABELS{i}" for i in range(2, 100))):
        value = _value(point, key)
        if value is None:
            if key != "LABELS":
                break
            continue
        labels.extend(str(v) for v in value)
    points = np.asarray(c3d["data"]["points"], dtype=np.float64)
    residuals = c3d["data"].get("meta_points", {}).get("residuals")
    rate = _value(point, "RATE")
    frames = [int(np.max(v)) for k in ("FRAMES", "LONG_FRAMES") if (v := _value(point, k)) is not None and np.size(v)]
    header = c3d["header"]["points"]
    return {
        "labels": labels,
        "units": _text(_value(point, "UNITS")),
        "rate": float(np.ravel(rate)[0]) if rate is not None and np.size(rate) else float(header["frame_rate"]),
        "x_screen": _text(_value(point, "X_SCREEN")),
        "y_screen": _text(_value(point, "Y_SCREEN")),
        "points": points,
        "residuals": None if residuals is None else np.asarray(residuals, dtype=np.float64),
        "param_frames": frames,
    }


def _child(path: str, conn: Any) -> None:
    try:
        conn.send(("ok", _parse(path)))
    except Exception as e:  # every parser failure becomes a message to the parent
        conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        conn.close()


_CHILD_SCRIPT = (
    "import pickle, sys\n"
    "from favor.capture.c3d import _parse\n"
    "with open(sys.argv[2], 'wb') as f:\n"
    "    pickle.dump(_parse(sys.argv[1]), f, protocol=pickle.HIGHEST_PROTOCOL)\n"
)


def _parse_in_subprocess(path: str, timeout_s: float) -> dict[str, Any]:
    """The same isolation for a daemonic process (a multiprocessing pool worker may not fork children)."""
    import pickle
    import subprocess
    import sys

    out = path + ".parsed"
    try:
        done = subprocess.run(
            [sys.executable, "-c", _CHILD_SCRIPT, path, out], capture_output=True, timeout=timeout_s + 10, check=False
        )
        if done.returncode != 0:
            tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:] or ["crashed"]
            raise invalid_capture(f"not a readable C3D file: {tail[0][:300]}")
        with open(out, "rb") as f:
            return dict(pickle.load(f))  # our own child's output
    except subprocess.TimeoutExpired as e:
        raise invalid_capture(f"the C3D parser did not finish within {timeout_s:g} s: the file is corrupt") from e
    finally:
        Path(out).unlink(missing_ok=True)


def _parse_isolated(path: str, timeout_s: float) -> dict[str, Any]:
    if multiprocessing.current_process().daemon:
        return _parse_in_subprocess(path, timeout_s)
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    ctx: Any = multiprocessing.get_context(method)
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(path, send), daemon=True)
    proc.start()
    send.close()
    try:
        if not receive.poll(timeout_s):
            raise invalid_capture(f"the C3D parser did not finish within {timeout_s:g} s: the file is corrupt")
        status, payload = receive.recv()
    except EOFError as e:
        raise invalid_capture("the C3D parser failed on this file (corrupt header or parameters)") from e
    finally:
        receive.close()
        if proc.is_alive():
            proc.kill()
        proc.join(5)
    if status != "ok":
        raise invalid_capture(f"not a readable C3D file: {str(payload)[:300]}")
    return dict(payload)


def read_raw_c3d(data: bytes, timeout_s: float = 20.0) -> RawC3D:
    """Parse C3D ``data`` (the whole file) into a :class:`RawC3D`.

    Raises:
        FavorError: ``invalid-capture`` (not a C3D, corrupt), ``truncated-capture`` (fewer frames than
            the header promises), ``empty-capture`` (zero frames or points), ``unlabelled-capture``.
    """
    check_header(data)
    check_data_size(data)
    fd, tmp = tempfile.mkstemp(suffix=".c3d", prefix="favor-capture-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        parsed = _parse_isolated(tmp, timeout_s)
    finally:
        Path(tmp).unlink(missing_ok=True)
    points = parsed["points"]
    if points.ndim != 3 or points.shape[0] < 3:
        raise invalid_capture(f"the C3D point block has an unexpected shape {points.shape}")
    num_markers, num_frames = points.shape[1], points.shape[2]
    # The header's own words: ezc3d rewrites POINT:FRAMES to the frames it managed to read, which hides
    # a truncation.  Past 65535 frames the 16-bit words overflow and POINT:FRAMES / LONG_FRAMES count.
    expected = _header_frames(data)
    if expected >= 0xFFFF or not expected:
        expected = max([expected, *parsed["param_frames"]])
    if num_frames == 0 or num_markers == 0:
        # an empty file's header still announces one frame (first = last = 1)
        if expected > 1 and num_markers > 0:
            raise invalid_capture(
                f"the file holds no frames of the {expected} its header promises", "truncated-capture"
            )
        raise invalid_capture(f"the capture has {num_frames} frames of {num_markers} points", "empty-capture")
    if num_frames < expected:
        raise invalid_capture(
            f"the file holds {num_frames} of the {expected} frames its header promises (truncated upload?)",
            "truncated-capture",
        )
    labels = [str(s).strip() for s in parsed["labels"][:num_markers]]
    if not any(labels):
        raise invalid_capture("the C3D file has no point labels (POINT:LABELS)", "unlabelled-capture")
    labels += [""] * (num_markers - len(labels))
    residuals = parsed["residuals"]
    res = np.zeros((num_frames, num_markers)) if residuals is None else residuals[0].T
    rate = float(parsed["rate"])
    if not np.isfinite(rate) or rate <= 0:
        raise invalid_capture(f"POINT:RATE is {rate}; a capture needs a positive frame rate")
    return RawC3D(
        labels=tuple(labels),
        units=str(parsed["units"]),
        rate_hz=rate,
        x_screen=str(parsed["x_screen"]),
        y_screen=str(parsed["y_screen"]),
        positions=np.ascontiguousarray(points[:3].transpose(2, 1, 0)),
        residuals=np.asarray(res, dtype=np.float64),
        expected_frames=expected,
    )


_UNIT_SCALE = {"mm": 1000.0, "cm": 100.0, "m": 1.0}


def write_c3d(
    path: str | Path,
    labels: tuple[str, ...] | list[str],
    positions_m: np.ndarray,
    rate_hz: float,
    *,
    units: str = "mm",
    up: str = "z",
) -> None:
    """Write a C3D file of labelled points with ezc3d (``POINT:UNITS``, ``POINT:RATE``, ``Y_SCREEN``).

    Args:
        labels: ``(M,)`` point labels (a ``prefix:label`` form is kept as written; ezc3d spills labels
            past 255 into ``LABELS2``).
        positions_m: ``(T, M, 3)`` metres in the z-up world, NaN where a point is not seen (stored as
            NaN with residual -1).
        rate_hz: frames per second.
        units: ``"mm"`` (default, what capture systems write), ``"cm"`` or ``"m"``.
        up: ``"z"``, or ``"y"`` to store the points y-up (``(x, y, z) -> (x, z, -y)``, ``Y_SCREEN +Y``).
    """
    import ezc3d

    positions = np.asarray(positions_m, dtype=np.float64)
    if up == "y":  # the inverse of the reader's y-up -> z-up turn
        positions = np.stack([positions[..., 0], positions[..., 2], -positions[..., 1]], axis=-1)
    num_frames, num_markers = positions.shape[:2]
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(rate_hz)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c3d.add_parameter("POINT", "UNITS", [units])
    c3d.add_parameter("POINT", "X_SCREEN", ["+X"])
    c3d.add_parameter("POINT", "Y_SCREEN", ["+Y" if up == "y" else "+Z"])
    points = np.ones((4, num_markers, num_frames))
    points[:3] = positions.transpose(2, 1, 0) * _UNIT_SCALE[units]
    c3d["data"]["points"] = points
    residuals = np.where(np.isfinite(positions).all(axis=-1).T, 0.0, -1.0)[None]
    c3d["data"]["meta_points"] = {"residuals": residuals, "camera_masks": np.zeros((7, num_markers, num_frames), bool)}
    if num_frames == 0:  # ezc3d divides by the point frames when it sizes the (empty) rotations block
        del c3d["data"]["rotations"]
    c3d.write(str(path))
