"""Cold ``favor rearrange`` process vs a warm job, side by side (issue 16 item 5: gap ≤ 4 s).

    .venv/bin/python bench/bench_cold.py [--repeat 5] [--trees /work/main,.] [--bytecode]

Each round runs, for every checkout in ``--trees`` one after the other (so all see the same load):

- **cold**: one ``favor rearrange examples/kitchen_counter.json "please put the wine bottle on top of
  the rack" -o OUT`` process, wall time from spawn to exit, and its CPU seconds (user + system of
  the child, much less inflated than the wall time on a busy machine);
- **warm**: one ``favor rearrange --batch JOBS.jsonl -o DIR`` process with the same job twice; the
  second job's ``seconds`` (``results.jsonl``) is the warm time, and the batch process's CPU
  seconds less the cold process's are the warm job's CPU seconds.

On a loaded machine the wall times swell several times over; ``gap_cpu_s`` (cold CPU − warm CPU)
is the steadier measure of what a cold start costs.

``--bytecode`` lets the child processes write and read ``__pycache__`` (it drops
``PYTHONDONTWRITEBYTECODE``, which this sandbox and the Dockerfile set), as an installed package
has compiled modules; one untimed cold run per checkout first writes them.  Without it every cold
process compiles favor's modules from source.

Prints one JSON line per checkout: cold and warm medians, their gap (cold − warm), cold CPU, and
the load average before and after.  ``PYTHONPATH`` is set to each checkout's ``shared`` and root, so
the same virtual environment runs either tree's code.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = "examples/kitchen_counter.json"
INSTRUCTION = "please put the wine bottle on top of the rack"
FAVOR = [sys.executable, "-m", "favor.cli"]


BYTECODE = False
"""``--bytecode``: the children may write and read ``__pycache__``."""


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    if BYTECODE:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = f"{tree / 'shared'}{os.pathsep}{tree}"
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def cold(tree: Path) -> tuple[float, float]:
    """Wall and CPU seconds of one cold ``favor rearrange`` process."""
    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = _child_cpu(), time.perf_counter()
        subprocess.run(
            [*FAVOR, "rearrange", SCENE, INSTRUCTION, "-o", f"{tmp}/m.json"],
            cwd=tree,
            env=_env(tree),
            check=True,
            capture_output=True,
        )
        return time.perf_counter() - t0, _child_cpu() - c0


def warm(tree: Path) -> tuple[float, float]:
    """Seconds of the second of two identical jobs in one ``favor rearrange --batch`` process, and the
    CPU seconds of that whole process (imports, the first job and the second)."""
    with tempfile.TemporaryDirectory() as tmp:
        c0 = _child_cpu()
        jobs = Path(tmp) / "jobs.jsonl"
        scene = str((tree / SCENE).resolve())
        jobs.write_text(
            "".join(json.dumps({"id": f"j{k}", "scene": scene, "instruction": INSTRUCTION}) + "\n" for k in range(2))
        )
        subprocess.run(
            [*FAVOR, "rearrange", "--batch", str(jobs), "-o", f"{tmp}/out"],
            cwd=tree,
            env=_env(tree),
            check=True,
            capture_output=True,
        )
        cpu = _child_cpu() - c0
        rows = [json.loads(line) for line in (Path(tmp) / "out" / "results.jsonl").read_text().splitlines()]
        return float(rows[-1]["seconds"]), cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--trees", default=".", help="comma-separated checkouts to compare (default: this one)")
    ap.add_argument("--bytecode", action="store_true", help="compiled modules, as an installed package has")
    args = ap.parse_args()
    global BYTECODE
    BYTECODE = args.bytecode
    trees = [Path(t).resolve() if t != "." else ROOT for t in args.trees.split(",")]
    if BYTECODE:
        for t in trees:  # writes each checkout's __pycache__ (untimed)
            cold(t)
    load0 = os.getloadavg()
    runs: dict[Path, dict[str, list[float]]] = {
        t: {"cold": [], "cold_cpu": [], "warm": [], "warm_cpu": []} for t in trees
    }
    for _ in range(args.repeat):
        for t in trees:  # interleaved, so every checkout sees the same load
            wall, cpu = cold(t)
            runs[t]["cold"].append(wall)
            runs[t]["cold_cpu"].append(cpu)
            seconds, batch_cpu = warm(t)
            runs[t]["warm"].append(seconds)
            runs[t]["warm_cpu"].append(batch_cpu - cpu)  # the batch's second job: its CPU beyond a cold run
    load1 = os.getloadavg()
    for t in trees:
        r = {k: round(statistics.median(v), 2) for k, v in runs[t].items()}
        print(
            json.dumps(
                {
                    "bench": "cold",
                    "tree": str(t),
                    "cold_s_p50": r["cold"],
                    "cold_cpu_s_p50": r["cold_cpu"],
                    "warm_s_p50": r["warm"],
                    "warm_cpu_s_p50": r["warm_cpu"],
                    "gap_s": round(r["cold"] - r["warm"], 2),
                    "gap_cpu_s": round(r["cold_cpu"] - r["warm_cpu"], 2),
                    "target_gap_s": 4.0,
                    "bytecode": BYTECODE,
                    "runs": args.repeat,
                    "cold_s": [round(x, 2) for x in runs[t]["cold"]],
                    "warm_s": [round(x, 2) for x in runs[t]["warm"]],
                    "load_before": [round(x, 2) for x in load0],
                    "load_after": [round(x, 2) for x in load1],
                }
            )
        )


if __name__ == "__main__":
    main()
