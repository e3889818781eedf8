"""The built-in asset library: every asset builds, sits on z = 0, is centred, and containers are open."""

from __future__ import annotations

import numpy as np
import pytest

from favor.geometry.assets import (
    SPECS,
    asset_collision_boxes,
    asset_mesh,
    asset_names,
    asset_raw_extents,
    asset_spec,
    container_floor_z,
    find_asset,
)
from favor.geometry.primitives import shape_mesh
from favor.schemas.scene import AssetShape

pytestmark = pytest.mark.unit

REQUIRED = [
    "bottle", "wine_bottle", "mug", "cup", "glass", "bowl", "plate", "can", "jar", "box", "cereal_box", "milk_carton",
    "book", "laptop", "keyboard", "phone", "remote", "microwave", "toaster", "kettle", "pot", "pan", "cutting_board",
    "tray", "basket", "rack", "shelf", "vase", "lamp", "apple", "orange", "banana", "bread",
]  # fmt: skip
NAMES = sorted(SPECS)


def test_library_has_the_required_categories():
    assert set(REQUIRED) <= asset_names()
    assert len(asset_names()) >= 30


@pytest.mark.parametrize("name", NAMES)
def test_asset_is_a_sane_single_solid(name: str):
    spec = asset_spec(name)
    mesh = asset_mesh(name)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert mesh.body_count == 1  # no floating handles or knobs
    lo, hi = mesh.bounds
    assert abs(lo[2]) < 1e-3  # resting on z = 0
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-3)  # centred in x, y
    np.testing.assert_allclose(hi - lo, spec.size, rtol=1e-6)
    assert (np.asarray(spec.size) >= 0.01).all() and (np.asarray(spec.size) <= 1.0).all()
    # the builder itself made roughly the nominal size (the fit only trims a little)
    np.testing.assert_allclose(asset_raw_extents(name), spec.size, rtol=0.1)
    assert all(0.0 <= c <= 1.0 for c in spec.color)


@pytest.mark.parametrize("name", [n for n in NAMES if SPECS[n].is_container])
def test_containers_have_a_floor_and_an_open_cavity(name: str):
    spec = asset_spec(name)
    mesh = asset_mesh(name)
    floor = container_floor_z(name)
    assert floor is not None and 0.002 < floor < 0.5 * spec.size[2]
    x, y = spec.cavity_xy
    probe = np.array([[x, y, floor + 0.01], [x, y, 0.6 * floor]])
    inside = mesh.contains(probe)
    assert not inside[0], "a point above the floor, inside the walls, must be in the cavity"
    assert inside[1], "a point within the floor must be solid"


@pytest.mark.parametrize("name", [n for n in NAMES if SPECS[n].is_container])
def test_container_collision_boxes_leave_the_cavity_open(name: str):
    spec = asset_spec(name)
    floor = container_floor_z(name)
    x, y = spec.cavity_xy

    def covered(p: np.ndarray) -> bool:
        return any((np.abs(p - c) <= e / 2 + 1e-9).all() for c, e in asset_collision_boxes(name))

    assert len(asset_collision_boxes(name)) >= 5
    assert not covered(np.array([x, y, floor + 0.01]))
    assert covered(np.array([x, y, 0.6 * floor]))


def test_non_containers_report_no_floor():
    assert container_floor_z("bottle") is None
    assert asset_mesh("bottle").contains([[0.0, 0.0, 0.1]])[0]  # solid body


def test_scale_is_per_axis_and_keeps_the_bottom_centre():
    mesh = asset_mesh("mug", (2.0, 1.0, 0.5))
    np.testing.assert_allclose(mesh.extents, np.array(asset_spec("mug").size) * [2.0, 1.0, 0.5], rtol=1e-6)
    assert abs(mesh.bounds[0, 2]) < 1e-9
    via_shape = shape_mesh(AssetShape(type="asset", name="mug", scale=[2.0, 1.0, 0.5]))
    np.testing.assert_allclose(via_shape.bounds, mesh.bounds)


def test_cached_meshes_cannot_be_corrupted_by_callers():
    a = asset_mesh("bowl")
    a.apply_translation((1.0, 0.0, 0.0))
    assert abs(asset_mesh("bowl").bounds[0, 2]) < 1e-9 and abs(asset_mesh("bowl").bounds.mean(axis=0)[0]) < 1e-9


def test_unknown_asset_lists_valid_names():
    with pytest.raises(KeyError, match="bottle"):
        asset_spec("spaceship")


@pytest.mark.parametrize(
    ("phrase", "name"),
    [("Wine bottle", "wine_bottle"), ("wine_bottle", "wine_bottle"), ("the green glass bottle", "bottle"),
     ("frying pan", "pan"), ("coffee mug", "mug"), ("spaceship", None)],
)  # fmt: skip
def test_find_asset_by_phrase(phrase: str, name: str | None):
    assert find_asset(phrase) == name


def test_collision_boxes_cover_shelf_boards_and_leave_the_tiers_open():
    boxes = asset_collision_boxes("shelf")
    assert len(boxes) == 6
    spec = asset_spec("shelf")
    tops = sorted(c[2] + e[2] / 2 for c, e in boxes if e[2] < 0.05)  # the three boards
    np.testing.assert_allclose(tops, [0.018, spec.size[2] / 2 + 0.009, spec.size[2]], atol=1e-3)
    for c, e in boxes:  # every proxy lies within the asset's bounds
        assert (np.abs(c[:2]) + e[:2] / 2 <= np.asarray(spec.size[:2]) / 2 + 1e-9).all()
    ((c, e),) = asset_collision_boxes("bottle", 2.0)
    np.testing.assert_allclose(e, np.asarray(asset_spec("bottle").size) * 2)
    np.testing.assert_allclose(c, [0, 0, asset_spec("bottle").size[2]])
