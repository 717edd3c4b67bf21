import pytest

from estimators import EstimatorConfig, get_config


def test_paper_preset_has_the_papers_sizes():
    c = get_config("paper")
    assert (c.lstm_hidden, c.lstm_layers, c.lstm_batch, c.lstm_lr, c.lstm_epochs) == (1600, 1, 8, 5e-5, 75)
    assert (c.seq_len, c.warmup, c.window, c.hidden, c.conv_channels) == (150, 50, 20, (500, 500, 500), 3)
    assert (c.tdfnn_batch, c.tdfnn_lr, c.tdfnn_epochs, c.n_sigma) == (512, 1e-4, 30, 3.0)
    assert not c.meta_voting and c.fault_detection and c.replace == "zero"


def test_default_preset_is_cpu_sized():
    c = get_config("default")
    assert c.lstm_hidden == 128 and c.lstm_schedule == "cosine" and c.tdfnn_schedule == "cosine"
    assert c.tdfnn_weight_decay > 0 and c.window == 20 and c.hidden == (500, 500, 500)


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="default, paper, tiny"):
        get_config("huge")


def test_round_trip_through_a_dict_and_validation():
    c = get_config("tiny").replace_fields(meta_voting=True)
    assert EstimatorConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown estimator configuration field"):
        EstimatorConfig.from_dict({"lstm_units": 3})
    with pytest.raises(ValueError, match="warmup"):
        EstimatorConfig(seq_len=50, warmup=50)
    with pytest.raises(ValueError, match="replace"):
        EstimatorConfig(replace="median")
    with pytest.raises(ValueError, match="peer_rough must be a finite number >= 0, got -1"):
        EstimatorConfig(peer_rough=-1.0)


def test_the_paper_judges_levels_alone_and_the_default_holds_through_backoffs():
    """The paper's preset judges a reading's level alone and never holds; the default (issue 13) judges its
    change too and holds removals through a back-off; a config saved before either field loads without."""
    paper, default = get_config("paper"), get_config("default")
    assert paper.peer_rough == 0.0 and paper.backoff_hold == 0
    assert default.peer_rough == 1.0 and default.backoff_hold == 10
    old = {k: v for k, v in default.to_dict().items() if k not in ("peer_rough", "backoff_hold")}
    assert EstimatorConfig.from_dict(old).backoff_hold == 0
    assert (
        EstimatorConfig.from_dict(
            {k: v for k, v in get_config("paper").to_dict().items() if k != "peer_rough"}
        ).peer_rough
        == 0.0
    )
