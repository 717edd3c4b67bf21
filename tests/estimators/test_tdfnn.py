import pytest
import torch

from estimators import TDFNN, SensorLayout, window_index
from estimators.tdfnn import FrozenTDFNN


@pytest.mark.parametrize(
    ("counts", "conv_len", "pooled"),
    [((10, 10, 10, 10), 8, 2), ((20, 20), 18, 6), ((10, 20), None, None)],
)
def test_convolution_and_pooling_shapes(counts, conv_len, pooled):
    layout = SensorLayout(tuple(f"m{i}" for i in range(len(counts))), counts)
    net = TDFNN(layout, n_outputs=2, window=20).eval()
    seen = {}
    for i, g in enumerate(net.groups):
        g.conv.register_forward_hook(lambda m, a, out, i=i: seen.__setitem__(("conv", i), tuple(out.shape)))
        g.pool.register_forward_hook(lambda m, a, out, i=i: seen.__setitem__(("pool", i), tuple(out.shape)))
    out = net(torch.rand(5, 20, layout.n_sensors))
    assert out.shape == (5, 2)
    expected_features = 0
    for i, g in enumerate(net.groups):
        n_muscles = g.index.shape[0]
        c = g.index.shape[1]
        length = conv_len if conv_len is not None else c - 2
        pool_len = pooled if pooled is not None else (c - 2) // 3
        # 5 windows x 20 steps = 100 rows; 3 channels per muscle.
        assert seen[("conv", i)] == (100, 3 * n_muscles, length)
        assert seen[("pool", i)] == (100, 3 * n_muscles, pool_len)
        expected_features += 3 * n_muscles * pool_len
    assert net.features_per_step == expected_features
    assert net.mlp[0].in_features == 20 * expected_features
    assert [m.out_features for m in net.mlp if isinstance(m, torch.nn.Linear)] == [500, 500, 500, 2]


def test_each_muscle_has_its_own_kernels():
    layout = SensorLayout(("a", "b"), (10, 10))
    net = TDFNN(layout, 1, window=2, hidden=(4,)).eval()
    x = torch.rand(3, 2, 20)
    base = net.step_features(x[:, 0])
    x2 = x.clone()
    x2[:, 0, 10:] = 0.0  # change muscle b only: muscle a's features stay
    changed = net.step_features(x2[:, 0])
    half = net.features_per_step // 2
    assert torch.equal(base[:, :half], changed[:, :half]) and not torch.equal(base[:, half:], changed[:, half:])


def test_too_few_sensors_for_kernel_and_pool_is_refused():
    with pytest.raises(ValueError, match="at least 5"):
        TDFNN(SensorLayout(("a",), (4,)), 1)


def test_wrong_window_shape_names_the_expected_shape():
    net = TDFNN(SensorLayout(("a", "b"), (10, 10)), 1, window=20)
    with pytest.raises(ValueError, match=r"\(batch, 20, 20\)"):
        net(torch.rand(2, 19, 20))


def test_window_padding_repeats_the_first_row():
    idx = window_index(5, 3)
    assert idx.tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4]]


def test_sensor_dropout_zeroes_whole_sensors_in_training_only():
    net = TDFNN(SensorLayout(("a", "b"), (10, 10)), 1, window=4, sensor_dropout=0.5)
    x = torch.ones(64, 4, 20)
    torch.manual_seed(0)
    dropped = net.train().drop_sensors(x)
    per_sensor = dropped.amax(dim=1)  # a sensor is either kept at every step or zeroed at every step
    assert torch.equal(dropped, per_sensor[:, None, :].expand_as(dropped))
    assert 0.4 < (per_sensor == 0).float().mean() < 0.6
    assert torch.equal(net.eval().drop_sensors(x), x)


@pytest.mark.parametrize("counts", [(10, 10, 10, 10), (20, 20), (10, 20, 10)])
def test_folded_inference_equals_the_module_in_eval_mode(counts):
    layout = SensorLayout(tuple(f"m{i}" for i in range(len(counts))), counts)
    torch.manual_seed(1)
    net = TDFNN(layout, 2, window=5, hidden=(16, 16, 16))
    for g in net.groups:  # non-trivial batch-norm statistics and affine parameters
        g.bn.running_mean.uniform_(-1, 1)
        g.bn.running_var.uniform_(0.5, 2)
        g.bn.weight.data.uniform_(-2, 2)
        g.bn.bias.data.uniform_(-1, 1)
    net.eval()
    x = torch.rand(7, 5, layout.n_sensors)
    x[:, :, ::3] = 0.0
    fast = FrozenTDFNN(net)
    feats = fast.step_features(x.reshape(-1, layout.n_sensors))
    with torch.no_grad():
        torch.testing.assert_close(feats, net.step_features(x.reshape(-1, layout.n_sensors)), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(fast.head(feats.reshape(7, -1)), net(x), rtol=1e-5, atol=1e-6)


def test_linear_skip_path_is_folded_and_saved_only_when_on():
    layout = SensorLayout(("a", "b"), (10, 10))
    torch.manual_seed(2)
    net = TDFNN(layout, 1, window=4, hidden=(8, 8), linear_skip=True).eval()
    plain = TDFNN(layout, 1, window=4, hidden=(8, 8))
    assert net.init_kwargs()["linear_skip"] is True and "linear_skip" not in plain.init_kwargs()
    x = torch.rand(5, 4, layout.n_sensors)
    with torch.no_grad():
        feats = net.step_features(x.reshape(-1, layout.n_sensors)).reshape(5, -1)
        expected = net.out_mean + net.out_std * (net.mlp(feats) + net.skip(feats))
        torch.testing.assert_close(net(x), expected)
        fast = FrozenTDFNN(net)
        torch.testing.assert_close(
            fast.head(fast.step_features(x.reshape(-1, 20)).reshape(5, -1)), net(x), rtol=1e-5, atol=1e-6
        )
    rebuilt = TDFNN(**{**net.init_kwargs(), "layout": layout})
    rebuilt.load_state_dict(net.state_dict())
    torch.testing.assert_close(rebuilt.eval()(x), net(x))
