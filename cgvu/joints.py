"""Joint names: the one table of which named joints are the upper body and the wrists, for the
skeleton conventions the project meets (SeG, GENEA 2020 / Trinity, Mixamo, CMU, SMPL). Exact names
only, never substrings ("Spine" must not match "Spine1", "LeftHand" not "LeftHandThumb1").
Retargeting maps whole body parts by convention in ``cgvu.retarget``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from cgvu.errors import InputError

# ---------------------------------------------------------------------------------------------
# Joint sets
# ---------------------------------------------------------------------------------------------

# SeG mocap (51 joints): Collar = clavicle, Shoulder = upper-arm joint, Elbow, Wrist = hand root.
SEG_UPPER_BODY = (
    "Hips",
    "Chest",
    "Chest2",
    "Neck",
    "Head",
    "LeftCollar",
    "LeftShoulder",
    "LeftElbow",
    "LeftWrist",
    "RightCollar",
    "RightShoulder",
    "RightElbow",
    "RightWrist",
)
SEG_WRISTS = ("LeftWrist", "RightWrist")
# GENEA 2020 / Trinity (57 joints): Shoulder = clavicle, Arm = upper arm, ForeArm, Hand = wrist.
GENEA_UPPER_BODY = (
    "Hips",
    "Spine",
    "Spine1",
    "Spine2",
    "Spine3",
    "Neck",
    "Neck1",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
)
GENEA_WRISTS = ("LeftHand", "RightHand")

_CONVENTIONS = {"seg": (SEG_UPPER_BODY, SEG_WRISTS), "genea": (GENEA_UPPER_BODY, GENEA_WRISTS)}


def _convention(joint_names: Sequence[str]) -> str:
    """Which naming convention holds *all* of its upper-body names; ValueError if none does."""
    names = set(joint_names)
    found = [k for k, (upper, _) in _CONVENTIONS.items() if set(upper) <= names]
    if len(found) != 1:
        missing = {k: sorted(set(upper) - names) for k, (upper, _) in _CONVENTIONS.items()}
        raise InputError(
            f"joint names match no single known skeleton convention (found {found}); missing per convention: {missing}"
        )
    return found[0]


def upper_body_indices(joint_names: Sequence[str], include_hips: bool = True) -> np.ndarray:
    """Indices (K,) int64 of the upper-body joints, in the skeleton's joint order.

    The set is the field's: Hips, the spine chain, neck, head, and per side the clavicle, upper arm,
    forearm and hand root (wrist); no fingers, no legs, no props. SeG: 13 joints, GENEA: 16.
    ``include_hips=False`` drops the Hips (constant zero in hip-centric motion; use it for speed
    based metrics).
    """
    upper, _ = _CONVENTIONS[_convention(joint_names)]
    wanted = set(upper) - (set() if include_hips else {"Hips"})
    return np.array([j for j, n in enumerate(joint_names) if n in wanted], dtype=np.int64)


def wrist_indices(joint_names: Sequence[str]) -> np.ndarray:
    """Indices (2,) int64 of the (left, right) wrist joints (``find_wrists``: SeG ``*Wrist``, GENEA ``*Hand``, ...)."""
    return np.array(find_wrists(joint_names), dtype=np.int64)


# (left, right) wrist joint names, tried in this order; exact matches only (no substrings: in
# GENEA "LeftHand" would also match "LeftHandThumb1").
WRIST_NAMES: tuple[tuple[str, str], ...] = (
    ("LeftWrist", "RightWrist"),  # SeG (MOCCA)
    ("LeftHand", "RightHand"),  # GENEA 2020, Mixamo, CMU
    ("mixamorig:LeftHand", "mixamorig:RightHand"),
    ("left_wrist", "right_wrist"),  # SMPL
    ("L_Wrist", "R_Wrist"),
    ("LeftWrist_1", "RightWrist_1"),
)


def find_wrists(joint_names: Sequence[str]) -> tuple[int, int]:
    """(left, right) wrist joint indices, by exact name (see ``WRIST_NAMES``)."""
    names = list(joint_names)
    for left, right in WRIST_NAMES:
        if left in names and right in names:
            return names.index(left), names.index(right)
    tried = ", ".join(f"{a}/{b}" for a, b in WRIST_NAMES)
    raise InputError(f"no wrist joints found among {len(names)} joint names; tried {tried}")
