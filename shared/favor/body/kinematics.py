"""Torch forward kinematics and linear blend skinning shared by the body backends.

Both backends pose a tree of joints with local rotations and bind-pose offsets, then
skin with ``v' = sum_k w_k (R_k (v - b_k) + t_k)`` (R_k, t_k: world rotation and
position of joint k; b_k: its bind position).  Writing each joint as the affine map
``A_k = [R_k | t_k - R_k b_k]`` makes skinning linear in ``A``:

    v'_v = F_v @ vec(A),   F_v[(k, c)] = w_vk * [v_v, 1]_c

``F`` depends only on the rest skin, so a backend whose rest skin is fixed per shape
(the mannequin) builds it once as a sparse CSR matrix and skins each sample with one
sparse product; :class:`SparseSkin` does that with a hand-written backward
(``F^T @ grad``, ``F^T`` also prebuilt), as torch's own sparse backward is an order of
magnitude slower on CPU (at batch 64 on one core this skins about ten times faster than
dense ``weights @ A``).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import torch


class Skeleton:
    """A joint tree in topological order (every parent index below its child), grouped by depth."""

    def __init__(self, parents: Sequence[int]) -> None:
        parents = [int(p) for p in parents]
        if parents[0] != -1 or any(not 0 <= p < j for j, p in enumerate(parents) if j):
            raise ValueError("parents must list the root first (-1) and each parent before its children")
        depth = [0] * len(parents)
        for j in range(1, len(parents)):
            depth[j] = depth[parents[j]] + 1
        levels = [[j for j in range(len(parents)) if depth[j] == d] for d in range(max(depth) + 1)]
        order = [j for level in levels for j in level]
        self.parents = tuple(parents)
        self.num_joints = len(parents)
        self.levels = [torch.tensor(level, dtype=torch.long) for level in levels]
        # every parent of a level sits in the level above: its place there, so a level reads only that one
        self._parent_in_level = [
            torch.tensor([levels[d].index(parents[j]) for j in levels[d + 1]], dtype=torch.long)
            for d in range(len(levels) - 1)
        ]
        self.inverse_order = torch.tensor(np.argsort(order), dtype=torch.long)

    def forward(self, local_rotmats: torch.Tensor, offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World joint frames from local rotations.

        Args:
            local_rotmats: ``(B, J, 3, 3)`` rotation of each joint in its parent's frame; the root's is
                its world rotation.
            offsets: ``(J, 3)`` or ``(B, J, 3)`` bind offset of each joint from its parent in the parent's
                frame; the root's is its world position (metres).

        Returns:
            ``(B, J, 3, 3)`` world rotations and ``(B, J, 3)`` world positions.
        """
        batch = local_rotmats.shape[0]
        offsets = offsets.expand(batch, -1, -1) if offsets.ndim == 2 else offsets
        root = self.levels[0]
        rot_parts = [local_rotmats[:, root]]
        pos_parts = [offsets[:, root]]
        for level, above in zip(self.levels[1:], self._parent_in_level, strict=True):
            parent_rot = rot_parts[-1][:, above]
            parent_pos = pos_parts[-1][:, above]
            rot_parts.append(parent_rot @ local_rotmats[:, level])
            pos_parts.append(parent_pos + (parent_rot @ offsets[:, level, :, None])[..., 0])
        rotations = torch.cat(rot_parts, dim=1)[:, self.inverse_order]
        positions = torch.cat(pos_parts, dim=1)[:, self.inverse_order]
        return rotations, positions


def skinning_affines(rotations: torch.Tensor, positions: torch.Tensor, bind: torch.Tensor) -> torch.Tensor:
    """``(B, J, 4, 3)`` transposed affine maps ``[R_k | t_k - R_k b_k]^T`` of each joint.

    Args:
        rotations: ``(B, J, 3, 3)`` world joint rotations.
        positions: ``(B, J, 3)`` world joint positions.
        bind: ``(J, 3)`` or ``(B, J, 3)`` bind-pose joint positions.
    """
    correction = positions - (rotations @ bind.expand_as(positions)[..., None])[..., 0]
    return torch.cat([rotations.transpose(-1, -2), correction[:, :, None, :]], dim=2)


class _SparseProduct(torch.autograd.Function):
    """``out[b] = F @ x[b]`` for a fixed sparse ``F``; one product per sample writes ``(B, V, 3)`` in place,
    which beats a single wide product followed by a ``(V, B, 3) -> (B, V, 3)`` transpose."""

    @staticmethod
    def forward(ctx, features: torch.Tensor, features_t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        ctx.features_t = features_t
        out = x.new_empty(x.shape[0], features.shape[0], x.shape[2])
        for b in range(x.shape[0]):
            out[b] = torch.sparse.mm(features, x[b])
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[None, None, torch.Tensor]:
        features_t = ctx.features_t
        grad_x = grad.new_empty(grad.shape[0], features_t.shape[0], grad.shape[2])
        for b in range(grad.shape[0]):
            grad_x[b] = torch.sparse.mm(features_t, grad[b].contiguous())
        return None, None, grad_x


class SparseSkin:
    """Linear blend skinning of one fixed rest skin with at most ``K`` influences per vertex.

    Args:
        rest_vertices: ``(V, 3)`` bind-pose skin, metres.
        joint_indices: ``(V, K)`` int influence joints.
        weights: ``(V, K)`` influence weights (rows sum to 1).
        num_joints: ``J``.
    """

    def __init__(self, rest_vertices: np.ndarray, joint_indices: np.ndarray, weights: np.ndarray, num_joints: int):
        num_vertices, influences = joint_indices.shape
        homogeneous = np.concatenate([rest_vertices, np.ones((num_vertices, 1))], axis=1)
        rows = np.repeat(np.arange(num_vertices), influences * 4)
        cols = (joint_indices.astype(np.int64)[:, :, None] * 4 + np.arange(4)).reshape(-1)
        values = (weights[:, :, None] * homogeneous[:, None, :]).reshape(-1)
        keep = values != 0.0  # zero-weight influences (and rigid parts) would only cost time
        self._coo = (rows[keep], cols[keep], values[keep].astype(np.float64))
        self._shape = (num_vertices, num_joints * 4)
        self.num_joints = num_joints
        self._cache: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = {}

    def _features(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        key = (dtype, device)
        if key not in self._cache:
            rows, cols, values = self._coo
            index = torch.as_tensor(np.stack([rows, cols]))
            coo = torch.sparse_coo_tensor(index, torch.as_tensor(values), self._shape, check_invariants=True).coalesce()
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
                features = coo.to(dtype=dtype, device=device).to_sparse_csr()
                features_t = coo.t().coalesce().to(dtype=dtype, device=device).to_sparse_csr()
            self._cache[key] = (features, features_t)
        return self._cache[key]

    def __call__(self, affines: torch.Tensor) -> torch.Tensor:
        """Skin with ``(B, J, 4, 3)`` affines from :func:`skinning_affines`; returns ``(B, V, 3)``."""
        features, features_t = self._features(affines.dtype, affines.device)
        stacked = affines.reshape(affines.shape[0], self.num_joints * 4, 3).contiguous()
        return _SparseProduct.apply(features, features_t, stacked)


def dense_skinning(weights: torch.Tensor, affines: torch.Tensor, rest_vertices: torch.Tensor) -> torch.Tensor:
    """Skin per-sample rest vertices with dense weights (SMPL-X, whose rest skin has pose blend shapes).

    Args:
        weights: ``(V, J)`` skinning weights.
        affines: ``(B, J, 4, 3)`` from :func:`skinning_affines`.
        rest_vertices: ``(B, V, 3)`` rest skin (shape and pose blend shapes applied), metres.

    Returns:
        ``(B, V, 3)`` posed vertices.
    """
    batch, joints = affines.shape[:2]
    blended = (weights @ affines.reshape(batch, joints, 12)).reshape(batch, -1, 4, 3)
    return (rest_vertices[..., None] * blended[:, :, :3]).sum(dim=2) + blended[:, :, 3]
