"""Keyframe engines: the registry, the engine option's plumbing (settings, request, CLI, batch, stage),
provenance in the motion, and the knet engine end to end on a tiny random ONNX decoder."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from favor.cli import main
from favor.errors import FavorError
from favor.keyframes import KeyframeOptions, grasp_keyframes, steps_to_motion
from favor.keyframes.config import KnetOptions
from favor.keyframes.engines import KeyframeEngine, engine_names, get_engine, register_engine
from favor.keyframes.engines.knet import KnetEngine, gate_failures
from favor.keyframes.standing import StandingSpot
from favor.knet.features import CONDITION_DIM, POSE_SLICES, KeyframeProblem, decode, pose_target
from favor.schemas.api import Options
from favor.schemas.motion import Grounding, Motion
from favor.schemas.scene import Scene
from favor.settings import get_settings

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]


def _case() -> tuple[Scene, Grounding]:
    """A cylinder on a table in front of the avatar, moved 20 cm along it."""
    h = 0.8
    scene = Scene.model_validate({
        "schema": "favor.scene/v1", "name": "engines",
        "objects": [
            {"id": "table", "category": "table", "static": True, "shape": {"type": "box", "size": [1.2, 0.8, h]},
             "position": [0.0, 0.0, 0.0]},
            {"id": "item", "category": "can", "shape": {"type": "cylinder", "radius": 0.035, "height": 0.12},
             "position": [0.1, -0.2, h]},
        ],
    })  # fmt: skip
    grounding = Grounding.model_validate({
        "program": "locate('item')",
        "steps": [{"object": "item", "relation": "on", "reference": "table",
                   "start_pose": {"position": [0.1, -0.2, h], "rotation": [1, 0, 0, 0]},
                   "target_pose": {"position": [-0.1, -0.22, h], "rotation": [1, 0, 0, 0]}}],
    })  # fmt: skip
    return scene, grounding


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):  # type: ignore[no-untyped-def]
    """A tiny random cVAE exported to ONNX and loaded by the runtime: poses scattered about the rest pose."""
    from favor.body import get_body_model, standing_at
    from favor.knet.export import export_decoder
    from favor.knet.model import Knet, KnetConfig
    from favor.knet.runtime import KnetRuntime

    torch.manual_seed(0)
    knet = Knet(KnetConfig(hidden=32, blocks=1))
    torch.nn.init.normal_(knet.to_pose.weight, std=0.2)
    model = get_body_model()
    spot = StandingSpot(0.0, -0.9, 1.57, True)
    problem = KeyframeProblem(_case()[0].object("item"), np.eye(4), spot)
    rest = pose_target(model, problem, standing_at(model, None, spot.x, spot.y, spot.yaw))
    rng = np.random.default_rng(0)
    knet.set_normalisation(rng.normal(0.0, 1.0, (64, CONDITION_DIM)), rest + rng.normal(0.0, 0.05, (64, rest.size)))
    folder = tmp_path_factory.mktemp("knet")
    export_decoder(knet.eval(), folder / "knet.onnx")
    return KnetRuntime.load(folder)


# -- registry --------------------------------------------------------------------------------------


def test_registry_lists_both_engines_and_rejects_unknown_names() -> None:
    assert engine_names() == ("knet", "optimize")
    assert get_engine("optimize") is get_engine("optimize")
    assert isinstance(get_engine("knet"), KnetEngine)
    with pytest.raises(FavorError) as e:
        get_engine("magic")
    assert (e.value.type, e.value.status) == ("invalid-request", 422)
    assert "knet, optimize" in e.value.detail
    with pytest.raises(ValueError, match="already registered"):

        @register_engine("optimize")
        class Other(KeyframeEngine):
            def solve_step(self, *args: Any, **kwargs: Any) -> Any:
                raise AssertionError

    with pytest.raises(ValueError):
        register_engine("not a name")
    with pytest.raises(FavorError) as e:
        grasp_keyframes(*_case(), KeyframeOptions(engine="magic"))
    assert e.value.type == "invalid-request"


# -- selection -------------------------------------------------------------------------------------


def test_settings_and_request_choose_the_engine(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from favor.schemas.validate import request_from_obj

    get_settings.cache_clear()
    try:
        assert get_settings().keyframe_engine == "knet"  # the default: the better engine of the benchmark
        monkeypatch.setenv("FAVOR_KEYFRAME_ENGINE", "optimize")
        get_settings.cache_clear()
        assert get_settings().keyframe_engine == "optimize"
        monkeypatch.setenv("FAVOR_KEYFRAME_ENGINE", "magic")
        get_settings.cache_clear()
        with pytest.raises(ValueError, match="knet"):
            get_settings()
    finally:
        get_settings.cache_clear()
    scene = json.loads((ROOT / "examples" / "kitchen_counter.json").read_text())
    req = request_from_obj({"scene": scene, "instruction": "x", "options": {"keyframe_engine": "knet"}})
    assert req.options.keyframe_engine == "knet"
    assert Options().keyframe_engine is None
    with pytest.raises(FavorError) as e:
        request_from_obj({"scene": scene, "instruction": "x", "options": {"keyframe_engine": "magic"}})
    assert (e.value.type, e.value.status) == ("invalid-request", 422)
    assert "knet" in json.dumps(e.value.problem()) and "optimize" in json.dumps(e.value.problem())


def test_stage_passes_the_engine_through(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import favor.keyframes.stage as stage
    from favor.pipeline import StageInput

    seen: list[str] = []

    class Doc:
        def dump(self) -> dict[str, Any]:
            return {}

    def fake(scene, grounding, options, **kw):  # type: ignore[no-untyped-def]
        seen.append(options.engine)
        return Doc()

    monkeypatch.setattr(stage, "keyframes_motion", fake)
    scene, grounding = _case()
    previous = {"grounding": {"grounding": grounding.model_dump(mode="json")}}
    stage.keyframe_stage(StageInput(scene, "x", Options(keyframe_engine="knet"), previous=previous))
    get_settings.cache_clear()
    try:
        stage.keyframe_stage(StageInput(scene, "x", Options(), previous=previous))
        monkeypatch.setenv("FAVOR_KEYFRAME_ENGINE", "optimize")
        get_settings.cache_clear()
        stage.keyframe_stage(StageInput(scene, "x", Options(), previous=previous))
        stage.keyframe_stage(StageInput(scene, "x", Options(keyframe_engine="knet"), previous=previous))
    finally:
        get_settings.cache_clear()
    assert seen == ["knet", "knet", "optimize", "knet"]


def test_cli_and_batch_lines_take_the_engine(tmp_path, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    import favor.motion.stage as motion_stage
    import favor.pipeline as pipeline

    seen: list[object] = []
    doc = {"num_frames": 3, "fps": 30, "events": [], "metrics": {}}

    def fake_stage(name):  # type: ignore[no-untyped-def]
        def run(inp):  # type: ignore[no-untyped-def]
            seen.append((name, inp.options.keyframe_engine))
            return {"motion": doc, "grounding": {}}

        return run

    monkeypatch.setattr(pipeline, "get_stage", fake_stage)
    kitchen = str(ROOT / "examples" / "kitchen_counter.json")
    out = tmp_path / "m.json"
    assert main(["keyframes", kitchen, "put the mug on the plate", "--keyframe-engine", "knet", "-o", str(out)]) == 0
    assert (
        main(["rearrange", kitchen, "put the mug on the plate", "--keyframe-engine", "optimize", "-o", str(out)]) == 0
    )
    assert main(["keyframes", kitchen, "put the mug on the plate", "-o", str(out)]) == 0
    assert ("keyframe", "knet") in seen and ("inbetween", "optimize") in seen and seen[-1] == ("keyframe", None)
    with pytest.raises(SystemExit):
        main(["keyframes", kitchen, "x", "--keyframe-engine", "magic"])
    capsys.readouterr()

    def fake_rearrange(scene, instruction, options, job_id=None):  # type: ignore[no-untyped-def]
        seen.append(("batch", options.keyframe_engine))
        raise FavorError("unreachable", "not solved in this test")

    monkeypatch.setattr(motion_stage, "rearrange", fake_rearrange)
    (tmp_path / "k.json").write_text((ROOT / "examples" / "kitchen_counter.json").read_text())
    jobs = tmp_path / "jobs.jsonl"
    lines = [
        {"id": "a", "scene": "k.json", "instruction": "x", "options": {"keyframe_engine": "knet"}},
        {"id": "b", "scene": "k.json", "instruction": "x", "options": {"keyframe_engine": "magic"}},
    ]
    jobs.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    assert main(["rearrange", "--batch", str(jobs), "-o", str(tmp_path / "out")]) == 2
    rows = [json.loads(x) for x in (tmp_path / "out" / "results.jsonl").read_text().splitlines()]
    assert seen[-1] == ("batch", "knet")
    assert rows[1]["problem"]["type"].endswith("/invalid-request") and "knet" in rows[1]["problem"]["detail"]


# -- the knet engine ---------------------------------------------------------------------------------


class Inside:
    """The tiny decoder's poses with the body 60 cm forward: standing inside the table."""

    def __init__(self, runtime: Any) -> None:
        self.runtime = runtime

    def latents(self, seed: int, k: int) -> np.ndarray:
        return self.runtime.latents(seed, k)

    def sample(self, c: np.ndarray, z: np.ndarray) -> np.ndarray:
        poses = self.runtime.sample(c, z).copy()
        poses[:, POSE_SLICES["root_offset"]] += np.array([0.6, 0.0, 0.0], np.float32)
        return poses


def test_knet_falls_back_to_the_optimizer_and_says_so(tiny) -> None:  # type: ignore[no-untyped-def]
    scene, grounding = _case()
    options = replace(KeyframeOptions(engine="knet", hand="right").fast(), spot_attempts=1)
    [step] = grasp_keyframes(scene, grounding, options, engine=KnetEngine(Inside(tiny)))
    # every sample stands in the table: the refined keyframes fail the gates, the optimizer solves
    assert step.fallback and step.engine == "optimize" and step.requested == "knet"
    assert step.gate_failures and step.extra["knet_attempts"] == 2.0  # the two best samples were refined
    assert step.metrics.contact and step.metrics.hand_object_distance_mm <= 5.0
    assert {"knet_decode_s", "knet_score_s", "knet_refine_s", "knet_place_s", "knet_gate_s", "fallback_s"} <= set(
        step.extra
    )
    assert step.grasp_solution.seconds >= step.extra["knet_decode_s"] / 2
    from favor.body import get_body_model

    motion = steps_to_motion(scene, grounding, [step], get_body_model())
    doc = json.loads(json.dumps(motion.dump()))
    Motion.model_validate(doc)
    keyframes = doc["generator"]["keyframes"]
    assert [(k["step"], k["kind"], k["engine"], k["fallback"]) for k in keyframes] == [
        (0, "grasp", "optimize", True),
        (0, "place", "optimize", True),
    ]
    assert all(k["ms"] > 0 and k["iterations"] > 0 for k in keyframes)


def test_knet_seed_selects_the_latents(tiny) -> None:  # type: ignore[no-untyped-def]
    scene, grounding = _case()
    options = replace(KeyframeOptions(engine="knet", hand="left"), knet=KnetOptions(samples=4, fallback=False))
    engine = KnetEngine(tiny)
    a, b, again = (grasp_keyframes(scene, grounding, replace(options, seed=s), engine=engine)[0] for s in (0, 1, 0))
    assert a.engine == "knet" and not a.fallback and a.hand == "left"
    assert a.provenance(0)[0].engine == "knet" and not a.provenance(0)[0].fallback
    for name in ("body_pose", "left_hand_pose", "global_orient"):
        assert torch.equal(getattr(a.grasp, name), getattr(again.grasp, name))
    assert float((a.grasp.body_pose - b.grasp.body_pose).abs().max()) > 1e-3
    # the place carries the grasp's hand: the object moves rigidly with it
    assert torch.equal(a.place.left_hand_pose, a.grasp.left_hand_pose)
    if not gate_failures(a.metrics, a.place_solution, options):
        assert a.place_solution.terms["place_position_mm"] < 2.0


def test_knet_decode_batch_is_one_call_per_step(tiny) -> None:  # type: ignore[no-untyped-def]
    calls: list[int] = []

    class Counting:
        def latents(self, seed: int, k: int) -> np.ndarray:
            return tiny.latents(seed, k)

        def sample(self, c: np.ndarray, z: np.ndarray) -> np.ndarray:
            calls.append(len(c))
            return tiny.sample(c, z)

    scene, grounding = _case()
    options = replace(KeyframeOptions(engine="knet", hand="right"), knet=KnetOptions(samples=3, fallback=False))
    grasp_keyframes(scene, grounding, options, engine=KnetEngine(Counting()))
    assert calls == [6]  # grasp and place, three samples each


def test_knet_without_weights_is_model_unavailable(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from favor.knet.runtime import clear_cache

    monkeypatch.setenv("FAVOR_KNET_WEIGHTS", str(tmp_path))
    get_settings.cache_clear()
    clear_cache()
    try:
        with pytest.raises(FavorError) as e:
            grasp_keyframes(*_case(), KeyframeOptions(engine="knet"), engine=KnetEngine())
    finally:
        get_settings.cache_clear()
        clear_cache()
    assert (e.value.type, e.value.status) == ("model-unavailable", 503)


def test_decoded_samples_are_world_frame_bodies(tiny) -> None:  # type: ignore[no-untyped-def]
    """The engine's input contract: decode() of the runtime's samples gives finite batch-K bodies at the spot."""
    from favor.body import get_body_model

    scene, _ = _case()
    spot = StandingSpot(0.1, -0.9, 1.57, True)
    problem = KeyframeProblem(scene.object("item"), np.eye(4), spot, "right")
    poses = tiny.sample(np.zeros((5, CONDITION_DIM), np.float32), tiny.latents(3, 5))
    params = decode(get_body_model(), problem, poses)
    assert params.body_pose.shape == (5, 21, 3) and torch.isfinite(params.transl).all()
    assert float((params.transl[:, :2] - torch.tensor([0.1, -0.9])).norm(dim=1).max()) < 0.5


def test_scores_prefer_clear_bodies_whose_carried_wrist_a_place_can_hold() -> None:
    from favor.body import BodyParams, get_body_model, standing_at
    from favor.geometry.sdf import PrimitiveSet, object_primitives
    from favor.keyframes.engines.knet import score_grasps, score_places
    from favor.keyframes.optimize import HandFrame

    model = get_body_model()
    scene, _ = _case()
    rest = standing_at(model, None, 0.1, -0.75, 1.57)
    inside = rest.clone()
    inside.transl[0, 1] += 0.4  # 40 cm forward: into the table
    batch = BodyParams.cat([rest, inside])
    obstacles = PrimitiveSet.from_scene(scene, exclude=["item"])
    sdf = PrimitiveSet(object_primitives(scene.object("item")))
    with torch.no_grad():
        out = model(batch)
        soles_ref = out.vertices[0, torch.as_tensor(model.regions.soles)]
    j = HandFrame.of(model, "right").wrist
    carry = (np.eye(4), out.joints[:1, j], out.joint_rotmats[:1, j])  # the place holds the first one's wrist
    options = KeyframeOptions()
    scores = score_grasps(model, batch, "right", sdf, obstacles, soles_ref, options, carry)
    assert float(scores.parts["collision"][0]) == 0.0 < float(scores.parts["collision"][1])
    assert float(scores.parts["carry"][0]) < 1e-6 < float(scores.parts["carry"][1])
    assert float(scores.parts["feet"][0]) < 1e-9 and float(scores.total[0]) < float(scores.total[1])
    wrist = np.eye(4)
    wrist[:3, :3] = out.joint_rotmats[0, j].double().numpy()
    wrist[:3, 3] = out.joints[0, j].double().numpy()
    places = score_places(model, batch, "right", wrist, obstacles, soles_ref, options)
    assert float(places.parts["wrist"][0]) < 1e-6 and int(torch.argmin(places.total)) == 0
