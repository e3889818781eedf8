"""Basis point sets: a deterministic uniform ball and nearest-neighbour encodings."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.geometry.bps import bps_basis, bps_encode

pytestmark = pytest.mark.unit


def test_basis_is_deterministic_uniform_and_read_only():
    a, b = bps_basis(), bps_basis()
    assert a.shape == (1024, 3) and np.array_equal(a, b)
    assert not np.array_equal(a, bps_basis(seed=1))
    r = np.linalg.norm(a, axis=1)
    assert r.max() <= 0.15
    # uniform in volume: P(r < R/2) = 1/8
    assert abs((r < 0.075).mean() - 0.125) < 0.03
    np.testing.assert_allclose(a.mean(axis=0), 0.0, atol=0.01)
    with pytest.raises(ValueError):
        a[0, 0] = 1.0
    assert np.linalg.norm(bps_basis(64, radius=0.3), axis=1).max() > 0.2


def test_encoding_matches_brute_force_numpy():
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-0.1, 0.1, (500, 3))
    basis = bps_basis(128)
    enc = bps_encode(cloud, basis)
    d = np.linalg.norm(basis[:, None] - cloud[None], axis=-1)
    nn = d.argmin(axis=1)
    assert isinstance(enc.dists, np.ndarray) and enc.dists.shape == (128,)
    np.testing.assert_array_equal(enc.indices, nn)
    np.testing.assert_allclose(enc["dists"], d.min(axis=1), atol=1e-12)
    np.testing.assert_allclose(enc["deltas"], cloud[nn] - basis, atol=1e-12)


def test_single_point_cloud_gives_offsets_to_it():
    enc = bps_encode(np.array([[0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(enc.deltas, -bps_basis(), atol=1e-12)
    np.testing.assert_allclose(enc.dists, np.linalg.norm(bps_basis(), axis=1), atol=1e-9)


def test_batched_torch_is_differentiable_and_matches_per_cloud():
    g = torch.Generator().manual_seed(0)
    clouds = torch.rand(3, 2000, 3, generator=g) * 0.2 - 0.1
    clouds.requires_grad_(True)
    enc = bps_encode(clouds)
    assert enc.dists.shape == (3, 1024) and enc.deltas.shape == (3, 1024, 3)
    assert enc.dists.dtype == torch.float32
    single = bps_encode(clouds[1].detach())
    assert torch.allclose(enc.dists[1], single.dists, atol=1e-6)
    enc.dists.sum().backward()
    assert clouds.grad is not None and clouds.grad.abs().sum() > 0


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        bps_encode(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="empty"):
        bps_encode(np.zeros((0, 3)))
    with pytest.raises(KeyError):
        bps_encode(np.zeros((1, 3)))["normals"]
