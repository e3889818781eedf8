"""The place keyframe's last step: the wrist onto its held pose within the joint limits, out of static objects.

The body's Adam (:func:`favor.keyframes.optimize.follow_wrist`) gets the wrist near its target
with the whole body, but a first-order method ends centimetres or degrees short of a far target.
The old finish, damped least squares on the arm's position alone and the wrist rotation set
exactly, reached every target, but by going through what it ignored: the forearm into a monitor
(``of-14``: 78 mm) and the wrist 90 degrees past its range when the target turns the object.

:func:`reach_wrist` solves the same last step as a box-constrained nonlinear least-squares
problem (Levenberg-Marquardt, active-set projection onto :attr:`BodyModel.joint_limits`) over
the trunk and the grasping arm (:data:`UPPER_JOINTS`), with residuals for the wrist position
(millimetres), the wrist rotation (degrees) and every body collision vertex closer than
``margin`` to a static object (millimetres, weighted up).  The legs and the root do not move,
so the feet stay exactly where the Adam left them.  The Jacobian is by finite differences in
one batched forward pass (the body model has ~21 columns to differentiate, a few thousand
residuals: forward differences cost one batch where autograd would cost a backward per row).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyModel, BodyParams
from favor.keyframes.config import PlaceIkConfig
from favor.keyframes.losses import SdfFn

UPPER_JOINTS = ("spine1", "spine2", "spine3", "{side}_collar", "{side}_shoulder", "{side}_elbow", "{side}_wrist")
"""The joints :func:`reach_wrist` turns (``{side}`` is the grasping side)."""


@dataclass(frozen=True)
class ReachResult:
    """The pose and how close it got (units in the names)."""

    params: BodyParams
    position_mm: float
    rotation_deg: float
    collision_mm: float
    """Deepest body vertex (the grasping hand excluded) inside a static object, 0 when clear."""
    evaluations: int
    """Forward passes (a batched Jacobian counts once)."""


def _rotvec(R: np.ndarray) -> np.ndarray:
    """``(..., 3)`` axis-angle of ``(..., 3, 3)`` rotations (angle in [0, pi])."""
    from scipy.spatial.transform import Rotation

    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(*shape, 3)


class _Problem:
    """Residuals of a batch of poses of the chosen joints (everything else fixed)."""

    def __init__(
        self,
        model: BodyModel,
        params: BodyParams,
        T_world_wrist: np.ndarray,
        obstacles: SdfFn,
        side: str,
        margin: float,
        balance_radius: float | None = None,
        config: PlaceIkConfig = PlaceIkConfig(),
    ) -> None:
        names = list(SMPLX_JOINT_NAMES)
        self.model = model
        self.base = params.detach().clone()
        self.rows = [names.index(j.format(side=side)) - 1 for j in UPPER_JOINTS]
        self.wrist = names.index(f"{side}_wrist")
        limits = model.joint_limits
        self.lower = np.asarray(limits.lower, dtype=np.float64)[[r + 1 for r in self.rows]].reshape(-1)
        self.upper = np.asarray(limits.upper, dtype=np.float64)[[r + 1 for r in self.rows]].reshape(-1)
        self.p_t = np.asarray(T_world_wrist[:3, 3], dtype=np.float64)
        self.R_t = np.asarray(T_world_wrist[:3, :3], dtype=np.float64)
        hand = model.regions.hand(side).vertices  # type: ignore[arg-type]
        # the hand is carried with the object to its target: its clearance is the grasp's, not this solve's
        self.collision = np.setdiff1d(model.regions.collision_vertices, hand)
        self.obstacles = obstacles
        self.margin = margin
        self.config = config
        self.balance_radius = balance_radius
        with torch.no_grad():
            soles = model(self.base).vertices[0, torch.as_tensor(model.regions.soles)]
        # the legs and the root do not move here: the feet centre is the starting pose's
        self.feet_centre = soles[:, :2].double().numpy().mean(axis=0)
        if balance_radius is not None:  # a start already leaning further may lean as far, no further
            com = self.base_com()
            self.balance_radius = max(balance_radius, float(np.linalg.norm(com - self.feet_centre)))
        self.x0 = self.base.body_pose[0, self.rows].double().numpy().reshape(-1)

    def base_com(self) -> np.ndarray:
        """``(2,)`` horizontal centre of mass (mean of the 22 body joints) of the starting pose, metres."""
        with torch.no_grad():
            return self.model(self.base).joints[0, :22, :2].double().numpy().mean(axis=0)

    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For ``(B, N)`` joint values: wrist errors ``(B, 3)`` mm, ``(B, 3)`` degrees, clearances ``(B, V)`` m
        and the centre of mass beyond the balance radius ``(B, 1)`` mm (zeros without a radius)."""
        batch = self.base.index([0] * len(X))
        pose = batch.body_pose.clone()
        pose[:, self.rows] = torch.as_tensor(X.reshape(len(X), -1, 3), dtype=pose.dtype)
        with torch.no_grad():
            out = self.model.forward_vertices(replace(batch, body_pose=pose), self.collision)
            clearance = self.obstacles(out.vertices).double().numpy()
        p = out.joints[:, self.wrist].double().numpy()
        R = out.joint_rotmats[:, self.wrist].double().numpy()
        rot = np.degrees(_rotvec(np.einsum("ji,bjk->bik", self.R_t, R)))
        lean = np.zeros((len(X), 1))
        if self.balance_radius is not None:
            com = out.joints[:, :22, :2].double().numpy().mean(axis=1)
            lean[:, 0] = 1e3 * np.maximum(np.linalg.norm(com - self.feet_centre, axis=1) - self.balance_radius, 0.0)
        return 1e3 * (p - self.p_t), rot, clearance, lean

    def residuals(self, X: np.ndarray) -> np.ndarray:
        """``(B, M)`` residuals of ``(B, N)`` joint values: wrist position, rotation, clearances, regularizer."""
        pos, rot, clearance, lean = self.evaluate(X)
        deficit_mm = 1e3 * np.maximum(self.margin - clearance, 0.0)
        c = self.config
        reg = c.regularizer * (X - self.x0)
        return np.concatenate(
            [
                c.position_weight * pos,
                c.rotation_weight * rot,
                c.collision_weight * deficit_mm,
                c.balance_weight * lean,
                reg,
            ],
            axis=1,
        )

    def result(self, x: np.ndarray, evaluations: int) -> ReachResult:
        pos, rot, clearance, _ = self.evaluate(x[None])
        out = self.base.clone()
        out.body_pose[0, self.rows] = torch.as_tensor(x.reshape(-1, 3), dtype=out.dtype)
        depth = float(np.maximum(-clearance, 0.0).max(initial=0.0))
        return ReachResult(out, float(np.linalg.norm(pos)), float(np.linalg.norm(rot)), 1e3 * depth, evaluations)


def reach_wrist(
    model: BodyModel,
    params: BodyParams,
    T_world_wrist: np.ndarray,
    obstacles: SdfFn,
    side: str,
    *,
    margin: float = 0.004,
    iterations: int = 10,
    tol_mm: float = 0.1,
    balance_radius: float | None = None,
    config: PlaceIkConfig = PlaceIkConfig(),
) -> ReachResult:
    """The trunk and the ``side`` arm turned so its wrist joint frame is ``T_world_wrist`` ``(4, 4)``.

    Levenberg-Marquardt on :data:`UPPER_JOINTS` inside their anatomical box: each step solves the
    damped normal equations on the joints not held at a bound, is projected into the box, and is
    kept only if it lowers the cost (else the damping goes up).  The body's collision vertices
    (the grasping hand's excepted) are kept ``margin`` out of ``obstacles``.  Stops once the wrist
    is within ``tol_mm`` and a tenth of a degree with nothing inside ``margin``, or when no step helps.
    With ``balance_radius`` (metres), the centre of mass (mean of the 22 body joints) is kept within it of
    the feet centre, horizontally (or within the starting pose's distance, when that is larger).
    """
    problem = _Problem(model, params, T_world_wrist, obstacles, side, margin, balance_radius, config)
    x = np.clip(problem.x0, problem.lower, problem.upper)
    n = x.size
    damping = 1e-3
    evaluations = 0
    r = problem.residuals(x[None])
    cost = float(np.square(r[0]).sum())
    for _ in range(iterations):
        pos = np.linalg.norm(r[0, :3]) / config.position_weight
        rot = np.linalg.norm(r[0, 3:6]) / config.rotation_weight
        clear = not np.any(r[0, 6:-n] > 0)  # no vertex inside the margin, no lean beyond the balance radius
        if pos < tol_mm and rot < 0.1 and clear:
            break
        R = problem.residuals(x[None] + config.fd_step_rad * np.eye(n))
        evaluations += 1
        J = (R - r[0]).T / config.fd_step_rad  # (M, N)
        g = J.T @ r[0]
        # a joint at a bound that the gradient pushes further out is held there
        free = ~(((x <= problem.lower + 1e-9) & (g > 0)) | ((x >= problem.upper - 1e-9) & (g < 0)))
        if not free.any():
            break
        Jf = J[:, free]
        H = Jf.T @ Jf
        improved = False
        for _ in range(6):
            step = np.linalg.solve(H + damping * (np.diag(np.diag(H)) + 1e-6 * np.eye(len(H))), -g[free])
            trial = x.copy()
            trial[free] += step
            trial = np.clip(trial, problem.lower, problem.upper)
            r_try = problem.residuals(trial[None])
            evaluations += 1
            c = float(np.square(r_try[0]).sum())
            if c < cost:
                stalled = c > (1.0 - config.stall) * cost
                x, r, cost = trial, r_try, c
                damping = max(damping / 3.0, 1e-7)
                improved = True
                break
            damping *= 4.0
        if not improved or stalled or not math.isfinite(cost):
            break
    return problem.result(x, evaluations)
