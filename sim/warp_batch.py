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
``WarpPhysics.torch_views`` gives zero-copy torch tensors of the device arrays (``rl.torch_env``).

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


def physical_rows(world: World) -> dict[str, np.ndarray]:
    """One world's row of every per-world field: the ``RANDOMISED_FIELDS`` of its model
    (the actuators with the position gains ``World.step_position`` loads) and its control
    period's parameters (``delay``, ``seed``, ``noise_scale``, ``pushes``)."""
    m, cfg, wc = world.model, world.config, world.world_config
    rows = {name: getattr(m, name).copy() for name in RANDOMISED_FIELDS}
    act = world.actuator_idx
    rows["actuator_gainprm"][act, 0] = cfg.kp * world.kp_scale
    rows["actuator_biasprm"][act, :3] = np.stack(
        [np.zeros(len(act)), -cfg.kp * world.kp_scale, -cfg.kd * world.kd_scale], axis=1
    )
    if len(wc.pushes) > MAX_PUSHES:
        raise ValueError(f"{len(wc.pushes)} pushes in one world; the warp batch holds {MAX_PUSHES}")
    pushes = np.zeros((MAX_PUSHES, 5))
    for p, push in enumerate(wc.pushes):
        pushes[p] = (push.start, push.duration, *push.force)
    rows.update(
        delay=np.array(min(wc.control_delay, world.substeps)),
        seed=np.array(wc.seed % (2**31)),
        noise_scale=wc.torque_perturbation * world.effort_limit,
        pushes=pushes,
    )
    return rows


PERIOD_FIELDS = ("delay", "seed", "noise_scale", "pushes")


class WarpPhysics:
    """N copies of ``world``'s model on a warp device and the control period's kernels
    (``run_period``); no host worlds. Per-world fields are written row by row
    (``write_rows``) or through ``torch_views``.

    ``graph``: capture the control period as a CUDA graph (ignored on the CPU device).
    """

    def __init__(
        self,
        world: World,
        num_worlds: int,
        device: str = "cpu",
        nconmax: int = DEFAULT_NCONMAX,
        njmax: int = DEFAULT_NJMAX,
        graph: bool = True,
    ):
        wp, mjw = import_warp()
        self.wp, self.mjw = wp, mjw
        self.device = wp.get_device(device)
        n, nu = num_worlds, len(world.actuator_idx)
        self.num_worlds, self.substeps = n, world.substeps
        self.njmax, self.nconmax = njmax, nconmax
        with wp.ScopedDevice(self.device):
            self.model = mjw.put_model(world.model, batch_sizes=dict.fromkeys(RANDOMISED_FIELDS, n))
            self.data = mjw.make_data(world.model, nworld=n, nconmax=nconmax, njmax=njmax)
            self.target = wp.zeros((n, nu), dtype=float)  # the position targets of the next period
            self.held = wp.zeros((n, nu), dtype=float)  # the last period's, held over the delay
            self.loaded = wp.zeros(n, dtype=int)  # a target was applied since the reset
            self.delay = wp.zeros(n, dtype=int)
            self.seed = wp.zeros(n, dtype=int)
            self.period = wp.zeros(n, dtype=int)
            self.noise_scale = wp.zeros((n, len(world.dof_idx)), dtype=float)
            self.pushes = wp.zeros((n, MAX_PUSHES, 5), dtype=float)
            self._actuators = wp.array(world.actuator_idx.astype(np.int32), dtype=int)
            self._dofs = wp.array(world.dof_idx.astype(np.int32), dtype=int)
        self._pelvis = int(world.pelvis_id)
        self._graphs: dict = {}  # the captured period and forward (CUDA)
        self._warm: set[str] = set()  # launched once outside a capture
        self._use_graph = bool(graph) and self.device.is_cuda
        self._capture_stream = wp.Stream(self.device) if self._use_graph else None
        self._torch_stream = None
        self.physics_seconds = 0.0

    def write_rows(self, i: int, rows: dict[str, np.ndarray]) -> None:
        """Row ``i`` of the named per-world fields (``physical_rows``' keys) from host values;
        a new episode: the delay's hold and the noise's counter start again."""
        for name, value in rows.items():
            _assign_row(getattr(self, name) if name in PERIOD_FIELDS else getattr(self.model, name), i, value)
        _assign_row(self.loaded, i, np.array(0))
        _assign_row(self.period, i, np.array(0))
        _assign_row(self.data.overflow, i, np.array(0))

    def write_state(self, i: int, data) -> None:
        """Row ``i`` of the device state from a host ``MjData``."""
        for name in ("qpos", "qvel", "qacc_warmstart", "ctrl", "qfrc_applied", "xfrc_applied"):
            _assign_row(getattr(self.data, name), i, getattr(data, name))
        _assign_row(self.data.time, i, np.array(data.time))

    def run_period(self) -> None:
        """One control period on the device from the targets already in ``target``.

        On a CUDA device: launched on torch's current stream, so tensors written through
        ``torch_views`` are ordered with the kernels; the first period runs as is (it loads
        mujoco_warp's kernels), the second is captured as a graph on a stream of warp's own (a
        capture cannot run on torch's default stream) and every later one replays it on torch's.
        ``physics_seconds`` then counts the launches, not the device's work."""
        start = time.perf_counter()
        self._launch("period", self._period_kernels)
        self.physics_seconds += time.perf_counter() - start

    def forward(self) -> None:
        """``mj_forward`` of every world (the read-out at the current state); captured as a
        graph on CUDA as the period is (outside one, mujoco_warp's conditional loops wait on
        the host)."""
        self._launch("forward", lambda: self.mjw.forward(self.model, self.data))

    def _launch(self, name: str, kernels) -> None:
        wp = self.wp
        with self._scope():
            if not self._use_graph or name not in self._warm:
                kernels()
                self._warm.add(name)
                return
            if name not in self._graphs:
                with wp.ScopedStream(self._capture_stream), wp.ScopedCapture() as capture:
                    kernels()
                self._graphs[name] = capture.graph
            wp.capture_launch(self._graphs[name])

    def _scope(self):
        """The device, and on CUDA torch's current stream, for warp's launches."""
        import contextlib

        stack = contextlib.ExitStack()
        stack.enter_context(self.wp.ScopedDevice(self.device))
        if self.device.is_cuda:
            import torch

            current = torch.cuda.current_stream(torch.device(f"cuda:{self.device.ordinal}"))
            if self._torch_stream is None or self._torch_stream[0] != current.cuda_stream:
                self._torch_stream = (current.cuda_stream, self.wp.stream_from_torch(current))
            stack.enter_context(self.wp.ScopedStream(self._torch_stream[1]))
        return stack

    def _period_kernels(self) -> None:
        wp, k, n = self.wp, _kernels(), self.num_worlds
        d, nu, nj = self.data, self.target.shape[1], self.noise_scale.shape[1]
        wp.launch(
            k["perturb_torques"],
            (n, nj),
            [self.seed, self.period, self.noise_scale, self._dofs, d.qfrc_applied],
        )
        wp.launch(k["count_period"], n, [self.period])
        for substep in range(self.substeps):
            wp.launch(
                k["select_ctrl"],
                (n, nu),
                [substep, self.delay, self.loaded, self.held, self.target, self._actuators, d.ctrl],
            )
            wp.launch(k["apply_pushes"], n, [d.time, self.pushes, self._pelvis, d.xfrc_applied])
            self.mjw.step(self.model, d)
        wp.launch(k["end_period"], (n, nu), [self.target, self.held, self.loaded])

    def check_overflow(self) -> None:
        """RuntimeError where a world's contacts or constraints outgrew their pools (its
        physics is then wrong)."""
        overflow = self.data.overflow.numpy()
        if overflow.any():
            worlds = np.flatnonzero(overflow).tolist()
            raise RuntimeError(
                f"mujoco_warp pool overflow in worlds {worlds[:8]} (bitmask {int(overflow[worlds[0]])}, "
                f"mujoco_warp.OverflowType): raise njmax ({self.njmax}) or nconmax ({self.nconmax})"
            )

    def torch_views(self) -> dict:
        """Zero-copy torch tensors of the device arrays: the state (``qpos``, ``qvel``,
        ``sensordata``, ``time``, ``qacc_warmstart``, ``ctrl``, ``qfrc_applied``,
        ``xfrc_applied``, ``overflow``), the period's (``target``, ``loaded``, ``period`` and
        ``PERIOD_FIELDS``) and the model's ``RANDOMISED_FIELDS`` (vector elements as a last axis)."""
        wp, d = self.wp, self.data
        views = {
            name: wp.to_torch(getattr(d, name))
            for name in (
                "qpos",
                "qvel",
                "sensordata",
                "time",
                "qacc_warmstart",
                "ctrl",
                "qfrc_applied",
                "overflow",
            )
        }
        views["xfrc_applied"] = wp.to_torch(d.xfrc_applied)
        for name in ("target", "loaded", "period", *PERIOD_FIELDS):
            views[name] = wp.to_torch(getattr(self, name))
        for name in RANDOMISED_FIELDS:
            views[name] = wp.to_torch(getattr(self.model, name))
        return views


class WarpWorldBatch(WorldBatch):
    """``WorldBatch`` whose physics runs on MuJoCo Warp (``device`` "cpu" or "cuda[:k]"):
    the host worlds hold each world's physical parameters and resets; ``read(i)`` copies
    world ``i`` to the device.

    Position control only (``step_position``, the PBHC env's action): a full ``Command``
    per world (the QP, the residual) changes gains every step and stays on ``WorldBatch``.
    """

    def __init__(
        self,
        worlds: Sequence[World],
        device: str = "cpu",
        nconmax: int = DEFAULT_NCONMAX,
        njmax: int = DEFAULT_NJMAX,
        graph: bool = True,
    ):
        self.physics = None
        super().__init__(worlds)  # checks the worlds and sizes the host mirrors (it calls read)
        for w in self.worlds:
            if w.substeps != self.worlds[0].substeps:
                raise ValueError("all worlds of a WarpWorldBatch must share one control and physics rate")
        self.physics = WarpPhysics(self.worlds[0], len(self.worlds), device, nconmax, njmax, graph)
        for i in range(len(self.worlds)):
            self.read(i)

    @property
    def model(self):
        return self.physics.model

    @property
    def data(self):
        return self.physics.data

    @property
    def device(self):
        return self.physics.device

    def read(self, i: int) -> None:
        """Copy world ``i`` (state and physical parameters, after a reset or ``set_physical``)
        into row ``i`` of the device arrays and the host mirrors."""
        super().read(i)
        if self.physics is not None:
            world = self.worlds[i]
            self.physics.write_rows(i, physical_rows(world))
            self.physics.write_state(i, world.data)

    def step_position(self, q_target: np.ndarray) -> BatchState:
        """One control period of every world under PD on ``q_target`` (N, J) with the
        config gains times each world's scales: ``World.step_position`` on the device."""
        physics = self.physics
        physics.target.assign(np.asarray(q_target, dtype=np.float32))
        before = physics.physics_seconds
        physics.run_period()
        self.download()
        self.physics_seconds += physics.physics_seconds - before
        return self.state()

    def step(self, commands):
        raise NotImplementedError("WarpWorldBatch runs position control only (step_position); use WorldBatch")

    def download(self) -> None:
        """Copy the device state into the host mirrors that ``state()`` reads (RuntimeError
        on a pool overflow)."""
        self.physics.check_overflow()
        d = self.physics.data
        self._time[:] = d.time.numpy()
        self._qpos[:] = d.qpos.numpy()
        self._qvel[:] = d.qvel.numpy()
        self._sensors[:] = d.sensordata.numpy()


def _assign_row(array, i: int, value) -> None:
    """Row ``i`` of a device array (N, ...) from host values (warp's vector and matrix
    element types take the host value's last axes)."""
    row = array[i : i + 1]
    integer = array.dtype in (int, np.int32) or getattr(array.dtype, "__name__", "") == "int32"
    host = np.asarray(value, dtype=np.int32 if integer else np.float32)
    element = tuple(getattr(array.dtype, "_shape_", ()))
    row.assign(host.reshape(1, *row.shape[1:], *element))
