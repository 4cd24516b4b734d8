"""PILCO: probabilistic inference for learning control (Deisenroth & Rasmussen 2011, ICML).

The loop (paper, Algorithm 1):

1. apply random actions for `random_trials` episodes;
2. fit one GP per state coordinate to the observed differences s_{t+1} - s_t, inputs the state
   (angles as their sine and cosine) and the action (`gp.fit_segp`);
3. evaluate the policy in closed form: propagate p(s_t) ~ N(m_t, S_t) through policy and model
   by moment matching (`step_moments`, section 2.2), J = sum_{t=1..H} E[c(s_t)] with the
   saturating cost c = 1 - exp(-d^2 / (2 sigma_c^2)) (eq. 10);
4. improve the policy by L-BFGS-B on J, the gradient dJ/dtheta by torch autograd through the
   whole propagation (the paper derives it by hand, section 2.3; autograd gives the same
   derivative of the same function), warm-started from the last trial's policy and, with
   `PILCOConfig.policy_restarts`, also from fresh starts, keeping the lowest J;
5. apply the policy to the system for one episode, add its data, repeat from 2.

One propagation step from s ~ N(m, S) (`step_moments`), each piece exact for its Gaussian input
(`moments`), every new variable's covariance with all earlier ones carried, so the state's
update gets cov[s, delta]:

    y  = (s, sin b, cos b), b = T_angle s        (`sin_moments`)
    a  = pi~(y[policy_inputs])                     (RBF network or linear, `se_moments` / `linear_moments`)
    u  = u_max (9 sin a + sin 3a) / 8              (the sine saturation, eq. 8, `sin_moments` on (a, 3a))
    delta ~ GP((y, u)[model_inputs])               (`SEGP.moments`)
    s' = s + delta:  m' = m + E[delta],  S' = S + cov[delta] + cov[s, delta] + cov[delta, s]

Policies (section 2.2, "Policy"): the RBF network a = sum_i beta_i k(x, c_i),
beta = (K_cc + sn^2 I)^-1 t, its centres c, targets t and length-scales the parameters (signal
sd 1 and sn 0.01 fixed), or the linear a = W x + c.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import scipy.optimize
import torch
from torch import Tensor, nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from policysearch.envs.cartpole import CartPole, Episode, run_episode
from policysearch.fitting import torch_threads
from policysearch.modelbased.gp import DTYPE, SEGP, fit_segp
from policysearch.modelbased.moments import append, linear_moments, saturating_cost, se_moments, sin_moments
from policysearch.policies import RBFNetworkPolicy, rbf_network, rbf_weights, sine_saturation


class Model(Protocol):
    def moments(self, m: Tensor, S: Tensor) -> tuple[Tensor, Tensor, Tensor]: ...


@dataclass(frozen=True)
class Layout:
    """Where things sit in the augmented vector y = (s, sin b, cos b, u), b = angle_map s.

    Shapes: angle_map (k, n_state), cost_map (p, n_state + 2k), cost_offset, cost_target (p,)."""

    n_state: int
    n_action: int
    angle_map: np.ndarray
    """Rows: the linear combinations of the state represented by their sine and cosine."""
    policy_inputs: tuple[int, ...]
    """Indices of y the policy sees."""
    model_inputs: tuple[int, ...]
    """Indices of y (u last: n_state + 2k .. + n_action) the dynamics GPs see."""
    cost_map: np.ndarray
    """The cost's point p = cost_map y[:n_state + 2k] + cost_offset (e.g. the pendulum tip)."""
    cost_offset: np.ndarray
    cost_target: np.ndarray
    cost_width: float
    """sigma_c of c = 1 - exp(-|p - target|^2 / (2 sigma_c^2))."""

    def __post_init__(self) -> None:
        k = len(self.angle_map)
        n_aug = self.n_state + 2 * k
        if self.angle_map.shape != (k, self.n_state):
            raise ValueError(f"angle_map has shape {self.angle_map.shape}, expected (k, {self.n_state})")
        if any(not 0 <= i < n_aug for i in self.policy_inputs):
            raise ValueError(f"policy_inputs {self.policy_inputs} must index the {n_aug} augmented state entries")
        if any(not 0 <= i < n_aug + self.n_action for i in self.model_inputs):
            raise ValueError(f"model_inputs {self.model_inputs} must index the {n_aug + self.n_action} entries")
        if self.cost_map.shape[1] != n_aug:
            raise ValueError(f"cost_map has {self.cost_map.shape[1]} columns, expected {n_aug}")
        if not self.cost_width > 0:
            raise ValueError(f"cost_width must be > 0, got {self.cost_width}")

    @functools.cached_property
    def tensors(self) -> dict[str, Tensor]:
        """angle_map, cost_map, cost_offset and cost_target as torch tensors, built once (the
        propagation reads them at every step of every evaluation)."""
        return {k: torch.tensor(getattr(self, k), dtype=DTYPE)
                for k in ("angle_map", "cost_map", "cost_offset", "cost_target")}

    @property
    def n_aug(self) -> int:
        return self.n_state + 2 * len(self.angle_map)

    def augment(self, s: np.ndarray) -> np.ndarray:
        """y = (s, sin b, cos b) at points, (n, n_state) -> (n, n_aug)."""
        b = s @ self.angle_map.T
        return np.hstack([s, np.sin(b), np.cos(b)])

    def cost(self, s: np.ndarray) -> np.ndarray:
        """The saturating cost at points, (n, n_state) -> (n,): 1 - exp(-|p - target|^2 / (2 sigma_c^2))."""
        p = self.augment(s) @ self.cost_map.T + self.cost_offset
        return 1.0 - np.exp(-((p - self.cost_target) ** 2).sum(-1) / (2 * self.cost_width**2))

    def model_data(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GP inputs (T, len(model_inputs)) and targets (T, n_state), obs_{t+1} - obs_t, of an episode."""
        y = np.hstack([self.augment(obs[:-1]), actions])
        return y[:, list(self.model_inputs)], obs[1:] - obs[:-1]


class RBFPolicy(nn.Module):
    """a(x) = sum_i beta_i k(x, c_i), beta = (K_cc + sn^2 I)^-1 t (a GP's mean, sf = 1). Shapes:
    centres (n_basis, D), targets (n_basis, U), log_ell (U, D)."""

    def __init__(self, centres: np.ndarray, targets: np.ndarray, ell: np.ndarray, *, noise_sd: float = 0.01) -> None:
        super().__init__()
        self.centres = nn.Parameter(torch.tensor(centres, dtype=DTYPE))
        self.targets = nn.Parameter(torch.tensor(targets, dtype=DTYPE))
        U = self.targets.shape[1]
        log_ell = np.log(np.broadcast_to(ell, (U, centres.shape[1]))).copy()
        self.log_ell = nn.Parameter(torch.tensor(log_ell, dtype=DTYPE))
        self.noise_sd = noise_sd

    def _beta(self) -> Tensor:
        return rbf_weights(self.centres, self.targets, torch.exp(self.log_ell), self.noise_sd)

    def moments(self, m: Tensor, S: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        U = self.targets.shape[1]
        return se_moments(self.centres, self._beta(), torch.exp(self.log_ell), torch.ones(U, dtype=DTYPE), m, S)

    def forward(self, x: Tensor) -> Tensor:
        return rbf_network(x, self.centres, self._beta(), torch.exp(self.log_ell))

    def conditioning(self) -> dict[str, float]:
        """How close the network is to a degenerate one: the smallest distance between two centres
        in length-scales (over the outputs) and the largest |beta|. Two centres nearly on top of
        each other with large opposite weights make J(theta) a narrow valley (its curvature grows
        as the distance shrinks), in which the policy optimiser's line searches fail."""
        with torch.no_grad():
            c = self.centres.unsqueeze(0) / torch.exp(self.log_ell).unsqueeze(1)  # (U, n, D)
            d = torch.cdist(c, c) + torch.diag(torch.full((len(self.centres),), torch.inf, dtype=DTYPE))
            return {"min_centre_distance": float(d.min()), "max_abs_weight": float(self._beta().abs().max())}


class LinearPolicy(nn.Module):
    """a(x) = W x + c. Shapes: W (U, D), c (U,)."""

    def __init__(self, W: np.ndarray, c: np.ndarray) -> None:
        super().__init__()
        self.W = nn.Parameter(torch.tensor(W, dtype=DTYPE))
        self.c = nn.Parameter(torch.tensor(c, dtype=DTYPE))

    def moments(self, m: Tensor, S: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        return linear_moments(self.W, self.c, m, S)

    def forward(self, x: Tensor) -> Tensor:
        return x @ self.W.T + self.c


Policy = RBFPolicy | LinearPolicy
"""A PILCO policy: torch parameters, `moments(m, S)` at Gaussian inputs, and a point forward."""


saturate = sine_saturation
"""u = u_max (9 sin a + sin 3a) / 8, a smooth squashing onto [-u_max, u_max] (paper eq. 8)."""


def augment_moments(layout: Layout, m: Tensor, S: Tensor) -> tuple[Tensor, Tensor]:
    """The Gaussian of y = (s, sin b, cos b), b = angle_map s, at s ~ N(m, S) (exact moments)."""
    if len(layout.angle_map) == 0:
        return m, S
    return append(m, S, *sin_moments(layout.tensors["angle_map"], m, S))


def step_moments(model: Model, policy: Policy, layout: Layout, u_max: Tensor | None, m: Tensor, S: Tensor,
                 aug: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
    """One propagation step (module docstring): (m', S') of the next state from s ~ N(m, S);
    `aug`, this state's `augment_moments` if already computed; u_max None applies the policy's
    output unsaturated (then a linear policy on a linear model propagates exactly)."""
    n = layout.n_state
    my, Sy = aug if aug is not None else augment_moments(layout, m, S)
    pin = list(layout.policy_inputs)
    Ma, Ca, Va = policy.moments(my[pin], Sy[pin][:, pin])
    if u_max is None:
        myu, Syu = append(my, Sy, Ma, Ca, Sy[:, pin] @ Va)
    else:
        myu, Syu = _saturated(my, Sy, Ma, Ca, Sy[:, pin] @ Va, u_max)
    gin = list(layout.model_inputs)
    Md, Cd, Vd = model.moments(myu[gin], Syu[gin][:, gin])
    Csd = Syu[:n, gin] @ Vd
    S_next = S + Cd + Csd + Csd.T
    return m + Md, 0.5 * (S_next + S_next.T)


def _saturated(my: Tensor, Sy: Tensor, Ma: Tensor, Ca: Tensor, Cya: Tensor, u_max: Tensor) -> tuple[Tensor, Tensor]:
    """The joint of (y, u), u = u_max (9 sin a + sin 3a) / 8, from a's moments and cov[y, a]."""
    U, na = len(Ma), len(my)
    mya, Sya = append(my, Sy, Ma, Ca, Cya)
    Tb = torch.zeros(2 * U, na + U, dtype=DTYPE)
    Tb[:U, na:] = torch.eye(U, dtype=DTYPE)
    Tb[U:, na:] = 3 * torch.eye(U, dtype=DTYPE)
    Mb, Cb, Xb = sin_moments(Tb, mya, Sya)
    Lsat = torch.zeros(U, 4 * U, dtype=DTYPE)
    Lsat[:, :U] = torch.diag(u_max * 9 / 8)
    Lsat[:, U:2 * U] = torch.diag(u_max / 8)
    return append(my, Sy, Lsat @ Mb, Lsat @ Cb @ Lsat.T, (Xb @ Lsat.T)[:na])


def predict(model: Model, policy: Policy, layout: Layout, u_max: Tensor | None, m0: Tensor, S0: Tensor,
            horizon: int) -> tuple[Tensor, list[Tensor], list[Tensor]]:
    """Expected costs E[c(s_t)], t = 1..H (H,), and the predicted means and covariances s_0..s_H."""
    P, p0, target = (layout.tensors[k] for k in ("cost_map", "cost_offset", "cost_target"))
    m, S = m0, S0
    aug = augment_moments(layout, m, S)
    ms, Ss, costs = [m0], [S0], []
    for _ in range(horizon):
        m, S = step_moments(model, policy, layout, u_max, m, S, aug)
        aug = augment_moments(layout, m, S)
        costs.append(saturating_cost(P, p0, target, layout.cost_width, *aug))
        ms.append(m)
        Ss.append(S)
    return torch.stack(costs), ms, Ss


def _flat(policy: nn.Module) -> np.ndarray:
    return parameters_to_vector(policy.parameters()).detach().numpy().copy()


def _assign(policy: nn.Module, theta: np.ndarray) -> None:
    with torch.no_grad():
        vector_to_parameters(torch.tensor(theta, dtype=DTYPE), policy.parameters())


def optimise_policy(model: Model, policy: Policy, layout: Layout, u_max: np.ndarray, m0: np.ndarray,
                    S0: np.ndarray, horizon: int, *, max_iters: int = 150) -> dict[str, Any]:
    """Minimise J = sum_t E[c(s_t)] over the policy's parameters with L-BFGS-B (in place).
    Returns {"J0", "J", "iterations", "evaluations", "message"}."""
    um, m, S = (torch.tensor(v, dtype=DTYPE) for v in (u_max, m0, S0))
    state: dict[str, Any] = {"evaluations": 0, "best": (np.inf, _flat(policy))}

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        _assign(policy, theta)
        policy.zero_grad()
        J = predict(model, policy, layout, um, m, S, horizon)[0].sum()
        state["evaluations"] += 1
        if not torch.isfinite(J):
            return 1e10, np.zeros_like(theta)
        J.backward()
        g = torch.cat([p.grad.reshape(-1) for p in policy.parameters()]).numpy().astype(np.float64)  # type: ignore[union-attr]
        J_ = float(J.detach())
        if J_ < state["best"][0]:
            state["best"] = (J_, theta.copy())
        return J_, g

    theta0 = _flat(policy)
    with torch_threads(1):  # the propagation is thousands of small ops: threads only add overhead
        J0 = objective(theta0)[0]
        res = scipy.optimize.minimize(objective, theta0, jac=True, method="L-BFGS-B", options={"maxiter": max_iters})
    _assign(policy, state["best"][1])  # L-BFGS-B's last iterate can be a failed line search's
    return {"J0": J0, "J": state["best"][0], "iterations": int(res.nit), "evaluations": state["evaluations"],
            "message": str(res.message)}


@dataclass(frozen=True)
class Task:
    """What PILCO needs of a system: its layout, the start distribution, the action bounds, and a way
    to run one real episode."""

    layout: Layout
    horizon: int
    dt: float
    m0: np.ndarray
    """Mean of s_0, (n_state,)."""
    S0: np.ndarray
    """Covariance of s_0, (n_state, n_state)."""
    u_max: np.ndarray
    """Action bounds, (n_action,)."""
    policy_ell: np.ndarray
    """Initial RBF length-scales, (len(policy_inputs),)."""
    run: Callable[[Callable[[np.ndarray, int], np.ndarray], np.random.Generator], Episode]
    """run(controller(obs, t) -> action, rng) -> one episode on the real system."""
    obs_inputs: tuple[int, ...] | None = None
    """Where the policy's inputs (`layout.policy_inputs`, in order) sit in the observation of the
    system's gymnasium env (`TASKS`), if it has one (`export_policy` acts in it)."""


def cartpole_task(system: CartPole | None = None) -> Task:
    """The cart-pole swing-up as a PILCO task (the toolbox's indices: the GP and the policy see
    (x, dx, dtheta, sin theta, cos theta), the model also the force; the cost's point is the tip)."""
    sys_ = system or CartPole()
    L = sys_.length
    layout = Layout(
        n_state=4, n_action=1, angle_map=np.array([[0.0, 0.0, 1.0, 0.0]]),
        policy_inputs=(0, 1, 3, 4, 5), model_inputs=(0, 1, 3, 4, 5, 6),
        cost_map=np.array([[1.0, 0, 0, 0, L, 0], [0, 0, 0, 0, 0, -L]]), cost_offset=np.zeros(2),
        cost_target=np.array([0.0, L]), cost_width=sys_.cost_width)
    return Task(layout, sys_.horizon, sys_.dt, sys_.init_mean, sys_.init_std**2 * np.eye(4),
                np.array([sys_.max_force]), np.array([1.0, 1.0, 1.0, 0.7, 0.7]),
                lambda controller, rng: run_episode(sys_, controller, rng),
                obs_inputs=(0, 1, 4, 2, 3))  # psuite/CartPoleSwingUp-v0 observes (x, dx, sin th, cos th, dth)


def arm_reach_task(target: np.ndarray, *, robot: str = "planar2", cost_width: float = 0.1) -> Task:
    """Reaching one fixed target (a Cartesian position, (3,)) with a planar arm of
    `psuite/ArmReach-v0`, simulated in MuJoCo: the state (q, v), actions the env's normalised
    torques (u_max 1), starts the env's (q_home + U(-spread, spread), v = 0; their Gaussian
    moments for the prediction), success the env's (the final distance below the robot's
    success distance). The cost's point is the end effector minus the target, linear in the
    sines and cosines of the absolute link angles b_k = q_1 + ... + q_k: x = sum_k l_k cos b_k,
    z = -sum_k l_k sin b_k (links turning about +y; checked against MuJoCo's kinematics in the
    tests). The GPs and the policy see (q, v) directly; the cost width sigma_c = `cost_width` [m].

    One target per task: PILCO learns one reach at a time, unlike the pipeline's policies that
    take the target as an input."""
    from policysearch.arm.env import ArmReachEnv

    env = ArmReachEnv(robot)
    spec, n = env.robot.spec, env.robot.spec.nq
    if spec.task_axes != (0, 2):
        raise ValueError(f"arm_reach_task needs an arm moving in the x-z plane, not {robot} "
                         f"(task axes {spec.task_axes})")
    lengths = link_lengths(env)
    target3 = np.asarray(target, dtype=np.float64)
    if target3.shape != (3,):
        raise ValueError(f"target must be a Cartesian position of shape (3,), got {target3.shape}")
    angle_map = np.tril(np.ones((n, n))) @ np.hstack([np.eye(n), np.zeros((n, n))])  # b_k = q_1 + .. + q_k
    cost_map = np.zeros((2, 4 * n))
    cost_map[0, 3 * n:] = lengths  # x from the cosines
    cost_map[1, 2 * n:3 * n] = -lengths  # z from the sines
    layout = Layout(n_state=2 * n, n_action=n, angle_map=angle_map, policy_inputs=tuple(range(2 * n)),
                    model_inputs=(*range(2 * n), *range(4 * n, 5 * n)), cost_map=cost_map,
                    cost_offset=np.zeros(2), cost_target=target3[[0, 2]], cost_width=cost_width)
    var_q = spec.q_init_spread**2 / 3  # the variance of U(-spread, spread)
    m0 = np.concatenate([spec.q_home, np.zeros(n)])
    S0 = np.diag(np.concatenate([var_q, np.full(n, 1e-8)]))

    def run(controller: Callable[[np.ndarray, int], np.ndarray], rng: np.random.Generator) -> Episode:
        env.reset(seed=int(rng.integers(2**31)), options={"target": target3})
        states, acts, info = [np.concatenate([env.data.qpos, env.data.qvel])], [], dict[str, Any]()
        for t in range(env.horizon):
            a = np.clip(np.asarray(controller(states[-1], t), dtype=np.float64).reshape(n), -1.0, 1.0)
            _, _, _, _, info = env.step(a)
            acts.append(a)
            states.append(np.concatenate([env.data.qpos, env.data.qvel]))
        S = np.array(states)
        return Episode(S, S, np.array(acts), layout.cost(S[1:]), bool(info["success"]))

    return Task(layout, env.horizon, spec.dt, m0, S0, np.ones(n), np.ones(2 * n), run)


def link_lengths(env: Any) -> np.ndarray:
    """A planar arm's link lengths from MuJoCo: the distance from each joint to the next joint
    (the end-effector site after the last)."""
    import mujoco

    m, d = env.model, env.data
    d.qpos[:] = 0.0
    mujoco.mj_kinematics(m, d)
    joints = [d.xanchor[i].copy() for i in range(m.njnt)]
    points = [*joints[1:], d.site_xpos[env.robot.ee_site_id].copy()]
    return np.array([np.linalg.norm(b - a) for a, b in zip(joints, points, strict=True)])


TASKS: dict[str, Callable[..., Task]] = {
    "psuite/CartPoleSwingUp-v0": lambda **kwargs: cartpole_task(CartPole(**kwargs)),
}
"""Gymnasium id -> the PILCO task of the same system, built from the env's keywords."""


@dataclass(frozen=True)
class PILCOConfig:
    """Defaults: the PILCO toolbox's cart-pole settings (code read, `settings_cp.m`)."""

    n_basis: int = 10
    """RBF policy basis functions (toolbox nc = 10); 0 selects the linear policy."""
    policy_noise_sd: float = 0.01
    """The RBF network's noise sd sn in beta = (K_cc + sn^2 I)^-1 t (toolbox 0.01): it bounds how
    far two close centres can amplify their targets (`RBFPolicy.conditioning`)."""
    policy_restarts: int = 0
    """Extra policy optimisations per trial, each from a fresh `initial_policy` (the toolbox has
    none: 0); of these and the warm-started one, the trial keeps the policy of lowest predicted J.
    Their draws come from a stream of their own, so a run whose restarts never win equals the run
    without them."""
    max_trials: int = 15
    """Learned episodes at most (toolbox N = 15)."""
    random_trials: int = 1
    """Episodes with uniformly random actions before the first model (toolbox J = 1)."""
    policy_iters: int = 150
    """L-BFGS-B iterations per policy optimisation (toolbox opt.length = 150 line searches)."""
    gp_iters: int = 300
    """L-BFGS-B iterations per GP fit (toolbox trainOpt = 300)."""
    stop_on_success: bool = True
    """Stop after the first learned episode that succeeds on the real system."""

    def __post_init__(self) -> None:
        if self.policy_restarts < 0:
            raise ValueError(f"PILCOConfig.policy_restarts must be >= 0, got {self.policy_restarts}")
        if self.policy_restarts and self.n_basis == 0:
            raise ValueError("PILCOConfig.policy_restarts needs the RBF policy: the linear one always starts at zero")
        for name in ("max_trials", "random_trials", "policy_iters", "gp_iters"):
            if getattr(self, name) < 1:
                raise ValueError(f"PILCOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.n_basis < 0:
            raise ValueError(f"PILCOConfig.n_basis must be >= 0, got {self.n_basis}")
        if not self.policy_noise_sd > 0:
            raise ValueError(f"PILCOConfig.policy_noise_sd must be > 0, got {self.policy_noise_sd}")


@dataclass
class PILCOResult:
    policy: Policy
    model: SEGP | None
    episodes: list[Episode] = field(default_factory=list)
    """Every episode on the real system, the random ones first."""
    records: list[dict[str, Any]] = field(default_factory=list)
    """Per learned episode: trial, interaction_s, cost, success, J_predicted, predicted_costs,
    optimiser (`optimise_policy`'s summary of the kept optimisation, with "chosen": 0 for the
    warm start, k for restart k, and "runs": every optimisation's summary, the warm start first),
    n_data, policy (`RBFPolicy.conditioning`; empty for the linear policy), seconds."""

    @property
    def solved_at(self) -> float:
        """Interaction time [s] up to and including the first successful learned episode (inf if none)."""
        return next((r["interaction_s"] for r in self.records if r["success"]), float("inf"))

    def controller(self, task: Task) -> Callable[[np.ndarray, int], np.ndarray]:
        return make_controller(self.policy, task)


def make_controller(policy: Policy, task: Task) -> Callable[[np.ndarray, int], np.ndarray]:
    """The policy on the real system: observation -> augmented inputs -> saturated action."""
    lay = task.layout

    def act(obs: np.ndarray, t: int) -> np.ndarray:
        y = lay.augment(np.asarray(obs, dtype=np.float64)[None])[:, list(lay.policy_inputs)]
        with torch.no_grad():
            a = policy(torch.tensor(y, dtype=DTYPE)).numpy()[0]
        return np.asarray(saturate(a, task.u_max))

    return act


def export_policy(policy: Policy, task: Task, obs_dim: int) -> RBFNetworkPolicy:
    """The RBF policy as a `policysearch.policies.RBFNetworkPolicy` acting on the observations
    (obs_dim of them) of the task's gymnasium env: saved with `save_policy`, evaluated by `psuite eval`."""
    if not isinstance(policy, RBFPolicy):
        raise TypeError(f"only the RBF policy is exported, not a {type(policy).__name__} (use n_basis >= 1)")
    if task.obs_inputs is None:
        raise ValueError("this task names no env observation for the policy's inputs (Task.obs_inputs)")
    out = RBFNetworkPolicy(obs_dim, task.layout.n_action, n_basis=len(policy.centres), inputs=task.obs_inputs,
                           u_max=[float(u) for u in task.u_max], noise_sd=policy.noise_sd)
    with torch.no_grad():
        for name in ("centres", "targets", "log_ell"):
            getattr(out, name).copy_(getattr(policy, name))
    return out


def initial_policy(task: Task, n_basis: int, rng: np.random.Generator, *,
                   noise_sd: float = PILCOConfig.policy_noise_sd) -> Policy:
    """The toolbox's start: centres drawn from the augmented start distribution, targets 0.1 N(0, 1)
    (a nearly zero policy); the linear policy starts at zero."""
    lay = task.layout
    pin = list(lay.policy_inputs)
    if n_basis == 0:
        return LinearPolicy(np.zeros((lay.n_action, len(pin))), np.zeros(lay.n_action))
    my, Sy = augment_moments(lay, torch.tensor(task.m0, dtype=DTYPE), torch.tensor(task.S0, dtype=DTYPE))
    mean, cov = my.numpy()[pin], Sy.numpy()[np.ix_(pin, pin)]
    centres = rng.multivariate_normal(mean, cov + 1e-12 * np.eye(len(pin)), size=n_basis)
    return RBFPolicy(centres, 0.1 * rng.standard_normal((n_basis, lay.n_action)), task.policy_ell, noise_sd=noise_sd)


def train(task: Task, config: PILCOConfig, *, rng: np.random.Generator,
          callback: Callable[[dict[str, Any], PILCOResult], bool | None] | None = None) -> PILCOResult:
    """PILCO from scratch (module docstring). `callback(record, result)` after each learned
    episode; returning True stops early. Torch runs on one thread throughout (GP fits and
    propagations are many small ops)."""
    with torch_threads(1):
        return _train(task, config, rng, callback)


def _train(task: Task, config: PILCOConfig, rng: np.random.Generator,
           callback: Callable[[dict[str, Any], PILCOResult], bool | None] | None) -> PILCOResult:
    lay = task.layout
    policy = initial_policy(task, config.n_basis, rng, noise_sd=config.policy_noise_sd)
    result = PILCOResult(policy, None)
    restart_rng = rng.spawn(1)[0]  # spawning leaves rng's own stream untouched

    def random_controller(obs: np.ndarray, t: int) -> np.ndarray:
        return rng.uniform(-task.u_max, task.u_max)

    for _ in range(config.random_trials):
        result.episodes.append(task.run(random_controller, rng))
    for trial in range(1, config.max_trials + 1):
        t0 = time.perf_counter()
        data = [lay.model_data(ep.obs, ep.actions) for ep in result.episodes]
        model = fit_segp(np.vstack([d[0] for d in data]), np.vstack([d[1] for d in data]), max_iters=config.gp_iters)
        runs = [optimise_policy(model, policy, lay, task.u_max, task.m0, task.S0, task.horizon,
                                max_iters=config.policy_iters)]
        chosen = 0
        for k in range(1, config.policy_restarts + 1):
            fresh = initial_policy(task, config.n_basis, restart_rng, noise_sd=config.policy_noise_sd)
            runs.append(optimise_policy(model, fresh, lay, task.u_max, task.m0, task.S0, task.horizon,
                                        max_iters=config.policy_iters))
            if runs[k]["J"] < runs[chosen]["J"]:
                chosen = k
                policy.load_state_dict(fresh.state_dict())
        opt = runs[chosen] | {"chosen": chosen, "runs": runs}
        with torch.no_grad():
            pred = predict(model, policy, lay, torch.tensor(task.u_max, dtype=DTYPE),
                           torch.tensor(task.m0, dtype=DTYPE), torch.tensor(task.S0, dtype=DTYPE), task.horizon)[0]
        ep = task.run(make_controller(policy, task), rng)
        result.episodes.append(ep)
        result.model = model
        record = {"trial": trial, "interaction_s": len(result.episodes) * task.horizon * task.dt,
                  "cost": float(ep.costs.sum()), "success": ep.success, "J_predicted": float(pred.sum()),
                  "predicted_costs": pred.numpy().tolist(), "optimiser": opt, "n_data": len(model.X),
                  "policy": policy.conditioning() if isinstance(policy, RBFPolicy) else {},
                  "seconds": time.perf_counter() - t0}
        result.records.append(record)
        stop = callback(record, result) if callback else None
        if stop or (config.stop_on_success and ep.success):
            break
    return result
