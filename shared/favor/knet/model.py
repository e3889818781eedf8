"""KNET's network: a conditional VAE over whole-body keyframe poses, in the spirit of GOAL's GNet.

The encoder sees the condition (:func:`favor.knet.features.condition`) and the solved pose
(:func:`favor.knet.features.pose_target`) and gives ``q(z | c, x)``; the decoder maps the condition
and a latent ``z`` back to a pose.  At serving time only the decoder runs (exported to ONNX by
:mod:`favor.knet.export`), with ``z`` drawn from the prior ``N(0, I)``: ``z = 0`` is the mode.

Both halves work on *normalised* vectors: the condition and the pose are standardised with the
training split's mean and standard deviation, which are buffers of the model (saved with the
weights and folded into the exported decoder), so a caller always passes and gets raw vectors.
Residual blocks keep the decoder's input (condition and z) one skip away from every layer, as
GNet does, so the latent is not washed out by depth.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from favor.errors import FavorError
from favor.knet.features import BPS_DIM, CONDITION_DIM, POSE_DIM

LATENT_DIM = 16
STD_FLOOR = 1e-4
"""A dimension whose training-split spread is below this (one-hot columns that never vary, zero betas) is
left unscaled: its std is stored as 1."""


@dataclass(frozen=True)
class KnetConfig:
    """The network's sizes (stored with the weights; the exported graph has them baked in)."""

    condition_dim: int = CONDITION_DIM
    pose_dim: int = POSE_DIM
    latent_dim: int = LATENT_DIM
    hidden: int = 512
    """Width of the residual blocks."""
    blocks: int = 2
    """Residual blocks in the encoder and in the decoder each."""
    dropout: float = 0.1
    """Dropout inside the blocks while training (a few thousand keyframes overfit a 3 M-parameter network fast)."""
    bps_embed: int = 128
    """The 1,024 BPS distances are first mapped to this many features (shared by both halves), so the 23 numbers
    that place the object (centre, rotation, support, grasp type, shape) are not 2 % of a trunk's input."""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> KnetConfig:
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names})


class ResBlock(nn.Module):
    """``x + W2 act(W1 act(x))`` with the block input ``skip`` (the raw inputs) concatenated to the first layer."""

    def __init__(self, width: int, skip: int, dropout: float) -> None:
        super().__init__()
        self.fc1 = nn.Linear(width + skip, width)
        self.fc2 = nn.Linear(width, width)
        self.norm = nn.LayerNorm(width)
        self.act = nn.LeakyReLU(0.2)
        self.drop = nn.Dropout(dropout)

    def forward(self, h: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        y = self.act(self.fc1(torch.cat([self.norm(h), skip], dim=-1)))
        return h + self.fc2(self.drop(y))


class _Trunk(nn.Module):
    def __init__(self, inputs: int, cfg: KnetConfig) -> None:
        super().__init__()
        self.inp = nn.Linear(inputs, cfg.hidden)
        self.blocks = nn.ModuleList(ResBlock(cfg.hidden, inputs, cfg.dropout) for _ in range(cfg.blocks))
        self.out_norm = nn.LayerNorm(cfg.hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        for block in self.blocks:
            h = block(h, x)
        return torch.nn.functional.leaky_relu(self.out_norm(h), 0.2)


class Knet(nn.Module):
    """The cVAE.  Raw (unnormalised) condition and pose in, raw pose out."""

    cond_mean: torch.Tensor
    cond_std: torch.Tensor
    pose_mean: torch.Tensor
    pose_std: torch.Tensor

    def __init__(self, cfg: KnetConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or KnetConfig()
        self.register_buffer("cond_mean", torch.zeros(cfg.condition_dim))
        self.register_buffer("cond_std", torch.ones(cfg.condition_dim))
        self.register_buffer("pose_mean", torch.zeros(cfg.pose_dim))
        self.register_buffer("pose_std", torch.ones(cfg.pose_dim))
        self.bps = nn.Sequential(nn.Linear(BPS_DIM, cfg.bps_embed), nn.LeakyReLU(0.2))
        features = cfg.bps_embed + cfg.condition_dim - BPS_DIM
        self.encoder = _Trunk(features + cfg.pose_dim, cfg)
        self.to_mu = nn.Linear(cfg.hidden, cfg.latent_dim)
        self.to_logvar = nn.Linear(cfg.hidden, cfg.latent_dim)
        self.decoder = _Trunk(features + cfg.latent_dim, cfg)
        self.to_pose = nn.Linear(cfg.hidden, cfg.pose_dim)
        # start the decoder at the mean pose: the first steps then learn residuals, not the offset
        nn.init.zeros_(self.to_pose.weight)
        nn.init.zeros_(self.to_pose.bias)

    # normalisation --------------------------------------------------------------------------------

    def set_normalisation(self, conditions: np.ndarray, poses: np.ndarray) -> None:
        """Mean and std of the training split's ``(N, C)`` conditions and ``(N, P)`` poses."""
        for name, x in (("cond", conditions), ("pose", poses)):
            x = np.asarray(x, dtype=np.float64)
            mean, std = x.mean(0), x.std(0)
            std = np.where(std < STD_FLOOR, 1.0, std)
            getattr(self, f"{name}_mean").copy_(torch.as_tensor(mean, dtype=torch.float32))
            getattr(self, f"{name}_std").copy_(torch.as_tensor(std, dtype=torch.float32))

    def norm_condition(self, c: torch.Tensor) -> torch.Tensor:
        return (c - self.cond_mean) / self.cond_std

    def condition_features(self, c: torch.Tensor) -> torch.Tensor:
        """The normalised condition with its BPS part embedded: ``(N, bps_embed + 23)``."""
        n = self.norm_condition(c)
        return torch.cat([self.bps(n[:, :BPS_DIM]), n[:, BPS_DIM:]], dim=-1)

    def norm_pose(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.pose_mean) / self.pose_std

    # the two halves -------------------------------------------------------------------------------

    def encode(self, condition: torch.Tensor, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, logvar)``, each ``(N, latent_dim)``, of raw ``condition (N, C)`` and ``pose (N, P)``."""
        h = self.encoder(torch.cat([self.condition_features(condition), self.norm_pose(pose)], dim=-1))
        return self.to_mu(h), self.to_logvar(h).clamp(-10.0, 10.0)

    def decode(self, condition: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Raw ``(N, P)`` poses of raw ``condition (N, C)`` and ``z (N, latent_dim)``."""
        h = self.decoder(torch.cat([self.condition_features(condition), z], dim=-1))
        return self.to_pose(h) * self.pose_std + self.pose_mean

    def forward(
        self, condition: torch.Tensor, pose: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Training pass: ``(reconstructed pose, mu, logvar)`` with ``z`` reparameterised from ``q``."""
        mu, logvar = self.encode(condition, pose)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        z = mu + eps * torch.exp(0.5 * logvar)
        return self.decode(condition, z), mu, logvar

    def num_parameters(self, part: str | None = None) -> int:
        """Trainable parameters of the whole cVAE, or of ``part`` = ``"decoder"`` (what ships)."""
        if part == "decoder":
            mods: list[nn.Module] = [self.bps, self.decoder, self.to_pose]
        else:
            mods = [self]
        return sum(p.numel() for m in mods for p in m.parameters())


class KnetDecoder(nn.Module):
    """The decoder alone, ``(condition, z) -> pose`` on raw vectors: the graph that is exported."""

    def __init__(self, knet: Knet) -> None:
        super().__init__()
        self.knet = knet

    def forward(self, condition: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.knet.decode(condition, z)


CHECKPOINT_FILE = "checkpoint.pt"
"""The one file of a checkpoint folder: the latest state (resumable) and the best validation weights."""
CHECKPOINT_FORMAT = 1


def save_checkpoint(folder: str | Path, state: dict[str, Any]) -> Path:
    """Write ``state`` to ``folder/checkpoint.pt`` atomically (a kill mid-write keeps the previous one)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CHECKPOINT_FILE
    tmp = path.with_suffix(".pt.tmp")
    torch.save({"format": CHECKPOINT_FORMAT, **state}, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(folder: str | Path) -> dict[str, Any]:
    """The state of ``folder/checkpoint.pt`` (tensors and plain Python values only: ``weights_only``)."""
    path = Path(folder)
    path = path if path.is_file() else path / CHECKPOINT_FILE
    if not path.is_file():
        raise FavorError("invalid-checkpoint", f"no KNET checkpoint at {path}; train one with `favor knet train`")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises pickle, zip and runtime errors for a damaged file
        raise FavorError("invalid-checkpoint", f"cannot read the KNET checkpoint {path}: {e}") from e
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise FavorError("invalid-checkpoint", f"{path} is not a KNET checkpoint")
    if int(state.get("format", 0)) > CHECKPOINT_FORMAT:
        raise FavorError("invalid-checkpoint", f"{path} has format {state['format']}, newer than {CHECKPOINT_FORMAT}")
    return state


def load_knet(folder: str | Path, *, best: bool = True) -> tuple[Knet, dict[str, Any]]:
    """The network of a checkpoint folder (its best-validation weights when ``best`` and present), in eval mode."""
    state = read_checkpoint(folder)
    knet = Knet(KnetConfig.from_dict(state["config"]))
    weights = state["best"] if best and state.get("best") is not None else state["model"]
    knet.load_state_dict(weights)
    return knet.eval(), state


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of ``KL(N(mu, exp(logvar)) || N(0, I))``, summed over the latent dimensions."""
    return (-0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp()).sum(-1)).mean()


__all__ = [
    "CHECKPOINT_FILE",
    "LATENT_DIM",
    "Knet",
    "KnetConfig",
    "KnetDecoder",
    "kl_divergence",
    "load_knet",
    "read_checkpoint",
    "save_checkpoint",
]
