"""Our BVH output opened by the reference client: Blender's own BVH importer (PyPI bpy 4.5, run in
.venv-blender by scripts/blender_bvh_probe.py). Bone count, frame count, frame rate and joint
positions must match what cgvu computes."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cgvu import bvh, paths
from cgvu.outputs import generate_to_dir
from cgvu.pipeline import GenerationRequest
from cgvu.skeleton import motion_positions
from tests.test_retarget import RIGS, rig_skeleton

BLENDER_PY = paths.REPO_ROOT / ".venv-blender" / "bin" / "python"
PROBE = paths.REPO_ROOT / "scripts" / "blender_bvh_probe.py"
FRAMES = [0, 17, 40]


def blender_view(path: Path, tmp_path: Path) -> dict:
    if not BLENDER_PY.is_file():
        pytest.fail(f"{BLENDER_PY} missing: run scripts/setup.sh (it installs bpy into .venv-blender)")
    out = tmp_path / "blender.json"
    proc = subprocess.run(
        [str(BLENDER_PY), str(PROBE), str(path), str(out), *map(str, FRAMES)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(out.read_text())


def check_against_ours(path: Path, view: dict):
    motion = bvh.read(path)
    assert view["n_bones"] == motion.skeleton.n_joints
    assert view["bone_names"] == motion.skeleton.names
    first, last = view["action_frame_range"]  # the scene's own range only ever grows (default 1-250)
    assert round(last - first) + 1 == motion.n_frames
    assert view["fps"] == pytest.approx(motion.fps, rel=1e-3)
    ours = motion_positions(motion)  # (T, J, 3), BVH axes, Y up
    for f in FRAMES:
        theirs = np.array([view["positions"][str(f)][n] for n in motion.skeleton.names])  # Blender axes, Z up
        theirs_bvh_axes = np.stack([theirs[:, 0], theirs[:, 2], -theirs[:, 1]], axis=1)
        assert np.abs(theirs_bvh_axes - ours[f]).max() < 0.01, f"frame {f}"  # cm


def test_generated_bvh_imports_into_blender_with_matching_joints(speech_clip, tiny_model, tmp_path):
    wav, text = speech_clip
    generate_to_dir(GenerationRequest(audio=wav, text=text, checkpoint=tiny_model, samples=1, seed=2), tmp_path / "g")
    path = tmp_path / "g" / "sample_1.bvh"
    view = blender_view(path, tmp_path)
    check_against_ours(path, view)
    assert view["fps"] == pytest.approx(20.0)


@pytest.mark.parametrize("fps", [30, 60])
def test_bvh_at_30_and_60_fps_imports_with_the_right_frame_count_and_rate(speech_clip, tiny_model, tmp_path, fps):
    wav, text = speech_clip
    res = generate_to_dir(
        GenerationRequest(audio=wav, text=text, checkpoint=tiny_model, samples=1, seed=2, fps=fps, check_text=False),
        tmp_path / "g",
    )
    path = tmp_path / "g" / "sample_1.bvh"
    assert res["bvh_fps"] == fps and res["bvh_frames"] == round(res["n_frames"] * fps / 20)
    view = blender_view(path, tmp_path)
    check_against_ours(path, view)
    assert view["fps"] == pytest.approx(fps, rel=1e-3)
    first, last = view["action_frame_range"]
    assert round(last - first) + 1 == res["bvh_frames"]


@pytest.mark.parametrize("rig", RIGS)
def test_retargeted_bvh_imports_with_the_rigs_bones_frames_and_rate(speech_clip, tiny_model, tmp_path, rig):
    genea_path = paths.genea_format_dir() / "bvhFile.bvh"
    if rig != "genea2023_z_up" and not genea_path.is_file():  # the 2023-style rig is built by hand
        pytest.skip(f"{genea_path} not found")
    sk = rig_skeleton(rig, bvh.read(genea_path).skeleton if genea_path.is_file() else None)
    rig_path = tmp_path / "rig.bvh"
    bvh.write(bvh.Motion(sk, np.zeros((1, sk.n_channels)), 1 / 30), rig_path)
    wav, text = speech_clip
    res = generate_to_dir(
        GenerationRequest(
            audio=wav, text=text, checkpoint=tiny_model, samples=1, seed=2, fps=30, target_skeleton=rig_path, check_text=False
        ),
        tmp_path / "g",
    )
    path = tmp_path / "g" / "sample_1.bvh"
    view = blender_view(path, tmp_path)
    check_against_ours(path, view)  # bone count and names, frame count, rate, joint positions
    assert view["n_bones"] == sk.n_joints and view["fps"] == pytest.approx(30, rel=1e-3)
    assert round(view["action_frame_range"][1] - view["action_frame_range"][0]) + 1 == res["bvh_frames"]


def test_genea_format_file_round_tripped_by_us_imports_into_blender(tmp_path):
    src = paths.genea_format_dir() / "bvhFile.bvh"
    if not src.is_file():
        pytest.skip(f"{src} not found")
    ours = tmp_path / "genea_roundtrip.bvh"
    bvh.write(bvh.read(src), ours)
    check_against_ours(ours, blender_view(ours, tmp_path))


# ---------------------------------------------------------------------------------------------- GLB
GLTF_PROBE = paths.REPO_ROOT / "scripts" / "blender_gltf_probe.py"


def blender_gltf_view(path: Path, fps: float, tmp_path: Path) -> dict:
    if not BLENDER_PY.is_file():
        pytest.fail(f"{BLENDER_PY} missing: run scripts/setup.sh (it installs bpy into .venv-blender)")
    out = tmp_path / "blender_gltf.json"
    proc = subprocess.run(
        [str(BLENDER_PY), str(GLTF_PROBE), str(path), str(fps), str(out), *map(str, FRAMES)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(out.read_text())


def check_glb_against_the_bvh(glb: Path, bvh_path: Path, view: dict, metres: float, to_y_up: np.ndarray):
    """Blender's glTF import of ``glb`` has the BVH's joints and frame count, and its joints stand
    where cgvu's forward kinematics of the BVH puts them (in metres, Y up), within 1 cm."""
    motion = bvh.read(bvh_path)
    assert view["n_bones"] == motion.skeleton.n_joints and view["bone_names"] == motion.skeleton.names
    first, last = view["action_frame_range"]
    assert round(last - first) + 1 == motion.n_frames
    ours = motion_positions(motion) @ to_y_up.T * metres  # (T, J, 3) glTF axes, metres
    for f in FRAMES:
        theirs = np.array([view["positions"][str(f)][n] for n in motion.skeleton.names])  # Blender axes, Z up
        theirs_gltf_axes = np.stack([theirs[:, 0], theirs[:, 2], -theirs[:, 1]], axis=1)
        assert np.abs(theirs_gltf_axes - ours[f]).max() < 0.01, f"frame {f}"  # 1 cm


@pytest.mark.parametrize("fps", [20, 30])
def test_generated_glb_imports_into_blender_with_the_bvhs_joints_frames_and_positions(speech_clip, tiny_model, tmp_path, fps):
    wav, text = speech_clip
    res = generate_to_dir(
        GenerationRequest(audio=wav, text=text, checkpoint=tiny_model, samples=1, seed=2, fps=fps, check_text=False),
        tmp_path / "g",
        glb=True,
    )
    assert res["glb"] == ["sample_1.glb"]
    glb, path = tmp_path / "g" / "sample_1.glb", tmp_path / "g" / "sample_1.bvh"
    view = blender_gltf_view(glb, fps, tmp_path)
    check_glb_against_the_bvh(glb, path, view, 0.01, np.eye(3))  # the model's BVH: cm, Y up
    assert view["fps"] == pytest.approx(fps, rel=1e-3) and view["meshes"]


def test_glb_on_a_z_up_rig_in_metres_imports_into_blender(speech_clip, tiny_model, tmp_path):
    from cgvu.outputs import gltf

    sk = rig_skeleton("genea2023_z_up", None)  # built by hand: Z up, metres
    rig_path = tmp_path / "rig.bvh"
    bvh.write(bvh.Motion(sk, np.zeros((1, sk.n_channels)), 1 / 30), rig_path)
    wav, text = speech_clip
    generate_to_dir(
        GenerationRequest(
            audio=wav, text=text, checkpoint=tiny_model, samples=1, seed=2, fps=30, target_skeleton=rig_path, check_text=False
        ),
        tmp_path / "g",
        glb=True,
    )
    frame = gltf.scene_frame(sk)
    assert frame.metres == 1.0 and frame.up_axis == "+Z"
    glb, path = tmp_path / "g" / "sample_1.glb", tmp_path / "g" / "sample_1.bvh"
    check_glb_against_the_bvh(glb, path, blender_gltf_view(glb, 30, tmp_path), frame.metres, frame.to_y_up)
