"""Mirror-descent guided policy search (Montgomery & Levine 2016) on the arms, as pure steps.

M training conditions (initial state, target); each has a time-varying linear-Gaussian local
controller p_i(a | x, t) = N(K_t x + k_t, S_t) over the physical state x = (q, v) and the
normalised action a = tau / tau_max. The algorithm box, in the on-policy variant:

    0. initialise   p_i from the optimiser's plan and its TVLQR gains, and fit pi_theta to
                    samples of the p_i                                           `initial_fit`
    for k = 1..K:
      1. sample     N episodes per condition from pi_theta (its noise on), MuJoCo  `sample`
      2. dynamics   linearise the planning model at the samples' mean           `linearise_dynamics`
                    (or fit linear-Gaussian dynamics to the samples,            `fit_dynamics`
                    `dynamics="fitted"`)
      3. cost       quadratise the task cost at the samples' mean               `quadratise_cost`
      4. policy     linearise pi_theta at the samples' mean: pibar_i            `linearise_policy`
      5. C-step     p_i <- argmin_p E_p[l]  s.t.  E_p[KL(p || ref_i)] <= eps    `c_step`
                    ref_i = pibar_i (mirror descent, `variant="mdgps"`) or the previous p_i
                    (the trust region of Levine & Abbeel 2014, `variant="trajectory_kl"`)
      6. S-step     theta <- argmin sum_i,t,n d' S_t^-1 d,  d = mu_theta(o) - target   `s_step`
                    at the sampled states, target = pi_theta(o) + p_i(x) - pibar_i(x) (clipped)
      7. step size  eps <- eps * `step_multiplier`(predicted, actual improvement)   (optional)

`GPS` holds what persists across iterations (conditions, controllers, the policy, the step
multiplier) and runs the box in `iteration`; every step above is a function of its inputs.

Choices, each a `GPSConfig` field with its reason there: the controllers keep the policy's fixed
exploration std (the C-step moves means only); the C-step's state marginals start from a small
Gaussian trust region around the start state; the C-step is control-limited (box QP) about the
samples' mean; a step that meets the KL bound at no eta is not taken; the KL step is fixed unless
`step_adaptation`. The cost l is the reaching OCP's (`trajopt.ocp.reaching_ocp`, no smoothness
term), quadratised with Hessians projected onto the PSD cone.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from policysearch.arm.model import Robot
from policysearch.arm.sim import ArmSim, reaching_distances
from policysearch.arm.task import ReachTask
from policysearch.control import FeedbackLaw
from policysearch.data import Dataset
from policysearch.fitting import minibatch_epochs, torch_threads
from policysearch.gps.linear_gaussian import (
    KLStep,
    LinearGaussianController,
    LinearGaussianDynamics,
    QuadraticCost,
    expected_cost,
    fit_dynamics,
    forward,
    kl_constrained_step,
)
from policysearch.policies import GaussianPolicy, MLPGaussianPolicy
from trajopt.costs import CostDerivatives, psd_projection
from trajopt.dynamics import ArmModel
from trajopt.initial import pd_gains, reaching_guess
from trajopt.models import CountingModel, DiscreteModel, discrete_model
from trajopt.ocp import OCP, ReachWeights, reaching_ocp
from trajopt.plan import plan_and_track

VARIANTS = ("mdgps", "trajectory_kl")
DYNAMICS = ("model", "fitted")
Actor = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class GPSConfig:
    n_iterations: int = 10
    """GPS iterations (each: sample, C-step, S-step)."""
    samples_per_condition: int = 5
    """MuJoCo episodes per condition per iteration."""
    kl_step: float = 0.2
    """KL bound per time step (nats); the C-step's epsilon is kl_step * T. The step that works
    depends on the arm (`reproduce.gps_arm.KL_STEPS`): too large a bound does not bind, and the
    full LQR step of a linearisation about spread-out samples loses success."""
    init_std: float = 0.05
    """Exploration std of the local controllers and the global policy, normalised action units.
    It stays fixed: the C-step moves the controllers' means only (`covariance="reference"` in
    `kl_constrained_step`); with max-entropy covariances (Q_uu^-1) the controllers' exploration
    collapses within a few iterations and the C-step stops moving them."""
    variant: str = "mdgps"
    """mdgps (KL to the linearised global policy) | trajectory_kl (KL to the previous controller)."""
    dynamics: str = "model"
    """model (linearised planning model) | fitted (linear-Gaussian fit to the MuJoCo samples)."""
    prior_strength: float = 1.0
    """Weight of the pooled prior in the dynamics fit (samples x dimension)."""
    trust_region_std: tuple[float, float] = (0.02, 0.1)
    """Std of joint positions (rad) and velocities (rad/s) at the start of the C-step's state
    marginals. The KL penalises a change of gains only where the marginals have spread: from the
    fixed start's near-zero covariance the gains are unconstrained (controller means then far
    beyond the action limits), so the trust region is measured over this neighbourhood."""
    hidden: tuple[int, ...] = (64, 64)
    """Global policy MLP."""
    time_feature: bool = True
    """The policy observes the fraction of the episode left (`ReachTask.time_feature`): the
    optimiser's controllers are time-varying, and without it a time-invariant policy cannot tell
    two visits of one state apart."""
    step_adaptation: bool = False
    """Adapt the KL step each iteration by `step_multiplier` from the predicted and actual
    improvement of the global policy's expected cost (Montgomery & Levine 2016; the GPS code's
    "laplace" rule, one step for all conditions), within `step_bounds` times `kl_step`. Off by
    default: the Laplace estimate of the policy's cost uses its linearisation at the samples'
    mean, whose closed loop on the linearised model is unstable for some reaching conditions, so
    the realised improvement stays far below the predicted one and the step falls to its floor."""
    step_bounds: tuple[float, float] = (0.01, 10.0)
    s_step_epochs: int = 100
    """Epochs of the first S-step (the fit to the optimiser's controllers)."""
    s_step_epochs_warm: int = 30
    """Epochs of the S-steps after iteration 0, which start from the previous policy."""
    s_step_lr: float = 3e-3
    s_step_batch: int = 256
    s_step_weight_decay: float = 0.0
    """L2 weight decay of every S-step's Adam (`s_step`)."""
    reject_unbounded: bool = True
    """A condition whose C-step cannot meet the KL bound at any eta keeps its reference (the
    policy's linearisation: a zero step, so the S-step's target there is the policy's own action)
    and is counted in `GPSIteration.rejected`."""
    weights: ReachWeights = field(default_factory=lambda: ReachWeights(smoothness=0.0))
    """Task cost (the smoothness term couples time steps and is left out)."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {DYNAMICS}, got {self.dynamics!r}")
        if self.n_iterations < 1 or self.samples_per_condition < 1 or self.kl_step <= 0 or self.init_std <= 0:
            raise ValueError(f"bad GPSConfig: {self}")
        check_weight_decay(self.s_step_weight_decay, "GPSConfig.s_step_weight_decay")


@dataclass
class GPSIteration:
    iteration: int
    env_steps: int
    """Control steps simulated for the samples this iteration."""
    sample_distance: float
    """Mean final distance of this iteration's policy samples (before the update), m."""
    train_success: float
    """Global policy success rate on the training conditions after the S-step: a diagnostic the
    algorithm does not read, so its simulator steps are not in `env_steps`."""
    kl: float
    """Mean expected KL of the new controllers to their references."""
    eta: float
    """Median dual variable of the C-step."""
    repairs: int
    """Backward passes that met a non-PD Q_uu and raised the damping, over all conditions."""
    s_step_loss: float
    """The S-step's mean training loss over its last epoch."""
    rejected: int = 0
    """Conditions whose C-step could not meet the KL bound and was not taken (`reject_unbounded`)."""
    wall_time: float = 0.0
    extras: dict[str, float] = field(default_factory=dict)


@dataclass
class GPSResult:
    policy: MLPGaussianPolicy
    controllers: list[LinearGaussianController]
    history: list[GPSIteration]

    @property
    def env_steps(self) -> int:
        return int(sum(h.env_steps for h in self.history))


# --- 1. sample ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Samples:
    """n episodes per condition. Shapes: X (M, n, T + 1, nx) states, A (M, n, T, nu) executed
    (clipped) normalised actions, obs (M, n, T + 1, obs_dim) the policy's observations."""

    X: np.ndarray
    A: np.ndarray
    obs: np.ndarray

    @property
    def n_steps(self) -> int:
        """Simulated control steps."""
        M, n, T, _ = self.A.shape
        return M * n * T

    def means(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples' mean states (M, T + 1, nx) and actions (M, T, nu): where steps 2-4 expand."""
        return self.X.mean(axis=1), self.A.mean(axis=1)


def sample(sim: ArmSim, actor: Actor, q0s: np.ndarray, targets: np.ndarray, n: int, T: int) -> Samples:
    """Step 1: n MuJoCo episodes per condition of `actor(obs (B, obs_dim), t (B,))` from rest at
    q0s (M, nq) towards targets (M, 3), its actions clipped to [-1, 1]; episode j of condition i
    is row i * n + j of the batch."""
    M = len(q0s)
    cond = np.repeat(np.arange(M), n)
    q0 = q0s[cond]
    data = sim.closed_loop(lambda o, t: np.clip(actor(o, t), -1.0, 1.0), q0, np.zeros_like(q0), targets[cond],
                           horizon=T)
    obs = np.stack([tr.obs for tr in data]).reshape(M, n, T + 1, -1)
    A = np.stack([tr.acts for tr in data]).reshape(M, n, T, -1)
    return Samples(obs[..., : 2 * q0s.shape[1]], A, obs)


def controllers_actor(controllers: list[LinearGaussianController], n: int, rng: np.random.Generator) -> Actor:
    """The local controllers as one actor for `sample`'s batch (row i * n + j under controller i),
    their noise drawn now from `rng`: a = K_t x + k_t + chol(S_t) eps."""
    K = np.stack([c.K for c in controllers])
    k = np.stack([c.k for c in controllers])
    L = np.stack([np.linalg.cholesky(c.cov) for c in controllers])
    M, T, nu, nx = K.shape
    cond = np.repeat(np.arange(M), n)
    noise = rng.standard_normal((M * n, T, nu))

    def actor(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        tt = int(t[0])
        x = obs[:, :nx]
        eps = np.einsum("bij,bj->bi", L[cond, tt], noise[:, tt])
        return np.einsum("bij,bj->bi", K[cond, tt], x) + k[cond, tt] + eps

    return actor


# --- 2. dynamics ----------------------------------------------------------------------------------


def linearise_dynamics(model: DiscreteModel, X: np.ndarray, A: np.ndarray, tau: np.ndarray) -> LinearGaussianDynamics:
    """Step 2 with the planning model: x' ~ N(Fx x + Fu a + f, noise) about the samples' mean.

    Shapes: X (n, T + 1, nx), A (n, T, nu) in normalised actions (torque = a * tau). Fx, Fu are
    the model's Jacobians at (xbar_t, abar_t), f makes the linearisation exact there, and the noise
    is the covariance of the samples' residuals from it (model error and clipping included).
    """
    T = A.shape[1]
    xbar, abar = X.mean(axis=0), A.mean(axis=0)
    Fx, Fu = model.linearize(xbar, abar * tau)
    Fu = Fu * tau[None, None, :]
    nxt = np.stack([model.step(xbar[t], abar[t] * tau) for t in range(T)])
    f = nxt - np.einsum("tij,tj->ti", Fx, xbar[:-1]) - np.einsum("tij,tj->ti", Fu, abar)
    pred = np.einsum("tij,ntj->nti", Fx, X[:, :-1]) + np.einsum("tij,ntj->nti", Fu, A) + f[None]
    res = X[:, 1:] - pred
    noise = np.einsum("nti,ntj->tij", res, res) / len(X) + 1e-8 * np.eye(X.shape[2])[None]
    return LinearGaussianDynamics(Fx, Fu, f, noise)


# --- 3. cost --------------------------------------------------------------------------------------


def quadratise_cost(cost: CostDerivatives, xbar: np.ndarray, abar: np.ndarray, tau: np.ndarray) -> QuadraticCost:
    """Step 3: the task cost quadratised at (xbar (T + 1, nx), abar (T, nu)), Hessians projected
    onto the PSD cone, in absolute coordinates of (x, a) with a = tau-normalised torque. The
    constants make the expansion exact at (xbar, abar), so expansions about different
    trajectories compare."""
    T, nu = abar.shape
    nx = xbar.shape[1]
    lv, g, H = cost.expansion(xbar, abar * tau)
    lT, gT, HT = cost.expansion_terminal(xbar[-1])
    H, HT = psd_projection(H), psd_projection(HT[None])[0]
    D = np.concatenate([np.ones(nx), tau])  # d(x, u) / d(x, a)
    H = H * D[None, :, None] * D[None, None, :]
    g = g * D[None, :]
    n = nx + nu
    C = np.zeros((T + 1, n, n))
    c = np.zeros((T + 1, n))
    z = np.hstack([xbar[:-1], abar])
    C[:T] = H
    c[:T] = g - np.einsum("tij,tj->ti", H, z)
    C[T, :nx, :nx] = HT
    c[T, :nx] = gT - HT @ xbar[-1]
    # l(z) ~ l(zbar) + g (z - zbar) + 1/2 (z - zbar)' H (z - zbar): the constants of the absolute form.
    const = np.empty(T + 1)
    const[:T] = lv - np.einsum("ti,ti->t", g, z) + 0.5 * np.einsum("ti,tij,tj->t", z, H, z)
    const[T] = lT - gT @ xbar[-1] + 0.5 * xbar[-1] @ HT @ xbar[-1]
    return QuadraticCost(C, c, const)


# --- 4. policy linearisation ----------------------------------------------------------------------


def linearise_policy(mean: Callable[[np.ndarray, np.ndarray], np.ndarray], xbar: np.ndarray, std: np.ndarray,
                     *, h: float = 1e-4) -> LinearGaussianController:
    """Step 4: pibar_t(a | x) = N(Kbar_t x + kbar_t, diag(std^2)) with Kbar_t = d mean / d x at
    xbar_t by central differences of step h, kbar making it exact at xbar_t.

    `mean(X (B, nx), t (B,))` is the global policy's mean action at states X at steps t (its
    observation built from the state); xbar (T + 1, nx) (the last state is not used); std (nu,).
    """
    T, nx = len(xbar) - 1, xbar.shape[1]
    pts = [xbar[:T]]
    for j in range(nx):
        e = np.zeros(nx)
        e[j] = h
        pts += [xbar[:T] + e, xbar[:T] - e]
    P = np.concatenate(pts)  # ((2 nx + 1) T, nx)
    times = np.tile(np.arange(T), 2 * nx + 1)
    means = mean(P, times).reshape(2 * nx + 1, T, -1)
    Kbar = np.stack([(means[1 + 2 * j] - means[2 + 2 * j]) / (2 * h) for j in range(nx)], axis=-1)
    kbar = means[0] - np.einsum("tij,tj->ti", Kbar, xbar[:T])
    cov = np.repeat(np.diag(np.asarray(std, dtype=np.float64) ** 2)[None], T, axis=0)
    return LinearGaussianController(Kbar, kbar, cov)


# --- 5. C-step ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CStep:
    controller: LinearGaussianController
    """The new local controller (the reference itself where the step was not taken)."""
    kl: float
    """Its expected KL to the reference (0 where not taken)."""
    eta: float
    """The dual variable the bisection ended at."""
    repairs: int
    """Backward passes that met a non-PD Q_uu and raised the damping."""
    taken: bool


def bounded_step(step: KLStep, reference: LinearGaussianController, epsilon: float,
                 *, reject: bool = True) -> tuple[LinearGaussianController, float, bool]:
    """(controller, KL, taken): the KL-constrained step's controller if it meets the bound, else
    the reference (a zero step, KL 0); with `reject=False` (`GPSConfig.reject_unbounded` off, an
    ablation) the step's controller always. A step misses the bound at every eta when the action
    limits keep the controller from following the reference (the limits clamp a reference whose
    mean action lies beyond them; clamped actions get no feedback while the reference's gains are
    large); taken anyway, such a step moves the policy's regression targets by several action
    ranges."""
    if not reject or step.kl <= epsilon * (1.0 + 1e-9) or step.converged:
        return step.controller, step.kl, True
    return reference, 0.0, False


def c_step(dyn: LinearGaussianDynamics, cost: QuadraticCost, reference: LinearGaussianController, epsilon: float,
           x0: np.ndarray, x0_cov: np.ndarray, nominal: tuple[np.ndarray, np.ndarray], *,
           reject: bool = True) -> CStep:
    """Step 5: p <- argmin E_p[l] s.t. E_p[KL(p || reference)] <= epsilon, the means only (the
    reference's covariance kept), control-limited to [-1, 1] about `nominal` (xbar, abar), by the
    dual on eta (`kl_constrained_step`); a step that meets the bound at no eta is not taken
    (`bounded_step`)."""
    nu = reference.k.shape[1]
    step = kl_constrained_step(dyn, cost, reference, epsilon, x0, x0_cov, covariance="reference",
                               bounds=(-np.ones(nu), np.ones(nu)), nominal=nominal)
    ctrl, kl, taken = bounded_step(step, reference, epsilon, reject=reject)
    return CStep(ctrl, kl, step.eta, step.repairs, taken)


# --- 6. S-step ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RegressionData:
    """The S-step's weighted regression. Shapes: inputs (N, obs_dim), targets (N, nu), weights
    (N, nu, nu) positive definite, scaled to a mean trace of nu (the minimiser does not change)."""

    inputs: np.ndarray
    targets: np.ndarray
    weights: np.ndarray


def s_step_data(policy: GaussianPolicy, obs: np.ndarray, X: np.ndarray, controllers: list[LinearGaussianController],
                references: list[LinearGaussianController] | None = None) -> RegressionData:
    """The S-step's regression at the sampled states: obs (M, n, T + 1, obs_dim), X (M, n, T + 1, nx).

    The target of condition i at step t is the controller's mean K_t x + k_t; with `references`
    (the linearised policy each controller was stepped from) it is the policy's own action plus
    the controller's shift from its reference, pi(o) + p(x) - pibar(x): the linearisation error of
    pibar away from the mean state then cancels, and a zero C-step leaves the policy where it is.
    Targets are clipped to [-1, 1], as the executed actions are; weights are the controllers'
    precisions S_t^-1.
    """
    n, T = obs.shape[1], obs.shape[2] - 1
    nu = controllers[0].k.shape[1]
    inputs, targets, weights = [], [], []
    for i, c in enumerate(controllers):
        x = X[i, :, :T]  # (n, T, nx)
        mean = np.einsum("tij,ntj->nti", c.K, x) + c.k[None]
        if references is not None:
            ref = references[i]
            own = policy.act(obs[i, :, :T].reshape(n * T, -1), deterministic=True).reshape(n, T, -1)
            mean = own + mean - (np.einsum("tij,ntj->nti", ref.K, x) + ref.k[None])
        inputs.append(obs[i, :, :T].reshape(n * T, -1))
        targets.append(np.clip(mean, -1.0, 1.0).reshape(n * T, -1))
        weights.append(np.broadcast_to(c.precision[None], (n, T, nu, nu)).reshape(n * T, nu, nu))
    W = np.concatenate(weights)
    W = W / np.mean(np.trace(W, axis1=1, axis2=2) / nu)
    return RegressionData(np.concatenate(inputs), np.concatenate(targets), W)


def s_step_objective(policy: GaussianPolicy, data: RegressionData, idx: torch.Tensor | None = None) -> torch.Tensor:
    """The S-step's loss: the mean over samples of (mu(o) - y)' W (mu(o) - y), differentiable in
    the policy's parameters (over the samples `idx`, default all)."""
    sel = slice(None) if idx is None else idx
    o = torch.as_tensor(data.inputs, dtype=policy.dtype)[sel]
    y = torch.as_tensor(data.targets, dtype=policy.dtype)[sel]
    W = torch.as_tensor(data.weights, dtype=policy.dtype)[sel]
    d = policy.mean(o) - y
    return torch.einsum("bi,bij,bj->b", d, W, d).mean()


def check_weight_decay(value: float, what: str) -> None:
    """Refuse an S-step weight decay that is not finite and non-negative, naming `what` it is."""
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"{what} must be finite and non-negative, got {value!r}")


def s_step(policy: GaussianPolicy, data: RegressionData, *, epochs: int, lr: float, batch_size: int,
           rng: np.random.Generator, fit_normalizer: bool = False, weight_decay: float = 0.0) -> float:
    """Step 6: minibatch Adam on `s_step_objective`, the policy updated in place; returns the last
    epoch's mean loss (without the decay term). `fit_normalizer` first sets the policy's
    observation normaliser to the inputs' statistics. Only the mean's parameters are trained (the
    objective does not depend on the std); `weight_decay` adds weight_decay * theta to each one's
    gradient (an L2 penalty, as Caffe's and torch's Adam apply it; the GPS code's policy optimiser
    uses 0.005)."""
    check_weight_decay(weight_decay, "the S-step's weight decay")
    if fit_normalizer:
        policy.normalizer.set(data.inputs.mean(axis=0), data.inputs.std(axis=0))
    o = torch.as_tensor(data.inputs, dtype=policy.dtype)
    y = torch.as_tensor(data.targets, dtype=policy.dtype)
    W = torch.as_tensor(data.weights, dtype=policy.dtype)

    def loss(idx: torch.Tensor) -> torch.Tensor:
        d = policy.mean(o[idx]) - y[idx]
        return torch.einsum("bi,bij,bj->b", d, W[idx], d).mean()

    mean_params = [p for name, p in policy.named_parameters() if p.requires_grad and name != "log_std"]
    opt = torch.optim.Adam(mean_params, lr=lr, weight_decay=weight_decay)  # the objective ignores the std
    with torch_threads(1):
        history = minibatch_epochs(opt, loss, np.arange(len(o)), epochs=epochs, batch_size=batch_size, rng=rng)
    return history[-1]


# --- 7. step size ---------------------------------------------------------------------------------


def step_multiplier(predicted: float, actual: float) -> float:
    """Factor on the KL step from the predicted and actual improvement of the policy's cost (the
    GPS code's rule for MDGPS): predicted / (2 max(1e-4, predicted - actual)), kept in [0.1, 5].
    Actual = predicted / 2 keeps the step; a better-than-half improvement grows it, a worse one
    (or a loss) shrinks it."""
    return float(np.clip(predicted / (2.0 * max(1e-4, predicted - actual)), 0.1, 5.0))


@dataclass
class LocalModels:
    """One condition's expansions in one iteration (steps 2-4), the start Gaussian of the C-step's
    marginals, and the C-step's controller (for the step adaptation's improvement estimates)."""

    dyn: LinearGaussianDynamics
    cost: QuadraticCost
    policy: LinearGaussianController | None
    """None where neither the variant nor the step adaptation needs it."""
    x0: np.ndarray
    x0_cov: np.ndarray
    new: LinearGaussianController | None = None


def improvements(previous: list[LocalModels], current: list[LocalModels], nx: int) -> tuple[float, float]:
    """Predicted and actual improvement of the global policy's expected cost over the last
    iteration (medians over conditions): under last iteration's dynamics and cost expansion, the
    cost of the policy's linearisation then minus that of the C-step's controller it was trained
    towards (predicted), and minus that of the policy's linearisation now, under this iteration's
    expansion (actual). The median, because the linear-Gaussian prediction of a condition whose
    linearised closed loop is unstable can be astronomically large."""

    def cost(loc: LocalModels, ctrl: LinearGaussianController | None) -> float:
        assert ctrl is not None
        return expected_cost(loc.cost, forward(loc.dyn, ctrl, loc.x0, loc.x0_cov), nx)

    before = np.array([cost(p, p.policy) for p in previous])
    predicted = before - np.array([cost(p, p.new) for p in previous])
    actual = before - np.array([cost(c, c.policy) for c in current])
    return float(np.median(predicted)), float(np.median(actual))


# --- the algorithm's state ------------------------------------------------------------------------


class GPS:
    """MDGPS on an arm: the conditions, their local controllers and the global policy, and the
    algorithm box of the module docstring in `iteration`."""

    def __init__(
        self,
        robot: Robot,
        q0s: np.ndarray,
        targets: np.ndarray,
        config: GPSConfig,
        *,
        seed: int,
        policy: MLPGaussianPolicy | None = None,
        plans: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """`plans` (xs (M, >=T, nx), us (M, T, nu) torques, K (M, T, nu, nx) torque gains): the
        optimiser's plans and TVLQR gains for the conditions, e.g. from `trajopt.demos`
        (`from_demos`); without them each condition is planned here (`plan_and_track`)."""
        self.robot = robot
        self.config = config
        self.am = ArmModel(robot)
        self.task = ReachTask(robot.spec, time_feature=config.time_feature)
        self.q0s = np.atleast_2d(q0s)
        self.targets = np.atleast_2d(targets)
        if len(self.q0s) != len(self.targets) or len(self.q0s) < 1:
            raise ValueError(f"need one target per initial state, got {len(self.q0s)} and {len(self.targets)}")
        self.M = len(self.q0s)
        self.ocp: OCP = reaching_ocp(self.am, weights=config.weights)
        self.T = self.ocp.T
        self.nx, self.nu = self.am.nx, self.am.nq
        self.model = CountingModel(discrete_model(self.am))
        """The planning model, counting its evaluations (initial plans, step 2's linearisations)."""
        self.sim = ArmSim(robot, task=self.task)
        self.rng = np.random.default_rng(seed)
        self.tau = robot.spec.tau_max
        self.policy = policy or MLPGaussianPolicy(self.task.obs_dim, self.nu, hidden=config.hidden,
                                                  init_std=config.init_std, learn_std=False, seed=seed, squash=True)
        self.costs = [CostDerivatives(self.ocp, t, 0.0) for t in self.targets]
        if plans is not None:
            xs, us, K = (np.asarray(a, dtype=np.float64) for a in plans)
            if xs.shape[:2] != (self.M, xs.shape[1]) or us.shape != (self.M, self.T, self.nu) \
                    or K.shape != (self.M, self.T, self.nu, self.nx) or xs.shape[1] < self.T:
                raise ValueError(f"plans for {self.M} conditions of horizon {self.T} need xs (M, T[+1], {self.nx}), "
                                 f"us (M, T, {self.nu}), K (M, T, {self.nu}, {self.nx}); got {xs.shape}, "
                                 f"{us.shape}, {K.shape}")
            self.controllers = [self._controller(xs[i, : self.T], us[i], K[i]) for i in range(self.M)]
        else:
            self.controllers = [self._initial_controller(i) for i in range(self.M)]
        self.history: list[GPSIteration] = []
        self.step_mult = 1.0
        """The KL step's current multiplier (`GPSConfig.step_adaptation`)."""
        self.local_models: list[LocalModels] | None = None
        """The last iteration's local models (steps 2-4) and the C-step's controllers."""
        self._fitted = False

    @classmethod
    def from_demos(cls, robot: Robot, demos: Dataset, config: GPSConfig, *, seed: int,
                   policy: MLPGaussianPolicy | None = None) -> GPS:
        """Conditions and initial controllers from an expert dataset of `trajopt.demos`."""
        if not len(demos) or "K" not in demos[0].infos:
            raise ValueError("GPS.from_demos needs trajopt demos (infos K, x_ref, u_ref per step)")
        q0s = np.stack([tr.episode_info["q0"] for tr in demos])
        targets = np.stack([tr.episode_info["target"] for tr in demos])
        plans = (np.stack([tr.infos["x_ref"] for tr in demos]), np.stack([tr.infos["u_ref"] for tr in demos]),
                 np.stack([tr.infos["K"] for tr in demos]))
        return cls(robot, q0s, targets, config, seed=seed, policy=policy, plans=plans)

    def _controller(self, xs: np.ndarray, us: np.ndarray, K: np.ndarray) -> LinearGaussianController:
        """The tracking law u = u* + K (x - x*) as a linear-Gaussian controller on normalised actions."""
        Ka, ka = FeedbackLaw(us, xs, K).scaled(self.tau).affine()
        cov = np.repeat((self.config.init_std**2 * np.eye(self.nu))[None], self.T, axis=0)
        return LinearGaussianController(Ka, ka, cov)

    def _initial_controller(self, i: int) -> LinearGaussianController:
        x0 = np.concatenate([self.q0s[i], np.zeros(self.nu)])
        guess = reaching_guess(self.am, x0, self.targets[i], self.T)
        tp = plan_and_track(self.am, self.ocp, self.model, x0, self.targets[i], init=guess, K0=pd_gains(self.am))
        if tp.law is None:
            raise RuntimeError(f"condition {i}: iLQR did not converge ({tp.result.message}); pass plans= instead")
        return self._controller(tp.result.xs[:-1], tp.result.us, np.asarray(tp.law.K))

    def policy_mean(self, X: np.ndarray, targets: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Global policy mean at states X (B, nx) for targets (B, 3) at steps t (B,)."""
        ee = self.sim.ee_positions(X[:, : self.nu])
        obs = self.task.observe(X[:, : self.nu], X[:, self.nu :], ee, targets, t)
        return self.policy.act(obs, deterministic=True)

    def linearised_policy(self, i: int, xbar: np.ndarray) -> LinearGaussianController:
        """Step 4 for condition i about xbar (T + 1, nx)."""
        target = self.targets[i]
        return linearise_policy(lambda X, t: self.policy_mean(X, np.repeat(target[None], len(X), axis=0), t), xbar,
                                self.policy.std.detach().double().numpy())

    def dynamics(self, X: np.ndarray, A: np.ndarray) -> LinearGaussianDynamics:
        """Step 2 for one condition's samples X (n, T + 1, nx), A (n, T, nu)."""
        if self.config.dynamics == "fitted":
            return fit_dynamics(X, A, prior_strength=self.config.prior_strength)
        return linearise_dynamics(self.model, X, A, self.tau)

    def evaluate(self, q0s: np.ndarray, targets: np.ndarray, *, mass_scale: float = 1.0,
                 damping_scale: float = 1.0) -> np.ndarray:
        """Final distances of the deterministic global policy from the given starts to targets."""
        actor = self.policy.numpy_sampler(np.random.default_rng(0), deterministic=True)
        return reaching_distances(self.robot, lambda o, t: actor(o), q0s, targets, horizon=self.T, task=self.task,
                                  mass_scale=mass_scale, damping_scale=damping_scale)

    def initial_fit(self) -> int:
        """Step 0: fit the policy to samples of the optimiser's controllers (the first iteration
        does it if it has not been done). Returns the simulator steps it took."""
        if self._fitted:
            raise RuntimeError("the policy has been fitted to the optimiser's controllers already")
        n = self.config.samples_per_condition
        s = sample(self.sim, controllers_actor(self.controllers, n, self.rng), self.q0s, self.targets, n, self.T)
        # Statistics of the data at hand; the next S-step refits them to the policy's own samples,
        # whose distribution the later iterations stay near.
        self._s_step(s_step_data(self.policy, s.obs, s.X, self.controllers), self.config.s_step_epochs, True)
        self._fitted = True
        return s.n_steps

    def _s_step(self, data: RegressionData, epochs: int, fit_normalizer: bool) -> float:
        cfg = self.config
        return s_step(self.policy, data, epochs=epochs, lr=cfg.s_step_lr, batch_size=cfg.s_step_batch, rng=self.rng,
                      fit_normalizer=fit_normalizer, weight_decay=cfg.s_step_weight_decay)

    def iteration(self, it: int) -> GPSIteration:
        """One MDGPS iteration (the module docstring's steps 1-7)."""
        cfg = self.config
        t0 = time.perf_counter()
        steps = 0 if self._fitted else self.initial_fit()
        n = cfg.samples_per_condition
        sampler = self.policy.numpy_sampler(self.rng)
        s = sample(self.sim, lambda o, t: sampler(o), self.q0s, self.targets, n, self.T)  # 1
        steps += s.n_steps
        sample_dist = np.linalg.norm(self.task.split_obs(s.obs[:, :, -1])[3], axis=-1)
        sq, sv = cfg.trust_region_std
        x0c = np.diag(np.concatenate([np.full(self.nu, sq**2), np.full(self.nu, sv**2)]))
        xbars, abars = s.means()
        needs_policy = cfg.variant == "mdgps" or cfg.step_adaptation
        local = [LocalModels(self.dynamics(s.X[i], s.A[i]),  # 2
                             quadratise_cost(self.costs[i], xbars[i], abars[i], self.tau),  # 3
                             self.linearised_policy(i, xbars[i]) if needs_policy else None,  # 4
                             xbars[i][0], x0c) for i in range(self.M)]
        extras: dict[str, float] = {"step_mult": self.step_mult}
        if cfg.step_adaptation and self.local_models is not None:  # 7 (from the last iteration's models)
            predicted, actual = improvements(self.local_models, local, self.nx)
            self.step_mult = float(np.clip(self.step_mult * step_multiplier(predicted, actual), *cfg.step_bounds))
            extras.update(predicted_improvement=predicted, actual_improvement=actual, step_mult=self.step_mult)
        eps = cfg.kl_step * self.T * self.step_mult
        refs = [self.controllers[i] if cfg.variant == "trajectory_kl" or loc.policy is None else loc.policy
                for i, loc in enumerate(local)]
        steps_c = [c_step(loc.dyn, loc.cost, ref, eps, loc.x0, loc.x0_cov, (xbars[i], abars[i]),  # 5
                          reject=cfg.reject_unbounded) for i, (loc, ref) in enumerate(zip(local, refs, strict=True))]
        for loc, st in zip(local, steps_c, strict=True):
            loc.new = st.controller
        self.controllers = [st.controller for st in steps_c]
        self.local_models = local
        # Iteration 0's second S-step (after the normaliser's refit) is trained as long as the first.
        epochs = cfg.s_step_epochs if not self.history else cfg.s_step_epochs_warm
        data = s_step_data(self.policy, s.obs, s.X, self.controllers, refs if cfg.variant == "mdgps" else None)
        loss = self._s_step(data, epochs, not self.history)  # 6
        dist = self.evaluate(self.q0s, self.targets)
        extras["train_final_distance"] = float(np.mean(dist))
        success = float(np.mean(dist < self.robot.spec.success_distance))
        rec = GPSIteration(it, steps, float(np.mean(sample_dist)), success,
                           float(np.mean([st.kl for st in steps_c])), float(np.median([st.eta for st in steps_c])),
                           sum(st.repairs for st in steps_c), loss, sum(not st.taken for st in steps_c),
                           time.perf_counter() - t0, extras)
        self.history.append(rec)
        return rec

    def train(self, callback: Callable[[GPSIteration], None] | None = None) -> GPSResult:
        for it in range(self.config.n_iterations):
            rec = self.iteration(it)
            if callback is not None:
                callback(rec)
        return GPSResult(self.policy, self.controllers, self.history)
