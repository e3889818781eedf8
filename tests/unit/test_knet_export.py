"""KNET's ONNX export and its runtime: parity with torch, loading, latents and the missing-weights error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from favor.errors import FavorError
from favor.knet.export import export, export_decoder, parity
from favor.knet.features import CONDITION_DIM, POSE_DIM
from favor.knet.model import Knet, KnetConfig, save_checkpoint
from favor.knet.runtime import KnetRuntime, clear_cache, latents

SMALL = KnetConfig(hidden=64, blocks=1)


def _knet(seed: int = 0, cfg: KnetConfig = SMALL) -> Knet:
    """A small cVAE with random (non-zero) output layer and non-trivial normalisation."""
    torch.manual_seed(seed)
    k = Knet(cfg)
    torch.nn.init.normal_(k.to_pose.weight, std=0.1)
    torch.nn.init.normal_(k.to_pose.bias, std=0.1)
    rng = np.random.default_rng(seed)
    k.set_normalisation(rng.normal(1.0, 2.0, (50, CONDITION_DIM)), rng.normal(0.5, 0.3, (50, POSE_DIM)))
    return k.eval()


@pytest.fixture(autouse=True)
def _fresh_cache():
    clear_cache()
    yield
    clear_cache()


def test_onnx_matches_torch_on_random_inputs(tmp_path: Path) -> None:
    k = _knet()
    path = export_decoder(k, tmp_path / "knet.onnx")
    assert parity(k, path, n=32, seed=3) <= 1e-4
    # and through the runtime, with batch sizes the export never saw (dynamic N)
    rt = KnetRuntime.load(tmp_path)
    g = torch.Generator().manual_seed(7)
    for n in (1, 8, 33):
        c = (k.cond_mean + k.cond_std * torch.randn(n, CONDITION_DIM, generator=g)).numpy()
        z = torch.randn(n, 16, generator=g).numpy()
        with torch.no_grad():
            ref = k.decode(torch.as_tensor(c), torch.as_tensor(z)).numpy()
        out = rt.sample(c, z)
        assert out.shape == (n, POSE_DIM) and out.dtype == np.float32
        assert np.abs(out - ref).max() <= 1e-4
    # the normalisation is folded in: a different pose_mean moves the graph's output
    assert np.abs(rt.sample(c, z) - k.pose_mean.numpy()).max() > 1e-2


def test_export_of_a_checkpoint_writes_card_and_json(tmp_path: Path) -> None:
    k = _knet(1)
    save_checkpoint(tmp_path / "ckpt", {
        "config": k.cfg.as_dict(), "model": k.state_dict(), "best": k.state_dict(),
        "summary": {"seed": 5, "data": {"rows": 12, "train": 10, "val": 1, "test": 1, "hash": "abc"}},
        "best_metrics": {"val_vertex_mm": 12.5},
    })  # fmt: skip
    meta = export(tmp_path / "ckpt", tmp_path / "out")
    assert meta["onnx"]["parity_max_abs"] <= 1e-4
    assert meta["latent"]["dim"] == 16 and meta["parameters"]["total"] == k.num_parameters()
    card = (tmp_path / "out" / "MODEL_CARD.md").read_text()
    assert "Apache-2.0" in card and "val_vertex_mm" in card and "12.5" in card
    rt = KnetRuntime.load(tmp_path / "out")
    assert rt.version == meta["version"] and rt.latent_dim == 16


def test_runtime_is_cached_per_file_and_threads(tmp_path: Path) -> None:
    export_decoder(_knet(), tmp_path / "knet.onnx")
    a = KnetRuntime.load(tmp_path, threads=1)
    assert KnetRuntime.load(tmp_path / "knet.onnx", threads=1) is a
    assert KnetRuntime.load(tmp_path, threads=2) is not a


def test_missing_or_broken_weights_are_model_unavailable(tmp_path: Path) -> None:
    with pytest.raises(FavorError) as e:
        KnetRuntime.load(tmp_path / "nowhere")
    assert e.value.type == "model-unavailable" and e.value.status == 503
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "knet.onnx").write_bytes(b"not an onnx graph")
    with pytest.raises(FavorError) as e:
        KnetRuntime.load(tmp_path / "bad")
    assert e.value.type == "model-unavailable"
    export_decoder(_knet(), tmp_path / "badjson" / "knet.onnx")
    (tmp_path / "badjson" / "knet.json").write_text("{")
    with pytest.raises(FavorError) as e:
        KnetRuntime.load(tmp_path / "badjson")
    assert e.value.type == "model-unavailable"


def test_sample_rejects_bad_shapes(tmp_path: Path) -> None:
    export_decoder(_knet(), tmp_path / "knet.onnx")
    rt = KnetRuntime.load(tmp_path)
    c, z = np.zeros((2, CONDITION_DIM), np.float32), np.zeros((2, 16), np.float32)
    for bad_c, bad_z in ((c[:, :10], z), (c, z[:1]), (c, z[:, :4]), (c[:0], z[:0])):
        with pytest.raises(ValueError):
            rt.sample(bad_c, bad_z)
    with pytest.raises(ValueError):
        rt.sample(np.full_like(c, np.nan), z)


def test_latents_are_seeded_and_seed_zero_starts_at_the_mode() -> None:
    z0 = latents(0, 8)
    assert z0.shape == (8, 16) and z0.dtype == np.float32
    assert not z0[0].any() and np.abs(z0[1:]).sum() > 0
    assert np.array_equal(latents(0, 8), z0) and np.array_equal(latents(0, 3), z0[:3])
    z1 = latents(1, 8)
    assert z1[0].any() and not np.allclose(z1, z0)
    assert np.allclose(latents(1, 8, scale=0.5), 0.5 * z1)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError):
            latents(bad, 4)  # type: ignore[arg-type]


def test_cli_export_and_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from favor.cli import main

    k = _knet(2)
    save_checkpoint(tmp_path / "ckpt", {"config": k.cfg.as_dict(), "model": k.state_dict(), "best": None})
    assert main(["knet", "export", str(tmp_path / "ckpt"), "-o", str(tmp_path / "w")]) == 0
    exported = json.loads(capsys.readouterr().out)
    assert exported["normalisation"] == {"folded": True} and exported["onnx"]["parity_max_abs"] <= 1e-4
    assert main(["knet", "info", str(tmp_path / "w")]) == 0
    assert json.loads(capsys.readouterr().out)["version"] == exported["version"]
    assert main(["knet", "info", str(tmp_path / "none")]) == 2
    assert json.loads(capsys.readouterr().out)["status"] == 503
    assert main(["knet", "export", str(tmp_path / "none"), "-o", str(tmp_path / "x")]) == 2
    assert "invalid-checkpoint" in capsys.readouterr().out


def test_the_shipped_weights_load_and_decode() -> None:
    from favor.knet.runtime import shipped_weights

    rt = KnetRuntime.load()
    assert rt.path == shipped_weights() / "knet.onnx" and rt.version.startswith("knet-")
    assert rt.path.stat().st_size <= 25 * 2**20 and rt.meta["onnx"]["parity_max_abs"] <= 1e-4
    assert rt.meta["latent"]["dim"] == 16 and (shipped_weights() / "MODEL_CARD.md").is_file()
    norm = rt.meta["normalisation"]
    c = np.repeat(np.asarray(norm["cond_mean"], dtype=np.float32)[None], 8, 0)
    poses = rt.sample(c, rt.latents(0, 8))
    assert poses.shape == (8, POSE_DIM) and np.isfinite(poses).all()
    # the mode of the mean condition is near the mean pose, the other latents spread around it
    spread = np.abs(poses[1:] - poses[0]).max()
    assert spread > 1e-4 and np.abs(poses[0] - np.asarray(norm["pose_mean"])).mean() < 0.5
