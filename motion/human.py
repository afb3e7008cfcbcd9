"""``HumanMotion``: a human (mocap) skeleton clip in world coordinates, before retargeting.

Everything is **global** and **Z-up** (x forward-ish, z up, right-handed), in metres:
``positions`` (T, J, 3) are world joint positions and ``rotations`` (T, J, 3, 3) (optional)
are world-from-joint rotation matrices. ``parents[j]`` is the index of joint ``j``'s parent
(-1 for a root); parents come before their children.

Readers (e.g. :func:`motion.io.bvh.read_bvh`) convert units and up-axis on the way in, so
downstream code never has to guess.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from motion.format import MotionValidationError

__all__ = ["HumanMotion"]

# Substrings (lower case) that mark joints used by ``height()``.
_HEAD_TOP_HINTS = ("head_end", "headend", "head_top", "headtop", "head_site", "headsite")
_HEAD_HINTS = ("head",)
_FOOT_HINTS = ("foot", "toe", "ankle", "heel")
_HEIGHT_FRAMES = 10  # "the first frames" used for the standing-height estimate


@dataclass
class HumanMotion:
    """Human skeleton motion.

    fps: frames per second (> 0); joint_names (J,); parents (J,) parent index or -1;
    positions (T, J, 3) global joint positions [m], Z-up world; rotations (T, J, 3, 3) global
    joint rotation matrices (world from joint frame, Z-up) or None.
    """

    fps: float
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    positions: np.ndarray
    rotations: np.ndarray | None = None
    name: str = "human_motion"
    meta: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(np.shape(self.positions)[0]) if np.ndim(self.positions) else 0

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(
                f"joint {name!r} not in motion {self.name!r}; available joints: {', '.join(self.joint_names)}"
            ) from None

    def joint(self, name: str) -> np.ndarray:
        """(T, 3) world positions of joint ``name``; KeyError lists the available names."""
        return self.positions[:, self.joint_index(name)]

    def slice(self, start: int, stop: int | None = None) -> HumanMotion:
        s = slice(start, stop)
        return replace(
            self,
            positions=self.positions[s],
            rotations=None if self.rotations is None else self.rotations[s],
            meta=dict(self.meta),
        )

    def resample(self, fps: float, rotation_method: str = "slerp") -> HumanMotion:
        """The same motion at ``fps`` over [0, duration].

        Positions are interpolated linearly; rotations by ``rotation_method``: ``"slerp"``
        (per joint, between the two neighbouring frames) or ``"nearest"`` (nearest frame).
        """
        if not np.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps must be a finite number > 0, got {fps}")
        if rotation_method not in ("slerp", "nearest"):
            raise ValueError(f"rotation_method must be 'slerp' or 'nearest', got {rotation_method!r}")
        if abs(fps - self.fps) < 1e-9:
            return replace(self, meta=dict(self.meta))
        n_src = self.num_frames
        n_new = int(np.floor(self.duration * fps + 1e-9)) + 1
        t = np.arange(n_new) / fps * self.fps  # in source frames
        i0 = np.clip(np.floor(t).astype(int), 0, n_src - 1)
        i1 = np.clip(i0 + 1, 0, n_src - 1)
        a = t - i0
        positions = self.positions[i0] + (self.positions[i1] - self.positions[i0]) * a[:, None, None]
        rotations = None
        if self.rotations is not None:
            if rotation_method == "nearest":
                rotations = self.rotations[np.clip(np.rint(t).astype(int), 0, n_src - 1)].copy()
            else:
                r0 = self.rotations[i0]
                delta = np.swapaxes(r0, -1, -2) @ self.rotations[i1]  # R0^T R1, per joint
                rotvec = Rotation.from_matrix(delta.reshape(-1, 3, 3)).as_rotvec().reshape(n_new, -1, 3)
                step = Rotation.from_rotvec((rotvec * a[:, None, None]).reshape(-1, 3)).as_matrix()
                rotations = r0 @ step.reshape(r0.shape)
        meta = dict(self.meta)
        meta["resampled_from_fps"] = float(self.fps)
        return replace(self, fps=float(fps), positions=positions, rotations=rotations, meta=meta)

    def validate(self, source: str = "<HumanMotion>") -> HumanMotion:
        """Check the contract; raise MotionValidationError naming source, field and frame."""

        def fail(field_name: str, message: str) -> None:
            raise MotionValidationError(f"{source}: field '{field_name}' {message}")

        if not np.isfinite(self.fps) or self.fps <= 0:
            fail("fps", f"must be a finite number > 0, got {self.fps}")
        n_joints = len(self.joint_names)
        if len(set(self.joint_names)) != n_joints:
            dupes = sorted({n for n in self.joint_names if self.joint_names.count(n) > 1})
            fail("joint_names", f"has duplicate names: {dupes}")
        if len(self.parents) != n_joints:
            fail("parents", f"must have one entry per joint ({n_joints}), got {len(self.parents)}")
        for j, p in enumerate(self.parents):
            if not (-1 <= p < n_joints):
                fail(
                    "parents",
                    f"joint {j} ({self.joint_names[j]}): parent index {p} out of range [-1, {n_joints})",
                )
            if p == j:
                fail("parents", f"joint {j} ({self.joint_names[j]}) is its own parent")
        n = self.num_frames
        if n < 1:
            fail("positions", "has no frames")
        if np.shape(self.positions) != (n, n_joints, 3):
            fail(
                "positions",
                f"must have shape (T, J, 3) = ({n}, {n_joints}, 3), got {np.shape(self.positions)}",
            )
        bad = ~np.isfinite(self.positions)
        if bad.any():
            frame = _first_bad_frame(bad)
            j = int(np.argmax(bad[frame].any(axis=-1)))
            fail("positions", f"frame {frame}: non-finite value (joint {self.joint_names[j]})")
        if self.rotations is not None:
            if np.shape(self.rotations) != (n, n_joints, 3, 3):
                fail(
                    "rotations",
                    f"must have shape (T, J, 3, 3) = ({n}, {n_joints}, 3, 3), got {np.shape(self.rotations)}",
                )
            bad = ~np.isfinite(self.rotations)
            if bad.any():
                frame = _first_bad_frame(bad)
                j = int(np.argmax(bad[frame].reshape(n_joints, -1).any(axis=-1)))
                fail("rotations", f"frame {frame}: non-finite value (joint {self.joint_names[j]})")
        return self

    def lowest_point_z(self) -> np.ndarray:
        """(T,) the lowest joint height per frame [m]."""
        return self.positions[..., 2].min(axis=1)

    def height(self) -> float:
        """Estimated standing height [m] from the first frames.

        With a head joint (a head-top / head end-site joint preferred) and foot joints (names
        containing foot / toe / ankle / heel): max over the first frames of head z minus the
        lowest foot z of that frame. Otherwise the z extent of the first frame's bounding box.
        """
        first = self.positions[: min(self.num_frames, _HEIGHT_FRAMES)]
        lower = [n.lower() for n in self.joint_names]
        head = next((i for i, n in enumerate(lower) if any(h in n for h in _HEAD_TOP_HINTS)), None)
        if head is None:
            head = next((i for i, n in enumerate(lower) if any(h in n for h in _HEAD_HINTS)), None)
        feet = [i for i, n in enumerate(lower) if any(h in n for h in _FOOT_HINTS)]
        if head is not None and feet:
            return float(np.max(first[:, head, 2] - first[:, feet, 2].min(axis=1)))
        z = first[0, :, 2]
        return float(z.max() - z.min())


def _first_bad_frame(bad: np.ndarray) -> int:
    return int(np.argmax(bad.reshape(len(bad), -1).any(axis=1)))
