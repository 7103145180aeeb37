"""cgvu.skeleton: forward kinematics, the pose round trip and frame-rate resampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cgvu import bvh, skeleton
from tests.conftest import GOLDEN_BVH
from tests.elementary import ELEMENTARY as ELEM
from tests.elementary import rx, ry, rz

SEG_FK_STEP = 136  # every 136th sorted SeG take: 4 takes (about 1 s)


@pytest.fixture
def golden():
    return bvh.parse(GOLDEN_BVH, "golden.bvh")


def with_values(m: bvh.Motion, values, frame_time=None) -> bvh.Motion:
    return bvh.Motion(m.skeleton, np.atleast_2d(np.asarray(values, dtype=float)), frame_time or m.frame_time, m.decimals)


# --- forward kinematics ----------------------------------------------------------------------------


def test_fk_golden_hand_computed(golden):
    """Root at (10, 0, 0) turned 90 deg about Z (channels X Y Z rotation = 0 0 90), Spine 90 deg about
    X, LeftArm 90 deg about Y (its ZYX channels = 0 90 0). By hand (column vectors, p = p_parent +
    G_parent @ offset):
      Hips    (10,0,0) + OFFSET (1,2,3)                      = (11, 2, 3)
      Spine   Hips + Rz90 (0,10,0) = Hips + (-10,0,0)        = ( 1, 2, 3)
      Head    Spine + Rz90 Rx90 (0,5,0) = Spine + (0,0,5)    = ( 1, 2, 8)
      Head end site: + Rz90 Rx90 (0,2,0) = + (0,0,2)         = ( 1, 2, 10)
      LeftArm Hips + Rz90 (3,8,0) = Hips + (-8,3,0)          = ( 3, 5, 3)
      LeftArm end site: + Rz90 Ry90 (4,0,0) = + (0,0,-4)     = ( 3, 5, -1)
    """
    v = np.zeros(15)
    v[0], v[5] = 10, 90  # root X position, root Zrotation
    v[7] = 90  # Spine Xrotation (ZXY)
    v[13] = 90  # LeftArm Yrotation (ZYX)
    m = with_values(golden, v)
    pos = skeleton.forward_kinematics(m.skeleton, *skeleton.motion_to_pose(m), end_sites=True)
    expected = [[11, 2, 3], [1, 2, 3], [1, 2, 8], [3, 5, 3], [1, 2, 10], [3, 5, -1]]
    np.testing.assert_allclose(pos[0], expected, atol=1e-12)
    assert skeleton.end_site_parents(m.skeleton) == [2, 3]
    np.testing.assert_allclose(skeleton.motion_positions(m)[0], expected[:4], atol=1e-12)


def test_fk_golden_ramp_matches_explicit_matrices(golden):
    """Every ramp frame of the golden file against FK written out with elementary matrices."""
    pos = skeleton.motion_positions(golden)
    for t, row in enumerate(golden.values):
        d = np.deg2rad(row)
        r_hips = rx(d[3]) @ ry(d[4]) @ rz(d[5])  # XYZ
        r_spine = rz(d[6]) @ rx(d[7]) @ ry(d[8])  # ZXY
        r_arm = rz(d[12]) @ ry(d[13]) @ rx(d[14])  # ZYX
        p_hips = row[:3] + [1, 2, 3]
        p_spine = p_hips + r_hips @ [0, 10, 0]
        p_head = p_spine + r_hips @ r_spine @ [0, 5, 0]
        p_arm = p_hips + r_hips @ [3, 8, 0]
        np.testing.assert_allclose(pos[t], [p_hips, p_spine, p_head, p_arm], atol=1e-12)
        # the leaf rotations show in the End Sites: Head's (0, 2, 0) and LeftArm's (4, 0, 0)
        r_head = rz(d[9]) @ rx(d[10]) @ ry(d[11])  # ZXY
        ends = skeleton.forward_kinematics(
            golden.skeleton, *[x[t : t + 1] for x in skeleton.motion_to_pose(golden)], end_sites=True
        )[0, 4:]
        np.testing.assert_allclose(
            ends, [p_head + r_hips @ r_spine @ r_head @ [0, 2, 0], p_arm + r_hips @ r_arm @ [4, 0, 0]], atol=1e-12
        )


def test_motion_to_pose_matches_channels(golden):
    root, rot = skeleton.motion_to_pose(golden)
    assert root.shape == (3, 3) and rot.shape == (3, 4, 3, 3)
    np.testing.assert_array_equal(root, golden.values[:, :3])
    d = np.deg2rad(golden.values[1, 12:15])
    np.testing.assert_allclose(rot[1, 3], ELEM["Z"](d[0]) @ ELEM["Y"](d[1]) @ ELEM["X"](d[2]), atol=1e-14)


@pytest.mark.parametrize("T", [1, 1000])
def test_fk_is_vectorised_over_frames(golden, T):
    rng = np.random.default_rng(T)
    rot = Rotation.random(T * 4, random_state=rng).as_matrix().reshape(T, 4, 3, 3)
    root = rng.standard_normal((T, 3))
    pos = skeleton.forward_kinematics(golden.skeleton, root, rot)
    assert pos.shape == (T, 4, 3)
    assert skeleton.forward_kinematics(golden.skeleton, root, rot, end_sites=True).shape == (T, 6, 3)
    # frame k alone gives the same answer as frame k inside the batch
    k = T // 2
    np.testing.assert_allclose(
        skeleton.forward_kinematics(golden.skeleton, root[k : k + 1], rot[k : k + 1])[0], pos[k], atol=1e-12
    )


def test_fk_rejects_bad_shapes(golden):
    sk = golden.skeleton
    with pytest.raises(ValueError, match="rotations"):
        skeleton.forward_kinematics(sk, np.zeros((2, 3)), np.zeros((2, 5, 3, 3)))
    with pytest.raises(ValueError, match="root positions"):
        skeleton.forward_kinematics(sk, np.zeros((3, 3)), np.zeros((2, 4, 3, 3)))
    with pytest.raises(ValueError, match="rotations"):
        skeleton.pose_to_motion(sk, np.zeros((2, 3)), np.zeros((2, 4, 3)), 0.05)


# --- pose round trip on real files ------------------------------------------------------------------


def assert_pose_round_trip(m: bvh.Motion):
    root, rot = skeleton.motion_to_pose(m)
    m2 = skeleton.pose_to_motion(m.skeleton, root, rot, m.frame_time, decimals=None)
    assert m2.values.shape == m.values.shape
    p1 = skeleton.forward_kinematics(m.skeleton, root, rot, end_sites=True)
    p2 = skeleton.forward_kinematics(m2.skeleton, *skeleton.motion_to_pose(m2), end_sites=True)
    assert np.abs(p1 - p2).max() < 1e-6  # cm
    # and through BVH text too (the written file is what users get)
    m3 = bvh.parse(bvh.dumps(m2))
    p3 = skeleton.forward_kinematics(m3.skeleton, *skeleton.motion_to_pose(m3), end_sites=True)
    assert np.abs(p1 - p3).max() < 1e-6


def test_pose_round_trip_seg(seg_bvh_files):
    for f in seg_bvh_files[::SEG_FK_STEP]:
        assert_pose_round_trip(bvh.read(f))


def test_pose_round_trip_genea(genea_bvh_files):
    for f in genea_bvh_files:
        assert_pose_round_trip(bvh.read(f))


def test_pose_round_trip_golden(golden):
    assert_pose_round_trip(golden)


def test_seg_positions_are_plausible(seg_bvh_files):
    """A standing person in cm: head well above the hips, about 1.5-2 m tall."""
    m = bvh.read(seg_bvh_files[0])
    pos = skeleton.motion_positions(m)
    sk = m.skeleton
    assert pos.shape == (m.n_frames, 51, 3)
    height = pos[0, :, 1].max() - pos[0, :, 1].min()
    assert 140 < height < 210, height
    assert pos[0, sk.index("Head"), 1] > pos[0, sk.index("Hips"), 1] + 40


# --- resampling ------------------------------------------------------------------------------------


def ramp_motion(golden, T, frame_time):
    """Root moves linearly in x (1 cm per frame); Spine turns about Z at 0.5 deg per frame."""
    v = np.zeros((T, 15))
    v[:, 0] = np.arange(T)
    v[:, 6] = 0.5 * np.arange(T)
    v[:, 9:12] = [10.0, 20.0, 30.0]  # Head: a constant rotation
    return with_values(golden, v, frame_time)


@pytest.mark.parametrize("phase", [0, 1, 2])
def test_60_to_20_keeps_every_third_frame(golden, phase):
    m = ramp_motion(golden, 301, 0.016667)  # the file's printed 60 fps frame time
    assert m.fps != 60.0
    root, rot = skeleton.motion_to_pose(m)
    r2, q2 = skeleton.resample_pose(root, rot, m.fps, 20, phase)
    np.testing.assert_array_equal(r2, root[phase::3])
    np.testing.assert_array_equal(q2, rot[phase::3])
    assert len(r2) == len(range(phase, 301, 3))
    out = skeleton.resample_motion(m, 20, phase)
    assert out.frame_time == 0.05 and out.n_frames == len(range(phase, 301, 3))
    np.testing.assert_allclose(out.values[:, 0], np.arange(phase, 301, 3), atol=1e-9)
    np.testing.assert_allclose(out.values[:, 6], 0.5 * np.arange(phase, 301, 3), atol=1e-9)
    assert "Frame Time: 0.050000" in bvh.dumps(out)


def test_integer_ratio_rejects_bad_phase(golden):
    root, rot = skeleton.motion_to_pose(ramp_motion(golden, 30, 1 / 60))
    with pytest.raises(ValueError, match="phase"):
        skeleton.resample_pose(root, rot, 60, 20, 3)
    with pytest.raises(ValueError, match="phase"):
        skeleton.resample_pose(root, rot, 60, 25, 3)  # 2.4 input frames per output frame: phases 0-2
    with pytest.raises(ValueError, match="phase"):
        skeleton.resample_pose(root, rot, 25, 20, 2)  # 1.25: phases 0-1


@pytest.mark.parametrize("fps_in, phase", [(30, 1), (50, 2), (25, 1), (24, 1), (120, 5)])
def test_phase_of_a_non_whole_ratio_is_a_time_offset(golden, fps_in, phase):
    """Phase p of a non-whole ratio samples at p / fps_in + k / 20 s (augmentation by time offsets)."""
    T = 4 * fps_in
    m = ramp_motion(golden, T, 1 / fps_in)
    root, rot = skeleton.motion_to_pose(m)
    r2, q2 = skeleton.resample_pose(root, rot, fps_in, 20, phase)
    t_out = phase / fps_in + np.arange(len(r2)) / 20
    assert t_out[-1] <= (T - 1) / fps_in + 1e-9 < t_out[-1] + 1 / 20
    np.testing.assert_allclose(r2[:, 0], t_out * fps_in, atol=1e-9)
    np.testing.assert_allclose(q2[:, 1], np.stack([rz(a) for a in np.deg2rad(0.5 * t_out * fps_in)]), atol=1e-9)


def test_n_out_holds_the_last_frame(golden):
    """20 -> 30 fps for a whole clip: exactly n_out frames, times past the last input frame hold it."""
    m = ramp_motion(golden, 40, 1 / 20)
    root, rot = skeleton.motion_to_pose(m)
    r2, q2 = skeleton.resample_pose(root, rot, 20, 30, n_out=60)
    assert r2.shape == (60, 3) and q2.shape == (60, 4, 3, 3)
    np.testing.assert_allclose(r2[:, 0], np.minimum(np.arange(60) * 20 / 30, 39), atol=1e-9)
    np.testing.assert_array_equal(q2[::3], rot[::2])  # frames on input frames are copies
    np.testing.assert_array_equal(q2[-1], rot[-1])


def test_slerp_takes_the_shorter_arc(golden):
    """Two rotations 350 deg apart about Z are 10 deg apart: the midpoint is 5 deg past the first."""
    m = ramp_motion(golden, 2, 1 / 20)
    root, rot = skeleton.motion_to_pose(m)
    rot = rot.copy()
    rot[0, 1], rot[1, 1] = rz(np.deg2rad(175)), rz(np.deg2rad(-175))
    _, q2 = skeleton.resample_pose(root, rot, 20, 40, n_out=2)
    np.testing.assert_allclose(q2[1, 1], rz(np.deg2rad(180)), atol=1e-9)


@pytest.mark.parametrize(
    "fps_in, fps_out, T", [(60, 25, 301), (30, 20, 300), (30, 20, 301), (20, 30, 40), (60, 25, 2), (1 / 0.016667, 25, 120)]
)
def test_non_integer_ratio_interpolates(golden, fps_in, fps_out, T):
    m = ramp_motion(golden, T, 1 / fps_in)
    root, rot = skeleton.motion_to_pose(m)
    r2, q2 = skeleton.resample_pose(root, rot, fps_in, fps_out)
    nominal_in = round(fps_in)
    n_expected = int(np.floor((T - 1) * fps_out / nominal_in + 1e-9)) + 1  # frames at k/fps_out <= last input time
    assert r2.shape == (n_expected, 3) and q2.shape == (n_expected, 4, 3, 3)
    t_out = np.arange(n_expected) / fps_out
    # a linear root path stays linear: x = 1 cm per input frame
    np.testing.assert_allclose(r2[:, 0], t_out * nominal_in, atol=1e-9)
    np.testing.assert_allclose(r2[:, 1:], 0, atol=1e-12)
    # a constant rotation stays constant (Head), a steady turn stays steady (Spine)
    np.testing.assert_allclose(q2[:, 2], np.broadcast_to(rot[0, 2], q2[:, 2].shape), atol=1e-12)
    spine_deg = 0.5 * t_out * nominal_in
    np.testing.assert_allclose(q2[:, 1], np.stack([rz(a) for a in np.deg2rad(spine_deg)]), atol=1e-9)
    np.testing.assert_allclose(q2[:, 0], np.broadcast_to(np.eye(3), q2[:, 0].shape), atol=1e-12)


def test_resample_uses_nominal_rate_for_printed_frame_time(golden):
    """0.016667 s is 60 fps: a 10-minute clip resampled to 25 fps must not drift or gain a frame
    (with 1/0.016667 = 59.9988 taken literally it would end 0.45 cm off and one frame longer)."""
    T = 36003  # 600.033 s at 60 fps: 15001 frames at 25 fps (the 15002nd would be past the end)
    root = np.zeros((T, 3))
    root[:, 0] = np.arange(T)
    rot = np.broadcast_to(np.eye(3), (T, 4, 3, 3))
    r2, q2 = skeleton.resample_pose(root, rot, 1 / 0.016667, 25)
    assert r2.shape == (15001, 3)
    np.testing.assert_allclose(r2[:, 0], np.arange(15001) * 60 / 25, atol=1e-6)


def test_resample_motion_non_integer_writes_valid_bvh(golden):
    out = skeleton.resample_motion(ramp_motion(golden, 61, 1 / 30), 20)
    assert out.n_frames == 41 and out.frame_time == 0.05
    back = bvh.parse(bvh.dumps(out))
    np.testing.assert_allclose(back.values[:, 0], np.arange(41) * 1.5, atol=1e-6)


@pytest.mark.parametrize("fps_out", [24, 30, 60])
def test_resampling_valid_rotations_without_scipys_checks_gives_the_same_channels(seg_bvh_files, fps_out):
    """What ``GenerationRequest(fps=...)`` does (``valid=True``: proper rotations, scipy's
    orthogonalisation skipped, twice as fast) gives the checked path's BVH channels."""
    motion = bvh.read(seg_bvh_files[0])
    root, rot = skeleton.motion_to_pose(motion)
    root, rot = root[:200], rot[:200]
    out = {}
    for valid in (False, True):
        r, m = skeleton.resample_pose(root, rot, motion.fps, fps_out, n_out=150, valid=valid)
        out[valid] = skeleton.pose_to_motion(motion.skeleton, r, m, 1.0 / fps_out, valid=valid).values
    np.testing.assert_allclose(out[True], out[False], rtol=0, atol=1e-9)
