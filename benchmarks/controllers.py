"""Controller specs on the command line: ``pd``, ``onnx:PATH``, ``qp[:BACKEND][,KEY=VALUE...]``
(QPConfig overrides), ``teacher[:BACKEND][,KEY=VALUE...]`` (the QP's commands applied as a
policy's PD targets: what ``train --teacher qp`` regresses on), ``rl:CKPT``, ``residual:CKPT``."""

from __future__ import annotations

from collections.abc import Callable

from sim.pd import PDReplay
from sim.rollout import Controller


class ControllerSpecError(ValueError):
    pass


def _onnx(arg: str) -> Controller:
    """A PBHC-exported policy, or one of ours (``python -m rl export-onnx``: a .json layout beside it)."""
    from pathlib import Path

    if not arg:
        raise ControllerSpecError("onnx needs a path: --controller onnx:PATH/model.onnx")
    if Path(arg).with_suffix(".json").is_file():
        from rl.policy import OnnxActorController

        return OnnxActorController(arg)
    from rl.pbhc_onnx import OnnxPolicy

    return OnnxPolicy(arg)


def _pd(arg: str) -> Controller:
    if arg:
        raise ControllerSpecError(f"pd takes no argument, got {arg!r}")
    return PDReplay()


def _qp(arg: str) -> Controller:
    """``qp`` (ProxQP) or ``qp:BACKEND`` with any installed qpsolvers backend (daqp, osqp,
    ...), optionally followed by QPConfig overrides: ``qp:daqp,anchor_time=0.1`` or
    ``qp:mpc_com_weight=300``."""
    from wbc.config import qp_config, qp_config_overrides
    from wbc.controller import QPController

    items = [item for item in arg.split(",") if item]
    backends = [item for item in items if "=" not in item]
    if len(backends) > 1:
        raise ControllerSpecError(f"qp takes one backend, got {backends}")
    try:
        overrides = qp_config_overrides([item for item in items if "=" in item])
    except ValueError as exc:
        raise ControllerSpecError(str(exc)) from exc
    return QPController(qp_config(**{"backend": backends[0] if backends else "proxqp", **overrides}))


def _teacher(arg: str) -> Controller:
    from rl.teacher import LabelledQP

    return LabelledQP(_qp(arg or "daqp"))


def _rl(arg: str) -> Controller:
    from rl.policy import PolicyController

    if not arg:
        raise ControllerSpecError("rl needs a checkpoint: --controller rl:RUN_DIR/model.pt")
    return PolicyController(arg, residual=False)


def _residual(arg: str) -> Controller:
    from rl.policy import PolicyController

    if not arg:
        raise ControllerSpecError("residual needs a checkpoint: --controller residual:RUN_DIR/model.pt")
    return PolicyController(arg, residual=True)


REGISTRY: dict[str, Callable[[str], Controller]] = {
    "pd": _pd,
    "onnx": _onnx,
    "qp": _qp,
    "teacher": _teacher,
    "rl": _rl,
    "residual": _residual,
}


def make_controller(spec: str) -> Controller:
    """Build a fresh controller from ``NAME`` or ``NAME:ARG``."""
    name, _, arg = spec.partition(":")
    if name not in REGISTRY:
        raise ControllerSpecError(f"unknown controller {spec!r}; known: {', '.join(sorted(REGISTRY))}")
    return REGISTRY[name](arg)
