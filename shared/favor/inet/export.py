"""ONNX export of a trained INET checkpoint, checked against torch (parity <= 1e-4).

``favor inet export CKPT_DIR -o OUT`` writes ``OUT/<kind>.onnx`` for every ``<kind>.pt`` in the
checkpoint folder and ``OUT/inet.json`` (version, dimensions, feature layout, training summary,
parity).  The normalisation is inside the graph (:class:`~favor.inet.model.MNet`), so the
runtime feeds raw features.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.errors import FavorError
from favor.inet import features as F
from favor.inet.model import MNet, NetConfig
from favor.inet.windows import KINDS

WEIGHTS_VERSION = 1
PARITY_TOL = 1e-4
INPUT_NAME, OUTPUT_NAME = "features", "changes"


def load_checkpoint(path: Path) -> tuple[MNet, dict[str, Any]]:
    """The network of a ``<kind>.pt`` checkpoint (eval mode) and the checkpoint dict."""
    if not path.is_file():
        raise FavorError("model-unavailable", f"no INET checkpoint at {path}", 503)
    state = torch.load(path, weights_only=False, map_location="cpu")
    net = MNet(NetConfig(**state["net"]))
    net.load_state_dict(state["model"])
    net.eval()
    return net, state


def parity(net: MNet, onnx_path: Path, samples: int = 64, seed: int = 0) -> float:
    """Largest absolute difference between torch and onnxruntime on random raw features."""
    import onnxruntime as ort

    rng = np.random.default_rng(seed)
    x = (rng.standard_normal((samples, F.INPUT_DIM)) * net.x_std.numpy() + net.x_mean.numpy()).astype(np.float32)
    with torch.no_grad():
        ref = net(torch.as_tensor(x)).numpy()
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
    got = sess.run([OUTPUT_NAME], {INPUT_NAME: x})[0]
    return float(np.abs(got - ref).max())


def export_model(net: MNet, out: Path) -> None:
    """Write ``net`` as ONNX (opset 17, dynamic batch) to ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, F.INPUT_DIM)
    torch.onnx.export(
        net, (dummy,), str(out), input_names=[INPUT_NAME], output_names=[OUTPUT_NAME], opset_version=17,
        dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}}, dynamo=False,
    )  # fmt: skip


def export(ckpt_dir: Path, out: Path) -> dict[str, Any]:
    """``favor inet export``: every checkpoint of ``ckpt_dir`` to ``out`` with the metadata json."""
    ckpt_dir, out = Path(ckpt_dir), Path(out)
    found = [k for k in KINDS if (ckpt_dir / f"{k}.pt").is_file()]
    if not found:
        raise FavorError(
            "model-unavailable", f"{ckpt_dir}: no INET checkpoints (0g.pt, gp.pt); run `favor inet train`", 503
        )
    meta: dict[str, Any] = {
        "version": WEIGHTS_VERSION, "fps": F.FPS, "history": F.HISTORY, "horizon": F.HORIZON,
        "input_dim": F.INPUT_DIM, "output_dim": F.OUTPUT_DIM, "input_parts": F.INPUT_PARTS,
        "bps": {"points": F.BPS_POINTS, "radius_m": F.BPS_RADIUS}, "models": {},
    }  # fmt: skip
    for kind in found:
        net, state = load_checkpoint(ckpt_dir / f"{kind}.pt")
        path = out / f"{kind}.onnx"
        export_model(net, path)
        err = parity(net, path)
        if err > PARITY_TOL:
            raise FavorError("export-mismatch", f"{path}: onnxruntime differs from torch by {err:.2e} > {PARITY_TOL}")
        last = state["history"][-1] if state["history"] else {}
        meta["models"][kind] = {
            "file": path.name, "parameters": int(state["parameters"]), "bytes": path.stat().st_size,
            "steps": int(state["step"]), "trained_s": round(float(state["elapsed_s"]), 1), "net": state["net"],
            "windows": state["windows"], "train": state["train"], "val": last, "parity_max_abs": err,
        }  # fmt: skip
    (out / "inet.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return meta
