"""The presets of ``kungfubot ablate``: per ablation, its variants (the ``kungfubot train``
flags each adds to the shared recipe), default motions, worlds, metrics and the paper's claim."""

from __future__ import annotations

from dataclasses import dataclass

from rl.__main__ import TEACHER_RECIPE

# the teacher recipe, spelled out (so a variant's command says what it trained with): every
# variant trains with it, its best.pt chosen after the hand-over to PPO (the DAgger clone is
# the QP's, whatever the variant)
RECIPE = (
    "--teacher",
    "qp",
    *(str(x) for flag, value in TEACHER_RECIPE.items() for x in (flag, value)),
    "--best-from-ppo",
)
# how a run chooses its policy, not how it trains: runs that differ only here compare
SELECTION_FIELDS = ("best_from_ppo",)


@dataclass(frozen=True)
class Variant:
    name: str
    flags: tuple[str, ...]
    label: str


@dataclass(frozen=True)
class Preset:
    name: str
    title: str
    fields: tuple[str, ...]  # the TrainConfig fields the variants may differ in
    variants: tuple[Variant, ...]
    motions: tuple[str, ...]  # default motions (built-in names)
    worlds: tuple[str, ...]  # "nominal", "dr+pushes"
    metrics: tuple[str, ...]
    paper: str  # what the paper reports, in a sentence


PRESETS = {
    "sigma": Preset(
        "sigma",
        "Adaptive tracking factor against fixed sigma (paper Table 12)",
        ("sigma",),
        (
            Variant("adaptive", ("--sigma", "adaptive"), "adaptive sigma (PBHC)"),
            Variant("coarse", ("--sigma", "coarse"), "fixed: coarse (PBHC's initial sigmas)"),
            Variant("medium", ("--sigma", "medium"), "fixed: medium"),
            Variant("upper", ("--sigma", "upper"), "fixed: upper"),
            Variant("lower", ("--sigma", "lower"), "fixed: lower"),
        ),
        ("human_squat", "human_front_kick"),
        ("nominal",),
        ("elr", "E_mpbpe_mm", "E_g_mpbpe_mm", "E_mpjpe_mrad", "E_mpbve"),
        "adaptive sigma is close to the best fixed setting on every motion, while each fixed setting "
        "is best on some motions only (Table 12; its numbers and the fixed values could not be read "
        "here: ours are in assets/sigma.toml)",
    ),
    "contact-mask": Preset(
        "contact-mask",
        "The contact-mask reward (paper Table 13)",
        ("reward_off",),
        (
            Variant("with", (), "with the contact-mask reward (PBHC)"),
            Variant("without", ("--reward-off", "contact_mask"), "without it"),
        ),
        ("human_squat", "human_front_kick"),
        ("nominal",),
        ("elr", "E_contact", "E_mpbpe_mm", "E_g_mpbpe_mm", "E_mpjpe_mrad"),
        "the contact-mask reward lowers the contact error (Table 13; its numbers could not be read here)",
    ),
    "sim2sim": Preset(
        "sim2sim",
        "Domain randomisation, scored in the nominal and a perturbed world (paper Table 2, in simulation)",
        ("dr",),
        (
            Variant("dr", ("--dr",), "trained with DR (PBHC Table 7 ranges)"),
            Variant("nodr", ("--no-dr",), "trained without DR"),
        ),
        ("human_squat",),
        ("nominal", "dr+pushes"),
        ("elr", "E_mpbpe_mm", "E_g_mpbpe_mm", "E_mpjpe_mrad"),
        "a policy trained with DR holds in another simulator and on the robot with little loss "
        "(Table 2: MuJoCo and real E_mpbpe 33.2 and 36.6 mm on Tai Chi)",
    ),
}
