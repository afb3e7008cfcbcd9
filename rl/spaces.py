"""The policy's observation and action spaces, shared by the training env and a deployed
policy (``rl.policy``), so both build the same vector.

Actor observation (``actor_layout()``; J = the robot's joints, 23 for the wrist-locked G1),
per step, concatenated oldest history last:
``[dof_pos - default (J), dof_vel x 0.05 (J), root_ang_vel (pelvis frame) x 0.25 (3),
projected_gravity (3), last_action (J)]`` for the current step and the ``history - 1``
previous ones (newest first), then the phase ``t / T`` (1). With ``actor_obs="reference"``
the reference of the frame the action is scored against follows (``reference_observation``,
BeyondMimic's command: its joint positions (J) and velocities x 0.05 (J), and its pelvis
pose in the robot's pelvis frame, position (3) and the rotation matrix's first two columns
(6)); with ``actor_obs="preview"`` the reference joint positions and pelvis pose of the
frames ``PREVIEW_SECONDS`` after the scored one follow too. Critic observation: the actor observation, then the 24 reference body positions relative to the robot's pelvis in its
heading frame (72), the root linear velocity in the pelvis frame (3) and the randomised
physical parameters (8, ``WorldConfig.physical_parameters``; resampled at every episode
start when domain randomisation is on).

Action: joint-target offsets, ``q* = q_default + 0.25 clip(a, +-100)`` with the config
gains; in residual mode ``q* = q*_QP + residual_scale * a`` on top of the QP command
(feed-forward torque and impedance kept), the QP running once per control step.
"""

from __future__ import annotations

import numpy as np

from motion.format import RobotMotion
from robot import rotations
from robot.config import load_robot_config
from sim.batch import BatchState
from sim.command import State

ACTION_SCALE, ACTION_CLIP, RESIDUAL_SCALE = 0.25, 100.0, 0.05
ACTOR_OBS = ("pbhc", "reference", "preview")
# "preview": the reference this far ahead of the scored frame too (seconds): the QP teacher plans
# its CoM over the coming reference (wbc.balance), so a student seeing only one frame cannot
# tell apart states that the QP answers differently
PREVIEW_SECONDS = (0.1, 0.2, 0.5)


def num_actions() -> int:
    """The policy's action size: one joint target per actuated joint of the active robot."""
    return load_robot_config().num_dof


def proprio_size() -> int:
    """Floats of one step of proprioception (joints, joint velocities, angular velocity,
    gravity, last action)."""
    return 3 * num_actions() + 6


def reference_obs_size(actor_obs: str = "reference") -> int:
    """Floats of the reference part of the actor observation (0 for PBHC's layout)."""
    if actor_obs not in ACTOR_OBS:
        raise ValueError(f"actor_obs must be one of {ACTOR_OBS}, not {actor_obs!r}")
    j = num_actions()
    return {"pbhc": 0, "reference": 2 * j + 9, "preview": 2 * j + 9 + len(PREVIEW_SECONDS) * (j + 9)}[
        actor_obs
    ]


def critic_extra_size() -> int:
    """The critic's privileged floats: reference bodies (3 each), root velocity, physics."""
    return 3 * len(load_robot_config().metric_bodies) + 3 + 8


def actor_layout(history: int = 5) -> list[tuple[str, int]]:
    j = num_actions()
    terms = [
        ("dof_pos", j),
        ("dof_vel", j),
        ("root_ang_vel", 3),
        ("projected_gravity", 3),
        ("last_action", j),
    ]
    out = []
    for h in range(history):
        out += [(f"{name}[t-{h}]", size) for name, size in terms]
    return out + [("phase", 1)]


def actor_obs_layout(history: int = 5, actor_obs: str = "pbhc") -> list[tuple[str, int]]:
    """Every named block of the actor observation, in order."""
    if actor_obs not in ACTOR_OBS:
        raise ValueError(f"actor_obs must be one of {ACTOR_OBS}, not {actor_obs!r}")
    j = num_actions()
    extra = [("ref_dof_pos", j), ("ref_dof_vel", j), ("ref_root_pos_local", 3), ("ref_root_rot6d", 6)]
    for s in PREVIEW_SECONDS if actor_obs == "preview" else ():
        extra += [
            (f"ref_dof_pos[+{s}s]", j),
            (f"ref_root_pos_local[+{s}s]", 3),
            (f"ref_root_rot6d[+{s}s]", 6),
        ]
    return actor_layout(history) + (extra if actor_obs != "pbhc" else [])


def reference_observation(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    ref_root_pos: np.ndarray,
    ref_root_quat: np.ndarray,
    ref_dof_pos: np.ndarray,
    ref_dof_vel: np.ndarray | None,
) -> np.ndarray:
    """(N, reference_obs_size()): the reference joints, and the reference pelvis pose seen from
    the robot's pelvis (``R^T (p_ref - p)`` and the first two columns of ``R^T R_ref``); without
    the joint velocities where ``ref_dof_vel`` is None (a preview frame)."""
    pos = rotations.rotate_inverse(root_quat, ref_root_pos - root_pos)
    rel = rotations.multiply(rotations.conjugate(root_quat), ref_root_quat)
    rot6d = rotations.to_matrix(rel)[..., :, :2].reshape(*rel.shape[:-1], 6)
    vel = [] if ref_dof_vel is None else [0.05 * ref_dof_vel]
    return np.concatenate([ref_dof_pos, *vel, pos, rot6d], axis=-1)


def command_observation(
    actor_obs: str,
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    ref: RobotMotion,
    ref_dof_vel: np.ndarray,
    frame_of,
) -> list[np.ndarray]:
    """The reference blocks of the actor observation (none for PBHC's layout).
    ``frame_of(seconds)`` is the index into ``ref`` of the scored frame that far ahead, so the
    env (control-rate frames) and a deployed policy (the motion's own frames) share this code."""
    if actor_obs == "pbhc":
        return []
    k = frame_of(0.0)
    blocks = [
        reference_observation(
            root_pos, root_quat, ref.root_pos[k], ref.root_quat[k], ref.dof_pos[k], ref_dof_vel[k]
        )
    ]
    for s in PREVIEW_SECONDS if actor_obs == "preview" else ():
        k = frame_of(s)
        blocks.append(
            reference_observation(
                root_pos, root_quat, ref.root_pos[k], ref.root_quat[k], ref.dof_pos[k], None
            )
        )
    return blocks


def proprioception(
    state: State | BatchState, last_action: np.ndarray, default_dof_pos: np.ndarray
) -> np.ndarray:
    """One step of the actor's proprioception (``proprio_size()`` floats, per world for a
    ``BatchState``; layout in the module doc)."""
    return np.concatenate(
        [
            state.dof_pos - default_dof_pos,
            0.05 * state.dof_vel,
            0.25 * state.root_ang_vel_local,
            state.projected_gravity,
            last_action,
        ],
        axis=-1,
    )
