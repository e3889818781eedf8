"""OWL-ViT through onnxruntime, end to end on a tiny random-weights model this test builds.

Export (scripts/export_owlvit.py) → ONNX fp32 + int8 → tokenizer.json → runtime
pre-processing, decoding, NMS → lifting.  Mechanics only: random weights detect
nothing in particular.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("transformers", reason="transformers is an export/test-only dependency (pip install transformers)")
pytest.importorskip("onnx", reason="onnx is needed to export the test model")
torch = pytest.importorskip("torch")

from favor.grounding.detect import DetectionQuery, DetectSettings, create_detector  # noqa: E402
from favor.grounding.detect_owlvit import OwlVitDetector, OwlVitRuntime, decode  # noqa: E402

pytestmark = [pytest.mark.unit, pytest.mark.slow]

IMAGE = 64
PATCH = 16
GRID = IMAGE // PATCH
TEXT_LEN = 16
WORDS = ["a photo of a wine bottle", "green glass", "mug", "red cup", "plate", "apple", "rack", "table", "book"]


def tiny_tokenizer(path: Path) -> tuple[int, int]:
    """A CLIP-shaped BPE tokenizer trained on a few words: pad '!' = 0, bos/eos the two highest ids."""
    from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, processors, trainers

    tok = Tokenizer(models.BPE(unk_token="<|endoftext|>", end_of_word_suffix="</w>"))
    tok.normalizer = normalizers.Sequence([normalizers.NFC(), normalizers.Lowercase()])
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [pre_tokenizers.Whitespace(), pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False)]
    )
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=400,
        end_of_word_suffix="</w>",
        special_tokens=["!"],
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
    )
    tok.train_from_iterator(WORDS * 4, trainer)
    tok.add_special_tokens(["<|startoftext|>", "<|endoftext|>"])
    bos, eos = tok.token_to_id("<|startoftext|>"), tok.token_to_id("<|endoftext|>")
    tok.post_processor = processors.TemplateProcessing(
        single="<|startoftext|> $A <|endoftext|>", special_tokens=[("<|startoftext|>", bos), ("<|endoftext|>", eos)]
    )
    tok.save(str(path))
    return bos, eos


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory):
    from transformers import OwlViTConfig, OwlViTForObjectDetection

    root = tmp_path_factory.mktemp("owlvit")
    model_dir, out_dir = root / "model", root / "onnx"
    model_dir.mkdir()
    bos, eos = tiny_tokenizer(model_dir / "tokenizer.json")
    torch.manual_seed(0)
    vocab = eos + 1
    cfg = OwlViTConfig(
        text_config={
            "vocab_size": vocab,
            "hidden_size": 32,
            "intermediate_size": 37,
            "num_hidden_layers": 2,
            "num_attention_heads": 2,
            "max_position_embeddings": TEXT_LEN,
            "bos_token_id": bos,
            "eos_token_id": eos,
            "pad_token_id": 0,
        },
        vision_config={
            "hidden_size": 32,
            "intermediate_size": 37,
            "num_hidden_layers": 2,
            "num_attention_heads": 2,
            "image_size": IMAGE,
            "patch_size": PATCH,
        },
        projection_dim=32,
    )
    model = OwlViTForObjectDetection(cfg).eval()
    with torch.no_grad():  # boxes = the grid prior exactly, so decoding can be checked analytically
        model.box_head.dense2.weight.zero_()
        model.box_head.dense2.bias.zero_()
    model.save_pretrained(model_dir)

    import runpy

    script = runpy.run_path(str(Path(__file__).resolve().parents[2] / "scripts" / "export_owlvit.py"))
    assert script["main"]([str(model_dir), str(out_dir)]) == 0
    return model, out_dir, eos


def test_export_writes_fp32_int8_tokenizer_and_meta(exported) -> None:
    import json

    _, out, _ = exported
    for name in ("owlvit_fp32.onnx", "owlvit_int8.onnx", "tokenizer.json", "owlvit.json"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "owlvit.json").read_text())
    assert meta["image_size"] == IMAGE and meta["text_len"] == TEXT_LEN and meta["pad_token"] == "!"


@pytest.mark.parametrize("name", ["owlvit_fp32.onnx", "owlvit_int8.onnx"])
def test_graph_shapes_for_any_number_of_images_and_queries(exported, name: str) -> None:
    _, out, _ = exported
    rt = OwlVitRuntime(out / name, threads=1)
    imgs = [np.full((48, 48, 3), 120, np.uint8)] * 3
    for b, q in ((1, 1), (3, 4)):
        logits, boxes, sides = rt.run(imgs[:b], WORDS[:q])
        assert logits.shape == (b, GRID * GRID, q) and boxes.shape == (b, GRID * GRID, 4)
        assert np.all(np.isfinite(logits)) and np.all((boxes >= 0) & (boxes <= 1))
        np.testing.assert_array_equal(sides, 48)


def test_onnx_matches_transformers(exported) -> None:
    model, out, _ = exported
    rt = OwlVitRuntime(out / "owlvit_fp32.onnx", threads=1)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, size=(IMAGE, IMAGE, 3), dtype=np.uint8)
    texts = ["a photo of a mug", "a photo of a red cup"]
    logits, boxes, _ = rt.run([img], texts)
    pixels, _ = rt.preprocess([img])
    ids, mask = rt.encode_text(texts)
    with torch.no_grad():
        ref = model(
            input_ids=torch.from_numpy(ids),
            pixel_values=torch.from_numpy(pixels),
            attention_mask=torch.from_numpy(mask),
        )
    np.testing.assert_allclose(logits, ref.logits.numpy(), atol=1e-3)
    np.testing.assert_allclose(boxes, ref.pred_boxes.numpy(), atol=1e-5)


def test_int8_stays_close_to_fp32(exported) -> None:
    """Dynamic int8 changes the numbers a little, not what is detected: same boxes, same best patch per query."""
    _, out, _ = exported
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 255, size=(IMAGE, IMAGE, 3), dtype=np.uint8) for _ in range(3)]
    texts = ["a photo of a mug", "a photo of a red cup", "rack"]
    lf, bf, _ = OwlVitRuntime(out / "owlvit_fp32.onnx", threads=1).run(imgs, texts)
    lq, bq, _ = OwlVitRuntime(out / "owlvit_int8.onnx", threads=1).run(imgs, texts)
    err = np.abs(lq - lf)
    assert err.mean() < 0.03 * lf.std() and err.max() < 0.25 * lf.std()  # the heavy tail: random weights
    assert np.corrcoef(lf.ravel(), lq.ravel())[0, 1] > 0.99
    np.testing.assert_allclose(bq, bf, atol=1e-3)  # zero box head: the grid prior, untouched by int8


def test_int8_graph_quantizes_the_patch_embedding(exported) -> None:
    """The patch Conv is exported as a MatMul, so int8 reaches it: no fp32 Conv is left in the int8 graph."""
    import onnx

    _, out, _ = exported
    fp32 = [n.op_type for n in onnx.load(str(out / "owlvit_fp32.onnx")).graph.node]
    int8 = [n.op_type for n in onnx.load(str(out / "owlvit_int8.onnx")).graph.node]
    assert "Conv" not in fp32 and "Conv" not in int8 and "ConvInteger" not in int8
    assert int8.count("MatMulInteger") >= 1 + 2 * 6  # patches + (q, k, v, out, fc1, fc2) per vision layer


def test_vision_attention_is_one_fused_node_per_layer(exported) -> None:
    """Each vision layer's Q·Kᵀ → Softmax → ·V is one MultiHeadAttention node; the text tower keeps its Softmax."""
    import onnx

    model, out, _ = exported
    layers = model.config.vision_config.num_hidden_layers
    for name in ("owlvit_fp32.onnx", "owlvit_int8.onnx"):
        nodes = onnx.load(str(out / name)).graph.node
        mha = [n for n in nodes if n.op_type == "MultiHeadAttention"]
        assert len(mha) == layers and all(n.domain == "com.microsoft" and "vision_model" in n.name for n in mha)
        assert all(n.attribute[0].i == model.config.vision_config.num_attention_heads for n in mha)
        softmax = [n.name for n in nodes if n.op_type == "Softmax"]
        assert softmax and not any("vision_model" in s for s in softmax), softmax


def test_eager_attention_export_gives_the_same_outputs(exported, tmp_path: Path) -> None:
    """``--eager-attention`` (transformers' MatMul/Softmax graph) and the fused graph compute the same function."""
    import shutil

    from favor.grounding.owlvit_export import export_model

    model, out, _ = exported
    eager = export_model(model, tmp_path, text_len=TEXT_LEN, fused_attention=False)
    rng = np.random.default_rng(2)
    imgs = [rng.integers(0, 255, size=(IMAGE, IMAGE, 3), dtype=np.uint8) for _ in range(2)]
    texts = ["a photo of a mug", "rack", "green glass"]
    lf, bf, _ = OwlVitRuntime(out / "owlvit_fp32.onnx", threads=1).run(imgs, texts)
    for name in ("tokenizer.json", "owlvit.json"):
        shutil.copyfile(out / name, tmp_path / name)
    le, be, _ = OwlVitRuntime(eager, threads=1).run(imgs, texts)
    np.testing.assert_allclose(lf, le, atol=1e-4)
    np.testing.assert_allclose(bf, be, atol=1e-5)


def test_tokenization_pads_truncates_and_keeps_eos(exported) -> None:
    _, out, eos = exported
    rt = OwlVitRuntime(out / "owlvit_fp32.onnx", threads=1)
    ids, mask = rt.encode_text(["mug", " ".join(WORDS * 3)])
    assert ids.shape == (2, TEXT_LEN) and mask.shape == (2, TEXT_LEN)
    n = int(mask[0].sum())
    assert ids[0, n - 1] == eos and np.all(ids[0, n:] == 0) and np.all(mask[0, n:] == 0)
    assert mask[1].all() and ids[1, -1] == eos  # truncated to the text length, end token kept


def test_preprocess_pads_to_square_and_normalizes(exported) -> None:
    _, out, _ = exported
    rt = OwlVitRuntime(out / "owlvit_fp32.onnx", threads=1)
    img = np.zeros((32, 64, 3), np.uint8)  # wide: padded at the bottom with the mean colour
    px, sides = rt.preprocess([img])
    assert px.shape == (1, 3, IMAGE, IMAGE) and sides[0] == 64
    mean = np.array(rt.meta.image_mean)
    std = np.array(rt.meta.image_std)
    np.testing.assert_allclose(px[0, :, 5, 5], (0 - mean) / std, atol=1e-5)
    np.testing.assert_allclose(px[0, :, -5, 5], (np.round(mean * 255) / 255 - mean) / std, atol=1e-5)


def test_preprocess_matches_the_reference_formula(exported) -> None:
    """Square and padded inputs: ``(bicubic(img) / 255 - mean) / std`` as (3, S, S), image by image in the batch."""
    from favor.grounding.detect_owlvit import _resize_bicubic

    _, out, _ = exported
    rt = OwlVitRuntime(out / "owlvit_fp32.onnx", threads=1)
    rng = np.random.default_rng(3)
    square = rng.integers(0, 255, size=(96, 96, 4), dtype=np.uint8)  # RGBA: alpha is dropped
    wide = rng.integers(0, 255, size=(40, 80, 3), dtype=np.uint8)
    px, sides = rt.preprocess([square, wide])
    mean = np.asarray(rt.meta.image_mean, np.float32)
    std = np.asarray(rt.meta.image_std, np.float32)
    padded = np.empty((80, 80, 3), np.uint8)
    padded[...] = np.round(mean * 255).astype(np.uint8)
    padded[:40] = wide
    for b, img in enumerate((np.ascontiguousarray(square[..., :3]), padded)):
        ref = (_resize_bicubic(img, IMAGE).astype(np.float64) / 255.0 - mean) / std
        np.testing.assert_allclose(px[b], ref.transpose(2, 0, 1), atol=1e-5)
    np.testing.assert_array_equal(sides, [96, 80])


def test_decoding_scales_grid_boxes_to_pixels(exported) -> None:
    """With a zero box head the boxes are the grid prior; decoded xyxy must be that prior in pixels."""
    _, out, _ = exported
    rt = OwlVitRuntime(out / "owlvit_fp32.onnx", threads=1)
    img = np.full((128, 128, 3), 90, np.uint8)
    logits, boxes, sides = rt.run([img], ["mug"])
    dets = decode(
        np.zeros_like(logits[0]),
        boxes[0],
        float(sides[0]),
        (128, 128),
        score_threshold=0.0,
        nms_iou=1.0,
        max_per_query=100,
    )
    assert len(dets) == GRID * GRID
    coords = np.arange(1, GRID + 1) / GRID  # transformers' grid corners, then sigmoid(logit(.)) of them
    cxy = 1 / (1 + np.exp(-(np.log(np.clip(coords, 0, 1) + 1e-4) - np.log1p(-np.clip(coords, 0, 1) + 1e-4))))
    wh = 1 / (1 + np.exp(-(np.log(1 / GRID + 1e-4) - np.log1p(-1 / GRID + 1e-4))))
    expected = []
    for cy in cxy:
        for cx in cxy:
            b = np.array([cx - wh / 2, cy - wh / 2, cx + wh / 2, cy + wh / 2]) * 128
            expected.append(np.clip(b, 0, 128))
    got = np.array(sorted(d[1].tolist() for d in dets))
    np.testing.assert_allclose(got, np.array(sorted(e.tolist() for e in expected)), atol=1e-3)
    assert all(d[2] == pytest.approx(0.5) for d in dets)  # sigmoid(0)


def test_decoding_thresholds_and_suppresses_per_query() -> None:
    boxes = np.array([[0.5, 0.5, 0.2, 0.2], [0.52, 0.5, 0.2, 0.2], [0.2, 0.2, 0.1, 0.1], [0.8, 0.8, 0.1, 0.1]])
    logits = np.array([[3.0, -5.0], [2.0, -5.0], [1.0, 4.0], [-4.0, -4.0]])
    dets = decode(logits, boxes, 100.0, (100, 100), score_threshold=0.1, nms_iou=0.3, max_per_query=5)
    q0 = [d for d in dets if d[0] == 0]
    q1 = [d for d in dets if d[0] == 1]
    assert len(q0) == 2  # box 1 suppressed by box 0; box 3 under threshold
    np.testing.assert_allclose(q0[0][1], [40, 40, 60, 60])
    assert q0[0][2] > q0[1][2]
    assert len(q1) == 1 and q1[0][1] == pytest.approx([15, 15, 25, 25])


def test_full_path_render_detect_lift(exported) -> None:
    from favor.errors import FavorError
    from favor.grounding.lift import lift_detections
    from favor.grounding.render import RenderSettings, render_views
    from favor.schemas.validate import load_scene

    _, out, _ = exported
    settings = DetectSettings(owlvit_model=out / "owlvit_int8.onnx", score_threshold=0.0, owlvit_threads=1)
    det = create_detector(settings)  # backend auto + a model path → owlvit
    assert isinstance(det, OwlVitDetector)
    scene = load_scene(Path(__file__).resolve().parents[2] / "examples" / "kitchen_counter.json")
    try:
        views = render_views(scene, RenderSettings(resolution=128))
    except FavorError as e:  # pragma: no cover - machines without Mesa EGL
        pytest.skip(f"no off-screen renderer here: {e}")
    queries = [DetectionQuery("wine bottle"), DetectionQuery("mug")]
    dets = det.detect(views, queries)
    assert dets and {d.query_index for d in dets} <= {0, 1}
    per = {}
    for d in dets:
        x0, y0, x1, y1 = d.box_xyxy
        assert 0 <= x0 < x1 <= 128 and 0 <= y0 < y1 <= 128
        assert d.mask is None and 0.0 <= d.score <= 1.0
        per[(d.view_index, d.query_index)] = per.get((d.view_index, d.query_index), 0) + 1
    assert max(per.values()) <= settings.max_per_view
    lifted = lift_detections(views, dets)
    for q in lifted.values():  # random weights: somewhere, but a finite box with a valid confidence
        assert np.all(np.isfinite(q.box.center)) and np.all(q.box.size >= 0)
        assert 0.0 <= q.confidence <= 1.0 and set(q.inlier_views) <= set(range(len(views)))
