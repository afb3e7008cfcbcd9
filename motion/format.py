"""``RobotMotion``: the one reference-motion type every layer speaks, and its ``.npz`` file.

A motion is a root trajectory plus the active robot's joint angles in its config's order
(23 for the wrist-locked G1; ``remap_joints`` moves a motion of the other G1 across). Velocities
are derived (finite differences), never stored twice. Files are plain ``.npz`` (no pickle:
``np.load(..., allow_pickle=False)``) and every load is validated: a bad file gives one
error naming the file, the field and the first offending frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from robot import rotations
from robot.config import ROBOTS, assets_dir, load_robot_config

QUAT_NORM_TOL = 1e-3
JOINT_LIMIT_TOL = 1e-3  # rad; retargeted data often sits on a limit up to rounding


def read_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, never unpickling: a missing file raises
    FileNotFoundError, anything else unreadable (zip errors, pickled object arrays) a
    MotionValidationError naming the file and ``what`` it should have been."""
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 -- zip/format errors, pickled object arrays
        raise MotionValidationError(f"{path}: not a readable {what} .npz ({exc})") from exc


class MotionValidationError(ValueError):
    """A motion file or array that breaks the RobotMotion contract."""


@dataclass
class RobotMotion:
    """G1 reference motion.

    fps: frames per second (> 0); root_pos (T, 3) world pelvis position [m];
    root_quat (T, 4) pelvis orientation, **wxyz**, unit; dof_pos (T, num_dof) joint angles [rad]
    in ``joint_names`` order; contact_mask (T, 2) left/right foot contact in [0, 1].
    contact_wrench (T, 2, 6) or None: per foot, the force [N] and the moment [N m] about the
    foot frame's origin, both in world axes, that the floor exerts on it, where a trajectory
    optimisation (``motion optimize``) planned them; None for a kinematic motion. Any edit
    of the kinematics drops it (it would no longer balance them).
    """

    fps: float
    root_pos: np.ndarray
    root_quat: np.ndarray
    dof_pos: np.ndarray
    contact_mask: np.ndarray
    joint_names: tuple[str, ...] = field(default_factory=lambda: load_robot_config().joint_names)
    name: str = "motion"
    meta: dict = field(default_factory=dict)
    contact_wrench: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return len(self.root_pos)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    @property
    def dof_vel(self) -> np.ndarray:
        return _gradient(self.dof_pos, self.dt)

    @property
    def root_lin_vel(self) -> np.ndarray:
        """World-frame pelvis linear velocity (T, 3)."""
        return _gradient(self.root_pos, self.dt)

    @property
    def root_ang_vel(self) -> np.ndarray:
        """World-frame pelvis angular velocity (T, 3)."""
        return rotations.angular_velocity(self.root_quat, self.dt)

    def validate(self, source: str = "<RobotMotion>") -> RobotMotion:
        validate_motion(self, source)
        return self

    def slice(self, start: int, stop: int | None = None) -> RobotMotion:
        s = slice(start, stop)
        return replace(
            self,
            root_pos=self.root_pos[s],
            root_quat=self.root_quat[s],
            dof_pos=self.dof_pos[s],
            contact_mask=self.contact_mask[s],
            contact_wrench=None if self.contact_wrench is None else self.contact_wrench[s],
        )

    def resample(self, fps: float) -> RobotMotion:
        """The same motion at ``fps``: linear interpolation, slerp for the root rotation.

        The new clip spans [0, duration]; the contact mask takes the nearest frame, the
        contact wrench is interpolated linearly.
        """
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        if abs(fps - self.fps) < 1e-9:
            return replace(self)
        n_new = int(np.floor(self.duration * fps + 1e-9)) + 1
        t = np.arange(n_new) / fps * self.fps  # in source frames
        i0 = np.clip(np.floor(t).astype(int), 0, self.num_frames - 1)
        i1 = np.clip(i0 + 1, 0, self.num_frames - 1)
        a = t - i0

        def lerp(x: np.ndarray) -> np.ndarray:
            return x[i0] + (x[i1] - x[i0]) * a.reshape(-1, *(1,) * (x.ndim - 1))

        nearest = np.clip(np.rint(t).astype(int), 0, self.num_frames - 1)
        return replace(
            self,
            fps=float(fps),
            root_pos=lerp(self.root_pos),
            root_quat=rotations.slerp(self.root_quat[i0], self.root_quat[i1], a),
            dof_pos=lerp(self.dof_pos),
            contact_mask=self.contact_mask[nearest].copy(),
            contact_wrench=None if self.contact_wrench is None else lerp(self.contact_wrench),
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        self.validate(str(path))
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(
            path,
            fps=np.float64(self.fps),
            root_pos=self.root_pos,
            root_quat=self.root_quat,
            dof_pos=self.dof_pos,
            contact_mask=self.contact_mask,
            joint_names=np.array(self.joint_names, dtype=str),
            name=np.array(self.name, dtype=str),
            meta=np.array(json.dumps(self.meta), dtype=str),
            **({} if self.contact_wrench is None else {"contact_wrench": self.contact_wrench}),
        )
        return path

    @classmethod
    def load(cls, path: str | Path, arrays: dict[str, np.ndarray] | None = None) -> RobotMotion:
        """The motion in ``path`` (``arrays``: the file's arrays when already read)."""
        path = Path(path)
        arrays = read_npz(path, "RobotMotion") if arrays is None else arrays
        required = ("fps", "root_pos", "root_quat", "dof_pos", "contact_mask")
        for key in required:
            if key not in arrays:
                raise MotionValidationError(f"{path}: field '{key}' is missing")
        fps = arrays["fps"]
        if fps.shape != ():
            raise MotionValidationError(f"{path}: field 'fps' must be a scalar, got shape {fps.shape}")
        names = load_robot_config().joint_names
        dof = arrays["dof_pos"].astype(float)
        if "joint_names" in arrays:
            stored = tuple(str(n) for n in np.atleast_1d(arrays["joint_names"]))
            if dof.ndim == 2 and dof.shape[1] == len(stored):  # else validation names the shape
                dof = remap_joints(dof, stored, names, str(path))
            else:
                names = stored
        motion = cls(
            fps=float(fps),
            root_pos=arrays["root_pos"].astype(float),
            root_quat=arrays["root_quat"].astype(float),
            dof_pos=dof,
            contact_mask=arrays["contact_mask"].astype(float),
            joint_names=names,
            name=str(arrays["name"]) if "name" in arrays else path.stem,
            meta=json.loads(str(arrays["meta"])) if "meta" in arrays else {},
            contact_wrench=arrays["contact_wrench"].astype(float) if "contact_wrench" in arrays else None,
        )
        return motion.validate(str(path))


def _gradient(x: np.ndarray, dt: float) -> np.ndarray:
    if len(x) < 2:
        return np.zeros_like(x)
    return np.gradient(x, dt, axis=0)


def _first_bad_frame(bad: np.ndarray) -> int:
    rows = bad.reshape(len(bad), -1).any(axis=1)
    return int(np.argmax(rows))


def validate_motion(m: RobotMotion, source: str = "<RobotMotion>") -> None:
    """Check the RobotMotion contract; raise MotionValidationError naming field and frame."""

    def fail(field_name: str, message: str) -> None:
        raise MotionValidationError(f"{source}: field '{field_name}' {message}")

    if not np.isfinite(m.fps) or m.fps <= 0:
        fail("fps", f"must be a finite number > 0, got {m.fps}")
    cfg = load_robot_config()
    if tuple(m.joint_names) != cfg.joint_names:
        fail(
            "joint_names",
            f"must be the robot's {cfg.num_dof} joints in config order, got {list(m.joint_names)}",
        )
    n = len(m.root_pos) if np.ndim(m.root_pos) else 0
    if n < 1:
        fail("root_pos", "has no frames")
    expected = {
        "root_pos": (n, 3),
        "root_quat": (n, 4),
        "dof_pos": (n, cfg.num_dof),
        "contact_mask": (n, 2),
    }
    for key, shape in expected.items():
        value = getattr(m, key)
        if np.shape(value) != shape:
            fail(key, f"must have shape {shape} (T={n} frames), got {np.shape(value)}")
        bad = ~np.isfinite(value)
        if bad.any():
            fail(key, f"frame {_first_bad_frame(bad)}: non-finite value")
    if m.contact_wrench is not None:
        if np.shape(m.contact_wrench) != (n, 2, 6):
            fail(
                "contact_wrench",
                f"must have shape {(n, 2, 6)} (T={n} frames), got {np.shape(m.contact_wrench)}",
            )
        bad = ~np.isfinite(m.contact_wrench)
        if bad.any():
            fail("contact_wrench", f"frame {_first_bad_frame(bad)}: non-finite value")
    norm_error = np.abs(np.linalg.norm(m.root_quat, axis=1) - 1.0)
    if (norm_error > QUAT_NORM_TOL).any():
        frame = int(np.argmax(norm_error > QUAT_NORM_TOL))
        fail("root_quat", f"frame {frame}: quaternion norm {np.linalg.norm(m.root_quat[frame]):.6f} is not 1")
    below = m.dof_pos < cfg.dof_lower - JOINT_LIMIT_TOL
    above = m.dof_pos > cfg.dof_upper + JOINT_LIMIT_TOL
    if (below | above).any():
        frame = _first_bad_frame(below | above)
        j = int(np.argmax((below | above)[frame]))
        fail(
            "dof_pos",
            f"frame {frame}: joint {cfg.joint_names[j]} = {m.dof_pos[frame, j]:.4f} rad is outside "
            f"[{cfg.dof_lower[j]:.4f}, {cfg.dof_upper[j]:.4f}]",
        )
    if ((m.contact_mask < 0) | (m.contact_mask > 1)).any():
        fail(
            "contact_mask",
            f"frame {_first_bad_frame((m.contact_mask < 0) | (m.contact_mask > 1))}: values must lie in [0, 1]",
        )


def remap_joints(
    dof_pos: np.ndarray,
    names: tuple[str, ...],
    target: tuple[str, ...] | None = None,
    source: str = "<motion>",
    velocities: bool = False,
) -> np.ndarray:
    """(T, K) joint angles named ``names`` as (T, len(target)) in ``target``'s order
    (default: the active robot's joints). Joints ``target`` lacks are dropped (a 29-DoF
    motion on the wrist-locked G1); target joints the motion lacks must be joints the
    wrist-locked G1 locks (its wrists), and take the active robot's default position for
    them, or 0 (a 23-DoF motion on the 29-DoF G1; always 0 with ``velocities``).
    MotionValidationError names any other missing joint."""
    cfg = load_robot_config()
    target = cfg.joint_names if target is None else tuple(target)
    names = tuple(names)
    if names == target:
        return np.asarray(dof_pos, dtype=float)
    lockable = set(load_robot_config(assets_dir() / ROBOTS["g1"]).locked_joints)
    missing = [n for n in target if n not in names]
    if set(missing) - lockable:
        raise MotionValidationError(
            f"{source}: field 'joint_names' lacks joints {sorted(set(missing) - lockable)} of the robot"
        )
    defaults = dict(zip(cfg.joint_names, cfg.default_dof_pos, strict=True))
    dof_pos = np.asarray(dof_pos, dtype=float)
    out = np.empty((len(dof_pos), len(target)))
    for j, name in enumerate(target):
        if name in names:
            out[:, j] = dof_pos[:, names.index(name)]
        else:
            out[:, j] = 0.0 if velocities else defaults.get(name, 0.0)
    return out


def renormalised_quat(quat: np.ndarray) -> np.ndarray:
    """A file's quaternions (T, 4) scaled to unit length when every norm is within
    ``QUAT_NORM_TOL`` of 1 (stored rounding); otherwise as given, for validation to report
    the frame."""
    norm = np.linalg.norm(quat, axis=1, keepdims=True)
    return quat / norm if np.all(np.abs(norm - 1.0) <= QUAT_NORM_TOL) else quat


def normalized_quat(q: np.ndarray) -> np.ndarray:
    return rotations.normalize(np.asarray(q, dtype=float))
