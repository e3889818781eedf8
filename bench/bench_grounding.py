"""Grounding end to end (parser + placement + visual locate with the label detector), warm.

Prints one JSON line per case: p50/p95 over repeated instructions on the
reference 6-object scene (examples/kitchen_counter.json, 6 views at 512 px),
with the parser-only path as the baseline measured side by side; then the same
two paths on a Grounding II scene (examples/kitchen_bowls.json, 12 objects) with
the second version's phrasing (objects picked out by place, "between",
multi-word colours, pushing).  Compare a branch with ``main`` by running both
on the same machine, one after the other.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

from favor.grounding import GroundingOptions, ground_detailed
from favor.schemas.validate import load_scene

ROOT = Path(__file__).resolve().parents[1]
INSTRUCTIONS = [
    "please put the wine bottle on top of the rack",
    "put the mug on the plate",
    "place the apple next to the mug",
    "move the plate to the left side of the counter",
]


SECOND = [
    "pick up the black bowl at the back and place it on the plate",
    "put the bowl between the plate and the ramekin on the stove",
    "put the yellow and white mug in the tray",
    "push the plate to the front of the stove",
]


def measure(scene, visual: str, repeats: int = 8, instructions: list[str] = INSTRUCTIONS) -> dict:
    ground_detailed(scene, instructions[0], GroundingOptions(visual=visual))  # warm: GL context, MuJoCo
    times, parts = [], {"render": [], "lift": []}
    for _ in range(repeats):
        for text in instructions:
            t0 = time.perf_counter()
            res = ground_detailed(scene, text, GroundingOptions(visual=visual))
            times.append((time.perf_counter() - t0) * 1e3)
            if res.visual is not None:
                parts["render"].append(res.visual.timings_ms["render"])
                parts["lift"].append(res.visual.timings_ms["lift"])
    times.sort()
    out = {
        "p50_ms": round(statistics.median(times), 2),
        "p95_ms": round(times[max(0, int(0.95 * len(times)) - 1)], 2),
        "runs": len(times),
    }
    if parts["render"]:
        out["render_p50_ms"] = round(statistics.median(parts["render"]), 2)
        out["lift_p50_ms"] = round(statistics.median(parts["lift"]), 2)
    return out


def main() -> None:
    scene = load_scene(ROOT / "examples" / "kitchen_counter.json")
    base = measure(scene, "off")
    full = measure(scene, "on")
    print(json.dumps({"bench": "grounding", "case": "parser+placement (baseline)", **base}))
    print(
        json.dumps(
            {
                "bench": "grounding",
                "case": "label path: parser+placement+render+detect+lift",
                **full,
                "ratio_vs_baseline": round(full["p50_ms"] / base["p50_ms"], 2),
                "target_p50_ms": 150,
            }
        )
    )
    second = ROOT / "examples" / "kitchen_bowls.json"
    if second.exists():
        scene2 = load_scene(second)
        base2 = measure(scene2, "off", instructions=SECOND)
        full2 = measure(scene2, "on", instructions=SECOND)
        print(json.dumps({"bench": "grounding", "case": "kitchen_bowls parser+placement (baseline)", **base2}))
        print(
            json.dumps(
                {
                    "bench": "grounding",
                    "case": "kitchen_bowls label path: parser+placement+render+detect+lift",
                    **full2,
                    "ratio_vs_baseline": round(full2["p50_ms"] / base2["p50_ms"], 2),
                }
            )
        )


if __name__ == "__main__":
    main()
