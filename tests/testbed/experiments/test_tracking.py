import subprocess
import sys

import numpy as np
import pytest

from testbed.cli import main
from testbed.experiments.tracking import (
    TrackConfig,
    feedback_source,
    load_controller,
    run_episode,
    shipped_estimator,
)


def test_oracle_pid_episode_tracks():
    cfg = TrackConfig("original", "pid", "oracle", "none", target="sine", seconds=10.0, seed=1)
    ep = run_episode(cfg, None, load_controller("pid", "original", source="oracle"))
    assert ep.true.shape == (100, 1) and ep.action.shape == (100, 4)
    assert ep.rmse_deg(start=5.0)[0] < 5.0
    np.testing.assert_array_equal(ep.true, ep.estimate)  # oracle: the controller saw the truth


def test_fault_onset_reaches_the_episode():
    est = shipped_estimator("original")
    cfg = TrackConfig("original", "pid", "fd", "lost", 0.3, onset=3.0, seconds=6.0, seed=2)
    ep = run_episode(cfg, est, load_controller("pid", "original"))
    counts = ep.fault_mask.sum(axis=1)
    assert np.all(counts[ep.time < 3.0 - 1e-9] == 0) and np.all(counts[ep.time >= 3.0 - 1e-9] == 12)
    # From a second after the onset the detector removes exactly the lost sensors (a Lost reading is
    # 0 kOhm, far outside any 3-sigma band): every one of them, and at most three healthy ones (of 28) per
    # step. (Imputing from the peers, `replace="peers"`, the loop's transient after the onset still moves
    # fast here and 3 healthy readings go in two steps at 4.1-4.2 s; with `auto` it was 2. Over validation
    # episodes that costs 0.38 % healthy readings removed under Lost against 0.34 %: RESULTS `world-loop`.)
    after = ep.time > 4.0
    truth, zeroed = ep.fault_mask[after], ep.zeroed[after]
    assert zeroed[truth].all()
    assert (zeroed & ~truth).sum(axis=1).max() <= 3
    assert (zeroed & ~truth).sum(axis=1)[ep.time[after] > 4.5].max() <= 1  # and then (almost) none
    assert ep.zeroed[ep.time < 3.0 - 1e-9].sum(axis=1).max() <= 2  # no fault yet, (almost) nothing removed


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("controller", "lqr", "unknown controller 'lqr'"),
        ("estimator", "kalman", "unknown estimator"),
        ("fault", "melted", "unknown fault 'melted'"),
        ("fraction", 1.5, "fraction must lie in"),
    ],
)
def test_track_config_validation(field, value, message):
    with pytest.raises(ValueError, match=message):
        TrackConfig(**{field: value})


@pytest.mark.parametrize(
    "argv",
    [["--controller", "lqr"], ["--estimator", "kalman"], ["--fault", "melted"], ["--target", "zigzag"]],
)
def test_track_cli_bad_names_exit_2_in_one_line(argv):
    proc = subprocess.run([sys.executable, "-m", "testbed.cli", "track", *argv], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("softleg track: error: argument")


def test_track_cli_runs_and_plots(tmp_path, capsys):
    assert main(["track", "--estimator", "oracle", "--fault", "none", "--seconds", "3", "--out", str(tmp_path)]) == 0
    assert "tracking RMSE" in capsys.readouterr().out
    assert len(list(tmp_path.glob("*.png"))) == 1


def test_missing_policy_is_a_clear_error(tmp_path, capsys):
    code = main(["track", "--controller", "ppo", "--policy", str(tmp_path / "none.zip"), "--seconds", "1"])
    assert code == 1 and "no ppo policy" in capsys.readouterr().err


def test_each_feedback_source_gets_its_own_pid_gains():
    assert feedback_source("oracle") == "oracle" and feedback_source("fd") == feedback_source("nofd") == "estimate"
    oracle, estimate = (load_controller("pid", "original", source=s) for s in ("oracle", "estimate"))
    assert oracle.gains.feedforward is None and estimate.gains.feedforward is not None


def test_shipped_estimators_match_their_models():
    assert shipped_estimator("original").layout.counts == (10, 10, 10, 10)
    rflb = shipped_estimator("rflb")
    assert rflb.layout.muscles == ("RF", "LB") and rflb.layout.counts == (20, 20)
    six = shipped_estimator("six_muscle")
    assert six.layout.muscles == ("RF", "LB", "VI", "SB", "IL", "GM") and six.joint_names == ("hip", "knee")
    with pytest.raises(ValueError, match="no shipped estimator for 'nonexistent'"):
        shipped_estimator("nonexistent")


def test_grid_cli_passes_fraction_onset_seconds_and_estimator_to_the_grid(tmp_path, capsys, monkeypatch):
    from testbed.experiments import tracking

    seen = {}
    monkeypatch.setattr(tracking, "run_grid", lambda model, out, **kw: seen.update(kw) or tmp_path / "report.md")
    argv = ["track", "--grid", "--seconds", "12", "--onset", "2.5", "--fraction", "0.2", "--estimator-path", "e.pt"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    assert (seen["seconds"], seen["onset"], seen["fraction"], seen["estimator_path"]) == (12.0, 2.5, 0.2, "e.pt")
    monkeypatch.undo()
    capsys.readouterr()
    assert main(["track", "--grid", "--estimator-path", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x")]) == 1
    assert "none.pt: no such softleg estimator artifact file" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--controller", "ppo"], "--controller"),
        (["--estimator", "nofd"], "--estimator"),
        (["--fault", "lost"], "--fault"),
        (["--seed", "3"], "--seed"),
        (["--policy", "p.zip"], "--policy"),
        (["--seed", "3", "--fault", "lost"], "--fault, --seed"),
    ],
)
def test_grid_refuses_the_single_run_flags_it_does_not_apply(flags, named, capsys, monkeypatch):
    from testbed.experiments import tracking

    monkeypatch.setattr(tracking, "run_grid", lambda *a, **kw: pytest.fail("the grid ran"))
    assert main(["track", "--grid", *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"softleg track: error: --grid runs every estimator mode and fault; it takes no {named} ")


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--seeds", "3"], "--seeds"),
        (["--controllers", "pid"], "--controllers"),
        (["--policy-dir", "p"], "--policy-dir"),
    ],
)
def test_one_run_refuses_the_grid_flags(flags, named, capsys, monkeypatch):
    from testbed.experiments import tracking

    monkeypatch.setattr(tracking, "run_episode", lambda *a, **kw: pytest.fail("the episode ran"))
    assert main(["track", *flags]) == 2
    assert capsys.readouterr().err == f"softleg track: error: {named} only apply with --grid\n"


def test_one_run_cli_takes_the_config_defaults_and_the_given_flags(tmp_path, monkeypatch):
    from testbed.experiments import tracking

    seen = {}

    def fake(cfg, estimator, controller):
        seen["cfg"] = cfg
        raise KeyboardInterrupt  # stop before plotting

    monkeypatch.setattr(tracking, "run_episode", fake)
    assert main(["track", "--estimator", "oracle", "--seed", "4", "--seconds", "2", "--out", str(tmp_path)]) == 130
    assert seen["cfg"] == TrackConfig(estimator="oracle", seed=4, seconds=2.0)


def test_the_grid_loads_each_shipped_sb3_policy_for_every_estimator_mode():
    """`softleg track --grid --controllers pid,ppo,residual_ppo,sac` finds every shipped policy file and gets a
    controller per (controller, estimator mode); SAC's answers four excitations in [0, 1]."""
    from testbed import DATA_DIR
    from testbed.experiments.tracking import ESTIMATOR_MODES, _grid_controllers

    names = ("pid", "ppo", "residual_ppo", "sac")
    ctrls, paths = _grid_controllers("original", names, ESTIMATOR_MODES, None)
    assert set(ctrls) == {(c, e) for c in names for e in ESTIMATOR_MODES}
    assert paths == {n: DATA_DIR / f"policy_{n}_original.zip" for n in names[1:]}
    action, _ = ctrls["sac", "fd"].predict(np.zeros(8, np.float32))
    assert action.shape == (4,) and np.all((action >= 0.0) & (action <= 1.0))
