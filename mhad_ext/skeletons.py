"""Joint sets, their parents, and the mappings between them.

Every position array in mhad_ext is (frames, joints, 3) in mm; the joint axis follows one of
the skeletons below, and every shard records the skeleton's joint names and parents.

- ``BODY_25``: OpenPose's 25 keypoints (FORMATS.md §2), rooted at the Neck as OpenPose draws it.
- ``MHAD_BVH``: the 35 positions of the MHAD ``skl_*.bvh`` files: 30 joints with channels and 5
  End Sites, in file order (FORMATS.md §1). End Sites are named ``<parent>_Site``.
- ``MHAD16``: the 16 joints shared by BODY_25 and the MHAD mocap skeleton, in the order of the
  authors' published release (FORMATS.md §3, where the order is inferred from bone lengths).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """A named joint set: ``joint_names[i]`` has parent ``parents[i]`` (-1 for the root)."""

    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]

    def __post_init__(self):
        n = len(self.joint_names)
        if n != len(self.parents):
            raise ValueError(f"skeleton {self.name}: {n} names but {len(self.parents)} parents")
        if len(set(self.joint_names)) != n:
            raise ValueError(f"skeleton {self.name}: joint names are not unique")
        if sum(p == -1 for p in self.parents) != 1:
            raise ValueError(f"skeleton {self.name}: needs exactly one root (parent -1)")
        for i in range(n):  # every chain must reach the root without a cycle
            seen, j = set(), i
            while j != -1:
                if j in seen or not -1 <= self.parents[j] < n:
                    raise ValueError(f"skeleton {self.name}: joint {i} does not reach the root")
                seen.add(j)
                j = self.parents[j]

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def index(self, joint: str) -> int:
        """Index of ``joint``; KeyError naming the skeleton and its joints if absent."""
        try:
            return self.joint_names.index(joint)
        except ValueError:
            raise KeyError(f"skeleton {self.name} has no joint {joint!r}; it has "
                           f"{', '.join(self.joint_names)}") from None

    def bones(self) -> list[tuple[int, int]]:
        """(child, parent) index pairs, one per non-root joint, in joint order."""
        return [(i, p) for i, p in enumerate(self.parents) if p >= 0]

    def bone_lengths_mm(self, positions_mm: np.ndarray) -> np.ndarray:
        """Bone lengths (..., n_bones) in mm of (..., J, 3) positions, in ``bones()`` order."""
        child, parent = np.array(self.bones()).T
        return np.linalg.norm(positions_mm[..., child, :] - positions_mm[..., parent, :], axis=-1)


BODY_25 = Skeleton(
    "BODY_25",
    ("Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
     "MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar",
     "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel"),
    (1, -1, 1, 2, 3, 1, 5, 6, 1, 8, 9, 10, 8, 12, 13, 0, 0, 15, 16, 14, 19, 14, 11, 22, 11),
)

MHAD_BVH = Skeleton(
    "MHAD_BVH",
    ("Hips", "spine", "spine1", "spine2", "Neck", "Head", "Head_Site",
     "RightShoulder", "RightArm", "RightArmRoll", "RightForeArm", "RightForeArmRoll",
     "RightHand", "RightHand_Site",
     "LeftShoulder", "LeftArm", "LeftArmRoll", "LeftForeArm", "LeftForeArmRoll",
     "LeftHand", "LeftHand_Site",
     "RightUpLeg", "RightUpLegRoll", "RightLeg", "RightLegRoll", "RightFoot", "RightToeBase",
     "RightToeBase_Site",
     "LeftUpLeg", "LeftUpLegRoll", "LeftLeg", "LeftLegRoll", "LeftFoot", "LeftToeBase",
     "LeftToeBase_Site"),
    (-1, 0, 1, 2, 3, 4, 5,
     3, 7, 8, 9, 10, 11, 12,
     3, 14, 15, 16, 17, 18, 19,
     0, 21, 22, 23, 24, 25, 26,
     0, 28, 29, 30, 31, 32, 33),
)

MHAD16 = Skeleton(
    "MHAD16",
    ("MidHip", "LHip", "LKnee", "LAnkle", "LToe", "RHip", "RKnee", "RAnkle", "RToe",
     "Neck", "LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow", "RWrist"),
    (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 9, 13, 14),
)

SKELETONS: dict[str, Skeleton] = {s.name: s for s in (BODY_25, MHAD_BVH, MHAD16)}


def get_skeleton(name: str) -> Skeleton:
    """The skeleton called ``name``; KeyError listing the known ones otherwise."""
    try:
        return SKELETONS[name]
    except KeyError:
        raise KeyError(f"unknown skeleton {name!r}; known: {', '.join(SKELETONS)}") from None
