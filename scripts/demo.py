"""`make demo`: one example rearrangement on the embedded default, in-process.

Runs every pipeline stage this build has (grounding → keyframe → inbetween) on
examples/kitchen_counter.json with "please put the wine bottle on top of the
rack", writes each stage's output under out/demo/ and prints a summary.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from favor.errors import FavorError
from favor.pipeline import StageInput, get_stage, stage_names
from favor.schemas.api import Options
from favor.schemas.validate import load_scene

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "examples" / "kitchen_counter.json"
INSTRUCTION = "please put the wine bottle on top of the rack"
OUT = ROOT / "out" / "demo"


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    scene = load_scene(SCENE)
    print(f"scene:       {SCENE.relative_to(ROOT)} ({len(scene.objects)} objects, valid)")
    print(f"instruction: {INSTRUCTION!r}")
    stages = stage_names()
    if not stages:
        print("this build has no pipeline stage yet; only scene validation ran", file=sys.stderr)
        return 1
    inp = StageInput(scene, INSTRUCTION, Options(seed=0))
    for name in stages:
        t0 = time.perf_counter()
        try:
            out = get_stage(name)(inp)
        except FavorError as e:
            print(json.dumps(e.problem(), indent=2))
            return 2
        inp.previous[name] = out
        path = OUT / f"{name}.json"
        path.write_text(json.dumps(out, indent=2))
        print(f"stage {name:<10} {1000 * (time.perf_counter() - t0):8.1f} ms  -> {path.relative_to(ROOT)}")
    print(f"outputs in {OUT.relative_to(ROOT)}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
