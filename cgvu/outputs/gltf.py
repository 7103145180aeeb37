"""Animated glTF 2.0 binary (GLB) of a BVH motion, for web viewers (three.js, Babylon, the app's
``gr.Model3D``), game engines (Unity glTFast, Unreal) and Blender.

What a file holds (built with pygltflib; every number computed here, vectorised over frames):

* **Nodes**: one per BVH joint, named as in the BVH and in its hierarchy; each joint's rest
  translation is its OFFSET (the root's: its first frame's position), its rest rotation the
  identity (the BVH rest pose). End Sites are no nodes: they only end the last bones' geometry.
* **Skin**: every joint, with inverse bind matrices of that rest pose; the skeleton root is the
  BVH root.
* **Mesh**: one octahedral bone per parent -> child segment (and joint -> End Site), each skinned
  rigidly to the joint it hangs from (``JOINTS_0``/``WEIGHTS_0``), with flat normals, so that any
  viewer shows the figure as it moves.
* **Animation**: one, holding the whole motion at the BVH's frame rate: keyframes at exactly
  ``frame / fps`` seconds (one shared input accessor), LINEAR samplers, every joint's local
  rotation as a unit quaternion (x, y, z, w; neighbouring frames on the same hemisphere) and the
  root's translation.
* **Units and axes**: metres, +Y up, as the glTF spec says. The length unit of a BVH is guessed
  from the rest-pose height (under 5 units tall: metres; under 500: centimetres, as in SeG and
  GENEA; otherwise millimetres). The up axis is the rest pose's hips -> neck direction
  (``cgvu.retarget``) snapped to the nearest axis; a Y-up BVH keeps its axes exactly, a Z-up rig
  is turned as Blender turns it ((x, y, z) -> (x, z, -y)). Both are written into the asset's
  ``extras``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib as g

from cgvu.bvh import POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton

BONE_COLOUR = (0.30, 0.45, 0.80, 1.0)  # a mid blue that reads on white and on dark backgrounds
_RING_AT = 0.2  # the octahedron's widest point, as a share of the bone from its start
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963  # bufferView targets
_FLOAT, _UNSIGNED_BYTE, _UNSIGNED_SHORT = 5126, 5121, 5123  # accessor component types


@dataclass(frozen=True)
class Frame:
    """How a skeleton's world maps to glTF's: ``metres`` per file unit and the rotation ``to_y_up``
    (3, 3) applied to every position and conjugated onto every rotation."""

    metres: float
    to_y_up: np.ndarray
    up_axis: str  # the file's up axis, e.g. "+Y" or "+Z"


def _rest(sk: Skeleton) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
    """Rest-pose joint positions (J, 3) in file units (root at its OFFSET) and the End Sites
    [(joint, position)]."""
    pos = np.zeros((sk.n_joints, 3))
    for j, p in enumerate(sk.parents):
        pos[j] = sk.offsets[j] if p < 0 else pos[p] + sk.offsets[j]
    return pos, [(j, pos[j] + e) for j, e in enumerate(sk.end_sites) if e is not None]


def scene_frame(sk: Skeleton) -> Frame:
    """The length unit and up axis of ``sk`` (module docstring)."""
    pos, ends = _rest(sk)
    up = _up_axis(sk, pos)
    axis = int(np.argmax(np.abs(up)))
    snapped = np.zeros(3)
    snapped[axis] = np.sign(up[axis])
    from cgvu.retarget import rotation_between

    to_y_up = np.rint(rotation_between(snapped, np.array([0.0, 1.0, 0.0])))  # axis-aligned: exact 0 / +-1
    everything = np.concatenate([pos, [e for _, e in ends]]) if ends else pos
    height = float(np.ptp(everything @ snapped)) if len(everything) > 1 else 0.0
    metres = 1.0 if height < 5 else 0.01 if height < 500 else 0.001
    return Frame(metres, to_y_up, ("+" if snapped[axis] > 0 else "-") + "XYZ"[axis])


def _up_axis(sk: Skeleton, rest: np.ndarray) -> np.ndarray:
    """The rest pose's up direction: hips -> neck of a humanoid (cgvu.retarget's mapping), else +Y,
    the BVH convention."""
    from cgvu.retarget import RetargetError, body_frame, map_joints

    try:
        return body_frame(map_joints(sk, source="the skeleton"))[:, 1]
    except (RetargetError, KeyError, ValueError):
        return np.array([0.0, 1.0, 0.0])


def _quaternions(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Root positions (T, 3) in file units (position channels, zero where absent) and every joint's
    local rotation (J, T, 4) as quaternions (x, y, z, w), straight from the Euler channels
    (:func:`euler_quaternions`)."""
    sk, T = motion.skeleton, motion.n_frames
    quats = np.zeros((sk.n_joints, T, 4))
    quats[..., 3] = 1.0
    root = np.zeros((T, 3))
    for j, (sl, chans) in enumerate(zip(sk.channel_slices(), sk.channels)):
        cols = [sl.start + k for k, c in enumerate(chans) if c in ROTATION_CHANNELS]
        if len(cols) == 3:
            quats[j] = euler_quaternions(motion.values[:, cols], sk.rotation_order(j))
        elif cols:
            raise ValueError(f"joint {sk.names[j]!r} has {len(cols)} rotation channels; need 0 or 3")
        if j == 0:
            for k, c in enumerate(chans):
                if c in POSITION_CHANNELS:
                    root[:, POSITION_CHANNELS.index(c)] = motion.values[:, sl.start + k]
    return root, quats


def euler_quaternions(degrees: np.ndarray, order: str) -> np.ndarray:
    """(..., 3) intrinsic Euler angles in degrees, BVH channel ``order`` (``"ZXY"``: R = Rz Rx Ry, as
    cgvu.rotations) -> (..., 4) unit quaternions (x, y, z, w): the product of the three elementary
    turns, element by element (about 10x faster than scipy's general conversion)."""
    half = np.deg2rad(np.asarray(degrees, dtype=np.float64)) / 2
    q = None
    for k, axis in enumerate(order):
        e = np.zeros(half.shape[:-1] + (4,))
        e[..., "XYZ".index(axis)] = np.sin(half[..., k])
        e[..., 3] = np.cos(half[..., k])
        q = e if q is None else _multiply(q, e)
    return q


def _multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) quaternions (x, y, z, w): the turn ``b`` then ``a`` (a @ b as matrices)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def _same_hemisphere(q: np.ndarray) -> np.ndarray:
    """(J, T, 4) -> the same rotations, each frame's quaternion on the side of the previous one's
    (a flip between two frames would make a LINEAR sampler turn the long way round)."""
    dots = np.sum(q[:, 1:] * q[:, :-1], axis=-1)
    flips = np.concatenate([np.ones((q.shape[0], 1)), np.where(dots < 0, -1.0, 1.0)], axis=1)
    return q * np.cumprod(flips, axis=1)[..., None]


def _bones(starts: np.ndarray, ends: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Octahedral bones from ``starts`` to ``ends`` (B, 3), metres, glTF axes -> positions (B*24, 3),
    flat normals (B*24, 3) and each vertex's joint (B*24,): 8 triangles a bone, wound outwards."""
    d = ends - starts
    length = np.linalg.norm(d, axis=-1)
    d = d / length[:, None]
    helper = np.where((np.abs(d[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    v = np.cross(d, u)
    width = np.clip(0.1 * length, 0.004, 0.025)[:, None]
    centre = starts + _RING_AT * (ends - starts)
    ring = np.stack([centre + width * u, centre + width * v, centre - width * u, centre - width * v], axis=1)  # (B, 4, 3)
    nxt = np.roll(ring, -1, axis=1)
    tip_a = np.broadcast_to(starts[:, None], ring.shape)
    tip_b = np.broadcast_to(ends[:, None], ring.shape)
    tris = np.concatenate([np.stack([tip_a, nxt, ring], axis=2), np.stack([tip_b, ring, nxt], axis=2)], axis=1)  # (B, 8, 3, 3)
    normal = np.cross(tris[:, :, 1] - tris[:, :, 0], tris[:, :, 2] - tris[:, :, 0])
    outward = np.sum(normal * (tris.mean(axis=2) - centre[:, None]), axis=-1) >= 0
    tris = np.where(outward[..., None, None], tris, tris[:, :, ::-1])  # wind every face outwards (counter-clockwise)
    normal = np.where(outward[..., None], normal, -normal)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    B = len(starts)
    return tris.reshape(B * 24, 3), np.repeat(normal, 3, axis=1).reshape(B * 24, 3), np.repeat(joints, 24)


class _Blob:
    """The GLB's one binary buffer: buffer views appended 4-byte aligned, and the accessors on them."""

    def __init__(self):
        self.parts: list[bytes] = []
        self.size = 0
        self.views: list[g.BufferView] = []
        self.accessors: list[g.Accessor] = []

    def view(self, data: np.ndarray, target: int | None = None) -> int:
        """Append ``data``'s bytes as a buffer view (4-byte aligned); returns the view's index."""
        raw = np.ascontiguousarray(data).tobytes()
        self.views.append(g.BufferView(buffer=0, byteOffset=self.size, byteLength=len(raw), target=target))
        pad = -len(raw) % 4
        self.parts.append(raw + b"\0" * pad)
        self.size += len(raw) + pad
        return len(self.views) - 1

    def accessor(self, data: np.ndarray, kind: str, target: int | None = None, bounds: bool = False, **extra) -> int:
        """An accessor on a new view of ``data`` (its min and max with ``bounds``); its index."""
        ctype = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint8): _UNSIGNED_BYTE, np.dtype(np.uint16): _UNSIGNED_SHORT}
        acc = g.Accessor(bufferView=self.view(data, target), componentType=ctype[data.dtype], count=len(data), type=kind, **extra)
        if bounds:
            flat = data.reshape(len(data), -1)
            acc.min, acc.max = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        """The binary buffer: every view's bytes and padding, in order."""
        return b"".join(self.parts)


def gltf_document(motion: Motion, name: str = "motion", frame: Frame | None = None) -> g.GLTF2:
    """The glTF document of ``motion`` (module docstring), its binary buffer attached."""
    sk, T, J = motion.skeleton, motion.n_frames, motion.skeleton.n_joints
    if T < 1:
        raise ValueError("a motion with no frames has no animation to write")
    frame = frame or scene_frame(sk)
    C, s = frame.to_y_up, frame.metres
    fps = _nominal_fps(motion.fps)
    root, quats = _quaternions(motion)
    # the bind pose: the rest pose (no rotation) standing where the first frame's root is, so that a
    # viewer framing the mesh as bound frames the figure where it moves
    rest, ends = _rest(sk)
    rest, ends = rest + root[0], [(j, e + root[0]) for j, e in ends]
    rest_m = rest @ C.T * s  # (J, 3) glTF world, metres
    # rotations in the turned frame, C R C^T: a quaternion's axis turns with C, its angle stays
    quats[..., :3] = quats[..., :3] @ C.T
    quats = _same_hemisphere(quats)
    root_m = (root + sk.offsets[0]) @ C.T * s  # the root's translation: its channels plus its OFFSET
    blob = _Blob()
    attributes = _bone_mesh(blob, sk, rest_m, [(j, e @ C.T * s) for j, e in ends])
    # inverse bind matrices: the rest pose has no rotation, so each is a translation by -rest position
    ibm = np.broadcast_to(np.eye(4, dtype=np.float32), (J, 4, 4)).copy()
    ibm[:, 3, :3] = -rest_m  # column-major: the translation is the fourth column, stored last
    ibm_acc = blob.accessor(ibm.reshape(J, 16), "MAT4")
    samplers, channels = _animation(blob, sk, quats, root_m, fps)
    doc = g.GLTF2(
        asset=g.Asset(
            version="2.0",
            generator="cgvu",
            extras={"fps": fps, "frames": T, "source_up_axis": frame.up_axis, "metres_per_source_unit": s},
        ),
        scene=0,
        scenes=[g.Scene(name=name, nodes=[0, J])],
        nodes=_nodes(sk, sk.offsets @ C.T * s, root_m[0], name),
        meshes=[g.Mesh(name=f"{name}_bones", primitives=[g.Primitive(attributes=attributes, material=0)])],
        materials=[
            g.Material(
                name="bone",
                pbrMetallicRoughness=g.PbrMetallicRoughness(
                    baseColorFactor=list(BONE_COLOUR), metallicFactor=0.0, roughnessFactor=0.7
                ),
            )
        ],
        skins=[g.Skin(name=f"{name}_skeleton", joints=list(range(J)), inverseBindMatrices=ibm_acc, skeleton=0)],
        animations=[g.Animation(name=name, samplers=samplers, channels=channels)],
        accessors=blob.accessors,
        bufferViews=blob.views,
        buffers=[g.Buffer(byteLength=blob.size)],
    )
    doc.set_binary_blob(blob.bytes())
    return doc


def _bone_mesh(blob: _Blob, sk, rest_m: np.ndarray, ends_m: list) -> g.Attributes:
    """The bones' mesh in the bind pose (metres): one octahedron per segment, parent -> joint and
    joint -> End Site (zero-length segments have none), skinned rigidly to its joint."""
    J = sk.n_joints
    seg = [(int(p), rest_m[p], rest_m[j]) for j, p in enumerate(sk.parents) if p >= 0]
    seg += [(j, rest_m[j], e) for j, e in ends_m]
    seg = [x for x in seg if np.linalg.norm(x[2] - x[1]) > 1e-6]
    if not seg:
        raise ValueError("the skeleton has no bone of any length to draw")
    pos, nrm, owner = _bones(np.array([x[1] for x in seg]), np.array([x[2] for x in seg]), np.array([x[0] for x in seg]))
    joints0 = np.zeros((len(owner), 4), np.uint8 if J < 256 else np.uint16)
    joints0[:, 0] = owner
    weights0 = np.zeros((len(owner), 4), np.float32)
    weights0[:, 0] = 1.0
    return g.Attributes(
        POSITION=blob.accessor(pos.astype(np.float32), "VEC3", _ARRAY_BUFFER, bounds=True),
        NORMAL=blob.accessor(nrm.astype(np.float32), "VEC3", _ARRAY_BUFFER),
        JOINTS_0=blob.accessor(joints0, "VEC4", _ARRAY_BUFFER),
        WEIGHTS_0=blob.accessor(weights0, "VEC4", _ARRAY_BUFFER),
    )


def _animation(blob: _Blob, sk, quats: np.ndarray, root_m: np.ndarray, fps: float) -> tuple[list, list]:
    """(samplers, channels): one input of exact frame times, one rotation sampler per joint over
    quats (J, T, 4), and the root's translation root_m (T, 3) when the root has position channels."""
    J, T = quats.shape[:2]
    t_acc = blob.accessor((np.arange(T) / fps).astype(np.float32), "SCALAR", bounds=True)
    rot_view = blob.view(quats.astype(np.float32))  # (J, T, 4): joint j's keys are one run of T
    samplers, channels = [], []
    for j in range(J):
        blob.accessors.append(g.Accessor(bufferView=rot_view, byteOffset=j * T * 16, componentType=_FLOAT, count=T, type="VEC4"))
        samplers.append(g.AnimationSampler(input=t_acc, output=len(blob.accessors) - 1, interpolation="LINEAR"))
        channels.append(g.AnimationChannel(sampler=j, target=g.AnimationChannelTarget(node=j, path="rotation")))
    if any(c in POSITION_CHANNELS for c in sk.channels[0]):
        out = blob.accessor(root_m.astype(np.float32), "VEC3")
        samplers.append(g.AnimationSampler(input=t_acc, output=out, interpolation="LINEAR"))
        channels.append(
            g.AnimationChannel(sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=0, path="translation"))
        )
    return samplers, channels


def _nodes(sk, offsets_m: np.ndarray, root_at: np.ndarray, name: str) -> list[g.Node]:
    """One node per joint, named and nested as in the BVH (the root at its bind position), then the
    node holding the skinned bone mesh."""
    J = sk.n_joints
    children: list[list[int]] = [[] for _ in range(J)]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[int(p)].append(j)
    nodes = [g.Node(name=sk.names[j], translation=offsets_m[j].tolist(), children=children[j] or []) for j in range(J)]
    nodes[0].translation = root_at.tolist()
    nodes.append(g.Node(name=f"{name}_bones", mesh=0, skin=0))
    return nodes


def _nominal_fps(fps: float) -> float:
    """The frame rate as the user asked for it: 1 / 0.033333 s is 30 fps (cgvu.skeleton's rule)."""
    from cgvu.skeleton import _nominal_fps as nominal

    f = nominal(fps)
    return int(f) if float(f).is_integer() else f


def glb_bytes(motion: Motion, name: str = "motion", frame: Frame | None = None) -> bytes:
    """The GLB file of ``motion`` as bytes."""
    return b"".join(gltf_document(motion, name, frame).save_to_bytes())


def write_glb(motion: Motion, path: str | os.PathLike, name: str | None = None, frame: Frame | None = None) -> Path:
    """Write ``motion`` as an animated GLB at ``path`` (the animation named ``name``, default the
    file's stem); ``frame`` (:func:`scene_frame` of the motion's skeleton) may be passed when many
    motions share a skeleton."""
    path = Path(path)
    path.write_bytes(glb_bytes(motion, name or path.stem, frame))
    return path


__all__ = ["Frame", "euler_quaternions", "glb_bytes", "gltf_document", "scene_frame", "write_glb"]
