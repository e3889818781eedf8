"""The batch run behind ``favor data generate``: samples ``0 .. count-1`` of a seed, resumable, in workers.

- Output: ``DIR/shard-XXXX/synth-sS-IIIIII.npz`` (+ ``.scene.json``) per success
  (:func:`favor.datagen.sample.sample_path`), ``DIR/failures.jsonl`` one JSON line per failed
  sample (``seed``, ``index``, ``problem``, ``detail``, ``relation``, ``seconds``) and
  ``DIR/generate.json``, the run's summary (written atomically at the end).
- Resumable: a sample whose ``.npz`` exists, or whose failure is logged for this seed, is skipped,
  so a rerun with the same seed and a larger count continues where the last stopped and leaves
  the finished files untouched.  Sequence files are written atomically, so a killed run leaves no
  half-written one.
- ``jobs`` worker processes (spawned; each loads the models once, on its first sample); one job
  runs in this process.  The outcome of a sample depends only on ``(seed, index)``.
- A progress bar on stderr (tqdm) with the successes and failures so far.
"""

from __future__ import annotations

import functools
import json
import multiprocessing
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from favor.datagen.sample import (
    SampleConfig,
    SampleResult,
    generate_sample,
    load_failures,
    sample_name,
    sample_path,
)
from favor.dataset.index import write_json_atomic
from favor.errors import FavorError

FAILURES_FILE = "failures.jsonl"
SUMMARY_FILE = "generate.json"
MAX_COUNT = 1_000_000
CRASHED = "worker-crashed"
"""The problem type of samples lost with a dead worker (counted, not logged: a rerun retries them)."""


@dataclass
class RunSummary:
    """What a run did (``seconds`` sums the stage timings of this run's samples)."""

    seed: int
    count: int
    jobs: int
    existing: int = 0
    generated: int = 0
    failed: int = 0
    skipped_failed: int = 0
    problems: dict[str, int] = field(default_factory=dict)
    relations: dict[str, int] = field(default_factory=dict)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def sequences_per_minute(self) -> float:
        return 60.0 * self.generated / self.wall_s if self.wall_s > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "sequences_per_minute": round(self.sequences_per_minute, 3)}


_worker_config: SampleConfig | None = None


def _init_worker(config: SampleConfig) -> None:
    """Load what every sample needs once per worker process (body model, stages, paraphraser)."""
    global _worker_config
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from favor.body import get_body_model
    from favor.datagen.instructions import default_paraphraser
    from favor.pipeline import stage_names

    stage_names()
    get_body_model()
    if config.paraphraser is None:
        config.paraphraser = default_paraphraser()
    _worker_config = config


def _run_one(seed: int, out_dir: str, index: int) -> SampleResult:
    return generate_sample(seed, index, Path(out_dir), _worker_config)


R = TypeVar("R")


def map_samples(
    work: Callable[[int], R],
    pending: list[int],
    jobs: int,
    initializer: Callable[..., None],
    initargs: tuple[Any, ...],
    crashed: Callable[[int, str], R],
) -> Iterator[R]:
    """``work(i)`` for each pending sample index, each result as it finishes: in this process when ``jobs``
    is 1, else in ``jobs`` spawned worker processes that each run ``initializer(*initargs)`` once
    (``work`` must then be picklable: a module-level function or a ``functools.partial`` of one).

    A worker that dies (a crash, the OOM killer) breaks the pool: the samples not finished are then
    reported as ``crashed(index, reason)``, so the caller can leave them to a rerun.
    """
    if jobs <= 1:
        initializer(*initargs)
        for i in pending:
            yield work(i)
        return
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=initializer, initargs=initargs)
    finished: set[int] = set()
    try:
        futures = {pool.submit(work, i): i for i in pending}
        for f in as_completed(futures):
            try:
                res = f.result()
            except BrokenProcessPool as e:
                for i in pending:
                    if i not in finished:
                        yield crashed(i, f"a worker process died: {e}")
                return
            finished.add(futures[f])
            yield res
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _results(pending: list[int], seed: int, out_dir: Path, jobs: int, config: SampleConfig) -> Iterator[SampleResult]:
    """Each pending sample's result as it finishes (:func:`map_samples`; a dead worker's samples are
    ``worker-crashed`` failures, which are not logged, so a rerun retries them)."""
    return map_samples(
        functools.partial(_run_one, seed, str(out_dir)), pending, jobs, _init_worker, (config,),
        lambda i, why: SampleResult(i, sample_name(seed, i), ok=False, problem=CRASHED, detail=why),
    )  # fmt: skip


def progress_bar(total: int, initial: int, enabled: bool, unit: str = "seq") -> Any:
    """The runs' tqdm bar on stderr (``enabled`` false: a silent one)."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit=unit, file=sys.stderr, disable=not enabled, dynamic_ncols=True)


def check_run(count: int, jobs: int, seed: int) -> None:
    """A run's arguments, as ``invalid-request`` problems: 1 <= count <= MAX_COUNT, 1 <= jobs <= 64, seed >= 0."""
    if not 1 <= count <= MAX_COUNT:
        raise FavorError("invalid-request", f"count must be 1-{MAX_COUNT}, got {count}")
    if not 1 <= jobs <= 64:
        raise FavorError("invalid-request", f"jobs must be 1-64, got {jobs}")
    if seed < 0:
        raise FavorError("invalid-request", f"seed must be >= 0, got {seed}")


def generate(
    out_dir: Path,
    count: int,
    seed: int = 0,
    jobs: int = 1,
    config: SampleConfig | None = None,
    *,
    progress: bool = True,
) -> RunSummary:
    """Make samples ``0 .. count-1`` of ``seed`` under ``out_dir`` (see the module docstring)."""
    check_run(count, jobs, seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = config or SampleConfig()
    summary = RunSummary(seed, count, jobs)
    failures_path = out_dir / FAILURES_FILE
    logged = {i for i, doc in load_failures(failures_path).items() if doc.get("seed") == seed}
    pending = []
    for i in range(count):
        if sample_path(out_dir, seed, i).exists():
            summary.existing += 1
        elif i in logged:
            summary.skipped_failed += 1
        else:
            pending.append(i)
    problems: Counter[str] = Counter()
    relations: Counter[str] = Counter()
    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    bar = progress_bar(count, count - len(pending), progress)
    try:
        with failures_path.open("a", encoding="utf-8") as log:
            for res in _results(pending, seed, out_dir, jobs, cfg):
                for k, v in res.seconds.items():
                    stages[k] = stages.get(k, 0.0) + v
                if res.ok:
                    summary.generated += 1
                    relations[res.relation or "?"] += 1
                else:
                    summary.failed += 1
                    problems[res.problem or "unknown"] += 1
                    if res.problem != CRASHED:
                        log.write(json.dumps({"seed": seed, **res.as_dict()}) + "\n")
                        log.flush()
                bar.set_postfix(ok=summary.generated, failed=summary.failed, refresh=False)
                bar.update(1)
    finally:
        bar.close()
    summary.wall_s = round(time.perf_counter() - t0, 3)
    summary.problems = dict(problems.most_common())
    summary.relations = dict(sorted(relations.items()))
    summary.stage_seconds = {k: round(v, 3) for k, v in sorted(stages.items())}
    write_json_atomic(out_dir / SUMMARY_FILE, summary.as_dict())
    return summary
