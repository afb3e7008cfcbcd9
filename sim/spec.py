"""The G1's MuJoCo model, built from the same URDF and config as the Pinocchio model.

``build_spec`` compiles the URDF (wrists locked by ``RobotConfig.urdf_text``), puts a free
joint on the pelvis, gives every hinge the config's armature, turns the meshes into
visuals only, adds the simplified collision set of ``assets/g1.toml`` (foot boxes and a
few capsules that touch only the floor), one torque motor per joint and the read-out
sensors (``SensorLayout``). ``WorldConfig`` holds the physical parameters that domain
randomisation samples.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import mujoco
import numpy as np

from robot.config import RobotConfig

FLOOR_CONTYPE = 1  # floor collides with robot geoms (conaffinity 1); robot geoms never with each other
VISUAL_GROUP, COLLISION_GROUP = 1, 3


@dataclass
class WorldConfig:
    """Physical parameters of one world. Domain randomisation samples these fields.

    ``friction_scale`` multiplies the floor friction, ``added_base_mass`` [kg] is added to
    the pelvis, ``kp_scale`` / ``kd_scale`` scale the command gains, ``push`` is an
    optional external force schedule on the pelvis (see ``Push``). All of them can be
    changed on a built world with ``World.set_physical`` (no recompilation).
    """

    physics_hz: int | None = None  # None: the config's value
    control_hz: int | None = None
    friction_scale: float = 1.0
    added_base_mass: float = 0.0
    link_mass_scale: dict[str, float] = field(default_factory=dict)  # body name -> factor
    base_com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # pelvis CoM shift [m]
    kp_scale: float = 1.0
    kd_scale: float = 1.0
    pushes: list[Push] = field(default_factory=list)
    control_delay: int = 0  # physics substeps the new command waits (the old one holds meanwhile)
    torque_perturbation: float = 0.0  # per control step, U(+-f) x effort limit added to each joint
    seed: int = 0  # for the torque perturbation

    def physical_parameters(self) -> dict[str, float]:
        """The randomised values as one flat dict (what an asymmetric critic may see)."""
        return {
            "friction_scale": self.friction_scale,
            "added_base_mass": self.added_base_mass,
            "kp_scale": self.kp_scale,
            "kd_scale": self.kd_scale,
            "base_com_offset_x": self.base_com_offset[0],
            "base_com_offset_y": self.base_com_offset[1],
            "base_com_offset_z": self.base_com_offset[2],
            "control_delay": float(self.control_delay),
        }


@dataclass
class Push:
    """A constant world-frame force [N] on the pelvis from ``start`` for ``duration`` seconds."""

    start: float
    duration: float
    force: tuple[float, float, float]


def build_spec(config: RobotConfig, world: WorldConfig) -> mujoco.MjSpec:
    root = ET.fromstring(config.urdf_text())
    extension = ET.SubElement(root, "mujoco")
    ET.SubElement(
        extension,
        "compiler",
        meshdir=str(config.mesh_dir),
        strippath="true",
        discardvisual="false",
        fusestatic="false",
        balanceinertia="false",
    )
    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    spec.modelname = "g1_23dof"
    physics_hz = world.physics_hz or config.physics_hz
    spec.option.timestep = 1.0 / physics_hz

    pelvis = spec.body(config.root_body)
    pelvis.add_freejoint(name="floating_base")
    for body_name, factor in world.link_mass_scale.items():
        body = spec.body(body_name)
        body.mass *= factor
        body.inertia = [factor * i for i in body.inertia]
        body.fullinertia = [factor * i for i in body.fullinertia]  # what URDF bodies carry
    pelvis.mass += world.added_base_mass
    pelvis.ipos = [a + b for a, b in zip(pelvis.ipos, world.base_com_offset, strict=True)]

    for joint in spec.joints:
        if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
            joint.armature = config.armature

    for geom in spec.geoms:  # URDF meshes (visual and collision copies) become visuals only
        geom.contype, geom.conaffinity, geom.group = 0, 0, VISUAL_GROUP

    friction = config.friction * world.friction_scale
    for box in config.collision_boxes:
        if box.body in config.feet_bodies:  # touch sensor volume: the foot box plus 5 mm
            spec.body(box.body).add_site(
                name=f"{box.body}_sole",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[h + 0.005 for h in box.half_size],
                pos=list(box.pos),
                group=COLLISION_GROUP,
            )
            spec.add_sensor(
                name=f"{box.body}_touch",
                type=mujoco.mjtSensor.mjSENS_TOUCH,
                objtype=mujoco.mjtObj.mjOBJ_SITE,
                objname=f"{box.body}_sole",
            )
        spec.body(box.body).add_geom(
            name=f"{box.body}_collision",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(box.half_size),
            pos=list(box.pos),
            contype=0,
            conaffinity=FLOOR_CONTYPE,
            group=COLLISION_GROUP,
            friction=[friction, 0.005, 0.0001],
        )
    for k, cap in enumerate(config.collision_capsules):
        spec.body(cap.body).add_geom(
            name=f"{cap.body}_capsule{k}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[cap.radius, 0, 0],
            fromto=list(cap.fromto),
            contype=0,
            conaffinity=FLOOR_CONTYPE,
            group=COLLISION_GROUP,
            friction=[friction, 0.005, 0.0001],
        )

    world_body = spec.worldbody
    _add_readout_sensors(spec, config)
    world_body.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        contype=FLOOR_CONTYPE,
        conaffinity=0,
        friction=[friction, 0.005, 0.0001],
        rgba=[0.55, 0.6, 0.65, 1.0],
    )
    world_body.add_light(pos=[0, 0, 4], dir=[0, 0, -1])

    # One affine actuator per joint computes the G1 motor law inside every mj_step:
    # force = gain * ctrl + b0 + b1 q + b2 dq with gain = kp, ctrl = q*, b0 = kd dq* + tau,
    # b1 = -kp, b2 = -kd, clipped by forcerange to the effort limit.
    effort = config.effort_limit
    for i, name in enumerate(config.joint_names):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.ctrllimited = False
        act.forcelimited = True
        act.forcerange = [-effort[i], effort[i]]
    return spec


def _add_readout_sensors(spec: mujoco.MjSpec, config: RobotConfig) -> None:
    """Sensors that put everything a batched read-out needs into ``sensordata``: the pose of
    every metric body (body frame, as ``xpos``/``xquat``) and its world-frame linear and
    angular velocity, each foot's net floor force
    (world frame, MuJoCo's sign: the force the foot exerts on the floor) and its contact
    count, the floor's total contact count, and the actuator forces. The contact sensors
    name the floor geom, which is added after them in the spec."""
    per_body = {
        "pos": mujoco.mjtSensor.mjSENS_FRAMEPOS,
        "quat": mujoco.mjtSensor.mjSENS_FRAMEQUAT,
        "linvel": mujoco.mjtSensor.mjSENS_FRAMELINVEL,
        "angvel": mujoco.mjtSensor.mjSENS_FRAMEANGVEL,
    }
    for suffix, kind in per_body.items():  # one contiguous block per quantity
        for body in config.metric_bodies:
            spec.add_sensor(
                name=f"{body}_{suffix}", type=kind, objtype=mujoco.mjtObj.mjOBJ_XBODY, objname=body
            )
    found, force, netforce = 1, 2, 3  # MuJoCo's contact-sensor data bits and reduce mode
    for body in config.feet_bodies:
        sensor = spec.add_sensor(
            name=f"{body}_floor",
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            objname=body,
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname="floor",
        )
        sensor.intprm[:3] = [found | force, netforce, 1]
    sensor = spec.add_sensor(
        name="floor_contacts",
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=mujoco.mjtObj.mjOBJ_GEOM,
        objname="floor",
    )
    sensor.intprm[:3] = [found, 0, 1]
    for name in config.joint_names:
        spec.add_sensor(
            name=f"{name}_torque",
            type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,
            objtype=mujoco.mjtObj.mjOBJ_ACTUATOR,
            objname=name,
        )


@dataclass(frozen=True)
class SensorLayout:
    """Slices of ``sensordata`` (see ``_add_readout_sensors``); B metric bodies, J joints."""

    foot_touch: np.ndarray  # (2,) addresses of the touch sensors
    body_pos: slice  # B x 3
    body_quat: slice  # B x 4, wxyz
    body_lin_vel: slice  # B x 3, world frame
    body_ang_vel: slice  # B x 3, world frame
    foot_floor: slice  # 2 x (contact count, fx, fy, fz)
    floor_contacts: int
    torque: slice  # J

    @classmethod
    def of(cls, model: mujoco.MjModel, config: RobotConfig) -> SensorLayout:
        def span(first: str, last: str) -> slice:
            a, b = model.sensor(first), model.sensor(last)
            return slice(int(a.adr[0]), int(b.adr[0] + b.dim[0]))

        bodies, feet, joints = config.metric_bodies, config.feet_bodies, config.joint_names
        return cls(
            foot_touch=np.array([model.sensor(f"{b}_touch").adr[0] for b in feet]),
            body_pos=span(f"{bodies[0]}_pos", f"{bodies[-1]}_pos"),
            body_quat=span(f"{bodies[0]}_quat", f"{bodies[-1]}_quat"),
            body_lin_vel=span(f"{bodies[0]}_linvel", f"{bodies[-1]}_linvel"),
            body_ang_vel=span(f"{bodies[0]}_angvel", f"{bodies[-1]}_angvel"),
            foot_floor=span(f"{feet[0]}_floor", f"{feet[-1]}_floor"),
            floor_contacts=int(model.sensor("floor_contacts").adr[0]),
            torque=span(f"{joints[0]}_torque", f"{joints[-1]}_torque"),
        )


def floor_contacts_from_sensors(
    sensordata: np.ndarray, layout: SensorLayout
) -> tuple[np.ndarray, np.ndarray]:
    """From sensordata rows (N, nsensordata): the floor force on each foot (N, 2, 3), world
    frame, and the number of floor contacts of other bodies (N,)."""
    feet = sensordata[:, layout.foot_floor].reshape(len(sensordata), 2, 4)
    others = sensordata[:, layout.floor_contacts] - feet[:, :, 0].sum(axis=1)
    return -feet[:, :, 1:], np.rint(others).astype(int)
