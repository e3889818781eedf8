"""KNET at serving time: the exported decoder under onnxruntime, one session per process.

:meth:`KnetRuntime.load` finds the weights (an explicit path, the ``FAVOR_KNET_WEIGHTS`` setting, or
the ones shipped in ``favor/weights/knet/``), opens one :class:`onnxruntime.InferenceSession` per
``(file, threads)`` and caches it, so every keyframe of a worker reuses it.  No torch on this
path: the graph takes raw ``condition`` and ``z`` and returns raw poses (the normalisation is folded
in, :mod:`favor.knet.export`).

``z`` comes from :func:`latents`: a seeded ``N(0, I)`` draw whose first row is the mode ``z = 0``
for seed 0, so the default request gets the most likely grasp and other seeds other grasps.
Missing or unreadable weights fail with ``model-unavailable`` (503): the service is up, the model
is not.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from favor.errors import FavorError
from favor.knet.features import CONDITION_DIM, POSE_DIM

ONNX_FILE = "knet.onnx"
META_FILE = "knet.json"
LATENT_STREAM = 12
"""The latents' random stream: ``default_rng([seed, LATENT_STREAM])``."""
MAX_BATCH = 4096
"""Most rows one :meth:`KnetRuntime.sample` call takes (a keyframe needs K, e.g. 8)."""


def shipped_weights() -> Path:
    """The weights folder inside the package."""
    return Path(__file__).resolve().parent.parent / "weights" / "knet"


def _unavailable(detail: str) -> FavorError:
    return FavorError("model-unavailable", detail, 503, "Model unavailable")


def latents(seed: int, k: int, latent_dim: int = 16, *, scale: float = 1.0) -> np.ndarray:
    """``(k, latent_dim)`` float32 latents of ``seed``: ``scale * N(0, I)`` draws; seed 0's first row is 0 (the mode).

    The same ``(seed, k)`` always gives the same rows, and a larger ``k`` extends a smaller one.
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not 0 <= k <= MAX_BATCH:
        raise ValueError(f"k must be an integer in [0, {MAX_BATCH}], got {k!r}")
    if not (np.isfinite(scale) and scale >= 0):
        raise ValueError(f"scale must be finite and >= 0, got {scale!r}")
    rng = np.random.default_rng([int(seed), LATENT_STREAM])
    z = rng.standard_normal((int(k), latent_dim)) * scale
    if seed == 0 and k:
        z[0] = 0.0
    return z.astype(np.float32)


@dataclass
class KnetRuntime:
    """A loaded KNET decoder.  Thread-safe (onnxruntime sessions are); build it with :meth:`load`."""

    path: Path
    """The ``knet.onnx`` file."""
    session: Any
    meta: dict[str, Any] = field(default_factory=dict)
    threads: int = 1

    @property
    def latent_dim(self) -> int:
        return int(self.meta.get("latent", {}).get("dim", 16))

    @property
    def version(self) -> str:
        return str(self.meta.get("version", "unknown"))

    @classmethod
    def load(cls, path: str | Path | None = None, *, threads: int | None = None) -> KnetRuntime:
        """The runtime of ``path`` (a folder with ``knet.onnx`` and ``knet.json``, or the ``.onnx`` file).

        ``path`` None: the ``knet_weights`` setting, else the shipped weights.  ``threads`` None: the
        ``knet_threads`` setting (1).  Cached per process by resolved file and thread count.
        """
        from favor.settings import get_settings

        settings = get_settings()
        where = Path(path) if path is not None else (settings.knet_weights or shipped_weights())
        n = int(settings.knet_threads if threads is None else threads)
        if n < 1:
            raise ValueError(f"threads must be >= 1, got {n}")
        onnx_path = where if where.suffix == ".onnx" else where / ONNX_FILE
        key = (str(onnx_path.resolve()), n)
        with _LOCK:
            cached = _CACHE.get(key)
            if cached is None:
                cached = _CACHE[key] = cls._open(onnx_path, n)
        return cached

    @classmethod
    def _open(cls, onnx_path: Path, threads: int) -> KnetRuntime:
        if not onnx_path.is_file():
            raise _unavailable(f"KNET weights not found at {onnx_path}; export them with `favor knet export`")
        meta_path = onnx_path.with_name(META_FILE)
        meta: dict[str, Any] = {}
        if meta_path.is_file():
            try:
                meta = json.loads(meta_path.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
                raise _unavailable(f"cannot read {meta_path}: {e}") from e
            if not isinstance(meta, dict):
                raise _unavailable(f"{meta_path} is not a JSON object")
        try:
            import onnxruntime as ort
        except ImportError as e:
            raise _unavailable("onnxruntime is not installed (pip install 'favor[grounding]')") from e
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        # idle workers sleep between calls: the service shares few cores with the rest of the pipeline
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            session = ort.InferenceSession(str(onnx_path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for bad files
            raise _unavailable(f"cannot load the KNET model {onnx_path}: {e}") from e
        shapes = {i.name: i.shape for i in session.get_inputs()}
        outs = {o.name: o.shape for o in session.get_outputs()}
        if set(shapes) != {"condition", "z"} or "pose" not in outs:
            raise _unavailable(f"{onnx_path} is not a KNET decoder (inputs {sorted(shapes)}, outputs {sorted(outs)})")
        if shapes["condition"][-1] != CONDITION_DIM or outs["pose"][-1] != POSE_DIM:
            raise _unavailable(
                f"{onnx_path} has condition {shapes['condition']} / pose {outs['pose']}; this code needs "
                f"{CONDITION_DIM} / {POSE_DIM}: the weights are for another feature contract"
            )
        latent = shapes["z"][-1]
        if not isinstance(latent, int):
            raise _unavailable(f"{onnx_path} has a dynamic latent size")
        meta.setdefault("latent", {})["dim"] = latent
        return cls(onnx_path, session, meta, threads)

    def latents(self, seed: int, k: int, *, scale: float = 1.0) -> np.ndarray:
        """:func:`latents` at this model's latent size."""
        return latents(seed, k, self.latent_dim, scale=scale)

    def sample(self, conditions: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``(N, 225)`` float32 poses of ``conditions (N, 1047)`` and ``z (N, latent_dim)`` (float32, finite)."""
        c = np.ascontiguousarray(conditions, dtype=np.float32)
        zz = np.ascontiguousarray(z, dtype=np.float32)
        if c.ndim != 2 or c.shape[1] != CONDITION_DIM:
            raise ValueError(f"conditions must be (N, {CONDITION_DIM}), got {c.shape}")
        if zz.ndim != 2 or zz.shape != (c.shape[0], self.latent_dim):
            raise ValueError(f"z must be ({c.shape[0]}, {self.latent_dim}), got {zz.shape}")
        if not 1 <= c.shape[0] <= MAX_BATCH:
            raise ValueError(f"N must be in [1, {MAX_BATCH}], got {c.shape[0]}")
        if not (np.isfinite(c).all() and np.isfinite(zz).all()):
            raise ValueError("conditions and z must be finite")
        (pose,) = self.session.run(None, {"condition": c, "z": zz})
        return np.asarray(pose, dtype=np.float32)


_CACHE: dict[tuple[str, int], KnetRuntime] = {}
_LOCK = threading.Lock()


def clear_cache() -> None:
    """Forget every loaded session (tests; a worker that swaps weights)."""
    with _LOCK:
        _CACHE.clear()


__all__ = ["KnetRuntime", "clear_cache", "latents", "shipped_weights"]
