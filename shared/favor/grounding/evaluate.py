"""Grounding accuracy over a case set (``favor eval grounding``).

A case file (JSON or YAML)::

    {"schema": "favor.grounding-cases/v1", "scenes_dir": "../../examples",
     "cases": [{"id": "kc-01", "scene": "kitchen_counter", "tags": ["polite"],
                "instruction": "please put the wine bottle on top of the rack",
                "expect": {"steps": [{"object": "wine_bottle", "relation": "on", "reference": "rack"}]}},
               {"id": "kc-30", "scene": "kitchen_counter", "instruction": "put the banana on the plate",
                "expect": {"problem": "object-not-found"}}]}

A case passes when the steps match in order (``object`` and ``relation`` always;
``reference``, ``region``, ``references`` (both of ``between``) and ``part`` when the case
names them; ``region`` may be a list of acceptable regions) or when grounding fails with the
expected problem type.  A case's ``kind`` (what it exercises: ``by-place``, ``attributes``,
``best-match``, ``parts``, ``between``, ``coreference``, ``push``; ``first-version`` when absent)
gives the report's ``by_kind`` accuracies.
Every produced step is also re-checked against its relation's definition
(:func:`favor.grounding.physics.verify_step`); a step that violates it fails the case.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from favor.errors import FavorError
from favor.grounding.engine import GroundingOptions, ground_detailed
from favor.grounding.lexicon import REGION_ALIASES
from favor.grounding.physics import verify_step
from favor.schemas.scene import Scene

CASES_SCHEMA = "favor.grounding-cases/v1"


def load_cases(path: Path) -> dict[str, Any]:
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        doc = yaml.safe_load(text)
    else:
        doc = json.loads(text)
    if not isinstance(doc, dict) or doc.get("schema") != CASES_SCHEMA or not isinstance(doc.get("cases"), list):
        raise ValueError(f"{path}: expected an object with schema {CASES_SCHEMA!r} and a 'cases' list")
    return doc


def _region(r: Any) -> Any:
    if isinstance(r, str):
        r = r.lower().replace(" ", "_").replace("-", "_")
        return REGION_ALIASES.get(r, r)
    return r


def _step_matches(want: dict[str, Any], got: dict[str, Any]) -> bool:
    if want["object"] != got["object"] or want["relation"] != got["relation"]:
        return False
    if "reference" in want and want["reference"] != got["reference"]:
        return False
    if "references" in want and want["references"] != got.get("references"):
        return False
    if "part" in want and want["part"] != got.get("part"):
        return False
    if "region" in want:
        allowed = want["region"] if isinstance(want["region"], list) else [want["region"]]
        if _region(got["region"]) not in [_region(a) for a in allowed]:
            return False
    return True


def run_case(case: dict[str, Any], scene: Scene, options: GroundingOptions | None = None) -> dict[str, Any]:
    """One case → ``{"id", "passed", "got", "ms", "violations"}``."""
    t = time.perf_counter()
    want = case["expect"]
    try:
        result = ground_detailed(scene, case["instruction"], options)
    except FavorError as e:
        ms = (time.perf_counter() - t) * 1e3
        ok = want.get("problem") == e.type
        return {
            "id": case.get("id"),
            "passed": ok,
            "got": {"problem": e.type, "detail": e.detail},
            "ms": ms,
            "violations": [],
        }
    ms = (time.perf_counter() - t) * 1e3
    steps = [s.model_dump(mode="json") for s in result.grounding.steps]
    got_small: list[dict[str, Any]] = [
        {k: s[k] for k in ("object", "relation", "reference", "region", "references", "part") if k in s} for s in steps
    ]
    violations: list[str] = []
    moved_later: set[str] = set()
    for k in range(len(steps) - 1, -1, -1):
        s = steps[k]
        refs = s.get("references") or [s["reference"]]
        if s["object"] not in moved_later and not any(r is not None and r in moved_later for r in refs):
            second = refs[1] if len(refs) > 1 else None
            violations += [
                f"step {k + 1}: {v}"
                for v in verify_step(
                    result.world,
                    s["object"],
                    s["relation"],
                    s["reference"],
                    s["region"],
                    second=second,
                    part=s.get("part"),
                )
            ]
        moved_later.add(s["object"])
    ok = (
        "steps" in want
        and len(want["steps"]) == len(steps)
        and all(_step_matches(w, g) for w, g in zip(want["steps"], got_small, strict=True))
    )
    return {
        "id": case.get("id"),
        "passed": ok and not violations,
        "got": {"steps": got_small},
        "ms": ms,
        "violations": violations,
    }


def run_cases(path: str | Path, options: GroundingOptions | None = None) -> dict[str, Any]:
    """Run every case of a case file; the report ``favor eval grounding`` prints."""
    path = Path(path)
    doc = load_cases(path)
    scenes_dir = (path.parent / doc.get("scenes_dir", ".")).resolve()
    scenes: dict[str, Scene] = {}
    results, by_tag, by_kind = [], {}, {}  # type: ignore[var-annotated]
    for case in doc["cases"]:
        name = case["scene"]
        if name not in scenes:
            scenes[name] = Scene.model_validate(json.loads((scenes_dir / f"{name}.json").read_text()))
        opts = options or GroundingOptions(base_dir=scenes_dir)
        r = run_case(case, scenes[name], opts)
        r["instruction"] = case["instruction"]
        r["expected"] = case["expect"]
        results.append(r)
        for tag in case.get("tags", []) or ["untagged"]:
            t = by_tag.setdefault(tag, {"total": 0, "passed": 0})
            t["total"] += 1
            t["passed"] += int(r["passed"])
        t = by_kind.setdefault(case.get("kind", "first-version"), {"total": 0, "passed": 0})
        t["total"] += 1
        t["passed"] += int(r["passed"])
    ms = np.array([r["ms"] for r in results]) if results else np.zeros(1)
    passed = sum(r["passed"] for r in results)
    return {
        "cases": str(path),
        "total": len(results),
        "passed": passed,
        "accuracy": passed / len(results) if results else 0.0,
        "by_kind": {k: {**v, "accuracy": v["passed"] / v["total"]} for k, v in sorted(by_kind.items())},
        "by_tag": {k: {**v, "accuracy": v["passed"] / v["total"]} for k, v in sorted(by_tag.items())},
        "latency_ms": {
            "p50": float(np.percentile(ms, 50)),
            "p95": float(np.percentile(ms, 95)),
            "max": float(ms.max()),
        },
        "failures": [
            {k: r[k] for k in ("id", "instruction", "expected", "got", "violations")}
            for r in results
            if not r["passed"]
        ],
    }
