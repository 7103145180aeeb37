"""Forward kinematics and the pose representation on top of a BVH skeleton.

A pose here is (root position (3,), per-joint local rotation matrices (J, 3, 3)). Joint positions
follow the BVH rule: ``p_j = p_parent + G_parent @ offset_j`` and ``G_j = G_parent @ R_j``, with the
root placed at its position channels (plus its OFFSET). Vectorised over frames; the only Python
loop is over joints (tens), never over frames.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cgvu import rotations
from cgvu.bvh import POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton
from cgvu.errors import InputError


def motion_to_pose(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """-> root position (T, 3) in file units, local rotations (T, J, 3, 3)."""
    sk = motion.skeleton
    T = motion.n_frames
    rot = np.empty((T, sk.n_joints, 3, 3))
    root_pos = np.zeros((T, 3))
    for j, sl in enumerate(sk.channel_slices()):
        chans = sk.channels[j]
        vals = motion.values[:, sl]
        rot_idx = [k for k, c in enumerate(chans) if c in ROTATION_CHANNELS]
        if len(rot_idx) == 3:
            rot[:, j] = rotations.euler_to_matrix(np.deg2rad(vals[:, rot_idx]), sk.rotation_order(j))
        elif not rot_idx:
            rot[:, j] = np.eye(3)
        else:
            raise InputError(f"joint {sk.names[j]!r} has {len(rot_idx)} rotation channels; need 0 or 3")
        if j == 0:
            for k, c in enumerate(chans):
                if c in POSITION_CHANNELS:
                    root_pos[:, POSITION_CHANNELS.index(c)] = vals[:, k]
    return root_pos, rot


def pose_to_motion(
    skeleton: Skeleton, root_pos: np.ndarray, rot: np.ndarray, frame_time: float, decimals: int | None = 6, valid: bool = False
) -> Motion:
    """Inverse of :func:`motion_to_pose`: (T, 3), (T, J, 3, 3) -> Motion in the skeleton's layout.

    Position channels of non-root joints (rare) are filled with the joint's OFFSET, their rest value.
    ``valid``: see :func:`cgvu.rotations.matrix_to_euler`.
    """
    root_pos, rot = np.asarray(root_pos), np.asarray(rot)
    _check_pose(skeleton, root_pos, rot)
    return Motion(skeleton, pose_channels(skeleton, root_pos, rot, valid), frame_time, decimals=decimals)


def pose_channels(skeleton: Skeleton, root_pos: np.ndarray, rot: np.ndarray, valid: bool = False) -> np.ndarray:
    """The BVH channel values (T, C) of a pose (T, 3), (T, J, 3, 3); any leading frame count.
    Joints sharing a rotation order are converted to Euler angles in one call (element by
    element the same numbers as one joint at a time). ``valid``: see
    :func:`cgvu.rotations.matrix_to_euler` (the generator's Gram-Schmidt output is)."""
    T = rot.shape[0]
    values = np.zeros((T, skeleton.n_channels))
    starts = [sl.start for sl in skeleton.channel_slices()]
    by_order: dict[str, list[tuple[int, list[int]]]] = {}
    for j, chans in enumerate(skeleton.channels):
        rot_idx = [k for k, c in enumerate(chans) if c in ROTATION_CHANNELS]
        if len(rot_idx) == 3:
            by_order.setdefault(skeleton.rotation_order(j), []).append((j, rot_idx))
        for k, c in enumerate(chans):
            if c in POSITION_CHANNELS:
                axis = POSITION_CHANNELS.index(c)
                values[:, starts[j] + k] = root_pos[:, axis] if j == 0 else skeleton.offsets[j, axis]
    for order, joints in by_order.items():
        js = [j for j, _ in joints]
        deg = np.rad2deg(rotations.matrix_to_euler(rot[:, js], order, valid))  # (T, n, 3)
        cols = np.array([[starts[j] + k for k in idx] for j, idx in joints])  # (n, 3)
        values[:, cols] = deg
    return values


def _check_pose(skeleton: Skeleton, root_pos: np.ndarray, rot: np.ndarray) -> None:
    J = skeleton.n_joints
    if rot.ndim != 4 or rot.shape[1:] != (J, 3, 3):
        raise ValueError(f"rotations must be (T, {J}, 3, 3), got {tuple(rot.shape)}")
    if root_pos.shape != (rot.shape[0], 3):
        raise ValueError(f"root positions must be ({rot.shape[0]}, 3) to match the rotations, got {tuple(root_pos.shape)}")


def forward_kinematics(skeleton: Skeleton, root_pos: np.ndarray, rot: np.ndarray, end_sites: bool = False) -> np.ndarray:
    """Global joint positions (T, J, 3) (file units; cm for our data).

    With ``end_sites=True`` the End Site positions are appended after the J joints, in joint order
    (see :func:`end_site_parents`).
    """
    root_pos, rot = np.asarray(root_pos), np.asarray(rot)
    _check_pose(skeleton, root_pos, rot)
    T, J = rot.shape[:2]
    glob = np.empty_like(rot)
    pos = np.empty((T, J, 3))
    for j in range(J):
        p = skeleton.parents[j]
        if p < 0:
            glob[:, j] = rot[:, j]
            pos[:, j] = root_pos + skeleton.offsets[j]
        else:
            glob[:, j] = glob[:, p] @ rot[:, j]
            pos[:, j] = pos[:, p] + glob[:, p] @ skeleton.offsets[j]
    if not end_sites:
        return pos
    ends = [pos[:, j] + glob[:, j] @ e for j, e in enumerate(skeleton.end_sites) if e is not None]
    return np.concatenate([pos, np.stack(ends, axis=1)], axis=1) if ends else pos


def end_site_parents(skeleton: Skeleton) -> list[int]:
    """Joint index owning each End Site, in the order forward_kinematics appends them."""
    return [j for j, e in enumerate(skeleton.end_sites) if e is not None]


def motion_positions(motion: Motion) -> np.ndarray:
    """Joint positions (T, J, 3) of a BVH motion."""
    return forward_kinematics(motion.skeleton, *motion_to_pose(motion))


def resample_pose(
    root_pos: np.ndarray,
    rot: np.ndarray,
    fps_in: float,
    fps_out: float,
    phase: int = 0,
    n_out: int | None = None,
    valid: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Resample a pose sequence from ``fps_in`` to ``fps_out``.

    Method (documented choice): when ``fps_in`` is an integer multiple ``m`` of ``fps_out`` (60 -> 20,
    the GENEA 2020 convention) keep every m-th frame starting at ``phase`` (0 <= phase < m; the
    phase-shifted copies serve as augmentation, as in StyleGestures). Otherwise sample at times
    ``phase / fps_in + k / fps_out`` (k = 0, 1, ... while the time is at most (T - 1) / fps_in, the
    time of the last input frame), rotations by per-joint quaternion slerp and root positions
    linearly; both rules give the same frames where both apply. For a non-whole ratio ``phase`` is
    thus a time offset of whole input frames (30 -> 20 fps: phase 1 starts 33 ms in), 0 <= phase <
    ceil(ratio). ``n_out`` asks for exactly that many output frames; times past the last input
    frame hold it (how a 20 fps result becomes a 30 fps file of the same duration). An ``fps_in``
    within 1e-4 of a whole number is taken as that number (a printed ``Frame Time: 0.016667`` is
    60 fps), so long clips do not drift. ``valid``: see :func:`cgvu.rotations.matrix_to_euler`.
    """
    root_pos, rot = np.asarray(root_pos), np.asarray(rot)
    T = rot.shape[0]
    if not (fps_in > 0 and fps_out > 0):
        raise ValueError(f"frame rates must be positive, got fps_in={fps_in}, fps_out={fps_out}")
    fps_in, fps_out = _nominal_fps(fps_in), _nominal_fps(fps_out)
    m, whole, n_phase = _ratio(fps_in, fps_out)
    if not 0 <= phase < n_phase:
        raise ValueError(f"phase must be in [0, {n_phase}) for {fps_in:g} -> {fps_out:g} fps, got {phase}")
    if whole and n_out is None:
        return root_pos[phase::m], rot[phase::m]
    if T == 0:
        return root_pos[:0].copy(), rot[:0].copy()
    t_last = (T - 1) / fps_in
    t0 = phase / fps_in
    if n_out is None:
        n_out = int(np.floor((t_last - t0) * fps_out + 1e-9)) + 1 if t_last >= t0 else 0
    t_out = t0 + np.arange(n_out) / fps_out
    return _interpolate(root_pos, rot, t_out * fps_in, valid)


def _ratio(fps_in: float, fps_out: float) -> tuple[int, bool, int]:
    """(m, whole, number of phases): m = round(fps_in / fps_out); whole when the ratio is m (to
    printed precision: 0.016667 s is 60 fps); phases: m when whole, else ceil(ratio)."""
    ratio = fps_in / fps_out
    m = round(ratio)
    whole = m >= 1 and abs(ratio - m) < 1e-3 * m
    return m, whole, m if whole else max(1, int(np.ceil(ratio - 1e-9)))


def phases(fps_in: float, fps_out: float, n: int) -> list[int]:
    """Up to ``n`` phases of ``resample_pose`` for augmentation, spread evenly over one output frame:
    60 -> 20 fps, n 3: [0, 1, 2]; 120 -> 20: [0, 2, 4]; 30 -> 20: [0, 1] (0 and 33 ms); 20 -> 20: [0]."""
    _, _, available = _ratio(_nominal_fps(fps_in), _nominal_fps(fps_out))
    k = max(1, min(int(n), available))
    return sorted({int(v) for v in np.floor(np.arange(k) * available / k)})


def _interpolate(root_pos: np.ndarray, rot: np.ndarray, x: np.ndarray, valid: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Pose at fractional input-frame positions ``x`` (n,), clamped to [0, T - 1]: root linearly,
    every joint's rotation by quaternion slerp along the shorter arc, all joints and frames at once."""
    T, J = rot.shape[:2]
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, T - 1)
    i0 = np.minimum(np.floor(x + 1e-9).astype(int), T - 1)
    i1 = np.minimum(i0 + 1, T - 1)
    f = np.clip(x - i0, 0.0, 1.0)
    exact = f < 1e-9
    root = root_pos[i0] + (root_pos[i1] - root_pos[i0]) * f[:, None]
    q = Rotation.from_matrix(rot.reshape(-1, 3, 3), assume_valid=valid).as_quat().reshape(T, J, 4)
    q0, q1 = q[i0], q[i1]  # (n, J, 4)
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    ff = f[:, None, None]
    small = sin_t < 1e-6
    w0 = np.where(small, 1 - ff, np.sin((1 - ff) * theta) / np.where(small, 1, sin_t))
    w1 = np.where(small, ff, np.sin(ff * theta) / np.where(small, 1, sin_t))
    qi = w0 * q0 + w1 * q1
    out = Rotation.from_quat(qi.reshape(-1, 4)).as_matrix().reshape(len(x), J, 3, 3)
    out[exact] = rot[i0[exact]]  # frames that fall on an input frame are copied, not re-derived
    return root, out


def _nominal_fps(fps: float) -> float:
    """``fps``, or the whole number it is within 1e-4 (relative) of: frame times are printed with
    6 decimals, so 1 / 0.016667 = 59.9988 stands for 60."""
    whole = round(fps)
    return float(whole) if whole >= 1 and abs(fps - whole) <= 1e-4 * fps else float(fps)


def resample_motion(motion: Motion, fps_out: float, phase: int = 0) -> Motion:
    """A Motion at ``fps_out`` (see :func:`resample_pose` for the method)."""
    root, rot = resample_pose(*motion_to_pose(motion), motion.fps, fps_out, phase)
    return pose_to_motion(motion.skeleton, root, rot, 1.0 / fps_out, decimals=motion.decimals)
