"""Linear-Gaussian controller maths against Monte Carlo and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from policysearch.gps.linear_gaussian import (
    GMMPrior,
    LinearGaussianController,
    LinearGaussianDynamics,
    PooledPrior,
    QuadraticCost,
    box_lqr_backward,
    expected_cost,
    expected_kl,
    fit_dynamics,
    forward,
    kl_constrained_step,
    max_ent_backward,
)

T, NX, NU = 8, 2, 1


def _system(rng, noise=1e-3):
    Fx = np.repeat(np.array([[[1.0, 0.1], [0.0, 1.0]]]), T, axis=0)
    Fu = np.repeat(np.array([[[0.005], [0.1]]]), T, axis=0)
    f = np.tile([0.01, -0.02], (T, 1))
    return LinearGaussianDynamics(Fx, Fu, f, np.repeat(noise * np.eye(NX)[None], T, axis=0))


def _cost():
    n = NX + NU
    C = np.repeat(np.diag([1.0, 0.1, 0.01])[None], T + 1, axis=0).copy()
    C[T] = np.diag([50.0, 5.0, 0.0])
    c = np.zeros((T + 1, n))
    c[:, 0] = -0.5  # pulls the position towards +0.5 (a linear term)
    return QuadraticCost(C, c)


def _reference(rng):
    return LinearGaussianController(0.3 * rng.standard_normal((T, NU, NX)), 0.1 * rng.standard_normal((T, NU)),
                                    np.repeat(0.25 * np.eye(NU)[None], T, axis=0))


def _sample(dyn, ctrl, x0m, x0c, n, rng):
    X = np.empty((n, T + 1, NX))
    U = np.empty((n, T, NU))
    X[:, 0] = rng.multivariate_normal(x0m, x0c, size=n)
    for t in range(T):
        U[:, t] = X[:, t] @ ctrl.K[t].T + ctrl.k[t] + rng.multivariate_normal(np.zeros(NU), ctrl.cov[t], size=n)
        X[:, t + 1] = (X[:, t] @ dyn.Fx[t].T + U[:, t] @ dyn.Fu[t].T + dyn.f[t]
                       + rng.multivariate_normal(np.zeros(NX), dyn.noise[t], size=n))
    return X, U


def test_forward_marginals_match_monte_carlo(rng) -> None:
    dyn, ctrl = _system(rng, noise=1e-2), _reference(rng)
    x0m, x0c = np.array([1.0, 0.0]), 0.05 * np.eye(NX)
    marg = forward(dyn, ctrl, x0m, x0c)
    X, U = _sample(dyn, ctrl, x0m, x0c, 40_000, rng)
    se = X[:, -1].std(axis=0) / np.sqrt(len(X))
    assert np.all(np.abs(X[:, -1].mean(axis=0) - marg.x_mean[-1]) < 4 * se)
    np.testing.assert_allclose(np.cov(X[:, -1], rowvar=False), marg.x_cov[-1], rtol=0.05)
    assert abs(U[:, 3, 0].mean() - marg.u_mean[3, 0]) < 4 * U[:, 3, 0].std() / np.sqrt(len(U))


def test_expected_kl_matches_monte_carlo(rng) -> None:
    dyn, q = _system(rng, noise=1e-2), _reference(rng)
    p = LinearGaussianController(q.K + 0.2, q.k - 0.1, q.cov * 0.5)
    x0m, x0c = np.array([1.0, 0.0]), 0.05 * np.eye(NX)
    marg = forward(dyn, p, x0m, x0c)
    X, U = _sample(dyn, p, x0m, x0c, 40_000, rng)

    def logn(u, m, S):
        d = u - m
        return -0.5 * (d**2 / S[0, 0]).sum(-1) - 0.5 * np.log(2 * np.pi * S[0, 0])

    samples = sum(logn(U[:, t], X[:, t] @ p.K[t].T + p.k[t], p.cov[t]) - logn(U[:, t], X[:, t] @ q.K[t].T + q.k[t],
                                                                                   q.cov[t]) for t in range(T))
    exact = expected_kl(p, q, marg).sum()
    assert abs(samples.mean() - exact) < 4 * samples.std() / np.sqrt(len(samples))


def test_max_ent_backward_is_lqr_with_inverse_qu_covariance(rng) -> None:
    """With a deterministic linear system the mean controller is the Riccati LQR gain."""
    from policysearch.envs.lqr import LQRProblem

    dyn = _system(rng, noise=0.0)
    cost = QuadraticCost(_cost().C, np.zeros((T + 1, NX + NU)))
    res = max_ent_backward(LinearGaussianDynamics(dyn.Fx, dyn.Fu, np.zeros((T, NX)), dyn.noise), cost)
    p = LQRProblem(A=dyn.Fx[0], B=dyn.Fu[0], Q=0.5 * cost.C[0][:NX, :NX], R=0.5 * cost.C[0][NX:, NX:], T=T,
                   Q_T=0.5 * cost.C[T][:NX, :NX])
    K, _ = p.riccati_gains()
    np.testing.assert_allclose(res.controller.K, K, rtol=1e-9)
    assert res.repairs == 0 and np.all(np.linalg.eigvalsh(res.controller.cov) > 0)


def test_kl_constrained_step_meets_the_bound_and_is_optimal(rng) -> None:
    """At the dual optimum the KL equals epsilon (1 %), and no nearby controller inside the bound
    has a lower expected cost (random perturbations, each scaled back into the bound)."""
    dyn, cost, q = _system(rng), _cost(), _reference(rng)
    x0m, x0c = np.array([1.0, 0.0]), 0.01 * np.eye(NX)
    eps = 0.5
    step = kl_constrained_step(dyn, cost, q, eps, x0m, x0c)
    assert step.converged and step.kl == pytest.approx(eps, rel=0.01)
    unconstrained = kl_constrained_step(dyn, cost, q, 1e9, x0m, x0c)
    assert unconstrained.expected_cost < step.expected_cost  # the bound binds
    p = step.controller
    for _ in range(30):
        dK, dk = 0.05 * rng.standard_normal(p.K.shape), 0.05 * rng.standard_normal(p.k.shape)
        for s in (1.0, 0.5, 0.25, 0.125):
            cand = LinearGaussianController(p.K + s * dK, p.k + s * dk, p.cov)
            marg = forward(dyn, cand, x0m, x0c)
            if expected_kl(cand, q, marg).sum() <= step.kl:  # no more KL than the step spent
                assert expected_cost(cost, marg, NX) >= step.expected_cost - 1e-6
                break


def test_fit_dynamics_recovers_a_known_linear_system(rng) -> None:
    dyn = _system(rng, noise=1e-4)
    ctrl = LinearGaussianController(np.zeros((T, NU, NX)), np.zeros((T, NU)), np.repeat(np.eye(NU)[None], T, axis=0))
    X, U = _sample(dyn, ctrl, np.zeros(NX), np.eye(NX), 400, rng)
    fit = fit_dynamics(X, U, prior_strength=0.1)
    np.testing.assert_allclose(fit.Fx, dyn.Fx, atol=5e-3)
    np.testing.assert_allclose(fit.Fu, dyn.Fu, atol=5e-3)
    np.testing.assert_allclose(fit.f, dyn.f, atol=5e-3)
    np.testing.assert_allclose(fit.noise, dyn.noise, atol=5e-5)
    # With 3 samples per step (fewer than the 5 regressors) only the prior makes the fit well posed.
    few = fit_dynamics(X[:3], U[:3], prior_strength=1.0)
    assert np.all(np.linalg.eigvalsh(few.noise) > 0)


def test_fit_dynamics_with_a_dominant_prior_is_the_pooled_regression(rng) -> None:
    """As the prior's weight grows, every step's fit becomes the one linear-Gaussian model fitted
    to all steps pooled: least squares of x' on [x, u, 1] over the N T transitions."""
    dyn = _system(rng, noise=1e-3)
    ctrl = LinearGaussianController(0.2 * rng.standard_normal((T, NU, NX)), np.zeros((T, NU)),
                                    np.repeat(np.eye(NU)[None], T, axis=0))
    X, U = _sample(dyn, ctrl, np.ones(NX), np.eye(NX), 50, rng)
    fit = fit_dynamics(X, U, prior_strength=1e12, reg=0.0)
    Z = np.concatenate([X[:, :-1], U, np.ones((50, T, 1))], axis=2).reshape(-1, NX + NU + 1)
    coef, *_ = np.linalg.lstsq(Z, X[:, 1:].reshape(-1, NX), rcond=None)
    for t in range(T):
        np.testing.assert_allclose(fit.Fx[t], coef[:NX].T, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(fit.Fu[t], coef[NX : NX + NU].T, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(fit.f[t], coef[-1], rtol=1e-6, atol=1e-9)


# A block pushed into a wall: free motion for p < 0, a stiff damped contact for p >= 0. The
# trajectories hit the wall about a third of the way in, so a step's dynamics depend on the regime
# its states are in, which one Gaussian over all steps cannot represent.
_FREE = (np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]))
_WALL = (np.array([[1.0, 0.05], [-3.0, 0.4]]), np.array([[0.0], [0.02]]))


def _wall_samples(n: int, rng: np.random.Generator, horizon: int = 30):
    X, U = np.empty((n, horizon + 1, 2)), np.empty((n, horizon, 1))
    wall = np.empty((n, horizon), dtype=bool)
    for i in range(n):
        X[i, 0] = [-1.0 + 0.05 * rng.standard_normal(), 0.0]
        for t in range(horizon):
            U[i, t] = 1.5 * (t < 12) - 0.2 * X[i, t, 1] + 0.3 * rng.standard_normal()
            wall[i, t] = X[i, t, 0] >= 0
            Fx, Fu = _WALL if wall[i, t] else _FREE
            X[i, t + 1] = Fx @ X[i, t] + Fu @ U[i, t] + 1e-3 * rng.standard_normal(2)
    return X, U, wall


def test_a_gmm_prior_fits_contact_dynamics_that_one_pooled_gaussian_blurs() -> None:
    """Three samples per step (fewer than the 3 regressors plus offset need), a prior from 20
    earlier trajectories: with the GMM prior every single-regime step's Fx is within 0.15 of the
    true regime's (median 0.02), while the pooled Gaussian's is off by more than 1 at the wall
    (it mixes free and contact transitions). Fixed seed; over seeds 0-4 the GMM's worst step was
    0.10 and the pooled one's 2.9."""
    rng = np.random.default_rng(0)
    Xp, Up, _ = _wall_samples(20, rng)
    X, U, wall = _wall_samples(3, rng)
    Y = np.concatenate([Xp[:, :-1], Up, Xp[:, 1:]], axis=2).reshape(-1, 5)
    errors = {}
    for name, prior in (("pooled", PooledPrior.fit(Y)), ("gmm", GMMPrior.fit(Y, seed=0))):
        fit = fit_dynamics(X, U, prior=prior)
        single = [t for t in range(wall.shape[1]) if wall[:, t].all() or not wall[:, t].any()]
        assert len(single) >= 25
        errors[name] = np.array([np.abs(fit.Fx[t] - (_WALL if wall[0, t] else _FREE)[0]).max() for t in single])
    assert errors["gmm"].max() < 0.15 and np.median(errors["gmm"]) < 0.02
    assert errors["pooled"].max() > 1.0
    assert GMMPrior.fit(Y, seed=0).n_modes == max(2, min(20, len(Y) // 40))


def test_a_warm_started_gmm_prior_starts_from_the_last_mixture() -> None:
    """Refitted to the same pool from its own mixture, EM stops within two iterations (it starts
    at its tolerance's fixed point) and, EM being monotone, no lower in likelihood; from a
    mixture of another size it starts afresh."""
    rng = np.random.default_rng(0)
    Xp, Up, _ = _wall_samples(20, rng)
    Y = np.concatenate([Xp[:, :-1], Up, Xp[:, 1:]], axis=2).reshape(-1, 5)
    cold = GMMPrior.fit(Y, seed=0)
    warm = GMMPrior.fit(Y, seed=1, warm=cold)
    assert cold.gmm.n_iter_ > 3 and warm.gmm.n_iter_ <= 2
    assert warm.gmm.score(Y) >= cold.gmm.score(Y) - 1e-9
    other = GMMPrior.fit(Y[:200], seed=1, warm=cold)  # 200 // 40 = 5 modes, not cold's 15
    assert other.n_modes == 5 and other.n_modes != cold.n_modes


def test_a_one_mode_gmm_prior_is_the_pooled_gaussian(rng) -> None:
    """With one mode the mixture's moments are the maximum-likelihood Gaussian of the pool (plus
    scikit-learn's covariance regulariser), whatever step they are asked for."""
    Y = rng.standard_normal((60, 4)) @ rng.standard_normal((4, 4)) + rng.standard_normal(4)
    prior = GMMPrior.fit(Y, min_per_cluster=100, min_clusters=1, reg=1e-6)
    assert prior.n_modes == 1
    mu, S = prior.moments(Y[:3])
    np.testing.assert_allclose(mu, Y.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(S, np.cov(Y, rowvar=False, ddof=0) + 1e-6 * np.eye(4), atol=1e-10)
    with pytest.raises(ValueError, match="finite pooled transitions"):
        GMMPrior.fit(np.full((10, 4), np.nan))


def test_box_backward_step_is_the_bounded_minimiser(rng) -> None:
    """One step (T = 1): the controller's mean at x is argmin over the box of l_0(x, u) +
    l_T(Fx x + Fu u + f), found here by L-BFGS-B; its gains are that minimiser's derivative in x
    (zero for a clamped action), by central differences."""
    from scipy.optimize import minimize

    nx, nu = 3, 2
    Fx, Fu = np.eye(nx) + 0.1 * rng.standard_normal((1, nx, nx)), rng.standard_normal((1, nx, nu))
    f = 0.1 * rng.standard_normal((1, nx))
    dyn = LinearGaussianDynamics(Fx, Fu, f, np.zeros((1, nx, nx)))
    A = rng.standard_normal((2, nx + nu, nx + nu))
    C = A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(nx + nu)
    c = rng.standard_normal((2, nx + nu))
    c[0, nx] = 5.0 * C[0, nx, nx]  # pushes action 0 far below its bound of -0.4
    cost = QuadraticCost(C, c)
    lo, hi = np.array([-0.4, -0.4]), np.array([0.4, 0.4])
    nominal = (0.2 * rng.standard_normal((2, nx)), 0.1 * rng.standard_normal((1, nu)))
    ctrl = box_lqr_backward(dyn, cost, nominal, lo, hi).controller

    def best(x: np.ndarray) -> np.ndarray:
        def J(u: np.ndarray) -> float:
            z, y = np.concatenate([x, u]), Fx[0] @ x + Fu[0] @ u + f[0]
            return float(0.5 * z @ C[0] @ z + c[0] @ z + 0.5 * y @ C[1, :nx, :nx] @ y + c[1, :nx] @ y)
        return minimize(J, np.zeros(nu), method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True)),
                        options={"ftol": 1e-15, "gtol": 1e-12}).x

    x = nominal[0][0]
    u = best(x)
    assert u[0] == pytest.approx(-0.4) and -0.4 < u[1] < 0.4  # one clamped, one free action
    np.testing.assert_allclose(ctrl.K[0] @ x + ctrl.k[0], u, atol=1e-6)
    h = 1e-4
    dudx = np.stack([(best(x + h * e) - best(x - h * e)) / (2 * h) for e in np.eye(nx)], axis=1)
    np.testing.assert_allclose(ctrl.K[0], dudx, atol=1e-4)
    assert np.all(ctrl.K[0, 0] == 0.0)
