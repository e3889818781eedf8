"""Export a local transformers OWL-ViT checkpoint to ONNX (fp32 + int8 dynamic quantization).

Run ``scripts/export_owlvit.py MODEL_DIR OUT_DIR`` (``make export-owlvit MODEL_DIR=…``).
``MODEL_DIR`` is a folder as ``save_pretrained`` writes it (``config.json``,
weights, tokenizer files); nothing is downloaded.  ``OUT_DIR`` receives:

- ``owlvit_fp32.onnx`` and ``owlvit_int8.onnx`` (weights of linear layers
  quantized to int8, activations dynamic — onnxruntime's ``quantize_dynamic``);
  the patch embedding is exported as a MatMul (see :func:`_patch_matmul`), so
  int8 covers it too;
- ``tokenizer.json`` (the checkpoint's fast tokenizer, loaded at run time with
  the ``tokenizers`` package only);
- ``owlvit.json``: image size, patch size, text length, normalization and the
  graph's input/output names, read by :mod:`favor.grounding.detect_owlvit`.

Graph: ``pixel_values (B, 3, S, S)``, ``input_ids (Q, L)`` and
``attention_mask (Q, L)`` → ``logits (B, P, Q)`` and ``pred_boxes (B, P, 4)``
(cxcywh in [0, 1] of the square input).  Unlike transformers' forward, which
takes ``B × Q`` text rows, the text is encoded once and shared by every image:
all views are asked the same queries.

The vision tower's attention core is one onnxruntime ``MultiHeadAttention``
node per layer (see :func:`_fused_attention`); the text tower is traced as
transformers writes it.  Where the int8 time goes and what was measured and
rejected (transformer fusion, QDQ static quantization, reduce_range,
per-channel scales, a separate text graph, one run per view): the performance
section of docs/rendering.md.

Only this module imports torch/transformers/onnx; the runtime needs onnxruntime,
tokenizers, numpy and pillow.
"""

from __future__ import annotations

import json
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
INPUT_NAMES = ("pixel_values", "input_ids", "attention_mask")
OUTPUT_NAMES = ("logits", "pred_boxes")


@dataclass(frozen=True)
class ExportResult:
    fp32: Path
    int8: Path | None
    tokenizer: Path | None
    meta: Path


def _wrapper(model: Any) -> Any:
    import torch

    class OwlVitDetectionGraph(torch.nn.Module):
        """Images and shared text queries → per-patch query logits and boxes."""

        def __init__(self, det: Any) -> None:
            super().__init__()
            self.det = det

        def forward(self, pixel_values: Any, input_ids: Any, attention_mask: Any) -> tuple[Any, Any]:
            feature_map, _ = self.det.image_embedder(pixel_values=pixel_values)
            b, h, w, d = feature_map.shape
            image_feats = feature_map.reshape(b, h * w, d)
            text = self.det.owlvit.get_text_features(input_ids=input_ids, attention_mask=attention_mask)
            query = text.pooler_output if hasattr(text, "pooler_output") else text
            query = query.unsqueeze(0).expand(b, -1, -1)
            logits, _ = self.det.class_predictor(image_feats, query, None)
            boxes = self.det.box_predictor(image_feats, feature_map)
            return logits, boxes

    return OwlVitDetectionGraph(model).eval()


def export_model(
    model: Any,
    out_dir: Path,
    *,
    text_len: int = 16,
    opset: int = 17,
    patch_matmul: bool = True,
    fused_attention: bool = True,
) -> Path:
    """Trace ``model`` (an ``OwlViTForObjectDetection``) into ``out_dir/owlvit_fp32.onnx``.

    ``patch_matmul``: trace the patch embedding as patchify + MatMul (the same
    function as the stride-``p`` Conv) so that int8 quantization reaches it.
    ``fused_attention``: trace the vision tower's attention core as one
    onnxruntime ``MultiHeadAttention`` node (:func:`_fused_attention`).  Both
    are swapped in for the trace only; the caller's model is handed back unchanged.
    """
    import torch

    cfg = model.config
    size = int(cfg.vision_config.image_size)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "owlvit_fp32.onnx"
    graph = _wrapper(model)
    pixel = torch.zeros(2, 3, size, size)
    ids = torch.ones(3, text_len, dtype=torch.int64)
    mask = torch.ones(3, text_len, dtype=torch.int64)
    embeddings = model.owlvit.vision_model.embeddings
    conv = embeddings.patch_embedding
    layers = list(model.owlvit.vision_model.encoder.layers)
    attns = [layer.self_attn for layer in layers]
    try:
        if patch_matmul:
            embeddings.patch_embedding = _patch_matmul(conv)
        if fused_attention:
            for layer in layers:
                layer.self_attn = _fused_attention(layer.self_attn)
        # tracing warns about shape-dependent Python branches in transformers' mask code; the text length is
        # fixed (text_len) and the mask is always passed, so the traced branch is the one used at run time
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.filterwarnings("ignore", message=".*aten::index.*")
            # the TorchScript exporter is deprecated but still the one that needs no onnxscript and traces
            # OWL-ViT in seconds; switch to dynamo=True when onnxscript is a dependency anyway
            warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.onnx.*|favor\.grounding.*")
            torch.onnx.export(
                graph,
                (pixel, ids, mask),
                str(path),
                input_names=list(INPUT_NAMES),
                output_names=list(OUTPUT_NAMES),
                dynamic_axes={
                    "pixel_values": {0: "images"},
                    "input_ids": {0: "queries"},
                    "attention_mask": {0: "queries"},
                    "logits": {0: "images", 2: "queries"},
                    "pred_boxes": {0: "images"},
                },
                opset_version=opset,
                dynamo=False,
                external_data=False,
            )
    finally:
        embeddings.patch_embedding = conv
        for layer, attn in zip(layers, attns, strict=True):
            layer.self_attn = attn
    return path


def _fused_attention(attn: Any) -> Any:
    """OWL-ViT's vision self-attention with its core as one onnxruntime ``MultiHeadAttention`` node.

    Traced, transformers' attention is 4 Transposes, two batched MatMuls and a
    Softmax per layer; the contrib op reads ``q, k, v (B, S, D)`` as they come
    out of the projections and runs Q·Kᵀ, Softmax and ·V per head in one kernel
    (−2 to −3 % CPU per call on the base model; see docs/rendering.md).  The
    projections stay ordinary Linear layers, so int8 quantization still covers
    them.  In torch (for the trace) it is ``scaled_dot_product_attention`` with
    OWL-ViT's scale; vision attention has no mask.  The graph then needs
    onnxruntime (``com.microsoft`` domain), which is the only runtime used.
    """
    import torch

    heads, scale = int(attn.num_heads), float(attn.scale)

    class _MultiHeadAttention(torch.autograd.Function):
        @staticmethod
        def forward(ctx: Any, q: Any, k: Any, v: Any) -> Any:
            b, s, d = q.shape
            qh, kh, vh = (t.reshape(b, s, heads, d // heads).transpose(1, 2) for t in (q, k, v))
            out = torch.nn.functional.scaled_dot_product_attention(qh, kh, vh, scale=scale)
            return out.transpose(1, 2).reshape(b, s, d)

        @staticmethod
        def symbolic(g: Any, q: Any, k: Any, v: Any) -> Any:
            out = g.op("com.microsoft::MultiHeadAttention", q, k, v, num_heads_i=heads, scale_f=scale)
            out.setType(q.type())
            return out

    class FusedSelfAttention(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.inner = attn

        def forward(self, hidden_states: Any, attention_mask: Any = None, **kwargs: Any) -> tuple[Any, None]:
            if attention_mask is not None:
                raise ValueError("the fused attention is for OWL-ViT's vision tower, which has no attention mask")
            a = self.inner
            q, k, v = a.q_proj(hidden_states), a.k_proj(hidden_states), a.v_proj(hidden_states)
            return a.out_proj(_MultiHeadAttention.apply(q, k, v)), None

    return FusedSelfAttention()


def _patch_matmul(conv: Any) -> Any:
    """A stride = kernel = ``p`` ``Conv2d`` without bias as patchify + MatMul: ``(B, C, H, W)`` → ``(B, D, H/p, W/p)``.

    The Conv costs ~7 % of the int8 base model in fp32 and ``quantize_dynamic``
    leaves Convs alone; as a MatMul with a constant ``(C·p·p, D)`` weight it is
    quantized like every other linear layer.  Its input is the normalized 8-bit
    image, which the per-tensor u8 activation quantization represents almost
    exactly (step ≈ one grey level).
    """
    import torch

    d, c, p, _ = conv.weight.shape

    class PatchMatMul(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            # transformers reads the embedding's dtype from ``.weight``
            self.weight = torch.nn.Parameter(conv.weight.detach().reshape(d, c * p * p).t().contiguous())

        def forward(self, x: Any) -> Any:
            gh, gw = x.shape[2] // p, x.shape[3] // p
            patches = x.reshape(-1, c, gh, p, gw, p).permute(0, 2, 4, 1, 3, 5).reshape(-1, gh, gw, c * p * p)
            return (patches @ self.weight).permute(0, 3, 1, 2)

    if conv.bias is not None or tuple(conv.stride) != (p, p) or tuple(conv.kernel_size) != (p, p):
        raise ValueError("patch_matmul expects a bias-free Conv2d with stride == kernel size (OWL-ViT's)")
    return PatchMatMul()


def quantize_int8(fp32: Path, out: Path) -> Path:
    """Dynamic int8 quantization of ``fp32``: weights int8 (signed, per tensor), activations uint8 at run time.

    Quantized: MatMul/Gemm with a constant weight (``MatMulConstBOnly``), the
    patch embedding included when exported as a MatMul.  Attention's
    activation × activation products (inside ``MultiHeadAttention``), Softmax,
    LayerNorm and GELU stay fp32: more accurate, and on CPU faster than
    quantizing them on the fly.  u8 activations × s8 weights is MLAS's fastest
    pair on every x86 CPU (AVX2: ``vpmaddubsw``, ~2× its fp32 GEMM; VNNI
    CPUs: ``vpdpbusd``).  On AVX2 without VNNI ``vpmaddubsw`` saturates a pair
    of products at ±32767, which ``reduce_range`` (7-bit weights) avoids; on the
    random base model it cost more accuracy than the saturation does (logit
    correlation with fp32 0.991 vs 0.996), so weights keep the full 8 bits.
    """
    from onnxruntime.quantization import QuantType, quantize_dynamic

    quantize_dynamic(
        str(fp32),
        str(out),
        weight_type=QuantType.QInt8,
        op_types_to_quantize=["MatMul", "Gemm"],
        extra_options={"MatMulConstBOnly": True},
    )
    return out


def _pad_token(model_dir: Path) -> str:
    """The checkpoint's pad token (OWL-ViT's processor pads with ``!``)."""
    for name in ("special_tokens_map.json", "tokenizer_config.json"):
        path = model_dir / name
        if path.is_file():
            pad = json.loads(path.read_text()).get("pad_token")
            if isinstance(pad, dict):
                pad = pad.get("content")
            if isinstance(pad, str) and pad:
                return pad
    return "!"


def write_meta(model: Any, out_dir: Path, *, text_len: int, source: str, pad_token: str = "!") -> Path:
    cfg = model.config
    meta = {
        "format": "favor.owlvit-onnx/v1",
        "source": source,
        "image_size": int(cfg.vision_config.image_size),
        "patch_size": int(cfg.vision_config.patch_size),
        "text_len": text_len,
        "pad_token": pad_token,
        "image_mean": list(CLIP_MEAN),
        "image_std": list(CLIP_STD),
        "inputs": list(INPUT_NAMES),
        "outputs": list(OUTPUT_NAMES),
        "box_format": "cxcywh, normalized to the square (padded) input",
    }
    path = out_dir / "owlvit.json"
    path.write_text(json.dumps(meta, indent=2))
    return path


def _copy_tokenizer(model_dir: Path, out_dir: Path) -> Path | None:
    src = model_dir / "tokenizer.json"
    if src.is_file():
        dst = out_dir / "tokenizer.json"
        shutil.copyfile(src, dst)
        return dst
    try:  # a checkpoint with only vocab.json + merges.txt: let transformers build the fast tokenizer
        from transformers import AutoTokenizer

        tok = AutoTokenizer.from_pretrained(str(model_dir), local_files_only=True)
    except (OSError, ValueError):
        return None
    tok.save_pretrained(str(out_dir / "_tok"))
    dst = out_dir / "tokenizer.json"
    shutil.move(str(out_dir / "_tok" / "tokenizer.json"), dst)
    shutil.rmtree(out_dir / "_tok", ignore_errors=True)
    return dst


def export_owlvit(
    model_dir: str | Path,
    out_dir: str | Path,
    *,
    quantize: bool = True,
    patch_matmul: bool = True,
    fused_attention: bool = True,
    text_len: int = 16,
    opset: int = 17,
) -> ExportResult:
    """Export the checkpoint in ``model_dir`` (local files only) into ``out_dir``; the paths written."""
    from transformers import OwlViTForObjectDetection

    model_dir, out_dir = Path(model_dir), Path(out_dir)
    model = OwlViTForObjectDetection.from_pretrained(str(model_dir), local_files_only=True).eval()
    fp32 = export_model(
        model,
        out_dir,
        text_len=text_len,
        opset=opset,
        patch_matmul=patch_matmul,
        fused_attention=fused_attention,
    )
    int8 = quantize_int8(fp32, out_dir / "owlvit_int8.onnx") if quantize else None
    tok = _copy_tokenizer(model_dir, out_dir)
    meta = write_meta(model, out_dir, text_len=text_len, source=str(model_dir.name), pad_token=_pad_token(model_dir))
    return ExportResult(fp32, int8, tok, meta)
