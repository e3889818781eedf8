"""Training INET: windows from a dataset folder, one model per segment kind, resumable checkpoints.

``favor inet train --data DIR -o CKPT_DIR`` builds the windows of the index's train and val splits
(:mod:`favor.inet.windows`; cached as ``windows-*.npz`` in the checkpoint folder), then trains each
requested model (``0g``, ``gp``) for its share of ``--minutes`` of wall time: Adam on the L1 loss of
the normalised changes, a cosine learning rate over the time budget, validation every
``val_every_s`` seconds.  ``CKPT_DIR/<kind>.pt`` holds the weights, the optimizer, the step, the
time trained and the validation history; running the command again on the same folder resumes it
until the budget (the total for that model) is spent.

Validation metrics (val split, no augmentation beyond the mirrored copies): ``l1`` (the loss),
``pelvis_mm`` (pelvis error at the last predicted frame), ``rot6d`` (mean absolute 6D error), each
beside ``still_*``, the same for a prediction of no motion, which a model must beat.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.errors import FavorError
from favor.inet.features import BODY_JOINTS, FRAME_DIM, HORIZON
from favor.inet.model import MNet, NetConfig
from favor.inet.windows import KINDS, Kind, build_windows

CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class TrainConfig:
    """Training budget and hyper-parameters."""

    minutes: float = 20.0
    """Wall-clock minutes per model (the total, across resumed runs)."""
    seed: int = 0
    threads: int = 2
    batch: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-5
    stride: int = 2
    """Every ``stride``-th frame of a segment makes a window."""
    mirror: bool = True
    yaw_jitter: float = 0.3
    """Radians: the canonical heading's jitter per window."""
    val_every_s: float = 60.0
    limit: int | None = None
    """Sequences per split (None: all) -- for quick runs."""


def _data_key(data: Path, cfg: TrainConfig) -> str:
    index = (data / "index.json").read_bytes()
    raw = index + json.dumps([cfg.stride, cfg.mirror, cfg.yaw_jitter, cfg.seed, cfg.limit]).encode()
    return hashlib.sha256(raw).hexdigest()[:12]


def load_windows(data: Path, out: Path, cfg: TrainConfig, progress: bool = True) -> dict[str, dict[Kind, tuple]]:
    """``{split: {kind: (X, Y)}}`` for train and val, built once and cached in ``out``."""
    if not (data / "index.json").is_file():
        raise FavorError("invalid-dataset-index", f"{data}: no index.json (run `favor dataset build {data}`)")
    key = _data_key(data, cfg)
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, dict[Kind, tuple]] = {}
    for split in ("train", "val"):
        path = out / f"windows-{split}-{key}.npz"
        if path.is_file():
            with np.load(path) as z:
                result[split] = {k: (z[f"{k}_x"], z[f"{k}_y"]) for k in KINDS if f"{k}_x" in z.files}
            continue
        w = build_windows(
            data, split, mirror=cfg.mirror, stride=cfg.stride, yaw_jitter=cfg.yaw_jitter if split == "train" else 0.0,
            seed=cfg.seed, limit=cfg.limit, progress=progress,
        )  # fmt: skip
        arrays = {f"{k}_{n}": a for k, (x, y) in w.items() for n, a in (("x", x), ("y", y))}
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **arrays)  # type: ignore[arg-type]
        tmp.replace(path)
        result[split] = w
    return result


def val_metrics(net: MNet, x: torch.Tensor, y: torch.Tensor, batch: int = 4096) -> dict[str, float]:
    """Validation metrics (see the module docstring), the model in eval mode."""
    net.eval()
    preds = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            preds.append(net(x[i : i + batch]))
    p = torch.cat(preds)
    out: dict[str, float] = {}
    for name, guess in (("", p), ("still_", torch.zeros_like(p))):
        norm = ((guess - net.y_mean) / net.y_std - (y - net.y_mean) / net.y_std).abs().mean()
        g = guess.reshape(-1, HORIZON, FRAME_DIM)
        t = y.reshape(-1, HORIZON, FRAME_DIM)
        pel = (g[:, -1, BODY_JOINTS * 6 :] - t[:, -1, BODY_JOINTS * 6 :]).norm(dim=-1).mean()
        rot = (g[..., : BODY_JOINTS * 6] - t[..., : BODY_JOINTS * 6]).abs().mean()
        out[f"{name}l1"] = float(norm)
        out[f"{name}pelvis_mm"] = 1000.0 * float(pel)
        out[f"{name}rot6d"] = float(rot)
    net.train()
    return out


def _lr(cfg: TrainConfig, frac: float) -> float:
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(frac, 1.0))))


def train_model(
    kind: Kind,
    train_xy: tuple[np.ndarray, np.ndarray],
    val_xy: tuple[np.ndarray, np.ndarray],
    ckpt: Path,
    cfg: TrainConfig,
    net_config: NetConfig | None = None,
    *,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train (or resume) one model until its budget is spent; returns the final checkpoint's summary."""
    torch.set_num_threads(max(1, cfg.threads))
    torch.manual_seed(cfg.seed)
    x, y = torch.as_tensor(train_xy[0]), torch.as_tensor(train_xy[1])
    vx, vy = torch.as_tensor(val_xy[0]), torch.as_tensor(val_xy[1])
    state: dict[str, Any] | None = torch.load(ckpt, weights_only=False) if ckpt.is_file() else None
    net = MNet(NetConfig(**state["net"]) if state else net_config)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if state is not None:
        if state.get("version") != CHECKPOINT_VERSION or state.get("kind") != kind:
            raise FavorError("invalid-checkpoint", f"{ckpt}: not a version {CHECKPOINT_VERSION} {kind!r} checkpoint")
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step, elapsed, history = int(state["step"]), float(state["elapsed_s"]), list(state["history"])
        log(f"inet {kind}: resuming {ckpt} at step {step} ({elapsed / 60:.1f} min trained)")
    else:
        net.set_normalisation(x, y)
        step, elapsed, history = 0, 0.0, []
    budget = 60.0 * cfg.minutes
    gen = torch.Generator().manual_seed(cfg.seed + step)
    n = len(x)
    batch = max(1, min(cfg.batch, n))

    def save() -> None:
        doc = {
            "version": CHECKPOINT_VERSION, "kind": kind, "model": net.state_dict(), "optimizer": opt.state_dict(),
            "step": step, "elapsed_s": elapsed, "history": history, "net": net.config.dict(), "train": asdict(cfg),
            "windows": {"train": n, "val": len(vx)}, "parameters": net.num_parameters(),
        }  # fmt: skip
        tmp = ckpt.with_suffix(".tmp")
        torch.save(doc, tmp)
        tmp.replace(ckpt)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(budget), initial=min(int(elapsed), int(budget)), desc=f"inet {kind}", unit="s")
    last_val = elapsed
    net.train()
    while elapsed < budget:
        t0 = time.perf_counter()
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n - batch + 1, batch):
            for g in opt.param_groups:
                g["lr"] = _lr(cfg, elapsed / budget)
            rows = perm[i : i + batch]
            loss = (net.normalised(x[rows]) - (y[rows] - net.y_mean) / net.y_std).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            now = time.perf_counter()
            elapsed += now - t0
            t0 = now
            if bar is not None and step % 20 == 0:
                bar.n = min(int(elapsed), int(budget))
                bar.set_postfix(loss=f"{float(loss):.4f}", step=step)
                bar.refresh()
            if elapsed - last_val >= cfg.val_every_s or elapsed >= budget:
                m = val_metrics(net, vx, vy)
                history.append({"step": step, "elapsed_s": round(elapsed, 1), "train_l1": float(loss.detach()), **m})
                log(f"inet {kind} step {step} val " + " ".join(f"{k}={v:.4f}" for k, v in m.items()))
                save()
                last_val = elapsed
                t0 = time.perf_counter()
            if elapsed >= budget:
                break
    if bar is not None:
        bar.close()
    if not history or history[-1]["step"] != step:
        m = val_metrics(net, vx, vy)
        history.append({"step": step, "elapsed_s": round(elapsed, 1), **m})
    save()
    return {"kind": kind, "step": step, "elapsed_s": elapsed, "windows": n, "val": history[-1]}


def train(
    data: Path,
    out: Path,
    kinds: tuple[Kind, ...] = KINDS,
    cfg: TrainConfig | None = None,
    *,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """``favor inet train``: windows (cached), then each model in ``kinds`` (``out/<kind>.pt``)."""
    cfg = cfg or TrainConfig()
    torch.set_num_threads(max(1, cfg.threads))
    windows = load_windows(Path(data), Path(out), cfg, progress)
    results = []
    for kind in kinds:
        if kind not in windows["train"] or kind not in windows["val"]:
            raise FavorError("invalid-dataset", f"{data}: no {kind} windows in the train or val split")
        log(f"inet {kind}: {len(windows['train'][kind][0])} train, {len(windows['val'][kind][0])} val windows")
        results.append(
            train_model(kind, windows["train"][kind], windows["val"][kind], Path(out) / f"{kind}.pt", cfg,
                        progress=progress, log=log)
        )  # fmt: skip
    return results
