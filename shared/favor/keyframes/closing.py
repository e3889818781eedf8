"""Contact closing after the grasp optimization: the last millimetres, by construction.

Adam on the full objective stops a few millimetres short of the surface or a little inside it
(the touch, contact and penetration terms fight the palm target and L_reg to a standstill).
Two cheap, nearly analytic steps finish the job:

- :func:`hand_offset` — the rigid hand translation along the object's SDF gradient that puts the
  nearest hand vertex ``gap`` from the surface (or lifts the deepest one out to ``gap`` outside).  The SDF is
  1-Lipschitz, so translating the whole hand by less than its clearance cannot push another
  vertex inside; the arm realizes the translation (:func:`favor.keyframes.optimize.follow_wrist`).
- :func:`close_fingers` — each finger curls (or opens) along the mean hand's curl direction until
  its nearest vertex touches: one batched forward pass over the curl amounts of
  :class:`~favor.keyframes.config.ClosingConfig` (``options.closing``), the
  fingers being independent in the skin (a finger's vertices follow only its three joints).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyModel, BodyParams
from favor.body.regions import FINGERS
from favor.keyframes.config import ClosingConfig
from favor.keyframes.losses import SdfFn


@dataclass(frozen=True)
class FingerSets:
    """Per finger of one hand: its vertices (dominant skin weight on one of its joints) and pose rows."""

    vertices: tuple[torch.Tensor, ...]
    """Five ``(N_f,)`` int64 vertex indices, in :data:`favor.body.regions.FINGERS` order."""
    rows: tuple[slice, ...]
    """The finger's three rows of the ``(15, 3)`` hand pose."""

    @classmethod
    def of(cls, model: BodyModel, side: str) -> FingerSets:
        weights = np.asarray(model.skin_weights)
        names = list(SMPLX_JOINT_NAMES)
        wrist = names.index(f"{side}_wrist")
        first = names.index(f"{side}_index1")  # the side's 15 finger joints follow in FINGERS order
        hand = model.regions.hand(side).vertices  # type: ignore[arg-type]
        joints = [wrist, *range(first, first + 15)]
        dominant = np.asarray(joints)[np.argmax(weights[hand][:, joints], axis=1)]
        sets = []
        for f in range(len(FINGERS)):
            own = range(first + 3 * f, first + 3 * f + 3)
            sets.append(torch.as_tensor(hand[np.isin(dominant, own)], dtype=torch.long))
        return cls(tuple(sets), tuple(slice(3 * f, 3 * f + 3) for f in range(len(FINGERS))))


SURFACE_SPACING_M = 0.004
"""Hand surface samples (:class:`HandSurface`): a face is subdivided so its samples are about this far apart."""
SURFACE_FACE_M = 0.008
"""Only faces with an edge longer than this (metres) get samples: a smaller face cannot hide much depth."""


@dataclass(frozen=True)
class HandSurface:
    """Points on the faces of one hand (barycentric in its vertices), where the vertices are too sparse.

    The mannequin's palm has faces up to 2 cm across: pressed onto a convex object (a vase, a bowl)
    a face's middle goes a millimetre or two into it with every vertex of the face outside, and
    over a whole palm that is 15 cm^3 of solid intersection that a vertex SDF does not see.
    """

    vertices: np.ndarray
    """``(N,)`` the hand's vertex ids (sorted), what :meth:`points` is given posed."""
    corners: torch.Tensor
    """``(P, 3)`` rows of ``vertices`` of each sample's face."""
    weights: torch.Tensor
    """``(P, 3)`` barycentric weights."""
    palm: torch.Tensor
    """``(N + P,)`` bool: the rows of :meth:`points` on the palm (vertices of no finger, samples of faces
    between them): what moves rigidly with the wrist, as the fingers do not (:func:`close_fingers`)."""

    @classmethod
    def of(cls, model: BodyModel, side: str) -> HandSurface:
        key = (model.cache_key, side)
        if key not in _SURFACES:
            _SURFACES[key] = cls._of(model, side)
        return _SURFACES[key]

    @classmethod
    def _of(cls, model: BodyModel, side: str) -> HandSurface:
        hand = np.unique(np.asarray(model.regions.hand(side).vertices))  # type: ignore[arg-type]
        faces = np.asarray(model.faces)
        faces = faces[np.isin(faces, hand).all(axis=1)]
        rest = np.asarray(model.template_vertices, dtype=np.float64)[faces]  # (F, 3, 3)
        longest = np.linalg.norm(rest - rest[:, [1, 2, 0]], axis=2).max(axis=1)
        corners, weights = [], []
        longest = np.where(longest > SURFACE_FACE_M, longest, 0.0)  # small faces: their vertices suffice
        for n in range(2, int(np.ceil(longest.max() / SURFACE_SPACING_M)) + 1):
            # the barycentric grid of order n, without the three corners (they are vertices already)
            grid = np.array([(i, j, n - i - j) for i in range(n + 1) for j in range(n + 1 - i)], dtype=np.float64) / n
            grid = grid[(grid < 1.0).all(axis=1)]
            chosen = np.flatnonzero((longest > 0) & (np.ceil(longest / SURFACE_SPACING_M).clip(min=2) == n))
            corners.append(np.repeat(faces[chosen], len(grid), axis=0))
            weights.append(np.tile(grid, (len(chosen), 1)))
        rows = np.searchsorted(hand, np.concatenate(corners))
        on_finger = np.isin(hand, np.concatenate([f.numpy() for f in FingerSets.of(model, side).vertices]))
        palm = np.concatenate([~on_finger, ~on_finger[rows].any(axis=1)])
        return cls(
            hand, torch.as_tensor(rows), torch.as_tensor(np.concatenate(weights), dtype=torch.float32),
            torch.as_tensor(palm),
        )  # fmt: skip

    def points(self, posed: torch.Tensor) -> torch.Tensor:
        """``(N + P, 3)`` the posed hand vertices ``(N, 3)`` (rows of :attr:`vertices`) and the samples."""
        samples = (posed[self.corners] * self.weights[..., None].to(posed)).sum(dim=1)
        return torch.cat([posed, samples])


_SURFACES: dict[tuple[str, str], HandSurface] = {}


def hand_offset(
    hand_sdf: torch.Tensor,
    gradient_at: SdfFn,
    hand_points: torch.Tensor,
    gap: float,
    retreat: np.ndarray | None = None,
    config: ClosingConfig = ClosingConfig(),
) -> np.ndarray:
    """``(3,)`` world translation (metres) of the hand that brings it ``gap`` from the object.

    Outside (nearest point farther than ``gap``): along minus the SDF gradient at the nearest
    point, by its clearance minus ``gap``.  Inside: :func:`lift`'s translation.  Zero when the
    hand already touches from outside (nearest point within ``gap``).
    """
    k = int(torch.argmin(hand_sdf))
    d = float(hand_sdf[k])
    if 0.0 <= d <= gap:
        return np.zeros(3)
    if d > gap:
        return -(d - gap) * unit_gradient(gradient_at, hand_points[k : k + 1])[0]
    return lift(hand_sdf, gradient_at, hand_points, gap, retreat, config)[0]


def lift(
    hand_sdf: torch.Tensor,
    gradient_at: SdfFn,
    hand_points: torch.Tensor,
    gap: float,
    retreat: np.ndarray | None = None,
    config: ClosingConfig = ClosingConfig(),
) -> tuple[np.ndarray, float]:
    """For a hand inside the object: the ``(3,)`` translation (metres) that lifts its deepest point
    farthest, and that point's SDF after it (capped at ``gap``).

    Out, not to ``gap`` inside (a palm left 1-2 mm inside a vase over its whole area is 15 cm^3 of
    solid intersection): along the SDF gradients at the ``config.lift_directions`` deepest points
    (their mean, and ``retreat`` ``(3,)`` when given: the hand backing off along its palm normal),
    by each of ``config.lift_distances_mm`` and by the deepest depth plus ``gap``, the translation whose
    deepest point ends shallowest (up to ``gap`` outside), the shortest among equals; zero (and the
    depth as it is) when none lifts it.  Evaluated, not extrapolated: inside the thin wall of a
    glass or a box the gradient flips at the wall's middle, and the deepest point's own gradient
    can point through the wall, where the hand cannot go (a palm sunk onto a box's 6 mm wall: the
    deepest points' gradients point sideways both ways; only backing off lifts it).
    """
    d = float(hand_sdf.min())
    deepest = torch.argsort(hand_sdf)[: config.lift_directions]
    normals = unit_gradient(gradient_at, hand_points[deepest])
    mean = normals.mean(axis=0)
    if np.linalg.norm(mean) > 0.1:
        normals = np.vstack([normals, mean / np.linalg.norm(mean)])
    if retreat is not None:
        normals = np.vstack([normals, np.asarray(retreat, dtype=np.float64) / np.linalg.norm(retreat)])
    _, keep = np.unique(np.round(normals, 2), axis=0, return_index=True)
    normals = normals[np.sort(keep)]
    lengths = np.unique(np.r_[np.array(config.lift_distances_mm) * 1e-3, gap - d])
    moves = (normals[:, None, :] * lengths[None, :, None]).reshape(-1, 3)
    # a point farther out than gap + the move cannot limit it (the SDF is 1-Lipschitz)
    near = hand_points.detach()[hand_sdf.detach() < gap + float(lengths.max())]
    moved = near[None] + torch.as_tensor(moves, dtype=near.dtype)[:, None, :]
    sdf = gradient_at(moved.reshape(-1, 3)).detach().double().numpy().reshape(len(moves), -1)
    worst = np.minimum(sdf.min(axis=1), gap)
    if not worst.max() > d:
        return np.zeros(3), d
    best = np.flatnonzero(worst >= worst.max() - 1e-5)
    k = best[np.argmin(np.linalg.norm(moves[best], axis=1))]
    return np.asarray(moves[k], dtype=np.float64), float(worst[k])


def unit_gradient(sdf: SdfFn, points: torch.Tensor) -> np.ndarray:
    """``(N, 3)`` unit SDF gradients at ``points`` ``(N, 3)``."""
    p = points.detach().clone().requires_grad_(True)
    with torch.enable_grad():
        (grad,) = torch.autograd.grad(sdf(p).sum(), p)
    g = grad.double().numpy()
    return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)


def close_fingers(
    model: BodyModel,
    params: BodyParams,
    fingers: FingerSets,
    curl: torch.Tensor,
    object_sdf: SdfFn,
    side: str,
    config: ClosingConfig = ClosingConfig(),
) -> tuple[BodyParams, int]:
    """Curl each finger of ``side`` along ``curl`` ``(15, 3)`` until it touches the object.

    Per finger the chosen amount is the smallest of ``config``'s curl amounts (``curl_range``,
    ``curl_steps``; units of ``curl``, 0 = as optimized) at or beyond which the finger's nearest vertex
    is within ``config.touch_mm`` and no vertex deeper than ``config.max_depth_mm``, among the amounts
    that keep the finger inside its anatomical range (:attr:`BodyModel.joint_limits`; no further out than
    the as-optimized pose); a finger that cannot touch keeps its pose, one that is inside at every amount
    takes the shallowest.
    Returns the new parameters and the number of poses evaluated.
    """
    field = f"{side}_hand_pose"
    base = getattr(params, field)[0].detach()
    curl_steps = np.linspace(*config.curl_range, config.curl_steps)
    steps = torch.as_tensor(curl_steps, dtype=base.dtype)
    batch = params.detach().index([0] * len(steps))
    setattr(batch, field, base[None] + steps[:, None, None] * curl[None].to(base))
    skinned = np.concatenate([ids.numpy() for ids in fingers.vertices])
    with torch.no_grad():
        verts = model.forward_vertices(batch, skinned).vertices  # the fingers' vertices only, in finger order
    starts = np.cumsum([0, *(len(ids) for ids in fingers.vertices)])
    # the anatomical range of each curl amount, per finger (absolute pose = offsets + mean hand)
    limits = model.joint_limits
    first = SMPLX_JOINT_NAMES.index(f"{side}_index1")
    lower = torch.as_tensor(limits.lower[first : first + 15], dtype=base.dtype)
    upper = torch.as_tensor(limits.upper[first : first + 15], dtype=base.dtype)
    mean = torch.as_tensor(np.asarray(model.hand_mean).reshape(30, 3)[: 15] if side == "left" else
                           np.asarray(model.hand_mean).reshape(30, 3)[15:], dtype=base.dtype)  # fmt: skip
    absolute = getattr(batch, field) + mean[None]
    excess = (torch.relu(lower - absolute) + torch.relu(absolute - upper)).amax(dim=2)  # (steps, 15)
    chosen = base.clone()
    zero = int(np.argmin(np.abs(curl_steps)))
    for f in range(len(fingers.vertices)):
        sdf = object_sdf(verts[:, starts[f] : starts[f + 1]].reshape(-1, 3)).reshape(len(steps), -1)
        near_mm, deep_mm = 1e3 * sdf.min(dim=1).values, 1e3 * torch.relu(-sdf).max(dim=1).values
        # an amount may not take the finger further out of its range than the as-optimized pose is
        finger_excess = excess[:, fingers.rows[f]].amax(dim=1)
        inside = finger_excess <= finger_excess[zero] + 1e-6
        ok = (near_mm <= config.touch_mm) & (deep_mm <= config.max_depth_mm) & inside
        if bool(ok.any()):
            # closest to the as-optimized pose among the touching amounts: a curl, or an opening
            k = _nearest(ok, zero)
        elif float(deep_mm[zero]) > config.max_depth_mm:
            # no amount touches within the depth, and as optimized the finger is deeper: the nearest
            # amount that is not (an opening), else the shallowest
            shallow = (deep_mm <= config.max_depth_mm) & inside
            if bool(shallow.any()):
                k = _nearest(shallow, zero)
            else:
                k = int(torch.argmin(torch.where(inside, deep_mm, torch.full_like(deep_mm, float("inf")))))
        else:
            continue
        chosen[fingers.rows[f]] = base[fingers.rows[f]] + float(steps[k]) * curl[fingers.rows[f]].to(base)
    out = replace(params.detach().clone(), **{field: chosen[None].clone()})
    return out, len(steps)


def _nearest(mask: torch.Tensor, zero: int) -> int:
    """The index of ``mask``'s true entries nearest to ``zero``."""
    return min(torch.nonzero(mask).flatten().tolist(), key=lambda i: abs(i - zero))


ARM_JOINTS = ("collar", "shoulder", "elbow")
"""The joints :func:`move_wrist` turns (the wrist joint itself only sets the hand's rotation)."""


def move_wrist(
    model: BodyModel, params: BodyParams, target: np.ndarray, side: str, steps: int = 10, tol: float = 2e-4
) -> tuple[BodyParams, int]:
    """The arm (collar, shoulder, elbow of ``side``) turned so the wrist joint is at ``target`` ``(3,)``.

    Damped least squares on the 9 arm angles, Jacobian by autograd, each step projected into the
    joints' anatomical limits (:attr:`BodyModel.joint_limits`), until within ``tol`` metres:
    a small, local move that leaves the rest of the body (feet, balance) exactly where it was,
    where a first-order optimizer would kick every joint by its step size first.  Returns the
    parameters (wrist world rotation not yet restored) and the number of evaluations.
    """
    names = list(SMPLX_JOINT_NAMES)
    wrist = names.index(f"{side}_wrist")
    rows = [names.index(f"{side}_{n}") - 1 for n in ARM_JOINTS]
    out = params.detach().clone()
    goal = torch.as_tensor(target, dtype=out.dtype)
    limits = model.joint_limits
    lower = torch.as_tensor(limits.lower[[r + 1 for r in rows]], dtype=out.dtype)
    upper = torch.as_tensor(limits.upper[[r + 1 for r in rows]], dtype=out.dtype)
    evaluations = 0
    for evaluations in range(1, steps + 1):  # noqa: B007 -- the count is returned
        angles = out.body_pose[0, rows].clone().requires_grad_(True)
        pose = out.body_pose.clone()
        pose[0, rows] = angles
        with torch.enable_grad():
            joint = model(replace(out, body_pose=pose)).joints[0, wrist]
            error = goal - joint.detach()
            if float(error.norm()) < tol:
                break
            J = torch.stack(
                [torch.autograd.grad(joint[c], angles, retain_graph=c < 2)[0].reshape(-1) for c in range(3)]
            )
        damping = 1e-4 * torch.eye(3, dtype=J.dtype)
        step = J.T @ torch.linalg.solve(J @ J.T + damping, error)
        moved = angles.detach() + step.reshape(len(rows), 3)
        # projected: the arm stays inside its anatomical range (the next step corrects the wrist)
        out.body_pose[0, rows] = torch.minimum(torch.maximum(moved, lower), upper)
    return out, evaluations
