"""INET: features and windows, training, ONNX export and runtime, and the engine in the motion stage."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.body import get_body_model
from favor.dataset.convert import record_from_motion
from favor.errors import FavorError
from favor.inet import features as F
from favor.inet.export import export, load_checkpoint
from favor.inet.model import MNet, NetConfig
from favor.inet.runtime import InetRuntime, get_runtime
from favor.inet.train import CHECKPOINT_VERSION, TrainConfig, train_model
from favor.inet.windows import segments, sequence_windows
from favor.motion import MotionOptions, synthesize_motion
from favor.motion.examples import make_case
from favor.pipeline import StageInput
from favor.schemas.api import Options
from favor.schemas.motion import Generator, KeyframeProvenance, Motion

pytestmark = pytest.mark.unit
PELVIS = slice(F.BODY_JOINTS * 6, F.FRAME_DIM)


@pytest.fixture(scope="module")
def case():  # type: ignore[no-untyped-def]
    return make_case()


@pytest.fixture(scope="module")
def record(case):  # type: ignore[no-untyped-def]
    scene, grounding, doc = case
    motion = synthesize_motion(scene, grounding, doc, MotionOptions().fast())
    return record_from_motion(motion, scene, "put the can to the right", "inet-case")


def test_segments_follow_the_events(record):  # type: ignore[no-untyped-def]
    g = next(e["frame"] for e in record.events if e["type"] == "grasp")
    r = next(e["frame"] for e in record.events if e["type"] == "release")
    segs = segments(record)
    assert [(s.kind, s.start, s.goal, s.side) for s in segs] == [("0g", 0, g, "right"), ("gp", g, r, "right")]


def test_window_shapes_and_round_trip(record):  # type: ignore[no-untyped-def]
    model = get_body_model(record.body_model)
    w = sequence_windows(model, record)
    segs = {s.kind: s for s in segments(record)}
    for kind, (x, y) in w.items():
        n = segs[kind].goal - segs[kind].start
        assert x.shape == (n, F.INPUT_DIM) and y.shape == (n, F.OUTPUT_DIM)
        assert x.dtype == np.float32 and np.isfinite(x).all() and np.isfinite(y).all()
        side = x[:, F.input_slices()["side"]]
        assert (side == 1.0).all()  # the case grasps with the right hand
    # the last window's future is the goal held: its changes are all the same frame's
    y0 = w["0g"][1][-1].reshape(F.HORIZON, F.FRAME_DIM)
    np.testing.assert_allclose(y0, np.repeat(y0[:1], F.HORIZON, axis=0), atol=1e-6)


def test_decode_inverts_target(record):  # type: ignore[no-untyped-def]
    model = get_body_model(record.body_model)
    from favor.body import BodyParams
    from favor.motion.kinematics import PoseKinematics

    betas = torch.as_tensor(record.betas)
    params = BodyParams.from_full_pose(torch.as_tensor(record.poses), torch.as_tensor(record.trans), betas)
    kin = PoseKinematics(model, betas)
    posed = F.pose_frames(kin, F.VertexSets.of(model), kin.local_rotmats(params), params.transl)
    t = torch.tensor([20, 40])
    fut = t[:, None] + torch.arange(1, F.HORIZON + 1)[None]
    cur = posed.index(t)
    frame = F.Frame.at(cur, torch.tensor([0.2, -0.3]))
    y = F.target(cur, posed.local[fut], posed.pelvis[fut], frame)
    local, pelvis = F.decode(cur, y, frame)
    torch.testing.assert_close(local, posed.local[fut], atol=1e-5, rtol=0)
    torch.testing.assert_close(pelvis, posed.pelvis[fut], atol=1e-5, rtol=0)


def test_mirroring_swaps_the_hand_and_the_lateral_motion(record):  # type: ignore[no-untyped-def]
    model = get_body_model(record.body_model)
    plain = sequence_windows(model, record)
    mirrored = sequence_windows(model, record, mirror=True)
    s = F.input_slices()["side"]
    for kind in plain:
        assert (mirrored[kind][0][:, s] == -1.0).all()
        a = plain[kind][1].reshape(-1, F.HORIZON, F.FRAME_DIM)[..., PELVIS]
        b = mirrored[kind][1].reshape(-1, F.HORIZON, F.FRAME_DIM)[..., PELVIS]
        # canonical x is forward, y the body's left: a reflected motion moves the other way sideways
        np.testing.assert_allclose(b[..., 0], a[..., 0], atol=2e-3)
        np.testing.assert_allclose(b[..., 1], -a[..., 1], atol=2e-3)
        np.testing.assert_allclose(b[..., 2], a[..., 2], atol=2e-3)


def _toy(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, F.INPUT_DIM)).astype(np.float32)
    w = np.random.default_rng(99).standard_normal((4, F.OUTPUT_DIM)).astype(np.float32)
    return x, np.tanh(x[:, :4] @ w).astype(np.float32)  # a few features decide the output


@pytest.fixture(scope="module")
def trained(tmp_path_factory):  # type: ignore[no-untyped-def]
    folder = tmp_path_factory.mktemp("inet-ckpt")
    cfg = TrainConfig(minutes=0.08, threads=1, batch=64, val_every_s=1.0, seed=3)
    summary = train_model(
        "0g", _toy(512, 0), _toy(128, 1), folder / "0g.pt", cfg, NetConfig(hidden=64, blocks=1, dropout=0.0),
        progress=False, log=lambda _m: None,
    )  # fmt: skip
    return folder, summary


def test_a_tiny_training_run_lowers_the_loss_and_resumes(trained):  # type: ignore[no-untyped-def]
    folder, summary = trained
    _net, state = load_checkpoint(folder / "0g.pt")
    history = state["history"]
    assert len(history) >= 2 and history[-1]["l1"] < history[0]["l1"]
    assert history[-1]["l1"] < history[-1]["still_l1"]
    assert summary["step"] == state["step"] > 0
    again = train_model("0g", _toy(512, 0), _toy(128, 1), folder / "0g.pt", TrainConfig(minutes=0.08), progress=False,
                        log=lambda _m: None)  # fmt: skip
    assert again["step"] == summary["step"]  # the budget was spent: resuming trains no further


def test_export_parity_and_runtime(trained, tmp_path):  # type: ignore[no-untyped-def]
    folder, _ = trained
    meta = export(folder, tmp_path)
    assert meta["models"]["0g"]["parity_max_abs"] <= 1e-4
    assert meta["input_dim"] == F.INPUT_DIM and (tmp_path / "0g.onnx").is_file()
    net, _ = load_checkpoint(folder / "0g.pt")
    x = _toy(5, 7)[0]
    with torch.no_grad():
        ref = net(torch.as_tensor(x)).numpy()
    rt = InetRuntime(tmp_path)
    np.testing.assert_allclose(rt.predict("0g", x), ref, atol=1e-4)
    assert rt.session("0g") is rt.session("0g")
    with pytest.raises(FavorError) as e:
        rt.predict("gp", x)
    assert e.value.type == "model-unavailable"


def test_runtime_refuses_weights_of_another_feature_layout(trained, tmp_path):  # type: ignore[no-untyped-def]
    """Same sizes, other inputs (a part renamed): the weights would read the features wrongly, so they are refused."""
    import json

    folder, _ = trained
    export(folder, tmp_path)
    meta = json.loads((tmp_path / "inet.json").read_text())
    parts = dict(meta["input_parts"])
    parts["elsewhere"] = parts.pop("side")
    (tmp_path / "inet.json").write_text(json.dumps({**meta, "input_parts": parts}))
    with pytest.raises(FavorError) as e:
        InetRuntime(tmp_path)
    assert e.value.type == "model-unavailable" and "elsewhere" in e.value.detail


def test_runtime_without_weights_is_model_unavailable(tmp_path):  # type: ignore[no-untyped-def]
    with pytest.raises(FavorError) as e:
        get_runtime(tmp_path / "nothing")
    assert e.value.type == "model-unavailable" and e.value.status == 503
    with pytest.raises(FavorError):
        export(tmp_path, tmp_path / "out")


def _weights(tmp_path_factory, still: bool):  # type: ignore[no-untyped-def]
    ckpt = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(0)
    net = MNet(NetConfig(hidden=32, blocks=1, dropout=0.0))
    if still:  # predicts no change at all: the rollout stands still, then blends onto the keyframe
        with torch.no_grad():
            net.out.weight.zero_()
            net.out.bias.zero_()
    state = {
        "version": CHECKPOINT_VERSION, "kind": "0g", "model": net.state_dict(), "optimizer": {}, "step": 0,
        "elapsed_s": 0.0,
        "history": [], "net": net.config.dict(), "train": {}, "windows": {}, "parameters": net.num_parameters(),
    }  # fmt: skip
    torch.save(state, ckpt / "0g.pt")
    torch.save({**state, "kind": "gp"}, ckpt / "gp.pt")
    out = tmp_path_factory.mktemp("weights")
    export(ckpt, out)
    return out


@pytest.fixture(scope="module")
def wild_weights(tmp_path_factory):  # type: ignore[no-untyped-def]
    """An untrained network whose outputs are metres and radians: its rollouts diverge."""
    return _weights(tmp_path_factory, still=False)


@pytest.fixture(scope="module")
def still_weights(tmp_path_factory):  # type: ignore[no-untyped-def]
    return _weights(tmp_path_factory, still=True)


def _stage_input(case, engine: str) -> StageInput:  # type: ignore[no-untyped-def]
    scene, grounding, doc = case
    prov = [KeyframeProvenance(step=0, kind="grasp", engine="optimize", iterations=7)]
    doc = doc.model_copy(update={"generator": Generator(keyframes=prov)})
    inp = StageInput(scene, "put the can on the table", Options(inbetween_engine=engine))  # type: ignore[arg-type]
    inp.previous = {"grounding": {"grounding": grounding}, "keyframe": {"motion": doc.dump()}}
    return inp


def test_inet_engine_falls_back_and_says_so(case, wild_weights, monkeypatch):  # type: ignore[no-untyped-def]
    from favor.motion.stage import inbetween_stage

    monkeypatch.setenv("FAVOR_INET_WEIGHTS", str(wild_weights))
    motion = Motion.model_validate(inbetween_stage(_stage_input(case, "inet"))["motion"])
    prov = motion.generator.inbetween  # type: ignore[union-attr]
    assert prov.engine == "synth" and prov.fallback and prov.plan.startswith("inet->")
    assert prov.chunks and prov.chunks > 0 and prov.reason
    assert motion.generator.keyframes[0].engine == "optimize"  # type: ignore[union-attr]


def test_inet_engine_ungated_makes_its_own_motion(case, still_weights, monkeypatch):  # type: ignore[no-untyped-def]
    from favor.motion.stage import _engine_motion

    monkeypatch.setenv("FAVOR_INET_WEIGHTS", str(still_weights))
    motion = _engine_motion(_stage_input(case, "inet"), enforce=False)
    prov = motion.generator.inbetween  # type: ignore[union-attr]
    assert prov.engine == "inet" and not prov.fallback and prov.chunks > 0
    assert [e.type for e in motion.events] == ["grasp", "release"]
    assert motion.generator.keyframes[0].iterations == 7  # type: ignore[union-attr]
    # the rollouts end on the keyframes exactly
    kf = Motion.model_validate(_stage_input(case, "inet").previous["keyframe"]["motion"])
    g = motion.events[0].frame
    np.testing.assert_allclose(motion.frames.body_pose[g], kf.frames.body_pose[1], atol=1e-4)


def test_synth_engine_and_unknown_engine(case):  # type: ignore[no-untyped-def]
    from favor.motion.engines import get_inbetween_engine
    from favor.motion.stage import _engine_motion

    motion = _engine_motion(_stage_input(case, "synth"))
    assert motion.generator.inbetween.engine == "synth"  # type: ignore[union-attr]
    assert motion.generator.keyframes[0].engine == "optimize"  # type: ignore[union-attr]
    with pytest.raises(FavorError) as e:
        get_inbetween_engine("nope")
    assert e.value.type == "invalid-request"


def test_missing_weights_in_the_stage_is_model_unavailable(case, tmp_path, monkeypatch):  # type: ignore[no-untyped-def]
    from favor.motion.stage import _engine_motion

    monkeypatch.setenv("FAVOR_INET_WEIGHTS", str(tmp_path))
    with pytest.raises(FavorError) as e:
        _engine_motion(_stage_input(case, "inet"))
    assert e.value.type == "model-unavailable"


def test_pskl_sets_per_segment(record):  # type: ignore[no-untyped-def]
    from favor.eval.inbetween import UPPER, pskl_sets

    rng = np.random.default_rng(0)
    a = [rng.standard_normal((40, 22, 3)).cumsum(0) * 0.01 for _ in range(3)]
    same = pskl_sets({"0g": a, "gp": a}, {"0g": a, "gp": a}, 30.0)
    assert same["0g"]["gt_to_pred"] == pytest.approx(0.0, abs=1e-9) and same["gp"]["n_ref"] == 3
    smooth = [np.repeat(np.linspace(0, 1, 40)[:, None, None], 22, axis=1).repeat(3, axis=2) ** 2 for _ in range(2)]
    diff = pskl_sets({"0g": smooth}, {"0g": a}, 30.0, UPPER)
    assert diff["0g"]["gt_to_pred"] > 0.1 and diff["gp"]["gt_to_pred"] is None


def test_segments_of_a_sequence_file(record, tmp_path):  # type: ignore[no-untyped-def]
    from favor.dataset.sequence import write_sequence
    from favor.eval.inbetween import sequence_segments

    path = write_sequence(tmp_path / "s.npz", record)
    segs = sequence_segments([path])
    g = next(e["frame"] for e in record.events if e["type"] == "grasp")
    assert segs["0g"][0].shape == (g + 1, 22, 3) and len(segs["gp"]) == 1


def test_carried_object_gap_ramps_from_the_rest_reading_to_the_clearance():  # type: ignore[no-untyped-def]
    """The G:P rollout's wanted gap for the carried object: its reading on the support at the grasp, the carry
    clearance once it has travelled ``lift_m`` from both its start and its target, in between a ramp."""
    import math

    from favor.body import standing_at
    from favor.geometry.sdf import Primitive, PrimitiveSet
    from favor.geometry.transforms import make_T
    from favor.inet.rollout import Carried, _CarriedGap
    from favor.motion.kinematics import PoseKinematics, transform_of_joint

    model = get_body_model()
    kin = PoseKinematics(model)
    rest = standing_at(model, None, 0.0, -0.65, math.pi / 2)
    local, transl = kin.local_rotmats(rest), rest.transl.to(kin.dtype)
    with torch.no_grad():
        wrist = transform_of_joint(kin.pose_rotmats(local, transl), F.WRISTS["right"])[0].double().numpy()
    T_start = make_T(np.eye(3), wrist[:3, 3] + np.array([0.0, 0.0, -0.1]))  # the object's bottom centre
    T_target = make_T(np.eye(3), T_start[:3, 3] + np.array([0.0, 0.6, 0.0]))
    pts = np.stack(np.meshgrid(*[np.linspace(-0.04, 0.04, 3)] * 2, [0.0, 0.08], indexing="ij"), -1).reshape(-1, 3)
    support = PrimitiveSet(
        [Primitive("box", make_T(np.eye(3), T_start[:3, 3] + np.array([0.0, 0.3, -0.05])), (0.2, 1.0, 0.1), "t")]
    )
    options = MotionOptions()
    g = _CarriedGap(kin, Carried(pts, T_start, T_target), F.WRISTS["right"], local[0], transl[0], support, options)
    # the points ride with the wrist: at the grasp frame they are where the object stands
    with torch.no_grad():
        posed = kin.pose_rotmats(local, transl)
    world = g.attached(kin, local, transl).world(posed.rotations, posed.positions)
    np.testing.assert_allclose(world[0].numpy(), pts + T_start[:3, 3], atol=1e-5)
    rise = torch.as_tensor([[0.0, 0.0, h] for h in (0.0, 0.02, 0.04, 0.5)], dtype=kin.dtype)
    gaps = g.attached(kin, local.expand(4, -1, -1, -1), transl + rise).gap.numpy()
    rest_reading = float(g.end_gaps[0])
    assert abs(rest_reading) < 1e-4  # standing on the support
    rate = options.clearance_m / options.lift_m
    np.testing.assert_allclose(gaps[:3], rest_reading + rate * np.array([0.0, 0.02, 0.04]), atol=1e-5)
    assert gaps[3] == pytest.approx(options.clearance_m)


def test_the_hook_holds_a_carrys_wrist_path_only_where_the_hand_is_clear(case, still_weights):  # type: ignore[no-untyped-def]
    """After the rollouts, the whole-motion eq. 5 keeps a carry's wrist on the rollout's path where the hand is
    clear of the scene (no finger flicks, the object stays where the rollout cleared it); a reach's wrist and a
    hand grazing the support stay free, so that pass can still lift a fingertip."""
    from favor.motion import synthesize_detailed
    from favor.motion.inet_engine import InetHook

    scene, grounding, doc = case
    options = MotionOptions().fast()
    syn = synthesize_detailed(
        scene, grounding, doc, options, inbetween=InetHook(InetRuntime(still_weights)), measure=False
    )
    tl, track = syn.timeline, syn.track
    held = ~np.isnan(tl.arrays().wrist[:, 0, 0])
    reach, approach = tl.span("reach", 0), tl.span("approach", 0)
    lift, place = tl.span("lift", 0), tl.span("place", 0)
    assert not held[reach.first : approach.last + 1].any()
    carry = np.arange(lift.first, place.last + 1)
    assert held[carry].any()
    # the held targets are the rollout's own wrist path: eq. 5 kept the wrist on them
    from favor.motion.kinematics import PoseKinematics, transform_of_joint

    kin = PoseKinematics(get_body_model(), track.betas)
    rows = carry[held[carry]]
    with torch.no_grad():
        T = transform_of_joint(kin.pose_rotmats(track.local[rows], track.transl[rows]), F.WRISTS["right"])
    target = tl.arrays().wrist[rows, :3, 3]
    assert float(np.abs(T[:, :3, 3].double().numpy() - target).max()) < 0.01


def test_skipping_the_replaced_phases_work_leaves_the_motion_as_it_was(case, still_weights):  # type: ignore[no-untyped-def]
    """The synthesizer plans the phases INET makes itself straight and gives them no arm IK and no feet: the
    rollouts replace those frames, so the motion is the one the full plan gives (to float rounding)."""
    from dataclasses import replace as dc_replace

    from favor.motion import synthesize_detailed
    from favor.motion.inet_engine import InetHook

    scene, grounding, doc = case
    options = MotionOptions().fast()
    hook = InetHook(InetRuntime(still_weights))
    assert {"reach", "approach", "lift", "carry", "place"} <= hook.replaces
    lean = synthesize_detailed(scene, grounding, doc, options, inbetween=hook, measure=False).motion
    full_hook = dc_replace(InetHook(InetRuntime(still_weights)), replaces=frozenset())
    full = synthesize_detailed(scene, grounding, doc, options, inbetween=full_hook, measure=False).motion
    assert lean.num_frames == full.num_frames
    for name in ("global_orient", "body_pose", "transl", "right_hand_pose"):
        a, b = np.asarray(getattr(lean.frames, name)), np.asarray(getattr(full.frames, name))
        np.testing.assert_allclose(a, b, atol=1e-4, err_msg=name)
