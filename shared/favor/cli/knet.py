"""``favor knet train|export|info``: KNET's training recipe, its ONNX export and the shipped card."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from favor.cli import EXIT_OK, emit, progress
from favor.errors import FavorError, invalid_request


def register(sub: argparse._SubParsersAction, evaluations: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "knet",
        help="KNET, the keyframe cVAE: train on keyframe shards, export the decoder to ONNX, show the card",
        description="See docs/knet.md.",
    )
    ks = p.add_subparsers(dest="knet_command", metavar="SUBCOMMAND", required=True)

    t = ks.add_parser(
        "train",
        help="train (or resume) KNET on a keyframe folder (favor data keyframes output)",
        description="Reads DIR's keyframe shards and unpacked part files, keeps the rows within the gates, "
        "splits 8:1:1 by sample, trains within --minutes (features included) and writes "
        "CKPT_DIR/checkpoint.pt after every epoch; a folder with a checkpoint of the same data resumes. "
        "Prints validation metrics per epoch on stderr and the final state's summary JSON on stdout.",
    )
    t.add_argument(
        "--data", type=Path, required=True, action="append",
        help="keyframe folder (keyframes-XXXX.npz, parts/); repeat it to train on several together",
    )  # fmt: skip
    t.add_argument("-o", "--out", type=Path, required=True, help="checkpoint folder (e.g. models/knet)")
    t.add_argument("--minutes", type=float, default=45.0, help="wall-clock budget of the run (default 45)")
    t.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    t.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    t.add_argument("--epochs", type=int, default=None, help="stop after this many epochs (default: the budget)")
    t.add_argument("--cache", type=Path, default=None,
                   help="feature cache .npz, shared between runs (default CKPT_DIR/features.npz)")  # fmt: skip
    t.add_argument("--no-progress", action="store_true", help="no progress bars (the epoch lines stay)")
    t.set_defaults(handler=cmd_train)

    e = ks.add_parser(
        "export",
        help="export a checkpoint's best decoder: OUT_DIR/knet.onnx, knet.json and MODEL_CARD.md",
        description="Checks the ONNX graph against torch (max |diff| <= 1e-4) and its size (<= 25 MiB); "
        "prints knet.json without the normalisation arrays.",
    )
    e.add_argument("checkpoint", type=Path, help="checkpoint folder of `favor knet train`")
    e.add_argument("-o", "--out", type=Path, required=True, help="output folder (shipped: shared/favor/weights/knet)")
    e.set_defaults(handler=cmd_export)

    i = ks.add_parser("info", help="print a KNET weights folder's knet.json (default: the shipped weights)")
    i.add_argument("dir", type=Path, nargs="?", default=None, help="weights folder (default: the shipped one)")
    i.add_argument("--full", action="store_true", help="include the normalisation arrays")
    i.set_defaults(handler=cmd_info)


def _brief(meta: dict) -> dict:
    out = dict(meta)
    if "normalisation" in out:
        out["normalisation"] = {"folded": out["normalisation"].get("folded", True)}
    return out


def cmd_train(args: argparse.Namespace) -> int:
    from favor.knet.train import TrainConfig, train

    if not (math.isfinite(args.minutes) and 0 < args.minutes <= 24 * 60):
        raise invalid_request(f"--minutes must be in (0, 1440], got {args.minutes}")
    if not 1 <= args.threads <= 256:
        raise invalid_request(f"--threads must be in [1, 256], got {args.threads}")
    if args.seed < 0:
        raise invalid_request(f"--seed must be >= 0, got {args.seed}")
    if args.epochs is not None and args.epochs < 1:
        raise invalid_request(f"--epochs must be >= 1, got {args.epochs}")
    for folder in args.data:
        if not folder.is_dir():
            raise FavorError("invalid-keyframes", f"{folder}: no such folder")
    cfg = TrainConfig(minutes=args.minutes, seed=args.seed, threads=args.threads)
    if args.epochs is not None:
        cfg.max_epochs = args.epochs
    state = train(
        args.data if len(args.data) > 1 else args.data[0],
        args.out,
        cfg,
        cache=args.cache,
        progress=not args.no_progress,
        log=progress,
    )
    emit({"checkpoint": str(args.out / "checkpoint.pt"), **state.get("summary", {}),
          "best_metrics": state.get("best_metrics", {})})  # fmt: skip
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from favor.knet.export import export

    meta = export(args.checkpoint, args.out)
    progress(f"wrote {args.out / 'knet.onnx'} ({meta['onnx']['bytes'] / 2**20:.2f} MiB, parity "
             f"{meta['onnx']['parity_max_abs']:.1e})")  # fmt: skip
    emit(_brief(meta))
    return EXIT_OK


def cmd_info(args: argparse.Namespace) -> int:
    from favor.knet.runtime import META_FILE, shipped_weights

    folder = args.dir if args.dir is not None else shipped_weights()
    path = folder / META_FILE if folder.is_dir() or folder.suffix != ".json" else folder
    if not path.is_file():
        raise FavorError("model-unavailable", f"no {META_FILE} at {path}", 503, "Model unavailable")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FavorError("model-unavailable", f"cannot read {path}: {e}", 503, "Model unavailable") from e
    emit(meta if args.full else _brief(meta))
    return EXIT_OK
