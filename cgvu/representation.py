"""The model's pose vector and its inverse.

A pose vector (D,) = [root offset (3), 6D rotation of every joint (J x 6)], D = 3 + 6 J.

* 6D: the first two rows of each joint's local rotation matrix (paper sec. 3.1; see
  ``cgvu.rotations``), for *every* joint in the skeleton, fingers and legs included.
* Root motion (decision; the paper is silent): the root's *orientation* is a joint like any other;
  its *translation* is modelled as the offset (cm) from the training corpus' mean root position.
  Speakers in GENEA 2020 and SeG stand in place (SeG: about 1.6 cm drift per take), so an absolute
  offset cannot drift away the way integrated velocities can.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgvu import rotations
from cgvu.bvh import Motion, Skeleton
from cgvu.skeleton import motion_to_pose, pose_to_motion, resample_pose

ROOT_DIMS = 3


def pose_dim(skeleton: Skeleton) -> int:
    """Length D of a pose vector for ``skeleton``: 3 root offset values plus 6 per joint."""
    return ROOT_DIMS + 6 * skeleton.n_joints


@dataclass
class PoseCodec:
    """Converts between (root position, rotations) and pose vectors for one skeleton; see the module docstring."""

    skeleton: Skeleton
    root_mean: np.ndarray  # (3,) cm

    def encode(self, root_pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """(T, 3), (T, J, 3, 3) -> (T, D) float32."""
        T = rot.shape[0]
        d6 = rotations.matrix_to_6d(rot).reshape(T, -1)
        return np.concatenate([root_pos - self.root_mean, d6], axis=1).astype(np.float32)

    def decode(self, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., T, D) -> root (..., T, 3), rotations (..., T, J, 3, 3) (Gram-Schmidt)."""
        vec = np.asarray(vec, dtype=np.float64)
        J = self.skeleton.n_joints
        if vec.shape[-1] != pose_dim(self.skeleton):
            raise ValueError(f"pose vectors must have {pose_dim(self.skeleton)} dims for this skeleton, got {vec.shape[-1]}")
        root = vec[..., :ROOT_DIMS] + self.root_mean
        rot = rotations.sixd_to_matrix(vec[..., ROOT_DIMS:].reshape(*vec.shape[:-1], J, 6))
        return root, rot

    def to_motion(self, vec: np.ndarray, fps: float = 20.0, decimals: int = 6) -> Motion:
        """(T, D) -> Motion in the skeleton's own channel layout."""
        root, rot = self.decode(vec)
        return pose_to_motion(self.skeleton, root, rot, 1.0 / fps, decimals=decimals)


def motion_to_pose_at(motion: Motion, fps: float, phase: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A BVH motion as (root (T, 3), rotations (T, J, 3, 3)) at ``fps`` (see resample_pose)."""
    root, rot = motion_to_pose(motion)
    return resample_pose(root, rot, motion.fps, fps, phase)
