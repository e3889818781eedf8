"""Export KNET's decoder to ONNX, with its card: what :class:`favor.knet.runtime.KnetRuntime` loads.

Only the decoder ships: serving draws ``z`` from the prior, so the encoder is a training device.
The graph takes the *raw* ``condition (N, 1047)`` and ``z (N, 16)`` (float32, ``N`` dynamic) and
gives the raw ``pose (N, 225)``: the training split's normalisation is folded into it (two
elementwise affine maps), so no caller can apply the wrong statistics.

The exporter is torch's TorchScript-based one (``dynamo=False``): it needs no onnxscript and traces
an MLP exactly; the dynamo exporter would add onnxscript as a dependency for no gain here.

An export folder holds ``knet.onnx``, ``knet.json`` (dimensions, version, the normalisation
statistics for reference, the training data's summary and hash, the validation metrics and the
measured torch/ONNX parity) and ``MODEL_CARD.md`` written from the same JSON.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.errors import FavorError
from favor.knet.model import Knet, KnetDecoder, load_knet
from favor.knet.runtime import META_FILE, ONNX_FILE

CARD_FILE = "MODEL_CARD.md"
INPUT_NAMES = ("condition", "z")
OUTPUT_NAMES = ("pose",)
OPSET = 17
META_FORMAT = 1
MAX_ONNX_BYTES = 25 * 1024 * 1024
"""The shipped graph's size limit (the repository carries it)."""
PARITY_TOLERANCE = 1e-4


def export_decoder(knet: Knet, path: str | Path, *, opset: int = OPSET) -> Path:
    """Write ``knet``'s decoder (normalisation folded in) to ``path`` as ONNX with a dynamic batch."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    graph = KnetDecoder(knet).eval()
    cfg = knet.cfg
    example = (torch.zeros(2, cfg.condition_dim), torch.zeros(2, cfg.latent_dim))
    fd, tmp = tempfile.mkstemp(prefix=".knet.", suffix=".onnx.tmp", dir=path.parent)
    os.close(fd)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.onnx.*|favor\.knet.*")
            torch.onnx.export(
                graph,
                example,
                tmp,
                input_names=list(INPUT_NAMES),
                output_names=list(OUTPUT_NAMES),
                dynamic_axes={"condition": {0: "n"}, "z": {0: "n"}, "pose": {0: "n"}},
                opset_version=opset,
                dynamo=False,
                external_data=False,
            )
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would keep a packaged file from other users
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def parity(knet: Knet, onnx_path: str | Path, *, n: int = 64, seed: int = 0) -> float:
    """Largest ``|onnx - torch|`` of the decoder's pose over ``n`` random inputs (conditions around the training
    statistics, ``z ~ N(0, I)``)."""
    import onnxruntime as ort

    g = torch.Generator().manual_seed(seed)
    cfg = knet.cfg
    cond = knet.cond_mean + knet.cond_std * torch.randn(n, cfg.condition_dim, generator=g)
    z = torch.randn(n, cfg.latent_dim, generator=g)
    with torch.no_grad():
        ref = knet.eval().decode(cond, z).numpy()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    session = ort.InferenceSession(str(onnx_path), sess_options=opts, providers=["CPUExecutionProvider"])
    (out,) = session.run(None, {"condition": cond.numpy(), "z": z.numpy()})
    return float(np.abs(out - ref).max())


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def export(checkpoint_dir: str | Path, out_dir: str | Path) -> dict[str, Any]:
    """Export a checkpoint folder's best decoder to ``out_dir`` (``knet.onnx``, ``knet.json``, ``MODEL_CARD.md``).

    Returns the JSON written.  Fails with ``export-failed`` when the graph is over
    :data:`MAX_ONNX_BYTES` or the ONNX output differs from torch by more than :data:`PARITY_TOLERANCE`.
    """
    knet, state = load_knet(checkpoint_dir)
    out_dir = Path(out_dir)
    onnx_path = export_decoder(knet, out_dir / ONNX_FILE)
    size = onnx_path.stat().st_size
    if size > MAX_ONNX_BYTES:
        raise FavorError("export-failed", f"{onnx_path} is {size / 2**20:.1f} MiB, over the 25 MiB limit")
    err = parity(knet, onnx_path)
    if not err <= PARITY_TOLERANCE:
        raise FavorError("export-failed", f"ONNX and torch decoders differ by {err:.2e} (> {PARITY_TOLERANCE:.0e})")
    digest = sha256_file(onnx_path)
    cfg = knet.cfg
    meta: dict[str, Any] = {
        "format": META_FORMAT,
        "name": "knet",
        "version": f"knet-{digest[:12]}",
        "onnx": {
            "file": ONNX_FILE,
            "sha256": digest,
            "bytes": size,
            "opset": OPSET,
            "inputs": {"condition": ["n", cfg.condition_dim], "z": ["n", cfg.latent_dim]},
            "outputs": {"pose": ["n", cfg.pose_dim]},
            "parity_max_abs": err,
        },
        "config": cfg.as_dict(),
        "parameters": {"total": knet.num_parameters(), "decoder": knet.num_parameters("decoder")},
        "latent": {"dim": cfg.latent_dim, "prior": "N(0, I)", "mode": "z = 0"},
        "normalisation": {
            "folded": True,
            "cond_mean": knet.cond_mean.tolist(),
            "cond_std": knet.cond_std.tolist(),
            "pose_mean": knet.pose_mean.tolist(),
            "pose_std": knet.pose_std.tolist(),
        },
        "training": state.get("summary", {}),
        "metrics": state.get("best_metrics", {}),
    }
    _write_text(out_dir / META_FILE, json.dumps(meta, indent=1) + "\n")
    _write_text(out_dir / CARD_FILE, model_card(meta))
    return meta


def _write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def model_card(meta: dict[str, Any]) -> str:
    """``MODEL_CARD.md`` from an export's ``knet.json``."""
    tr: dict[str, Any] = meta.get("training", {})
    data: dict[str, Any] = tr.get("data", {})
    metrics: dict[str, Any] = meta.get("metrics", {})
    p = meta["parameters"]
    lines = [
        "# KNET: keyframe grasp and place poses",
        "",
        f"Version `{meta['version']}`. Licence: Apache-2.0 (the weights, like the code).",
        "",
        "A conditional VAE (GOAL's GNet in spirit) that maps a keyframe problem -- the object's BPS in the",
        "standing frame, its pose there, the support height, the grasp type and the body shape (1,047 numbers,",
        "`favor.knet.features.condition`) -- and a latent `z` in R^16 to a whole-body pose (225 numbers:",
        "6D pelvis, body and right-hand rotations and a root offset, `favor.knet.features.pose_target`).",
        "Left-hand problems are mirrored to the right hand. Only the decoder ships (`knet.onnx`); `z = 0` is",
        "the prior's mode, other `z ~ N(0, I)` give other grasps. The keyframe engine refines the best of a",
        "few decoded samples with the eq. 1-4 losses and falls back to the optimizer when the gates fail.",
        "",
        "## Size",
        "",
        f"- parameters: {p['total']:,} in the cVAE, {p['decoder']:,} in the shipped decoder",
        f"- `knet.onnx`: {meta['onnx']['bytes'] / 2**20:.2f} MiB, opset {meta['onnx']['opset']}, "
        f"ONNX vs torch max |diff| {meta['onnx']['parity_max_abs']:.1e}",
        f"- architecture: {meta['config']['blocks']} residual blocks of {meta['config']['hidden']} in the "
        "encoder and the decoder each",
        "",
        "## Training data",
        "",
        f"- source: {', '.join(f'`{Path(str(f)).name}`' for f in data.get('folders', [data.get('source', '?')]))} "
        "-- the product's own keyframe generator (`favor data keyframes`; `favor data keyframes-from-sequences` "
        "for the keyframes of dataset sequences):",
        "  random tabletop scenes, the template instruction grounded, the eq. 1-4 optimizer's grasp and place",
        "  keyframes; only rows within the gates (hand-object <= 5 mm, SIV <= 2 cm^3, static penetration <= 5 mm)",
        f"- keyframes: {data.get('rows', '?')} ({data.get('grasp', '?')} grasp, {data.get('place', '?')} place, "
        f"{data.get('left', '?')} left-handed) from {data.get('samples', '?')} samples, "
        f"{data.get('objects', '?')} distinct objects",
        f"- split by sample (sha256 of the sample name, 8:1:1): train {data.get('train', '?')}, "
        f"val {data.get('val', '?')}, test {data.get('test', '?')} keyframes",
        f"- generator seed(s): {data.get('seeds', '?')}, other samples (captures): {data.get('other_samples', 0)}; "
        f"generator commit: {data.get('generator_commit', '?')} "
        "(HEAD of the repository holding the data when it was read)",
        f"- data hash (sha256 of the rows used): `{data.get('hash', '?')}`",
        f"- training: seed {tr.get('seed', '?')}, {tr.get('epochs', '?')} epochs, {tr.get('steps', '?')} steps, "
        f"{_fmt(tr.get('minutes', '?'))} min of training on {tr.get('threads', '?')} CPU thread(s) of a shared "
        f"machine; code commit "
        f"{tr.get('code_commit', '?')}",
        "",
        "## Validation metrics (best epoch, decoded at z = 0 unless noted)",
        "",
    ]
    if metrics:
        lines += ["| metric | value |", "| --- | --- |"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in metrics.items()]
    else:
        lines.append("(none recorded)")
    ref = tr.get("val_targets") or {}
    if ref:
        lines += ["", "The validation targets themselves (the optimizer's keyframes) read, by the same nearest-sample",
                  f"measures: contact share {_fmt(ref.get('contact_share'))}, hand-object "
                  f"{_fmt(ref.get('hand_object_mm'))} mm, penetration {_fmt(ref.get('penetration_mm'))} mm "
                  "(the approximation's floor; the gates use exact distances)."]  # fmt: skip
    lines += [
        "",
        "## Limitations",
        "",
        "- Trained on synthetic keyframes of the product's own optimizer, on the mannequin body with its",
        "  default shape; it imitates that optimizer (and its failure modes), not captured human grasps.",
        f"- Small data: {data.get('rows', '?')} keyframes over tabletop objects. Raw decoded poses are not",
        "  guaranteed to touch or to clear the object; they are a starting point for the refinement, which",
        "  the engine always runs, and the gates decide (fallback: the full optimizer).",
        "- Clutter and other scene objects are not in the condition; the refinement handles static collisions.",
        "",
    ]
    return "\n".join(lines)


__all__ = ["CARD_FILE", "META_FILE", "ONNX_FILE", "export", "export_decoder", "model_card", "parity"]
