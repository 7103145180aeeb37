"""Retargeting onto users' rigs: conventions recognised from the whole set of names, joint maps,
refusals, and the same limb directions in the character's own body frame on a GENEA 2020 rig, a
Mixamo-named A-pose rig in metres, and a GENEA 2023-style Z-up rig with twist, helper and face
joints (built here). Real SeG motion drives them."""

import json

import numpy as np
import pytest

from cgvu import bvh, paths
from cgvu.retarget import ESSENTIAL, Retargeter, RetargetError, body_frame, map_joints, rotation_between
from cgvu.skeleton import forward_kinematics, motion_to_pose
from tests.elementary import rz


@pytest.fixture(scope="module")
def source(seg_bvh_files):
    m = bvh.read(seg_bvh_files[3])
    root, rot = motion_to_pose(m)
    return m.skeleton, root[::3][:200], rot[::3][:200]  # 20 fps, 10 s


@pytest.fixture(scope="module")
def genea():
    path = paths.genea_format_dir() / "bvhFile.bvh"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return bvh.read(path).skeleton


def bake(
    sk: bvh.Skeleton,
    local: dict[str, np.ndarray],
    scale: float = 1.0,
    world: np.ndarray = np.eye(3),
    rename=lambda n: n,
    channels=None,
) -> bvh.Skeleton:
    """A new rig whose rest pose is ``sk`` posed with ``local`` rotations (by joint name), scaled,
    turned by ``world`` (another up/forward axis), renamed and with other channels."""
    rot = np.broadcast_to(np.eye(3), (sk.n_joints, 3, 3)).copy()
    for n, r in local.items():
        rot[sk.index(n)] = r
    glob = np.empty_like(rot)
    for j, p in enumerate(sk.parents):
        glob[j] = rot[j] if p < 0 else glob[p] @ rot[j]
    offs = np.stack([sk.offsets[j] if p < 0 else glob[p] @ sk.offsets[j] for j, p in enumerate(sk.parents)])
    ends = [None if e is None else glob[j] @ e for j, e in enumerate(sk.end_sites)]
    return bvh.Skeleton(
        [rename(n) for n in sk.names],
        sk.parents.copy(),
        (offs @ world.T) * scale,
        channels or list(sk.channels),
        [None if e is None else world @ e * scale for e in ends],
    )


def genea2023_rig() -> bvh.Skeleton:
    """A GENEA 2022/2023-style rig: body_world root, b_ names, twist joints, a p_ helper, face
    joints, 6 channels (XYZ rotation order) on every joint; built Y-up, then turned Z-up with the
    character facing -Y, in metres."""
    J = []  # (name, parent, offset in cm, Y up, character's left = +x, facing +z)

    def add(name, parent, off):
        J.append((name, parent, np.array(off, float)))

    add("body_world", None, [0, 0, 0])
    add("b_root", "body_world", [0, 95, 0])
    for k, parent in enumerate(["b_root", "b_spine0", "b_spine1", "b_spine2"]):
        add(f"b_spine{k}", parent, [0, 10 if k else 5, 0])
    add("b_neck0", "b_spine3", [0, 14, 1])
    add("b_head", "b_neck0", [0, 10, 1])
    for face, off in (("b_jaw", [0, -3, 6]), ("b_l_eye", [3, 4, 8]), ("b_r_eye", [-3, 4, 8])):
        add(face, "b_head", off)
    for side, sx in (("l", 1), ("r", -1)):
        add(f"b_{side}_shoulder", "b_spine3", [sx * 3, 11, 0])
        add(f"p_{side}_scap", f"b_{side}_shoulder", [sx * 2, 0, -2])
        add(f"b_{side}_arm", f"b_{side}_shoulder", [sx * 14, 0, 0])
        add(f"b_{side}_arm_twist", f"b_{side}_arm", [sx * 14, 0, 0])
        add(f"b_{side}_forearm", f"b_{side}_arm_twist", [sx * 14, 0, 0])
        add(f"b_{side}_wrist_twist", f"b_{side}_forearm", [sx * 13, 0, 0])
        add(f"b_{side}_wrist", f"b_{side}_wrist_twist", [sx * 13, 0, 0])
        add(f"b_{side}_thumb0", f"b_{side}_wrist", [sx * 2, -1, 3])
        for k in (1, 2, 3):
            add(f"b_{side}_thumb{k}", f"b_{side}_thumb{k - 1}", [sx * 3, 0, 1])
        for f, z in (("index", 2), ("middle", 0.5), ("ring", -1), ("pinky", -2.5)):
            for k in (1, 2, 3):
                add(
                    f"b_{side}_{f}{k}",
                    f"b_{side}_wrist" if k == 1 else f"b_{side}_{f}{k - 1}",
                    [sx * (8 if k == 1 else 3), 0, z if k == 1 else 0],
                )
        add(f"b_{side}_upleg", "b_root", [sx * 9, -3, 0])
        add(f"b_{side}_leg", f"b_{side}_upleg", [0, -42, 0])
        add(f"b_{side}_foot_twist", f"b_{side}_leg", [0, -20, 0])
        add(f"b_{side}_foot", f"b_{side}_foot_twist", [0, -20, 0])
        add(f"b_{side}_toe", f"b_{side}_foot", [0, -8, 12])
    names = [n for n, _, _ in J]
    parents = [-1 if p is None else names.index(p) for _, p, _ in J]
    # reorder depth-first so parents precede children and the file order is a valid BVH
    order, stack = [], [0]
    children = {i: [j for j, p in enumerate(parents) if p == i] for i in range(len(J))}
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children[i]))
    new = {old: k for k, old in enumerate(order)}
    to_z_up = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # y -> z, z -> -y
    offs = np.stack([J[i][2] for i in order]) @ to_z_up.T * 0.01
    chans = tuple("Xposition Yposition Zposition Xrotation Yrotation Zrotation".split())
    leaf = [not children[i] for i in order]
    return bvh.Skeleton(
        [names[i] for i in order],
        [-1 if parents[i] < 0 else new[parents[i]] for i in order],
        offs,
        [chans] * len(order),
        [np.array([0, 0, 0.03]) if lf else None for lf in leaf],
    )


def mixamo_a_pose(genea: bvh.Skeleton) -> bvh.Skeleton:
    """The GENEA rig renamed the Mixamo way, in metres, arms 45 degrees down (an A-pose)."""
    a = np.deg2rad(45)
    return bake(genea, {"RightArm": rz(-a), "LeftArm": rz(a)}, scale=0.01, rename=lambda n: f"mixamorig:{n}")


RIGS = ("genea2020", "mixamo_a_pose_metres", "genea2023_z_up")


def rig_skeleton(name: str, genea: bvh.Skeleton) -> bvh.Skeleton:
    """The three test rigs by name (the GENEA 2020 format sample and two built from it or by hand)."""
    return {"genea2020": lambda: genea, "mixamo_a_pose_metres": lambda: mixamo_a_pose(genea), "genea2023_z_up": genea2023_rig}[
        name
    ]()


def retargeted(sk_s: bvh.Skeleton, target: bvh.Skeleton, root, rot):
    r = Retargeter(sk_s, target)
    r.fit_floor(root.mean(axis=0))
    return (r, *r(root, rot))


def directions(sk: bvh.Skeleton, root, rot, mapping) -> dict[str, np.ndarray]:
    """Limb directions (T, 3) in the character's own body frame (its hips' rest frame, turned as
    the hips turn)."""
    pos = forward_kinematics(sk, root, rot)
    glob = np.empty_like(rot)
    for j, p in enumerate(sk.parents):
        glob[:, j] = rot[:, j] if p < 0 else glob[:, p] @ rot[:, j]
    B = glob[:, mapping.parts["hips"]] @ body_frame(mapping)  # (T, 3, 3)
    P = mapping.parts
    limbs = {
        f"{s}_{a}": (P[f"{s}_{a}"], P[f"{s}_{b}"])
        for s in "lr"
        for a, b in (("upper_arm", "forearm"), ("forearm", "hand"), ("thigh", "shin"))
    }
    limbs.update({f"{s}_hand": (P[f"{s}_hand"], P[f"{s}_middle_1"]) for s in "lr"})  # the hand aims too
    limbs["head"] = (P["neck"], P["head"])
    top = P["neck"]
    limbs["torso"] = (P["hips"], top)
    out = {}
    for k, (a, b) in limbs.items():
        d = pos[:, b] - pos[:, a]
        d = np.einsum("tij,ti->tj", B, d)  # B^T d
        out[k] = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return out


def angle_deg(u, v):
    return np.degrees(np.arccos(np.clip(np.sum(u * v, axis=-1), -1, 1)))


def elevation(d):  # angle of a body-frame direction below the horizontal plane (up is axis 1)
    return np.degrees(np.arcsin(np.clip(-d[:, 1], -1, 1)))


def test_conventions_are_recognised_from_the_whole_set_of_names(source, genea):
    seg = map_joints(source[0])
    std = map_joints(genea)
    assert seg.convention == "seg" and std.convention == "standard"
    # one name, two bones: SeG's RightShoulder is the upper arm, GENEA 2020's the clavicle
    assert seg.describe()["r_upper_arm"] == "RightShoulder" and std.describe()["r_clavicle"] == "RightShoulder"
    assert std.describe()["r_upper_arm"] == "RightArm"
    assert [source[0].names[j] for j in seg.spine] == ["Chest", "Chest2"]
    assert [genea.names[j] for j in std.spine] == ["Spine", "Spine1", "Spine2", "Spine3"]
    mix = map_joints(mixamo_a_pose(genea))
    assert mix.convention == "standard" and mix.describe()["l_forearm"] == "mixamorig:LeftForeArm"
    g23 = map_joints(genea2023_rig())
    assert g23.convention == "genea2023"
    d = g23.describe()
    assert d["hips"] == "b_root" and d["l_hand"] == "b_l_wrist" and d["r_thumb_1"] == "b_r_thumb1"
    assert not any("twist" in n or n.startswith("p_") or "eye" in n for n in d.values())


def test_cmu_and_beat_names_are_the_standard_family(genea):
    cmu = bake(
        genea,
        {},
        rename=lambda n: {
            "Spine": "LowerBack",
            "Spine1": "Spine",
            "Spine2": "Spine1",
            "LeftHandThumb1": "LThumb",
            "RightHandThumb1": "RThumb",
        }.get(n, n),
    )
    m = map_joints(cmu)
    assert m.convention == "standard" and m.describe()["l_thumb_1"] == "LThumb"
    assert [cmu.names[j] for j in m.spine] == ["LowerBack", "Spine", "Spine1", "Spine3"]
    beat = bake(genea, {}, rename=lambda n: f"beat:{n}")  # BEAT's names with a namespace, as exported
    assert map_joints(beat).describe()["r_forearm"] == "beat:RightForeArm"


def test_missing_essential_joints_are_named_and_a_joint_map_completes_them(genea, tmp_path):
    renamed = bake(genea, {}, rename=lambda n: {"LeftHand": "hand_L", "RightForeArm": "lowerarm_R"}.get(n, n))
    with pytest.raises(RetargetError, match="r_forearm, l_hand") as e:
        map_joints(renamed)
    assert "--joint-map" in str(e.value)
    m = map_joints(renamed, {"l_hand": "hand_L", "r_forearm": "lowerarm_R"})
    assert m.describe()["l_hand"] == "hand_L"
    with pytest.raises(RetargetError, match="no joint 'nope'"):
        map_joints(genea, {"l_hand": "nope"})
    with pytest.raises(RetargetError, match="unknown part 'elbow'"):
        map_joints(genea, {"elbow": "LeftForeArm"})
    # null leaves a part out: here an essential one
    with pytest.raises(RetargetError, match="l_hand"):
        map_joints(genea, {"l_hand": None})
    assert set(ESSENTIAL) <= set(map_joints(genea).parts)


@pytest.mark.parametrize("rig", RIGS)
def test_limb_directions_in_the_body_frame_match_the_source(source, genea, rig):
    sk_s, root, rot = source
    target = rig_skeleton(rig, genea)
    r, root_t, rot_t = retargeted(sk_s, target, root, rot)
    assert root_t.shape == (len(root), 3) and rot_t.shape == (len(root), target.n_joints, 3, 3)
    np.testing.assert_allclose(rot_t @ np.swapaxes(rot_t, -1, -2), np.broadcast_to(np.eye(3), rot_t.shape), atol=1e-9)
    ds, dt = directions(sk_s, root, rot, r.src), directions(target, root_t, rot_t, r.tgt)
    for limb in ds:
        err = angle_deg(ds[limb], dt[limb])
        # the torso (hips to neck) keeps the rig's own pelvis bone, which only turns with the hips:
        # a GENEA 2020 pelvis tilted 7 degrees back at rest leaves ~2 degrees of constant difference
        mean_max = (3.0, 5.0) if limb == "torso" else (1.0, 3.0)
        assert err.mean() < mean_max[0] and err.max() < mean_max[1], (limb, err.mean(), err.max())
    lean_s, lean_t = elevation(-ds["torso"]), elevation(-dt["torso"])  # torso lean from upright
    assert np.corrcoef(lean_s, lean_t)[0, 1] > 0.95
    for limb in ("l_upper_arm", "r_upper_arm", "l_forearm", "r_forearm"):  # they really move in this take
        es, et = elevation(ds[limb]), elevation(dt[limb])
        assert es.std() > 3 and np.corrcoef(es, et)[0, 1] > 0.99, limb
    # elbow flexion, the angle a viewer reads, follows the source
    for s in "lr":
        fs = angle_deg(ds[f"{s}_upper_arm"], ds[f"{s}_forearm"])
        ft = angle_deg(dt[f"{s}_upper_arm"], dt[f"{s}_forearm"])
        assert np.abs(fs - ft).mean() < 1.0
    # unmapped joints (twist, helper, face) stay at their rest rotation
    for j, n in enumerate(target.names):
        if "twist" in n or n.startswith("p_") or n in ("b_jaw", "b_l_eye", "b_r_eye"):
            np.testing.assert_allclose(rot_t[:, j], np.broadcast_to(np.eye(3), rot_t[:, j].shape), atol=1e-12)


@pytest.mark.parametrize("rig", RIGS)
def test_feet_on_the_floor_and_hands_at_a_height_for_the_rig(source, genea, rig):
    sk_s, root, rot = source
    target = rig_skeleton(rig, genea)
    r, root_t, rot_t = retargeted(sk_s, target, root, rot)
    ps, pt = forward_kinematics(sk_s, root, rot), forward_kinematics(target, root_t, rot_t)
    up_s, up_t = r.up_s, r.up_t
    feet_s = [r.src.parts[k] for k in ("l_toe", "r_toe", "l_foot", "r_foot")]
    feet_t = [r.tgt.parts[k] for k in ("l_toe", "r_toe", "l_foot", "r_foot")]
    floor_s = float(np.dot(r.source_floor, up_s))
    low_s = (ps[:, feet_s] @ up_s).min(axis=1) - floor_s  # (T,) lowest foot joint above the floor
    low_t = (pt[:, feet_t] @ up_t).min(axis=1)  # the target's floor passes through its origin
    np.testing.assert_allclose(low_t, low_s * r.scale, atol=0.05 * r.scale * 90)  # within 5 % of the hips' height
    head_s = ps[:, r.src.parts["head"]] @ up_s - floor_s
    head_t = pt[:, r.tgt.parts["head"]] @ up_t
    for s in "lr":
        hand_s = (ps[:, r.src.parts[f"{s}_hand"]] @ up_s - floor_s) / head_s
        hand_t = (pt[:, r.tgt.parts[f"{s}_hand"]] @ up_t) / head_t
        assert np.abs(hand_s - hand_t).mean() < 0.05  # hand height as a share of head height


def test_rotation_between_is_the_smallest_turn():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3))
    b = rng.normal(size=(50, 3))
    R = rotation_between(a, b)
    np.testing.assert_allclose(
        np.einsum("nij,nj->ni", R, a / np.linalg.norm(a, axis=1, keepdims=True)),
        b / np.linalg.norm(b, axis=1, keepdims=True),
        atol=1e-12,
    )
    np.testing.assert_allclose(np.linalg.det(R), 1, atol=1e-12)
    x = np.array([[1.0, 0, 0]])
    np.testing.assert_allclose(rotation_between(x, -x)[0] @ x[0], -x[0], atol=1e-12)  # a half turn
    np.testing.assert_allclose(rotation_between(x, x)[0], np.eye(3), atol=1e-12)


def test_generate_writes_every_sample_on_the_rig(speech_clip, tiny_model, genea, tmp_path):
    from cgvu.outputs import generate_to_dir
    from cgvu.pipeline import GenerationError, GenerationRequest

    wav, text = speech_clip
    rig = tmp_path / "rig.bvh"
    g23 = genea2023_rig()
    bvh.write(bvh.Motion(g23, np.zeros((1, g23.n_channels)), 1 / 30), rig)
    res = generate_to_dir(
        GenerationRequest(
            audio=wav, text=text, checkpoint=tiny_model, samples=2, seed=1, fps=30, target_skeleton=rig, check_text=False
        ),
        tmp_path / "out",
    )
    assert res["retarget"]["convention"] == "genea2023" and res["retarget"]["joints"] == g23.n_joints
    for name in res["samples"]:
        m = bvh.read(tmp_path / "out" / name)
        assert m.skeleton.same_as(g23) and m.n_frames == res["bvh_frames"] and m.fps == pytest.approx(30, rel=1e-4)
    # a rig that cannot be driven: a clear error and nothing written
    bad = bake(genea, {}, rename=lambda n: n.replace("Hand", "Paw"))
    bvh.write(bvh.Motion(bad, np.zeros((1, bad.n_channels)), 1 / 30), tmp_path / "bad.bvh")
    with pytest.raises(GenerationError, match="l_hand, r_hand"):
        generate_to_dir(
            GenerationRequest(audio=wav, text=text, checkpoint=tiny_model, target_skeleton=tmp_path / "bad.bvh"),
            tmp_path / "out2",
        )
    assert not (tmp_path / "out2").exists()
    (tmp_path / "map.json").write_text(json.dumps({"l_hand": "LeftPaw", "r_hand": "RightPaw"}))
    res = generate_to_dir(
        GenerationRequest(
            audio=wav,
            text=text,
            checkpoint=tiny_model,
            samples=1,
            check_text=False,
            target_skeleton=tmp_path / "bad.bvh",
            joint_map=tmp_path / "map.json",
        ),
        tmp_path / "out3",
    )
    assert res["retarget"]["parts"]["l_hand"] == "LeftPaw"
