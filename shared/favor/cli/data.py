"""``favor dataset build|stats DIR``, ``favor data generate``, ``favor data keyframes`` and ``favor data
keyframes-from-sequences``: the dataset index, the synthetic sequence generator and KNET's keyframe samples
(generated, or read off a dataset's sequences)."""

from __future__ import annotations

import argparse
from pathlib import Path

from favor.cli import EXIT_OK, emit, progress


def register(sub: argparse._SubParsersAction, evaluations: argparse._SubParsersAction) -> None:
    ds = sub.add_parser("dataset", help="index a folder of sequence .npz files and summarize it")
    dsub = ds.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    b = dsub.add_parser("build", help="scan DIR for sequences (recursively), validate them, write DIR/index.json")
    b.add_argument("dir", type=Path, help="dataset folder")
    b.set_defaults(handler=cmd_dataset_build)
    s = dsub.add_parser("stats", help="counts, durations, splits, objects, relations and sources of DIR's index")
    s.add_argument("dir", type=Path, help="dataset folder (with index.json; built first when missing)")
    s.set_defaults(handler=cmd_dataset_stats)

    data = sub.add_parser("data", help="make training data")
    dsub = data.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    g = dsub.add_parser(
        "generate",
        help="synthetic sequences: random tabletop scenes + instructions through the whole pipeline",
        description="Resumable: a rerun with the same seed skips finished and logged-failed samples.",
    )
    g.add_argument("--count", type=int, required=True, help="samples 0..COUNT-1 of the seed")
    g.add_argument("--seed", type=int, default=0, help="run seed; sample i draws from (seed, i)")
    g.add_argument("--jobs", type=int, default=1, help="worker processes (each loads the models once)")
    g.add_argument("-o", "--out", type=Path, required=True, help="output folder (shards, failures.jsonl)")
    g.add_argument("--fps", type=int, default=30, help="frames per second of the motions")
    g.add_argument("--float16", action="store_true", help="store float arrays as float16 (compact shards)")
    g.add_argument("--no-clutter", action="store_true", help="skip the clutter enrichment")
    g.add_argument("--no-index", action="store_true", help="do not (re)build DIR/index.json at the end")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(handler=cmd_data_generate)
    k = dsub.add_parser(
        "keyframes",
        help="grasp and place keyframes (KNET's data): random scenes through the grounding and the keyframe optimizer",
        description="Resumable: a rerun with the same seed skips finished and logged-failed samples.",
    )
    k.add_argument("--count", type=int, required=True, help="samples 0..COUNT-1 of the seed (two keyframes each)")
    k.add_argument("--seed", type=int, default=0, help="run seed; sample i draws from (seed, i)")
    k.add_argument("--jobs", type=int, default=1, help="worker processes (each loads the models once)")
    k.add_argument("-o", "--out", type=Path, required=True, help="output folder (keyframes-XXXX.npz shards)")
    k.add_argument("--float32", action="store_true", help="store the pose columns as float32 (default float16)")
    k.add_argument("--clutter", action="store_true", help="enrich the support with clutter first")
    k.add_argument("--quiet", action="store_true", help="no progress bar")
    k.set_defaults(handler=cmd_data_keyframes)
    q = dsub.add_parser(
        "keyframes-from-sequences",
        help="grasp and place keyframes of a dataset's sequences (synthesized and ingested), in KNET's shard format",
        description="Every sequence's grasp and release frames with the object, the standing spot fitted from the "
        "soles, the approach and the gate measures; a rerun replaces the shards.",
    )
    q.add_argument("data", type=Path, help="dataset folder (sequence .npz files, e.g. data/synth-f16)")
    q.add_argument("-o", "--out", type=Path, required=True, help="output folder (keyframes-XXXX.npz shards)")
    q.add_argument("--limit", type=int, default=None, help="only the first N sequences (sorted by path)")
    q.add_argument("--float32", action="store_true", help="store the pose columns as float32 (default float16)")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(handler=cmd_data_keyframes_from_sequences)


def cmd_dataset_build(args: argparse.Namespace) -> int:
    from favor.dataset.index import build_index, write_index

    index = build_index(args.dir, on_skip=lambda path, problem: progress(f"skipped {path}: {problem}"))
    path = write_index(args.dir, index)
    emit({"index": str(path), "sequences": len(index.sequences), "counts": index.counts(), "skipped": index.skipped})
    return EXIT_OK


def cmd_dataset_stats(args: argparse.Namespace) -> int:
    from favor.dataset.index import INDEX_FILE, build_index, load_index, write_index
    from favor.dataset.stats import dataset_stats

    if not (Path(args.dir) / INDEX_FILE).exists():
        progress(f"{args.dir}: no {INDEX_FILE}; building it")
        write_index(args.dir, build_index(args.dir))
    emit(dataset_stats(load_index(args.dir)))
    return EXIT_OK


def cmd_data_generate(args: argparse.Namespace) -> int:
    import numpy as np

    from favor.datagen.runner import generate
    from favor.datagen.sample import SampleConfig
    from favor.errors import invalid_request

    if not 1 <= args.fps <= 240:
        raise invalid_request(f"--fps must be 1-240, got {args.fps}")
    config = SampleConfig(fps=args.fps, dtype=np.float16 if args.float16 else np.float32, clutter=not args.no_clutter)
    summary = generate(args.out, args.count, args.seed, args.jobs, config, progress=not args.quiet)
    doc = summary.as_dict()
    if not args.no_index:
        from favor.dataset.index import build_index, write_index

        index = build_index(args.out)
        doc["index"] = {"path": str(write_index(args.out, index)), "sequences": len(index.sequences)}
    emit(doc)
    return EXIT_OK


def cmd_data_keyframes(args: argparse.Namespace) -> int:
    import numpy as np

    from favor.datagen.keyframes import KeyframeSampleConfig, generate_keyframes

    config = KeyframeSampleConfig(clutter=args.clutter, dtype=np.float32 if args.float32 else np.float16)
    summary = generate_keyframes(args.out, args.count, args.seed, args.jobs, config, progress=not args.quiet)
    emit(summary.as_dict())
    return EXIT_OK


def cmd_data_keyframes_from_sequences(args: argparse.Namespace) -> int:
    import numpy as np

    from favor.datagen.runner import progress_bar
    from favor.datagen.sequence_keyframes import keyframes_from_sequences
    from favor.errors import invalid_request

    if args.limit is not None and args.limit < 1:
        raise invalid_request(f"--limit must be >= 1, got {args.limit}")
    bar = progress_bar(0, 0, not args.quiet, unit="seq")

    def tick(done: int, total: int, _name: str) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        summary = keyframes_from_sequences(
            args.data, args.out, dtype=np.float32 if args.float32 else np.float16, limit=args.limit, progress=tick
        )
    finally:
        bar.close()
    emit(summary.as_dict())
    return EXIT_OK
