"""Typed view of the robot's config (``assets/g1.toml``): its single source of truth.

Two robots are known (``ROBOTS``): ``g1``, the 23-DoF G1 with its wrists locked (PBHC's
robot, the default), and ``g1_29dof``, the same G1 with its six wrist joints actuated
(``assets/g1_29dof.toml`` extends ``g1.toml``). The active robot is process-wide:
``use_robot(name)`` (the CLI's ``--robot``) sets it in the environment variable
``KUNGFUBOT_ROBOT``, so worker processes follow; ``load_robot_config()`` and
``robot.model.default_robot()`` answer for it.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GRAVITY = 9.81  # [m/s^2], the one value every layer uses (MuJoCo's default; Pinocchio's is 9.81 too)

ROBOTS = {"g1": "g1.toml", "g1_29dof": "g1_29dof.toml"}
ROBOT_ENV = "KUNGFUBOT_ROBOT"


def robot_name() -> str:
    """The active robot (``ROBOTS``' key): ``KUNGFUBOT_ROBOT``, default ``g1``."""
    name = os.environ.get(ROBOT_ENV, "g1") or "g1"
    if name not in ROBOTS:
        raise ValueError(f"{ROBOT_ENV}={name!r}: unknown robot; known: {', '.join(ROBOTS)}")
    return name


def use_robot(name: str) -> None:
    """Make ``name`` the active robot of this process and of the processes it starts."""
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; known: {', '.join(ROBOTS)}")
    os.environ[ROBOT_ENV] = name


def assets_dir() -> Path:
    """Folder holding the robot config and the built-in motions."""
    spec = importlib.util.find_spec("assets")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the assets/ data folder is not installed beside the motion package")
    return Path(next(iter(spec.submodule_search_locations)))


def example_robot_data_dir() -> Path:
    """``robots/`` of the example-robot-data wheel (it ships no Python module)."""
    import cmeel  # the cmeel runtime knows the prefix the wheels install into

    for base in (Path(cmeel.__file__).resolve().parent.parent / "cmeel.prefix",):
        candidate = base / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        "example-robot-data not found under site-packages/cmeel.prefix; "
        "install it with `pip install example-robot-data`"
    )


@dataclass(frozen=True)
class CollisionBox:
    body: str
    half_size: tuple[float, float, float]
    pos: tuple[float, float, float]


@dataclass(frozen=True)
class CollisionCapsule:
    body: str
    radius: float
    fromto: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class RobotConfig:
    """Joint order, PD gains, default pose, limits and metric bodies of a G1 (23 or 29 DoF)."""

    urdf_path: Path
    mesh_dir: Path
    root_body: str
    torso_body: str
    locked_joints: tuple[str, ...]
    armature: float
    joint_names: tuple[str, ...]
    kp: np.ndarray
    kd: np.ndarray
    default_dof_pos: np.ndarray
    effort_limit: np.ndarray
    velocity_limit: np.ndarray
    dof_lower: np.ndarray
    dof_upper: np.ndarray
    metric_bodies: tuple[str, ...]
    feet_bodies: tuple[str, ...]
    hand_bodies: tuple[str, ...]
    fall_gravity_xy: float
    fall_min_pelvis_height: float
    physics_hz: int
    control_hz: int
    friction: float
    collision_boxes: tuple[CollisionBox, ...]
    collision_capsules: tuple[CollisionCapsule, ...]

    @property
    def num_dof(self) -> int:
        return len(self.joint_names)

    def urdf_text(self) -> str:
        """The URDF with the locked joints turned into fixed joints.

        Both the Pinocchio and the MuJoCo model are built from this one string, so the
        reduction (23 DoF for the wrist-locked G1) is the same in both (a fixed joint welds the child link,
        its inertia merges into the parent).
        """
        root = ET.parse(self.urdf_path).getroot()
        found = set()
        for joint in root.findall("joint"):
            if joint.get("name") in self.locked_joints:
                joint.set("type", "fixed")
                for tag in ("limit", "axis", "dynamics"):
                    for child in joint.findall(tag):
                        joint.remove(child)
                found.add(joint.get("name"))
        missing = set(self.locked_joints) - found
        if missing:
            raise ValueError(f"{self.urdf_path}: locked joints not in URDF: {sorted(missing)}")
        return ET.tostring(root, encoding="unicode")


def _urdf_limits(urdf_path: Path, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    root = ET.parse(urdf_path).getroot()
    by_name = {j.get("name"): j for j in root.findall("joint")}
    out = {k: np.zeros(len(names)) for k in ("effort", "velocity", "lower", "upper")}
    for i, name in enumerate(names):
        if name not in by_name:
            raise ValueError(f"{urdf_path}: joint {name!r} of the robot config is not in the URDF")
        limit = by_name[name].find("limit")
        for key in out:
            out[key][i] = float(limit.get(key))
    return out


def load_robot_config(path: str | Path | None = None) -> RobotConfig:
    """The active robot's config (``robot_name()``), or the one at ``path``, with the URDF
    limits it defers to."""
    return _load_config(str(path) if path else str(assets_dir() / ROBOTS[robot_name()]))


def _read_toml(path: Path) -> dict:
    """A config file; one that names ``extends = "BASE.toml"`` is the base with its own
    tables' keys on top, and ``robot.added_joints`` appended to the base's joints."""
    raw = tomllib.loads(path.read_text())
    base_name = raw.pop("extends", None)
    if base_name is None:
        return raw
    merged = _read_toml(path.parent / base_name)
    for table, values in raw.items():
        merged.setdefault(table, {}).update(values)
    return merged


def _urdf_joint_order(urdf_path: Path) -> list[str]:
    return [j.get("name") for j in ET.parse(urdf_path).getroot().findall("joint")]


@functools.cache
def _load_config(path: str) -> RobotConfig:
    cfg_path = Path(path)
    raw = _read_toml(cfg_path)
    robot, sim = raw["robot"], raw["sim"]
    erd = example_robot_data_dir()
    urdf_path = erd / robot["urdf"]
    rows = list(robot["joints"])
    if robot.get("added_joints"):  # joints the base locks, actuated here: the URDF's order
        order = _urdf_joint_order(urdf_path)
        rows = sorted(rows + list(robot["added_joints"]), key=lambda row: order.index(row[0]))
    robot["joints"] = rows
    names = tuple(row[0] for row in robot["joints"])
    limits = _urdf_limits(urdf_path, names)
    return RobotConfig(
        urdf_path=urdf_path,
        mesh_dir=erd / robot["meshes"],
        root_body=robot["root_body"],
        torso_body=robot["torso_body"],
        locked_joints=tuple(robot["locked_joints"]),
        armature=float(robot["armature"]),
        joint_names=names,
        kp=np.array([row[1] for row in robot["joints"]], dtype=float),
        kd=np.array([row[2] for row in robot["joints"]], dtype=float),
        default_dof_pos=np.array([row[3] for row in robot["joints"]], dtype=float),
        effort_limit=limits["effort"],
        velocity_limit=limits["velocity"],
        dof_lower=limits["lower"],
        dof_upper=limits["upper"],
        metric_bodies=tuple(robot["metric_bodies"]),
        feet_bodies=tuple(robot["feet_bodies"]),
        hand_bodies=tuple(robot["hand_bodies"]),
        fall_gravity_xy=float(raw["fall"]["gravity_xy"]),
        fall_min_pelvis_height=float(raw["fall"]["min_pelvis_height"]),
        physics_hz=int(sim["physics_hz"]),
        control_hz=int(sim["control_hz"]),
        friction=float(sim["friction"]),
        collision_boxes=tuple(
            CollisionBox(b["body"], tuple(b["half_size"]), tuple(b["pos"]))
            for b in sim.get("collision_box", [])
        ),
        collision_capsules=tuple(
            CollisionCapsule(c["body"], float(c["radius"]), tuple(c["fromto"]))
            for c in sim.get("collision_capsule", [])
        ),
    )
