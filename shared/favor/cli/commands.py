"""Sub-commands of ``favor``.  Each is a thin call into the library."""

from __future__ import annotations

import argparse
from pathlib import Path

from favor.cli import EXIT_OK, EXIT_PROBLEM, emit, progress
from favor.errors import invalid_request


def register(sub: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Add the core commands; returns the ``favor eval`` sub-parsers for other command families."""
    p = sub.add_parser(
        "validate",
        help="check a favor.scene/v1 file",
        description="Exit 0 when valid; otherwise exit 2 with the RFC 9457 problem JSON on stdout.",
    )
    p.add_argument("scene", type=Path, help="scene JSON file")
    p.set_defaults(handler=cmd_validate)

    p = sub.add_parser("ground", help="instruction → the grounding object (program, steps, start/target poses)")
    p.add_argument("scene", type=Path, help="scene JSON file")
    p.add_argument("instruction", help='e.g. "please put the wine bottle on top of the rack"')
    p.add_argument("--hand", choices=("right", "left", "auto"), default="auto")
    p.set_defaults(handler=cmd_ground)

    for name, helptext, handler in (
        ("keyframes", "start, grasp and place keyframes per step (favor.motion/v1, 3 frames a step)", cmd_keyframes),
        ("rearrange", "the whole pipeline in-process: grounding → keyframes → in-between motion", cmd_rearrange),
    ):
        p = sub.add_parser(name, help=helptext)
        batch = name == "rearrange"
        p.add_argument("scene", type=Path, nargs="?" if batch else None, help="scene JSON file")
        p.add_argument(
            "instruction", nargs="?" if batch else None, help='e.g. "please put the wine bottle on top of the rack"'
        )
        p.add_argument(
            "-o", "--out", type=Path, default=None,
            help="output motion JSON (default: stdout); with --batch, the output folder",
        )  # fmt: skip
        if batch:
            p.add_argument(
                "--batch", type=Path, default=None, metavar="JOBS.jsonl",
                help="many jobs in one process: one JSON object a line (scene, instruction, options, id); "
                "motions and results.jsonl go to -o DIR (docs/cli.md)",
            )  # fmt: skip
            p.add_argument(
                "--inbetween-engine", choices=("inet", "synth"), default=None,
                help="in-between engine (default: FAVOR_INBETWEEN_ENGINE, else synth); inet falls back to synth",
            )  # fmt: skip
        p.add_argument("--fps", type=int, default=30, help="frames per second (1–240; FAVOR captured at 120)")
        p.add_argument("--hand", choices=("right", "left", "auto"), default="auto")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--start-pose", choices=("rest", "t-pose"), default="rest")
        p.add_argument(
            "--keyframe-engine", choices=("knet", "optimize"), default=None,
            help="grasp/place keyframe engine (default: FAVOR_KEYFRAME_ENGINE, docs/keyframes.md)",
        )  # fmt: skip
        p.set_defaults(handler=handler)

    ev = sub.add_parser("eval", help="evaluations over case sets").add_subparsers(dest="what", required=True)
    g = ev.add_parser("grounding", help="grounding accuracy over a case file")
    g.add_argument("--cases", type=Path, default=Path("tests/data/grounding_cases.json"))
    g.add_argument("--min-accuracy", type=float, default=0.0, help="exit 2 below this accuracy (0–1)")
    g.add_argument("--report", type=Path, default=None, metavar="DIR", help="also write an HTML report with plots here")
    g.set_defaults(handler=cmd_eval_grounding)
    m = ev.add_parser("motion", help="motion quality (issue checks) over the grounding cases, end to end")
    m.add_argument("--cases", type=Path, default=Path("tests/data/grounding_cases.json"))
    m.add_argument("--scenes-dir", type=Path, default=Path("examples"))
    m.add_argument("--limit", type=int, default=None, help="run only the first N feasible cases")
    m.add_argument("--min-pass-rate", type=float, default=0.0, help="exit 2 below this share of passing cases")
    m.add_argument(
        "--engine", choices=("inet", "synth"), default=None,
        help="in-between engine to evaluate (ungated: inet's own motions; the report adds its fallback rate)",
    )  # fmt: skip
    m.add_argument(
        "--keyframe-engine", choices=("knet", "optimize"), default=None,
        help="keyframe engine of every case (default: the keyframe_engine setting); the report counts its fallbacks",
    )  # fmt: skip
    m.add_argument(
        "--report", type=Path, default=None, metavar="DIR",
        help="also write an HTML report here: metric distributions and a contact sheet per failing case",
    )  # fmt: skip
    m.set_defaults(handler=cmd_eval_motion)
    h = ev.add_parser(
        "heldout",
        help="the motion checks on held-out cases, on our body and re-posed on Anny (needs the heldout extra)",
    )
    h.add_argument("--cases", type=Path, default=Path("tests/data/heldout_cases.json"))
    h.add_argument("--scenes-dir", type=Path, default=Path("examples"))
    h.add_argument("--limit", type=int, default=None, help="run only the first N feasible cases")
    h.add_argument("--out", type=Path, default=None, help="also write the report JSON here")
    h.add_argument("--save-motions", type=Path, default=None, help="write each case's motion JSON to this folder")
    h.add_argument(
        "--anny-root",
        choices=("shoulders", "pelvis"),
        default="shoulders",
        help="where Anny's root goes: shoulder line over ours (default) or root over our pelvis",
    )
    h.set_defaults(handler=cmd_eval_heldout)
    k = ev.add_parser("keyframes", help="grasp/place keyframe quality over generated configurations")
    k.add_argument("--count", type=int, default=200, help="object/pose configurations (default 200)")
    k.add_argument("--seeds", type=int, default=10, help="seeds for APD (diversity); < 2 skips it")
    k.add_argument("--diversity-count", type=int, default=20, help="configurations the APD pass uses")
    k.add_argument("--seed", type=int, default=0, help="generator seed")
    k.add_argument(
        "--engine", choices=("knet", "optimize"), default=None,
        help="keyframe engine (default: FAVOR_KEYFRAME_ENGINE)",
    )  # fmt: skip
    k.add_argument("--budget", type=float, default=None, help="stop starting new cases after this many seconds")
    k.set_defaults(handler=cmd_eval_keyframes)

    p = sub.add_parser(
        "render-motion", help="MP4 or GIF plus a contact-sheet PNG of a favor.motion/v1 file or an ingested .npz"
    )
    p.add_argument("motion", type=Path, help="motion JSON (from favor rearrange) or a sequence .npz (favor ingest)")
    p.add_argument(
        "--scene", type=Path, default=None, help="the scene the motion was made for (a .npz: default its own)"
    )
    p.add_argument("--out", type=Path, required=True, help="output .mp4 or .gif")
    p.add_argument("--fps", type=float, default=None, help="playback rate (default: the motion's fps)")
    p.add_argument("--size", type=int, default=480, help="image height in pixels (width is 4:3)")
    p.add_argument("--every", type=int, default=1, help="render every Nth frame")
    p.set_defaults(handler=cmd_render_motion)

    p = sub.add_parser("render-pose", help="PNG views of each keyframe of a favor.motion/v1 file with the scene")
    p.add_argument("motion", type=Path, help="motion JSON (from favor keyframes or favor rearrange)")
    p.add_argument("--scene", type=Path, required=True, help="the scene the motion was made for")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(handler=cmd_render_pose)

    p = sub.add_parser("render", help="render the scene's virtual camera views as PNG (colour, depth, masks)")
    p.add_argument("scene", type=Path, help="scene JSON file")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(handler=cmd_render)

    p = sub.add_parser("schemas", help="write or check the JSON Schema files of the contracts")
    p.add_argument("--out", type=Path, default=Path("docs/schemas"), help="folder (default docs/schemas)")
    p.add_argument("--check", action="store_true", help="exit 2 when the files are not current")
    p.set_defaults(handler=cmd_schemas)
    return ev


def cmd_validate(args: argparse.Namespace) -> int:
    from favor.schemas.validate import load_scene

    scene = load_scene(args.scene)
    kinds: dict[str, int] = {}
    for obj in scene.objects:
        kinds[obj.shape.type] = kinds.get(obj.shape.type, 0) + 1
    emit(
        {
            "valid": True,
            "schema": "favor.scene/v1",
            "name": scene.name,
            "objects": len(scene.objects),
            "static": sum(o.static for o in scene.objects),
            "shapes": kinds,
        }
    )
    return EXIT_OK


def cmd_schemas(args: argparse.Namespace) -> int:
    from favor.schemas.export import stale_schemas, write_schemas

    if args.check:
        stale = stale_schemas(args.out)
        if stale:
            progress(f"stale JSON Schema files in {args.out}: {', '.join(stale)} (run `favor schemas`)")
            return EXIT_PROBLEM
        progress(f"{args.out}: JSON Schema files are current")
        return EXIT_OK
    for path in write_schemas(args.out):
        progress(f"wrote {path}")
    return EXIT_OK


def cmd_render(args: argparse.Namespace) -> int:
    from favor.grounding.render import render_command

    paths = render_command(args.scene, args.out)
    emit({"out": str(args.out), "files": sorted(p.name for p in paths)})
    return EXIT_OK


def cmd_ground(args: argparse.Namespace) -> int:
    from favor.grounding import GroundingOptions, ground
    from favor.schemas.validate import load_scene

    scene = load_scene(args.scene)
    grounding = ground(scene, args.instruction, GroundingOptions(hand=args.hand, base_dir=args.scene.resolve().parent))
    emit(grounding.model_dump(mode="json"))
    return EXIT_OK


def cmd_eval_grounding(args: argparse.Namespace) -> int:
    from favor.grounding.evaluate import run_cases

    report = run_cases(args.cases)
    if args.report is not None:
        from favor.eval.report import write_grounding_report

        progress(f"report: {write_grounding_report(report, args.report)}")
    emit(report)
    return EXIT_OK if report["accuracy"] >= args.min_accuracy else EXIT_PROBLEM


def _request(args: argparse.Namespace):  # -> tuple[Scene, RearrangeRequest]
    from favor.schemas.validate import load_scene, request_from_obj

    scene = load_scene(args.scene)
    req = request_from_obj(
        {
            "scene": scene.dump(),
            "instruction": args.instruction,
            "options": {
                "fps": args.fps,
                "hand": args.hand,
                "seed": args.seed,
                "start_pose": args.start_pose,
                **({"keyframe_engine": args.keyframe_engine} if args.keyframe_engine is not None else {}),
                **({"inbetween_engine": e} if (e := getattr(args, "inbetween_engine", None)) else {}),
            },
        }
    )
    return scene, req


def _write_motion(doc: dict, out: Path | None) -> None:
    import json
    import os
    import tempfile

    if out is None:
        emit(doc)
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump(doc, f)
    os.replace(tmp, out)


def _summary(doc: dict, out: Path | None, seconds: float) -> None:
    events = ", ".join(f"{e['type']} {e['object']} @{e['frame']}" for e in doc.get("events", []))
    metrics = doc.get("metrics") or {}
    shown = {k: metrics[k] for k in sorted(metrics) if metrics[k] is not None}
    where = f" -> {out}" if out else ""
    progress(f"{doc['num_frames']} frames at {doc['fps']} fps in {seconds:.1f} s{where}; events: {events}")
    if shown:
        progress(
            "metrics: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in shown.items())
        )


def _run_until(args: argparse.Namespace, until: str) -> int:
    import time

    from favor.errors import FavorError
    from favor.pipeline import StageInput, get_stage, stage_names

    scene, req = _request(args)
    available = stage_names()
    wanted = ("grounding", "keyframe", "inbetween")[: ("grounding", "keyframe", "inbetween").index(until) + 1]
    missing = [s for s in wanted if s not in available]
    if missing:
        raise FavorError("stage-unavailable", f"this build lacks the stage(s) {', '.join(missing)}", 503)
    inp = StageInput(scene, req.instruction, req.options)
    t0 = time.perf_counter()
    for name in wanted:
        t = time.perf_counter()
        inp.previous[name] = get_stage(name)(inp)
        progress(f"{name}: {time.perf_counter() - t:.2f} s")
    doc = inp.previous[until]["motion"]
    _write_motion(doc, args.out)
    _summary(doc, args.out, time.perf_counter() - t0)
    return EXIT_OK


def cmd_keyframes(args: argparse.Namespace) -> int:
    return _run_until(args, "keyframe")


def cmd_rearrange(args: argparse.Namespace) -> int:
    if args.batch is not None:
        from favor.cli.batch import run_batch

        if args.scene is not None or args.instruction is not None or args.out is None:
            raise invalid_request("--batch JOBS.jsonl takes no scene or instruction and needs -o DIR")
        report = run_batch(args.batch, args.out)
        emit(report)
        return EXIT_OK if report["failed"] == 0 else EXIT_PROBLEM
    if args.scene is None or args.instruction is None:
        raise invalid_request("favor rearrange needs SCENE and INSTRUCTION (or --batch JOBS.jsonl -o DIR)")
    return _run_until(args, "inbetween")


def cmd_render_motion(args: argparse.Namespace) -> int:
    from favor.motion.render_motion import render_motion_command

    paths = render_motion_command(args.motion, args.scene, args.out, fps=args.fps, size=args.size, every=args.every)
    emit({"files": [str(p) for p in paths]})
    return EXIT_OK


def cmd_eval_motion(args: argparse.Namespace) -> int:
    from favor.motion.evaluate import run_motion_eval, ungated_rearrange
    from favor.schemas.api import Options

    opts = Options(inbetween_engine=args.engine, keyframe_engine=args.keyframe_engine)
    if args.report is None:
        report = run_motion_eval(args.cases, limit=args.limit, scenes_dir=args.scenes_dir, options=opts)
    else:
        from favor.eval.report import write_motion_report
        from favor.schemas.api import Options
        from favor.schemas.motion import Motion
        from favor.schemas.scene import Scene

        run = ungated_rearrange()
        made: list[tuple[str, Scene, Motion]] = []  # in call order: at most one call per case, in case order

        def keep(scene: Scene, instruction: str, options: Options) -> Motion:
            motion = run(scene, instruction, options)
            made.append((instruction, scene, motion))
            return motion

        report = run_motion_eval(args.cases, limit=args.limit, scenes_dir=args.scenes_dir, pipeline=keep, options=opts)
        motions: dict[str, tuple[Scene, Motion]] = {}
        k = 0
        for r in report["results"]:
            if k < len(made) and made[k][0] == r["instruction"]:
                motions[str(r["id"])] = made[k][1:]
                k += 1
        progress(f"report: {write_motion_report(report, args.report, motions)}")
    emit(report)
    return EXIT_OK if report["pass_rate"] >= args.min_pass_rate else EXIT_PROBLEM


def cmd_eval_heldout(args: argparse.Namespace) -> int:
    from favor.eval.heldout import run_heldout_eval, summary_lines, write_report

    report = run_heldout_eval(
        args.cases,
        limit=args.limit,
        scenes_dir=args.scenes_dir,
        anny_root=args.anny_root,
        motions_dir=args.save_motions,
    )
    if args.out is not None:
        write_report(report, args.out)
    for line in summary_lines(report):
        progress(line)
    emit(report)
    return EXIT_OK


def cmd_render_pose(args: argparse.Namespace) -> int:
    from favor.keyframes.render_pose import render_pose_command

    paths = render_pose_command(args.motion, args.scene, args.out)
    emit({"out": str(args.out), "files": sorted(p.name for p in paths)})
    return EXIT_OK


def cmd_eval_keyframes(args: argparse.Namespace) -> int:
    from favor.keyframes import KeyframeOptions
    from favor.keyframes.evaluate import evaluate_keyframes
    from favor.settings import get_settings

    engine = args.engine or get_settings().keyframe_engine
    progress(f"{engine}: solving {args.count} configurations (+ APD over {args.seeds} seeds on {args.diversity_count})")
    report = evaluate_keyframes(
        args.count,
        args.seeds,
        seed=args.seed,
        diversity_count=args.diversity_count,
        options=KeyframeOptions(engine=engine),
        time_budget_s=args.budget,
    )
    emit(report.as_dict())
    return EXIT_OK
