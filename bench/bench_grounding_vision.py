"""Grounding's vision half: render time per view, the scene-labels path and the OWL-ViT int8 path.

    python bench/bench_grounding_vision.py [--reps N] [--owlvit base|tiny|off] [--no-osmesa]

One JSON line per case (times in ms, warm: the first call is made and dropped).
Scene: examples/kitchen_counter.json (6 objects), 6 views at 512 px.

- ``render_egl`` / ``render_osmesa``: colour + depth + instance masks, per view.
- ``render_egl_seg_only``: depth + instance masks (what the label path renders), per view.
- ``label_path``: render (masks only) → scene-labels → multi-view lift of two
  queries (the wine bottle and the rack), per call.
- ``owlvit_int8_model_only`` / ``owlvit_int8_path``: OWL-ViT int8 on 6 views
  (model only), and render (colour) → OWL-ViT → lift (whole path), per call,
  with random weights of the base/32 size (timing only; built and exported once
  into out/bench/, ~0.5 GB, ~2 min).  Two graphs of the same weights run
  interleaved: ``before`` (the earlier export: vision attention as transformers
  traces it, MatMul/Softmax/Transposes) and ``after``
  (:mod:`favor.grounding.owlvit_export` now: one ``MultiHeadAttention`` node per
  vision layer); a ``…_before_after`` line gives both medians / p95 and their
  ratio.  ``--owlvit tiny`` uses a tiny config.

Every line carries ``cpu_s_p50`` (CPU-seconds of this process per call or
view, all threads: ``time.process_time``) and the load average.  On a shared
machine wall time moves with other jobs; CPU-seconds barely do, and CPU-seconds
÷ cores is the wall time two otherwise idle cores would give at best.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "examples" / "kitchen_counter.json"
CACHE = ROOT / "out" / "bench"


@dataclass
class Timing:
    """Per call: wall milliseconds and CPU-seconds of this process (all its threads)."""

    ms: list[float] = field(default_factory=list)
    cpu_s: list[float] = field(default_factory=list)

    def add(self, fn: Callable[[], object]) -> None:
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        self.ms.append((time.perf_counter() - t0) * 1000.0)
        self.cpu_s.append(time.process_time() - c0)


def timed(fn: Callable[[], object], reps: int) -> Timing:
    fn()  # warm-up: contexts, shader compilation, ORT session arenas
    out = Timing()
    for _ in range(reps):
        out.add(fn)
    return out


def p95(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(0.95 * (len(xs) - 1)))]


def emit(case: str, t: Timing, per: float = 1.0, **extra: object) -> None:
    line = {
        "bench": "grounding_vision",
        "case": case,
        "p50_ms": round(statistics.median(t.ms) / per, 2),
        "p95_ms": round(p95(t.ms) / per, 2),
        "cpu_s_p50": round(statistics.median(t.cpu_s) / per, 3),
        "n": len(t.ms),
        "cpus": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        **extra,
    }
    print(json.dumps(line), flush=True)


def bench_render(reps: int, platform_name: str) -> None:
    from favor.grounding.cameras import scene_cameras
    from favor.grounding.render import RenderSettings, render_views, scene_meshes
    from favor.schemas.validate import load_scene

    scene = load_scene(SCENE)
    s = RenderSettings(platform=platform_name)
    meshes, cams = scene_meshes(scene), scene_cameras(scene, s)
    emit(
        f"render_{platform_name}",
        timed(lambda: render_views(scene, s, meshes=meshes, cameras=cams), reps),
        per=len(cams),
        unit="per view",
        resolution=s.resolution,
        views=len(cams),
        gl=_gl_renderer(),
    )
    if platform_name == "egl":
        seg = RenderSettings(platform=platform_name, color=False)
        emit(
            "render_egl_seg_only",
            timed(lambda: render_views(scene, seg, meshes=meshes, cameras=cams), reps),
            per=len(cams),
            unit="per view",
            resolution=s.resolution,
            views=len(cams),
        )


def _gl_renderer() -> str:
    from OpenGL import GL

    try:
        return GL.glGetString(GL.GL_RENDERER).decode()
    except Exception:  # no current context in this thread
        return "unknown"


def bench_label_path(reps: int) -> None:
    from favor.grounding.detect import DetectionQuery, create_detector
    from favor.grounding.lift import lift_detections
    from favor.grounding.render import RenderSettings, render_views
    from favor.schemas.validate import load_scene

    scene = load_scene(SCENE)
    det = create_detector()
    s = RenderSettings(color=det.needs_color)
    queries = [DetectionQuery("wine bottle", "wine_bottle"), DetectionQuery("rack", "rack")]

    def run() -> None:
        views = render_views(scene, s)
        lifted = lift_detections(views, det.detect(views, queries))
        if len(lifted) != 2:
            raise RuntimeError("label path lost a query")

    emit(
        "label_path",
        timed(run, reps),
        unit="per call",
        views=s.num_views,
        objects=len(scene.objects),
        queries=len(queries),
        detector=det.name,
    )


def _owlvit_config(size: str) -> Any:  # an OwlViTConfig; transformers is imported lazily
    from transformers import OwlViTConfig

    if size == "base":
        return OwlViTConfig()  # ViT-B/32 at 768 px, CLIP text tower: google/owlvit-base-patch32's shapes
    return OwlViTConfig(
        text_config={"hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2, "num_attention_heads": 2},
        vision_config={
            "hidden_size": 64,
            "intermediate_size": 128,
            "num_hidden_layers": 2,
            "num_attention_heads": 2,
            "image_size": 224,
            "patch_size": 32,
        },
        projection_dim=64,
    )


def _owlvit_models(size: str) -> dict[str, Path]:
    """Random-weights OWL-ViT int8 graphs (cached): ``before`` (eager vision attention) and ``after`` (the export)."""
    # the folder names say which export options made them, so a cache of an older export is never timed as ``after``
    dirs = {"before": CACHE / f"owlvit-{size}-random-eager-attention", "after": CACHE / f"owlvit-{size}-random-mha"}
    paths = {k: d / "owlvit_int8.onnx" for k, d in dirs.items()}
    if all(p.is_file() for p in paths.values()):
        return paths
    import torch
    from transformers import OwlViTForObjectDetection

    from favor.grounding.owlvit_export import export_owlvit

    torch.manual_seed(0)
    src = CACHE / f"owlvit-{size}-random-checkpoint"
    OwlViTForObjectDetection(_owlvit_config(size)).eval().save_pretrained(src)
    _timing_tokenizer(src / "tokenizer.json")
    for key, out in dirs.items():
        if not paths[key].is_file():
            export_owlvit(src, out, fused_attention=key == "after")
            (out / "owlvit_fp32.onnx").unlink()  # only the int8 graphs are timed; keep the cache small
    for f in src.iterdir():
        f.unlink()
    src.rmdir()
    return paths


def _timing_tokenizer(path: Path) -> None:
    """A small word-level tokenizer with CLIP's special tokens (timing only: ids are all that matter)."""
    from tokenizers import Tokenizer, models, pre_tokenizers, processors

    words = ["a", "photo", "of", "wine", "bottle", "rack", "mug", "plate", "apple", "counter", "green", "red"]
    vocab = {"!": 0, **{w: i + 1 for i, w in enumerate(words)}}
    vocab["<|startoftext|>"], vocab["<|endoftext|>"] = len(vocab), len(vocab) + 1
    tok = Tokenizer(models.WordLevel(vocab, unk_token="!"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.post_processor = processors.TemplateProcessing(
        single="<|startoftext|> $A <|endoftext|>",
        special_tokens=[("<|startoftext|>", vocab["<|startoftext|>"]), ("<|endoftext|>", vocab["<|endoftext|>"])],
    )
    tok.save(str(path))


def timed_pair(fns: dict[str, Callable[[], object]], reps: int) -> dict[str, Timing]:
    """Like :func:`timed` for several variants, interleaved call by call: load from other jobs hits all alike."""
    for fn in fns.values():
        fn()
    out = {k: Timing() for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            out[k].add(fn)
    return out


def emit_comparison(case: str, t: dict[str, Timing]) -> None:
    """``before`` / ``after`` p50 and p95 side by side and their ratio (before / after, > 1 is faster)."""
    b, a = t["before"].ms, t["after"].ms
    cb, ca = statistics.median(t["before"].cpu_s), statistics.median(t["after"].cpu_s)
    line = {
        "bench": "grounding_vision",
        "case": case,
        "before_p50_ms": round(statistics.median(b), 1),
        "after_p50_ms": round(statistics.median(a), 1),
        "speedup_p50": round(statistics.median(b) / statistics.median(a), 2),
        "before_p95_ms": round(p95(b), 1),
        "after_p95_ms": round(p95(a), 1),
        "speedup_p95": round(p95(b) / p95(a), 2),
        "before_cpu_s_p50": round(cb, 3),
        "after_cpu_s_p50": round(ca, 3),
        "cpu_ratio_p50": round(cb / ca, 3),
        "n": len(a),
        "cpus": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(line), flush=True)


def bench_owlvit(reps: int, size: str) -> None:
    """``before``: eager vision attention (the earlier export); ``after``: the current export.  Same runtime."""
    try:
        models = _owlvit_models(size)
    except ImportError as e:
        print(json.dumps({"bench": "grounding_vision", "case": "owlvit_int8_path", "skipped": f"needs {e.name}"}))
        return
    from favor.grounding.detect import DetectionQuery, DetectSettings, create_detector
    from favor.grounding.lift import lift_detections
    from favor.grounding.render import RenderSettings, render_views
    from favor.schemas.validate import load_scene

    scene = load_scene(SCENE)
    dets = {
        k: create_detector(DetectSettings(owlvit_model=m, owlvit_threads=os.cpu_count() or 1))
        for k, m in models.items()
    }
    s = RenderSettings(color=True)
    queries = [DetectionQuery("wine bottle"), DetectionQuery("rack")]
    views = render_views(scene, s)
    model_only = timed_pair({k: (lambda d=d: d.detect(views, queries)) for k, d in dets.items()}, reps)
    for k, t in model_only.items():
        emit(
            f"owlvit_int8_model_only_{size}_{k}",
            t,
            unit="per call (6 views)",
            image_size=getattr(dets[k], "runtime").meta.image_size,  # noqa: B009 - OwlVitDetector only
        )
    emit_comparison(f"owlvit_int8_model_only_{size}_before_after", model_only)

    def path(det: object) -> Callable[[], None]:
        def run() -> None:
            vs = render_views(scene, s)
            lift_detections(vs, det.detect(vs, queries))  # type: ignore[attr-defined]

        return run

    whole = timed_pair({k: path(d) for k, d in dets.items()}, reps)
    for k, t in whole.items():
        emit(f"owlvit_int8_path_{size}_{k}", t, unit="per call", views=s.num_views, weights="random")
    emit_comparison(f"owlvit_int8_path_{size}_before_after", whole)


def main() -> int:
    ap = argparse.ArgumentParser(description="grounding vision benchmark")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--owlvit", choices=["base", "tiny", "off"], default="base")
    ap.add_argument("--no-osmesa", action="store_true")
    ap.add_argument("--render-only", choices=["egl", "osmesa"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.render_only:  # a child process: the GL platform is fixed per process
        bench_render(args.reps, args.render_only)
        return 0
    print(json.dumps({"bench": "grounding_vision", "python": platform.python_version(), "machine": platform.machine()}))
    bench_render(args.reps, "egl")
    if not args.no_osmesa:
        subprocess.run(
            [sys.executable, __file__, "--render-only", "osmesa", "--reps", str(max(3, args.reps // 4))], check=False
        )
    bench_label_path(args.reps)
    if args.owlvit != "off":
        bench_owlvit(max(3, args.reps // 4), args.owlvit)
    return 0


if __name__ == "__main__":
    sys.exit(main())
