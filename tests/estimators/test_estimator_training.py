import numpy as np
import pytest
import torch
from estimator_helpers import LAYOUT, offset_fault, synthetic_leg

from estimators import TDFNN, ArtifactError, get_config, paper_mask_bank, train_lstm, train_tdfnn

OFFSET_SENSORS = np.arange(0, 40, 4)  # 10 of 40 sensors, every muscle


def test_tiny_training_lowers_both_validation_losses(trained):
    for res in (trained.lstm_result, trained.tdfnn_result):
        assert res.best_val_loss < res.initial_val_loss
        assert res.history[-1].val_loss < res.history[0].val_loss
        assert len(res.history) == 8 and res.best_epoch >= 1
    # The TDFNN learned the angle: clean validation RMSE well below the angle's spread.
    assert trained.tdfnn_result.history[-1].extras["val_rmse_clean"] < 0.3 * trained.test.angles.std()


def test_trained_lstm_tells_offset_sensors_from_healthy_ones(trained):
    test = trained.test
    out = trained.estimator.estimate(test.u, offset_fault(test, OFFSET_SENSORS))
    healthy = np.setdiff1d(np.arange(40), OFFSET_SENSORS)
    after = slice(50, None)
    assert out.zeroed[after][:, OFFSET_SENSORS].mean() > 0.9
    assert out.zeroed[after][:, healthy].mean() < 0.05
    # The Offset hides inside a sensor's normal range: an untrained LSTM (healthy mean and spread
    # only) misses most of it, so detection above comes from the learned dynamics.
    spread = test.y.std(axis=0)[OFFSET_SENSORS]
    assert np.all(0.5 * test.baseline[OFFSET_SENSORS] < 3 * spread)


def test_mask_bank_reaches_the_net_in_every_training_batch():
    data = synthetic_leg(300, seed=4)
    cfg = get_config("tiny").replace_fields(tdfnn_epochs=2, unmasked_fraction=0.0)
    mask = np.zeros((1, 40), dtype=bool)
    mask[0, [0, 5, 12, 33]] = True
    torch.manual_seed(0)
    net = TDFNN(LAYOUT, 1, window=cfg.window, hidden=cfg.hidden)
    batches = []
    net.register_forward_pre_hook(lambda m, args: batches.append(args[0].clone()) if m.training else None)
    train_tdfnn(data.y, data.angles, LAYOUT, cfg, masks=mask, model=net, progress=False)
    assert len(batches) >= 4
    for x in batches:
        assert (x[:, :, mask[0]] == 0).all()
        assert (x[:, :, ~mask[0]] > 0).all()


def test_mask_assignment_is_random_per_item_with_an_unmasked_share():
    data = synthetic_leg(300, seed=4)
    cfg = get_config("tiny").replace_fields(tdfnn_epochs=1, unmasked_fraction=0.3, tdfnn_batch=1000)
    bank = paper_mask_bank(LAYOUT, np.random.default_rng(1))
    assert bank.shape == (150, 40)
    torch.manual_seed(0)
    net = TDFNN(LAYOUT, 1, window=cfg.window, hidden=cfg.hidden)
    seen = []
    net.register_forward_pre_hook(lambda m, args: seen.append(args[0].clone()) if m.training else None)
    train_tdfnn(data.y, data.angles, LAYOUT, cfg, masks=bank, model=net, progress=False)
    x = torch.cat(seen)
    zero = (x == 0).all(dim=1).numpy()  # (items, S): sensor zero for the whole window
    bank_rows = {row.tobytes() for row in bank}
    assert all(row.tobytes() in bank_rows for row in zero)
    unmasked = ~zero.any(axis=1)
    assert 0.2 < unmasked.mean() < 0.5  # 30 % unmasked plus the bank's own empty masks
    assert len({row.tobytes() for row in zero}) > 50


def test_paper_mask_bank_structure():
    bank = paper_mask_bank(LAYOUT, np.random.default_rng(0))
    per_muscle = np.stack([bank[:, s].sum(axis=1) for s in LAYOUT.slices()], axis=1)  # (150, 4)
    assert set(np.unique(per_muscle)) == set(range(10))
    # Copy i zeroes i sensors in each masked muscle; muscles outside the subset stay clean.
    assert per_muscle[:10, 0].tolist() == list(range(10)) and (per_muscle[:10, 1:] == 0).all()


def _train(tmp_path, kind, callback=None, checkpoint=True, seed=0):
    data = synthetic_leg(500, seed=6)
    ck = tmp_path / f"{kind}.ckpt" if checkpoint else None
    if kind == "lstm":
        cfg = get_config("tiny").replace_fields(lstm_epochs=4, lstm_hidden=8)
        res = train_lstm(data.u, data.y, LAYOUT, cfg, seed=seed, checkpoint=ck, callback=callback, progress=False)
    else:
        cfg = get_config("tiny").replace_fields(tdfnn_epochs=4, sensor_dropout=0.1)
        bank = paper_mask_bank(LAYOUT, np.random.default_rng(0))
        res = train_tdfnn(data.y, data.angles, LAYOUT, cfg, masks=bank, seed=seed, checkpoint=ck,
                          callback=callback, progress=False)  # fmt: skip
    return res


@pytest.mark.parametrize("kind", ["lstm", "tdfnn"])
def test_resume_from_a_checkpoint_gives_the_uninterrupted_weights(tmp_path, kind):
    straight = _train(tmp_path / "a", kind, checkpoint=False)

    def interrupt(report, model):
        if report.epoch == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _train(tmp_path / "b", kind, callback=interrupt)
    assert (tmp_path / "b" / f"{kind}.ckpt").is_file()
    ran = []
    resumed = _train(tmp_path / "b", kind, callback=lambda r, m: ran.append(r.epoch))
    assert ran == [3, 4]  # epochs 1 and 2 came from the checkpoint
    assert [r.epoch for r in resumed.history] == [1, 2, 3, 4]
    for k, v in straight.model.state_dict().items():
        assert torch.equal(v, resumed.model.state_dict()[k]), k
    assert [r.val_loss for r in straight.history] == [r.val_loss for r in resumed.history]


def test_checkpoint_of_another_run_is_refused(tmp_path):
    _train(tmp_path, "lstm")
    with pytest.raises(ArtifactError, match="another run"):
        _train(tmp_path, "lstm", seed=1)


def test_callback_can_stop_and_patience_stops_early():
    data = synthetic_leg(400, seed=6)
    cfg = get_config("tiny").replace_fields(lstm_epochs=5, lstm_hidden=8)
    res = train_lstm(data.u, data.y, LAYOUT, cfg, callback=lambda r, m: r.epoch >= 2, progress=False)
    assert len(res.history) == 2 and res.stopped_early
    cfg = cfg.replace_fields(lstm_epochs=30, lstm_lr=0.0, lstm_patience=2)  # nothing improves
    res = train_lstm(data.u, data.y, LAYOUT, cfg, progress=False)
    assert len(res.history) == 3 and res.stopped_early and res.best_epoch == 1


def test_tdfnn_training_rejects_bad_inputs():
    data = synthetic_leg(200, seed=4)
    cfg = get_config("tiny")
    with pytest.raises(ValueError, match=r"\(n_masks, 40\)"):
        train_tdfnn(data.y, data.angles, LAYOUT, cfg, masks=np.zeros((3, 39), bool), progress=False)
    with pytest.raises(ValueError, match="step counts differ"):
        train_tdfnn(data.y, data.angles[:-1], LAYOUT, cfg, progress=False)
    with pytest.raises(ValueError, match="val_y and val_angles"):
        train_tdfnn(data.y, data.angles, LAYOUT, cfg, val_y=data.y, progress=False)


def test_a_checkpoint_survives_a_change_of_detection_options_only(tmp_path):
    data = synthetic_leg(500, seed=6)
    cfg = get_config("tiny").replace_fields(lstm_epochs=2, lstm_hidden=8)
    ck = tmp_path / "lstm.ckpt"
    first = train_lstm(data.u, data.y, LAYOUT, cfg, checkpoint=ck, progress=False)
    ran = []
    detection = cfg.replace_fields(common_mode="consensus", consensus_gate=1000.0, n_sigma=4.0, meta_voting=True)
    again = train_lstm(data.u, data.y, LAYOUT, detection, checkpoint=ck, progress=False,
                       callback=lambda r, m: ran.append(r.epoch))  # fmt: skip
    assert ran == [] and again.best_val_loss == first.best_val_loss  # resumed as finished, nothing retrained
    with pytest.raises(ArtifactError, match="another run"):  # a training field still tells runs apart
        train_lstm(data.u, data.y, LAYOUT, cfg.replace_fields(lstm_lr=1e-3), checkpoint=ck, progress=False)


def test_rate_weight_adds_the_clean_rate_error_to_the_validation_loss():
    from estimator_helpers import LAYOUT, synthetic_leg

    data, val = synthetic_leg(300, seed=1), synthetic_leg(120, seed=2)
    runs = {}
    for weight in (0.0, 2.0):
        cfg = get_config("tiny").replace_fields(tdfnn_epochs=0, tdfnn_rate_weight=weight)
        runs[weight] = train_tdfnn(
            data.y, data.angles, LAYOUT, cfg, val_y=val.y, val_angles=val.angles, seed=3, progress=False
        )
    net, norm = runs[2.0].model.eval(), runs[2.0].normalizer
    w = net.window
    x = torch.from_numpy(norm.normalize_y(val.y))
    windows = torch.stack([x[t - w + 1 : t + 1] for t in range(w - 1, len(x))])
    with torch.no_grad():
        pred = net(windows)
    target = torch.from_numpy(val.angles[w - 1 :]).float()
    rate = (((torch.diff(pred, dim=0) - torch.diff(target, dim=0)) / net.out_std) ** 2).mean().item()
    assert runs[2.0].initial_val_loss - runs[0.0].initial_val_loss == pytest.approx(2.0 * rate, rel=1e-4)
