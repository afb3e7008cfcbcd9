"""N worlds on MuJoCo Warp: the ``WorldBatch`` of ``sim.batch`` on a warp device.

The same compiled model as every ``World`` (``sim.spec.build_spec``), put on the device
once; the fields domain randomisation changes (``RANDOMISED_FIELDS``: masses, inertias,
the pelvis CoM, floor friction and what ``mj_setConst`` derives from them, and the
position actuators' gains) get one row per world. A control period runs on the device:
the previous target held for each world's ``control_delay`` substeps, a torque
perturbation drawn per world and period (warp's counter-based generator), pushes from a
per-world table, then the physics substeps; on a CUDA device the whole period is captured
once as a CUDA graph and replayed.

The host-side worlds stay the source of truth for everything outside the period: the
RL env resets and re-randomises a ``World`` as it does for ``WorldBatch`` and calls
``read(i)``, which copies that world's state and physical parameters into row ``i``.
``torch_views`` gives zero-copy torch tensors of the device arrays for a torch env.

Needs the ``gpu`` extra (``pip install -e ".[gpu]"``: mujoco-warp, warp-lang).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from sim.batch import BatchState, WorldBatch
from sim.world import World

# the model fields ``World.set_physical`` changes (mj_setConst derives the second line's
# from the masses; light_poscom0 only for rendering), and the position actuators' gains
RANDOMISED_FIELDS = (
    *("body_mass", "body_inertia", "body_ipos", "geom_friction"),
    *(
        "body_subtreemass",
        "body_invweight0",
        "dof_invweight0",
        "dof_length",
        "actuator_acc0",
        "light_poscom0",
    ),
    *("actuator_gainprm", "actuator_biasprm"),
)
# Pools per world. The collision set is two foot boxes (up to 4 floor contacts each) and six
# capsules (up to 2 each): at most 20 contacts, 80 pyramid rows plus 23 joint-limit rows.
# Measured (``python -m benchmarks.warp_sizing``): PD replay of the PBHC clips and two
# built-ins, continued through their falls, peaks at 14 contacts and 56 rows. mujoco_warp's
# njmax default (64) overflows with the pelvis in the floor; an overflow raises (``download``).
DEFAULT_NCONMAX = 24
DEFAULT_NJMAX = 128
MAX_PUSHES = 8  # pushes a world's table holds (a 7 s clip gets one or two at 5-10 s apart)

INSTALL_HINT = 'the warp backend needs the gpu extra: pip install -e ".[gpu]" (mujoco-warp, warp-lang)'


def import_warp():
    """``(warp, mujoco_warp)``, or ImportError saying how to install them."""
    try:
        import mujoco_warp
        import warp
    except ImportError as exc:
        raise ImportError(f"{INSTALL_HINT} ({exc})") from exc
    warp.config.quiet = True
    return warp, mujoco_warp


_KERNELS = None


def _kernels():
    """The period's kernels, defined once warp is imported."""
    global _KERNELS
    if _KERNELS is not None:
        return _KERNELS
    wp, _ = import_warp()

    @wp.kernel
    def select_ctrl(
        substep: int,
        delay: wp.array(dtype=int),
        loaded: wp.array(dtype=int),
        held: wp.array2d(dtype=float),
        target: wp.array2d(dtype=float),
        actuators: wp.array(dtype=int),
        ctrl: wp.array2d(dtype=float),
    ):
        world, j = wp.tid()
        if substep < delay[world] and loaded[world] != 0:
            ctrl[world, actuators[j]] = held[world, j]
        else:
            ctrl[world, actuators[j]] = target[world, j]

    @wp.kernel
    def end_period(
        target: wp.array2d(dtype=float),
        held: wp.array2d(dtype=float),
        loaded: wp.array(dtype=int),
    ):
        world, j = wp.tid()
        held[world, j] = target[world, j]
        if j == 0:
            loaded[world] = 1

    @wp.kernel
    def perturb_torques(
        seed: wp.array(dtype=int),
        period: wp.array(dtype=int),
        scale: wp.array2d(dtype=float),
        dofs: wp.array(dtype=int),
        qfrc_applied: wp.array2d(dtype=float),
    ):
        world, j = wp.tid()
        state = wp.rand_init(seed[world], period[world] * dofs.shape[0] + j)
        qfrc_applied[world, dofs[j]] = scale[world, j] * (2.0 * wp.randf(state) - 1.0)

    @wp.kernel
    def count_period(period: wp.array(dtype=int)):
        world = wp.tid()
        period[world] = period[world] + 1

    @wp.kernel
    def apply_pushes(
        time_: wp.array(dtype=float),
        pushes: wp.array3d(dtype=float),
        body: int,
        xfrc_applied: wp.array2d(dtype=wp.spatial_vector),
    ):
        world = wp.tid()
        t = time_[world]
        # float(0.0), not 0.0: warp makes a bare literal a constant the loop cannot add to
        fx = float(0.0)  # noqa: UP018
        fy = float(0.0)  # noqa: UP018
        fz = float(0.0)  # noqa: UP018
        for p in range(pushes.shape[1]):
            start = pushes[world, p, 0]
            if start <= t and t < start + pushes[world, p, 1]:
                fx += pushes[world, p, 2]
                fy += pushes[world, p, 3]
                fz += pushes[world, p, 4]
        xfrc_applied[world, body] = wp.spatial_vector(fx, fy, fz, 0.0, 0.0, 0.0)

    _KERNELS = {
        "select_ctrl": select_ctrl,
        "end_period": end_period,
        "perturb_torques": perturb_torques,
        "count_period": count_period,
        "apply_pushes": apply_pushes,
    }
    return _KERNELS


class WarpWorldBatch(WorldBatch):
    """``WorldBatch`` whose physics runs on MuJoCo Warp (``device`` "cpu" or "cuda[:k]").

    Position control only (``step_position``, the PBHC env's action): a full ``Command``
    per world (the QP, the residual) changes gains every step and stays on ``WorldBatch``.
    ``graph``: capture the control period as a CUDA graph (ignored on the CPU device).
    """

    def __init__(
        self,
        worlds: Sequence[World],
        device: str = "cpu",
        nconmax: int = DEFAULT_NCONMAX,
        njmax: int = DEFAULT_NJMAX,
        graph: bool = True,
    ):
        self._ready = False
        super().__init__(worlds)  # checks the worlds and sizes the host mirrors (it calls read)
        wp, mjw = import_warp()
        self.wp, self.mjw = wp, mjw
        self.device = wp.get_device(device)
        first = self.worlds[0]
        n, nu = len(self.worlds), len(first.actuator_idx)
        self.substeps = first.substeps
        for w in self.worlds:
            if w.substeps != self.substeps:
                raise ValueError("all worlds of a WarpWorldBatch must share one control and physics rate")
        with wp.ScopedDevice(self.device):
            self.model = mjw.put_model(first.model, batch_sizes=dict.fromkeys(RANDOMISED_FIELDS, n))
            self.data = mjw.make_data(first.model, nworld=n, nconmax=nconmax, njmax=njmax)
            self.njmax, self.nconmax = njmax, nconmax
            self._target = wp.zeros((n, nu), dtype=float)
            self._held = wp.zeros((n, nu), dtype=float)
            self._loaded = wp.zeros(n, dtype=int)
            self._delay = wp.zeros(n, dtype=int)
            self._seed = wp.zeros(n, dtype=int)
            self._period = wp.zeros(n, dtype=int)
            self._noise_scale = wp.zeros((n, len(first.dof_idx)), dtype=float)
            self._pushes = wp.zeros((n, MAX_PUSHES, 5), dtype=float)
            self._actuators = wp.array(first.actuator_idx.astype(np.int32), dtype=int)
            self._dofs = wp.array(first.dof_idx.astype(np.int32), dtype=int)
        self._pelvis = int(first.pelvis_id)
        self._graph = None
        self._use_graph = bool(graph) and self.device.is_cuda
        self._ready = True
        for i in range(n):
            self.read(i)

    # ------------------------------------------------------------------ host -> device
    def read(self, i: int) -> None:
        """Copy world ``i`` (state and physical parameters, after a reset or ``set_physical``)
        into row ``i`` of the device arrays and the host mirrors."""
        super().read(i)
        if not getattr(self, "_ready", False):
            return
        world = self.worlds[i]
        m, d, cfg = world.model, world.data, world.config
        gainprm, biasprm = m.actuator_gainprm.copy(), m.actuator_biasprm.copy()
        act = world.actuator_idx  # the position-control gains World.step_position loads
        gainprm[act, 0] = cfg.kp * world.kp_scale
        biasprm[act, 0], biasprm[act, 1], biasprm[act, 2] = (
            0.0,
            -cfg.kp * world.kp_scale,
            -cfg.kd * world.kd_scale,
        )
        host = {name: getattr(m, name) for name in RANDOMISED_FIELDS}
        host["actuator_gainprm"], host["actuator_biasprm"] = gainprm, biasprm
        for name, value in host.items():
            _assign_row(getattr(self.model, name), i, value)
        _assign_row(self.data.overflow, i, np.array(0))
        for name in ("qpos", "qvel", "qacc_warmstart", "ctrl", "qfrc_applied"):
            _assign_row(getattr(self.data, name), i, getattr(d, name))
        _assign_row(self.data.xfrc_applied, i, d.xfrc_applied)
        _assign_row(self.data.time, i, np.array(d.time))
        wc = world.world_config
        _assign_row(self._loaded, i, np.array(0))
        _assign_row(self._delay, i, np.array(min(wc.control_delay, self.substeps)))
        _assign_row(self._seed, i, np.array(wc.seed % (2**31)))
        _assign_row(self._period, i, np.array(0))
        _assign_row(self._noise_scale, i, wc.torque_perturbation * world.effort_limit)
        table = np.zeros((MAX_PUSHES, 5))
        if len(wc.pushes) > MAX_PUSHES:
            raise ValueError(f"world {i}: {len(wc.pushes)} pushes, the warp batch holds {MAX_PUSHES}")
        for p, push in enumerate(wc.pushes):
            table[p] = (push.start, push.duration, *push.force)
        _assign_row(self._pushes, i, table)

    # ------------------------------------------------------------------ the period
    def step_position(self, q_target: np.ndarray) -> BatchState:
        """One control period of every world under PD on ``q_target`` (N, J) with the
        config gains times each world's scales: ``World.step_position`` on the device."""
        start = time.perf_counter()
        self._target.assign(np.asarray(q_target, dtype=np.float32))
        self.run_period()
        self.physics_seconds += time.perf_counter() - start
        self.download()
        return self.state()

    def step(self, commands):
        raise NotImplementedError("WarpWorldBatch runs position control only (step_position); use WorldBatch")

    def run_period(self) -> None:
        """One control period on the device from the targets already in ``_target``."""
        wp = self.wp
        with wp.ScopedDevice(self.device):
            if not self._use_graph:
                self._period_kernels()
            else:
                if self._graph is None:
                    with wp.ScopedCapture() as capture:
                        self._period_kernels()
                    self._graph = capture.graph
                wp.capture_launch(self._graph)

    def _period_kernels(self) -> None:
        wp, k, n = self.wp, _kernels(), len(self.worlds)
        d, nu, nj = self.data, self._target.shape[1], self._noise_scale.shape[1]
        wp.launch(
            k["perturb_torques"],
            (n, nj),
            [self._seed, self._period, self._noise_scale, self._dofs, d.qfrc_applied],
        )
        wp.launch(k["count_period"], n, [self._period])
        for substep in range(self.substeps):
            wp.launch(
                k["select_ctrl"],
                (n, nu),
                [substep, self._delay, self._loaded, self._held, self._target, self._actuators, d.ctrl],
            )
            wp.launch(k["apply_pushes"], n, [d.time, self._pushes, self._pelvis, d.xfrc_applied])
            self.mjw.step(self.model, d)
        wp.launch(k["end_period"], (n, nu), [self._target, self._held, self._loaded])

    def download(self) -> None:
        """Copy the device state into the host mirrors that ``state()`` reads; RuntimeError
        where a world's contacts or constraints outgrew their pools (its physics is wrong)."""
        d = self.data
        overflow = d.overflow.numpy()
        if overflow.any():
            worlds = np.flatnonzero(overflow).tolist()
            raise RuntimeError(
                f"mujoco_warp pool overflow in worlds {worlds[:8]} (bitmask {int(overflow[worlds[0]])}, "
                f"mujoco_warp.OverflowType): raise njmax ({self.njmax}) or nconmax ({self.nconmax})"
            )
        self._time[:] = d.time.numpy()
        self._qpos[:] = d.qpos.numpy()
        self._qvel[:] = d.qvel.numpy()
        self._sensors[:] = d.sensordata.numpy()

    # ------------------------------------------------------------------ read-out
    def torch_views(self) -> dict:
        """Zero-copy torch tensors of the device's ``qpos``, ``qvel``, ``sensordata``,
        ``time`` and the position targets (N, J) the next ``run_period`` applies."""
        wp = self.wp
        return {
            "qpos": wp.to_torch(self.data.qpos),
            "qvel": wp.to_torch(self.data.qvel),
            "sensordata": wp.to_torch(self.data.sensordata),
            "time": wp.to_torch(self.data.time),
            "target": wp.to_torch(self._target),
        }


def _assign_row(array, i: int, value) -> None:
    """Row ``i`` of a device array (N, ...) from host values (warp's vector and matrix
    element types take the host value's last axes)."""
    row = array[i : i + 1]
    integer = array.dtype in (int, np.int32) or getattr(array.dtype, "__name__", "") == "int32"
    host = np.asarray(value, dtype=np.int32 if integer else np.float32)
    element = tuple(getattr(array.dtype, "_shape_", ()))
    row.assign(host.reshape(1, *row.shape[1:], *element))
