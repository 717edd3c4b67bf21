"""The open issues' goals, as data the reports check (issue 15): add a goal here in one line.

Each goal is a :class:`~testbed.experiments.stats.Goal`: a text, a quantity computed from the report's
lookup, an operator and a bound, judged on the 95 % t-interval of the quantity over the units (trials of
the held-out set, or episode seeds of the grid): "met", "missed" or "undecided" (the interval straddles
the bound). Differences of two rows are paired by unit (the same trials, the same seeds).

Open-loop lookup (``softleg reproduce``, a :class:`~testbed.experiments.evaluation.TrialTable`)::

    t(scenario, fd=True, metric="rmse", joint=-1)  # per-trial knee RMSE; "seg:lost", "f1", ...

Closed-loop lookup (the tracking grid, :mod:`testbed.experiments.tracking_report`)::

    c(controller, estimator, fault, metric="rmse")  # per-seed RMSE after onset; "estimate_rmse", "false_alarms"

A goal whose rows a run lacks (a quick run, a controller not in the grid) is "not measured".
"""

from __future__ import annotations

from testbed.experiments.evaluation import EXTRA_FAULTS, PAPER_FAULTS, TrialTable
from testbed.experiments.stats import Goal

FAULTS_30 = PAPER_FAULTS  # lost, stretch, offset, deviation on 30 % of the sensors


def _levels(t: TrialTable) -> list[int]:
    return [p for p in range(0, 100, 10) if t.has(f"offset_{p}") and t.has(f"offset_{p}", False)]


def _extra(t: TrialTable) -> list[str]:
    return [f for f in EXTRA_FAULTS if t.has(f)]


def _seg(t: TrialTable, name: str, fd: bool = True, joint: str | int = -1):
    return t("consecutive", fd, f"seg:{name}", joint)


# ---------------------------------------------------------------------------------------- open loop
#: ``original`` (Tables 2-3 and the faults beyond the paper).
ORIGINAL_GOALS: tuple[Goal, ...] = (
    Goal("Normal with fault detection", lambda t: t("normal"), "<=", 3.0, issue=5),
    Goal("Normal, with minus without fault detection", lambda t: t("normal") - t("normal", False), "<=", 0.3, issue=5),
    Goal(
        "Each 30 % fault (Separate) with fault detection, minus Normal",
        lambda t: {n: t(n) - t("normal") for n in FAULTS_30},
        "<=",
        1.0,
        issue=5,
    ),
    Goal(
        "Each 30 % state of the Consecutive run with fault detection, minus Normal",
        lambda t: {n: _seg(t, n) - t("normal") for n in FAULTS_30},
        "<=",
        1.0,
        issue=5,
    ),
    Goal(
        "Offset 30 % without fault detection, minus Normal without",
        lambda t: t("offset", False) - t("normal", False),
        ">=",
        5.0,
        issue=5,
    ),
    Goal("Sweep with fault detection, 50 % minus 0 %", lambda t: t("offset_50") - t("offset_0"), "<=", 1.5, issue=5),
    Goal("Sweep with fault detection, 80 % minus 0 %", lambda t: t("offset_80") - t("offset_0"), "<=", 4.0, issue=5),
    Goal("Offset 30 %: detector F1", lambda t: t("offset", True, "f1"), ">=", 0.95, issue="5, 11", unit="", digits=3),
    Goal(
        "Offset 30 %: healthy false alarms",
        lambda t: t("offset", True, "false_alarm_rate"),
        "<=",
        0.01,
        issue=5,
        unit="%",
        scale=100,
    ),
    Goal(
        "Normal: healthy false alarms",
        lambda t: t("normal", True, "false_alarm_rate"),
        "<=",
        0.01,
        issue="11, 13",
        unit="%",
        scale=100,
    ),
    Goal(
        "Offset sweep, with minus without fault detection",
        lambda t: {f"{p} %": t(f"offset_{p}") - t(f"offset_{p}", False) for p in _levels(t)},
        "<=",
        0.0,
        issue=13,
    ),
    Goal("Sweep with fault detection, 50 % minus 0 %", lambda t: t("offset_50") - t("offset_0"), "<=", 2.0, issue=13),
    Goal("Sweep with fault detection, 80 % minus 0 %", lambda t: t("offset_80") - t("offset_0"), "<=", 4.0, issue=13),
    Goal(
        "Faults beyond the paper (30 %), with minus without fault detection",
        lambda t: {f: t(f) - t(f, False) for f in _extra(t)},
        "<=",
        0.0,
        issue=13,
    ),
    Goal(
        "Faults beyond the paper (30 %): detector precision",
        lambda t: {f: t(f, True, "precision") for f in _extra(t)},
        ">=",
        0.95,
        issue=13,
        unit="",
        digits=3,
    ),
    Goal(
        "Faults beyond the paper (30 %): detector recall",
        lambda t: {f: t(f, True, "recall") for f in _extra(t)},
        ">=",
        0.8,
        issue=13,
        unit="",
        digits=3,
    ),
)


def joint_goals(joint: str) -> tuple[Goal, ...]:
    """``rflb`` and ``six_muscle``, per joint (the paper's Table 4)."""
    cells = ("normal", *FAULTS_30)

    def fd_minus_nofd(t: TrialTable) -> dict:
        out = {f"{n} Separate": t(n, joint=joint) - t(n, False, joint=joint) for n in cells}
        out |= {f"{n} Consecutive": _seg(t, n, True, joint) - _seg(t, n, False, joint) for n in cells}
        return out

    return (
        Goal(
            f"{joint}: each 30 % fault (Separate) with fault detection, minus Normal",
            lambda t: {n: t(n, joint=joint) - t("normal", joint=joint) for n in FAULTS_30},
            "<=",
            2.0,
            issue="5, 13",
        ),
        Goal(f"{joint}: Table 4 cells, with minus without fault detection", fd_minus_nofd, "<=", 0.3, issue=13),
    )


def open_loop_goals(model: str, joints: tuple[str, ...]) -> tuple[Goal, ...]:
    """The goals `softleg reproduce` checks for ``model``."""
    if model == "original":
        return ORIGINAL_GOALS
    return tuple(g for j in joints for g in joint_goals(j))


#: Issue 13's goals on the held and loaded trials of the held-out set (``original``). World lookup
#: (``softleg reproduce``: :func:`testbed.experiments.world.world_samples` on the world rows)::
#:
#:     w(case, variant, field)  # per-trial values; case hold|load, variant detection|without
WORLD_GOALS: tuple[Goal, ...] = (
    Goal(
        "Foot held, with fault detection: knee RMSE during the holds",
        lambda w: w("hold", "detection", "rmse_during"),
        "<=",
        3.0,
        issue=13,
    ),  # fmt: skip
    Goal(
        "Foot held: healthy readings flagged during the holds",
        lambda w: w("hold", "detection", "flagged_during"),
        "<=",
        0.02,
        issue=13,
        unit="%",
        scale=100,
    ),
    Goal(
        "Knee loaded, with fault detection: knee RMSE over the trial",
        lambda w: w("load", "detection", "rmse"),
        "<=",
        3.0,
        issue=13,
    ),  # fmt: skip
)


def world_goals(model: str) -> tuple[Goal, ...]:
    """The world goals `softleg reproduce` checks for ``model`` (issue 13 sets them for ``original``)."""
    return WORLD_GOALS if model == "original" else ()


# -------------------------------------------------------------------------------------- closed loop
def _pid(c, fault: str, metric: str = "rmse", mode: str = "fd"):
    return c("pid", mode, fault, metric)


#: The grid's PID goals (issue 6's, from RESULTS.md's tracking section, and issue 11's).
PID_GOALS: tuple[Goal, ...] = (
    Goal(
        "PID with fault detection, each 30 % fault minus healthy",
        lambda c: {f: _pid(c, f) - _pid(c, "none") for f in FAULTS_30},
        "within",
        (-1.0, 1.0),
        issue=6,
    ),
    Goal(
        "PID without fault detection, Offset minus healthy",
        lambda c: _pid(c, "offset", mode="nofd") - _pid(c, "none", mode="nofd"),
        ">=",
        5.0,
        issue=6,
    ),
    Goal("PID with fault detection, healthy", lambda c: _pid(c, "none"), "<=", 2.5, issue=11),
    Goal(
        "PID with fault detection, each 30 % fault minus healthy",
        lambda c: {f: _pid(c, f) - _pid(c, "none") for f in FAULTS_30},
        "<=",
        0.5,
        issue=11,
    ),
    Goal(
        "PID without fault detection, Stretch, Offset, Deviation minus healthy",
        lambda c: {
            f: _pid(c, f, mode="nofd") - _pid(c, "none", mode="nofd") for f in ("stretch", "offset", "deviation")
        },
        ">=",
        3.0,
        issue=11,
    ),
    Goal(
        "Estimate RMSE in the PID loop with fault detection, healthy",
        lambda c: _pid(c, "none", "estimate_rmse"),
        "<=",
        2.5,
        issue=11,
    ),
    Goal(
        "Estimate RMSE in the PID loop with fault detection, each 30 % fault",
        lambda c: {f: _pid(c, f, "estimate_rmse") for f in FAULTS_30},
        "<=",
        3.5,
        issue=11,
    ),
    Goal(
        "Healthy false alarms in the PID loop with fault detection, no fault",
        lambda c: _pid(c, "none", "false_alarms"),
        "<=",
        0.01,
        issue=11,
        unit="%",
        scale=100,
    ),
)


def sb3_goals(name: str) -> tuple[Goal, ...]:
    """Issue 14's goals for one SB3 controller of the grid, each against the PID on the same seeds.

    Stated per controller, not for "the best": picking the best policy by its test-set score would be
    a choice made on the test set.
    """
    label = name if not name.startswith("residual_") else f"{name} (residual RL on the PID, not pure)"
    return (
        Goal(
            f"{label} with fault detection, healthy, minus 1.2 x the PID's",
            lambda c: c(name, "fd", "none") - 1.2 * _pid(c, "none"),
            "<=",
            0.0,
            issue=14,
        ),
        Goal(
            f"{label}: each 30 % fault's cost minus the PID's (with fault detection)",
            lambda c: {
                f: (c(name, "fd", f) - c(name, "fd", "none")) - (_pid(c, f) - _pid(c, "none")) for f in FAULTS_30
            },
            "<=",
            0.5,
            issue=14,
        ),
        Goal(
            f"{label} on the true angle, minus 2 x the oracle PID's",
            lambda c: c(name, "oracle", "none") - 2.0 * _pid(c, "none", mode="oracle"),
            "<=",
            0.0,
            issue=14,
        ),
    )


#: Issue 11's goal for `rflb` and `six_muscle`: their PID with detection, healthy, within 2x their own oracle.
OTHER_LEG_GOALS: tuple[Goal, ...] = (
    Goal(
        "PID with fault detection, healthy, minus 2 x the oracle PID's (rflb, six_muscle)",
        lambda c: _pid(c, "none") - 2.0 * _pid(c, "none", mode="oracle"),
        "<=",
        0.0,
        issue=11,
    ),
)


def tracking_goals(controllers: tuple[str, ...], model: str = "original") -> tuple[Goal, ...]:
    """The goals the tracking grid checks: the PID's (and, on a leg other than ``original``, issue 11's 2x-oracle
    goal), and issue 14's for each SB3 controller run."""
    legs = () if model == "original" else OTHER_LEG_GOALS
    return PID_GOALS + legs + tuple(g for c in controllers if c != "pid" for g in sb3_goals(c))
