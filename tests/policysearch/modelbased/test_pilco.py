"""PILCO's gradient against finite differences, the GP fit, the cart-pole plant, and a fast twin
of the swing-up reproduction: balancing from upright learned in a few short trials."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from policysearch.envs.cartpole import CartPole, CartPoleSwingUpEnv
from policysearch.fitting import torch_threads
from policysearch.modelbased.gp import DTYPE, fit_segp
from policysearch.modelbased.pilco import (
    PILCOConfig,
    PILCOResult,
    cartpole_task,
    export_policy,
    initial_policy,
    make_controller,
    predict,
    train,
)
from policysearch.policies import load_policy, save_policy


def energy(p: CartPole, s: np.ndarray) -> np.ndarray:
    """Total mechanical energy of the cart and the uniform rod (thesis, Appendix C)."""
    M, m, L, g = p.cart_mass, p.pole_mass, p.length, p.gravity
    dx, th, dth = s[..., 1], s[..., 2], s[..., 3]
    return (M + m) * dx**2 / 2 + m * L**2 * dth**2 / 6 + m * L * (dx * dth - g) * np.cos(th) / 2


def test_cartpole_conserves_energy_without_friction_or_force() -> None:
    """Energy is conserved up to the integrator's error, which falls as h^4 (RK4)."""
    drift = []
    for substeps in (20, 40):
        p = CartPole(friction=0.0, substeps=substeps)
        s = np.array([0.1, 0.5, 2.0, -1.0])
        e0 = energy(p, s)
        for _ in range(30):
            s = p.step(s, 0.0)
        drift.append(abs(energy(p, s) - e0) / abs(e0))
    assert drift[0] < 1e-6
    assert drift[1] < drift[0] / 8


def test_cartpole_env_passes_gymnasium_checker_and_reports_success() -> None:
    env = gym.make("psuite/CartPoleSwingUp-v0")
    assert isinstance(env.unwrapped, CartPoleSwingUpEnv)
    check_env(env.unwrapped)
    env.reset(seed=0)
    info: dict = {}
    for _ in range(env.unwrapped.system.horizon):
        _, r, term, trunc, info = env.step(np.zeros(1, np.float32))
        assert -1.0 < r <= 0.0 and not term
    assert trunc and info["success"] is False  # hanging down is not balanced


def test_segp_fit_steps_back_from_an_indefinite_kernel_matrix(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where a line search's trial hyper-parameters leave K numerically indefinite (Cholesky
    fails: seen on planar2's nearly noise-free arm data, far past the signal-to-noise curb), the
    fit backs off and ends at a point that factors, instead of raising. Simulated here by failing
    every evaluation past a signal-to-noise ratio of 50."""
    import policysearch.modelbased.gp as gpm

    real = gpm.neg_log_marginal_likelihood
    failed = []

    def fragile(X, y, log_ell, log_sf, log_sn):  # type: ignore[no-untyped-def]
        if float((log_sf - log_sn).detach()) > np.log(50.0):
            failed.append(1)
            raise torch.linalg.LinAlgError("leading minor not positive-definite")
        return real(X, y, log_ell, log_sf, log_sn)

    monkeypatch.setattr(gpm, "neg_log_marginal_likelihood", fragile)
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(40, 2))
    Y = np.sin(2 * X[:, :1]) + 1e-3 * rng.standard_normal((40, 1))  # the likelihood wants snr ~1000
    gp = fit_segp(X, Y)
    assert failed and float(gp.log_sf[0] - gp.log_sn[0]) <= np.log(50.0) + 1e-9
    gp.factor()  # the fitted hyper-parameters factor


def test_segp_fit_recovers_the_noise_level() -> None:
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(150, 2))
    Y = (np.sin(X[:, 0]) * np.cos(X[:, 1]))[:, None] + 0.05 * rng.standard_normal((150, 1))
    gp = fit_segp(X, Y)
    assert 0.035 < float(torch.exp(gp.log_sn[0])) < 0.07
    Xt = rng.uniform(-2, 2, size=(200, 2))
    err = gp.predict(torch.tensor(Xt, dtype=DTYPE))[0].numpy()[:, 0] - np.sin(Xt[:, 0]) * np.cos(Xt[:, 1])
    assert np.sqrt(np.mean(err**2)) < 0.05


@pytest.mark.parametrize("n_basis", [0, 5])
def test_policy_gradient_matches_finite_differences(n_basis: int) -> None:
    with torch_threads(1):
        _check_gradient(n_basis)


def _check_gradient(n_basis: int) -> None:
    task = cartpole_task()
    lay = task.layout
    rng = np.random.default_rng(1)
    eps = [task.run(lambda o, t: rng.uniform(-10, 10, size=1), rng) for _ in range(2)]
    data = [lay.model_data(e.obs, e.actions) for e in eps]
    gp = fit_segp(np.vstack([d[0] for d in data]), np.vstack([d[1] for d in data]), max_iters=50)
    policy = initial_policy(task, n_basis, rng)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.3 * torch.randn(p.shape, dtype=DTYPE, generator=torch.Generator().manual_seed(2)))
    args = (gp, policy, lay, torch.tensor(task.u_max, dtype=DTYPE), torch.tensor(task.m0, dtype=DTYPE),
            torch.tensor(task.S0, dtype=DTYPE), 8)
    J = predict(*args)[0].sum()
    J.backward()
    for p in policy.parameters():
        assert p.grad is not None
        flat, g = p.data.view(-1), p.grad.view(-1)
        for i in range(0, flat.numel(), max(1, flat.numel() // 4)):
            old = float(flat[i])

            def central(h: float, i: int = i, old: float = old, flat: torch.Tensor = flat) -> float:
                with torch.no_grad():
                    flat[i] = old + h
                    Jp = float(predict(*args)[0].sum())
                    flat[i] = old - h
                    Jm = float(predict(*args)[0].sum())
                    flat[i] = old
                return (Jp - Jm) / (2 * h)

            # Richardson's extrapolation of central differences at h, 2h and 4h: truncation
            # O(h^6), so h can be 5e-3, where J's own rounding (3e-11 of J = 8: solves through
            # the GP's ill-conditioned kernel matrix) divided by 2h is ~3e-9, a fifth of the
            # tolerance on the smallest gradient component checked (1.3e-3). At h = 1e-3 with
            # O(h^4) that rounding was ~2e-8, the size of the tolerance there.
            r1, r2 = ((4 * central(h) - central(2 * h)) / 3 for h in (5e-3, 1e-2))
            fd = (16 * r1 - r2) / 15
            assert abs(fd - float(g[i])) < 1e-5 * abs(fd) + 1e-9, (p.shape, i, fd, float(g[i]))


def test_rbf_conditioning_is_the_closest_pair_and_its_weights() -> None:
    """Two centres delta length-scales apart with targets +-1: beta = +-1 / (1 + sn^2 - exp(-delta^2 / 2)),
    which grows without bound as delta shrinks (the degenerate network the reproduction reports)."""
    from policysearch.modelbased.pilco import RBFPolicy

    ell = np.array([0.5, 2.0])
    for delta in (1.0, 1e-2):
        policy = RBFPolicy(np.array([[0.0, 0.0], [0.0, 2.0 * delta], [10.0, 10.0]]),
                           np.array([[1.0], [-1.0], [0.0]]), ell)
        c = policy.conditioning()
        assert abs(c["min_centre_distance"] - delta) < 1e-12
        expected = 1.0 / (1.0 + 0.01**2 - np.exp(-(delta**2) / 2))
        assert abs(c["max_abs_weight"] - expected) < 1e-9 * expected
    assert c["max_abs_weight"] > 100


def test_pilco_learns_to_balance_in_three_short_trials() -> None:
    """The fast twin of `psuite reproduce deisenroth-2011-pilco`: from upright, 1.5 s episodes, 30
    L-BFGS iterations a trial; the learned policy balances within 3 trials (seed fixed) and the
    predicted cost falls from trial to trial."""
    task = cartpole_task(CartPole(init_angle=np.pi, horizon=15))
    res = train(task, PILCOConfig(max_trials=3, policy_iters=30), rng=np.random.default_rng(1))
    assert res.records[-1]["success"] and np.isfinite(res.solved_at) and res.solved_at <= 6.0
    J = [r["J_predicted"] for r in res.records]
    assert all(b < a for a, b in itertools.pairwise(J))
    assert res.records[-1]["cost"] < 1.0


def test_pilco_same_seed_same_result() -> None:
    task = cartpole_task(CartPole(init_angle=np.pi, horizon=5))
    runs = [train(task, PILCOConfig(max_trials=1, policy_iters=3, gp_iters=20, stop_on_success=False),
                  rng=np.random.default_rng(3)) for _ in range(2)]
    a, b = (r.records[0] for r in runs)
    assert a["J_predicted"] == b["J_predicted"] and a["cost"] == b["cost"]
    np.testing.assert_array_equal(runs[0].episodes[-1].states, runs[1].episodes[-1].states)


def test_pilco_restarts_keep_the_lowest_predicted_cost_and_leave_the_warm_start_alone() -> None:
    """With one restart per trial: the warm-started optimisation is the one the run without restarts
    makes (same J, to the bit: the restarts draw from their own stream), and the policy the trial
    keeps is the one of lowest J (its prediction equals the kept summary's J to 1e-9)."""
    task = cartpole_task(CartPole(init_angle=np.pi, horizon=5))

    def run(restarts: int) -> PILCOResult:
        cfg = PILCOConfig(max_trials=2, policy_iters=5, gp_iters=20, stop_on_success=False, policy_restarts=restarts)
        return train(task, cfg, rng=np.random.default_rng(3))

    plain, restarted = run(0), run(1)
    np.testing.assert_array_equal(plain.episodes[0].states, restarted.episodes[0].states)
    assert restarted.records[0]["optimiser"]["runs"][0]["J"] == plain.records[0]["optimiser"]["J"]
    for rec in restarted.records:
        opt = rec["optimiser"]
        Js = [r["J"] for r in opt["runs"]]
        assert len(Js) == 2 and opt["J"] == min(Js) == Js[opt["chosen"]]
        assert abs(rec["J_predicted"] - opt["J"]) < 1e-9 * max(1.0, abs(opt["J"]))
    with pytest.raises(ValueError, match="RBF policy"):
        PILCOConfig(n_basis=0, policy_restarts=1)


def test_pilco_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="max_trials"):
        PILCOConfig(max_trials=0)
    with pytest.raises(ValueError, match="policy_noise_sd"):
        PILCOConfig(policy_noise_sd=0.0)
    with pytest.raises(ValueError, match="length"):
        CartPole(length=0.0)


def test_exported_policy_acts_as_pilcos_controller_in_the_env(tmp_path) -> None:
    """The RBF policy written for psuite eval (observations of psuite/CartPoleSwingUp-v0, saved and
    loaded) gives the force PILCO's own controller gives at the same state, to 1e-12."""
    task = cartpole_task()
    rng = np.random.default_rng(3)
    policy = initial_policy(task, 10, rng)
    with torch.no_grad():
        policy.targets.mul_(30.0)  # forces well inside the saturation, not ~0
    save_policy(export_policy(policy, task, obs_dim=5), tmp_path / "p.pt")
    exported = load_policy(tmp_path / "p.pt")
    own = make_controller(policy, task)
    S = rng.normal(size=(50, 4)) * [0.5, 1.0, 3.0, 3.0]
    mine = np.array([own(s, 0) for s in S])
    obs = np.column_stack([S[:, 0], S[:, 1], np.sin(S[:, 2]), np.cos(S[:, 2]), S[:, 3]])
    assert np.abs(mine).max() > 1.0
    np.testing.assert_allclose(exported.act(obs), mine, atol=1e-12)
    np.testing.assert_allclose(exported.numpy_sampler(rng, deterministic=True)(obs), mine, atol=1e-12)


def test_arm_reach_task_cost_point_is_mujocos_end_effector() -> None:
    """planar2's PILCO task: the cost's point, linear in the sines and cosines of the link angles,
    is MuJoCo's end-effector position (to 1e-12) at random configurations; an episode on the
    simulator starts from the env's start distribution and scores the final distance as the env."""
    from policysearch.arm.model import load_robot
    from policysearch.modelbased.pilco import arm_reach_task

    robot = load_robot("planar2")
    rng = np.random.default_rng(0)
    target = robot.sample_targets(rng, 1)[0]
    task = arm_reach_task(target)
    lay = task.layout
    q = rng.uniform(-3, 3, size=(20, 2))
    points = lay.augment(np.hstack([q, np.zeros_like(q)])) @ lay.cost_map.T + lay.cost_offset
    ee = np.array([robot.ee_position(qi) for qi in q])[:, [0, 2]]
    np.testing.assert_allclose(points, ee, atol=1e-12)
    ep = task.run(lambda s, t: np.array([0.3, -0.2]), rng)
    assert ep.states.shape == (51, 4) and ep.actions.shape == (50, 2)
    assert np.all(np.abs(ep.states[0, :2] - robot.spec.q_home) <= robot.spec.q_init_spread)
    final = np.linalg.norm(robot.ee_position(ep.states[-1, :2])[[0, 2]] - target[[0, 2]])
    assert ep.success == (final < robot.spec.success_distance)
    np.testing.assert_allclose(ep.costs[-1], 1 - np.exp(-final**2 / (2 * lay.cost_width**2)), atol=1e-12)
    with pytest.raises(ValueError, match=r"cost_width must be > 0, got 0\.0"):
        arm_reach_task(target, cost_width=0.0)
