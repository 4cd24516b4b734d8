"""Guided policy search under unknown dynamics (Levine & Abbeel 2014) on the peg task: the local
controllers improve on linear-Gaussian dynamics fitted to their own MuJoCo samples, never on the
planning model.

The state is the peg env's observation x = [q, v, p - p*, dp/dt] (26; Markov given the hole,
which is fixed per condition), the action the normalised torque a in [-1, 1]^7. Per iteration
and condition:

    1. sample     N episodes of the local controller p_i(a | x_t) = N(K_t x + k_t, S_t)     `sample_peg`
    2. dynamics   x_t+1 ~ N(Fx x + Fu a + f, Sd) per step, fitted to the N samples with a
                  prior from the condition's last `prior_trajectories` trajectories:
                  a Gaussian mixture (`GMMPrior`, the paper's) or one pooled Gaussian    `fit_dynamics`
    3. cost       the peg cost quadratised at the samples' mean, Hessians made PSD        `quadratise_peg_cost`
    4. C-step     p_i <- argmin E_p[l] s.t. E_p[KL(p || p_i^old)] <= eps (the paper's
                  trust region: KL to the previous controller; max-entropy covariances);
                  a step that meets the bound at no eta is not taken                     `kl_constrained_step`
    5. step size  eps_i <- eps_i * `step_multiplier`(predicted, actual improvement), the
                  improvements measured on the fitted models of consecutive iterations

Every simulator step is counted (`PegIteration.env_steps`). The start "from scratch" is a PD
controller holding the start posture (`hold_controller`), nothing of the task in it; the start
from the planning model's plan is its path's computed-torque law, linearised (`plan_controller`).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from policysearch.arm.peg import OUTCOMES, PegCost, PegInsertionEnv, approach_path, tracking_law
from policysearch.data import Dataset, DatasetMeta, Trajectory
from policysearch.gps.linear_gaussian import (
    GMMPrior,
    LinearGaussianController,
    LinearGaussianDynamics,
    PooledPrior,
    QuadraticCost,
    expected_cost,
    fit_dynamics,
    forward,
    kl_constrained_step,
)
from policysearch.gps.mdgps import (
    Samples,
    bounded_step,
    check_weight_decay,
    linearise_policy,
    s_step,
    s_step_data,
    step_multiplier,
)
from policysearch.policies import MLPGaussianPolicy
from trajopt.costs import psd_projection

PRIORS = ("gmm", "pooled")
TIMED = ("sample", "dynamics", "cost", "policy_linearisation", "c_step", "s_step")
"""The phases `PegIteration.extras["seconds_<phase>"]` times (the GMM prior's fit counts as dynamics)."""


@dataclass(frozen=True)
class PegGPSConfig:
    n_iterations: int = 15
    samples_per_condition: int = 5
    """The GPS code's peg example: 5."""
    kl_step: float = 1.0
    """Initial KL bound per time step (nats); the C-step's epsilon is kl_step * T * multiplier."""
    step_adaptation: bool = True
    step_bounds: tuple[float, float] = (0.01, 10.0)
    """Bounds of the multiplier (the GPS code's min_step_mult, max_step_mult)."""
    prior: str = "gmm"
    """gmm (Levine & Abbeel 2014) | pooled (one Gaussian over the pool)."""
    prior_trajectories: int = 20
    """Trajectories per condition the prior is fitted to, the latest (the GPS code's max_samples)."""
    prior_strength: float = 1.0
    """The dynamics prior's weight per step, in d = 59 samples (`fit_dynamics`; 1: 59, twelve times
    the 5 samples; the GPS code's is about one, 1 / 59)."""
    gmm_warm_start: bool = False
    """Start each GMM prior's EM from the condition's last mixture when it has as many modes, as
    the GPS code's GMM does (several times faster). Off by default: on the peg from scratch the
    warm-started priors led the local controllers to worse local optima (measured on the
    training holes); off, each fit starts from k-means++."""
    init_std: float = 0.02
    """Std of the initial controllers' actions (normalised units: 1.7 N m on joints 1-4, 0.24 on 5-7)."""
    init_omega: float = 8.0
    """Bandwidth (rad/s) of the initial PD hold, critically damped (`hold_controller`)."""
    bounded: bool = False
    """Control-limited C-step (box QP about the samples' mean, `box_lqr_backward`), as the reaching
    GPS; off: the paper's unconstrained LQR, the simulator clipping the actions."""
    accept: bool = field(default=False, metadata={"added_later": False})  # `reproduce.settings.ADDED_LATER`
    """A trust region's acceptance test on the samples (the suite's addition: neither paper nor the
    GPS code has it): an iteration whose samples cost more on average than those of the last
    accepted iterate rejects the step that made them. The rejected controller (the earlier GPS:
    per hole) or the whole policy (MDGPS) goes back to that iterate, and its C-step is taken again
    on that iterate's models and samples, at the multiplier step 5 set from the rejected step's
    improvement and at most half the rejected step's, so a step that jammed the peg where the
    fitted dynamics saw no jam is undone and retried smaller. No extra samples. Off: every step
    is kept, as in the papers."""
    final_hold: int = field(default=0, metadata={"added_later": 0})  # `reproduce.settings.ADDED_LATER`
    """After each C-step, the new controllers' last `final_hold` steps take the gains of the step
    before them (`held_gains`; the suite's addition, in neither paper nor the GPS code). At contact
    the fitted dynamics do not show what the last actions do (`PegTrajectoryGPS.planned_against_simulated`):
    MuJoCo lifts the peg off the bottom in the last two steps where the model predicts the lift
    whatever those actions are. The KL reported is the C-step's, before the hold. 0 (off, the
    default): with 2 MDGPS from scratch did worse on the validation holes (`reproduce.gps_peg.CHOICES`)."""

    def __post_init__(self) -> None:
        if self.prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {self.prior!r}")
        if self.n_iterations < 1 or self.samples_per_condition < 2 or self.kl_step <= 0 or self.init_std <= 0:
            raise ValueError(f"bad PegGPSConfig: {self}")
        if self.prior_trajectories < self.samples_per_condition:
            raise ValueError("prior_trajectories must be at least samples_per_condition")
        if self.final_hold < 0:
            raise ValueError(f"final_hold must be a step count (>= 0), got {self.final_hold}")


@dataclass(frozen=True)
class PegSamples(Samples):
    """`Samples` with obs = X (the observation is the state), the env's rewards (M, n, T) and per
    episode its success (M, n)."""

    rewards: np.ndarray
    success: np.ndarray

    @property
    def costs(self) -> np.ndarray:
        """Episode costs (M, n): minus the returns."""
        return -self.rewards.sum(axis=-1)

    def dataset(self, holes: np.ndarray) -> Dataset:
        """The episodes as a `Dataset` (condition-major), observations with the time left appended
        (`with_time`, the global policy's input), each episode's hole in its episode_info."""
        T = self.A.shape[2]
        obs = with_time(self.X, T)
        trajs = [Trajectory(obs=obs[i, j], acts=self.A[i, j], rews=self.rewards[i, j],
                            episode_info={"hole": np.asarray(holes[i]), "success": bool(self.success[i, j])})
                 for i in range(self.A.shape[0]) for j in range(self.A.shape[1])]
        return Dataset(tuple(trajs), DatasetMeta(env_id="psuite/PegInsertion-v0", source="rollout"))


def _where(mask: np.ndarray, a: PegSamples, b: PegSamples) -> PegSamples:
    """Per condition, `a`'s episodes where `mask` (M,) holds, else `b`'s."""
    def pick(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.where(mask.reshape(-1, *[1] * (y.ndim - 1)), x, y)

    return PegSamples(**{f.name: pick(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(b)})


Actor = Callable[[int, np.ndarray, int], np.ndarray]
"""actor(condition, x (nx,), t) -> action (nu,)."""


def sample_peg(env: PegInsertionEnv, holes: np.ndarray, actor: Actor, n: int, rng: np.random.Generator) -> PegSamples:
    """Step 1: n episodes per hole of `actor`, each from the env's start distribution (seeded from
    `rng`); actions clipped to [-1, 1] as the env executes them."""
    M, T, nu, nx = len(holes), env.horizon, env.task.robot.spec.nq, env.task.obs_dim
    X, A, R = np.empty((M, n, T + 1, nx)), np.empty((M, n, T, nu)), np.empty((M, n, T))
    success = np.empty((M, n), dtype=bool)
    for i, hole in enumerate(holes):
        for j in range(n):
            x, _ = env.reset(seed=int(rng.integers(2**31)), options={"hole": hole})
            X[i, j, 0] = x
            for t in range(T):
                a = np.clip(actor(i, x, t), -1.0, 1.0)
                x, R[i, j, t], _, _, info = env.step(a)
                X[i, j, t + 1], A[i, j, t] = x, a
            success[i, j] = info["success"]
    return PegSamples(X, A, X, R, success)


def evaluate_actor(env: PegInsertionEnv, holes: np.ndarray, actor: Actor, n: int, seed: int) -> np.ndarray:
    """Success (len(holes), n) of `actor` from n start states per hole drawn from `seed`."""
    return evaluation_samples(env, holes, actor, n, seed).success


def evaluation_samples(env: PegInsertionEnv, holes: np.ndarray, actor: Actor, n: int, seed: int) -> PegSamples:
    """The episodes `evaluate_actor` scores (n start states per hole drawn from `seed`), for more
    than their success, e.g. how each ended (`outcomes`)."""
    return sample_peg(env, holes, actor, n, np.random.default_rng(seed))


def left_the_bottom(env: PegInsertionEnv, s: PegSamples) -> np.ndarray:
    """(M, n): the episodes whose tip was within the success distance of the hole's bottom at some
    step before the last and not at the last (in, then out)."""
    near = env.task.tip_distance(s.X[:, :, 1:-1]) < env.task.robot.spec.success_distance
    return near.any(axis=-1) & ~s.success


def outcomes(env: PegInsertionEnv, s: PegSamples) -> np.ndarray:
    """How each episode of `s` ended, (M, n) names of `arm.peg.OUTCOMES` (`PegTask.outcome`)."""
    return env.task.outcome(s.X[:, :, -1])


def controller_actor(controllers: list[LinearGaussianController], rng: np.random.Generator, *,
                     deterministic: bool = False) -> Actor:
    """a = K_t x + k_t + chol(S_t) eps, eps from `rng`; `deterministic`: the mean K_t x + k_t."""
    chol = [np.linalg.cholesky(c.cov) for c in controllers]

    def act(i: int, x: np.ndarray, t: int) -> np.ndarray:
        c = controllers[i]
        mean = c.K[t] @ x + c.k[t]
        return mean if deterministic else mean + chol[i][t] @ rng.standard_normal(c.k.shape[1])

    return act


def hold_controller(env: PegInsertionEnv, T: int, omega: float, std: float) -> LinearGaussianController:
    """From scratch: a PD hold of the start posture, tau = M0 (w^2 (q_home - q) - 2 w v), M0 the
    mass matrix at q_home (the one thing it takes from the planning model: joints 1 and 3 are
    nearly aligned at the start, and gains per joint excite their coupled mode, whose inertia is
    small, beyond the 50 ms hold's stability), critically damped at bandwidth w; in normalised
    actions a = tau / tau_max with std `std` on every action. Nothing of the task: it holds the
    start and explores around it."""
    r = env.task.robot
    s = r.spec
    nq, nx = s.nq, env.task.obs_dim
    M = pin.crba(r.pin_model, r.pin_model.createData(), s.q_home)
    M = np.triu(M) + np.triu(M, 1).T
    Kp, Kd = omega**2 * M / s.tau_max[:, None], 2 * omega * M / s.tau_max[:, None]
    K = np.zeros((T, nq, nx))
    K[:, :, :nq], K[:, :, nq : 2 * nq] = -Kp, -Kd
    k = np.repeat((Kp @ s.q_home)[None], T, axis=0)
    return LinearGaussianController(K, k, np.repeat((std**2 * np.eye(nq))[None], T, axis=0))


def plan_controller(env: PegInsertionEnv, path: np.ndarray, std: float, *, kp: float = 100.0,
                    kd: float = 20.0) -> LinearGaussianController:
    """From the planning model's plan: the computed-torque tracking law of a joint path
    (`arm.peg.tracking_law`, linearised at the path) as a linear-Gaussian controller on the state,
    in normalised actions, std `std` on every action."""
    s = env.task.robot.spec
    off, Jq, Jv = tracking_law(env.task, path, kp=kp, kd=kd)
    T, nq = off.shape
    K = np.zeros((T, nq, env.task.obs_dim))
    K[:, :, :nq], K[:, :, nq : 2 * nq] = Jq / s.tau_max[:, None], Jv / s.tau_max[:, None]
    return LinearGaussianController(K, off / s.tau_max, np.repeat((std**2 * np.eye(nq))[None], T, axis=0))


def quadratise_peg_cost(cost: PegCost, xbar: np.ndarray, abar: np.ndarray, nq: int) -> QuadraticCost:
    """Step 3: l_t(x, a) = c(d(x_t)) + w_u / 2 |a_t|^2 for t < T, l_T = c(d(x_T)), with
    c(d) = w_l2 / 2 |d|^2 + w_log log(|d|^2 + alpha) and d = x[2 nq : 2 nq + 6], expanded at
    (xbar (T + 1, nx), abar (T, nu)); the log term's Hessian 2 w_log (I / s - 2 d d' / s^2),
    s = |d|^2 + alpha, is indefinite away from the target, so each Hessian is projected onto the
    PSD cone (eigenvalues clipped at 0). In absolute coordinates, constants making the expansion
    exact at the mean. With axis weights (`PegCost.axis_weights`) d is the weighted offset
    S d (S = `PegCost.scale`), expanded as above and mapped back: gradient S g, Hessian S H S
    (PSD as H is); l_T's distance terms times `PegCost.final_weight`, as the env's last reward."""
    T, nu = abar.shape
    nx = xbar.shape[1]
    n = nx + nu
    sl = slice(2 * nq, 2 * nq + 6)
    S = cost.scale
    d = xbar[:, sl]  # (T + 1, 6)
    dw = d * S
    s = np.sum(dw * dw, axis=1) + cost.alpha
    val = 0.5 * cost.w_l2 * (s - cost.alpha) + cost.w_log * np.log(s)
    grad = (cost.w_l2 * dw + 2 * cost.w_log * dw / s[:, None]) * S
    eye = np.eye(6)
    hess = cost.w_l2 * eye + 2 * cost.w_log * (eye / s[:, None, None] - 2 * np.einsum("ti,tj->tij", dw, dw)
                                               / (s**2)[:, None, None])
    hess = psd_projection(hess) * S[None, :, None] * S[None, None, :]
    val[T], grad[T], hess[T] = cost.final_weight * val[T], cost.final_weight * grad[T], cost.final_weight * hess[T]
    C, c, const = np.zeros((T + 1, n, n)), np.zeros((T + 1, n)), np.zeros(T + 1)
    ix = np.arange(2 * nq, 2 * nq + 6)
    for t in range(T + 1):
        Hd, gd, db = hess[t], grad[t], d[t]
        C[t][np.ix_(ix, ix)] = Hd
        c[t, ix] = gd - Hd @ db
        const[t] = val[t] - gd @ db + 0.5 * db @ Hd @ db
    C[:T, nx:, nx:] = cost.w_u * np.eye(nu)  # w_u / 2 |a|^2 (exact; the clip at |a| = 1 is the bounds')
    return QuadraticCost(C, c, const)


@dataclass
class PegIteration:
    iteration: int
    env_steps: int
    sample_cost: float
    """Mean episode cost of this iteration's samples (before the update)."""
    sample_success: float
    """Fraction of this iteration's samples that ended with the tip within 1 cm of the bottom."""
    kl: float
    """Mean expected KL of the new controllers to the old (its bound: extras["epsilon"])."""
    eta: float
    step_mult: float
    """Median multiplier over conditions after this iteration."""
    modes: float
    """Mean number of prior modes over conditions."""
    wall_time: float
    extras: dict[str, float] = field(default_factory=dict)
    """tip_distance (m, the samples' mean), ends_<outcome> (the share of the samples that ended so,
    `arm.peg.OUTCOMES`), left_bottom (the share that had the tip within the success distance of
    the bottom at some earlier step and not at the last, `left_the_bottom`), epsilon (the mean
    KL bound), rejected (conditions whose C-step met the bound at no eta and kept the reference,
    `mdgps.bounded_step`), seconds_<phase> for the phases in `TIMED`, for `PegGPS` the S-step's
    loss, and with `accept` reverted and accepted_cost (`PegTrajectoryGPS._reverted`)."""


@dataclass
class _Local:
    dyn: LinearGaussianDynamics
    cost: QuadraticCost
    old: LinearGaussianController
    new: LinearGaussianController
    x0: np.ndarray
    x0_cov: np.ndarray


class PegTrajectoryGPS:
    """The local controllers' loop of the module docstring (steps 1-5), the trust region being
    the KL to the previous controller: the trajectory optimisation of Levine & Abbeel 2014 on
    which both GPS variants' C-steps run."""

    def __init__(self, env: PegInsertionEnv, holes: np.ndarray, config: PegGPSConfig, *, seed: int,
                 controllers: list[LinearGaussianController] | None = None) -> None:
        self.env, self.config = env, config
        self.holes = np.atleast_2d(np.asarray(holes, dtype=np.float64))
        for h in self.holes:
            env.task.check_hole(h)
        self.M, self.T = len(self.holes), env.horizon
        self.nq = env.task.robot.spec.nq
        self.rng = np.random.default_rng(seed)
        self.controllers = controllers or [hold_controller(env, self.T, config.init_omega, config.init_std)
                                           for _ in range(self.M)]
        if len(self.controllers) != self.M or any(c.T != self.T for c in self.controllers):
            raise ValueError(f"need {self.M} controllers of horizon {self.T}")
        if config.final_hold >= self.T:
            raise ValueError(f"final_hold must be below the horizon {self.T}, got {config.final_hold}")
        self.mult = np.ones(self.M)
        self.pools: list[list[np.ndarray]] = [[] for _ in range(self.M)]
        self.priors: list[GMMPrior | None] = [None] * self.M
        """Each condition's last GMM prior (the next fit's warm start)."""
        self.previous: list[_Local] | None = None
        self.history: list[PegIteration] = []
        self._accepted: tuple[PegSamples, list[_Local], np.ndarray] | None = None
        """The last accepted iterate's samples, local models and mean cost per condition (`accept`)."""
        self._step_mult = self.mult.copy()
        """The multipliers of the last C-steps taken."""

    def _prior(self, i: int, Y: np.ndarray) -> GMMPrior | PooledPrior:
        self.pools[i] = (self.pools[i] + list(Y))[-self.config.prior_trajectories :]
        pooled = np.concatenate(self.pools[i])
        if self.config.prior == "gmm":
            warm = self.priors[i] if self.config.gmm_warm_start else None
            gmm = GMMPrior.fit(pooled, seed=int(self.rng.integers(2**31)), warm=warm)
            self.priors[i] = gmm
            return gmm
        return PooledPrior.fit(pooled)

    def _adapt(self, local: list[_Local], nx: int) -> None:
        """Step 5: each condition's multiplier from the improvement its last C-step predicted
        (under last iteration's models: the reference's expected cost minus the new controller's)
        against the one realised (the reference then, under last iteration's models, minus this
        iteration's reference under this iteration's models)."""
        if not self.config.step_adaptation or self.previous is None:
            return
        for i, (p, c) in enumerate(zip(self.previous, local, strict=True)):
            before = expected_cost(p.cost, forward(p.dyn, p.old, p.x0, p.x0_cov), nx)
            predicted = before - expected_cost(p.cost, forward(p.dyn, p.new, p.x0, p.x0_cov), nx)
            actual = before - expected_cost(c.cost, forward(c.dyn, c.old, c.x0, c.x0_cov), nx)
            self.mult[i] = np.clip(self.mult[i] * step_multiplier(predicted, actual), *self.config.step_bounds)

    def _accept(self, s: PegSamples, local: list[_Local], *,
                whole: bool) -> tuple[PegSamples, list[_Local], np.ndarray]:
        """The acceptance test (`PegGPSConfig.accept`), after step 5 set the multipliers from the
        step that made `s`: a condition whose samples cost more on average than the last accepted
        iterate's is rejected (with `whole`, the global policy's step, every condition when their
        mean does); its multiplier is at most half the one of the rejected step, and its C-step is
        taken again on the accepted iterate's samples and models. Returns the samples and models
        this iteration's steps use, which become the accepted iterate, and the rejected mask."""
        cost = s.costs.mean(axis=1)
        reject = np.zeros(self.M, dtype=bool)
        if not self.config.accept:
            return s, local, reject
        if self._accepted is not None:
            s_acc, local_acc, cost_acc = self._accepted
            reject = np.full(self.M, cost.mean() > cost_acc.mean()) if whole else cost > cost_acc
            if reject.any():
                s = _where(reject, s_acc, s)
                local = [a if r else n for n, a, r in zip(local, local_acc, reject, strict=True)]
                cost = np.where(reject, cost_acc, cost)
                lo, hi = self.config.step_bounds
                self.mult[reject] = np.clip(np.minimum(self.mult[reject], 0.5 * self._step_mult[reject]), lo, hi)
        self._accepted = (s, local, cost)
        return s, local, reject

    def _fit_local(self, s: PegSamples, references: list[LinearGaussianController],
                   timing: dict[str, float]) -> tuple[list[_Local], list[int]]:
        """Steps 2-3 per condition: the prior over the condition's pool, the dynamics fit, the cost
        expansion at the samples' mean, the C-step's start Gaussian; `references` become each
        local model's `old` (the C-step's KL reference)."""
        cfg, nx = self.config, s.X.shape[-1]
        xbars, abars = s.means()
        local, modes = [], []
        for i in range(self.M):
            X, A = s.X[i], s.A[i]
            t0 = time.perf_counter()
            prior = self._prior(i, np.concatenate([X[:, :-1], A, X[:, 1:]], axis=2))
            modes.append(prior.n_modes if isinstance(prior, GMMPrior) else 1)
            dyn = fit_dynamics(X, A, prior=prior, prior_strength=cfg.prior_strength)  # 2
            t1 = time.perf_counter()
            cost = quadratise_peg_cost(self.env.task.cost, xbars[i], abars[i], self.nq)  # 3
            timing["dynamics"] += t1 - t0
            timing["cost"] += time.perf_counter() - t1
            x0, x0_cov = X[:, 0].mean(axis=0), np.cov(X[:, 0], rowvar=False) + 1e-6 * np.eye(nx)
            local.append(_Local(dyn, cost, references[i], references[i], x0, x0_cov))
        return local, modes

    def _c_steps(self, s: PegSamples, local: list[_Local], timing: dict[str, float]) -> dict[str, list[float]]:
        """Step 4 per condition (after step 5 set the multipliers): the KL-bounded update of each
        local model's `new` controller; the controllers become the new ones."""
        cfg, t0 = self.config, time.perf_counter()
        xbars, abars = s.means()
        out: dict[str, list[float]] = {"kl": [], "eta": [], "epsilon": [], "rejected": []}
        for i, loc in enumerate(local):
            eps = cfg.kl_step * self.T * self.mult[i]
            bounds = (-np.ones(self.nq), np.ones(self.nq)) if cfg.bounded else None
            step = kl_constrained_step(loc.dyn, loc.cost, loc.old, eps, loc.x0, loc.x0_cov, bounds=bounds,
                                       nominal=(xbars[i], abars[i]) if cfg.bounded else None)
            loc.new, kl, taken = bounded_step(step, loc.old, eps)
            loc.new = held_gains(loc.new, cfg.final_hold)
            out["kl"].append(kl)
            out["eta"].append(step.eta)
            out["epsilon"].append(eps)
            out["rejected"].append(float(not taken))
        self.controllers = [loc.new for loc in local]
        self.previous = local
        self._step_mult = self.mult.copy()
        timing["c_step"] += time.perf_counter() - t0
        return out

    def _record(self, it: int, steps: int, s: PegSamples, steps_out: dict[str, list[float]], modes: list[int],
                t0: float, timing: dict[str, float], **extras: float) -> PegIteration:
        tip = np.linalg.norm(s.X[:, :, -1, 2 * self.nq : 2 * self.nq + 3], axis=-1)
        ends = outcomes(self.env, s)
        left = left_the_bottom(self.env, s)
        rec = PegIteration(it, steps, float(s.costs.mean()), float(s.success.mean()), float(np.mean(steps_out["kl"])),
                           float(np.median(steps_out["eta"])), float(np.median(self.mult)), float(np.mean(modes)),
                           time.perf_counter() - t0,
                           {"tip_distance": float(np.mean(tip)), "epsilon": float(np.mean(steps_out["epsilon"])),
                            "rejected": float(np.sum(steps_out["rejected"])),
                            **{f"ends_{o}": float(np.mean(ends == o)) for o in OUTCOMES},
                            "left_bottom": float(np.mean(left)),
                            **{f"seconds_{k}": v for k, v in timing.items()}, **extras})
        self.history.append(rec)
        return rec

    def iteration(self, it: int) -> PegIteration:
        t0 = time.perf_counter()
        timing = dict.fromkeys(TIMED, 0.0)
        s = sample_peg(self.env, self.holes, controller_actor(self.controllers, self.rng),
                       self.config.samples_per_condition, self.rng)  # 1
        timing["sample"] = time.perf_counter() - t0
        local, modes = self._fit_local(s, self.controllers, timing)
        self._adapt(local, s.X.shape[-1])  # 5, from the last iteration's models
        used, local, reject = self._accept(s, local, whole=False)
        out = self._c_steps(used, local, timing)
        return self._record(it, s.n_steps, s, out, modes, t0, timing, **self._reverted(reject))

    def _reverted(self, reject: np.ndarray) -> dict[str, float]:
        """With `accept` only, the record's `reverted` (conditions whose step the acceptance test
        rejected) and `accepted_cost` (the accepted iterate's mean episode cost) extras."""
        if not self.config.accept or self._accepted is None:
            return {}
        return {"reverted": float(reject.sum()), "accepted_cost": float(self._accepted[2].mean())}

    def train(self, callback: Callable[[PegIteration], None] | None = None) -> list[PegIteration]:
        for it in range(self.config.n_iterations):
            rec = self.iteration(it)
            if callback is not None:
                callback(rec)
        return self.history

    def evaluate_controllers(self, n: int, seed: int) -> np.ndarray:
        """Success (M, n) of the local controllers' means, each on its own training hole, from n
        start states per hole drawn from `seed`: what the C-steps alone achieve, before any policy
        fits them (a diagnostic, its episodes read by no method)."""
        actor = controller_actor(self.controllers, np.random.default_rng(seed), deterministic=True)
        return evaluate_actor(self.env, self.holes, actor, n, seed)

    def planned_against_simulated(self, n: int, seed: int, *, hold: int = 0) -> PlanCheck:
        """After an iteration, what its C-steps planned against what MuJoCo does (a diagnostic, its
        episodes read by no method): each new controller's mean forward through the dynamics
        fitted to that iteration's samples from their start Gaussian, and run in MuJoCo from n
        start states per hole drawn from `seed`. With `hold` > 0 the controllers' last `hold`
        steps take the gains of the step before them, in both: a probe of what those steps'
        actions do, and of whether the fitted model sees it."""
        if self.previous is None:
            raise ValueError("planned_against_simulated needs an iteration's C-step first (train or iteration)")
        ctrls = [held_gains(loc.new, hold) for loc in self.previous]
        planned = [forward(loc.dyn, c, loc.x0, loc.x0_cov) for loc, c in zip(self.previous, ctrls, strict=True)]
        s = evaluation_samples(self.env, self.holes, controller_actor(ctrls, np.random.default_rng(seed),
                                                                      deterministic=True), n, seed)
        task = self.env.task
        return PlanCheck(
            planned_height=np.stack([task.offsets(m.x_mean)[:, 2] for m in planned]),
            simulated_height=task.offsets(s.X)[..., 2],
            planned_cost=np.array([_path_cost(task.cost, task.offsets(m.x_mean[1:]), m.u_mean) for m in planned]),
            simulated_cost=s.costs.mean(axis=1), ends=outcomes(self.env, s))


def _path_cost(cost: PegCost, d: np.ndarray, a: np.ndarray) -> float:
    """The env's episode cost of offsets d (T, 6) after actions a (T, nu), the last step's as final."""
    return float(cost(d[:-1], a[:-1]).sum() + cost(d[-1], a[-1], final=True))


def held_gains(c: LinearGaussianController, hold: int) -> LinearGaussianController:
    """`c` with its last `hold` steps' gains (K, k) those of step T - hold - 1 (hold 0: `c`)."""
    if not 0 <= hold < c.T:
        raise ValueError(f"hold must be a step count in [0, {c.T - 1}], got {hold}")
    if hold == 0:
        return c
    K, k = c.K.copy(), c.k.copy()
    K[-hold:], k[-hold:] = K[-hold - 1], k[-hold - 1]
    return dataclasses.replace(c, K=K, k=k)


@dataclass(frozen=True)
class PlanCheck:
    """`PegTrajectoryGPS.planned_against_simulated`: the tip's height above the hole's bottom (m)."""

    planned_height: np.ndarray
    """(M, T + 1): the controller's mean on the fitted dynamics (what the C-step planned with)."""
    simulated_height: np.ndarray
    """(M, n, T + 1): in MuJoCo, the controller's mean from n starts."""
    planned_cost: np.ndarray
    """(M,) the env's episode cost along the planned mean (its states and actions, unclipped)."""
    simulated_cost: np.ndarray
    """(M,) MuJoCo's mean episode cost."""
    ends: np.ndarray
    """(M, n) how MuJoCo's episodes ended (`outcomes`)."""


VARIANTS = ("mdgps", "trajectory_kl")


@dataclass(frozen=True)
class PegPolicyConfig:
    """The global policy's part of guided policy search on the peg."""

    variant: str = "mdgps"
    """mdgps (Montgomery & Levine 2016: sample the policy, C-step KL to its linearisation) |
    trajectory_kl (the earlier GPS, Levine & Abbeel 2014: sample the local controllers, C-step KL
    to the previous controller, the policy regressed onto them)."""
    hidden: tuple[int, ...] = (64, 64)
    std: float = 0.02
    """The policy's fixed exploration std (normalised actions), as the local controllers'."""
    s_step_epochs: int = 100
    s_step_epochs_warm: int = 30
    s_step_lr: float = 3e-3
    s_step_batch: int = 256
    s_step_weight_decay: float = 0.0
    """L2 weight decay of the S-step's Adam (`mdgps.s_step`); the GPS code's policy optimiser
    uses 0.005 with its 42 x 42 network."""
    renormalize: bool = False
    """Refit the observation normaliser to each S-step's inputs, the policy unchanged by it
    (`MLPGaussianPolicy.renormalize`), or keep the statistics of the first fit's samples (the
    GPS code's way; from the scratch start those are the PD hold's, near the start posture)."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.std <= 0 or self.s_step_epochs < 1 or self.s_step_epochs_warm < 1:
            raise ValueError(f"bad PegPolicyConfig: {self}")
        check_weight_decay(self.s_step_weight_decay, "PegPolicyConfig.s_step_weight_decay")
        if not self.hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in self.hidden):
            raise ValueError(f"PegPolicyConfig.hidden must be one or more positive integer widths, got {self.hidden!r}")
        if not (np.isfinite(self.s_step_lr) and self.s_step_lr > 0):
            raise ValueError(f"PegPolicyConfig.s_step_lr must be finite and positive, got {self.s_step_lr!r}")


def with_time(X: np.ndarray, T: int) -> np.ndarray:
    """The policy's input: states (..., T + 1, nx) with the fraction of the episode left appended
    (the local controllers are time-varying; `ReachTask.time_feature` says why)."""
    left = (T - np.arange(X.shape[-2], dtype=np.float64)) / T
    return np.concatenate([X, np.broadcast_to(left[:, None], (*X.shape[:-1], 1))], axis=-1)


def step_input(x: np.ndarray, t: int, T: int) -> np.ndarray:
    """The policy's input (1, nx + 1) at one state x (nx,) at step t: `with_time` of one step."""
    return np.concatenate([x, [(T - t) / T]])[None]


def policy_actor(policy: MLPGaussianPolicy, T: int, rng: np.random.Generator, *,
                 deterministic: bool = False) -> Actor:
    """A policy on the state and the time left (`with_time`) as an `Actor`, sampling from `rng`
    or its mean."""
    sampler = policy.numpy_sampler(rng, deterministic=deterministic)

    def act(i: int, x: np.ndarray, t: int) -> np.ndarray:
        return sampler(step_input(x, t, T))[0].astype(np.float64)

    return act


class PegGPS(PegTrajectoryGPS):
    """Guided policy search on the peg: the local loop of `PegTrajectoryGPS` plus a global
    policy pi(a | x, t), an MLP on the state and the time left, trained by the S-step
    (`mdgps.s_step`) at the sampled states. Variant "mdgps" samples the policy and bounds each
    C-step by the KL to its linearisation (`mdgps.linearise_policy`), the S-step target being the
    policy's action plus the controller's shift from that reference; "trajectory_kl" samples the
    local controllers and regresses the policy onto them. Before the first iteration the policy is
    fitted to samples of the initial controllers (their steps counted in iteration 0)."""

    def __init__(self, env: PegInsertionEnv, holes: np.ndarray, config: PegGPSConfig, policy_config: PegPolicyConfig,
                 *, seed: int, controllers: list[LinearGaussianController] | None = None) -> None:
        super().__init__(env, holes, config, seed=seed, controllers=controllers)
        self.policy_config = policy_config
        self.policy = MLPGaussianPolicy(env.task.obs_dim + 1, self.nq, hidden=policy_config.hidden,
                                        init_std=policy_config.std, learn_std=False, seed=seed, squash=True)
        self._fitted = False
        self._accepted_policy = self.policy
        """The policy that made the accepted iterate's samples (MDGPS with `accept`)."""

    def policy_actor(self, rng: np.random.Generator, *, deterministic: bool = False) -> Actor:
        return policy_actor(self.policy, self.T, rng, deterministic=deterministic)

    def policy_mean(self, X: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The policy's mean action at states X (B, nx) at steps t (B,)."""
        obs = np.concatenate([X, ((self.T - np.asarray(t, dtype=np.float64)) / self.T)[:, None]], axis=1)
        return self.policy.act(obs, deterministic=True)

    def _s_step(self, s: PegSamples, refs: list[LinearGaussianController] | None, epochs: int,
                fit_normalizer: bool) -> float:
        pc = self.policy_config
        obs = with_time(s.X, self.T)
        data = s_step_data(self.policy, obs, s.X, self.controllers, refs)
        if pc.renormalize and not fit_normalizer:
            self.policy.renormalize(data.inputs.mean(axis=0), data.inputs.std(axis=0))
        return s_step(self.policy, data, epochs=epochs, lr=pc.s_step_lr, batch_size=pc.s_step_batch, rng=self.rng,
                      fit_normalizer=fit_normalizer, weight_decay=pc.s_step_weight_decay)

    def iteration(self, it: int) -> PegIteration:
        cfg, pc, t0 = self.config, self.policy_config, time.perf_counter()
        timing = dict.fromkeys(TIMED, 0.0)
        steps = 0
        if not self._fitted:  # fit the policy to the initial controllers' samples
            s0 = sample_peg(self.env, self.holes, controller_actor(self.controllers, self.rng),
                            cfg.samples_per_condition, self.rng)
            steps += s0.n_steps
            t1 = time.perf_counter()
            timing["sample"] += t1 - t0
            self._s_step(s0, None, pc.s_step_epochs, True)
            timing["s_step"] += time.perf_counter() - t1
            self._fitted = True
        mdgps = pc.variant == "mdgps"
        t1 = time.perf_counter()
        actor = self.policy_actor(self.rng) if mdgps else controller_actor(self.controllers, self.rng)
        s = sample_peg(self.env, self.holes, actor, cfg.samples_per_condition, self.rng)  # 1
        steps += s.n_steps
        t2 = time.perf_counter()
        timing["sample"] += t2 - t1
        xbars = s.means()[0]
        refs = [linearise_policy(self.policy_mean, xbars[i], np.full(self.nq, pc.std)) for i in range(self.M)] \
            if mdgps else self.controllers  # the C-step's reference (MDGPS: the policy's linearisation)
        timing["policy_linearisation"] += time.perf_counter() - t2
        local, modes = self._fit_local(s, refs, timing)  # 2, 3
        self._adapt(local, s.X.shape[-1])  # 5
        used, local, reject = self._accept(s, local, whole=mdgps)
        if mdgps and cfg.accept:  # the policy that made the accepted samples: back to it, or it is now
            if reject.any():
                self.policy = copy.deepcopy(self._accepted_policy)
            else:
                self._accepted_policy = copy.deepcopy(self.policy)
        out = self._c_steps(used, local, timing)  # 4
        t3 = time.perf_counter()
        epochs = pc.s_step_epochs if not self.history else pc.s_step_epochs_warm
        loss = self._s_step(used, [loc.old for loc in local] if mdgps else None, epochs, False)  # 6
        timing["s_step"] += time.perf_counter() - t3
        return self._record(it, steps, s, out, modes, t0, timing, s_step_loss=loss, **self._reverted(reject))

    def evaluate(self, holes: np.ndarray, n: int, seed: int) -> np.ndarray:
        """Success (len(holes), n) of the deterministic policy from the env's start distribution."""
        return self.evaluation_samples(holes, n, seed).success

    def evaluation_samples(self, holes: np.ndarray, n: int, seed: int) -> PegSamples:
        """The episodes `evaluate` scores."""
        actor = self.policy_actor(np.random.default_rng(seed), deterministic=True)
        return evaluation_samples(self.env, holes, actor, n, seed)


STARTS = ("scratch", "straight-plan", "over-plan")
"""The local controllers' starts: the PD hold (`hold_controller`), or the linearised tracking law
(`plan_controller`) of the contact-free straight path or of the path over the hole
(`arm.peg.approach_path`)."""


def start_controllers(env: PegInsertionEnv, holes: np.ndarray, start: str,
                      std: float) -> list[LinearGaussianController] | None:
    """The initial local controllers of `start` for `holes`; None for "scratch" (the loops then
    build their PD holds)."""
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    if start == "scratch":
        return None
    over = start == "over-plan"
    return [plan_controller(env, approach_path(env.task, h, over_the_hole=over, horizon=env.horizon), std)
            for h in holes]
