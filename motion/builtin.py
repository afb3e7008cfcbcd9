"""Built-in G1 motions, authored as joint-space keyframes with the stance feet pinned by FK.

Each clip is a list of keyframes (time, joint targets, which feet stand). Between keys the
joints follow a quintic (minimum-jerk) blend, so velocity and acceleration are continuous.
The root is then *solved*, not authored: at every frame the pelvis pose is the one that
keeps the anchor stance foot exactly where it touched down,
``T_world_pelvis = T_world_foot * T_pelvis_foot(q)^-1``, so stance feet neither slide
nor float. Regenerate with ``python -m motion builtins``; the committed ``.npz`` files in
``assets/motions/`` are exactly what this module produces.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from motion.format import RobotMotion
from robot.config import assets_dir, load_robot_config
from robot.model import RobotModel, default_robot

FPS = 50.0
SOLE_BELOW_ANKLE = 0.035  # sole of the foot box below the ankle-roll frame [m] (assets/g1.toml box)


@dataclass
class Keyframe:
    time: float
    joints: dict[str, float]  # overrides of the default pose, by joint name
    contact: tuple[bool, bool] = (True, True)


@dataclass
class ClipSpec:
    name: str
    tier: str
    description: str
    keyframes: list[Keyframe]
    mirror: dict[str, float] = field(default_factory=dict)


def _pose(overrides: dict[str, float]) -> np.ndarray:
    cfg = load_robot_config()
    q = cfg.default_dof_pos.copy()
    for name, value in overrides.items():
        q[cfg.joint_names.index(name)] = value
    return q


def _minimum_jerk(s: np.ndarray) -> np.ndarray:
    return s**3 * (10 - 15 * s + 6 * s**2)


def interpolate_keyframes(keyframes: list[Keyframe], fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles (T, 23) and contact mask (T, 2) sampled at ``fps``."""
    times = np.array([k.time for k in keyframes])
    if np.any(np.diff(times) <= 0):
        raise ValueError("keyframe times must increase")
    poses = np.array([_pose(k.joints) for k in keyframes])
    t = np.arange(int(round(times[-1] * fps)) + 1) / fps
    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    s = np.clip((t - times[seg]) / (times[seg + 1] - times[seg]), 0.0, 1.0)
    w = _minimum_jerk(s)[:, None]
    dof = poses[seg] + (poses[seg + 1] - poses[seg]) * w
    # A foot is in contact in a frame when both bracketing keys say so (lift-off and
    # touch-down happen over the blend, so the swing covers the whole segment).
    contacts = np.array([k.contact for k in keyframes], dtype=bool)
    mask = contacts[seg] & contacts[seg + 1]
    at_key = np.isclose(s, 0.0)
    mask[at_key] = contacts[seg[at_key]]
    return dof, mask.astype(float)


def _flat(pose: pin.SE3) -> pin.SE3:
    """The pose with its sole on the floor and only its yaw kept."""
    yaw = np.arctan2(pose.rotation[1, 0], pose.rotation[0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return pin.SE3(rot, np.array([pose.translation[0], pose.translation[1], SOLE_BELOW_ANKLE]))


def pin_stance_feet(
    dof_pos: np.ndarray, contact: np.ndarray, robot: RobotModel | None = None, iterations: int = 20
):
    """Root pose and leg joints that hold every stance foot flat and fixed on the floor.

    A foot's world pose is frozen (flat, sole on z = 0) at the frame it touches down.
    Per frame, the pelvis pose is first taken from one stance foot,
    ``T_world_pelvis = T_world_foot * T_pelvis_foot(q)^-1``; then a damped Gauss-Newton
    step over the pelvis and the 12 leg joints drives all stance feet onto their frozen
    poses (SE(3) log error) while staying close to the authored joints. Returns root
    position (T, 3), quaternion wxyz (T, 4) and the adjusted joints (T, 23).
    """
    robot = robot or default_robot()
    model, data = robot.model, robot.data
    feet = [robot.frame_id(b) for b in robot.config.feet_bodies]
    legs = np.concatenate([np.arange(6), robot.idx_v[:12]])  # free variables in v
    dof_out = dof_pos.copy()
    root_pos = np.empty((len(dof_pos), 3))
    root_quat = np.empty((len(dof_pos), 4))

    def place(q: np.ndarray) -> None:
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)

    q = robot.configuration(np.zeros(3), np.array([1.0, 0, 0, 0]), dof_pos[0])
    place(q)
    targets: list[pin.SE3 | None] = [None, None]
    was_in_contact = [False, False]
    for t in range(len(dof_pos)):
        stance = [k for k in range(2) if contact[t, k] > 0.5]
        # initial guess: the legs continue from the previous solution by the authored
        # increment (so corrections made in double support do not snap away at lift-off),
        # the rest is authored; the pelvis is then carried by a stance foot with a target
        q_prev = q.copy()
        guess = dof_pos[t].copy()
        if t:
            guess[:12] = dof_out[t - 1, :12] + dof_pos[t, :12] - dof_pos[t - 1, :12]
        q = robot.configuration(q_prev[:3], np.r_[q_prev[6], q_prev[3:6]], guess)
        for k in range(2):
            if k in stance and not was_in_contact[k]:
                place(q_prev if t else q)
                targets[k] = _flat(data.oMf[feet[k]].copy())
            was_in_contact[k] = k in stance
        anchored = [k for k in stance if targets[k] is not None]
        if anchored:
            k = anchored[0]
            q_rel = robot.configuration(np.zeros(3), np.array([1.0, 0, 0, 0]), guess)
            place(q_rel)
            pelvis = targets[k] * data.oMf[feet[k]].inverse()
            q[:3] = pelvis.translation
            q[3:7] = pin.Quaternion(pelvis.rotation).coeffs()
        q_guess = q.copy()
        for _ in range(iterations if len(anchored) > 1 else 0):
            place(q)
            pin.computeJointJacobians(model, data, q)
            rows, errs = [], []
            for k in anchored:
                err_se3 = targets[k].actInv(data.oMf[feet[k]])
                err = pin.log6(err_se3).vector
                jac = pin.Jlog6(err_se3) @ pin.getFrameJacobian(
                    model, data, feet[k], pin.ReferenceFrame.LOCAL
                )
                rows.append(jac[:, legs])
                errs.append(err)
            jac = np.vstack(rows)
            err = np.concatenate(errs)
            if np.linalg.norm(err) < 1e-10:
                break
            reg = 1e-6
            drift = pin.difference(model, q, q_guess)[legs]
            step = np.linalg.solve(jac.T @ jac + reg * np.eye(len(legs)), -jac.T @ err + reg * drift)
            dv = np.zeros(model.nv)
            dv[legs] = step
            q = pin.integrate(model, q, dv)
        root_pos[t] = q[:3]
        root_quat[t] = np.r_[q[6], q[3:6]]
        dof_out[t] = q[robot.idx_q]
    return root_pos, root_quat, dof_out


def _arms(side_sign: float, shoulder_pitch: float, shoulder_roll: float, elbow: float, side: str) -> dict:
    return {
        f"{side}_shoulder_pitch_joint": shoulder_pitch,
        f"{side}_shoulder_roll_joint": side_sign * shoulder_roll,
        f"{side}_elbow_joint": elbow,
    }


def _horse_stance_legs(depth: float) -> dict[str, float]:
    """Wide stance, knees bent by ``2 depth``; pitch and roll chains sum to zero so feet stay flat."""
    return {
        "left_hip_pitch_joint": -depth,
        "left_knee_joint": 2 * depth,
        "left_ankle_pitch_joint": -depth,
        "right_hip_pitch_joint": -depth,
        "right_knee_joint": 2 * depth,
        "right_ankle_pitch_joint": -depth,
        "left_hip_roll_joint": 0.22,
        "left_ankle_roll_joint": -0.22,
        "right_hip_roll_joint": -0.22,
        "right_ankle_roll_joint": 0.22,
    }


def _guard(side: str) -> dict[str, float]:
    sign = 1.0 if side == "left" else -1.0
    return _arms(sign, -0.3, 0.25, 1.5, side)


def _punch(side: str) -> dict[str, float]:
    sign = 1.0 if side == "left" else -1.0
    return _arms(sign, -1.35, 0.05, 0.1, side)


def horse_stance_punch() -> ClipSpec:
    legs = _horse_stance_legs(0.45)
    guard = {**legs, **_guard("left"), **_guard("right")}
    keys = [Keyframe(0.0, {}), Keyframe(1.5, guard)]
    t = 1.5
    for i in range(4):
        side = "left" if i % 2 == 0 else "right"
        twist = -0.3 if side == "left" else 0.3  # turn the torso into the punch
        keys.append(Keyframe(t + 0.5, {**guard, **_punch(side), "waist_yaw_joint": twist}))
        keys.append(Keyframe(t + 1.1, guard))
        t += 1.1
    keys.append(Keyframe(t + 1.5, {}))
    return ClipSpec(
        "horse_stance_punch", "easy", "Horse stance with four alternating straight punches.", keys
    )


def slow_squat() -> ClipSpec:
    deep = {
        "left_hip_pitch_joint": -0.75, "left_knee_joint": 1.5, "left_ankle_pitch_joint": -0.75,
        "right_hip_pitch_joint": -0.75, "right_knee_joint": 1.5, "right_ankle_pitch_joint": -0.75,
        "left_shoulder_pitch_joint": -0.9, "right_shoulder_pitch_joint": -0.9,
        "left_elbow_joint": 0.4, "right_elbow_joint": 0.4,
    }  # fmt: skip
    keys = [Keyframe(0.0, {}), Keyframe(2.0, deep), Keyframe(4.0, {}), Keyframe(6.0, deep), Keyframe(8.0, {})]
    return ClipSpec("slow_squat", "easy", "Two slow deep squats with the arms raised forward.", keys)


def front_kick() -> ClipSpec:
    """Shift onto the left foot, chamber, kick, re-chamber, step down.

    The weight shift (hip/ankle roll) puts the centre of mass over the left sole; while
    the right leg is up, the stance leg leans back (ankle and hip pitch, knee unchanged,
    so the pelvis keeps its orientation) to hold the centre of mass over the ankle
    instead of the toes: the G1's ankle can give only 35 N m.
    """
    shift = 0.22

    def stance(lean: float) -> dict[str, float]:
        return {
            "left_hip_roll_joint": -shift, "left_ankle_roll_joint": shift,
            "right_hip_roll_joint": -shift, "right_ankle_roll_joint": shift,
            "left_hip_pitch_joint": -0.25 - lean, "left_knee_joint": 0.5, "left_ankle_pitch_joint": -0.25 + lean,
            "right_hip_pitch_joint": -0.25, "right_knee_joint": 0.5, "right_ankle_pitch_joint": -0.25,
            **_guard("left"), **_guard("right"),
        }  # fmt: skip

    stand_left = stance(0.0)
    chamber = {**stance(0.07), "right_hip_pitch_joint": -1.3, "right_knee_joint": 1.6, "right_ankle_pitch_joint": -0.2,
               "right_hip_roll_joint": 0.0, "right_ankle_roll_joint": 0.0}  # fmt: skip
    kick = {**chamber, **{k: v for k, v in stance(0.1).items() if k.startswith("left_")},
            "right_hip_pitch_joint": -1.45, "right_knee_joint": 0.15, "right_ankle_pitch_joint": 0.3}  # fmt: skip
    keys = [
        Keyframe(0.0, {}),
        Keyframe(1.5, stand_left),
        Keyframe(2.3, chamber, (True, False)),
        Keyframe(2.7, kick, (True, False)),
        Keyframe(3.1, chamber, (True, False)),
        Keyframe(3.9, stand_left),
        Keyframe(5.4, {}),
    ]
    return ClipSpec(
        "front_kick", "medium", "Weight shift onto the left leg, a right front kick, and back.", keys
    )


BUILTIN_CLIPS = {spec().name: spec for spec in (horse_stance_punch, slow_squat, front_kick)}


def make_builtin(name: str, fps: float = FPS) -> RobotMotion:
    if name not in BUILTIN_CLIPS:
        raise KeyError(f"unknown built-in motion {name!r}; available: {sorted(BUILTIN_CLIPS)}")
    spec = BUILTIN_CLIPS[name]()
    dof, contact = interpolate_keyframes(spec.keyframes, fps)
    root_pos, root_quat, dof = pin_stance_feet(dof, contact)
    return RobotMotion(
        fps=fps,
        root_pos=root_pos,
        root_quat=root_quat,
        dof_pos=dof,
        contact_mask=contact,
        name=name,
        meta={"tier": spec.tier, "description": spec.description, "source": "motion.builtin"},
    ).validate(name)


def make_human_builtins() -> dict[str, RobotMotion]:
    """The human motion library (``motion.human_library``) through the whole pipeline."""
    from motion.human_library import human_clips
    from motion.pipeline import PipelineConfig, process

    out = {}
    for human in human_clips().values():
        motion, report = process(human, PipelineConfig(skeleton="cmu"))
        motion.meta.update(
            tier=human.meta["tier"],
            filter=report["filter"]["reason"],
            retarget_residual_mm=report["retarget"]["residual_mm_mean"],
            feasibility_flagged_frames=report["feasibility"]["flagged_frames"],
        )
        motion.name = human.name
        out[human.name] = motion
    return out


def write_builtins(out_dir=None) -> list:
    """Regenerate every built-in: the robot keyframe clips and the human library."""
    out_dir = out_dir or assets_dir() / "motions"
    written = [make_builtin(name).save(out_dir / f"{name}.npz") for name in BUILTIN_CLIPS]
    written += [m.save(out_dir / f"{name}.npz") for name, m in make_human_builtins().items()]
    return written
