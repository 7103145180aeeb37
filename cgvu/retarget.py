"""Retargeting: motion on the model's skeleton -> the same motion on a user's humanoid BVH rig.

Joint mapping. Each skeleton's joints are mapped to canonical body parts (``PARTS``: hips, neck,
head, clavicles, upper arms, forearms, hands, fingers, thighs, shins, feet, toes); the spine is the
hierarchy path between the hips and the neck, whatever its joints are called. A name can mean
different bones in two conventions (SeG's ``RightShoulder`` is the upper arm, GENEA 2020's the
clavicle), so the convention is recognised from the whole set of names and the hierarchy: every
known convention (``CONVENTIONS``: SeG; the "standard" family of GENEA 2020 / Trinity, Mixamo,
CMU and BEAT, with any ``prefix:`` namespace; GENEA 2022/2023's ``b_`` names) is tried, and the
one that finds the most parts with consistent ancestry wins. A JSON file ({part: joint name},
``null`` to leave a part out) overrides or completes the mapping. Joints without a part (twist
joints, ``p_`` helpers, face joints, extra spine joints) stay at their rest rotation.
A rig whose essential parts (``ESSENTIAL``) cannot be found is refused with their names.

The method (decisions; the rest pose of a BVH skeleton is its OFFSETs with every rotation zero):
1. Body frames. For each skeleton, up = rest direction hips -> neck, right = rest direction left
   -> right upper arm (made orthogonal to up), forward = right x up. ``M`` = B_target B_source^T
   maps source world directions to target world directions (handles other forward and up axes,
   Z-up rigs, mirrored axes).
2. Rotations. Each mapped target joint first takes its source joint's global rotation, carried
   into the target frame (M G_s(t) M^T: the same turn from the rest pose). Then, where the joint
   aims at a mapped child (upper arm -> forearm, spine -> neck, finger -> next finger joint ...),
   the smallest extra rotation makes the target bone point where the source bone points, in the
   body frame. So a T-pose source drives an A-pose rig correctly: what must match is the
   direction of each limb (elbow flexion, upper-arm elevation, head and torso lean), not the
   joint angles. Local rotations follow as G_parent^T G_joint; unmapped joints keep identity.
3. Root. The hips move as the source hips do relative to the source's floor, scaled by the ratio
   of the hips' rest heights above the feet (leg length), in the target frame; the target's floor
   is the plane through its origin perpendicular to its up axis, so the feet stand on it.
All of it is vectorised over frames; the loops run over joints only.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgvu.bvh import Skeleton
from cgvu.errors import UserError
from cgvu.skeleton import forward_kinematics

SIDES = ("l", "r")
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
PARTS: tuple[str, ...] = (
    ("hips", "neck", "head")
    + tuple(f"{s}_{p}" for s in SIDES for p in ("clavicle", "upper_arm", "forearm", "hand"))
    + tuple(f"{s}_{f}_{k}" for s in SIDES for f in FINGERS for k in (1, 2, 3))
    + tuple(f"{s}_{p}" for s in SIDES for p in ("thigh", "shin", "foot", "toe"))
)
ESSENTIAL = ("hips", "head", "l_upper_arm", "r_upper_arm", "l_forearm", "r_forearm", "l_hand", "r_hand")
# each part's chain order (for "aims at": a part aims at the next mapped part of its chain)
CHAINS: tuple[tuple[str, ...], ...] = tuple(
    [tuple(f"{s}_{p}" for p in ("clavicle", "upper_arm", "forearm", "hand")) for s in SIDES]
    + [(f"{s}_hand", f"{s}_middle_1") for s in SIDES]
    + [tuple(f"{s}_{f}_{k}" for k in (1, 2, 3)) for s in SIDES for f in FINGERS]
    + [tuple(f"{s}_{p}" for p in ("thigh", "shin", "foot", "toe")) for s in SIDES]
    + [("neck", "head")]
)


class RetargetError(UserError, ValueError):
    """A rig that cannot be driven; the message names what is missing and how to fix it."""


# ----------------------------------------------------------------------------------------------
# Conventions: part -> name patterns (matched against the name without namespace, case-insensitive)
# ----------------------------------------------------------------------------------------------
def _side_name(side: str) -> str:
    return "Left" if side == "l" else "Right"


def _seg(part: str) -> list[str]:
    """MOCCA SeG: LeftCollar, LeftShoulder (upper arm), LeftElbow, LeftWrist, LeftFinger0..42,
    LeftHip, LeftKnee, LeftAnkle, LeftToe."""
    fixed = {"hips": ["Hips"], "neck": ["Neck"], "head": ["Head"]}
    if part in fixed:
        return fixed[part]
    side, rest = part.split("_", 1)
    S = _side_name(side)
    simple = {
        "clavicle": "Collar",
        "upper_arm": "Shoulder",
        "forearm": "Elbow",
        "hand": "Wrist",
        "thigh": "Hip",
        "shin": "Knee",
        "foot": "Ankle",
        "toe": "Toe",
    }
    if rest in simple:
        return [S + simple[rest]]
    finger, k = rest.rsplit("_", 1)
    f = FINGERS.index(finger)
    return [f"{S}Finger{f}" + ("" if k == "1" else str(int(k) - 1))]


def _standard(part: str) -> list[str]:
    """GENEA 2020 / Trinity, Mixamo, BEAT, CMU: LeftShoulder (clavicle), LeftArm, LeftForeArm,
    LeftHand, LeftHandIndex1, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase."""
    fixed = {"hips": ["Hips", "Pelvis"], "neck": ["Neck", "Neck1"], "head": ["Head"]}
    if part in fixed:
        return fixed[part]
    side, rest = part.split("_", 1)
    S = _side_name(side)
    simple = {
        "clavicle": ["Shoulder", "Clavicle", "Collar"],
        "upper_arm": ["Arm", "UpperArm"],
        "forearm": ["ForeArm", "LowerArm"],
        "hand": ["Hand"],
        "thigh": ["UpLeg", "UpperLeg", "Thigh"],
        "shin": ["Leg", "LowerLeg", "Shin"],
        "foot": ["Foot"],
        "toe": ["ToeBase", "Toe", "Toes"],
    }
    if rest in simple:
        return [S + n for n in simple[rest]]
    finger, k = rest.rsplit("_", 1)
    F = finger.capitalize()
    return [f"{S}Hand{F}{k}", f"{S}{F}{k}"] + ([f"{S[0]}Thumb"] if finger == "thumb" and k == "1" else [])


def _genea2023(part: str) -> list[str]:
    """GENEA 2022/2023 (Talking With Hands): b_root, b_spine0..3, b_neck0, b_head, b_l_shoulder
    (clavicle), b_l_arm, b_l_forearm, b_l_wrist, b_l_thumb0..3 / b_l_index1..3, b_l_upleg, b_l_leg,
    b_l_foot; ``_twist`` joints, ``p_`` helpers and face joints are left at rest."""
    fixed = {"hips": ["b_root", "b_hips", "b_pelvis"], "neck": ["b_neck0", "b_neck"], "head": ["b_head"]}
    if part in fixed:
        return fixed[part]
    side, rest = part.split("_", 1)
    simple = {
        "clavicle": "shoulder",
        "upper_arm": "arm",
        "forearm": "forearm",
        "hand": "wrist",
        "thigh": "upleg",
        "shin": "leg",
        "foot": "foot",
        "toe": "toe",
    }
    if rest in simple:
        return [f"b_{side}_{simple[rest]}"] + ([f"b_{side}_toe0", f"b_{side}_toes"] if rest == "toe" else [])
    finger, k = rest.rsplit("_", 1)
    if finger == "thumb":  # thumb0 is the carpal: thumb1..3 are the three visible bones
        return [f"b_{side}_thumb{k}"]
    return [f"b_{side}_{finger}{k}"]


CONVENTIONS = {"seg": _seg, "standard": _standard, "genea2023": _genea2023}


def _bare(name: str) -> str:
    """The name without a namespace ("mixamorig:LeftArm", "mixamorig_LeftArm" -> "LeftArm")."""
    name = name.rsplit(":", 1)[-1]
    return re.sub(r"^mixamorig\d*_", "", name)


def _ancestors(sk: Skeleton, j: int) -> set[int]:
    out = set()
    while sk.parents[j] >= 0:
        j = sk.parents[j]
        out.add(j)
    return out


def _match(sk: Skeleton, convention: str) -> dict[str, int]:
    by_name = {}
    for j, n in enumerate(sk.names):
        by_name.setdefault(_bare(n).lower(), j)
    pattern = CONVENTIONS[convention]
    found = {}
    for part in PARTS:
        for cand in pattern(part):
            j = by_name.get(cand.lower())
            if j is not None and j not in found.values():
                found[part] = j
                break
    # ancestry must agree with the body: each part of a chain below the previous one found
    for chain in CHAINS:
        above = None
        for part in chain:
            if part not in found:
                continue
            if above is not None and found[above] not in _ancestors(sk, found[part]):
                del found[part]
                continue
            above = part
    if "hips" in found:
        for part in list(found):
            if part != "hips" and found["hips"] not in _ancestors(sk, found[part]):
                del found[part]
    return found


@dataclass
class Mapping:
    """Canonical part -> joint index for one skeleton, and how it was found."""

    skeleton: Skeleton
    parts: dict[str, int]
    convention: str

    @property
    def spine(self) -> list[int]:
        """Joints strictly between the hips and the neck (or head), root side first."""
        top = self.parts.get("neck", self.parts.get("head"))
        chain, j = [], self.skeleton.parents[top]
        while j >= 0 and j != self.parts["hips"]:
            chain.append(j)
            j = self.skeleton.parents[j]
        return chain[::-1]

    def describe(self) -> dict[str, str]:
        """The mapping as {part: joint name}."""
        return {p: self.skeleton.names[j] for p, j in self.parts.items()}


def map_joints(sk: Skeleton, overrides: dict[str, str | None] | None = None, source: str = "rig") -> Mapping:
    """Recognise ``sk``'s convention and map its joints to ``PARTS`` (module docstring).
    ``overrides``: {part: joint name or None}. Raises RetargetError naming missing essential parts."""
    scored = []
    for conv in CONVENTIONS:
        found = _match(sk, conv)
        scored.append((sum(p in found for p in ESSENTIAL), len(found), conv, found))
    scored.sort(key=lambda s: (s[0], s[1]), reverse=True)
    _, _, conv, parts = scored[0]
    parts = dict(parts)
    names = {n: j for j, n in enumerate(sk.names)}
    for part, name in (overrides or {}).items():
        if part not in PARTS:
            raise RetargetError(f"joint map: unknown part {part!r}; parts are {', '.join(PARTS)}")
        if name is None:
            parts.pop(part, None)
            continue
        if name not in names:
            raise RetargetError(f"joint map: {source} has no joint {name!r} (for {part})")
        parts[part] = names[name]
    missing = [p for p in ESSENTIAL if p not in parts]
    if missing:
        raise RetargetError(
            f"{source}: cannot find the joints for {', '.join(missing)} (looked for SeG, GENEA 2020 / "
            f"Mixamo / CMU / BEAT and GENEA 2023 names); name them in a joint map file "
            f'(--joint-map, JSON {{"{missing[0]}": "YourJointName"}})'
        )
    return Mapping(sk, parts, conv)


def read_joint_map(path: str | os.PathLike) -> dict[str, str | None]:
    """A joint-map JSON file {part: joint name or null}; raises RetargetError when it is missing or malformed."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RetargetError(f"joint map not found: {path}") from None
    except json.JSONDecodeError as e:
        raise RetargetError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and (v is None or isinstance(v, str)) for k, v in data.items()):
        raise RetargetError(f"{path}: expected a JSON object {{part: joint name or null}}")
    return data


# ----------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3) unit vectors -> (..., 3, 3) the smallest rotation taking a to b (Rodrigues);
    a half turn about an axis perpendicular to a when they are opposite."""
    a, b = _unit(a), _unit(b)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    s = np.linalg.norm(v, axis=-1)
    axis = np.where((s > 1e-9)[..., None], v / np.maximum(s, 1e-12)[..., None], 0.0)
    opposite = (s <= 1e-9) & (c < 0)
    if np.any(opposite):
        helper = np.where((np.abs(a[..., 0]) < 0.9)[..., None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        axis = np.where(opposite[..., None], _unit(np.cross(a, helper)), axis)
    angle = np.arctan2(s, c)
    K = np.zeros(axis.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = axis[..., 2], -axis[..., 1], axis[..., 0]
    sn, cs = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + sn * K + (1 - cs) * (K @ K)


def rest_positions(sk: Skeleton) -> np.ndarray:
    """(J, 3) joint positions in the rest pose (every rotation zero, root channels zero)."""
    return forward_kinematics(sk, np.zeros((1, 3)), np.broadcast_to(np.eye(3), (1, sk.n_joints, 3, 3)))[0]


def body_frame(m: Mapping) -> np.ndarray:
    """(3, 3) columns right, up, forward of the rest pose (module docstring, 1)."""
    p = rest_positions(m.skeleton)
    top = m.parts.get("neck", m.parts["head"])
    up = _unit(p[top] - p[m.parts["hips"]])
    right = p[m.parts["r_upper_arm"]] - p[m.parts["l_upper_arm"]]
    right = _unit(right - np.dot(right, up) * up)
    return np.stack([right, up, np.cross(right, up)], axis=1)


def _arc(points: np.ndarray) -> np.ndarray:
    """(n, 3) chain points -> (n,) cumulative length, 0 at the first and 1 at the last."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=-1)
    c = np.concatenate([[0.0], np.cumsum(seg)])
    return c / max(c[-1], 1e-12)


def _along(points: np.ndarray, c: np.ndarray, a: float) -> np.ndarray:
    """(T, n, 3) chain positions over time, (n,) their rest arc shares -> (T, 3) the point at share a."""
    i = int(np.clip(np.searchsorted(c, a, side="right") - 1, 0, len(c) - 2))
    f = (a - c[i]) / max(c[i + 1] - c[i], 1e-12)
    return points[:, i] + f * (points[:, i + 1] - points[:, i])


def _global(sk: Skeleton, rot: np.ndarray) -> np.ndarray:
    """(T, J, 3, 3) local -> global rotations."""
    glob = np.empty_like(rot)
    for j, p in enumerate(sk.parents):
        glob[:, j] = rot[:, j] if p < 0 else glob[:, p] @ rot[:, j]
    return glob


def _hips_height(m: Mapping, up: np.ndarray) -> float:
    """Rest height of the hips above the lowest foot/toe joint (the leg length along up)."""
    p = rest_positions(m.skeleton)
    feet = [m.parts[k] for k in ("l_foot", "r_foot", "l_toe", "r_toe", "l_shin", "r_shin") if k in m.parts]
    if not feet:  # no legs: half the hips-to-head height stands in
        return 0.5 * float(np.dot(p[m.parts["head"]] - p[m.parts["hips"]], up))
    return float(max(np.dot(p[m.parts["hips"]] - p[f], up) for f in feet))


class Retargeter:
    """Drives ``target`` with motion of ``source`` (both Skeletons); see the module docstring."""

    def __init__(
        self,
        source: Skeleton,
        target: Skeleton,
        joint_map: dict | None = None,
        source_floor: np.ndarray | None = None,
        target_name: str = "rig",
    ):
        self.src = map_joints(source, source="the model's skeleton")
        self.tgt = map_joints(target, joint_map, source=target_name)
        self.source, self.target, self.target_name = source, target, target_name
        Bs, Bt = body_frame(self.src), body_frame(self.tgt)
        self.M = Bt @ Bs.T  # source world -> target world
        self.up_s, self.up_t = Bs[:, 1], Bt[:, 1]
        self.scale = _hips_height(self.tgt, self.up_t) / max(_hips_height(self.src, self.up_s), 1e-9)
        self.source_floor = source_floor  # a point on the source's floor (world), set by ``fit_floor``
        self.rest_t = rest_positions(target)
        p = self.src.parts
        self.chain_s = [p["hips"], *self.src.spine, p.get("neck", p["head"])]  # the source spine
        self.shares_s = _arc(rest_positions(source)[self.chain_s])
        self.pairs = self._pairs()

    def _pairs(self) -> list[tuple[int, int, int | None, int | None, tuple[float, float] | None]]:
        """(target joint, source joint whose turn it takes, target joint it aims at, source joint it
        aims at, spine shares) for every driven joint, in target hierarchy order. A limb aims along
        its source bone; a target spine joint, whose bone spans the share a0..a1 of the target
        spine's rest length (hips to neck), along the source spine between the same shares, and
        takes the turn of the source spine joint below share a0."""
        src_parts, tgt_parts = self.src.parts, self.tgt.parts
        drive: dict[int, tuple] = {}
        for part, tj in tgt_parts.items():
            if part in src_parts:
                aim = self._aim(part, src_parts, tgt_parts)
                drive[tj] = (src_parts[part], tgt_parts.get(aim), src_parts.get(aim), None)
        chain_t = [tgt_parts["hips"], *self.tgt.spine, tgt_parts.get("neck", tgt_parts["head"])]
        shares_t = _arc(self.rest_t[chain_t])
        for k in range(1, len(chain_t) - 1):
            a0, a1 = shares_t[k], shares_t[k + 1]
            i = int(np.clip(np.searchsorted(self.shares_s, a0, side="right") - 1, 0, len(self.chain_s) - 2))
            drive[chain_t[k]] = (self.chain_s[i], chain_t[k + 1], None, (a0, a1))
        drive[tgt_parts["hips"]] = (src_parts["hips"], None, None, None)  # turns as a whole; its children aim
        return [(j, *drive[j]) for j in range(self.target.n_joints) if j in drive]

    @staticmethod
    def _aim(part: str, src_parts: dict, tgt_parts: dict) -> str | None:
        """The part ``part`` aims at: the next part after it, in any chain, mapped in both skeletons
        (the hand, last of the arm chain, aims at the middle finger)."""
        for chain in CHAINS:
            if part in chain[:-1]:
                for nxt in chain[chain.index(part) + 1 :]:
                    if nxt in src_parts and nxt in tgt_parts:
                        return nxt
        return None

    def fit_floor(self, root_mean: np.ndarray) -> None:
        """The source floor from its mean root position: the hips' rest height below it."""
        p = rest_positions(self.source)
        hips = np.asarray(root_mean, dtype=np.float64) + p[self.src.parts["hips"]]
        self.source_floor = hips - _hips_height(self.src, self.up_s) * self.up_s

    def __call__(self, root: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Source root (T, 3) and local rotations (T, Js, 3, 3) -> target root channels (T, 3) and
        local rotations (T, Jt, 3, 3)."""
        root, rot = np.asarray(root, dtype=np.float64), np.asarray(rot, dtype=np.float64)
        T = rot.shape[0]
        M = self.M
        Gs = _global(self.source, rot)
        ps = forward_kinematics(self.source, root, rot)
        pt_rest = self.rest_t
        Gt = np.broadcast_to(np.eye(3), (T, self.target.n_joints, 3, 3)).copy()
        driven = np.zeros(self.target.n_joints, bool)
        for tj, sj, t_aim, s_aim, shares in self.pairs:
            G = M @ Gs[:, sj] @ M.T  # the source's turn from rest, in the target frame
            want = None
            if shares is not None:  # a spine joint (see _pairs)
                chain = ps[:, self.chain_s]
                want = (_along(chain, self.shares_s, shares[1]) - _along(chain, self.shares_s, shares[0])) @ M.T
            elif t_aim is not None and s_aim is not None:
                want = (ps[:, s_aim] - ps[:, sj]) @ M.T  # (T, 3) source bone direction, target frame
            if want is not None:
                rest_dir = pt_rest[t_aim] - pt_rest[tj]
                if np.linalg.norm(rest_dir) > 1e-9 and np.all(np.linalg.norm(want, axis=-1) > 1e-9):
                    G = rotation_between(G @ rest_dir, want) @ G
            Gt[:, tj] = G
            driven[tj] = True
        # undriven joints keep their rest rotation relative to their parent
        for j, p in enumerate(self.target.parents):
            if not driven[j] and p >= 0:
                Gt[:, j] = Gt[:, p]
        local = np.empty_like(Gt)
        for j, p in enumerate(self.target.parents):
            local[:, j] = Gt[:, j] if p < 0 else np.swapaxes(Gt[:, p], -1, -2) @ Gt[:, j]
        # root: hips relative to the source floor, scaled by leg length, onto the target floor
        floor = self.source_floor if self.source_floor is not None else np.zeros(3)
        hips_s = ps[:, self.src.parts["hips"]]
        hips_t = ((hips_s - floor) @ M.T) * self.scale  # target floor through its origin
        root_t = hips_t - pt_rest[self.tgt.parts["hips"]]
        return root_t, local
