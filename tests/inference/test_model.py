import pytest
import torch

from inference.model import MODEL_NAMES, TKSTGNConfig, build_model, exp_weights, steady_prob
from protocol.errors import ConfigError


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_shapes(name):
    cfg = TKSTGNConfig(model=name, horizon=3)
    m = build_model(cfg).eval()
    theta, force, steady = m(torch.rand(5, 4, 25, 4))
    assert theta.shape == (5, 3, 25) and force.shape == (5, 3, 25) and steady.shape == (5, 25)
    assert steady_prob(steady).shape == (5,)


def test_modalities_are_really_left_out():
    torch.manual_seed(0)
    x = torch.rand(2, 4, 25, 4)
    y = x.clone()
    y[..., 1] += 0.3  # change θ only
    t = build_model(TKSTGNConfig(model="t-gcn")).eval()
    assert all(torch.equal(a, b) for a, b in zip(t(x), t(y), strict=True))  # T-GCN never sees kinematics
    z = x.clone()
    z[..., 3] += 2.0  # change h only
    k = build_model(TKSTGNConfig(model="k-gcn")).eval()
    assert all(torch.equal(a, b) for a, b in zip(k(x), k(z), strict=True))
    full = build_model(TKSTGNConfig(model="tk-stgn")).eval()
    assert not torch.equal(full(x)[0], full(y)[0])


@pytest.mark.parametrize("bad", [dict(model="gpt"), dict(horizon=0), dict(heads=3), dict(n_nodes=20),
                                 dict(dropout=1.0), dict(graph_order=0)])
def test_config_validation(bad):
    with pytest.raises(ConfigError):
        TKSTGNConfig(**bad)


def test_exp_weights():
    w = exp_weights(4)
    assert torch.isclose(w.sum(), torch.tensor(1.0)) and torch.all(w[:-1] > w[1:])
    assert torch.isclose(w[0] / w[1], torch.tensor(2.718281828))
