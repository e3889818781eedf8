"""Export speed and size: a 600-frame motion as GLB (with and without the static scene), npz, BVH and USDZ.

    .venv/bin/python bench/bench_export.py [--runs 10] [--motion MOTION.json --scene SCENE.json]

Without ``--motion`` the kitchen example is run once (``favor rearrange examples/kitchen_counter.json
"please put the wine bottle on top of the rack" --fps 62``, ~10 s, cached in out/bench/) and its
first 600 frames are kept.  One JSON line per format: the median wall time of ``--runs`` timed
exports (after one warm-up that loads the body model), the file size, and for the GLB the targets
of issue 17 (<= 200 ms, <= 5 MB).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from favor.export.formats import export_motion, load_motion
from favor.schemas.motion import Motion
from favor.schemas.validate import load_scene

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "examples" / "kitchen_counter.json"
INSTRUCTION = "please put the wine bottle on top of the rack"
CACHE = ROOT / "out" / "bench" / "kitchen_62fps.json"
FRAMES = 600


def kitchen_motion() -> Path:
    if not CACHE.exists():
        CACHE.parent.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "favor.cli", "rearrange", str(SCENE), INSTRUCTION, "--fps", "62", "-o", str(CACHE)]
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return CACHE


def first_frames(motion: Motion, n: int) -> Motion:
    """The motion's first ``n`` frames (events after them dropped)."""
    if motion.num_frames < n:
        raise SystemExit(f"the motion has {motion.num_frames} frames, fewer than {n}")
    doc = motion.dump()
    doc["num_frames"] = n
    doc["frames"] = {k: v[:n] for k, v in doc["frames"].items()}
    doc["objects"] = {o: {k: v[:n] for k, v in t.items()} for o, t in doc["objects"].items()}
    doc["events"] = [e for e in doc["events"] if e["frame"] < n]
    return Motion.model_validate(doc)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--motion", type=Path, default=None)
    parser.add_argument("--scene", type=Path, default=None)
    args = parser.parse_args()
    motion = first_frames(load_motion(args.motion or kitchen_motion()), FRAMES)
    scene = load_scene(args.scene or SCENE)
    cases = [("glb", False), ("glb", True), ("npz", False), ("bvh", False), ("usdz", True)]
    for fmt, static in cases:
        export_motion(motion, fmt, scene, include_static=static)  # warm-up: the body model, imports
        times, size = [], 0
        for _ in range(args.runs):
            start = time.perf_counter()
            data = export_motion(motion, fmt, scene, include_static=static)
            times.append(time.perf_counter() - start)
            size = len(data)
        line = {
            "bench": "export",
            "format": fmt + ("+scene" if static else ""),
            "frames": motion.num_frames,
            "median_ms": round(1000 * statistics.median(times), 1),
            "min_ms": round(1000 * min(times), 1),
            "size_mb": round(size / 1e6, 3),
            "runs": args.runs,
        }
        if fmt == "glb":
            line |= {"target_ms": 200, "target_mb": 5.0, "ok": line["median_ms"] <= 200 and line["size_mb"] <= 5.0}
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
