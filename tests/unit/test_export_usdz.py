"""USDZ export: usd-core's own validators find nothing, and UsdSkel poses the skeleton as the body model does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from favor.body import BodyParams
from favor.export.usdz import export_usdz, validation_errors
from tests.unit.export_case import can_motion

pytestmark = pytest.mark.unit
pxr = pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra; make setup installs it)")


@pytest.fixture(scope="module")
def package(tmp_path_factory: pytest.TempPathFactory) -> Path:
    scene, motion = can_motion()
    path = tmp_path_factory.mktemp("usdz") / "motion.usdz"
    path.write_bytes(export_usdz(motion, scene, include_static=True))
    return path


def test_usd_validators_report_nothing(package: Path, tmp_path: Path) -> None:
    assert validation_errors(package) == []
    # the check can fail: the same stage without its up axis and units is reported
    from pxr import Usd, UsdUtils

    layer = tmp_path / "broken.usda"
    stage = Usd.Stage.Open(str(package))
    stage.Flatten().Export(str(layer))
    text = layer.read_text()
    layer.write_text(text.replace('upAxis = "Y"', "").replace("metersPerUnit = 1", ""))
    broken = tmp_path / "broken.usdz"
    assert UsdUtils.CreateNewUsdzPackage(str(layer), str(broken))
    names = " ".join(validation_errors(broken))
    assert "MissingUpAxisMetadata" in names and "MissingMetersPerUnitMetadata" in names


def test_skeleton_and_objects_follow_the_motion(package: Path) -> None:
    from pxr import Usd, UsdGeom, UsdSkel

    _, motion = can_motion()
    stage = Usd.Stage.Open(str(package))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert stage.GetEndTimeCode() == motion.num_frames and stage.GetTimeCodesPerSecond() == motion.fps
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Root/Body")), Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Root/Body/Skeleton")))
    grasp = next(e for e in motion.events if e.type == "grasp")
    # skeleton space is the motion's z-up world (the SkelRoot turns it to y-up)
    joints = np.array(query.ComputeJointSkelTransforms(grasp.frame))[:, 3, :3]
    params = BodyParams.from_frames(motion.frames, motion.body.betas, dtype=torch.float64).index(grasp.frame)
    from favor.export.rig import motion_body

    with torch.no_grad():
        expected = motion_body(motion)(params).joints[0].double().numpy()
    assert np.abs(joints - expected).max() < 1e-3
    can = UsdGeom.Xformable(stage.GetPrimAtPath("/Root/World/can"))
    world = np.array(can.ComputeLocalToWorldTransform(grasp.frame))
    y_up = np.array(motion.objects["can"].position[grasp.frame]) @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]]).T
    assert np.abs(world[3, :3] - y_up).max() < 1e-5
    assert stage.GetPrimAtPath("/Root/World/table/Mesh").IsValid()
