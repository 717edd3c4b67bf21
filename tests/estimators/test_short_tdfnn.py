"""A second, short-window TDFNN handed over to the main one (issue 11, RESULTS.md `handover`)."""

from __future__ import annotations

import numpy as np
import pytest
from estimator_helpers import LAYOUT, offset_fault, synthetic_leg

from estimators import ArtifactError, load_artifact, paper_mask_bank, save_artifact, train_tdfnn
from estimators.framework import handover_step

FIELDS = ("angles", "long_weight", "zeroed", "vote_cancelled")


@pytest.fixture(scope="module")
def pair(trained):
    """(main-only estimator, short-only estimator, both): the short net has a 3-step window."""
    cfg = trained.estimator.config.replace_fields(window=3)
    train, val = synthetic_leg(2400, seed=1), synthetic_leg(600, seed=2)
    short = train_tdfnn(
        train.y,
        train.angles,
        LAYOUT,
        cfg,
        masks=paper_mask_bank(LAYOUT, np.random.default_rng(0)),
        val_y=val.y,
        val_angles=val.angles,
        normalizer=trained.lstm_result.normalizer,
        seed=0,
        progress=False,
    ).model
    main = trained.estimator
    only_short = type(main)(main.lstm, short, main.normalizer, main.layout, main.config, joint_names=main.joint_names)
    return main, only_short, main.with_short_tdfnn(short)


def _faulty(test):
    y = offset_fault(test, np.arange(0, 40, 4))
    y[100:140, :30] *= 1.6  # most sensors off at once: the detector backs off (meta-voting)
    y[200, 3], y[201, 7], y[202, 9] = np.nan, np.inf, -5.0
    return y


def test_handover_weight_rises_and_falls_with_its_time_constants(trained):
    cfg = trained.estimator.config.replace_fields(handover_hold=3, handover_rise=0.1, handover_tau=0.5)
    w, left, got = np.zeros(()), np.zeros((), np.int64), []
    switched = [True] + [False] * 5
    for s in switched:
        w, left = handover_step(w, left, np.bool_(False), np.bool_(s), cfg)
        got.append(float(w))
    rise, fall = np.exp(-1.0), np.exp(-0.2)  # dt 0.1 s over 0.1 s and 0.5 s
    expected, x = [], 0.0
    for k in range(6):
        x = rise * x + (1 - rise) if k < 3 else fall * x
        expected.append(x)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    # A back-off holds the weight up as long as it lasts; rise 0 jumps at once.
    w, left = handover_step(np.zeros(2), np.zeros(2, np.int64), np.array([True, False]), np.array([False, False]),
                            cfg.replace_fields(handover_rise=0.0))  # fmt: skip
    assert w.tolist() == [1.0, 0.0] and left.tolist() == [0, 0]


def test_the_estimate_is_the_short_net_handed_over_by_its_weight(trained, pair):
    """angles = short + w (main - short), w as reported; w is 0 where nothing was removed or backed off."""
    main, short, both = (e.with_options(meta_voting=True) for e in pair)
    y = _faulty(trained.test)
    a, s, b = main.estimate(trained.test.u, y), short.estimate(trained.test.u, y), both.estimate(trained.test.u, y)
    w = b.long_weight
    np.testing.assert_allclose(b.angles, s.angles + w[:, None] * (a.angles - s.angles), atol=1e-6)
    assert np.array_equal(b.zeroed, a.zeroed)
    assert w[100:140].min() > 0.5 and w.max() <= 1.0  # the back-off hands over to the main net
    assert (a.long_weight == 1).all()  # one net: the main net's weight is 1
    # Nothing removed, nothing backed off: the short net's own estimate, exactly.
    clean_both, clean_short = (e.with_options(fault_detection=False) for e in (pair[2], pair[1]))
    got = clean_both.estimate(trained.test.u, trained.test.y)
    assert (got.long_weight == 0).all()
    np.testing.assert_array_equal(got.angles, clean_short.estimate(trained.test.u, trained.test.y).angles)


@pytest.mark.parametrize("inverse", [False, True], ids=["plain", "delay_inverse"])
def test_streaming_and_batches_give_the_batch_estimate(trained, pair, inverse):
    """Each net keeps its own window and output filter state, per stream."""
    both = pair[2].with_options(meta_voting=True)
    if inverse:  # the delay inverse on both nets' outputs, with its jump limit at the detector's switches
        cfg = both.config.replace_fields(delay_inverse=True, inverse_jump=0.01)
        both = type(both)(both.lstm, both.tdfnn, both.normalizer, both.layout, cfg, short_tdfnn=both.short_tdfnn)
    u, y = trained.test.u, _faulty(trained.test)
    batch = both.estimate(u, y)
    both.reset()
    steps = [both.step(u_t, y_t) for u_t, y_t in zip(u, y, strict=True)]
    stream = {f: np.stack([np.asarray(getattr(s, f)) for s in steps]) for f in FIELDS}
    np.testing.assert_allclose(batch.angles, stream["angles"], atol=1e-5)
    np.testing.assert_allclose(batch.long_weight, stream["long_weight"], atol=1e-12)
    three = both.batch(3)
    rows = [three.step(np.repeat(u_t[None], 3, 0), np.repeat(y_t[None], 3, 0)) for u_t, y_t in zip(u, y, strict=True)]
    np.testing.assert_allclose(np.stack([r.angles[2] for r in rows]), stream["angles"], atol=1e-5)
    three.reset(1)  # a reset stream starts again from the short net alone
    assert three.step(u[:1], y[:1], index=[1]).long_weight.tolist() == [0.0]


def test_artifact_keeps_the_short_net(tmp_path, trained, pair):
    both = pair[2]
    path = save_artifact(tmp_path / "both.pt", both)
    back = load_artifact(path)
    assert back.short_tdfnn is not None and back.short_tdfnn.window == 3
    y = _faulty(trained.test)
    np.testing.assert_array_equal(back.estimate(trained.test.u, y).angles, both.estimate(trained.test.u, y).angles)
    assert load_artifact(save_artifact(tmp_path / "main.pt", pair[0])).short_tdfnn is None
    import torch

    obj = torch.load(path, weights_only=False)
    del obj["short_tdfnn"]
    torch.save(obj, tmp_path / "broken.pt")
    with pytest.raises(ArtifactError, match="short TDFNN's sizes and weights must come together"):
        load_artifact(tmp_path / "broken.pt")


def test_a_short_net_of_another_layout_is_refused(trained):
    from estimators import TDFNN, SensorLayout

    other = TDFNN(SensorLayout(("RF", "LB"), (10, 10)), 1, window=3, hidden=(8,))
    with pytest.raises(ValueError, match="short TDFNN has layout"):
        trained.estimator.with_short_tdfnn(other)


@pytest.mark.parametrize(
    "field, value, message",
    [("handover_tau", 0.0, "handover_tau"), ("handover_rise", -0.1, "handover_rise"),
     ("handover_hold", -1, "handover_hold"), ("handover_hold", 1.5, "handover_hold")],
)  # fmt: skip
def test_bad_handover_options_are_refused(trained, field, value, message):
    with pytest.raises(ValueError, match=message):
        trained.estimator.with_options(**{field: value})
