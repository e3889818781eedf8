"""``owlvit``: OWL-ViT (Minderer et al. 2022) exported to ONNX, run with onnxruntime.

The model files come from :mod:`favor.grounding.owlvit_export` (``make
export-owlvit``): an ONNX graph, ``tokenizer.json`` and ``owlvit.json`` side by
side.  Nothing is downloaded; tokenization uses the ``tokenizers`` package on
the exported ``tokenizer.json``.

Pre-processing (as the OWL-ViT image processor): pad to a square at the
bottom/right with the CLIP mean colour (a no-op for the renderer's square
views), bicubic resize to the model's input size, scale to [0, 1], normalize by
the CLIP mean / std.  Text: each query put into ``DetectSettings.prompt``,
lower-cased by the tokenizer, ``<|startoftext|> … <|endoftext|>`` truncated /
padded to the model's text length (pad token ``!``, attention mask 0).

Decoding: per query, patch scores ``sigmoid(logit)``; boxes cxcywh in [0, 1] of
the padded square → xyxy pixels, clipped to the image; score threshold (0.1, as
the model card's examples), greedy NMS per query at IoU 0.3 (the value
transformers uses for OWL-ViT's image-guided detection), top
``max_per_view`` per query and view.  Every query is scored independently, so
one patch may answer two queries ("mug" and "cup").
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from favor.errors import FavorError
from favor.grounding.detect import Detection2D, DetectionQuery, Detector, DetectSettings, nms

if TYPE_CHECKING:
    from favor.grounding.render import View

CLIP_MEAN = np.array([0.48145466, 0.4578275, 0.40821073], dtype=np.float32)
CLIP_STD = np.array([0.26862954, 0.26130258, 0.27577711], dtype=np.float32)


@dataclass(frozen=True)
class OwlVitMeta:
    """What the runtime needs to know about an exported graph (``owlvit.json``)."""

    image_size: int
    text_len: int = 16
    pad_token: str = "!"
    image_mean: tuple[float, ...] = tuple(CLIP_MEAN.tolist())
    image_std: tuple[float, ...] = tuple(CLIP_STD.tolist())

    @classmethod
    def load(cls, path: Path) -> OwlVitMeta:
        raw = json.loads(path.read_text())
        return cls(
            int(raw["image_size"]),
            int(raw.get("text_len", 16)),
            str(raw.get("pad_token", "!")),
            tuple(raw.get("image_mean", CLIP_MEAN.tolist())),
            tuple(raw.get("image_std", CLIP_STD.tolist())),
        )


def _model_error(detail: str) -> FavorError:
    return FavorError("detector-unavailable", detail, 503, "Detector unavailable")


class OwlVitRuntime:
    """An onnxruntime session over an exported OWL-ViT plus its tokenizer."""

    def __init__(self, model: Path, tokenizer: Path | None = None, *, threads: int = 2) -> None:
        import onnxruntime as ort
        from tokenizers import Tokenizer

        model = Path(model)
        tok_path = Path(tokenizer) if tokenizer is not None else model.parent / "tokenizer.json"
        for p, what in ((model, "OWL-ViT ONNX file"), (tok_path, "tokenizer.json")):
            if not p.is_file():
                raise _model_error(f"{what} not found at {p}; export one with `make export-owlvit MODEL_DIR=…`")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1  # one chain of large GEMMs: nothing to run side by side
        # idle workers sleep instead of spinning between ops: the service shares its few cores with
        # rendering and other workers, and a spinning pool steals them (~7 % per call with 2 cores, one busy)
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(str(model), sess_options=opts, providers=["CPUExecutionProvider"])
            self.tokenizer = Tokenizer.from_file(str(tok_path))
        except Exception as e:  # onnxruntime raises its own exception types for bad files
            raise _model_error(f"cannot load the OWL-ViT model {model}: {e}") from e
        meta_path = model.parent / "owlvit.json"
        if meta_path.is_file():
            self.meta = OwlVitMeta.load(meta_path)
        else:  # a graph exported elsewhere: take the size from its input shape
            shape = self.session.get_inputs()[0].shape
            if not isinstance(shape[-1], int):
                raise _model_error(f"{model} has no owlvit.json beside it and a dynamic image size")
            self.meta = OwlVitMeta(image_size=int(shape[-1]))
        self.tokenizer.enable_truncation(self.meta.text_len)
        pad = self.tokenizer.token_to_id(self.meta.pad_token)
        self.pad_id = 0 if pad is None else int(pad)

    def encode_text(self, texts: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """``(input_ids, attention_mask)``, each ``(Q, text_len)`` int64."""
        n = self.meta.text_len
        ids = np.full((len(texts), n), self.pad_id, dtype=np.int64)
        mask = np.zeros((len(texts), n), dtype=np.int64)
        for i, enc in enumerate(self.tokenizer.encode_batch(list(texts))):
            k = min(len(enc.ids), n)
            ids[i, :k] = enc.ids[:k]
            mask[i, :k] = 1
        return ids, mask

    def preprocess(self, images: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 images ``(H, W, 3)`` → ``pixel_values (B, 3, S, S)`` float32 and padded sides ``(B,)`` px."""
        size = self.meta.image_size
        mean = np.asarray(self.meta.image_mean, dtype=np.float32)
        std = np.asarray(self.meta.image_std, dtype=np.float32)
        out = np.empty((len(images), 3, size, size), dtype=np.float32)
        sides = np.empty(len(images), dtype=np.float64)
        scale, offset = 1.0 / (255.0 * std), mean / std  # (x / 255 - mean) / std as one multiply-add
        for i, img in enumerate(images):
            h, w = img.shape[:2]
            side = max(h, w)
            if h == w:  # the renderer's views: nothing to pad
                square = np.ascontiguousarray(img[..., :3])
            else:
                square = np.empty((side, side, 3), dtype=np.uint8)
                square[...] = np.round(mean * 255).astype(np.uint8)
                square[:h, :w] = img[..., :3]
            resized = _resize_bicubic(square, size)
            # written plane by plane into the batch: no float (S, S, 3) temporaries and no transpose copy
            # (~2 ms instead of ~17 ms per 768 px view, the same float32 arithmetic)
            for c in range(3):
                np.multiply(resized[..., c], scale[c], out=out[i, c])
                out[i, c] -= offset[c]
            sides[i] = side
        return out, sides

    def run(self, images: Sequence[np.ndarray], texts: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(logits (B, P, Q), boxes_cxcywh (B, P, 4), padded sides (B,))`` for every image and query."""
        pixels, sides = self.preprocess(images)
        ids, mask = self.encode_text(texts)
        logits, boxes = self.session.run(None, {"pixel_values": pixels, "input_ids": ids, "attention_mask": mask})
        return np.asarray(logits), np.asarray(boxes), sides


def _resize_bicubic(image: np.ndarray, size: int) -> np.ndarray:
    """Bicubic resize to ``size × size`` (OpenCV when installed — ~10× faster — else Pillow)."""
    try:
        import cv2
    except ImportError:
        from PIL import Image

        return np.asarray(Image.fromarray(image).resize((size, size), Image.Resampling.BICUBIC))
    return np.asarray(cv2.resize(image, (size, size), interpolation=cv2.INTER_CUBIC))


def decode(
    logits: np.ndarray,
    boxes_cxcywh: np.ndarray,
    side: float,
    image_hw: tuple[int, int],
    *,
    score_threshold: float,
    nms_iou: float,
    max_per_query: int,
) -> list[tuple[int, np.ndarray, float]]:
    """One image's raw outputs (``(P, Q)`` logits, ``(P, 4)`` boxes) → ``(query, box_xyxy px, score)``."""
    scores = 1.0 / (1.0 + np.exp(-np.clip(logits.astype(np.float64), -60.0, 60.0)))  # no overflow at ±inf
    cx, cy, bw, bh = (boxes_cxcywh[:, k].astype(np.float64) for k in range(4))
    xyxy = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1) * side
    h, w = image_hw
    xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0.0, w)
    xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0.0, h)
    valid = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])
    out: list[tuple[int, np.ndarray, float]] = []
    for q in range(scores.shape[1]):
        cand = np.flatnonzero(valid & (scores[:, q] >= score_threshold))
        if cand.size == 0:
            continue
        keep = cand[nms(xyxy[cand], scores[cand, q], nms_iou)][:max_per_query]
        out += [(q, xyxy[k].copy(), float(scores[k, q])) for k in keep]
    return out


class OwlVitDetector(Detector):
    name: ClassVar[str] = "owlvit"
    needs_color: ClassVar[bool] = True

    def __init__(self, settings: DetectSettings) -> None:
        self.settings = settings
        if settings.owlvit_model is None:
            raise _model_error("the owlvit detector needs FAVOR_DETECT_OWLVIT_MODEL (an exported ONNX file)")
        self.runtime = OwlVitRuntime(settings.owlvit_model, settings.owlvit_tokenizer, threads=settings.owlvit_threads)

    @classmethod
    def unavailable_reason(cls, settings: DetectSettings) -> str | None:
        missing = [m for m in ("onnxruntime", "tokenizers") if not _importable(m)]
        if missing:
            return f"missing Python packages: {', '.join(missing)} (install the 'grounding' extra)"
        if settings.owlvit_model is None:
            return "no model configured (set FAVOR_DETECT_OWLVIT_MODEL to an exported ONNX file)"
        if not Path(settings.owlvit_model).is_file():
            return f"model file {settings.owlvit_model} does not exist"
        return None

    def detect(self, views: Sequence[View], queries: Sequence[DetectionQuery]) -> list[Detection2D]:
        if not queries or not views:
            return []
        images = []
        for v in views:
            if v.color is None:
                raise ValueError("the owlvit detector needs colour views (RenderSettings.color=True)")
            images.append(v.color)
        texts = [self.settings.prompt.format(q.text) for q in queries]
        logits, boxes, sides = self.runtime.run(images, texts)
        out: list[Detection2D] = []
        for b, v in enumerate(views):
            for q, box, score in decode(
                logits[b],
                boxes[b],
                float(sides[b]),
                v.depth.shape[:2],
                score_threshold=self.settings.score_threshold,
                nms_iou=self.settings.nms_iou,
                max_per_query=self.settings.max_per_view,
            ):
                out.append(Detection2D(v.index, q, box, score))
        return out


def _importable(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


def runtime_info(runtime: OwlVitRuntime) -> dict[str, Any]:
    """Input/output names and shapes of the loaded graph (for diagnostics and the benchmark)."""
    s = runtime.session
    return {
        "inputs": {i.name: i.shape for i in s.get_inputs()},
        "outputs": {o.name: o.shape for o in s.get_outputs()},
        "image_size": runtime.meta.image_size,
        "text_len": runtime.meta.text_len,
    }
