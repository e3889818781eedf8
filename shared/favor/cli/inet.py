"""``favor inet train`` (dataset folder -> checkpoints) and ``favor inet export`` (checkpoints -> ONNX weights)."""

from __future__ import annotations

import argparse
from pathlib import Path

from favor.cli import EXIT_OK, emit, progress
from favor.errors import invalid_request


def register(sub: argparse._SubParsersAction, evaluations: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inet", help="the learned in-betweening network: train and export (docs/inet.md)")
    cmds = p.add_subparsers(dest="inet_command", metavar="SUBCOMMAND", required=True)
    t = cmds.add_parser(
        "train",
        help="train the 0:G and G:P models on a dataset folder (resumable)",
        description="Builds the windows of the index's train/val splits (cached in CKPT), trains each model for "
        "its share of --minutes of wall time, printing validation metrics; running it again on CKPT resumes. "
        "Prints a JSON summary on stdout.",
    )
    t.add_argument("--data", type=Path, required=True, help="a dataset folder with index.json (favor dataset build)")
    t.add_argument("-o", "--out", type=Path, required=True, metavar="CKPT", help="checkpoint folder (0g.pt, gp.pt)")
    t.add_argument("--model", choices=("0g", "gp", "both"), default="both")
    t.add_argument("--minutes", type=float, default=20.0, help="wall-clock minutes per model, in total (default 20)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    t.add_argument("--stride", type=int, default=2, help="a window every N frames (default 2)")
    t.add_argument("--limit", type=int, default=None, help="use only the first N sequences of each split")
    t.set_defaults(handler=cmd_train)
    e = cmds.add_parser("export", help="checkpoints -> ONNX (parity-checked) and inet.json")
    e.add_argument("ckpt", type=Path, metavar="CKPT", help="checkpoint folder from favor inet train")
    e.add_argument("-o", "--out", type=Path, required=True, help="weights folder (e.g. shared/favor/weights/inet)")
    e.set_defaults(handler=cmd_export)

    v = evaluations.add_parser(
        "inbetween",
        help="in-between engines side by side: Motion I gates, fallback rate, PSKL-J (0:G, G:P) against a split",
    )
    v.add_argument("--engines", default="inet,synth", help="comma-separated engines (default inet,synth)")
    v.add_argument("--cases", type=Path, default=Path("tests/data/grounding_cases.json"))
    v.add_argument("--scenes-dir", type=Path, default=Path("examples"))
    v.add_argument("--limit", type=int, default=None, help="only the first N feasible cases")
    v.add_argument(
        "--data", type=Path, default=None, help="dataset folder for the PSKL-J reference (e.g. data/synth-f16)"
    )
    v.add_argument("--split", choices=("train", "val", "test"), default="test")
    v.add_argument(
        "--real", type=Path, action="append", default=[], metavar="SEQ.npz",
        help="an ingested capture (favor ingest); PSKL-J against it over the upper body; repeatable",
    )  # fmt: skip
    v.add_argument("--cache", type=Path, default=Path("out/eval-inbetween"), help="cached keyframe stage outputs")
    v.add_argument(
        "--on-sequences", action="store_true",
        help="the paper's protocol: in-between the --data split's own keyframes and compare with those sequences "
        "(--cases, --scenes-dir, --real and --cache are not used; --limit counts sequences)",
    )  # fmt: skip
    v.set_defaults(handler=cmd_eval_inbetween)


def cmd_train(args: argparse.Namespace) -> int:
    from favor.inet.train import TrainConfig, train
    from favor.inet.windows import Kind

    if args.minutes <= 0 or args.threads < 1 or args.stride < 1 or (args.limit is not None and args.limit < 1):
        raise invalid_request("--minutes must be > 0 and --threads, --stride and --limit >= 1")
    kinds: tuple[Kind, ...] = ("0g", "gp") if args.model == "both" else (args.model,)
    cfg = TrainConfig(
        minutes=args.minutes / len(kinds), seed=args.seed, threads=args.threads, stride=args.stride, limit=args.limit
    )
    emit(train(args.data, args.out, kinds, cfg, progress=True, log=progress))
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from favor.inet.export import export

    emit(export(args.ckpt, args.out))
    return EXIT_OK


def cmd_eval_inbetween(args: argparse.Namespace) -> int:
    import favor.motion.stage  # noqa: F401  (registers the engines)
    from favor.eval.inbetween import run_inbetween_eval
    from favor.motion.engines import inbetween_engine_names

    engines = tuple(e.strip() for e in args.engines.split(",") if e.strip())
    unknown = [e for e in engines if e not in inbetween_engine_names()]
    if not engines or unknown:
        raise invalid_request(f"--engines: unknown {unknown}; choices: {', '.join(inbetween_engine_names())}")
    if args.on_sequences:
        from favor.eval.inbetween import run_sequence_eval

        if args.data is None:
            raise invalid_request("--on-sequences needs --data (a dataset folder with index.json)")
        report = run_sequence_eval(engines, args.data, split=args.split, limit=args.limit)
        for name, r in report["engines"].items():
            progress(f"{name}: pass {r['passed']}/{r['total']} fallback {r['fallback_rate']} pskl_j {r['pskl_j']}")
        emit(report)
        return EXIT_OK
    report = run_inbetween_eval(
        engines, cases=args.cases, scenes_dir=args.scenes_dir, limit=args.limit, data=args.data, split=args.split,
        cache=args.cache, real=args.real or None,
    )  # fmt: skip
    for name, r in report["engines"].items():
        progress(f"{name}: pass {r['passed']}/{r['total']} fallback {r['engines'].get('inet_fallback_rate')}")
    emit(report)
    return EXIT_OK
