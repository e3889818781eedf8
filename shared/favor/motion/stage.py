"""The ``inbetween`` pipeline stage, and the whole rearrangement in-process.

Input: ``previous["keyframe"]["motion"]`` (the keyframe document) and, when present,
``previous["grounding"]["grounding"]``.  Output: ``{"motion": <favor.motion/v1>}``.
Deterministic for a given request, so idempotent on (job id, stage).

Every motion the stage returns has passed the gate of :mod:`favor.motion.bounds`.  A motion that
breaks a bound is made again with the next plan (:data:`PLANS`: the default, then
:meth:`MotionOptions.cautious` — slower hands and steps, wider walks round the furniture, more eq. 5 — then
:meth:`MotionOptions.yielding` — the cautious plan with an empty hand's wrist free to leave its path in eq. 5);
when no plan passes, the job fails with a ``motion-infeasible`` problem listing the broken bounds of
the last plan, never a silent success.  ``generator.inbetween`` says which plan made the motion.

Two engines (:mod:`favor.motion.engines`): ``synth`` (the plans above) and ``inet`` (the learned
rollouts of :mod:`favor.motion.inet_engine` inside the synthesizer's plan).  An ``inet`` motion that
breaks a bound is replaced by the synthesizer's, and says so: ``engine`` "synth", ``fallback`` true,
``plan`` "inet->default" (or "inet->cautious"), ``chunks`` the rollout's.  The keyframe stage's
``generator.keyframes`` is carried over into the final document.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from favor.errors import FavorError
from favor.motion.bounds import enforce_bounds as gate
from favor.motion.config import MotionOptions
from favor.motion.engines import engine_for, get_inbetween_engine, register_inbetween_engine
from favor.motion.synthesize import synthesize_detailed, synthesize_motion
from favor.pipeline import StageInput, register, run_all
from favor.schemas.api import Options
from favor.schemas.motion import Generator, InbetweenProvenance, KeyframeProvenance, Motion
from favor.schemas.scene import Scene


def options_from_request(options: Options) -> MotionOptions:
    """The synthesizer's options for an API request's ``options``."""
    return MotionOptions(fps=options.fps, start_pose=options.start_pose)


PLANS: tuple[tuple[str, Callable[[MotionOptions], MotionOptions]], ...] = (
    ("default", lambda o: o),
    ("cautious", MotionOptions.cautious),
    ("yielding", MotionOptions.yielding),
)
"""The synthesizer's plans, tried in order until one's motion passes the bounds gate."""


def _keyframes(inp: StageInput) -> Any:
    try:
        return inp.previous["keyframe"]["motion"]
    except KeyError as e:
        raise FavorError(
            "invalid-request", "the inbetween stage needs the keyframe stage's output (previous.keyframe.motion)"
        ) from e


def _synthesize(inp: StageInput, options: MotionOptions) -> Motion:
    grounding = inp.previous.get("grounding", {}).get("grounding")
    return synthesize_motion(inp.scene, grounding, _keyframes(inp), options, job_id=inp.job_id)


def _with_provenance(inp: StageInput, motion: Motion, inbetween: InbetweenProvenance) -> Motion:
    """``motion`` with ``generator.inbetween``, keeping the keyframe stage's ``generator.keyframes``."""
    return motion.model_copy(update={"generator": Generator(keyframes=_keyframe_provenance(inp), inbetween=inbetween)})


def _keyframe_provenance(inp: StageInput) -> list[KeyframeProvenance]:
    """The keyframe stage's ``generator.keyframes`` (its document a ``Motion`` or a dict), empty without one."""
    kf = inp.previous.get("keyframe", {}).get("motion")
    previous = kf.generator if isinstance(kf, Motion) else (kf.get("generator") if isinstance(kf, dict) else None)
    if previous is None:
        return []
    return Generator.model_validate(previous).keyframes if isinstance(previous, dict) else previous.keyframes


@register_inbetween_engine("synth")
def _gated(inp: StageInput, enforce: bool = True) -> Motion:
    """The first plan's motion that passes the gate.

    When none passes: ``enforce`` raises the last plan's ``motion-infeasible`` problem; ungated (``favor eval
    motion`` measuring what the product would return) it is the last plan's motion, to be measured.
    """
    base = options_from_request(inp.options)
    t0 = time.perf_counter()
    for k, (name, plan) in enumerate(PLANS):
        motion = _synthesize(inp, plan(base))
        try:
            gate(inp.scene, motion)
        except FavorError as e:
            if e.type != "motion-infeasible":
                raise
            if k + 1 < len(PLANS):
                continue
            if enforce:
                e.extra["plans"] = [n for n, _ in PLANS]
                raise
        ms = round(1000.0 * (time.perf_counter() - t0), 1)
        return _with_provenance(inp, motion, InbetweenProvenance(engine="synth", fallback=k > 0, plan=name, ms=ms))
    raise RuntimeError("PLANS is empty")  # pragma: no cover - the loop returns or raises on its last plan


@register_inbetween_engine("inet")
def _inet(inp: StageInput, enforce: bool = True) -> Motion:
    """INET's motion when it passes the gate, else the synthesizer's (``fallback`` true, see the module docstring).

    Ungated (``favor eval motion`` reporting values) it is INET's motion as it is.  Missing weights are
    a ``model-unavailable`` problem, not a fallback: the service is misconfigured.
    """
    from favor.inet.runtime import get_runtime
    from favor.motion.inet_engine import InetHook

    t0 = time.perf_counter()
    options = options_from_request(inp.options)
    hook = InetHook(get_runtime())
    reason = None
    if options.fps != int(hook.runtime.meta.get("fps", 30)):
        reason = f"INET runs at {hook.runtime.meta.get('fps')} fps, the request asks for {options.fps}"
    else:
        grounding = inp.previous.get("grounding", {}).get("grounding")
        try:
            syn = synthesize_detailed(inp.scene, grounding, _keyframes(inp), options, job_id=inp.job_id, inbetween=hook)
            motion = syn.motion
            if enforce:
                gate(inp.scene, motion)
            ms = round(1000.0 * (time.perf_counter() - t0), 1)
            prov = InbetweenProvenance(engine="inet", fallback=False, plan="inet", chunks=hook.chunks, ms=ms)
            return _with_provenance(inp, motion, prov)
        except FavorError as e:
            if e.type != "motion-infeasible":
                raise
            reason = e.detail
    synth = _gated(inp, enforce)
    assert synth.generator is not None and synth.generator.inbetween is not None
    ms = round(1000.0 * (time.perf_counter() - t0), 1)
    plan = f"inet->{synth.generator.inbetween.plan}"
    prov = InbetweenProvenance(engine="synth", fallback=True, plan=plan, chunks=hook.chunks, ms=ms, reason=reason)
    return _with_provenance(inp, synth, prov)


def _learned_keyframes(inp: StageInput) -> str | None:
    """The learned keyframe engine whose keyframes (none of them a fallback) the stage got, else None."""
    learned = {k.engine for k in _keyframe_provenance(inp) if k.engine != "optimize"}
    return next(iter(sorted(learned))) if learned else None


def _with_optimizer_keyframes(inp: StageInput) -> StageInput:
    """``inp`` with the keyframe stage's output made again by the optimizer (the same request otherwise)."""
    from favor.keyframes.stage import keyframe_stage  # the keyframe stage in this process, only when needed

    options = inp.options.model_copy(update={"keyframe_engine": "optimize"})
    again = StageInput(inp.scene, inp.instruction, options, inp.job_id, {"grounding": inp.previous["grounding"]})
    return StageInput(
        inp.scene, inp.instruction, inp.options, inp.job_id, {**inp.previous, "keyframe": keyframe_stage(again)}
    )


def _keyframes_fell_back(motion: Motion, reason: str) -> Motion:
    """``motion`` (made from the optimizer's keyframes) saying so: every keyframe a fallback, the reason."""
    g = motion.generator
    assert g is not None and g.inbetween is not None
    keys = [k.model_copy(update={"fallback": True}) for k in g.keyframes]
    why = reason if g.inbetween.reason is None else f"{reason}; {g.inbetween.reason}"
    inbetween = g.inbetween.model_copy(update={"fallback": True, "reason": why})
    return motion.model_copy(update={"generator": Generator(keyframes=keys, inbetween=inbetween)})


def _engine_motion(inp: StageInput, enforce: bool = True) -> Motion:
    """The engine's motion; when every plan breaks a bound on a learned engine's keyframes, the motion on the
    optimizer's keyframes for the same request (the optimizers catch what the networks miss).

    Ungated, the synthesizer's motion is gated here without raising, so ``favor eval motion`` measures what the
    stage would return; an ungated ``inet`` motion is INET's own (its eval counts its fallbacks)."""
    name = engine_for(inp.options.inbetween_engine)
    engine = get_inbetween_engine(name)
    learned = _learned_keyframes(inp)
    retry = learned is not None and "grounding" in inp.previous
    try:
        motion = engine(inp, enforce)
    except FavorError as e:
        if e.type != "motion-infeasible" or not retry:
            raise
        broken = e
    else:
        if enforce or not retry or name != "synth":
            return motion
        try:
            gate(inp.scene, motion)
            return motion
        except FavorError as e:
            broken = e
    reason = f"the motion on {learned}'s keyframes breaks a bound ({broken.detail}); the optimizer's keyframes"
    return _keyframes_fell_back(engine(_with_optimizer_keyframes(inp), enforce), reason)


@register("inbetween")
def inbetween_stage(inp: StageInput) -> dict[str, Any]:
    return {"motion": _engine_motion(inp).dump()}


def rearrange(
    scene: Scene,
    instruction: str,
    options: Options | None = None,
    job_id: str | None = None,
    *,
    enforce_bounds: bool = True,
) -> Motion:
    """``favor rearrange``: grounding -> keyframes -> in-between motion, in-process (no Redis).

    Args:
        enforce_bounds: gate the motion as the ``inbetween`` stage does (``motion-infeasible`` when a
            bound is broken); ``favor eval motion`` turns it off to report the values instead.
    """
    inp = StageInput(scene, instruction, options or Options(), job_id)
    outputs = run_all(inp, until="keyframe")
    if "keyframe" not in outputs:
        raise FavorError(
            "stage-unavailable", "this build cannot run the whole pipeline (grounding, keyframe, inbetween)", 503
        )
    return _engine_motion(inp, enforce_bounds)
