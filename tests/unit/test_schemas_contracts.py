"""Motion and API contracts, and the generated JSON Schema files."""

from __future__ import annotations

from pathlib import Path

import pytest

from favor.errors import FavorError
from favor.schemas import Motion
from favor.schemas.export import schema_documents, stale_schemas
from favor.schemas.validate import motion_from_obj, request_from_obj

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]


def motion_doc(n: int = 3) -> dict:
    return {
        "schema": "favor.motion/v1",
        "job_id": "j1",
        "fps": 30,
        "num_frames": n,
        "body": {"model": "smplx", "gender": "neutral", "betas": [0] * 10, "flat_hand_mean": False},
        "frames": {
            "transl": [[0, 0, 1]] * n,
            "global_orient": [[1.57, 0, 0]] * n,
            "body_pose": [[0] * 63] * n,
            "left_hand_pose": [[0] * 45] * n,
            "right_hand_pose": [[0] * 45] * n,
            "jaw_pose": [[0] * 3] * n,
            "leye_pose": [[0] * 3] * n,
            "reye_pose": [[0] * 3] * n,
        },
        "objects": {"bottle_1": {"position": [[0, 0, 0.75]] * n, "rotation": [[1, 0, 0, 0]] * n}},
        "events": [{"frame": 1, "type": "grasp", "object": "bottle_1", "hand": "right"}],
        "grounding": {
            "program": 'b = locate("bottle")',
            "steps": [
                {
                    "object": "bottle_1",
                    "relation": "on",
                    "reference": "rack",
                    "region": None,
                    "start_pose": {"position": [0, 0, 0.75], "rotation": [1, 0, 0, 0]},
                    "target_pose": {"position": [0.3, 0, 0.9], "rotation": [1, 0, 0, 0]},
                }
            ],
        },
        "metrics": {"contact_ratio": 1.0},
    }


def test_motion_round_trip():
    motion = motion_from_obj(motion_doc())
    assert isinstance(motion, Motion)
    dumped = motion.dump()
    assert dumped["schema"] == "favor.motion/v1"
    assert motion_from_obj(dumped).dump() == dumped


@pytest.mark.parametrize(
    ("fn", "loc"),
    [
        (lambda d: d["frames"]["body_pose"].pop(), "frames.body_pose"),
        (lambda d: d["frames"].update(body_pose=[[0] * 62] * 3), "frames.body_pose.0"),
        (lambda d: d["objects"]["bottle_1"]["rotation"].pop(), "objects.bottle_1.rotation"),
        (lambda d: d["events"][0].update(frame=3), "events.0.frame"),
        (lambda d: d["events"][0].update(type="drop"), "events.0.type"),
        (lambda d: d["grounding"]["steps"][0].update(relation="under"), "grounding.steps.0.relation"),
    ],
)
def test_bad_motion_names_the_field(fn, loc):
    doc = motion_doc()
    fn(doc)
    with pytest.raises(FavorError) as info:
        motion_from_obj(doc)
    assert loc in [e.loc for e in info.value.errors]


def test_request_defaults_and_errors():
    from tests.unit.test_schemas_scene import GOOD

    req = request_from_obj({"scene": GOOD, "instruction": "put the wine bottle on the table"})
    assert req.options.fps == 30 and req.options.hand == "auto" and req.options.seed == 0
    with pytest.raises(FavorError) as info:
        request_from_obj({"scene": GOOD, "instruction": "", "options": {"fps": 0, "hand": "third"}})
    locs = {e.loc for e in info.value.errors}
    assert {"instruction", "options.fps", "options.hand"} <= locs
    assert info.value.type == "invalid-request"
    bad_scene = {**GOOD, "objects": [*GOOD["objects"][:1], {**GOOD["objects"][1], "rotation": [2, 0, 0, 0]}]}
    with pytest.raises(FavorError) as info:
        request_from_obj({"scene": bad_scene, "instruction": "x"})
    assert "scene.objects.1.rotation" in {e.loc for e in info.value.errors}


def test_mesh_path_refused_over_http():
    from tests.unit.test_schemas_scene import GOOD

    scene = {
        **GOOD,
        "objects": [
            *GOOD["objects"],
            {
                "id": "m",
                "category": "thing",
                "shape": {"type": "mesh", "uri": "thing.obj", "format": "obj"},
                "position": [0, 0, 0.75],
            },
        ],
    }
    with pytest.raises(FavorError) as info:
        request_from_obj({"scene": scene, "instruction": "x"})
    assert "scene.objects.2.shape.uri" in {e.loc for e in info.value.errors}


def test_json_schema_files_are_current():
    stale = stale_schemas(ROOT / "docs" / "schemas")
    assert not stale, f"run `make schemas`: stale {stale}"


def test_json_schemas_forbid_unknown_fields():
    scene = schema_documents()["favor.scene.v1.json"]
    assert scene["additionalProperties"] is False
    assert scene["$defs"]["SceneObject"]["additionalProperties"] is False
    assert set(scene["required"]) >= {"schema", "objects"}
