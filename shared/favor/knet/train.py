"""Train KNET on keyframe rows: seeded, resumable, within a wall-clock budget on a couple of CPU cores.

The recipe (issue 12): the cVAE of :mod:`favor.knet.model` fitted to the generator's keyframes
(:mod:`favor.knet.data`), with

* **pose**: L2 on the 225-d target (6D rotations and the root offset in metres);
* **body and hand vertices**: L1 on the mannequin's skin posed by the prediction and by the
  target, in the standing frame S -- :data:`TrainConfig.body_vertices` farthest-point samples of the
  whole body and (weighted up) :data:`TrainConfig.hand_vertices` of the right hand;
* **contact**: L1 between the predicted and the target hand vertices' signed distances to the
  object (nearest surface sample, its normal giving the side), weighted to the vertices the target
  has within 2 cm, so the hand lands where the optimizer's hand touched;
* **penetration**: the depth of predicted hand and body vertices inside the object beyond the target's own
  reading (the nearest-sample distance reads some of the optimizer's keyframes as inside thin or concave
  objects; those readings are not penalised);
* **KL** to ``N(0, I)``, its weight annealed linearly from 0 over the first steps (no posterior
  collapse before the decoder has learnt the condition).

The body losses need poses to skin differentiably: :func:`standing_frame_params` maps the 6D
prediction to axis-angle :class:`~favor.body.BodyParams` of a body at the origin of S facing +x,
which is what :func:`favor.knet.features.decode` does at spot ``(0, 0, 0)``; vertices there are the
world's seen from S, so one batch mixes rows of any spot.

Reproducibility: every random draw comes from ``seed`` and the epoch (the batch order, the
reparameterisation noise, dropout), so the same data, seed and number of epochs give the same
weights; ``minutes`` only decides when to stop (at a step boundary) and is the budget of the whole
run, the feature pass included.  A checkpoint is written after every epoch (:func:`favor.knet.model.save_checkpoint`);
a run on a folder that has one resumes from it.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.body import BodyModel, BodyParams, get_body_model, standing_at
from favor.errors import FavorError
from favor.geometry import rotations
from favor.knet.data import KnetArrays, build_arrays, read_many, summary
from favor.knet.features import POSE_SLICES, from_6d
from favor.knet.model import CHECKPOINT_FILE, Knet, KnetConfig, kl_divergence, read_checkpoint, save_checkpoint
from favor.knet.runtime import latents

CONTACT_MM = 5.0
"""A decoded sample is in contact when a hand vertex is within this of the object (the gate's 5 mm)."""
NEAR_M = 0.02
"""Target hand vertices within this of the object carry the contact loss."""
BODY_SEARCH_M = 0.1
"""Body vertices farther than this from the object are not searched (they cannot be inside it deeper than the
object's half size, a few centimetres for what a hand grasps)."""


@dataclass
class TrainConfig:
    """How KNET is trained (stored in the checkpoint and the model card)."""

    minutes: float = 45.0
    """Wall-clock budget of the whole run (features and training), minutes."""
    max_epochs: int = 100_000
    """Stop after this many epochs even with budget left (for reproducible fixed-length runs)."""
    max_steps: int | None = None
    """Stop after this many optimizer steps in total (tests)."""
    seed: int = 0
    threads: int = 2
    """torch intra-op threads."""
    batch: int = 64
    lr: float = 1e-3
    """Adam learning rate; halved when the validation score has not improved for ``patience`` epochs."""
    lr_min: float = 3e-5
    patience: int = 8
    weight_decay: float = 1e-5
    kl_weight: float = 5e-3
    kl_anneal_steps: int = 2000
    w_pose: float = 1.0
    w_body: float = 10.0
    """Per metre of mean absolute vertex error."""
    w_hand: float = 40.0
    w_contact: float = 40.0
    w_penetration: float = 100.0
    body_vertices: int = 300
    hand_vertices: int = 300
    object_points: int = 1024
    """Object surface samples the losses use (of the rows' :data:`favor.knet.data.OBJECT_POINTS`)."""
    min_epoch_steps: int = 60
    """An epoch is one pass over the training rows or this many batches, whichever is more (small data sets
    would otherwise spend their time validating and checkpointing)."""
    model: dict[str, Any] = field(default_factory=dict)
    """:class:`~favor.knet.model.KnetConfig` overrides."""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


# -- the body in the standing frame ---------------------------------------------------------------


class StandingFrameBody:
    """Differentiable ``pose (B, 225) -> vertices (B, M, 3)`` in S for rows of given shapes.

    The rest body standing at S's origin facing +x (:func:`favor.body.standing_at` at ``(0, 0, 0)``)
    supplies the upright orientation, the translation that puts its soles on the floor (per shape)
    and the parts KNET does not predict (left hand, jaw, eyes).
    """

    def __init__(self, model: BodyModel, vertex_ids: np.ndarray) -> None:
        self.model = model
        self.ids = np.asarray(vertex_ids, dtype=np.int64)
        rest = standing_at(model, None, 0.0, 0.0, 0.0)
        self.rest = rest
        self.R_up = rotations.rotvec_to_rotmat(rest.global_orient[0].to(torch.float32))
        self._transl: dict[bytes, torch.Tensor] = {}

    def _rest_transl(self, betas: torch.Tensor) -> torch.Tensor:
        out = []
        for b in betas.to(torch.float32):
            key = b.numpy().tobytes()
            if key not in self._transl:
                self._transl[key] = standing_at(self.model, b, 0.0, 0.0, 0.0).transl[0].to(torch.float32)
            out.append(self._transl[key])
        return torch.stack(out)

    def params(self, pose: torch.Tensor, betas: torch.Tensor) -> BodyParams:
        return standing_frame_params(pose, betas, self.R_up, self._rest_transl(betas), self.rest)

    def vertices(self, pose: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
        return self.model.forward_vertices(self.params(pose, betas), self.ids).vertices


def standing_frame_params(
    pose: torch.Tensor, betas: torch.Tensor, R_up: torch.Tensor, rest_transl: torch.Tensor, rest: BodyParams
) -> BodyParams:
    """``(B, 225)`` predicted poses as :class:`BodyParams` of a body at S's origin (differentiable in ``pose``)."""
    s = POSE_SLICES
    n = pose.shape[0]
    go = rotations.rotmat_to_rotvec(R_up @ from_6d(pose[:, s["global_orient"]]))
    body = rotations.rotmat_to_rotvec(from_6d(pose[:, s["body_pose"]].reshape(n, 21, 6)))
    hand = rotations.rotmat_to_rotvec(from_6d(pose[:, s["right_hand_pose"]].reshape(n, 15, 6)))
    base = rest.index([0] * n).to(pose.dtype)
    return BodyParams(
        global_orient=go, body_pose=body, left_hand_pose=base.left_hand_pose, right_hand_pose=hand,
        jaw_pose=base.jaw_pose, leye_pose=base.leye_pose, reye_pose=base.reye_pose,
        transl=rest_transl.to(pose.dtype) + pose[:, s["root_offset"]], betas=betas.to(pose.dtype),
    )  # fmt: skip


def signed_distance(
    v: torch.Tensor,
    points: torch.Tensor,
    normals: torch.Tensor,
    spacing: torch.Tensor,
    trees: list[Any] | None = None,
    max_distance: float = math.inf,
) -> torch.Tensor:
    """``(B, M)`` approximate signed distance (metres, negative inside) of ``v (B, M, 3)`` to sampled surfaces.

    The nearest of ``points (B, P, 3)`` and its outward normal give the side; the magnitude is the
    distance to that sample's tangent plane when ``v`` lies over the sample (laterally within the
    sampling ``spacing (B,)``) and the distance to the sample otherwise -- so a hand resting on a face
    reads ~0, not half the sample spacing.  ``trees``: a :class:`scipy.spatial.cKDTree` of each row's
    points, to find the nearest samples without the ``(B, M, P)`` distance table; with them, vertices
    farther than ``max_distance`` from every sample read ``max_distance`` (no gradient), which prunes
    the search for a body mostly far from the object.
    """
    with torch.no_grad():  # which sample is nearest carries no gradient
        if trees is not None:
            vv = v.detach().to("cpu", torch.float64).numpy()
            found = [t.query(x, distance_upper_bound=max_distance)[1] for t, x in zip(trees, vv, strict=True)]
            j = torch.as_tensor(np.stack(found), dtype=torch.long)
            far = j >= points.shape[1]
            j = j.masked_fill(far, 0)
        else:
            far = None
            j = torch.cdist(v.detach(), points, compute_mode="use_mm_for_euclid_dist").argmin(dim=-1)
    idx = j[..., None].expand(-1, -1, 3)
    p = torch.gather(points, 1, idx)
    n = torch.gather(normals, 1, idx)
    off = v - p
    near = off.pow(2).sum(-1).clamp(min=1e-12).sqrt()
    s = (off * n).sum(-1)
    lateral = (near.pow(2) - s.pow(2)).clamp(min=0.0).sqrt()
    mag = torch.where(lateral < spacing[:, None], s.abs(), near)
    out = torch.sign(s) * mag
    return out if far is None else out.masked_fill(far, max_distance)


# -- tensors of a split ---------------------------------------------------------------------------


@dataclass
class _Split:
    cond: torch.Tensor
    pose: torch.Tensor
    betas: torch.Tensor
    points: torch.Tensor
    normals: torch.Tensor
    spacing: torch.Tensor
    verts: torch.Tensor
    """target vertices (B, M, 3) in S"""
    sd: torch.Tensor
    """target signed distances (B, M) of the vertices (body ones beyond BODY_SEARCH_M read BODY_SEARCH_M)"""
    trees: list[Any]
    """a cKDTree of each row's points"""

    def __len__(self) -> int:
        return int(self.cond.shape[0])

    def rows(self, idx: torch.Tensor) -> _Split:
        out = {k: v[idx] for k, v in self.__dict__.items() if k != "trees"}
        return _Split(**out, trees=[self.trees[int(i)] for i in idx])


def _vertex_sets(model: BodyModel, cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """Body and right-hand vertex ids for the losses: evenly spread subsets (deterministic)."""
    from favor.body.regions import farthest_point_sample

    regions = model.regions
    body = np.asarray(regions.collision_vertices)
    hand = np.asarray(regions.right_hand.vertices)
    verts = model.template_vertices
    body = body[farthest_point_sample(verts[body], min(cfg.body_vertices, len(body)))]
    hand = hand[farthest_point_sample(verts[hand], min(cfg.hand_vertices, len(hand)))]
    return body, hand


def _tensors(a: KnetArrays, frame: StandingFrameBody, n_hand: int, n_points: int | None = None) -> _Split:
    """The split's tensors; ``n_points`` of the object samples (all when None; the samples are a random draw, so
    the first ``n`` are a random subset, their spacing scaled by ``sqrt(all / n)``)."""
    from scipy.spatial import cKDTree

    cond = torch.as_tensor(a.conditions)
    pose = torch.as_tensor(a.poses)
    betas = torch.as_tensor(a.betas)
    m = a.points.shape[1] if n_points is None else min(n_points, a.points.shape[1])
    points, normals = torch.as_tensor(a.points[:, :m]), torch.as_tensor(a.normals[:, :m])
    spacing = torch.as_tensor(a.spacing * np.float32(np.sqrt(a.points.shape[1] / max(m, 1))))
    trees = [cKDTree(p) for p in points.numpy().astype(np.float64)]
    verts, sds = [], []
    with torch.no_grad():
        for i in range(0, len(a), 256):
            sl = slice(i, i + 256)
            v = frame.vertices(pose[sl], betas[sl])
            verts.append(v)
            hand = signed_distance(v[:, -n_hand:], points[sl], normals[sl], spacing[sl], trees[sl])
            body = signed_distance(v[:, :-n_hand], points[sl], normals[sl], spacing[sl], trees[sl], BODY_SEARCH_M)
            sds.append(torch.cat([body, hand], dim=1))
    n = len(a)
    empty = torch.zeros(0, len(frame.ids), 3)
    return _Split(cond, pose, betas, points, normals, spacing, torch.cat(verts) if n else empty,
                  torch.cat(sds) if n else torch.zeros(0, len(frame.ids)), trees)  # fmt: skip


# -- losses and metrics ---------------------------------------------------------------------------


def _losses(
    knet: Knet, b: _Split, frame: StandingFrameBody, n_hand: int, cfg: TrainConfig, step: int, gen: torch.Generator
) -> tuple[torch.Tensor, dict[str, float]]:
    pred, mu, logvar = knet(b.cond, b.pose, generator=gen)
    v = frame.vertices(pred, b.betas)
    l_pose = (pred - b.pose).pow(2).mean()
    err = (v - b.verts).abs()
    l_body = err[:, :-n_hand].mean()
    l_hand = err[:, -n_hand:].mean()
    sd = signed_distance(v[:, -n_hand:], b.points, b.normals, b.spacing, b.trees)
    sd_body = signed_distance(v[:, :-n_hand], b.points, b.normals, b.spacing, b.trees, BODY_SEARCH_M)
    sd_all = torch.cat([sd_body, sd], dim=1)
    sd_ref = b.sd[:, -n_hand:]
    w = (sd_ref < NEAR_M).to(sd.dtype)
    l_contact = ((sd - sd_ref).abs() * w).sum() / w.sum().clamp(min=1.0)
    # deeper than the target reads: the nearest-sample distance misreads some of the optimizer's own keyframes
    # (thin and concave objects) as inside, and a target is not penalised for what the measure gets wrong
    l_pen = torch.relu(b.sd.clamp(max=0.0) - sd_all).mean()
    kl = kl_divergence(mu, logvar)
    beta = cfg.kl_weight * min(1.0, step / max(cfg.kl_anneal_steps, 1))
    total = (cfg.w_pose * l_pose + cfg.w_body * l_body + cfg.w_hand * l_hand + cfg.w_contact * l_contact
             + cfg.w_penetration * l_pen + beta * kl)  # fmt: skip
    parts = {"loss": total.item(), "pose": l_pose.item(), "body": l_body.item(), "hand": l_hand.item(),
             "contact": l_contact.item(), "pen": l_pen.item(), "kl": kl.item()}  # fmt: skip
    return total, parts


@torch.no_grad()
def evaluate(knet: Knet, s: _Split, frame: StandingFrameBody, n_hand: int, *, k: int = 8) -> dict[str, float]:
    """Validation metrics: decoded at the mode ``z = 0`` (what the engine's default seed gets first) and over
    ``k`` latents of seed 0 (best of k contact share, APD)."""
    knet.eval()
    if not len(s):
        return {}
    sums: dict[str, float] = {}
    n_rows = 0
    zk = torch.as_tensor(latents(0, k, knet.cfg.latent_dim))
    for i in range(0, len(s), 64):
        b = s.rows(torch.arange(i, min(i + 64, len(s))))
        n = len(b)
        pred = knet.decode(b.cond, torch.zeros(n, knet.cfg.latent_dim))
        v = frame.vertices(pred, b.betas)
        dist = (v - b.verts).norm(dim=-1)
        sd = signed_distance(v[:, -n_hand:], b.points, b.normals, b.spacing, b.trees)
        sd_body = signed_distance(v[:, :-n_hand], b.points, b.normals, b.spacing, b.trees, BODY_SEARCH_M)
        sd_all = torch.cat([sd_body, sd], dim=1)
        mu, logvar = knet.encode(b.cond, b.pose)
        # k samples per row
        ck = b.cond.repeat_interleave(k, 0)
        pk = knet.decode(ck, zk.repeat(n, 1))
        vk = frame.vertices(pk, b.betas.repeat_interleave(k, 0))
        sdk = signed_distance(
            vk[:, -n_hand:],
            b.points.repeat_interleave(k, 0),
            b.normals.repeat_interleave(k, 0),
            b.spacing.repeat_interleave(k, 0),
            [t for t in b.trees for _ in range(k)],
        )
        sdk = sdk.reshape(n, k, -1)  # fmt: skip
        vk = vk.reshape(n, k, -1, 3)
        pair = (vk[:, :, None] - vk[:, None]).norm(dim=-1).mean(-1)  # (n, k, k) mean per-vertex distance
        apd = pair.sum((1, 2)) / (k * (k - 1))
        contact_k = (sdk.min(-1).values * 1000 <= CONTACT_MM).any(-1)
        add = {
            "vertex_mm": dist[:, :-n_hand].mean(-1).sum().item() * 1000,
            "hand_vertex_mm": dist[:, -n_hand:].mean(-1).sum().item() * 1000,
            "kl": kl_divergence(mu, logvar).item() * n,
            "contact_share": (sd.min(-1).values * 1000 <= CONTACT_MM).float().sum().item(),
            "hand_object_mm": (sd.min(-1).values.clamp(min=0) * 1000).sum().item(),
            "penetration_mm": (torch.relu(-sd_all).max(-1).values * 1000).sum().item(),
            "penetration_excess_mm": (torch.relu(b.sd.clamp(max=0.0) - sd_all).max(-1).values * 1000).sum().item(),
            f"contact_share_best_of_{k}": contact_k.float().sum().item(),
            f"apd_{k}_m": apd.sum().item(),
        }
        for key, val in add.items():
            sums[key] = sums.get(key, 0.0) + val
        n_rows += n
    return {key: val / n_rows for key, val in sums.items()}


@torch.no_grad()
def target_metrics(s: _Split, n_hand: int) -> dict[str, float]:
    """The contact and penetration measures of the split's *targets* (the optimizer's keyframes), by the same
    nearest-sample distances: the floor the decoded numbers are read against."""
    if not len(s):
        return {}
    sd = s.sd[:, -n_hand:]
    deepest = torch.relu(-s.sd).max(-1).values
    return {
        "contact_share": (sd.min(-1).values * 1000 <= CONTACT_MM).float().mean().item(),
        "hand_object_mm": (sd.min(-1).values.clamp(min=0) * 1000).mean().item(),
        "penetration_mm": (deepest * 1000).mean().item(),
    }


def _score(m: dict[str, float]) -> float:
    """Lower is better: the validation vertex errors, the hand counted twice (what the refinement must undo)."""
    return m.get("vertex_mm", math.inf) + 2 * m.get("hand_vertex_mm", math.inf)


# -- the run --------------------------------------------------------------------------------------


def _stderr(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def _epoch_line(epoch: int, step: int, train_m: dict[str, float], val_m: dict[str, float], lr: float, s: float) -> str:
    def v(key: str) -> float:
        return val_m.get(key, float("nan"))

    return (
        f"epoch {epoch:4d} step {step:6d} loss {train_m.get('loss', float('nan')):.4f} | val vertex "
        f"{v('vertex_mm'):.1f} mm hand {v('hand_vertex_mm'):.1f} mm KL {v('kl'):.2f} contact "
        f"{v('contact_share'):.2f} (best of 8 {v('contact_share_best_of_8'):.2f}) hand-object "
        f"{v('hand_object_mm'):.1f} mm pen {v('penetration_mm'):.1f} mm APD {v('apd_8_m'):.3f} m "
        f"| lr {lr:.1e} {s:.1f} s"
    )


def _code_commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(Path(__file__).parent), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=10, check=False)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def _bar(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, mininterval=2.0, file=sys.stderr, leave=False)


def train(
    data: str | Path | list[str | Path] | KnetArrays,
    out_dir: str | Path,
    cfg: TrainConfig | None = None,
    *,
    cache: str | Path | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Train (or resume) KNET on a keyframe folder, several (their rows together), or prepared arrays; the
    checkpoint's state is returned.

    ``cache``: the feature cache file (default ``out_dir/features.npz``).
    """
    cfg = cfg or TrainConfig()
    t_start = time.monotonic()
    budget_s = cfg.minutes * 60.0
    say = log or _stderr
    torch.set_num_threads(max(1, int(cfg.threads)))
    out_dir = Path(out_dir)

    if isinstance(data, KnetArrays):
        arrays, data_summary = data, {"source": "arrays", "rows": len(data), "hash": data.digest()}
    else:
        folders = [data] if isinstance(data, (str, Path)) else list(data)
        table = read_many(folders)
        bar = _bar(len(table), "features", progress)

        def tick(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        arrays = build_arrays(table, cache=cache or out_dir / "features.npz", progress=tick)
        bar.close()
        data_summary = summary(table, arrays, folders[0])
        if len(folders) > 1:
            data_summary["folders"] = [str(f) for f in folders]
    train_a, val_a = arrays.of_split("train"), arrays.of_split("val")
    if not len(train_a):
        raise FavorError("invalid-keyframes", f"no training rows among the {len(arrays)} keyframes")
    say(f"knet: {len(arrays)} keyframes (train {len(train_a)}, val {len(val_a)}, test "
        f"{len(arrays) - len(train_a) - len(val_a)}), features {time.monotonic() - t_start:.0f} s")  # fmt: skip

    model = get_body_model()
    body_ids, hand_ids = _vertex_sets(model, cfg)
    n_hand = len(hand_ids)
    frame = StandingFrameBody(model, np.concatenate([body_ids, hand_ids]))
    tr, va = _tensors(train_a, frame, n_hand, cfg.object_points), _tensors(val_a, frame, n_hand)

    torch.manual_seed(cfg.seed)  # the initial weights
    reference = {k: round(v, 4) for k, v in target_metrics(va, n_hand).items()}
    if reference:
        say(f"knet: validation targets (the optimizer's keyframes) by the same measures: contact "
            f"{reference['contact_share']:.2f} hand-object {reference['hand_object_mm']:.1f} mm pen "
            f"{reference['penetration_mm']:.1f} mm")  # fmt: skip
    knet = Knet(KnetConfig.from_dict(cfg.model))
    opt = torch.optim.AdamW(knet.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    state: dict[str, Any] = {}
    if (out_dir / CHECKPOINT_FILE).is_file():
        state = read_checkpoint(out_dir)
        if state.get("summary", {}).get("data", {}).get("hash") != data_summary["hash"]:
            raise FavorError("invalid-checkpoint", f"{out_dir} holds a checkpoint of other data; train into a new "
                             "folder (or delete it) to start over")  # fmt: skip
        knet = Knet(KnetConfig.from_dict(state["config"]))
        knet.load_state_dict(state["model"])
        opt = torch.optim.AdamW(knet.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        opt.load_state_dict(state["optimizer"])
        say(f"knet: resuming {out_dir} at epoch {state['epoch']} (step {state['step']})")
    else:
        knet.set_normalisation(train_a.conditions, train_a.poses)
    epoch, step = int(state.get("epoch", 0)), int(state.get("step", 0))
    history: list[dict[str, Any]] = list(state.get("history", []))
    best, best_metrics = state.get("best"), dict(state.get("best_metrics", {}))
    best_score = _score(best_metrics) if best_metrics else math.inf
    stale, lr = int(state.get("stale", 0)), float(state.get("lr", cfg.lr))
    trained_s = float(state.get("trained_s", 0.0))
    say(f"knet: {knet.num_parameters():,} parameters ({knet.num_parameters('decoder'):,} in the decoder)")

    def out_of_time() -> bool:
        return time.monotonic() - t_start >= budget_s or (cfg.max_steps is not None and step >= cfg.max_steps)

    while epoch < cfg.max_epochs and not out_of_time():
        t_epoch = time.monotonic()
        knet.train()
        for g in opt.param_groups:
            g["lr"] = lr
        rng = np.random.default_rng([cfg.seed, epoch])
        n_batches = max(len(tr) // cfg.batch, cfg.min_epoch_steps, 1)
        passes = -(-n_batches * cfg.batch // len(tr))
        order = np.concatenate([rng.permutation(len(tr)) for _ in range(passes)])
        torch.manual_seed(cfg.seed * 1_000_003 + epoch)  # dropout
        gen = torch.Generator().manual_seed(cfg.seed * 1_000_033 + epoch)  # reparameterisation
        bar = _bar(n_batches, f"epoch {epoch}", progress)
        sums: dict[str, float] = {}
        done = 0
        for bi in range(n_batches):
            if out_of_time():
                break
            idx = torch.as_tensor(order[bi * cfg.batch : (bi + 1) * cfg.batch])
            loss, parts = _losses(knet, tr.rows(idx), frame, n_hand, cfg, step, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(knet.parameters(), 5.0)
            opt.step()
            step += 1
            done += 1
            for key, val in parts.items():
                sums[key] = sums.get(key, 0.0) + val
            bar.update(1)
            bar.set_postfix(loss=f"{parts['loss']:.4f}", refresh=False)
        bar.close()
        trained_s += time.monotonic() - t_epoch
        train_m = {key: val / max(done, 1) for key, val in sums.items()}
        val_m = evaluate(knet, va, frame, n_hand) if len(va) else {}
        score = _score(val_m) if val_m else train_m.get("loss", math.inf)
        if score < best_score:
            best_score, best, stale = score, {k: v.clone() for k, v in knet.state_dict().items()}, 0
            best_metrics = {"epoch": epoch, **{f"val_{k}": round(v, 4) for k, v in val_m.items()}}
        else:
            stale += 1
            if stale >= cfg.patience and lr > cfg.lr_min:
                lr, stale = max(lr / 2, cfg.lr_min), 0
        history.append({
            "epoch": epoch, "step": step, "lr": lr,
            **{f"train_{k}": round(v, 5) for k, v in train_m.items()},
            **{f"val_{k}": round(v, 4) for k, v in val_m.items()},
        })  # fmt: skip
        say(_epoch_line(epoch, step, train_m, val_m, lr, time.monotonic() - t_epoch))
        epoch += 1
        state = {
            "config": knet.cfg.as_dict(), "model": knet.state_dict(), "best": best, "optimizer": opt.state_dict(),
            "epoch": epoch, "step": step, "lr": lr, "stale": stale, "history": history, "best_metrics": best_metrics,
            "trained_s": trained_s,
            "summary": {"data": data_summary, "train_config": cfg.as_dict(), "seed": cfg.seed, "epochs": epoch,
                        "steps": step, "minutes": round(trained_s / 60, 2), "threads": cfg.threads,
                        "code_commit": _code_commit(), "val_targets": reference},
        }  # fmt: skip
        save_checkpoint(out_dir, state)
    say(f"knet: stopped after {epoch} epochs, {step} steps; best epoch {best_metrics.get('epoch')} "
        f"(val vertex {best_metrics.get('val_vertex_mm')} mm, hand {best_metrics.get('val_hand_vertex_mm')} mm); "
        f"{(time.monotonic() - t_start) / 60:.1f} min")  # fmt: skip
    return state


__all__ = ["StandingFrameBody", "TrainConfig", "evaluate", "signed_distance", "standing_frame_params", "train"]
