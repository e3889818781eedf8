"""Anny (``anny==0.6.2``, NAVER LABS) as an independent body: shape fit and motion retargeting.

The held-out check (:mod:`favor.motion.heldout`) re-poses our SMPL-X motions on a body model that
nothing in the pipeline was built or tuned on.  Anny is MakeHuman-derived (its own mesh of 13,718
vertices, its own 104-bone rig, its own hands and skin weights); it is *not* an SMPL-X backend and
is deliberately not registered as a :class:`~favor.body.base.BodyModel`: the pipeline never poses
it, only this module does, through Anny's own forward pass.

Method (:class:`AnnyRetarget`):

1. **Frames.**  Anny's canonical frame is z up, facing -y, left +x; SMPL-X's is y up, facing +z,
   left +x.  ``ANNY_TO_SMPLX`` rotates the first into the second.
2. **Shape** (:func:`fit_anny_shape`).  Anny's six phenotype parameters (gender, age, muscle,
   weight, height, proportions, each in [0, 1]) are fitted with Adam so that its rest skeleton
   matches our body's template, least squares in metres: the lengths of thigh, shin, foot, upper
   arm, forearm, hand and middle finger, the shoulder width, the heights of the hip and shoulder
   joints above the soles, and the stature.
3. **Joint map** (``JOINT_BONES``, ``BONE_DRIVER``).  Each SMPL-X joint of the body (22) and hands
   (30) names the Anny bone whose head sits at that joint; every Anny bone is *driven* by one SMPL-X
   joint (the one whose segment it lies on: ``upperarm01``/``upperarm02`` by the shoulder,
   ``lowerarm01``/``lowerarm02`` by the elbow, the metacarpals by the wrist, the five spine bones by
   pelvis/spine1/spine2/spine3, the three neck bones by the neck, the toes by the foot joint).
4. **Rest alignment.**  Our body's rest is a T-pose with flat hands, Anny's an A-pose with bent
   elbows and curled fingers.  Going down the SMPL-X tree, limb joint ``j`` gets a global alignment
   ``C_j = S_j C_parent``, ``S_j`` the smallest rotation that turns Anny's segment (head of ``j``'s
   bone to head of its child's bone, already turned by ``C_parent``) onto our template's segment
   (``SEGMENT_CHILD``); the trunk keeps Anny's own upright posture (``C = I``) and joints without a
   segment child take their parent's alignment.  Each wrist adds a
   twist about the hand axis that lines up the knuckle row (index to pinky) with ours, so the palm
   faces the same way.  With all ``C_j``, Anny stands in our T-pose (``tpose_*``).
5. **Per frame** (``world-orient`` pose parameterization of Anny: each bone's world orientation,
   heads follow their parents): bone ``c`` driven by joint ``j`` gets
   ``W_c(t) = G_j(t) C_j R_c``, ``G_j(t)`` the world rotation of our joint ``j`` relative to its
   T-pose (``BodyOutput.joint_rotmats``) and ``R_c`` Anny's rest bone orientation.  The root head
   goes to ``p_pelvis(t) + G_pelvis(t) delta``, ``delta`` fixed in our T-pose: vertically Anny's
   lowest sole point at our template's sole height; forwards (``root="shoulders"``, the default)
   Anny's shoulder line over ours, or (``root="pelvis"``) Anny's root over our pelvis.  The two
   trunks differ (Anny's shoulders sit ~3 cm further forward of its hips than ours), so one of the
   two has to give: the default keeps the arms, which carry the motion, in place and moves the feet
   ~3 cm back.  Segment lengths are Anny's own.

Limits: bone *directions* are transferred, not positions: where Anny's segments are longer or
shorter than ours, its hands and feet end elsewhere (the fit leaves residuals of a few
millimetres to ~2 cm per segment, reported by ``AnnyFit``; a leaning trunk moves Anny's shoulders
by a few centimetres more than ours, since the spine joints pivot at other heights); twist about a limb follows our
joint's, except the wrist alignment above; the hands differ in shape and size, so finger contact
is not transferred; jaw and eyes are not posed (the mannequin has none).  Anny is skinned with its
dense linear blend skinning (``skinning_method="lbs"``), so NVIDIA Warp is never imported.
"""

from __future__ import annotations

import importlib.util
import threading
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from favor.body.base import SMPLX_JOINT_NAMES, SMPLX_PARENTS, BodyParams
from favor.errors import FavorError
from favor.geometry import rotations
from favor.optim import Adam

if TYPE_CHECKING:
    from favor.body.base import BodyModel
    from favor.body.regions import BodyRegions

ANNY_PACKAGE = "anny"
ANNY_VERSION = "0.6.2"
PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")

ANNY_TO_SMPLX = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Rotation from Anny's canonical frame (z up, facing -y) to SMPL-X's (y up, facing +z); left is +x in both."""

RootAlign = Literal["shoulders", "pelvis"]
ROOT_ALIGNS: tuple[str, ...] = ("shoulders", "pelvis")
"""Where Anny's root goes horizontally in our T-pose: its shoulder line over ours (default), or its root on
our pelvis.  Vertically its lowest sole point always goes to ours."""

_FINGERS = {"thumb": "finger1", "index": "finger2", "middle": "finger3", "ring": "finger4", "pinky": "finger5"}


def _side_map(side: str, s: str) -> dict[str, str]:
    joints = {
        f"{side}_hip": f"upperleg01.{s}", f"{side}_knee": f"lowerleg01.{s}", f"{side}_ankle": f"foot.{s}",
        f"{side}_foot": f"toe3-1.{s}", f"{side}_collar": f"clavicle.{s}", f"{side}_shoulder": f"upperarm01.{s}",
        f"{side}_elbow": f"lowerarm01.{s}", f"{side}_wrist": f"wrist.{s}",
    }  # fmt: skip
    for ours, theirs in _FINGERS.items():
        for i in (1, 2, 3):
            joints[f"{side}_{ours}{i}"] = f"{theirs}-{i}.{s}"
    return joints


JOINT_BONES: dict[str, str] = {
    "pelvis": "root", "spine1": "spine03", "spine2": "spine02", "spine3": "spine01", "neck": "neck01",
    "head": "head", **_side_map("left", "L"), **_side_map("right", "R"),
}  # fmt: skip
"""SMPL-X joint -> the Anny bone whose head is that joint (52 joints: body 22 without the jaw/eyes, hands 30)."""


def _drivers() -> dict[str, str]:
    drive = {bone: joint for joint, bone in JOINT_BONES.items()}
    drive |= {"pelvis.L": "pelvis", "pelvis.R": "pelvis", "spine05": "pelvis", "spine04": "pelvis"}
    drive |= {"neck02": "neck", "neck03": "neck", "eye.L": "head", "eye.R": "head"}
    for side, s in (("left", "L"), ("right", "R")):
        drive |= {f"upperleg02.{s}": f"{side}_hip", f"lowerleg02.{s}": f"{side}_knee"}
        drive |= {f"shoulder01.{s}": f"{side}_collar", f"upperarm02.{s}": f"{side}_shoulder"}
        drive |= {f"lowerarm02.{s}": f"{side}_elbow"}
        drive |= {f"metacarpal{k}.{s}": f"{side}_wrist" for k in range(1, 5)}
        for toe in range(1, 6):
            drive |= {f"toe{toe}-{i}.{s}": f"{side}_foot" for i in (1, 2, 3)}
    return drive


BONE_DRIVER: dict[str, str] = _drivers()
"""Anny bone -> the SMPL-X joint whose global rotation it takes (every bone of the ``anny`` rig)."""

SEGMENT_CHILD: dict[str, str] = {
    f"{s}_{a}": f"{s}_{b}" for s in ("left", "right") for a, b in (
        ("hip", "knee"), ("knee", "ankle"), ("ankle", "foot"), ("shoulder", "elbow"), ("elbow", "wrist"),
        ("wrist", "middle1"), *((f"{f}{i}", f"{f}{i + 1}") for f in _FINGERS for i in (1, 2)),
    )
}  # fmt: skip
"""Limb joint -> the child whose direction defines its segment for the rest alignment.  Trunk joints
(pelvis, spine, neck, head, collars) are not aligned: both rests stand upright and the rigs place
those joints differently (SMPL-X's collar segment rises to the shoulder, Anny's clavicle falls), so
Anny keeps its own trunk posture; joints without an entry take their parent's alignment."""

FIT_SEGMENTS: tuple[tuple[str, str], ...] = (
    ("left_hip", "left_knee"), ("left_knee", "left_ankle"), ("left_ankle", "left_foot"),
    ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"), ("left_wrist", "left_middle1"),
    ("left_middle1", "left_middle3"), ("left_shoulder", "right_shoulder"),
)  # fmt: skip
"""Limb segments whose lengths the shape fit matches (left side; the rigs are symmetric), and the shoulder
width.  Segments inside the trunk are left out: the rigs put their spine and neck joints at different
anatomical places."""

FIT_HEIGHTS: tuple[str, ...] = ("left_hip", "left_shoulder")
"""Joints whose height above the soles the shape fit matches (how high the hips are, where the arms hang from)."""


def anny_unavailable_reason() -> str | None:
    """Why Anny cannot be used here (None when ``anny`` is importable)."""
    if importlib.util.find_spec(ANNY_PACKAGE) is None:
        return (
            f"the held-out body needs the optional package {ANNY_PACKAGE}=={ANNY_VERSION}: pip install -e '.[heldout]'"
        )
    return None


def _unavailable(reason: str) -> FavorError:
    return FavorError("body-model-unavailable", reason, 503, "Body model unavailable", extra={"choices": ["anny"]})


_LOAD_LOCK = threading.Lock()


@lru_cache(maxsize=1)
def load_anny() -> Any:
    """Anny's default full body (``anny`` rig and topology), float32, dense LBS, ``world-orient`` poses.

    The first construction on a machine builds Anny's asset cache (``~/.cache/anny`` or
    ``ANNY_CACHE_DIR``; minutes, ~0.8 GB); later ones load it in well under a second.
    """
    reason = anny_unavailable_reason()
    if reason is not None:
        raise _unavailable(reason)
    with _LOAD_LOCK:
        import anny

        model = anny.Anny(skinning_method="lbs", pose_parameterization="world-orient")
        return model.to(dtype=torch.float32).eval()


def _bone_index(model: Any) -> dict[str, int]:
    return {label: i for i, label in enumerate(model.bone_labels)}


@dataclass(frozen=True)
class AnnyFit:
    """Fitted Anny phenotype and how close its skeleton comes to ours.

    Attributes:
        phenotypes: ``{label: value in [0, 1]}`` for :data:`PHENOTYPES`.
        stature_m: ``(ours, anny)`` rest height, metres.
        residual_mm: Anny minus ours, millimetres: ``"a-b"`` segment lengths (:data:`FIT_SEGMENTS`) and
            ``"j height"`` joint heights above the soles (:data:`FIT_HEIGHTS`).
    """

    phenotypes: dict[str, float]
    stature_m: tuple[float, float]
    residual_mm: dict[str, float]


def _rest(model: Any, phenotypes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Anny at rest, SMPL-X canonical frame: ``vertices (V, 3)``, bone ``rotations (K, 3, 3)``, ``heads (K, 3)``."""
    out = model(pose_parameters=None, phenotype_kwargs=phenotypes[None])
    m = torch.as_tensor(ANNY_TO_SMPLX, dtype=phenotypes.dtype)
    poses = out["rest_bone_poses"][0]
    return out["rest_vertices"][0] @ m.T, m @ poses[:, :3, :3], poses[:, :3, 3] @ m.T


def _skeleton_measures(joints: torch.Tensor, sole: torch.Tensor, index: Any) -> torch.Tensor:
    """Segment lengths (:data:`FIT_SEGMENTS`) then heights above ``sole`` (:data:`FIT_HEIGHTS`), metres."""
    seg = [(joints[index(b)] - joints[index(a)]).norm() for a, b in FIT_SEGMENTS]
    return torch.stack([*seg, *(joints[index(j), 1] - sole for j in FIT_HEIGHTS)])


def fit_anny_shape(source: BodyModel, model: Any | None = None, *, steps: int = 150) -> AnnyFit:
    """Fit Anny's phenotypes to ``source``'s template: limb lengths, joint heights and stature.

    Least squares in metres (stature weighted 2x), Adam (lr 0.05) on the logits of the [0, 1]
    phenotype parameters, starting from Anny's average body (all 0.5).

    Args:
        source: our body model (its ``template_joints`` / ``template_vertices``, betas 0).
        model: a loaded Anny (:func:`load_anny` by default).
        steps: Adam steps (~60 ms each on one CPU thread).
    """
    model = load_anny() if model is None else model
    idx = _bone_index(model)
    V = torch.as_tensor(source.template_vertices, dtype=torch.float32)
    ours = _skeleton_measures(
        torch.as_tensor(source.template_joints, dtype=torch.float32), V[:, 1].min(), SMPLX_JOINT_NAMES.index
    )
    stature = V[:, 1].max() - V[:, 1].min()
    names = [f"{a}-{b}" for a, b in FIT_SEGMENTS] + [f"{j} height" for j in FIT_HEIGHTS]
    logits = torch.zeros(len(PHENOTYPES), requires_grad=True)
    opt = Adam([logits], lr=0.05)

    def measure(phen: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        verts, _, heads = _rest(model, phen)
        sole = verts[:, 1].min()
        return _skeleton_measures(heads, sole, lambda name: idx[JOINT_BONES[name]]), verts[:, 1].max() - sole

    for _ in range(steps):
        opt.zero_grad()
        got, height = measure(torch.sigmoid(logits))
        loss = ((got - ours) ** 2).sum() + 2.0 * (height - stature) ** 2
        loss.backward()
        opt.step()
    with torch.no_grad():
        phen = torch.sigmoid(logits)
        got, height = measure(phen)
    return AnnyFit(
        phenotypes={k: float(v) for k, v in zip(PHENOTYPES, phen, strict=True)},
        stature_m=(float(stature), float(height)),
        residual_mm={n: 1000.0 * float(g - o) for n, g, o in zip(names, got, ours, strict=True)},
    )


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction ``a`` onto direction ``b`` (3x3)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        ortho = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return rotations.rotvec_to_rotmat(torch.as_tensor(np.pi * ortho / np.linalg.norm(ortho))).numpy()
    return rotations.rotvec_to_rotmat(torch.as_tensor(axis / s * np.arctan2(s, c))).numpy()


class AnnyRetarget:
    """Anny, fitted to ``source``'s size, posed by our SMPL-X parameters (see the module docstring).

    Attributes:
        fit: the shape fit (:class:`AnnyFit`).
        alignment: ``(55, 3, 3)`` rest alignment ``C_j`` per SMPL-X joint (canonical frame).
        tpose_vertices: ``(V, 3)`` Anny in our T-pose, SMPL-X canonical frame (y up), root at our pelvis.
        tpose_joints: ``(55, 3)`` the heads of ``JOINT_BONES`` in that pose (jaw/eyes: the head).
        phenotype_parameters: ``(1, 6)`` float32 the fitted :data:`PHENOTYPES`, as Anny's forward takes them.
        root: ``"shoulders"`` or ``"pelvis"`` (:data:`ROOT_ALIGNS`); ``delta``: ``(3,)`` Anny's root head
            from our pelvis joint in our T-pose, canonical frame, metres.
        regions: hand, sole and collision vertex sets of Anny (:func:`favor.body.regions.compute_regions`
            on its T-pose, skin weights summed per driving SMPL-X joint).
    """

    def __init__(
        self,
        source: BodyModel,
        *,
        phenotypes: dict[str, float] | None = None,
        fit_steps: int = 150,
        root: RootAlign = "shoulders",
    ) -> None:
        from favor.body.regions import compute_regions

        if root not in ROOT_ALIGNS:
            raise ValueError(f"root must be one of {list(ROOT_ALIGNS)}, got {root!r}")
        self.root = root
        self.model = load_anny()
        self.source = source
        if phenotypes is None:
            self.fit = fit_anny_shape(source, self.model, steps=fit_steps)
        else:
            unknown = set(phenotypes) - set(PHENOTYPES)
            if unknown:
                raise ValueError(f"unknown Anny phenotypes {sorted(unknown)}; valid: {list(PHENOTYPES)}")
            self.fit = AnnyFit({k: float(phenotypes.get(k, 0.5)) for k in PHENOTYPES}, (0.0, 0.0), {})
        self.phenotype_parameters = torch.tensor([[self.fit.phenotypes[k] for k in PHENOTYPES]], dtype=torch.float32)
        idx = self._bone = _bone_index(self.model)
        missing = [b for b in self.model.bone_labels if b not in BONE_DRIVER]
        if missing:
            raise _unavailable(f"Anny's rig has bones the joint map does not drive: {missing}")
        with torch.no_grad():
            _, rot, heads = (t.double().numpy() for t in _rest(self.model, self.phenotype_parameters[0]))
        self.rest_rotations = rot  # (K, 3, 3) Anny rest bone orientations, SMPL-X canonical frame
        self._driver = torch.as_tensor([SMPLX_JOINT_NAMES.index(BONE_DRIVER[b]) for b in self.model.bone_labels])
        J = np.asarray(source.template_joints, dtype=np.float64)
        head = {j: heads[idx[b]] for j, b in JOINT_BONES.items()}
        C = np.tile(np.eye(3), (len(SMPLX_JOINT_NAMES), 1, 1))
        for j, name in enumerate(SMPLX_JOINT_NAMES):
            parent = SMPLX_PARENTS[j]
            C[j] = C[parent] if parent >= 0 else np.eye(3)
            child = SEGMENT_CHILD.get(name)
            if child is not None:
                k = SMPLX_JOINT_NAMES.index(child)
                C[j] = _swing(C[j] @ (head[child] - head[name]), J[k] - J[j]) @ C[j]
            if name.endswith("_wrist"):
                C[j] = self._palm_twist(name.split("_")[0], C[j], head, J) @ C[j]
        self.alignment = C
        self._align = torch.as_tensor(C[self._driver.numpy()] @ rot, dtype=torch.float32)  # (K, 3, 3) C_j R_c
        tpose = self.pose_parameters(torch.eye(3, dtype=torch.float32).expand(1, 55, 3, 3), torch.zeros(1, 3))
        out = self.model(pose_parameters=tpose, phenotype_kwargs=self.phenotype_parameters)
        tv = out["vertices"][0].double().numpy()
        bone_heads = out["bone_poses"][0, :, :3, 3].double().numpy()
        tj = np.stack([bone_heads[idx[JOINT_BONES.get(n, "head")]] for n in SMPLX_JOINT_NAMES])
        # root offset from our pelvis, fixed in the T-pose: vertically the soles on ours, forwards see `root`
        sole_ours = float(np.asarray(source.template_vertices)[source.regions.soles, 1].min())
        regions = compute_regions(tv, tj, self._joint_weights())
        self.delta = np.array([0.0, sole_ours - J[0, 1] - float(tv[regions.soles, 1].min()), 0.0])
        if root == "shoulders":  # forward offset: Anny's shoulder line over ours (the trunks' proportions differ)
            sh = [SMPLX_JOINT_NAMES.index(f"{s}_shoulder") for s in ("left", "right")]
            self.delta[2] = float(J[sh, 2].mean() - J[0, 2] - tj[sh, 2].mean())
        self.tpose_vertices = tv + J[0] + self.delta
        self.tpose_joints = tj + J[0] + self.delta
        self.regions: BodyRegions = regions
        self.faces = np.asarray(self.model.faces, dtype=np.int64)

    # calibration helpers ------------------------------------------------------------------------

    def _palm_twist(self, side: str, C: np.ndarray, head: dict[str, np.ndarray], J: np.ndarray) -> np.ndarray:
        """Twist about our hand axis that turns Anny's knuckle row (index -> pinky) onto ours."""
        n = SMPLX_JOINT_NAMES.index
        axis = J[n(f"{side}_middle1")] - J[n(f"{side}_wrist")]
        axis = axis / np.linalg.norm(axis)

        def flat(v: np.ndarray) -> np.ndarray:
            v = v - axis * (v @ axis)
            return v / np.linalg.norm(v)

        ours = flat(J[n(f"{side}_index1")] - J[n(f"{side}_pinky1")])
        theirs = flat(C @ (head[f"{side}_index1"] - head[f"{side}_pinky1"]))
        angle = np.arctan2(np.cross(theirs, ours) @ axis, theirs @ ours)
        return rotations.rotvec_to_rotmat(torch.as_tensor(axis * angle)).numpy()

    def _joint_weights(self) -> np.ndarray:
        """``(V, 55)`` Anny's skin weights summed per driving SMPL-X joint."""
        w = self.model.vertex_bone_weights.double().numpy()
        b = self.model.vertex_bone_indices.long().numpy()
        joint = self._driver.numpy()[b]
        out = np.zeros((w.shape[0], len(SMPLX_JOINT_NAMES)))
        np.add.at(out, (np.repeat(np.arange(w.shape[0]), w.shape[1]), joint.ravel()), w.ravel())
        return out

    def pose_parameters(self, G: torch.Tensor, root: torch.Tensor) -> torch.Tensor:
        """Anny's ``(B, K, 4, 4)`` world-orient pose parameters: bone ``c`` gets ``G_j C_j R_c``, root head ``root``.

        Args:
            G: ``(B, 55, 3, 3)`` our joints' world rotations relative to their T-pose (``joint_rotmats``).
            root: ``(B, 3)`` world position of Anny's root head, metres.
        """
        batch = G.shape[0]
        D = torch.zeros(batch, len(self._driver), 4, 4, dtype=torch.float32)
        D[:, :, :3, :3] = G[:, self._driver].float() @ self._align
        D[:, :, 3, 3] = 1.0
        D[:, 0, :3, 3] = root.float()
        return D

    # posing -------------------------------------------------------------------------------------

    def pose_source(self, params: BodyParams) -> tuple[torch.Tensor, torch.Tensor]:
        """``(G (B, 55, 3, 3), root (B, 3))``: our joints' rotations and Anny's root position for ``params``."""
        with torch.no_grad():
            out = self.source(params.to(torch.float32))
        G = out.joint_rotmats
        delta = torch.as_tensor(self.delta, dtype=G.dtype)
        return G, out.joints[:, 0] + (G[:, 0] @ delta[:, None])[..., 0]

    def vertices(self, params: BodyParams, *, chunk: int = 32) -> torch.Tensor:
        """``(B, 13718, 3)`` float32 Anny vertices for our SMPL-X ``params`` (their frame: z-up world for motions)."""
        return self.forward(params, chunk=chunk)[0]

    def forward(self, params: BodyParams, *, chunk: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
        """Anny posed by ``params``: ``vertices (B, 13718, 3)`` and ``joints (B, 55, 3)`` (heads of ``JOINT_BONES``)."""
        rows = torch.as_tensor([self._bone[JOINT_BONES.get(n, "head")] for n in SMPLX_JOINT_NAMES])
        verts, joints = [], []
        with torch.no_grad():
            for start in range(0, params.batch_size, chunk):
                G, root = self.pose_source(params.index(slice(start, start + chunk)))
                out = self.model(
                    pose_parameters=self.pose_parameters(G, root), phenotype_kwargs=self.phenotype_parameters
                )
                verts.append(out["vertices"])
                joints.append(out["bone_poses"][:, rows, :3, 3])
        return torch.cat(verts), torch.cat(joints)

    def bone_rotations(self, params: BodyParams) -> torch.Tensor:
        """``(B, K, 3, 3)`` Anny's posed bone orientations for ``params`` (for tests and inspection)."""
        with torch.no_grad():
            G, root = self.pose_source(params)
            out = self.model(pose_parameters=self.pose_parameters(G, root), phenotype_kwargs=self.phenotype_parameters)
        return out["bone_poses"][..., :3, :3]
