"""`make export-owlvit MODEL_DIR=… [OUT_DIR=…]`: a local OWL-ViT checkpoint → ONNX (fp32 + int8).

    python scripts/export_owlvit.py MODEL_DIR OUT_DIR [--no-int8] [--conv-patch] [--eager-attention] [--opset 17]

MODEL_DIR is a transformers checkpoint folder (config.json, weights, tokenizer
files) that is already on this machine; nothing is downloaded.  Afterwards
point the service at it:

    FAVOR_DETECT_BACKEND=owlvit FAVOR_DETECT_OWLVIT_MODEL=OUT_DIR/owlvit_int8.onnx

Needs torch, transformers, onnx and onnxruntime (export-time dependencies).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _say(text: str, *, err: bool = False) -> None:
    (sys.stderr if err else sys.stdout).write(text + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model_dir", type=Path, help="local transformers OWL-ViT checkpoint folder")
    ap.add_argument("out_dir", type=Path, help="where the ONNX files, tokenizer.json and owlvit.json go")
    ap.add_argument("--no-int8", action="store_true", help="skip the int8 dynamic quantization")
    ap.add_argument(
        "--conv-patch",
        action="store_true",
        help="keep the patch embedding a Conv (fp32 in the int8 graph; the earlier export, for comparison)",
    )
    ap.add_argument(
        "--eager-attention",
        action="store_true",
        help="trace the vision attention as transformers writes it (MatMul/Softmax), not one MultiHeadAttention node",
    )
    ap.add_argument("--opset", type=int, default=17)
    args = ap.parse_args(argv)
    if not (args.model_dir / "config.json").is_file():
        _say(f"export-owlvit: {args.model_dir} has no config.json (expected a save_pretrained folder)", err=True)
        return 2
    from favor.grounding.owlvit_export import export_owlvit

    t0 = time.perf_counter()
    try:
        result = export_owlvit(
            args.model_dir,
            args.out_dir,
            quantize=not args.no_int8,
            patch_matmul=not args.conv_patch,
            fused_attention=not args.eager_attention,
            opset=args.opset,
        )
    except ImportError as e:  # torch / transformers / onnx are export-time dependencies only
        _say(f"export-owlvit: missing export dependency: {e.name or e}", err=True)
        return 2
    for name, path in (
        ("fp32", result.fp32),
        ("int8", result.int8),
        ("tokenizer", result.tokenizer),
        ("meta", result.meta),
    ):
        if path is not None:
            size = path.stat().st_size / 1e6
            _say(f"{name:>9}: {path} ({size:.1f} MB)")
    if result.tokenizer is None:
        _say("warning: no tokenizer.json could be written; put the checkpoint's tokenizer.json beside it", err=True)
    _say(f"exported in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
