"""The tracking grid's report: rows from episodes, intervals over seeds, goals computed by code."""

import re

import numpy as np

from testbed import splits
from testbed.experiments.tracking import Episode, TrackConfig
from testbed.experiments.tracking_report import GridTable, episode_row, seed_set, write_report

SEEDS = splits.TEST_EPISODES.first(10)


def test_episode_row_scores_after_the_onset_and_counts_false_alarms_on_healthy_readings():
    t = np.arange(1, 101) * 0.1  # 10 s
    true = np.zeros((100, 1))
    target = np.zeros((100, 1))
    target[t > 4.0] = np.radians(2.0)  # 2 deg off after the onset only
    estimate = true.copy()
    estimate[t > 4.0] = np.radians(1.0)
    mask = np.zeros((100, 10), bool)
    mask[t > 4.0, :3] = True  # three sensors faulty after 4 s
    zeroed = mask.copy()
    zeroed[80:, 5] = True  # one healthy sensor removed for the last 2 s: a false alarm
    zeroed[10:20, 6] = True  # removed inside the warm-up: not counted
    ep = Episode(TrackConfig(seconds=10.0, onset=4.0), t, target, true, estimate, np.zeros((100, 4)), mask, zeroed)
    row = episode_row("pid", "fd", "offset", 5000, ep, onset=4.0)
    assert abs(row["rmse_after_onset_deg"] - 2.0) < 1e-9
    assert abs(row["estimate_rmse_after_onset_deg"] - 1.0) < 1e-9
    healthy = (~mask[t > 5.0]).sum()
    assert abs(row["healthy_false_alarms"] - 20 / healthy) < 1e-12


def _rows(values: dict[tuple[str, str, str], list[float]]) -> list[dict]:
    return [
        {"controller": c, "estimator": e, "fault": f, "seed": s, "rmse_after_onset_deg": v, "rmse_deg": v}
        for (c, e, f), vs in values.items()
        for s, v in zip(SEEDS, vs, strict=True)
    ]


def test_grid_goals_are_computed_on_paired_intervals(tmp_path):
    rng = np.random.default_rng(1)
    seed_effect = rng.normal(0.0, 1.4, 10)  # the seeds' spread the rows share
    healthy = 8.2 + seed_effect
    values = {
        ("pid", "fd", "none"): healthy,
        # Faulty runs that track better than the healthy one by 1.3 deg: "within 1 deg of healthy" is not met.
        **{
            ("pid", "fd", f): healthy - 1.3 + rng.normal(0, 0.1, 10) for f in ("lost", "stretch", "offset", "deviation")
        },
        ("pid", "nofd", "none"): healthy,
        ("pid", "nofd", "offset"): healthy + 1.4 + rng.normal(0, 0.1, 10),
        ("ppo", "fd", "none"): 1.2 * healthy - 0.4 + rng.normal(0, 0.2, 10),
    }
    spec = {
        "model": "original",
        "controllers": ("pid", "ppo"),
        "estimators": ("fd", "nofd"),
        "faults": ("none", "lost", "stretch", "offset", "deviation"),
        "seeds": SEEDS,
        "fraction": 0.3,
        "target": "waypoints",
        "seconds": 30.0,
        "onset": 10.0,
    }
    text = write_report(tmp_path, _rows(values), spec).read_text()
    assert "Episodes: the first 10 of `splits.TEST_EPISODES` (test set)" in text
    assert re.search(r"\| pid \| fd \| 8\.\d\d \[\d\.\d\d, \d+\.\d\d\] \|", text)
    lines = {line.split("): ")[0]: line for line in text.splitlines() if line.startswith("- [issue")}
    within = lines["- [issue 6] PID with fault detection, each 30 % fault minus healthy (within [-1, +1] deg, each"]
    assert within.endswith("**missed**.")  # paired: -1.3 on every seed, wholly outside [-1, +1]
    offset = lines["- [issue 6] PID without fault detection, Offset minus healthy (at least 5 deg"]
    assert offset.endswith("**missed**.")
    ppo = lines["- [issue 14] ppo with fault detection, healthy, minus 1.2 x the PID's (at most 0 deg"]
    assert ppo.endswith(": met.")  # 0.4 deg under 1.2 x the PID's on every seed, paired by seed
    # Without pairing, the seeds' spread (1.4 deg) would leave the PPO-PID comparison undecided:
    t = GridTable(_rows(values))
    assert t("ppo", "fd", "none").interval().hi > (1.2 * t("pid", "fd", "none")).interval().lo
    assert "not measured (no cell pid/fd/none" not in text and "Verdicts: " in text


def test_other_legs_get_the_two_times_oracle_goal_paired_by_seed(tmp_path):
    rng = np.random.default_rng(2)
    oracle = 5.7 + rng.normal(0.0, 1.5, 10)  # a wide spread over seeds, as six_muscle's oracle has
    values = {("pid", "fd", "none"): 1.75 * oracle + rng.normal(0, 0.1, 10), ("pid", "oracle", "none"): oracle}
    spec = {
        "model": "six_muscle",
        "controllers": ("pid",),
        "estimators": ("fd", "oracle"),
        "faults": ("none",),
        "seeds": SEEDS,
        "fraction": 0.3,
        "target": "waypoints",
        "seconds": 30.0,
        "onset": 10.0,
    }
    name = "- [issue 11] PID with fault detection, healthy, minus 2 x the oracle PID's (rflb, six_muscle)"
    text = write_report(tmp_path, _rows(values), spec).read_text()
    [goal] = [line for line in text.splitlines() if line.startswith(name)]
    assert goal.endswith(": met.")  # fd - 2 oracle = -0.25 x oracle < 0 on every seed
    spec["model"] = "original"  # not one of original's goals
    assert name not in write_report(tmp_path, _rows(values), spec).read_text()


def test_seed_set_names_the_split():
    assert seed_set(SEEDS) == "the first 10 of `splits.TEST_EPISODES` (test set)"
    assert "validation set" in seed_set((1000, 1001))
    assert "not all of one named set" in seed_set((0, 1, 2))
