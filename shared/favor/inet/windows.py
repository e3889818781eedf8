"""Training windows from dataset sequences: one (input, output) pair per frame of each segment.

A sequence's events cut it into segments: ``0g`` from the start (or the previous release) to a
grasp frame, the goal being the grasp keyframe, and ``gp`` from the grasp to its release, the
object in hand, the goal being the place keyframe.  Every ``stride``-th frame ``t`` of a segment
gives a window: the input of :func:`favor.inet.features.encode` at ``t`` and the changes of the
next :data:`~favor.inet.features.HORIZON` frames (frames past the goal repeat the goal, so the
network learns to arrive and stay).  History before the sequence's first frame repeats frame 0.

Augmentation:

- *mirroring*: the whole sequence reflected across the world x-z plane with
  :func:`favor.body.poses.mirror_params` (left and right swap, so does the grasping hand);
- *yaw*: the canonical frame's heading is jittered per window (uniform within
  ``yaw_jitter`` radians), so the network does not depend on a perfectly estimated facing.

The split is the dataset index's (by sequence name), never by window.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from favor.body import BodyModel, BodyParams, get_body_model
from favor.body.poses import mirror_params
from favor.dataset.index import load_index
from favor.dataset.sequence import SequenceRecord, read_sequence
from favor.errors import FavorError
from favor.inet.features import FPS, HISTORY, HORIZON, Frame, VertexSets, encode, pose_frames, target
from favor.motion.kinematics import PoseKinematics

Kind = Literal["0g", "gp"]
KINDS: tuple[Kind, ...] = ("0g", "gp")


@dataclass(frozen=True)
class Segment:
    kind: Kind
    start: int
    goal: int
    side: str
    object: str = ""
    """The object grasped at ``goal`` (``0g``) or carried (``gp``); ``""`` when the sequence does not say."""


def segments(record: SequenceRecord) -> list[Segment]:
    """The ``0g`` and ``gp`` segments of a sequence (from its events; grasp/release frames when it has none)."""
    events = sorted(record.events, key=lambda e: int(e.get("frame", -1)))
    out: list[Segment] = []
    start = 0
    pending: dict[str, tuple[int, str]] = {}
    for e in events:
        frame, kind = int(e.get("frame", -1)), e.get("type")
        side = "left" if e.get("hand") == "left" else "right"
        if not 0 <= frame < record.num_frames:
            continue
        if kind == "grasp":
            if frame > start:
                out.append(Segment("0g", start, frame, side, str(e.get("object") or "")))
            pending[str(e.get("object"))] = (frame, side)
        elif kind == "release" and str(e.get("object")) in pending:
            g, side = pending.pop(str(e.get("object")))
            if frame > g:
                out.append(Segment("gp", g, frame, side, str(e.get("object") or "")))
            start = frame
    if not events and 0 < record.grasp_frame < record.release_frame:
        out = [
            Segment("0g", 0, record.grasp_frame, "right", record.object_id),
            Segment("gp", record.grasp_frame, record.release_frame, "right", record.object_id),
        ]
    return out


def sequence_windows(
    model: BodyModel,
    record: SequenceRecord,
    *,
    mirror: bool = False,
    stride: int = 1,
    yaw_jitter: float = 0.0,
    rng: np.random.Generator | None = None,
) -> dict[Kind, tuple[np.ndarray, np.ndarray]]:
    """``{kind: (X (N, INPUT_DIM), Y (N, OUTPUT_DIM))}`` float32 windows of one sequence."""
    if abs(record.fps - FPS) > 1e-3:
        raise FavorError(
            "invalid-sequence", f"{record.name}: INET trains at {FPS:g} fps, the sequence has {record.fps}"
        )
    rng = rng or np.random.default_rng(0)
    betas = torch.as_tensor(record.betas, dtype=torch.float32)
    params = BodyParams.from_full_pose(
        torch.as_tensor(record.poses, dtype=torch.float32), torch.as_tensor(record.trans, dtype=torch.float32), betas
    )
    segs = segments(record)
    if mirror:
        params = mirror_params(params, normal=(0.0, 1.0, 0.0), model=model)
        segs = [replace(s, side="left" if s.side == "right" else "right") for s in segs]
    kin = PoseKinematics(model, betas)
    sets = VertexSets.of(model)
    with torch.no_grad():
        posed = pose_frames(kin, sets, kin.local_rotmats(params), params.transl)
    out: dict[Kind, list[tuple[torch.Tensor, torch.Tensor]]] = {k: [] for k in KINDS}
    for seg in segs:
        ts = torch.arange(seg.start, seg.goal, stride)
        if len(ts) == 0:
            continue
        b = len(ts)
        hist = (ts[:, None] + torch.arange(-HISTORY + 1, 1)[None]).clamp(min=0)
        fut = (ts[:, None] + torch.arange(1, HORIZON + 1)[None]).clamp(max=seg.goal)
        cur = posed.index(ts)
        jitter = torch.as_tensor(rng.uniform(-yaw_jitter, yaw_jitter, b), dtype=torch.float32) if yaw_jitter else None
        frame = Frame.at(cur, jitter)
        side = torch.full((b,), 1.0 if seg.side == "right" else -1.0)
        with torch.no_grad():
            x = encode(
                posed.index(hist.flatten()), posed.index((ts - 1).clamp(min=0)),
                posed.index(torch.full((b,), seg.goal)), side, betas[None].expand(b, -1), frame,
            )  # fmt: skip
            y = target(cur, posed.local[fut], posed.pelvis[fut], frame)
        out[seg.kind].append((x, y))
    return {
        k: (torch.cat([p[0] for p in v]).numpy(), torch.cat([p[1] for p in v]).numpy()) for k, v in out.items() if v
    }


def build_windows(
    root: Path,
    split: str,
    *,
    mirror: bool = True,
    stride: int = 1,
    yaw_jitter: float = 0.3,
    seed: int = 0,
    limit: int | None = None,
    progress: bool = False,
) -> dict[Kind, tuple[np.ndarray, np.ndarray]]:
    """Every window of the index's ``split`` sequences under ``root`` (mirrored copies too when ``mirror``)."""
    index = load_index(root)
    entries = [e for e in index["sequences"] if e.get("split") == split]
    if limit is not None:
        entries = entries[:limit]
    if not entries:
        raise FavorError("invalid-dataset", f"{root}: no {split} sequences in the index")
    rng = np.random.default_rng(seed)
    parts: dict[Kind, list[tuple[np.ndarray, np.ndarray]]] = {k: [] for k in KINDS}
    models: dict[str, BodyModel] = {}
    it: Iterable[dict] = entries
    if progress:
        from tqdm import tqdm

        it = tqdm(entries, desc=f"windows {split}", unit="seq")
    for e in it:
        record = read_sequence(Path(root) / e["path"])
        if record.body_model not in models:
            models[record.body_model] = get_body_model(record.body_model)
        for m in (False, True) if mirror else (False,):
            for k, xy in sequence_windows(
                models[record.body_model], record, mirror=m, stride=stride, yaw_jitter=yaw_jitter, rng=rng
            ).items():
                parts[k].append(xy)
    return {k: (np.concatenate([p[0] for p in v]), np.concatenate([p[1] for p in v])) for k, v in parts.items() if v}
