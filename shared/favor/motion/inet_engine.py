"""The ``inet`` in-between engine: the synthesizer's plan with INET's rollouts for 0:G and G:P.

The synthesizer plans the whole rearrangement (holds, walks between standing spots, the return
to rest: these stay procedural, as the paper allows).  Per step, its reach + approach (start ->
grasp keyframe) and its lift + carry + place (grasp -> place keyframe, the object in hand) are
replaced by INET rollouts (:func:`favor.inet.rollout.rollout`: eq. 5 after every chunk, the corrected
frames fed back, a short blend onto the exact keyframe).  The rollouts choose their own length, so
the timeline is rebuilt: kept phases are copied frame for frame, generated ones get phases of the
same names (``reach``/``approach``; ``lift``/``carry``/``place``) so that the rest of the synthesizer -- feet,
eq. 5 over the whole motion, eq. 6 for the carried object, the document and its metrics -- runs
unchanged.  The finger opening and closing of the replaced phases is resampled onto the new
lengths, and the feet of the generated frames are pinned again (no skating).  A G:P rollout carries
its object (:class:`favor.inet.rollout.Carried`: eq. 5 keeps it clear of the scene after every chunk).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from favor.errors import FavorError
from favor.inet.features import VertexSets
from favor.inet.rollout import Carried, RolloutConfig, rollout
from favor.inet.runtime import InetRuntime
from favor.motion.feet import pin_feet
from favor.motion.interpolate import PoseTrack
from favor.motion.kinematics import transform_of_joint
from favor.motion.phases import Timeline
from favor.motion.steps import StepInfo, hand_side, object_points, wrist_joint

REPLACED = {"reach": ("reach", "approach"), "lift": ("lift", "carry", "place")}
"""First phase of a replaced run -> the synthesizer phases the rollout stands for."""
CARRIED_POINTS = 128
"""Surface samples of the carried object that eq. 5 keeps clear in a G:P rollout."""


@dataclass
class InetHook:
    """Passed to :func:`favor.motion.synthesize.synthesize_detailed` as ``inbetween``."""

    runtime: InetRuntime
    config: RolloutConfig = field(default_factory=RolloutConfig)
    replaces: frozenset[str] = frozenset(n for names in REPLACED.values() for n in names)
    """The synthesizer phases whose frames the rollouts make: the synthesizer leaves their arm IK and feet alone."""
    chunks: int = 0
    reached: list[bool] = field(default_factory=list)
    avoided_frames: int = 0

    def __call__(
        self,
        tl: Timeline,
        track: PoseTrack,
        steps: list[StepInfo],
        kin: Any,
        key_local: torch.Tensor,
        key_transl: torch.Tensor,
        regions: Any,
        options: Any,
        objects: dict[str, Any] | None = None,
    ) -> tuple[Timeline, PoseTrack]:
        sets = VertexSets.of(kin.model)
        new = Timeline()
        parts: dict[str, list[torch.Tensor]] = {"local": [], "transl": [], "left": [], "right": []}
        generated: list[tuple[int, np.ndarray, bool]] = []  # (step, new frame indices, carrying) to re-pin
        skip: set[tuple[str, int]] = set()

        def tail(n: int) -> tuple[torch.Tensor, torch.Tensor]:
            return torch.cat(parts["local"])[-n:], torch.cat(parts["transl"])[-n:]

        for p in tl.phases:
            if (p.name, p.step) in skip:
                continue
            rows = slice(p.first, p.last + 1)
            if p.name not in REPLACED:
                new.add(
                    p.name, p.step, tl.key_a[p.first], tl.key_b[p.first], np.asarray(tl.s[rows]),
                    wrist=np.stack(tl.wrist[rows]), fingers=np.stack(tl.fingers[rows]), side=tl.side[p.first],
                    carried=tl.carried[p.first], object_pose=np.stack(tl.object_pose[rows]),
                    pinned=tl.pinned_step[p.first] >= 0,
                )  # fmt: skip
                for k, v in (("local", track.local), ("transl", track.transl)):
                    parts[k].append(v[rows])
                parts["left"].append(track.left_hand[rows])
                parts["right"].append(track.right_hand[rows])
                continue
            names = REPLACED[p.name]
            skip.update((n, p.step) for n in names)
            info = steps[p.step]
            last = tl.span(names[-1], p.step).last
            goal = info.key_grasp if p.name == "reach" else info.key_place
            ctx_l, ctx_t = tail(5)
            load = None
            if p.name == "lift" and objects is not None:
                load = Carried(object_points(objects[info.object_id], CARRIED_POINTS), info.T_start, info.T_target)
            try:
                r = rollout(
                    self.runtime, "0g" if p.name == "reach" else "gp", kin, sets, ctx_l, ctx_t, key_local[goal],
                    key_transl[goal].to(kin.dtype), hand_side(info.side), track.betas, info.obstacles,
                    regions.collision_vertices, options, self.config,
                    max(self.config.min_frames, round(self.config.plan_factor * (last + 1 - p.first))), load,
                )  # fmt: skip
            except FavorError as e:
                self.chunks += int(e.extra.get("chunks", 0))
                raise
            self.chunks += r.chunks
            self.reached.append(r.reached)
            self.avoided_frames += r.avoided_frames
            phases = 2 if p.name == "reach" else 3
            if len(r.transl) < phases:  # arrived at once (a keyframe within the tolerance): hold it, a frame a phase
                hold = phases - len(r.transl)
                r.local = torch.cat([r.local, r.local[-1:].expand(hold, *r.local.shape[1:])])
                r.transl = torch.cat([r.transl, r.transl[-1:].expand(hold, -1)])
            n = len(r.transl)
            src = np.arange(p.first, last + 1)
            fingers = _resample(np.stack(tl.fingers[p.first : last + 1]), n)
            start = new.num_frames
            s = np.linspace(0.0, 1.0, n + 1)[1:]
            if p.name == "reach":
                n_approach = min(n - 1, max(1, round(self.config.approach_share * n)))
                named: tuple[tuple[str, int], ...] = (("reach", n - n_approach), ("approach", n_approach))
                key_a, key_b, carried = info.key_start, info.key_grasp, None
            else:
                n_lift = max(1, round(self.config.gp_shares[0] * n))
                n_place = max(1, round(self.config.gp_shares[1] * n))
                n_carry = n - n_lift - n_place
                if n_carry < 1:
                    n_lift, n_carry, n_place = 1, max(1, n - 2), 1
                named = (("lift", n_lift), ("carry", n_carry), ("place", n_place))
                key_a, key_b, carried = info.key_grasp, info.key_place, info.object_id
            at = 0
            for name, m in named:
                new.add(
                    name, p.step, key_a, key_b, s[at : at + m], fingers=fingers[at : at + m], side=info.side,
                    carried=carried,
                )  # fmt: skip
                at += m
            parts["local"].append(r.local)
            parts["transl"].append(r.transl)
            grasping = torch.as_tensor(fingers, dtype=kin.dtype)
            other = "left" if hand_side(info.side) == "right" else "right"
            other_hand = track.left_hand if other == "left" else track.right_hand
            parts[hand_side(info.side)].append(grasping)
            parts[other].append(torch.as_tensor(_resample(other_hand[src].numpy(), n), dtype=kin.dtype))
            generated.append((p.step, np.arange(start, start + n), p.name == "lift"))
        out = PoseTrack(
            torch.cat(parts["local"]), torch.cat(parts["transl"]), torch.cat(parts["left"]),
            torch.cat(parts["right"]), track.betas,
        )  # fmt: skip
        out.refresh_hands(kin.hand_mean)
        for step, frames, carrying in generated:
            ks = steps[step].key_start
            anchor = kin.pose_rotmats(key_local[ks : ks + 1], key_transl[ks : ks + 1].to(kin.dtype))
            pin_feet(kin, out, frames, anchor, key_local[ks : ks + 1])
            # a carry's own wrist path is the grasping wrist's target from here on where the rollout left the
            # hand clear, as a planned path is the synthesizer's: eq. 5 over the whole motion then bends the elbow
            # and shoulder rather than turning the hand (a free wrist turned ~0.25 rad from one frame to the next:
            # 3-7 m/s at the fingertips), and does not move the carried object back into what the rollout
            # cleared.  Where the hand grazes something (setting the object down) and in a reach, the wrist stays
            # free: there the pass must still be able to lift a fingertip off the support
            if not carrying:
                continue
            info = steps[step]
            idx = torch.as_tensor(frames)
            with torch.no_grad():
                posed = kin.pose_rotmats(out.local[idx], out.transl[idx])
                T = transform_of_joint(posed, wrist_joint(info.side)).double().numpy()
                hand = kin.skin(posed, regions.hand(hand_side(info.side)).vertices[::4])
                clear = (
                    (info.obstacles(hand).min(dim=1).values >= options.cull_m).numpy() if len(info.obstacles) else None
                )
            for row, (f, T_f) in enumerate(zip(frames, T, strict=True)):
                if clear is None or bool(clear[row]):
                    new.wrist[int(f)] = T_f
        return new, out


def _resample(a: np.ndarray, n: int) -> np.ndarray:
    """``(n, ...)`` linear resampling of ``(m, ...)`` over the same span (endpoints kept)."""
    m = len(a)
    if m == 1 or n == 1:
        return np.repeat(a[-1:], n, axis=0)
    u = np.linspace(0.0, m - 1, n)
    i = np.clip(np.floor(u).astype(np.int64), 0, m - 2)
    w = (u - i).reshape(-1, *([1] * (a.ndim - 1)))
    return a[i] * (1 - w) + a[i + 1] * w
