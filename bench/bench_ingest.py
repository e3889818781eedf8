"""Capture ingest speed: a 10 s, 100 Hz, 40-marker capture fitted on one core (the issue's real-time bar).

    .venv/bin/python bench/bench_ingest.py [--runs 3] [--threads 1] [--seconds 10] [--rate 100] [--c3d]

The capture is synthetic: a standing body swinging its right arm, reaching, bending a knee and stepping
forward (``favor.capture.evaluate.swing_motion``), 40 markers on Plug-in-Gait-like landmarks, 3 mm
noise, 10 % of the samples dropped in runs.  Without ``--c3d`` the body fit alone is timed
(``favor.capture.fit.fit_body``); with it the capture is written as a C3D and the whole
``favor.capture.ingest.ingest_bytes`` is timed (read, map, fit, resample to 30 fps, report).  Prints one
JSON line per case: the median wall time of ``--runs`` runs after one warm-up and its ratio to the
capture's duration (below 1 is faster than real time), the same for the process CPU time (what one core
spends, the number to trust on a shared, loaded machine), and the fit's joint error against the truth.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from favor.body import get_body_model
from favor.capture.evaluate import BENCH_LANDMARKS, joint_error_mm, landmark_markers, swing_motion
from favor.capture.fit import fit_body


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--c3d", action="store_true", help="time the whole ingest from C3D bytes")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    body = get_body_model("mannequin")
    frames = round(args.seconds * args.rate)
    truth = swing_motion(body, frames, args.rate)
    positions, ids, offsets = landmark_markers(body, truth, BENCH_LANDMARKS, noise_m=0.003, drop=0.1, seed=0)
    run = _fit_runner(body, positions, ids, offsets, args.rate) if not args.c3d else _ingest_runner(positions, args)
    times, cpu, error = [], [], float("nan")
    for i in range(args.runs + 1):
        start, start_cpu = time.perf_counter(), time.process_time()
        params = run()
        elapsed, used = time.perf_counter() - start, time.process_time() - start_cpu
        if i >= 1:
            times.append(elapsed)
            cpu.append(used)
        if params is not None:
            error = joint_error_mm(body, params, truth)
    median = statistics.median(times)
    record = {
        "bench": "capture.ingest" if args.c3d else "capture.fit",
        "frames": frames,
        "rate_hz": args.rate,
        "markers": len(BENCH_LANDMARKS),
        "threads": args.threads,
        "runs": len(times),
        "median_s": round(median, 3),
        "min_s": round(min(times), 3),
        "real_time_ratio": round(median / args.seconds, 3),
        "median_cpu_s": round(statistics.median(cpu), 3),
        "cpu_real_time_ratio": round(statistics.median(cpu) / args.seconds, 3),
        "joint_error_mm": round(error, 2),
    }
    print(json.dumps(record), flush=True)


def _fit_runner(body, positions, ids, offsets, rate):  # type: ignore[no-untyped-def]
    labels = tuple(BENCH_LANDMARKS)
    return lambda: fit_body(positions, rate, ids, offsets, body, labels).params


def _ingest_runner(positions: np.ndarray, args: argparse.Namespace):  # type: ignore[no-untyped-def]
    import tempfile
    from pathlib import Path

    from favor.capture.evaluate import landmark_capture_c3d
    from favor.capture.ingest import ingest_bytes
    from favor.capture.output import params_of_record
    from favor.schemas.ingest import IngestOptions

    path = Path(tempfile.mkdtemp()) / "bench.c3d"
    marker_map = landmark_capture_c3d(path, positions, args.rate)
    data = path.read_bytes()
    options = IngestOptions(markers=marker_map, fps=round(args.rate))

    def run():  # type: ignore[no-untyped-def]
        return params_of_record(ingest_bytes(data, "bench.c3d", options).sequence)

    return run


if __name__ == "__main__":
    main()
