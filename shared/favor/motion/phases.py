"""The phase timeline of a rearrangement: which pose, wrist target and finger state each frame has.

Per grounding step: reach -> approach -> grasp (fingers close; ``grasp`` event) -> lift ->
carry -> place (``release`` event) -> release (fingers open) -> retreat -> return, with a
hold at the very start and end.  A :class:`Timeline` collects, per output frame:

- the pose interpolation: keys ``key_a``/``key_b`` (indices into the key poses) and the
  progress ``s`` between them (SO(3) slerp of every joint, see :mod:`favor.motion.interpolate`);
- the wrist target (a ``(4, 4)`` world pose, or NaN where the arm just follows the keys);
- the grasping hand's finger pose and which object, if any, that hand carries.

Frame 0 is the start state; a phase of ``n`` frames owns the ``n`` frames after the previous
phase's last frame, so phases join without a repeated frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NO_TARGET = np.full((4, 4), np.nan)


@dataclass(frozen=True)
class PhaseSpan:
    """One phase of the timeline: frames ``first .. last`` inclusive."""

    name: str
    step: int
    first: int
    last: int


@dataclass
class Timeline:
    """Per-frame plan, grown phase by phase (see the module docstring)."""

    key_a: list[int] = field(default_factory=list)
    key_b: list[int] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    wrist: list[np.ndarray] = field(default_factory=list)
    fingers: list[np.ndarray] = field(default_factory=list)
    side: list[str] = field(default_factory=list)
    carried: list[str | None] = field(default_factory=list)
    object_pose: list[np.ndarray] = field(default_factory=list)
    pinned_step: list[int] = field(default_factory=list)
    """Step whose start pose holds the feet (-1: feet move, e.g. while repositioning)."""
    pin_key: list[int] = field(default_factory=list)
    """Key whose pose holds the feet where ``pinned_step`` says they are held (-1: that step's start key;
    a step that carries its object to another spot stands on that spot's key after the walk)."""
    phases: list[PhaseSpan] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return len(self.s)

    def add(
        self,
        name: str,
        step: int,
        key_a: int,
        key_b: int,
        s: np.ndarray,
        *,
        wrist: np.ndarray | None = None,
        fingers: np.ndarray,
        side: str,
        carried: str | None = None,
        object_pose: np.ndarray | None = None,
        pinned: bool = True,
        pin_key: int = -1,
    ) -> PhaseSpan:
        """Append one phase of ``len(s)`` frames.

        Args:
            s: ``(n,)`` pose progress from ``key_a`` to ``key_b`` per frame.
            wrist: ``(n, 4, 4)`` wrist targets, or None (follow the keys).
            fingers: ``(n, 15, 3)`` finger pose of ``side``'s hand (offsets from the mean hand).
            carried: id of the object bound to the hand in these frames.
            object_pose: ``(n, 4, 4)`` planned pose of the carried object.
        """
        n = len(s)
        first = self.num_frames
        self.key_a += [key_a] * n
        self.key_b += [key_b] * n
        self.s += [float(x) for x in s]
        self.wrist += list(wrist) if wrist is not None else [NO_TARGET] * n
        self.fingers += list(fingers)
        self.side += [side] * n
        self.carried += [carried] * n
        self.object_pose += list(object_pose) if object_pose is not None else [NO_TARGET] * n
        self.pinned_step += [step if pinned else -1] * n
        self.pin_key += [pin_key] * n
        span = PhaseSpan(name, step, first, first + n - 1)
        self.phases.append(span)
        return span

    def span(self, name: str, step: int) -> PhaseSpan:
        """The phase called ``name`` of ``step``."""
        for p in self.phases:
            if p.name == name and p.step == step:
                return p
        raise KeyError(f"no phase {name!r} in step {step}")

    def arrays(self) -> TimelineArrays:
        return TimelineArrays(
            key_a=np.asarray(self.key_a, dtype=np.int64),
            key_b=np.asarray(self.key_b, dtype=np.int64),
            s=np.asarray(self.s, dtype=np.float64),
            wrist=np.stack(self.wrist),
            fingers=np.stack(self.fingers),
            pinned_step=np.asarray(self.pinned_step, dtype=np.int64),
            pin_key=np.asarray(self.pin_key, dtype=np.int64),
        )


@dataclass(frozen=True)
class TimelineArrays:
    """The numeric columns of a :class:`Timeline` (``T`` frames)."""

    key_a: np.ndarray
    """``(T,)`` int64."""
    key_b: np.ndarray
    """``(T,)`` int64."""
    s: np.ndarray
    """``(T,)`` float64 in [0, 1]."""
    wrist: np.ndarray
    """``(T, 4, 4)`` wrist targets, NaN where none."""
    fingers: np.ndarray
    """``(T, 15, 3)`` grasping hand's finger pose."""
    pinned_step: np.ndarray
    """``(T,)`` int64."""
    pin_key: np.ndarray
    """``(T,)`` int64 (-1: the pinned step's start key)."""
