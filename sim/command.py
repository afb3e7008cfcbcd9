"""The G1's low-level command and the measured state, both in the config's joint order."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class CommandError(ValueError):
    """A command the simulator must not step with: wrong shape, non-finite, negative gains."""


@dataclass
class Command:
    """Per joint target position, velocity, PD gains and feed-forward torque.

    The motor applies ``tau = kp (q - q_meas) + kd (dq - dq_meas) + tau``, clipped to the
    effort limit. A PD replay sets q/kp/kd, a torque controller sets tau (kp = kd = 0).
    """

    q: np.ndarray
    dq: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau: np.ndarray

    @classmethod
    def position(cls, q: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> Command:
        zeros = np.zeros_like(q)
        return cls(q=q, dq=zeros, kp=kp, kd=kd, tau=zeros.copy())

    @classmethod
    def torque(cls, tau: np.ndarray) -> Command:
        zeros = np.zeros_like(tau)
        return cls(q=zeros, dq=zeros, kp=zeros, kd=zeros, tau=tau)

    def check(self, num_dof: int) -> None:
        fields = (self.q, self.dq, self.kp, self.kd, self.tau)
        if any(np.shape(v) != (num_dof,) for v in fields):
            shapes = {n: np.shape(v) for n, v in zip(("q", "dq", "kp", "kd", "tau"), fields, strict=True)}
            raise CommandError(f"every Command field must have shape ({num_dof},), got {shapes}")
        if not np.isfinite(np.concatenate(fields)).all():
            bad = [
                n
                for n, v in zip(("q", "dq", "kp", "kd", "tau"), fields, strict=True)
                if not np.isfinite(v).all()
            ]
            raise CommandError(f"Command holds a non-finite value in {bad}")
        if (np.asarray(self.kp) < 0).any() or (np.asarray(self.kd) < 0).any():
            raise CommandError("Command holds a negative gain (kp or kd)")


@dataclass
class State:
    """What the robot's sensors report, plus the contact read-out of the simulator.

    root_quat wxyz; root_lin_vel world frame; root_ang_vel_local in the pelvis frame (as an
    IMU measures it); projected_gravity = gravity direction in the pelvis frame.
    """

    time: float
    root_pos: np.ndarray
    root_quat: np.ndarray
    root_lin_vel: np.ndarray
    root_ang_vel_local: np.ndarray
    dof_pos: np.ndarray
    dof_vel: np.ndarray
    projected_gravity: np.ndarray
    foot_contact: np.ndarray
    foot_force: np.ndarray
    torso_quat: np.ndarray
