"""A tiny end-to-end run of `softleg train` on a few seconds of simulator data."""

import numpy as np
import pytest

from estimators import ArtifactError
from testbed.cli import main
from testbed.experiments.training import TrainConfig, load_estimator, train_estimator

TINY = TrainConfig(
    "original",
    "tiny",
    lstm_seconds=30.0,
    proprioception_seconds=30.0,
    threads=1,
    overrides={"lstm_epochs": 3, "tdfnn_epochs": 3},
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    path, summary = train_estimator(TINY, run, progress=False)
    return run, path, summary


def test_artifact_loads_and_estimates(trained):
    run, path, summary = trained
    est = load_estimator(path, "original")
    assert est.layout.counts == (10, 10, 10, 10) and est.joint_names == ("knee",)
    assert summary["lstm_epochs"] == 3 and summary["tdfnn_epochs"] == 3
    out = est.estimate(np.full((30, 4), 0.3), np.full((30, 40), 40.0))
    assert out.angles.shape == (30, 1) and np.all(np.isfinite(out.angles))
    assert (run / "checkpoints" / "lstm.ckpt").is_file() and (run / "checkpoints" / "tdfnn.ckpt").is_file()


def test_layout_mismatch_is_refused(trained):
    _, path, _ = trained
    with pytest.raises(ArtifactError, match="layout"):
        load_estimator(path, "rflb")


def test_cli_refuses_to_overwrite_checkpoints_without_resume(trained, capsys):
    run, _, _ = trained
    assert main(["train", "--out", str(run)]) == 1
    assert "pass --resume" in capsys.readouterr().err


def test_closed_loop_data_is_seeded_and_shaped():
    from testbed.experiments.training import collect_closed_loop

    a = collect_closed_loop("original", 30.0, seed=4)
    b = collect_closed_loop("original", 30.0, seed=4)
    assert (
        len(a) == 1 and a[0].u.shape == (300, 4) and a[0].readings.shape == (300, 40) and a[0].angles.shape == (300, 1)
    )
    assert np.array_equal(a[0].readings, b[0].readings)
    assert np.all((a[0].u >= 0) & (a[0].u <= 1))
    train, val = a[0].split(0.75)
    assert len(train.u) == 225 and len(val.u) == 75


def test_loop_data_sources_reach_the_right_nets_and_dagger_fine_tunes(tmp_path, monkeypatch):
    """Excited episodes train both nets, kinematic ones the TDFNN only; a DAgger round adds loop episodes
    recorded with the first estimator in the loop and continues both nets from their weights."""
    import testbed.experiments.training as training

    seen = {}
    real_lstm, real_tdfnn = training._fit_lstm, training._fit_tdfnn

    def spy_lstm(cfg, est_config, layout, train, val, checkpoint, *args, **kw):
        seen.setdefault("lstm", []).append((len(train), checkpoint.name, kw.get("model") is not None))
        return real_lstm(cfg, est_config, layout, train, val, checkpoint, *args, **kw)

    def spy_tdfnn(cfg, est_config, layout, train, val, normalizer, checkpoint, *args, **kw):
        seen.setdefault("tdfnn", []).append((len(train), checkpoint.name, kw.get("model") is not None))
        return real_tdfnn(cfg, est_config, layout, train, val, normalizer, checkpoint, *args, **kw)

    monkeypatch.setattr(training, "_fit_lstm", spy_lstm)
    monkeypatch.setattr(training, "_fit_tdfnn", spy_tdfnn)
    cfg = TINY.__class__(**{**TINY.__dict__, "excited_seconds": 30.0, "kinematic_seconds": 60.0,
                            "dagger_rounds": 1, "dagger_seconds": 30.0, "dagger_epochs": 1})  # fmt: skip
    path, summary = train_estimator(cfg, tmp_path / "run", progress=False)
    # One babbling run each + 1 excited (both) + 1 kinematic (TDFNN only); DAgger adds 1 episode to each.
    assert seen["lstm"] == [(2, "lstm.ckpt", False), (3, "lstm_dagger1.ckpt", True)]
    assert seen["tdfnn"] == [(3, "tdfnn.ckpt", False), (4, "tdfnn_dagger1.ckpt", True)]
    assert summary["seconds_dagger"] > 0 and load_estimator(path, "original").joint_names == ("knee",)
    cached = sorted(
        p.name for p in (tmp_path / "run" / "data").glob("*.npz") if "_excited_" in p.name or "_kinematic_" in p.name
    )
    assert len(cached) == 2  # the loop episodes are cached beside the babbling runs
    with pytest.raises(ValueError, match="dagger_epochs"):
        TrainConfig(dagger_epochs=0)


def test_short_window_trains_the_recipe_again_and_ships_both_nets(tmp_path):
    """``short_window`` runs the whole recipe a second time with that TDFNN window (in ``<run>/short``) and
    ships its TDFNN beside the main one; the main nets are those of the plain recipe."""
    cfg = TrainConfig(**{**TINY.__dict__, "short_window": 2})
    path, summary = train_estimator(cfg, tmp_path / "run", progress=False)
    est = load_estimator(path, "original")
    assert est.tdfnn.window == est.config.window != 2 and est.short_tdfnn.window == 2
    assert (tmp_path / "run" / "short" / "estimator.pt").is_file() and summary["short"]["tdfnn_epochs"] >= 1
    plain = load_estimator(train_estimator(TINY, tmp_path / "plain", progress=False)[0], "original")
    for mine, theirs in zip(est.tdfnn.state_dict().values(), plain.tdfnn.state_dict().values(), strict=True):
        assert np.array_equal(mine.numpy(), theirs.numpy())
    with pytest.raises(ValueError, match="short_window"):
        TrainConfig(short_window=-1)
