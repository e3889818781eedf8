"""A second, independent reading of exported GLB files (pygltflib + numpy), for the export tests.

Evaluates the glTF skeleton itself: every node's local TRS at a keyframe (from the animation's
sampler outputs, or the node's own TRS where no channel targets it), world matrices down the node
tree, and linear blend skinning with the file's inverse bind matrices — what a glTF player does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pygltflib as gl

_COMPONENTS = {
    gl.FLOAT: np.float32,
    gl.UNSIGNED_BYTE: np.uint8,
    gl.UNSIGNED_SHORT: np.uint16,
    gl.UNSIGNED_INT: np.uint32,
}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass
class Glb:
    gltf: gl.GLTF2
    blob: bytes

    @classmethod
    def load(cls, data: bytes) -> Glb:
        gltf = gl.GLTF2.load_from_bytes(data)
        return cls(gltf, gltf.binary_blob())

    def array(self, index: int) -> np.ndarray:
        acc = self.gltf.accessors[index]
        view = self.gltf.bufferViews[acc.bufferView]
        dtype = _COMPONENTS[acc.componentType]
        width = _WIDTH[acc.type]
        start = view.byteOffset + (acc.byteOffset or 0)
        flat = np.frombuffer(self.blob, dtype=dtype, count=acc.count * width, offset=start)
        return flat.reshape(acc.count, width) if width > 1 else flat.copy()

    def node_index(self, name: str) -> int:
        return next(i for i, n in enumerate(self.gltf.nodes) if n.name == name)

    def duration(self) -> float:
        anim = self.gltf.animations[0]
        return max(float(self.gltf.accessors[s.input].max[0]) for s in anim.samplers)

    def local_matrices(self, frame: int) -> list[np.ndarray]:
        """``(4, 4)`` local matrix of every node at keyframe ``frame``."""
        trs = []
        for node in self.gltf.nodes:
            trs.append(
                {
                    "translation": np.asarray(node.translation or [0, 0, 0], float),
                    "rotation": np.asarray(node.rotation or [0, 0, 0, 1], float),
                    "scale": np.asarray(node.scale or [1, 1, 1], float),
                }
            )
        anim = self.gltf.animations[0]
        for ch in anim.channels:
            sampler = anim.samplers[ch.sampler]
            trs[ch.target.node][ch.target.path] = self.array(sampler.output)[frame].astype(float)
        out = []
        for t in trs:
            m = np.eye(4)
            m[:3, :3] = _quat_matrix(t["rotation"]) * t["scale"][None]
            m[:3, 3] = t["translation"]
            out.append(m)
        return out

    def world_matrices(self, frame: int) -> list[np.ndarray]:
        local = self.local_matrices(frame)
        world: list[np.ndarray | None] = [None] * len(local)

        def visit(i: int, parent: np.ndarray) -> None:
            world[i] = parent @ local[i]
            for c in self.gltf.nodes[i].children or []:
                visit(c, world[i])  # type: ignore[arg-type]

        for root in self.gltf.scenes[self.gltf.scene].nodes:
            visit(root, np.eye(4))
        return [w if w is not None else np.eye(4) for w in world]

    def skinned_vertices(self, frame: int) -> np.ndarray:
        """``(V, 3)`` the body mesh skinned at ``frame`` the way glTF defines it."""
        skin = self.gltf.skins[0]
        world = self.world_matrices(frame)
        ibm = self.array(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1).astype(float)
        joint_mats = np.stack([world[n] @ ibm[k] for k, n in enumerate(skin.joints)])
        body = next(n for n in self.gltf.nodes if n.skin is not None)
        prim = self.gltf.meshes[body.mesh].primitives[0]
        v = self.array(prim.attributes.POSITION).astype(float)
        ids = self.array(prim.attributes.JOINTS_0).astype(int)
        w = self.array(prim.attributes.WEIGHTS_0).astype(float)
        mats = np.einsum("vk,vkij->vij", w, joint_mats[ids])
        return np.einsum("vij,vj->vi", mats[:, :3, :3], v) + mats[:, :3, 3]
