"""The QP controller's settings, nested by concern.

Every leaf name is unique across the groups, so a field is also addressed by its bare
name: ``qp_config(com_mpc=False, backend="daqp")``, ``--set mu=0.7``, the probe's
``--grid com_weight=20``. Why each default is what it is, with the runs that chose it:
``docs/qp.md``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from types import MappingProxyType

# field metadata: added after residual checkpoints recorded their base QP, with a default that
# is the behaviour before it (a record without the field means that default)
LATER = MappingProxyType({"added_later": True})


@dataclass
class SolverConfig:
    backend: str = "proxqp"
    backup_backend: str = "daqp"  # solves what ProxQP fails on, before any relaxation ("": none)
    qdd_regularisation: float = 1e-5
    force_regularisation: float = 1e-5
    # a cost on the corner forces' tangential parts: the internal forces between the feet
    # are otherwise free to sit at the friction limits, where the real feet slip
    tangential_force_weight: float = 1e-3
    limit_horizon: float = 0.1  # position limits as acceleration bounds over this horizon [s]
    timing: bool = False


@dataclass
class ContactConfig:
    mu: float = 0.6  # friction the QP assumes (the floor has 1.0: a margin against slips)
    max_normal_force: float = 600.0  # per sole corner [N]
    contact_kd: float = 20.0  # damping of the contact-acceleration constraint
    transition_time: float = 0.1  # force-bound ramp at touch-down / lift-off [s]
    touchdown_height: float = 0.01  # a scheduled foot within this of the floor counts as landed [m]
    sole_margin: float = 0.01  # shrink the foot box for the QP's corners [m]


@dataclass
class ScheduleConfig:
    kinematic_schedule: bool = True  # also require the reference foot to be slow and low
    stance_max_speed: float = 0.5  # reference foot slower than this [m/s] ...
    stance_max_height: float = 0.05  # ... and sole lower than this [m] may be scheduled as stance
    # clean the kinematic schedule as `motion optimize` does (motion.contact): no flight the
    # reference's CoM does not fall through, no swing under 0.2 s while the other foot stands.
    # Off by default (the committed tables); on it finishes more of every clip the QP falls on
    # (docs/qp.md)
    clean_schedule: bool = field(default=False, metadata=LATER)
    max_liftoff_delay: float = 0.5  # wait this long at most for the balance check [s]
    # the lift-off waits for the capture point c + c'/w (w = sqrt(g / h)) to be over the
    # staying feet, not the CoM: a CoM moving away from them is not yet balanced on them
    liftoff_capture_point: bool = True
    # a single-support swing whose reference ZMP leaves the stance foot by more than this
    # [m] is not taken: the foot stays down through it (<= 0: every swing is taken) ...
    skip_swing_zmp: float = 0.2
    # ... nor one whose ZMP is more than ``skip_swing_share_zmp`` [m] outside on at least
    # ``skip_swing_share`` of its frames (<= 0: off): infeasible throughout, not in a spike
    skip_swing_share: float = 0.25
    skip_swing_share_zmp: float = 0.05


@dataclass
class BalanceConfig:
    """Rules that move the CoM target off the reference's (``wbc.balance``)."""

    support_preview: float = 0.4  # CoM target kept over the feet still standing this far ahead [s]
    com_in_support: bool = True  # without the plan: project the CoM target into that support
    support_margin: float = 0.005  # shrink that support polygon by this [m]
    # centring: in a lasting double support with the robot's soles away from the
    # reference's, the CoM target moves towards the middle of the robot's soles (blend 0
    # -> 1 between the two sole errors [m]) and the CoM weight rises up to the scale
    com_centring: bool = True
    centring_error_low: float = 0.06
    centring_error_high: float = 0.15
    centring_com_scale: float = 10.0
    # anchoring: the reference's world-frame targets shifted by the standing feet's offset
    # from the reference's, low-passed over this [s] (0: off)
    anchor_time: float = 0.0


@dataclass
class PlanConfig:
    """The ZMP-preview CoM plan (``wbc.com_mpc``): the horizontal CoM acceleration from a
    linear-inverted-pendulum plan whose ZMP stays in the scheduled supports."""

    com_mpc: bool = True
    mpc_com_weight: float = 1000.0  # the CoM task's weight with the plan
    mpc_horizon: float = 1.0  # [s]
    mpc_dt: float = 0.05  # [s]
    mpc_margin: float = 0.01  # shrink the supports by this [m]
    mpc_ref_margin: float = 0.06  # the reference CoM planned towards is kept this far inside [m]
    mpc_zmp_weight: float = 1e-3
    mpc_zmp_rate_weight: float = 1e-2
    mpc_capture_weight: float = 10.0


@dataclass
class TaskConfig:
    posture_weight: float = 1.0
    leg_posture_scale: float = 1.0  # posture weight of the 12 leg joints relative to the rest
    # a standing leg's posture only damps it (contacts, CoM and pelvis place it)
    stance_leg_hold: bool = False
    stepping_com_scale: float = 1.0  # CoM weight times this while a foot swings or waits to lift
    posture_kp: float = 200.0
    com_weight: float = 20.0  # without the ZMP plan
    com_kp: float = 100.0
    pelvis_weight: float = 10.0
    torso_weight: float = 5.0
    orientation_kp: float = 150.0
    hand_weight: float = 0.0  # >0: track the hands' position relative to the pelvis
    hand_kp: float = 100.0
    swing_weight: float = 20.0
    swing_kp: float = 300.0
    impedance_scale: float = 0.5  # joint PD around the predicted state, times the config gains
    # a motion that carries its planned contact wrench (``motion optimize``): each standing
    # foot's corner forces are drawn towards it, at this weight on the wrench error in units
    # of the robot's weight (the moment's on a 0.1 m arm); 0: the forces are free
    wrench_weight: float = field(default=0.0, metadata=LATER)


@dataclass
class QPConfig:
    solver: SolverConfig = field(default_factory=SolverConfig)
    contacts: ContactConfig = field(default_factory=ContactConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    balance: BalanceConfig = field(default_factory=BalanceConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    tasks: TaskConfig = field(default_factory=TaskConfig)


def _leaves() -> dict[str, tuple[str, dataclasses.Field]]:
    """Leaf name -> (group, field) over every group of ``QPConfig``."""
    out = {}
    for group in dataclasses.fields(QPConfig):
        for leaf in dataclasses.fields(group.default_factory):
            out[leaf.name] = (group.name, leaf)
    return out


LEAVES = _leaves()


def qp_config(base: QPConfig | None = None, **fields) -> QPConfig:
    """``base`` (default: the defaults) with fields given by their leaf names
    (``qp_config(com_mpc=False)``) or as ``group__field``; ValueError names an unknown one."""
    config = base or QPConfig()
    changes: dict[str, dict] = {}
    for name, value in fields.items():
        group, leaf = _resolve(name)
        changes.setdefault(group, {})[leaf] = value
    return dataclasses.replace(
        config, **{g: dataclasses.replace(getattr(config, g), **c) for g, c in changes.items()}
    )


def _resolve(name: str) -> tuple[str, str]:
    group, _, leaf = name.replace("__", ".").rpartition(".")
    if leaf not in LEAVES or (group and LEAVES[leaf][0] != group):
        raise ValueError(f"unknown QPConfig field {name!r}; known: {', '.join(sorted(LEAVES))}")
    return LEAVES[leaf][0], leaf


def qp_config_overrides(items: list[str]) -> dict:
    """``["KEY=VALUE", ...]`` as typed field values for ``qp_config`` (KEY a leaf name or
    ``group.leaf``; ValueError naming an unknown field or a bad bool)."""
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        group, leaf = _resolve(key)
        kind = LEAVES[leaf][1].type
        if kind == "bool":
            word = value.strip().lower()
            if word not in ("1", "true", "yes", "on", "0", "false", "no", "off"):
                raise ValueError(
                    f"QPConfig field {key!r} is a bool: expected 1/0, true/false, yes/no or on/off, got {value!r}"
                )
            out[leaf] = word in ("1", "true", "yes", "on")
        else:
            out[leaf] = {"str": str, "int": int}.get(kind, float)(value)
    return out


def qp_config_json(config: QPConfig) -> str:
    return json.dumps(dataclasses.asdict(config), sort_keys=True)


def qp_config_from_json(record: str | None) -> QPConfig:
    """The ``QPConfig`` a residual checkpoint recorded for its base controller: JSON of
    every group and field. A record that lacks a field, or has one this version does not
    know, is an error: the base would silently differ from the one the policy was trained
    over. The exception: a field added after records were written whose default is the
    behaviour before it (``metadata=LATER``) takes that default."""
    if not record:
        raise ValueError("the checkpoint records no base QP configuration (base_qp)")
    groups = json.loads(record)
    known = {g.name: g.default_factory for g in dataclasses.fields(QPConfig)}
    if set(groups) != set(known):
        raise ValueError(
            f"recorded QP config has groups {sorted(groups)}, this version {sorted(known)} "
            "(a flat record is from before the groups: rewrite it with qp_config_json(qp_config(**record)))"
        )
    built = {}
    for name, cls in known.items():
        fields = groups[name]
        names = {f.name for f in dataclasses.fields(cls)}
        later = {f.name for f in dataclasses.fields(cls) if f.metadata.get("added_later")}
        unknown, missing = sorted(set(fields) - names), sorted(names - set(fields) - later)
        if unknown:
            raise ValueError(f"recorded QP config has fields this version lacks: {unknown}")
        if missing:
            raise ValueError(f"recorded QP config lacks fields: {missing}")
        built[name] = cls(**fields)
    return QPConfig(**built)
