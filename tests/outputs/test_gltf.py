"""Animated GLB output (cgvu.outputs.gltf) read back as a viewer would: joint names and hierarchy,
exact keyframe times, joint world positions recomputed from the glTF's own node TRS and keyframes
against cgvu's forward kinematics of the BVH (model skeleton at 20 and 30 fps, a Z-up rig in
metres, a rig in metres), the spec's rules on accessors, buffer views, samplers and the skin, and the
Khronos glTF validator (installed by scripts/setup.sh into .gltf-validator/)."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pygltflib
import pytest
from scipy.spatial.transform import Rotation

from cgvu import bvh, paths
from cgvu.outputs import gltf, write_outputs
from cgvu.outputs.write import check_out_dir
from cgvu.skeleton import motion_positions, pose_channels
from tests.test_retarget import genea2023_rig

VALIDATOR = paths.REPO_ROOT / ".gltf-validator" / "node_modules" / "gltf-validator"
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
ITEM = {5126: 4, 5125: 4, 5123: 2, 5121: 1}  # component type -> bytes


@pytest.fixture(scope="module")
def model_skeleton() -> bvh.Skeleton:
    from cgvu.pipeline import load_model

    return load_model().skeleton  # the shipped model's SeG skeleton (cm, Y up)


def random_motion(sk: bvh.Skeleton, n_frames: int, fps: float, seed: int = 0) -> bvh.Motion:
    """A smooth random motion: every joint turning up to ~60 degrees, the root wandering ~20 cm."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(0, 4, (n_frames, sk.n_joints, 3))
    angles = np.clip(np.cumsum(steps, axis=0), -60, 60)
    rot = Rotation.from_euler("ZXY", angles.reshape(-1, 3), degrees=True).as_matrix().reshape(n_frames, sk.n_joints, 3, 3)
    root = np.cumsum(rng.normal(0, 1, (n_frames, 3)), axis=0) + [0, 90, 0]
    return bvh.Motion(sk, pose_channels(sk, root, rot), 1.0 / fps)


def accessor_array(doc: pygltflib.GLTF2, i: int) -> np.ndarray:
    acc = doc.accessors[i]
    view = doc.bufferViews[acc.bufferView]
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[acc.componentType]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    w = WIDTH[acc.type]
    return np.frombuffer(doc.binary_blob(), dtype, acc.count * w, start).reshape(acc.count, w)


def world_positions(doc: pygltflib.GLTF2) -> tuple[list[str], np.ndarray]:
    """Joint names and world positions (T, J, 3) from the document's node hierarchy, rest TRS and
    its one animation (what any glTF viewer computes)."""
    parent = {c: n for n, node in enumerate(doc.nodes) for c in node.children or []}
    anim = doc.animations[0]
    T = doc.accessors[anim.samplers[0].input].count
    trs = {}
    for n, node in enumerate(doc.nodes):
        assert node.scale in (None, [1, 1, 1]) and node.matrix is None
        trs[n] = [np.tile(node.translation or [0.0, 0, 0], (T, 1)), np.tile(node.rotation or [0.0, 0, 0, 1], (T, 1))]
    for ch in anim.channels:
        trs[ch.target.node][0 if ch.target.path == "translation" else 1] = accessor_array(doc, anim.samplers[ch.sampler].output)
    glob: dict[int, tuple] = {}

    def world(n):
        if n not in glob:
            t, q = trs[n]
            r = Rotation.from_quat(q)
            if n in parent:
                pr, pp = world(parent[n])
                glob[n] = (pr * r, pp + pr.apply(t))
            else:
                glob[n] = (r, t)
        return glob[n]

    joints = doc.skins[0].joints
    return [doc.nodes[n].name for n in joints], np.stack([world(n)[1] for n in joints], axis=1)


def read_glb(path) -> pygltflib.GLTF2:
    doc = pygltflib.GLTF2().load_binary(str(path))
    assert doc is not None
    return doc


# ---------------------------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("fps", [20, 30])
def test_joints_times_and_positions_match_the_bvh(model_skeleton, tmp_path, fps):
    motion = random_motion(model_skeleton, 3 * fps + 1, fps)
    path = gltf.write_glb(motion, tmp_path / "sample_1.glb")
    doc = read_glb(path)
    names, pos = world_positions(doc)
    assert names == motion.skeleton.names
    parents = {c: n for n, node in enumerate(doc.nodes) for c in node.children or []}
    assert [parents.get(j, -1) for j in range(motion.skeleton.n_joints)] == motion.skeleton.parents.tolist()
    times = accessor_array(doc, doc.animations[0].samplers[0].input)[:, 0]
    np.testing.assert_array_equal(times, (np.arange(motion.n_frames) / fps).astype(np.float32))  # exact frame times
    assert len(doc.animations) == 1 and doc.asset.extras["fps"] == fps and doc.asset.extras["frames"] == motion.n_frames
    ours = motion_positions(motion) * 0.01  # cm -> m; the model's BVH is Y up like glTF
    assert np.abs(pos - ours).max() < 1e-4  # 0.1 mm (float32); the issue asks for 1 cm
    paths_ = {(c.target.node, c.target.path) for c in doc.animations[0].channels}
    assert paths_ == {(j, "rotation") for j in range(motion.skeleton.n_joints)} | {(0, "translation")}


def test_a_z_up_rig_in_metres_stands_up_in_metres(tmp_path):
    sk = genea2023_rig()  # Z up, metres, 6 channels on every joint
    motion = random_motion(sk, 41, 30, seed=1)
    motion.values[:, :3] = motion.values[:, :3] * 0.01  # the root wanders in metres too
    frame = gltf.scene_frame(sk)
    assert frame.metres == 1.0 and frame.up_axis == "+Z"
    doc = read_glb(gltf.write_glb(motion, tmp_path / "rig.glb"))
    names, pos = world_positions(doc)
    assert names == sk.names
    ours = motion_positions(motion)
    z_up_to_y_up = np.stack([ours[..., 0], ours[..., 2], -ours[..., 1]], axis=-1)  # as Blender turns Z up
    assert np.abs(pos - z_up_to_y_up).max() < 1e-5
    _, rest = world_positions(read_glb(gltf.write_glb(bvh.Motion(sk, np.zeros((2, sk.n_channels)), 1 / 30), tmp_path / "r.glb")))
    head, foot = sk.index("b_head"), sk.index("b_l_foot")
    assert 1.4 < rest[0, head, 1] - rest[0, foot, 1] < 2.0  # upright in glTF's Y, in metres


def test_units_are_guessed_from_the_height(model_skeleton, tmp_path):
    in_m = bvh.Skeleton(
        model_skeleton.names,
        model_skeleton.parents,
        model_skeleton.offsets * 0.01,
        model_skeleton.channels,
        [None if e is None else e * 0.01 for e in model_skeleton.end_sites],
    )
    motion_cm = random_motion(model_skeleton, 21, 20)
    values = motion_cm.values.copy()
    pos_cols = [i for i, c in enumerate(c for chans in model_skeleton.channels for c in chans) if c in bvh.POSITION_CHANNELS]
    values[:, pos_cols] *= 0.01
    motion_m = bvh.Motion(in_m, values, motion_cm.frame_time)
    assert gltf.scene_frame(model_skeleton).metres == 0.01 and gltf.scene_frame(in_m).metres == 1.0
    _, a = world_positions(read_glb(gltf.write_glb(motion_cm, tmp_path / "cm.glb")))
    _, b = world_positions(read_glb(gltf.write_glb(motion_m, tmp_path / "m.glb")))
    assert np.abs(a - b).max() < 1e-5
    assert 1.4 < np.ptp(a[0, :, 1]) < 2.2  # a person's height in metres


def test_euler_channels_become_the_same_quaternions_as_the_matrices():
    from cgvu.rotations import EULER_ORDERS, euler_to_matrix

    a = np.random.default_rng(2).uniform(-180, 180, (200, 3))
    for order in EULER_ORDERS:
        q = gltf.euler_quaternions(a, order)
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), euler_to_matrix(np.deg2rad(a), order), atol=1e-12)


# ---------------------------------------------------------------------------------------------- the spec
def test_the_spec_rules_on_accessors_views_samplers_and_skin(model_skeleton, tmp_path):
    """The rules the Khronos validator checks that matter for this file, without node.js."""
    motion = random_motion(model_skeleton, 61, 20)
    raw = (gltf.write_glb(motion, tmp_path / "s.glb")).read_bytes()
    magic, version, length = np.frombuffer(raw[:12], np.uint32)
    assert raw[:4] == b"glTF" and version == 2 and length == len(raw) and len(raw) % 4 == 0
    json_len = int(np.frombuffer(raw[12:16], np.uint32)[0])
    assert raw[16:20] == b"JSON" and json_len % 4 == 0
    assert raw[20 + json_len + 4 : 20 + json_len + 8] == b"BIN\0"
    doc = read_glb(tmp_path / "s.glb")
    blob = doc.binary_blob()
    assert len(doc.buffers) == 1 and doc.buffers[0].byteLength <= len(blob) and doc.buffers[0].uri is None
    for v in doc.bufferViews:
        assert v.byteOffset % 4 == 0 and v.byteOffset + v.byteLength <= doc.buffers[0].byteLength
    for acc in doc.accessors:
        v = doc.bufferViews[acc.bufferView]
        size = ITEM[acc.componentType] * WIDTH[acc.type]
        assert (acc.byteOffset or 0) % ITEM[acc.componentType] == 0
        assert (acc.byteOffset or 0) + acc.count * size <= v.byteLength
        assert acc.count >= 1
    prim = doc.meshes[0].primitives[0]
    attrs = prim.attributes
    position = accessor_array(doc, attrs.POSITION)
    pa = doc.accessors[attrs.POSITION]
    np.testing.assert_allclose(pa.min, position.min(axis=0)), np.testing.assert_allclose(pa.max, position.max(axis=0))
    counts = {doc.accessors[a].count for a in (attrs.POSITION, attrs.NORMAL, attrs.JOINTS_0, attrs.WEIGHTS_0)}
    assert len(counts) == 1 and pa.count % 3 == 0  # non-indexed triangles
    for a in (attrs.POSITION, attrs.NORMAL, attrs.JOINTS_0, attrs.WEIGHTS_0):
        assert doc.bufferViews[doc.accessors[a].bufferView].target == 34962
    normals = accessor_array(doc, attrs.NORMAL)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-5)
    skin = doc.skins[0]
    joints, weights = accessor_array(doc, attrs.JOINTS_0), accessor_array(doc, attrs.WEIGHTS_0)
    assert joints.max() < len(skin.joints)
    np.testing.assert_allclose(weights.sum(axis=1), 1, atol=1e-6)
    assert np.all(weights[:, 1:] == 0)  # rigid: one joint a vertex
    ibm = accessor_array(doc, skin.inverseBindMatrices)
    assert doc.accessors[skin.inverseBindMatrices].type == "MAT4" and len(ibm) == len(skin.joints)
    np.testing.assert_array_equal(ibm.reshape(-1, 4, 4)[:, :, 3], np.tile([0, 0, 0, 1], (len(ibm), 1)))  # affine
    mesh_nodes = [n for n in doc.nodes if n.mesh is not None]
    assert len(mesh_nodes) == 1 and mesh_nodes[0].skin == 0 and doc.nodes.index(mesh_nodes[0]) in doc.scenes[0].nodes
    anim = doc.animations[0]
    for s in anim.samplers:
        t_acc, out = doc.accessors[s.input], doc.accessors[s.output]
        times = accessor_array(doc, s.input)[:, 0]
        assert t_acc.componentType == 5126 and t_acc.min == [times.min()] and t_acc.max == [times.max()]
        assert np.all(np.diff(times) > 0) and out.count == t_acc.count and s.interpolation == "LINEAR"
    for ch in anim.channels:
        out = accessor_array(doc, anim.samplers[ch.sampler].output)
        if ch.target.path == "rotation":
            np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1, atol=1e-6)
            assert np.all(np.sum(out[1:] * out[:-1], axis=1) >= 0)  # neighbours on one hemisphere
    assert len({(c.target.node, c.target.path) for c in anim.channels}) == len(anim.channels)


def validate(path) -> dict:
    node = shutil.which("node")
    if node is None or not VALIDATOR.is_dir():
        pytest.skip("node or the Khronos glTF validator is missing (scripts/setup.sh installs it into .gltf-validator/)")
    script = (
        f"require({str(VALIDATOR)!r}).validateBytes(new Uint8Array(require('fs').readFileSync({str(path)!r})))"
        ".then(r => console.log(JSON.stringify(r.issues)), e => { console.error(e); process.exit(1); })"
    )
    proc = subprocess.run([node, "-e", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.parametrize("rig", ["model", "z_up_metres"])
def test_the_khronos_validator_finds_nothing(model_skeleton, tmp_path, rig):
    sk = model_skeleton if rig == "model" else genea2023_rig()
    path = gltf.write_glb(random_motion(sk, 31, 30), tmp_path / "s.glb")
    issues = validate(path)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


# ---------------------------------------------------------------------------------------------- result folders
def test_write_outputs_writes_a_glb_beside_each_bvh(model_skeleton, tmp_path):
    from types import SimpleNamespace

    samples = [SimpleNamespace(motion=random_motion(model_skeleton, 31, 30, seed=k), alpha=np.zeros((1, 20, 2))) for k in (1, 2)]
    res = SimpleNamespace(samples=samples, fps=20, timings_s={}, summary=lambda: {"words": []})
    summary = write_outputs(res, tmp_path / "out", glb=True)
    assert summary["glb"] == ["sample_1.glb", "sample_2.glb"] and "glb" in summary["timings_s"]
    for k in (1, 2):
        motion = bvh.read(tmp_path / "out" / f"sample_{k}.bvh")
        names, pos = world_positions(read_glb(tmp_path / "out" / f"sample_{k}.glb"))
        assert names == motion.skeleton.names and pos.shape[0] == motion.n_frames == 31
        assert np.abs(pos - motion_positions(motion) * 0.01).max() < 1e-4  # against the BVH file as written
    assert check_out_dir(tmp_path / "out") == (tmp_path / "out").resolve()  # a result with GLBs may be replaced
    plain = write_outputs(res, tmp_path / "plain")
    assert "glb" not in plain and not list((tmp_path / "plain").glob("*.glb"))


def test_generate_glb_writes_sample_n_glb_beside_sample_n_bvh(tmp_path, capsys):
    from cgvu.cli import main
    from cgvu.speech import audio
    from tests.random_model import random_checkpoint, sine_speech

    ckpt = random_checkpoint(tmp_path / "model.pt")
    wav = audio.write_wav(tmp_path / "speech.wav", sine_speech(2.0), audio.SAMPLE_RATE)
    args = ["generate", str(wav), "--checkpoint", str(ckpt), "--samples", "2", "--no-text-check", "--text", "hello there"]
    assert main([*args, "--fps", "30", "--glb", "--out", str(tmp_path / "out")]) == 0
    assert json.loads(capsys.readouterr().out)["glb"] == ["sample_1.glb", "sample_2.glb"]
    for k in (1, 2):
        motion = bvh.read(tmp_path / "out" / f"sample_{k}.bvh")
        doc = read_glb(tmp_path / "out" / f"sample_{k}.glb")
        names, pos = world_positions(doc)
        assert names == motion.skeleton.names and pos.shape[0] == motion.n_frames and doc.asset.extras["fps"] == 30
    assert main([*args, "--out", str(tmp_path / "plain")]) == 0
    assert not list((tmp_path / "plain").glob("*.glb"))  # only with --glb
