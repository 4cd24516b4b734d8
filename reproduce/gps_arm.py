"""gps-arm: the flagship pipeline and head-to-head on held-out reaching conditions.

    trajectory optimisation (iLQR + TVLQR, `trajopt.demos`) -> expert demos on M conditions
      -> BC on the demos (M T expert labels)
      -> BC at equal labels: BC on the demos of R M conditions (DAgger's R M T labels)
      -> DART: BC on R noisy expert rollouts per condition (Laskey et al. 2017, a fixed noise)
      -> DAgger with the optimiser as oracle (`trajopt.oracles.PlanOracle`), R rounds; the
         oracle takes the controls where the learner leaves its plan's tube
      -> MDGPS (`policysearch.gps`), started from the same plans
      -> REINFORCE fine-tuning of the DART policy (GAE advantages, Adam)
      -> stable-baselines3 PPO and SAC from scratch, with rl-zoo3's tuned settings (`ZOO`)
      -> the suite's DDPG and TD3 from scratch, with rl-zoo3's td3 settings (`ZOO["td3"]`)
      -> every method evaluated on the same validation and test conditions in MuJoCo

Held-out conditions come in two disjoint sets (`reproduce.heldout`): validation, on which every
choice is made (`CHOICES`: each a `psuite sweep gps-arm --set ... --select <metric>_val_...`
over seeds 100-102), and test, which is only reported; the checks read test metrics over the
reported seeds 0-4. Learning curves are on the test set and reported.

Every method's policy is the same network (MLP-Gaussian, tanh-squashed mean, fixed exploration
std) on the env's observation (SB3's own networks for PPO and SAC, the zoo's 400x300 actor and
critics for DDPG and TD3). "Simulator steps" counts
every MuJoCo control step a method used to train: the optimiser's tracking rollouts (the
demos), noisy expert and learner rollouts, the samples of MDGPS's first fit and iterations,
SB3's, DDPG's and TD3's environment steps. Held-out evaluations and diagnostics the algorithm does not read are
not counted. The planners' model evaluations (single steps of the Pinocchio/CasADi model F and
of its Jacobians, `trajopt.models.CountingModel`) are their own column: trajectory optimisation
takes no simulator steps, but it is not free.

`run_pipeline` is what `make demo` runs (planar2, defaults); `run` is the reproduction
(`psuite reproduce gps-arm [--quick]`, `psuite sweep gps-arm`) with its checks in
data/references/gps-arm.json.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib.util
import shlex
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from irl.bc import BCConfig, train_bc
from irl.dagger import DAggerConfig, dagger
from policysearch.arm.model import Robot, load_robot
from policysearch.arm.sim import ArmSim, evaluate_reaching
from policysearch.arm.task import ReachTask
from policysearch.data import Dataset, Trajectory
from policysearch.gps.mdgps import GPS, GPSConfig, GPSIteration
from policysearch.pg.train import PGConfig, make_state, update
from policysearch.policies import MLPGaussianPolicy, save_policy
from policysearch.rollout import Actor
from reproduce.framework import Outcome, RunContext, drop_kept_rows, kept_row, save_figure
from reproduce.heldout import HeldOut, Reaching, draw_reaching_sets
from reproduce.settings import setting_text
from trajopt.demos import DemoConfig, first_episodes, generate_demos, summary
from trajopt.oracles import PlanOracle, ReplanOracle

Progress = Callable[[str, float], None]
HELDOUT_SEED = 10_000
"""Seed of the validation and test conditions (the demos draw theirs from (seed, episode))."""
THRESHOLD = 0.9
"""Test success at which a method's steps-to-threshold is read off its curve."""

METHODS = ("bc", "bc_equal", "dart", "dagger", "mdgps", "reinforce", "ppo", "sac", "ddpg", "td3")
NAMES = {"bc": "BC", "bc_equal": "BC (equal labels)", "dart": "DART", "dagger": "DAgger", "mdgps": "MDGPS",
         "reinforce": "REINFORCE", "ppo": "PPO (SB3)", "sac": "SAC (SB3)", "ddpg": "DDPG", "td3": "TD3"}
MODEL_FREE = ("ppo", "sac", "ddpg", "td3")
"""The methods from scratch: their curves answer "reached within 10x MDGPS's steps?"."""

TUNING_SEEDS = "100-102"
"""The tuning sweeps' seeds: their validation sets, demos and initialisations are none of the
reported seeds' (0-4)."""


@dataclass(frozen=True)
class Choice:
    """A setting chosen on the validation set: the grid, the metric and the fixed settings of the
    tuning sweep that chose it (`command`), over seeds disjoint from the reported ones."""

    setting: str
    value: Any
    grid: tuple[Any, ...]
    metric: str
    fixed: tuple[tuple[str, str], ...]
    why: str = ""
    reproduction: str = "gps-arm"
    """The reproduction whose settings these are (and whose sweep makes the choice)."""
    seeds: str = TUNING_SEEDS
    """The tuning sweep's seeds (more than `TUNING_SEEDS` where the metric is noisy)."""

    def command(self, out: str = "out/tune") -> str:
        sets = [f"{k}={v}" for k, v in self.fixed] + [f"{self.setting}={','.join(map(setting_text, self.grid))}"]
        return " ".join(["psuite sweep", self.reproduction, "--seeds", self.seeds,
                         *(f"--set {shlex.quote(x)}" for x in sets),
                         "--select", self.metric, "--out", f"{out}/{self.setting}"])


COSTLIER = ("a setting that costs more simulator steps is adopted only where its validation interval's lower end "
            "clears the default's IQM")
"""The rule for a choice between settings of different cost (more conditions, more holes)."""

_P2, _PA = (("robots", "planar2"),), (("robots", "panda"),)
CHOICES = (
    Choice("planar2.gps.kl_step", 0.1, (0.02, 0.05, 0.1, 0.2, 0.5), "planar2_mdgps_val_success",
           (*_P2, ("planar2.methods", "mdgps"), ("planar2.gps.n_iterations", "12")),
           "0.5 does not bind on planar2, and the full LQR step of a linearisation about spread-out "
           "samples loses success; 0.02 learns too slowly"),
    Choice("planar2.gps.n_iterations", 20, (12, 20), "planar2_mdgps_val_success",
           (*_P2, ("planar2.methods", "mdgps"), ("planar2.gps.kl_step", "0.1")),
           "the original GPS code's example runs 12"),
    Choice("panda.gps.kl_step", 1.0, (0.2, 0.5, 1.0, 2.0), "panda_mdgps_val_success",
           (*_PA, ("panda.methods", "mdgps"), ("panda.gps.n_iterations", "12")),
           "the Panda's samples spread little; smaller steps learn too slowly"),
    Choice("panda.gps.n_iterations", 12, (12, 20), "panda_mdgps_val_success",
           (*_PA, ("panda.methods", "mdgps"), ("panda.gps.kl_step", "1.0"))),
    Choice("planar2.bc_lr", 1e-4, (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2), "planar2_bc_equal_val_success",
           (*_P2, ("planar2.methods", "bc_equal"),),
           "validation success falls on both sides of it"),
    Choice("planar2.rollout_noise", 0.1, (0.02, 0.05, 0.1, 0.2), "planar2_dart_val_success",
           (*_P2, ("planar2.methods", "dart"), ("planar2.dart_lr", "0.001"))),
    Choice("planar2.dart_lr", 1e-3, (3e-4, 1e-3, 3e-3), "planar2_dart_val_success",
           (*_P2, ("planar2.methods", "dart"), ("planar2.rollout_noise", "0.1"))),
    Choice("planar2.dagger_lr", 3e-3, (3e-4, 1e-3, 3e-3, 1e-2), "planar2_dagger_val_success",
           (*_P2, ("planar2.methods", "dagger"), ("planar2.rollout_noise", "0.1"), ("planar2.dagger_tube", "0.1"))),
    Choice("planar2.dagger_tube", 0.1, (0.05, 0.1, 0.2, None), "planar2_dagger_val_success",
           (*_P2, ("planar2.methods", "dagger"), ("planar2.rollout_noise", "0.1"), ("planar2.dagger_lr", "0.003")),
           "without a tube the feedback law's labels far from its plan teach a return to the plan"),
    Choice("planar2.n_conditions", 64, (64, 128), "planar2_mdgps_val_success",
           (*_P2, ("planar2.methods", "mdgps"), ("planar2.gps.kl_step", "0.1"), ("planar2.gps.n_iterations", "20")),
           f"{COSTLIER}: 128 conditions, twice the optimiser's solves and MDGPS's samples, tie with 64"),
    Choice("planar2.gps.s_step_weight_decay", 0.0, (0.0, 0.0005, 0.001), "planar2_mdgps_val_success",
           (*_P2, ("planar2.methods", "mdgps"), ("planar2.gps.s_step_epochs_warm", "30")),
           "the S-step's decay (peg's grid around its choice) does worse on 10 tuning seeds, the more so the larger; "
           "made at 30 warm epochs, before their grid's 10 was run",
           seeds="100-109"),
    Choice("planar2.gps.s_step_epochs_warm", 10, (10, 30, 100), "planar2_mdgps_val_success",
           (*_P2, ("planar2.methods", "mdgps")),
           "30 and 100 first, then 10 (after the decay's entry, at no decay): the argmax, 10 and 30 costing the "
           "same steps (their intervals overlap; that is not a tie); 100 does worse", seeds="100-109"),
)
"""Every setting of the reproduction chosen on validation success, in the order they were chosen
(each sweep fixes the earlier choices). The Panda takes planar2's imitation settings
(learning rates, noise, tube); gps-arm's own planar3 KL step (0.5, the demo's) was chosen
before validation sets existed and is not re-made here (planar3 is gps-arm-planar3's, whose
`CHOICES` are its conditions, iterations, KL step and warm S-step epochs). Not re-made on
validation: REINFORCE's step and iterations, BC's epoch cap and patience, MDGPS's samples per
condition and S-step settings other than planar2's warm epochs and weight decay (`GPSConfig`'s
defaults), the optimiser's weights. `GpsArmConfig()` holds these values
(tests/reproduce/test_gps_arm.py checks it)."""

KL_STEPS = {"planar2": 0.1, "panda": 1.0, "planar3": 0.5}
"""MDGPS's KL step (nats per time step) by robot (`CHOICES`; the original GPS code's example has 1.0)."""
ITERATIONS = {"planar2": 20, "panda": 12}
"""MDGPS iterations by robot (`CHOICES`; 12 elsewhere, as in the original GPS code's example)."""
WARM_EPOCHS = {"planar2": 10}
"""MDGPS's S-step epochs after the first fit, by robot (`CHOICES`; `GPSConfig`'s 30 elsewhere)."""

ZOO: dict[str, dict[str, Any]] = {
    "ppo": {"source": "rl-zoo3 hyperparams/ppo.yml, Reacher-v2 (MuJoCo's 2-link planar reacher)",
            "n_envs": 1, "normalize": True,
            "kwargs": {"n_steps": 512, "batch_size": 32, "gamma": 0.9, "learning_rate": 0.000104019,
                       "ent_coef": 7.52585e-08, "clip_range": 0.3, "n_epochs": 5, "gae_lambda": 1.0,
                       "max_grad_norm": 0.9, "vf_coef": 0.950368}},
    "sac": {"source": "rl-zoo3 hyperparams/sac.yml, ReacherBulletEnv-v0 (its pybullet defaults; "
                      "the zoo has no SAC entry for Reacher-v2)",
            "n_envs": 1, "normalize": False,
            "kwargs": {"learning_rate": 7.3e-4, "buffer_size": 300_000, "batch_size": 256, "ent_coef": "auto",
                       "gamma": 0.98, "tau": 0.02, "train_freq": 8, "gradient_steps": 8,
                       "learning_starts": 10_000, "use_sde": True,
                       "policy_kwargs": {"log_std_init": -3, "net_arch": [400, 300]}}},
    "td3": {"source": "rl-zoo3 hyperparams/td3.yml, ReacherBulletEnv-v0 (its pybullet defaults)",
            "kwargs": {"gamma": 0.98, "buffer_size": 200_000, "learning_starts": 10_000, "noise_std": 0.1,
                       "gradient_steps": 1, "train_freq": 1, "learning_rate": 7e-4, "batch_size": 256,
                       "net_arch": [400, 300]}},
}
"""stable-baselines3's settings for the closest tasks rl-zoo3 tunes (2-link planar reachers, as
planar2). PPO gets the zoo's budget (1e6 steps); SAC a third of it (`PipelineConfig.sac_steps`).
The suite's DDPG and TD3 (`policysearch.offpolicy.ddpg.from_zoo`) take the td3 entry, as in
`make bench`, with SAC's budget (`PipelineConfig.ddpg_steps`)."""


def gps_config(robot: str, **overrides: Any) -> GPSConfig:
    """The robot's KL step, iteration count and warm S-step epochs, 5 samples per condition."""
    kw: dict[str, Any] = {"n_iterations": ITERATIONS.get(robot, 12), "kl_step": KL_STEPS.get(robot, 0.1),
                          "s_step_epochs_warm": WARM_EPOCHS.get(robot, GPSConfig.s_step_epochs_warm),
                          "samples_per_condition": 5}
    return GPSConfig(**(kw | overrides))


_ROBOT_GPS = GPSConfig()
"""Marks PipelineConfig.gps as not given, to be the robot's."""


@dataclass(frozen=True)
class PipelineConfig:
    robot: str = "planar2"
    n_conditions: int = 64
    """Training conditions (start, target) solved by the optimiser; shared by every method."""
    n_validation: int = 100
    """Validation starts and targets: every choice is made on these."""
    n_test: int = 100
    """Test starts and targets: only reported (the checks read them)."""
    methods: tuple[str, ...] = ("bc", "bc_equal", "dart", "dagger", "mdgps", "reinforce")
    """Which of `METHODS` to run (the expert row is always there); ppo and sac need the baselines extra."""
    rounds: int = 4
    """DAgger rounds R; DART gets R noisy expert rollouts per condition, BC at equal labels the
    demos of R M conditions."""
    rollout_noise: float = 0.1
    """Std of the Gaussian noise on DART's and DAgger's rollout actions (normalised units)."""
    bc_lr: float = 1e-4
    """Adam step of BC's fits (BC, BC at equal labels)."""
    dart_lr: float = 1e-3
    """Adam step of DART's fits."""
    dagger_lr: float = 3e-3
    """Adam step of DAgger's fits."""
    gps: GPSConfig = _ROBOT_GPS
    """MDGPS's settings; by default the robot's (`gps_config`)."""
    reinforce_iterations: int = 30
    """REINFORCE fine-tuning iterations from the DART policy."""
    reinforce_episodes: int = 64
    reinforce_lr: float = 3e-4
    ppo_steps: int = 1_000_000
    """PPO's simulator-step budget (rl-zoo3's n_timesteps for Reacher-v2)."""
    sac_steps: int = 100_000
    """SAC's simulator-step budget: a third of rl-zoo3's n_timesteps for ReacherBulletEnv-v0
    (3e5), to shorten the full run: SAC's 400x300 networks take one gradient step per simulator
    step on one core, and its row still takes most of a seed's wall time (the planar2 table's
    `wall (s)`). Its row says "not reached within 100000" where it does not reach 90 %, which
    is not a statement about 3e5 steps; `--set planar2.sac_steps=300000` runs the zoo's budget."""
    ddpg_steps: int = 100_000
    """The suite's DDPG's and TD3's simulator-step budget (each): SAC's, for the same reason."""
    eval_every: int = 0
    """Simulator steps between PPO's, SAC's, DDPG's and TD3's curve points (0: one MDGPS iteration's samples, so
    the model-free curves are read as often per step as MDGPS's)."""
    dagger_oracle: str = "feedback"
    """DAgger's labels: "feedback", the plan's TVLQR law u* + K (x - x*) at the visited state;
    "replan", the plans re-solved from the visited states every 10 steps
    (`trajopt.oracles.ReplanOracle`, about 15 times slower)."""
    dagger_tube: float | None = 0.1
    """Joint-position distance (rad) from the plan beyond which the oracle takes the controls
    during DAgger's rollouts (`PlanOracle.tube`, HG-DAgger style); None: the learner always
    drives. The feedback law's labels far from its plan ask for a return to the plan, not for
    what reaches the target from there; without the tube DAgger learns from such labels."""
    hidden: tuple[int, ...] = (64, 64)
    seed: int = 0
    workers: int = 0
    """Processes for trajectory optimisation (0: one per core)."""

    def __post_init__(self) -> None:
        if self.gps is _ROBOT_GPS:
            object.__setattr__(self, "gps", gps_config(self.robot))
        if self.dagger_oracle not in ("feedback", "replan"):
            raise ValueError(f"dagger_oracle must be 'feedback' or 'replan', got {self.dagger_oracle!r}")
        if self.dagger_tube is not None and not self.dagger_tube > 0:
            raise ValueError(f"dagger_tube must be positive (rad) or None, got {self.dagger_tube}")
        if self.n_conditions < 2 or self.n_validation < 1 or self.n_test < 1 or self.rounds < 2:
            raise ValueError(f"bad PipelineConfig: n_conditions={self.n_conditions}, n_validation={self.n_validation}, "
                             f"n_test={self.n_test}, rounds={self.rounds} (DAgger needs at least 2 rounds)")
        unknown = sorted(set(self.methods) - set(METHODS))
        if unknown or not self.methods:
            raise ValueError(f"methods must be a non-empty subset of {METHODS}, got {self.methods}")
        if "reinforce" in self.methods and "dart" not in self.methods:
            raise ValueError("reinforce fine-tunes DART's policy: methods must include dart")
        for name in ("ppo_steps", "sac_steps", "ddpg_steps", "reinforce_iterations", "reinforce_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        lrs = (self.bc_lr, self.dart_lr, self.dagger_lr, self.reinforce_lr)
        if self.eval_every < 0 or not (self.rollout_noise >= 0 and min(lrs) > 0):
            raise ValueError(f"bad PipelineConfig: eval_every={self.eval_every}, rollout_noise={self.rollout_noise}, "
                             f"learning rates (bc, dart, dagger, reinforce) {lrs}")

    def runs(self, method: str) -> bool:
        return method in self.methods


def require_baselines(cfg: PipelineConfig) -> None:
    """A clear error, before any work, when PPO or SAC is asked for without stable-baselines3."""
    wanted = [m for m in ("ppo", "sac") if cfg.runs(m)]
    if wanted and importlib.util.find_spec("stable_baselines3") is None:
        raise RuntimeError(f"{cfg.robot}: {', '.join(wanted)} need stable-baselines3: `make baselines` installs it "
                           f"(or leave {', '.join(wanted)} out of methods)")


@dataclass
class MethodResult:
    method: str
    test_success: float
    """Test success rate (final distance below the robot's success distance)."""
    val_success: float
    """Validation success rate (the number choices are made on)."""
    final_distance: float
    """Mean final distance (m) on the test set."""
    sim_steps: int
    """MuJoCo control steps used for training (module docstring)."""
    model_evals: tuple[int, int]
    """Planning-model evaluations: (single steps of F, single-step Jacobians of F)."""
    expert_labels: int
    wall_time: float
    curve: list[tuple[int, float]] = field(default_factory=list)
    """(cumulative simulator steps, test success) during training."""
    perturbed_success: float | None = None
    """Test success on the perturbed arm (mass x1.1, damping x2), where evaluated."""
    train_success: float | None = None
    """Success from the training conditions' own starts and targets (the demos'): against test
    success, it tells a policy that cannot fit its data from one that fits and does not generalise."""
    note: str = ""
    policy: MLPGaussianPolicy | None = None

    @property
    def steps_to_threshold(self) -> int | None:
        return steps_to(self.curve, THRESHOLD)

    def reached(self) -> str:
        """Steps to THRESHOLD test success, or 'not reached within B steps'."""
        s = self.steps_to_threshold
        if not self.curve:
            return "-"
        return f"{s}" if s is not None else f"not reached within {self.sim_steps}"

    def row(self) -> dict[str, Any]:
        return {"method": self.method, "test success": self.test_success, "val success": self.val_success,
                "train success": "-" if self.train_success is None else self.train_success,
                "dist (mm)": 1000 * self.final_distance,
                "perturbed": "-" if self.perturbed_success is None else self.perturbed_success,
                "sim steps": self.sim_steps, "model F / dF": f"{self.model_evals[0]} / {self.model_evals[1]}",
                "labels": self.expert_labels,
                f"steps to {THRESHOLD:.0%}": self.reached(), "wall (s)": self.wall_time, "note": self.note}


@dataclass
class PipelineResult:
    config: PipelineConfig
    demos: Dataset
    methods: list[MethodResult]
    gps_history: list[GPSIteration]

    def method(self, name: str) -> MethodResult:
        for m in self.methods:
            if m.method == name:
                return m
        raise KeyError(name)

    def has(self, name: str) -> bool:
        return any(m.method == name for m in self.methods)


PERTURBATION = {"mass_scale": 1.1, "damping_scale": 2.0}


class Evaluation:
    """Deterministic evaluation of an actor on one held-out set (validation or test)."""

    def __init__(self, robot: Robot, task: ReachTask, held: HeldOut | Reaching) -> None:
        """`held`: a held-out set, or (for the training conditions) the plain `Reaching` conditions."""
        self.robot, self.task = robot, task
        self.conditions: Reaching = held.conditions if isinstance(held, HeldOut) else held

    def actor(self, actor: Actor, mass_scale: float = 1.0, damping_scale: float = 1.0) -> dict[str, float]:
        c = self.conditions
        return evaluate_reaching(self.robot, actor, c.q0s, c.targets, task=self.task,
                                 mass_scale=mass_scale, damping_scale=damping_scale)

    def __call__(self, policy: MLPGaussianPolicy, mass_scale: float = 1.0,
                 damping_scale: float = 1.0) -> dict[str, float]:
        return self.actor(mean_actor(policy), mass_scale, damping_scale)


@dataclass
class Evaluations:
    val: Evaluation
    test: Evaluation
    train: Evaluation | None = None
    """The training conditions (set once the demos are made)."""

    def result(self, name: str, actor: Actor, *, sim_steps: int, model_evals: tuple[int, int], labels: int, t0: float,
               curve: list[tuple[int, float]], note: str = "", policy: MLPGaussianPolicy | None = None,
               perturbed: bool = True) -> MethodResult:
        """A method's row: test and validation success, the perturbed arm's test success."""
        e = self.test.actor(actor)
        return MethodResult(name, e["success"], self.val.actor(actor)["success"], e["final_distance"], sim_steps,
                            model_evals, labels, time.perf_counter() - t0, curve,
                            self.test.actor(actor, **PERTURBATION)["success"] if perturbed else None,
                            self.train.actor(actor)["success"] if self.train is not None else None,
                            note=note, policy=policy)


def mean_actor(policy: MLPGaussianPolicy) -> Actor:
    """The policy's deterministic (mean) action as a rollout actor (obs, t) -> action."""
    return _obs_only(policy.numpy_sampler(np.random.default_rng(0), deterministic=True))


def _obs_only(f: Callable[[np.ndarray], np.ndarray]) -> Actor:
    return lambda o, t: f(o)


def _task(robot: Robot, cfg: PipelineConfig) -> ReachTask:
    return ReachTask(robot.spec, time_feature=cfg.gps.time_feature)


def _policy(robot: Robot, cfg: PipelineConfig, seed: int) -> MLPGaussianPolicy:
    return MLPGaussianPolicy(_task(robot, cfg).obs_dim, robot.spec.nq, hidden=cfg.hidden,
                             init_std=cfg.gps.init_std, learn_std=False, seed=seed, squash=True)


def _fit(robot: Robot, cfg: PipelineConfig, data: Dataset, lr: float) -> MLPGaussianPolicy:
    pol = _policy(robot, cfg, cfg.seed)
    train_bc(pol, data, BCConfig(epochs=150, batch_size=256, lr=lr, patience=15, seed=cfg.seed))
    return pol


def model_evals(demos: Dataset) -> tuple[int, int]:
    """The planner's model evaluations (F, Jacobians) behind a demo dataset, the failed episodes' included."""
    prov = demos.meta.provenance
    return int(sum(prov.get("model_steps", []))), int(sum(prov.get("model_derivatives", [])))


def _plus(a: tuple[int, int], b: tuple[int, int]) -> tuple[int, int]:
    return a[0] + b[0], a[1] + b[1]


def observed(demos: Dataset, task: ReachTask) -> Dataset:
    """The demos as `task` observes them (the time feature appended where it has one)."""
    if not task.time_feature:
        return demos
    return Dataset(tuple(Trajectory(obs=task.with_time(tr.obs), acts=tr.acts, rews=tr.rews, terminated=tr.terminated)
                         for tr in demos), demos.meta)


def noisy_collect(robot: Robot, task: ReachTask, demos: Dataset,
                  noise: float) -> Callable[[Callable, int, int], Dataset]:
    """DAgger's `collect`: episodes from the training conditions, cycling through them."""
    q0s = np.stack([tr.episode_info["q0"] for tr in demos])
    targets = np.stack([tr.episode_info["target"] for tr in demos])
    batch = ArmSim(robot, task=task)

    def collect(actor: Callable, n: int, seed: int) -> Dataset:
        rng = np.random.default_rng(seed)
        idx = np.arange(n) % len(q0s)
        eps = rng.standard_normal((n, robot.spec.horizon, robot.spec.nq)) * noise

        def noisy(o: np.ndarray, t: np.ndarray) -> np.ndarray:
            return np.clip(np.asarray(actor(o, t)) + eps[:, int(t[0])], -1.0, 1.0)

        return batch.closed_loop(noisy, q0s[idx], np.zeros_like(q0s[idx]), targets[idx])

    return collect


def _bc(name: str, robot: Robot, demos: Dataset, cfg: PipelineConfig, ev: Evaluations,
        progress: Progress) -> MethodResult:
    """BC on the demos: every label the noise-free expert gives on their conditions (its further
    rollouts from the same starts repeat them, tests/reproduce/test_gps_arm.py)."""
    t0 = time.perf_counter()
    progress(f"{name}: fitting {len(demos)} conditions' demos", 0.0)
    pol = _fit(robot, cfg, observed(demos, ev.test.task), cfg.bc_lr)
    curve = [(demos.n_steps, ev.test(pol)["success"])]
    return ev.result(name, mean_actor(pol), sim_steps=demos.n_steps, model_evals=model_evals(demos),
                     labels=demos.n_steps, t0=t0, curve=curve, policy=pol,
                     note=f"the demos of {len(demos)} solved conditions")


def _dagger(name: str, robot: Robot, demos: Dataset, cfg: PipelineConfig, ev: Evaluations, schedule: str,
            progress: Progress) -> MethodResult:
    """DART ("dart": beta_i = 1 for R rounds of noisy expert rollouts) or DAgger ("dagger":
    indicator schedule, the oracle taking over outside its tube), with the plan oracle."""
    if schedule not in ("dart", "dagger"):
        raise ValueError(f"schedule must be 'dart' or 'dagger', got {schedule!r}")
    t0 = time.perf_counter()
    plans = PlanOracle.from_demos(robot, demos, tube=cfg.dagger_tube if schedule == "dagger" else None)
    oracle: PlanOracle | ReplanOracle = plans
    if schedule == "dagger" and cfg.dagger_oracle == "replan":
        oracle = ReplanOracle(plans, weights=cfg.gps.weights)
    M, T = len(demos), robot.spec.horizon
    curve: list[tuple[int, float]] = []
    fitted: list[MLPGaussianPolicy] = []

    def fit(data: Dataset) -> Actor:
        pol = _fit(robot, cfg, data, cfg.dagger_lr if schedule == "dagger" else cfg.dart_lr)
        fitted.append(pol)
        k = len(fitted)
        curve.append((demos.n_steps + k * M * T, ev.test(pol)["success"]))
        progress(f"{name}: round {k}/{cfg.rounds}", k / cfg.rounds)
        return mean_actor(pol)

    dc = DAggerConfig(n_rounds=cfg.rounds, episodes_per_round=M,
                      schedule="indicator" if schedule == "dagger" else "exponential", p=1.0)
    res = dagger(oracle, fit, noisy_collect(robot, ev.test.task, demos, cfg.rollout_noise), dc, seed=cfg.seed)
    note = f"BC on noisy expert rollouts (std {cfg.rollout_noise:g})"
    if plans.tube is not None and plans.asked:
        note = f"oracle drove {plans.took_over / plans.asked:.0%} of learner steps (tube {plans.tube:g} rad)"
    pol = fitted[-1]
    return ev.result(name, mean_actor(pol), sim_steps=demos.n_steps + cfg.rounds * M * T,
                     model_evals=model_evals(demos), labels=res.aggregate.n_steps, t0=t0, curve=curve,
                     note=note, policy=pol)


def _gps(robot: Robot, demos: Dataset, cfg: PipelineConfig, ev: Evaluations,
         progress: Progress) -> tuple[MethodResult, GPS]:
    t0 = time.perf_counter()
    gps = GPS.from_demos(robot, demos, cfg.gps, seed=cfg.seed, policy=_policy(robot, cfg, cfg.seed))
    steps = demos.n_steps + gps.initial_fit()
    curve = [(steps, ev.test(gps.policy)["success"])]  # the first fit to the optimiser's controllers
    progress("MDGPS: first fit to the optimiser's controllers", 0.0)

    def cb(rec: GPSIteration) -> None:
        nonlocal steps
        steps += rec.env_steps
        s = ev.test(gps.policy)["success"]
        rec.extras["test_success"] = s
        curve.append((steps, s))
        progress(f"MDGPS: iteration {rec.iteration + 1}/{cfg.gps.n_iterations}, test success {s:.2f}",
                 (rec.iteration + 1) / cfg.gps.n_iterations)

    gps.train(cb)
    repairs = sum(h.repairs for h in gps.history)
    rejected = sum(h.rejected for h in gps.history)
    note = f"{repairs} damping repairs, {rejected} of {gps.M * len(gps.history)} C-steps not taken (KL bound)"
    return ev.result("MDGPS", mean_actor(gps.policy), sim_steps=steps,
                     model_evals=_plus(model_evals(demos), gps.model.counts()), labels=0, t0=t0, curve=curve, note=note,
                     policy=gps.policy), gps


def _reinforce(robot: Robot, start: MethodResult, cfg: PipelineConfig, ev: Evaluations,
               progress: Progress) -> MethodResult:
    """REINFORCE (GAE advantages, Adam) from the DART policy on fresh random conditions each iteration."""
    assert start.policy is not None
    t0 = time.perf_counter()
    pol = copy.deepcopy(start.policy)
    pg = PGConfig(lr=cfg.reinforce_lr, episodes_per_batch=cfg.reinforce_episodes)
    state = make_state(pg, pol, pol.obs_dim, cfg.seed)
    batch = ArmSim(robot, task=ev.test.task)
    rng = np.random.default_rng([cfg.seed, 7])
    steps = start.sim_steps
    curve = [(steps, ev.test(pol)["success"])]
    fitted = False
    for it in range(cfg.reinforce_iterations):
        n = cfg.reinforce_episodes
        q0, tg = robot.sample_initial_q(rng, n), robot.sample_targets(rng, n)
        sampler = pol.numpy_sampler(rng)
        data = batch.closed_loop(_obs_only(sampler), q0, np.zeros_like(q0), tg)
        update(pol, data, pg, state, fitted=fitted)
        fitted = True
        steps += data.n_steps
        if (it + 1) % max(1, cfg.reinforce_iterations // 5) == 0 or it + 1 == cfg.reinforce_iterations:
            curve.append((steps, ev.test(pol)["success"]))
        progress(f"REINFORCE: iteration {it + 1}/{cfg.reinforce_iterations}", (it + 1) / cfg.reinforce_iterations)
    return ev.result("REINFORCE", mean_actor(pol), sim_steps=steps, model_evals=start.model_evals,
                     labels=start.expert_labels, t0=t0, curve=curve, policy=pol, note="from DART's policy")


def _curve_every(cfg: PipelineConfig, robot: Robot) -> int:
    """Simulator steps between a model-free method's curve points (`PipelineConfig.eval_every`)."""
    return cfg.eval_every or cfg.n_conditions * cfg.gps.samples_per_condition * robot.spec.horizon


def _close_curve(curve: list[tuple[int, float]], steps: int, actor: Any, ev: Evaluations) -> None:
    """The curve's last point at the method's final step count, where the cadence missed it."""
    if not curve or curve[-1][0] != steps:
        curve.append((steps, ev.test.actor(actor)["success"]))


def _sb3(algo: str, robot: Robot, cfg: PipelineConfig, ev: Evaluations, progress: Progress) -> MethodResult:
    """stable-baselines3 PPO or SAC from scratch on psuite/ArmReach-v0 with rl-zoo3's settings
    (`ZOO`); the curve is read every `eval_every` simulator steps, deterministic actions."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    zoo = ZOO[algo]
    budget = cfg.ppo_steps if algo == "ppo" else cfg.sac_steps
    every = _curve_every(cfg, robot)
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    env = make_vec_env(lambda: gym.make("psuite/ArmReach-v0", robot=robot.spec.name,
                                        time_feature=ev.test.task.time_feature), n_envs=zoo["n_envs"], seed=cfg.seed)
    norm = VecNormalize(env) if zoo["normalize"] else None
    cls = PPO if algo == "ppo" else SAC
    model = cls("MlpPolicy", norm or env, seed=cfg.seed, device="cpu", verbose=0, **zoo["kwargs"])

    def actor(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        return model.predict(norm.normalize_obs(obs) if norm is not None else obs, deterministic=True)[0]

    curve: list[tuple[int, float]] = []
    name = NAMES[algo]

    class Curve(BaseCallback):
        next_at = every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += every
                curve.append((self.num_timesteps, ev.test.actor(actor)["success"]))
                progress(f"{name}: {self.num_timesteps}/{budget} steps, test success {curve[-1][1]:.2f}",
                         self.num_timesteps / budget)
            return True

    model.learn(total_timesteps=budget, callback=Curve())
    steps = int(model.num_timesteps)
    _close_curve(curve, steps, actor, ev)
    return ev.result(name, actor, sim_steps=steps, model_evals=(0, 0), labels=0, t0=t0, curve=curve,
                     note=f"from scratch; {zoo['source']}")


def _offpolicy(algo: str, robot: Robot, cfg: PipelineConfig, ev: Evaluations, progress: Progress) -> MethodResult:
    """The suite's DDPG or TD3 from scratch on psuite/ArmReach-v0 with rl-zoo3's td3 settings
    (`ZOO["td3"]`, `ddpg.from_zoo`); the curve is read every `eval_every` simulator steps."""
    import gymnasium as gym

    from policysearch.offpolicy import ddpg

    zoo = ZOO["td3"]
    every = _curve_every(cfg, robot)
    name = NAMES[algo]
    t0 = time.perf_counter()
    env = gym.make("psuite/ArmReach-v0", robot=robot.spec.name, time_feature=ev.test.task.time_feature)
    conf = ddpg.from_zoo(algo.upper(), zoo["kwargs"], total_steps=cfg.ddpg_steps, log_interval=every)
    curve: list[tuple[int, float]] = []

    def point(record: dict[str, float], res: ddpg.DDPGResult) -> None:
        curve.append((int(record["step"]), ev.test.actor(res.policy(env.observation_space))["success"]))
        progress(f"{name}: {curve[-1][0]}/{cfg.ddpg_steps} steps, test success {curve[-1][1]:.2f}",
                 curve[-1][0] / cfg.ddpg_steps)

    res = ddpg.train(conf, env, seed=cfg.seed, callback=point)
    actor = res.policy(env.observation_space)
    _close_curve(curve, res.steps, actor, ev)
    return ev.result(name, actor, sim_steps=res.steps, model_evals=(0, 0), labels=0, t0=t0, curve=curve,
                     note=f"from scratch; {zoo['source']}")


def run_pipeline(cfg: PipelineConfig, *, progress: Progress = lambda m, f: None,
                 keep: Path | None = None) -> PipelineResult:
    """Demos -> BC, BC at equal labels, DART, DAgger -> MDGPS -> REINFORCE (-> PPO, SAC, DDPG, TD3),
    each on the same validation and test conditions. With `keep` (a directory) each model-free
    row is kept there as soon as it is done and reused by a later call (`kept_model_free_row`)."""
    require_baselines(cfg)
    robot = load_robot(cfg.robot)
    task = _task(robot, cfg)
    val, test = draw_reaching_sets(robot, np.random.default_rng([HELDOUT_SEED, cfg.seed]), cfg.n_validation,
                                   cfg.n_test)
    ev = Evaluations(Evaluation(robot, task, val), Evaluation(robot, task, test))
    n_plans = cfg.rounds * cfg.n_conditions if cfg.runs("bc_equal") else cfg.n_conditions
    progress(f"trajectory optimisation: {n_plans} conditions", 0.0)
    demo_cfg = DemoConfig(robot=cfg.robot, n_episodes=n_plans, seed=cfg.seed, n_workers=cfg.workers,
                          weights=cfg.gps.weights)
    plans = generate_demos(demo_cfg, progress=lambda d, n: progress(f"trajectory optimisation: {d}/{n}", d / n))
    demos = first_episodes(plans, cfg.n_conditions)
    if len(demos) < 2:
        raise RuntimeError(f"trajectory optimisation solved only {len(demos)} of {cfg.n_conditions} conditions")
    ev.train = Evaluation(robot, task, Reaching(np.stack([tr.episode_info["q0"] for tr in demos]),
                                                np.stack([tr.episode_info["target"] for tr in demos])))
    info = summary(demos)
    methods = [MethodResult(
        "expert (trajopt)", float("nan"), float("nan"),
        float(np.mean([tr.episode_info["final_distance"] for tr in demos])), demos.n_steps, model_evals(demos), 0,
        float(sum(demos.meta.provenance["solve_times"])),
        note=f"reached {info['reached target']} of {info['requested']} training conditions; not a policy")]
    if cfg.runs("bc"):
        methods.append(_bc("BC", robot, demos, cfg, ev, progress))
    if cfg.runs("bc_equal"):
        methods.append(_bc("BC (equal labels)", robot, plans, cfg, ev, progress))
    if cfg.runs("dart"):
        methods.append(_dagger("DART", robot, demos, cfg, ev, "dart", progress))
    if cfg.runs("dagger"):
        methods.append(_dagger("DAgger", robot, demos, cfg, ev, "dagger", progress))
    history: list[GPSIteration] = []
    if cfg.runs("mdgps"):
        gps_res, gps = _gps(robot, demos, cfg, ev, progress)
        methods.append(gps_res)
        history = gps.history
    if cfg.runs("reinforce"):
        dart = next(m for m in methods if m.method == "DART")
        methods.append(_reinforce(robot, dart, cfg, ev, progress))
    for algo in MODEL_FREE:
        if cfg.runs(algo):
            train = functools.partial(_sb3 if algo in ("ppo", "sac") else _offpolicy, algo, robot, cfg, ev, progress)
            methods.append(kept_model_free_row(keep, cfg, algo, train, progress))
    return PipelineResult(cfg, demos, methods, history)


def _row_name(cfg: PipelineConfig, algo: str) -> str:
    return f"{cfg.robot}_{algo}"


def kept_model_free_row(keep: Path | None, cfg: PipelineConfig, algo: str, train: Callable[[], MethodResult],
                        progress: Progress) -> MethodResult:
    """A model-free row (PPO, SAC, DDPG, TD3 take an hour or more each in the full run), kept in
    `keep` when done (`framework.kept_row`: used again only where made with the same pipeline
    settings, seed included, packages, processor and threads; the methods do not share random
    state). `pipelines_outcome` removes the files once the run's outcome is assembled."""

    def load(row: dict[str, Any]) -> MethodResult:
        return MethodResult(**{**row, "model_evals": tuple(row["model_evals"]),
                               "curve": [(int(n), float(v)) for n, v in row["curve"]]})

    return kept_row(keep, _row_name(cfg, algo), {"config": asdict(cfg), "method": algo}, train,
                    dump=lambda m: {k: v for k, v in asdict(m).items() if k != "policy"}, load=load,
                    progress=progress)


def steps_to(curve: list[tuple[int, float]], level: float) -> int | None:
    """First simulator-step count at which the curve's success reaches `level` (None: never)."""
    for steps, s in curve:
        if s >= level:
            return int(steps)
    return None


def success_at(curve: list[tuple[int, float]], steps: int) -> float | None:
    """The curve's success at its last point within `steps` simulator steps; None when the
    curve does not reach that far (its budget is smaller), so the question is not decided."""
    if not curve or curve[-1][0] < steps:
        return None
    within = [s for n, s in curve if n <= steps]
    return within[-1] if within else None


def plot_curves(result: PipelineResult, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for m in result.methods:
        if m.curve:
            s, y = zip(*m.curve, strict=True)
            ax.plot(s, y, "o-", ms=3, label=m.method)
    ax.axhline(THRESHOLD, color="k", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("MuJoCo simulator steps used for training")
    ax.set_ylabel(f"test success ({result.config.n_test} starts/targets)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{result.config.robot}: reaching, {result.config.n_conditions} training conditions, "
                 f"seed {result.config.seed}")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def write_outputs(result: PipelineResult, out: Path) -> list[Path]:
    """The figure and trained policies under `out`; returns the files written, the figure first."""
    out.mkdir(parents=True, exist_ok=True)
    fig = out / f"{result.config.robot}_success_vs_steps.png"
    plot_curves(result, fig)
    files = [fig]
    for m in result.methods:
        if m.policy is not None:
            key = next(k for k, v in NAMES.items() if v == m.method)
            p = out / f"{result.config.robot}_{key}.pt"
            save_policy(m.policy, p)
            files.append(p)
    return files


def metrics_of(result: PipelineResult) -> dict[str, Any]:
    """Per method `{robot}_{method}_{val,test,train}_success`, `..._test_steps_to_90` and
    `..._sim_steps`; the comparisons the checks read, all on the test set."""
    r = result.config.robot
    out: dict[str, Any] = {}
    for key, name in NAMES.items():
        if not result.has(name):
            continue
        m = result.method(name)
        out |= {f"{r}_{key}_val_success": m.val_success, f"{r}_{key}_test_success": m.test_success,
                f"{r}_{key}_test_steps_to_90": m.steps_to_threshold, f"{r}_{key}_sim_steps": m.sim_steps,
                f"{r}_{key}_model_steps": m.model_evals[0], f"{r}_{key}_model_derivatives": m.model_evals[1]}
        if m.train_success is not None:
            out[f"{r}_{key}_train_success"] = m.train_success

    def diff(a: str, b: str) -> float | None:
        return out[f"{r}_{a}_test_success"] - out[f"{r}_{b}_test_success"] \
            if f"{r}_{a}_test_success" in out and f"{r}_{b}_test_success" in out else None

    out[f"{r}_dagger_minus_bc_equal_test"] = diff("dagger", "bc_equal")
    out[f"{r}_dagger_minus_bc_test"] = diff("dagger", "bc")
    out[f"{r}_dagger_minus_dart_test"] = diff("dagger", "dart")
    if result.has("MDGPS"):
        gps = result.method("MDGPS")
        out[f"{r}_mdgps_gain_test"] = gps.curve[-1][1] - gps.curve[0][1]
        out[f"{r}_mdgps_history"] = [asdict(h) for h in result.gps_history]
        g90 = gps.steps_to_threshold
        for key in MODEL_FREE:
            if result.has(NAMES[key]):
                # Has the model-free method reached THRESHOLD within 10x MDGPS's steps to it?
                # None when MDGPS never reaches it or the method's budget ends before 10x.
                curve = result.method(NAMES[key]).curve
                out[f"{r}_{key}_test_success_at_10x_mdgps_steps"] = \
                    None if g90 is None else success_at(curve, 10 * g90)
    out[f"{r}_methods"] = [{k: v for k, v in asdict(m).items() if k != "policy"} for m in result.methods]
    return out


QUICK = PipelineConfig(n_conditions=32, n_validation=50, n_test=50, rounds=3,
                       gps=gps_config("planar2", n_iterations=4, samples_per_condition=3),
                       reinforce_iterations=5, reinforce_episodes=32)


@dataclass(frozen=True)
class GpsArmConfig:
    """The reproduction's runs, one pipeline per robot; `--set planar2.gps.kl_step=0.1`,
    `--set robots=panda`, `--set planar2.methods=mdgps` etc. (`reproduce.settings`)."""

    robots: tuple[str, ...] = ("planar2", "panda")
    planar2: PipelineConfig = PipelineConfig(methods=METHODS)
    panda: PipelineConfig = PipelineConfig(robot="panda", n_conditions=32,
                                           methods=("bc", "bc_equal", "dart", "dagger", "mdgps"))

    def __post_init__(self) -> None:
        bad = [r for r in self.robots if r not in ("planar2", "panda")] or \
            [r for r in ("planar2", "panda") if getattr(self, r).robot != r]
        if bad or not self.robots:
            raise ValueError(f"robots must be a non-empty subset of planar2, panda (each with its own robot's "
                             f"config), got {self.robots}")

    def pipelines(self) -> list[PipelineConfig]:
        return [getattr(self, r) for r in self.robots]

    def unread_fields(self) -> frozenset[str]:
        """The pipelines of the robots this config does not run: no part of the run reads them
        (`settings.unread_fields`)."""
        return frozenset(r for r in ("planar2", "panda") if r not in self.robots)


SETTINGS = GpsArmConfig
QUICK_RUN = GpsArmConfig(robots=("planar2",), planar2=QUICK)
DEMO_SETTINGS = {"robots": "planar2", "planar2.methods": setting_text(PipelineConfig().methods)}
"""`psuite sweep demo`: the reproduction's planar2 run with `psuite demo`'s methods (no PPO, SAC)."""


def run(ctx: RunContext) -> Outcome:
    configs = [dataclasses.replace(c, seed=ctx.seed) for c in ctx.configure(QUICK_RUN if ctx.quick else GpsArmConfig())
               .pipelines()]
    return pipelines_outcome(ctx, configs)


def pipelines_outcome(ctx: RunContext, configs: list[PipelineConfig]) -> Outcome:
    """Run each pipeline in turn: its metrics (`metrics_of`), table and curve figure."""
    for cfg in configs:  # before any work
        require_baselines(cfg)
    metrics: dict[str, Any] = {}
    tables: dict[str, list[dict[str, Any]]] = {}
    figures: list[Path] = []
    for i, cfg in enumerate(configs):

        def prog(msg: str, frac: float, i: int = i, robot: str = cfg.robot) -> None:
            ctx.progress(f"{robot}: {msg}", (i + frac) / len(configs))

        result = run_pipeline(cfg, progress=prog, keep=ctx.out)
        metrics.update(metrics_of(result))
        tables[f"{cfg.robot}: reaching, {cfg.n_test} test and {cfg.n_validation} validation starts/targets, "
               f"seed {ctx.seed}"] = [m.row() for m in result.methods]
        figures += write_outputs(result, ctx.out)[:1]
    drop_kept_rows(ctx.out, [_row_name(cfg, algo) for cfg in configs for algo in MODEL_FREE])
    return Outcome(metrics=metrics, figures=figures, tables=tables)
