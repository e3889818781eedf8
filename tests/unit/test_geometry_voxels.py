"""Object voxelization: exact volumes for closed meshes, hollow containers, cached, moved by transforms."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from favor.geometry.assets import asset_mesh
from favor.geometry.primitives import box_mesh, sphere_mesh
from favor.geometry.transforms import T_from_pose
from favor.geometry.voxels import voxelize, voxelize_object
from favor.schemas.scene import SceneObject

pytestmark = pytest.mark.unit


def test_ten_centimetre_cube_at_two_millimetres():
    vox = voxelize(box_mesh([0.1, 0.1, 0.1]))
    assert vox.volume * 1e6 == pytest.approx(1000.0, rel=0.02)
    assert len(vox.centres) == 50**3  # the grid is aligned: exactly
    assert vox.watertight
    lo, hi = vox.centres.min(axis=0), vox.centres.max(axis=0)
    np.testing.assert_allclose(lo, [-0.049, -0.049, 0.001], atol=1e-9)
    np.testing.assert_allclose(hi, [0.049, 0.049, 0.099], atol=1e-9)


def test_sphere_volume():
    r = 0.05
    vox = voxelize(sphere_mesh(r))
    assert vox.volume == pytest.approx(4 / 3 * np.pi * r**3, rel=0.03)


def test_containers_keep_their_cavity():
    bowl = asset_mesh("bowl")
    vox = voxelize(bowl)
    assert vox.volume == pytest.approx(bowl.volume, rel=0.05)  # walls only, not the bowl's hull
    assert vox.volume < 0.5 * bowl.convex_hull.volume
    near_axis = np.linalg.norm(vox.centres[:, :2], axis=1) < 0.01
    assert vox.centres[near_axis, 2].max() < 0.008  # above the floor, the middle is empty


def test_open_meshes_get_a_shell():
    sheet = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [[0, 1, 2]])
    vox = voxelize(sheet)
    assert not vox.watertight
    assert 1000 < len(vox.centres) <= 2 * 1275  # one or two layers over the triangle's 12.5 cm² (1275 columns)
    assert np.abs(vox.centres[:, 2]).max() <= 0.001 + 1e-12


def test_cached_and_read_only():
    mesh = box_mesh([0.04, 0.04, 0.04])
    a = voxelize(mesh)
    assert voxelize(mesh.copy()) is a
    assert voxelize(mesh, pitch=0.004) is not a
    assert len(voxelize(mesh, pitch=0.004).centres) == 10**3
    with pytest.raises(ValueError):
        a.centres[0, 0] = 1.0
    with pytest.raises(ValueError, match="pitch"):
        voxelize(mesh, pitch=0.0)


def test_world_centres_transform_numpy_and_torch():
    cube = {"type": "box", "size": [0.02, 0.02, 0.02]}
    obj = SceneObject.model_validate({"id": "c", "category": "cube", "shape": cube, "position": [1.0, 2.0, 0.75]})
    vox = voxelize_object(obj)
    T = T_from_pose(obj.position, obj.rotation)
    world = vox.world_centres(T)
    np.testing.assert_allclose(world.mean(axis=0), [1.0, 2.0, 0.76], atol=1e-9)
    Tt = torch.tensor(T, requires_grad=True)
    wt = vox.world_centres(Tt)
    assert torch.allclose(wt, torch.tensor(world))
    wt[:, 2].sum().backward()
    assert Tt.grad[2, 3].item() == pytest.approx(len(vox.centres))
