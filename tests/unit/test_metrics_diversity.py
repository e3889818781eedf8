"""APD on samples whose pairwise offsets are known exactly."""

from __future__ import annotations

import numpy as np
import pytest

from favor.errors import FavorError
from favor.metrics import average_pairwise_distance, mean_per_vertex_distance, pairwise_distances

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def body() -> np.ndarray:
    return np.random.default_rng(0).normal(size=(500, 3))


def test_two_samples_two_centimetres_apart(body: np.ndarray) -> None:
    samples = np.stack([body, body + np.array([0.0, 0.02, 0.0])])
    assert average_pairwise_distance(samples) == pytest.approx(0.02)


def test_mean_over_pairs_not_over_the_diagonal(body: np.ndarray) -> None:
    # Offsets 0, 2, 6 cm along x: pair distances 2, 6, 4 cm, mean 4 cm (with the zero diagonal: 2.67).
    samples = np.stack([body + np.array([dx, 0.0, 0.0]) for dx in (0.0, 0.02, 0.06)])
    assert average_pairwise_distance(samples) == pytest.approx(0.04)
    d = pairwise_distances(samples)
    np.testing.assert_allclose(d, d.T)
    np.testing.assert_allclose(np.diag(d), 0.0)
    assert d[0, 2] == pytest.approx(0.06)


def test_per_vertex_distances_are_averaged_not_the_norm_of_the_stack() -> None:
    a = np.zeros((4, 3))
    b = np.zeros((4, 3))
    b[0] = [0.04, 0.0, 0.0]  # one vertex moved 4 cm, three still: MPVPE 1 cm
    assert mean_per_vertex_distance(a, b) == pytest.approx(0.01)
    assert average_pairwise_distance(np.stack([a, b])) == pytest.approx(0.01)


def test_fewer_than_two_samples_have_no_diversity(body: np.ndarray) -> None:
    assert average_pairwise_distance(body[None]) == 0.0
    assert average_pairwise_distance(np.zeros((0, 500, 3))) == 0.0


def test_shape_errors(body: np.ndarray) -> None:
    with pytest.raises(FavorError, match=r"\(T, N, 3\)"):
        average_pairwise_distance(body)
    with pytest.raises(FavorError, match="same shape"):
        mean_per_vertex_distance(body, body[:10])
