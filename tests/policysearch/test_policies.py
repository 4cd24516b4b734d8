"""Torch policies: log-likelihoods and scores against closed forms, flat parameters, seeded
sampling, numpy copies and exact save/load."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from policysearch.policies import (
    DeterministicPolicy,
    LinearGaussianPolicy,
    MLPGaussianPolicy,
    SoftmaxPolicy,
    TabularSoftmaxPolicy,
    load_policy,
    save_policy,
)


def test_linear_gaussian_log_prob_matches_closed_form() -> None:
    K = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, 1.0]])
    pol = LinearGaussianPolicy(3, 2, init_std=0.7, init_gain=K)
    x = np.array([[0.3, -1.0, 2.0]])
    a = np.array([[0.1, 0.2]])
    mu = K @ x[0]
    expected = -0.5 * np.sum((a[0] - mu) ** 2) / 0.49 - 2 * math.log(0.7) - math.log(2 * math.pi)
    got = pol.log_prob(torch.as_tensor(x), torch.as_tensor(a)).item()
    assert got == pytest.approx(expected, rel=1e-12)
    # The flat parameter vector is vec(K), row-major, when there is no bias and a fixed std.
    np.testing.assert_array_equal(pol.get_flat(), K.ravel())


def test_linear_gaussian_score_is_analytic() -> None:
    """d/dK log N(a; Kx, s^2) = (a - Kx) x' / s^2."""
    rng = np.random.default_rng(1)
    K = rng.standard_normal((2, 3))
    pol = LinearGaussianPolicy(3, 2, init_std=0.5, init_gain=K)
    x, a = rng.standard_normal(3), rng.standard_normal(2)
    lp = pol.log_prob(torch.as_tensor(x[None]), torch.as_tensor(a[None])).sum()
    lp.backward()
    assert pol.K.grad is not None
    np.testing.assert_allclose(pol.K.grad.numpy(), np.outer(a - K @ x, x) / 0.25, rtol=1e-12)


def test_parameter_order_and_flat_round_trip() -> None:
    pol = LinearGaussianPolicy(2, 1, bias=True, learn_std=True, init_std=2.0)
    theta = pol.get_flat()
    assert theta.shape == (4,)  # K (1x2), k (1), log_std (1)
    assert theta[-1] == pytest.approx(math.log(2.0))
    pol.set_flat(np.array([1.0, 2.0, 3.0, 0.0]))
    np.testing.assert_array_equal(pol.gain(), [[1.0, 2.0]])
    assert pol.std.item() == 1.0
    with pytest.raises(ValueError, match=r"theta has shape \(3,\), expected \(4,\)"):
        pol.set_flat(np.zeros(3))


def test_sampling_is_seeded_and_has_the_right_moments() -> None:
    pol = MLPGaussianPolicy(4, 2, hidden=(8,), init_std=0.3, seed=0)
    obs = torch.zeros(20_000, 4)
    with torch.no_grad():
        a1 = pol.sample(obs, torch.Generator().manual_seed(5))
        a2 = pol.sample(obs, torch.Generator().manual_seed(5))
        mu = pol.mean(obs[:1])[0]
    assert torch.equal(a1, a2)
    # Within 4 standard errors: of a std estimate ~ sigma / sqrt(2N), of a mean sigma / sqrt(N).
    np.testing.assert_allclose(a1.std(0).numpy(), [0.3, 0.3], atol=4 * 0.3 / math.sqrt(2 * 20_000))
    np.testing.assert_allclose(a1.mean(0).numpy(), mu.numpy(), atol=4 * 0.3 / math.sqrt(20_000))


def test_softmax_probabilities_and_sampling_frequencies() -> None:
    pol = SoftmaxPolicy(2, 3)
    with torch.no_grad():
        pol.net[-1].weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]))
    obs = torch.tensor([[1.0, 2.0]])
    p = pol.probs(obs)[0].detach().numpy()
    z = np.exp([1.0, 2.0, 0.0])
    np.testing.assert_allclose(p, z / z.sum(), rtol=1e-6)
    acts = pol.sample(obs.expand(30_000, 2), torch.Generator().manual_seed(0))
    freq = np.bincount(acts.numpy(), minlength=3) / 30_000
    assert np.all(np.abs(freq - p) <= 4 * np.sqrt(p * (1 - p) / 30_000))
    lp = pol.log_prob(obs, torch.tensor([1]))
    assert lp.item() == pytest.approx(math.log(p[1]), rel=1e-5)
    assert pol.mean(obs).item() == 1


def test_tabular_softmax_and_deterministic_policies() -> None:
    tab = TabularSoftmaxPolicy(5, 4)
    assert tab.act(np.int64(3)).shape == ()
    with pytest.raises(ValueError, match=r"states must be integers in \[0, 5\)"):
        tab.act(np.array([7]))
    det = DeterministicPolicy(3, 2, hidden=(4,), seed=0)
    obs = torch.randn(5, 3)
    assert torch.equal(det.sample(obs), det.mean(obs))
    with pytest.raises(TypeError, match="no density"):
        det.log_prob(obs, torch.zeros(5, 2))


def test_bad_observation_shape_is_named() -> None:
    pol = LinearGaussianPolicy(3, 1)
    with pytest.raises(ValueError, match=r"observation has shape \(2,\), expected \(\.\.\., 3\)"):
        pol.act(np.zeros(2))


@pytest.mark.parametrize(
    "make",
    [
        lambda: LinearGaussianPolicy(3, 2, bias=True, learn_std=True, init_std=0.4),
        lambda: MLPGaussianPolicy(3, 2, hidden=(5, 4), seed=1),
        lambda: SoftmaxPolicy(3, 4, hidden=(6,), seed=2),
        lambda: TabularSoftmaxPolicy(7, 3),
        lambda: DeterministicPolicy(3, 2, hidden=(4,), activation="relu", seed=3),
    ],
)
def test_save_and_load_policy_exactly(tmp_path, make) -> None:
    pol = make()
    pol.set_flat(np.random.default_rng(0).standard_normal(pol.n_params))
    if pol.obs_dim == 3:
        pol.normalizer.set(np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 2.0]))
    save_policy(pol, tmp_path / "p.pt")
    back = load_policy(tmp_path / "p.pt")
    assert type(back) is type(pol)
    np.testing.assert_array_equal(back.get_flat(), pol.get_flat())
    for (k, v), (k2, v2) in zip(pol.state_dict().items(), back.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2)


@pytest.mark.parametrize(
    "make,obs",
    [
        (lambda: LinearGaussianPolicy(3, 2, bias=True, init_std=0.4), np.random.default_rng(0).standard_normal((6, 3))),
        (lambda: MLPGaussianPolicy(3, 2, hidden=(5, 4), activation="elu", seed=1),
         np.random.default_rng(1).standard_normal((6, 3))),
        (lambda: SoftmaxPolicy(3, 4, hidden=(6,), activation="relu", seed=2),
         np.random.default_rng(2).standard_normal((6, 3))),
        (lambda: TabularSoftmaxPolicy(7, 3), np.arange(6)),
        (lambda: DeterministicPolicy(3, 2, hidden=(4,), seed=3), np.random.default_rng(3).standard_normal((6, 3))),
    ],
)
def test_numpy_copy_agrees_with_the_torch_policy(make, obs) -> None:
    pol = make()
    pol.set_flat(np.random.default_rng(9).standard_normal(pol.n_params))
    if pol.obs_dim == 3:
        pol.normalizer.set(np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 2.0]))
    fast = pol.numpy_sampler(np.random.default_rng(0), deterministic=True)
    expected = pol.act(obs, deterministic=True)
    if pol.discrete:
        np.testing.assert_array_equal(fast(obs), expected)
    else:
        np.testing.assert_allclose(fast(obs), expected, rtol=1e-5, atol=1e-6)


def test_numpy_sampler_distribution() -> None:
    """Gumbel-max categorical frequencies and Gaussian moments within 4 standard errors."""
    pol = SoftmaxPolicy(2, 3)
    with torch.no_grad():
        pol.net[-1].weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]))
    obs = np.tile([[1.0, 2.0]], (30_000, 1))
    acts = pol.numpy_sampler(np.random.default_rng(0))(obs)
    p = pol.probs(torch.as_tensor(obs[:1], dtype=torch.float32))[0].detach().numpy()
    freq = np.bincount(acts, minlength=3) / len(acts)
    assert np.all(np.abs(freq - p) <= 4 * np.sqrt(p * (1 - p) / len(acts)))
    g = LinearGaussianPolicy(1, 1, init_std=0.3, init_gain=[[2.0]])
    a = g.numpy_sampler(np.random.default_rng(1))(np.ones((40_000, 1)))
    assert abs(a.mean() - 2.0) < 4 * 0.3 / np.sqrt(40_000)
    assert abs(a.std() - 0.3) < 4 * 0.3 / np.sqrt(2 * 40_000)


def test_renormalize_keeps_the_mlp_policy_and_sets_the_new_statistics() -> None:
    """`MLPGaussianPolicy.renormalize`: the normaliser takes the new mean and std and the first
    layer absorbs the change, so the mean action is the same function of the observation (to
    1e-12 in float64) at inputs far from both statistics; without the first layer's change it
    would not be."""
    rng = np.random.default_rng(3)
    p = MLPGaussianPolicy(5, 2, hidden=(16, 16), seed=0, squash=True, dtype=torch.float64)
    p.normalizer.set(rng.standard_normal(5), rng.uniform(0.1, 1.0, 5))
    with torch.no_grad():
        for layer in p.net:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.normal_(0.0, 0.5)
                layer.bias.normal_()
    x = torch.as_tensor(3.0 * rng.standard_normal((200, 5)))
    before = p.mean(x).detach().clone()
    mean, std = 2.0 * rng.standard_normal(5), rng.uniform(0.01, 5.0, 5)
    p.renormalize(mean, std)
    np.testing.assert_array_equal(p.normalizer.mean.numpy(), mean)
    np.testing.assert_array_equal(p.normalizer.std.numpy(), std)
    assert float((p.mean(x).detach() - before).abs().max()) < 1e-12
    q = MLPGaussianPolicy(5, 2, hidden=(16, 16), seed=0, squash=True, dtype=torch.float64)
    q.load_state_dict(p.state_dict())
    q.normalizer.set(rng.standard_normal(5), np.ones(5))  # the statistics alone, the layer as it is
    assert float((q.mean(x).detach() - before).abs().max()) > 0.1
