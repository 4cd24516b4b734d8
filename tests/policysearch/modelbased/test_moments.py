"""PILCO's moment matching: against Monte Carlo through the same maps (within 4 standard errors),
against the GP's own prediction as the input variance vanishes, and the whole propagation
against the exact linear-Gaussian answer with a linear kernel and a linear policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policysearch.modelbased.gp import DTYPE, fit_linear_gp, fit_segp
from policysearch.modelbased.moments import saturating_cost, se_moments, sin_moments
from policysearch.modelbased.pilco import Layout, LinearPolicy, RBFPolicy, predict, saturate, step_moments

N_MC = 200_000


def t(x: np.ndarray) -> torch.Tensor:
    return torch.tensor(x, dtype=DTYPE)


def moment_errors(samples_x: np.ndarray, samples_y: np.ndarray, M: np.ndarray, C: np.ndarray,
                  Cxy: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(|exact - Monte Carlo|, MC standard error) for the mean, the covariance, cov[x, y]."""
    n = len(samples_y)
    dy = samples_y - samples_y.mean(0)
    out = [(np.abs(samples_y.mean(0) - M), samples_y.std(0) / np.sqrt(n))]
    prod = dy[:, :, None] * dy[:, None, :]
    out.append((np.abs(prod.mean(0) - C), prod.std(0) / np.sqrt(n)))
    if Cxy is not None:
        dx = samples_x - samples_x.mean(0)
        px = dx[:, :, None] * dy[:, None, :]
        out.append((np.abs(px.mean(0) - Cxy), px.std(0) / np.sqrt(n)))
    return out


@pytest.fixture(scope="module")
def gp_problem():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 3))
    Y = np.stack([np.sin(2 * X[:, 0]) + X[:, 1] * X[:, 2], np.cos(X.sum(1))], 1) + 0.05 * rng.normal(size=(60, 2))
    gp = fit_segp(X, Y)
    A = 0.5 * rng.normal(size=(3, 3))
    m, S = np.array([0.2, -0.1, 0.3]), A @ A.T + 0.05 * np.eye(3)
    return gp, m, S


def test_se_moments_match_monte_carlo_through_the_same_gp(gp_problem) -> None:
    gp, m, S = gp_problem
    M, C, V = (v.numpy() for v in gp.moments(t(m), t(S)))
    rng = np.random.default_rng(1)
    xs = rng.multivariate_normal(m, S, size=N_MC)
    mu, var = (v.numpy() for v in gp.predict(t(xs)))
    # y = f(x) + its GP uncertainty: draw it, so every moment of y has a plain Monte Carlo estimate
    ys = mu + np.sqrt(var) * rng.standard_normal(mu.shape)
    for err, se in moment_errors(xs, ys, M, C, S @ V):
        assert np.all(err < 4 * se + 1e-12), (err, se)


def test_se_moments_at_a_point_equal_the_gp_prediction(gp_problem) -> None:
    gp, m, _ = gp_problem
    M, C, _ = gp.moments(t(m), 1e-12 * torch.eye(3, dtype=DTYPE))
    mu, var = gp.predict(t(m[None]))
    np.testing.assert_allclose(M.numpy(), mu.numpy()[0], atol=1e-8)
    # both variances are sf^2 minus a term through (K + sn^2 I)^-1 (condition number ~1e8 here), so
    # they agree to ~cond * eps * sf^2, not to machine precision
    K = gp.kernel(gp.X, gp.X)[0] + torch.exp(2 * gp.log_sn[0]) * torch.eye(len(gp.X), dtype=DTYPE)
    cond = float(torch.linalg.cond(K))
    np.testing.assert_allclose(C.numpy(), np.diag(var.numpy()[0]), atol=cond * 1e-15 * float(gp.sf2.max()))


def test_the_variance_at_a_point_is_accurate_beside_an_ill_conditioned_kernel(gp_problem) -> None:
    """sf^2 - k' (K + sn^2 I)^-1 k is a small difference of large sums: on this fit sf^2 ~ 80 and the
    variance 5e-4. Against the exact value (the solve refined in long double), the GP's prediction
    (through the Cholesky factor) and the moments at a vanishing input variance (which take the
    variance from terms that vanish with it) are both accurate to 1e-8 relative; through the
    explicit inverse both were off by up to 3.5e-4."""
    gp, m, _ = gp_problem
    _, C, _ = gp.moments(t(m), 1e-12 * torch.eye(3, dtype=DTYPE))
    _, var = gp.predict(t(m[None]))
    ell, sf2, sn2 = gp.ell.numpy(), gp.sf2.numpy(), np.exp(2 * gp.log_sn.numpy())
    X = gp.X.numpy()
    for a in range(len(sf2)):
        Xl = X.astype(np.longdouble) / ell[a]
        K = sf2[a] * np.exp(-0.5 * ((Xl[:, None] - Xl[None]) ** 2).sum(-1)) + sn2[a] * np.eye(len(X))
        k = sf2[a] * np.exp(-0.5 * ((Xl - m / ell[a]) ** 2).sum(-1))
        K64 = K.astype(float)
        x = np.linalg.solve(K64, k.astype(float)).astype(np.longdouble)
        for _ in range(5):  # iterative refinement: residuals in long double
            x = x + np.linalg.solve(K64, (k - K @ x).astype(float))
        exact = float(sf2[a] - k @ x)
        assert var.numpy()[0, a] == pytest.approx(exact, rel=1e-8)
        assert C.numpy()[a, a] == pytest.approx(exact, rel=1e-8)


def test_rbf_network_moments_without_model_variance(gp_problem) -> None:
    """The policy form (no iK): the moments of the deterministic map sum_i beta_i k(x, X_i)."""
    gp, m, S = gp_problem
    _, beta = gp.factor()
    M, C, V = (v.numpy() for v in se_moments(gp.X, beta, gp.ell, gp.sf2, t(m), t(S)))
    xs = np.random.default_rng(2).multivariate_normal(m, S, size=N_MC)
    ys = gp.predict(t(xs))[0].numpy()
    for err, se in moment_errors(xs, ys, M, C, S @ V):
        assert np.all(err < 4 * se + 1e-12), (err, se)


def test_sin_moments_match_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    A = 0.6 * rng.normal(size=(3, 3))
    m, S = np.array([0.4, -1.0, 2.0]), A @ A.T
    T = np.array([[1.0, 0, 0], [0.5, 1, 0], [0, 0, 3]])
    M, C, X = (v.numpy() for v in sin_moments(t(T), t(m), t(S)))
    xs = rng.multivariate_normal(m, S, size=N_MC)
    b = xs @ T.T
    for err, se in moment_errors(xs, np.hstack([np.sin(b), np.cos(b)]), M, C, X):
        assert np.all(err < 4 * se + 1e-12), (err, se)


def test_saturating_cost_matches_monte_carlo() -> None:
    rng = np.random.default_rng(4)
    A = 0.3 * rng.normal(size=(3, 3))
    m, S = np.array([0.1, 0.2, -0.1]), A @ A.T
    P, p0, target = np.array([[1.0, 0, 0.5], [0, 1, 0]]), np.array([0.1, 0]), np.array([0.0, 0.3])
    exact = float(saturating_cost(t(P), t(p0), t(target), 0.25, t(m), t(S)))
    p = rng.multivariate_normal(m, S, size=N_MC) @ P.T + p0
    c = 1 - np.exp(-0.5 * ((p - target) ** 2).sum(1) / 0.25**2)
    assert abs(c.mean() - exact) < 4 * c.std() / np.sqrt(N_MC)


def test_propagation_is_exact_for_a_linear_model_and_linear_policy() -> None:
    """s' = s + delta with delta from a linear-kernel GP and u = K s + c unsaturated: the state's
    moments over 10 steps equal the linear-Gaussian recursion written out by hand."""
    rng = np.random.default_rng(5)
    n, U = 3, 1
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, U))
    Z = rng.normal(size=(200, n + U))
    Y = Z[:, :n] @ (A - np.eye(n)).T + Z[:, n:] @ B.T + 0.01 * rng.normal(size=(200, n))
    gp = fit_linear_gp(Z, Y, prior_var=10.0, noise_var=1e-4)
    K, c = 0.3 * rng.normal(size=(U, n)), np.array([0.2])
    layout = Layout(n, U, np.zeros((0, n)), tuple(range(n)), tuple(range(n + U)), np.eye(n), np.zeros(n),
                    np.zeros(n), 1.0)
    m0, S0 = rng.normal(size=n), 0.1 * np.eye(n)
    with torch.no_grad():
        _, ms, Ss = predict(gp, LinearPolicy(K, c), layout, None, t(m0), t(S0), 10)
    Wm, Wc = gp.w_mean.numpy(), gp.w_cov.numpy()
    Ws, Wu, b = Wm[:, :n], Wm[:, n:n + U], Wm[:, -1]
    F = np.eye(n) + Ws + Wu @ K
    m, S = m0, S0
    for k in range(10):
        # z = (s, u, 1): its mean and (padded) covariance; the weights' posterior adds tr(C_a Zcov) + z' C_a z
        mz = np.concatenate([m, K @ m + c, [1.0]])
        J = np.vstack([np.eye(n), K, np.zeros((1, n))])
        Sz = J @ S @ J.T
        extra = np.array([np.trace(Wc[a] @ Sz) + mz @ Wc[a] @ mz for a in range(n)])
        m, S = m + Ws @ m + Wu @ (K @ m + c) + b, F @ S @ F.T + np.diag(extra)
        np.testing.assert_allclose(ms[k + 1].numpy(), m, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Ss[k + 1].numpy(), S, rtol=1e-10, atol=1e-12)


def test_one_step_with_rbf_policy_and_saturation_matches_monte_carlo(gp_problem) -> None:
    """Every map of a cart-pole-like step chained (augmentation, RBF policy, saturation, SE GP):
    Monte Carlo through the same maps. Each piece is exact for a Gaussian input but the chain's
    intermediate joints are not Gaussian, so this checks the wiring at a small input spread
    (where the approximation's error is second order): means within 2 % of the output's standard
    deviation, standard deviations within 2 %."""
    rng = np.random.default_rng(6)
    n = 2
    layout = Layout(n, 1, np.array([[1.0, 0.0]]), (1, 2, 3), (1, 2, 3, 4), np.zeros((1, 4)), np.zeros(1),
                    np.zeros(1), 1.0)
    Z = rng.normal(size=(80, 4)) * [1, 1, 1, 2]
    Y = np.stack([0.1 * Z[:, 0], 0.2 * Z[:, 1] + 0.05 * Z[:, 3]], 1) + 0.01 * rng.normal(size=(80, 2))
    gp = fit_segp(Z, Y)
    pol = RBFPolicy(rng.normal(size=(5, 3)), 2 * rng.normal(size=(5, 1)), np.ones(3))
    m, S = np.array([0.3, -0.2]), np.diag([0.05, 0.05]) ** 2
    with torch.no_grad():
        m1, S1 = (v.numpy() for v in step_moments(gp, pol, layout, t(np.array([3.0])), t(m), t(S)))
        s = rng.multivariate_normal(m, S, size=N_MC)
        y = layout.augment(s)
        u = saturate(pol(t(y[:, [1, 2, 3]])).numpy(), 3.0)
        mu, var = (v.numpy() for v in gp.predict(t(np.hstack([y, u])[:, [1, 2, 3, 4]])))
    s1 = s + mu + np.sqrt(var) * rng.standard_normal(mu.shape)
    sd = s1.std(0)
    assert np.all(np.abs(s1.mean(0) - m1) < 0.02 * sd)
    np.testing.assert_allclose(np.sqrt(np.diag(S1)), sd, rtol=0.02)
