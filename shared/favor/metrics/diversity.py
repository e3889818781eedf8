"""Diversity of generated samples: the average pairwise distance (APD).

The paper's APD: for the samples generated from one input (the same instruction and scene), the
mean over all pairs of samples of their mean per-vertex position error (MPVPE) -- the mean
Euclidean distance between corresponding body-surface vertices -- in metres (higher is more
diverse).  It is reported for ground-truth and predicted sets alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from favor.metrics._arrays import FloatArray, as_points, metric_input_error


def mean_per_vertex_distance(a: Any, b: Any) -> float:
    """MPVPE between two bodies: the mean Euclidean distance of corresponding vertices, metres.

    Args:
        a: ``(V, 3)`` vertices, metres.
        b: ``(V, 3)`` vertices of the same topology, metres, same frame.
    """
    pa = as_points(a, "a")
    pb = as_points(b, "b")
    if pa.shape != pb.shape:
        raise metric_input_error(f"a and b must have the same shape, got {pa.shape} and {pb.shape}")
    if len(pa) == 0:
        return 0.0
    return float(np.linalg.norm(pa - pb, axis=-1).mean())


def pairwise_distances(samples: Any) -> FloatArray:
    """Matrix of MPVPEs between every two samples.

    Args:
        samples: ``(S, V, 3)`` vertices of ``S`` samples of the same body topology, metres.

    Returns:
        ``(S, S)`` symmetric float64 matrix, metres, zero on the diagonal.
    """
    x = as_points(samples, "samples", ndims=(3,))
    s = len(x)
    out = np.zeros((s, s))
    if x.shape[1] == 0:
        return out
    # One sample against all later ones at a time: O(S^2 V) work in S vectorised steps, and
    # O(S V) memory rather than the O(S^2 V) of a full broadcast.
    for i in range(s - 1):
        d = np.linalg.norm(x[i + 1 :] - x[i], axis=-1).mean(axis=-1)
        out[i, i + 1 :] = d
        out[i + 1 :, i] = d
    return out


def average_pairwise_distance(samples: Any) -> float:
    """Average pairwise distance (APD) of a set of samples, metres.

    ``mean over unordered pairs i < j of MPVPE(sample_i, sample_j)``, which equals the mean over
    ordered pairs with ``i != j``.

    Args:
        samples: ``(S, V, 3)`` body vertices of ``S`` samples for the same input, metres, same
            frame (no per-sample alignment is applied: global placement is part of diversity).

    Returns:
        APD in metres.  With fewer than two samples there is no pair and APD is defined as 0.0
        (no diversity can be observed), not NaN, so a single-sample run reports "no diversity".
    """
    x = as_points(samples, "samples", ndims=(3,))
    s = len(x)
    if s < 2:
        return 0.0
    d = pairwise_distances(x)
    return float(d[np.triu_indices(s, k=1)].mean())
