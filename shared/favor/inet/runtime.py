"""INET inference with onnxruntime: one session per model and process, cached.

The weights live in a folder with ``inet.json`` and ``<kind>.onnx`` (:mod:`favor.inet.export`);
the default is the package's ``favor/weights/inet``, ``FAVOR_INET_WEIGHTS`` overrides it.  A missing
or mismatched folder is a ``model-unavailable`` problem (HTTP 503), never a silent fallback here --
the motion stage decides what to do about it.
"""

from __future__ import annotations

import json
import os
import threading
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from favor.errors import FavorError
from favor.inet import features as F

WEIGHTS_ENV = "FAVOR_INET_WEIGHTS"
_LOCK = threading.Lock()


def default_weights() -> Path:
    env = os.environ.get(WEIGHTS_ENV)
    return Path(env) if env else Path(__file__).resolve().parent.parent / "weights" / "inet"


class InetRuntime:
    """The two INET models of a weights folder (sessions made on first use)."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        meta_path = self.folder / "inet.json"
        try:
            self.meta: dict[str, Any] = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise FavorError(
                "model-unavailable", f"INET weights are missing or unreadable at {meta_path} ({e}); "
                "run `make train-inet export-inet` or set FAVOR_INBETWEEN_ENGINE=synth", 503,
            ) from e  # fmt: skip
        if (self.meta.get("input_dim"), self.meta.get("output_dim")) != (F.INPUT_DIM, F.OUTPUT_DIM) or self.meta.get(
            "input_parts", F.INPUT_PARTS
        ) != F.INPUT_PARTS:
            raise FavorError(
                "model-unavailable",
                f"{meta_path}: the weights are for {self.meta.get('input_dim')}->{self.meta.get('output_dim')} "
                f"features ({', '.join(self.meta.get('input_parts') or {})}), this build needs "
                f"{F.INPUT_DIM}->{F.OUTPUT_DIM} ({', '.join(F.INPUT_PARTS)}); retrain: `make train-inet export-inet`",
                503,
            )
        self._sessions: dict[str, Any] = {}

    def session(self, kind: str) -> Any:
        with _LOCK:
            if kind not in self._sessions:
                import onnxruntime as ort

                info = self.meta.get("models", {}).get(kind)
                path = self.folder / (info or {}).get("file", f"{kind}.onnx")
                if info is None or not path.is_file():
                    raise FavorError("model-unavailable", f"no INET {kind!r} model in {self.folder}", 503)
                so = ort.SessionOptions()
                so.intra_op_num_threads = 1
                so.inter_op_num_threads = 1
                self._sessions[kind] = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
            return self._sessions[kind]

    def predict(self, kind: str, x: np.ndarray) -> np.ndarray:
        """``(B, OUTPUT_DIM)`` changes for ``(B, INPUT_DIM)`` raw features."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != F.INPUT_DIM:
            raise ValueError(f"INET features must be (B, {F.INPUT_DIM}), got {x.shape}")
        return self.session(kind).run(["changes"], {"features": x})[0]


@lru_cache(maxsize=4)
def _cached(folder: str) -> InetRuntime:
    return InetRuntime(Path(folder))


def get_runtime(folder: Path | None = None) -> InetRuntime:
    """The process's runtime for ``folder`` (default :func:`default_weights`); errors are not cached."""
    return _cached(str(Path(folder) if folder is not None else default_weights()))
