"""gps-peg: guided policy search where the model is not enough (Levine & Abbeel 2014; Montgomery &
Levine 2016): Panda peg insertion with contacts (`psuite/PegInsertion-v0`), the local controllers
improved on linear-Gaussian dynamics fitted to their own MuJoCo samples with a GMM prior, the
global policy tested on hole positions no run has seen.

Per run seed, for each start and each variant (`policysearch.gps.fitted.PegGPS` with its
defaults, the GPS code's peg settings where it has them: 5 samples per condition and iteration,
KL step 1 nat per step with step adaptation in [0.01, 10], a GMM prior over each condition's last
20 trajectories, each of these and the cost's last-step weight (1, no emphasis) chosen on the
validation holes for MDGPS from scratch; each run's action std, cost weights and
C-step (the LQR or control-limited) its own, and the acceptance test (`RunTuning.accept`) on for
MDGPS from scratch and for both over-the-hole runs, all chosen on the validation holes, `TUNED`):

    starts    scratch: a PD hold of the start posture (nothing of the task);
              straight-plan: the contact-free planner's path, a straight joint-space line to the
                inverse-kinematics pose at the hole's bottom, as a linearised computed-torque law
                (on the planning model it reaches the bottom; in MuJoCo it comes down on the
                block's edge);
              over-plan: a planned path that comes down over the hole (5 cm above its top first)
    variants  mdgps (sample the global policy, C-step KL to its linearisation) and trajectory_kl
              (the earlier GPS: sample the local controllers, C-step KL to the previous one)

on the training holes (`train_holes`, by default a 3 x 3 grid spanning the hole region,
`train_inset`, the same for every row); after every iteration the deterministic policy runs from `test_starts` fresh
start states on each of the 8 test holes (the env's test split: drawn from
their own seed, disjoint from the training and validation holes), and the local controllers'
means run as many times on their own training holes (`PegTrajectoryGPS.evaluate_controllers`:
what the C-steps alone achieve, before the policy fits them; `<run>_controller_train_success`
after the last iteration, `<run>_controller_train_best` its best over the iterations). After the
last iteration each GPS policy also runs on the validation holes (`val_holes`, 16 by default;
`<run>_val_success`, the metric a tuning sweep selects on). How each of a GPS run's evaluation
episodes ended (`arm.peg.OUTCOMES`: in, short of the bottom, at the hole's mouth, on the block's
top, at or beside its edge, in the air) is recorded per hole, `<run>_<split>_outcomes_by_hole`
for the training, validation and test holes, and counted in the table. Steps counted: every
MuJoCo step of the samples, the policy's first fit included; the test and diagnostic episodes are reported, not
counted (no method reads them). Steps to 80 %:
the training steps up to the first iteration whose policy succeeds on 80 % of the test episodes,
or "not reached" within the run's budget, never a ratio of the budget.

Full run only (`baselines`), the model-free baselines on the same env and training holes, tested
on the same test holes the same way: stable-baselines3 SAC and PPO from scratch with rl-zoo3's
settings for the closest tasks it tunes, the torque-controlled reachers (`reproduce.gps_arm.ZOO`,
as gps-arm; the zoo has no peg insertion), each with the zoo's budget: PPO 1e6 steps, SAC 3e5
(`sac_steps`; its 400x300 networks take one gradient step per environment step, so SAC takes most
of a seed's wall time: each row's `seconds` in results.json). A baseline that does not reach
80 % is "not reached within B steps"; the claim "MDGPS reaches 80 % in 10x fewer simulator steps
than the best of SAC and PPO" holds only if MDGPS reached it at S and each baseline either
reached it at 10 S or later, or did not reach it within a budget of at least 10 S.

Imitation rows (`imitation`, both runs): the planning model's plans as the expert, for the
straight and the over-the-hole path, each training hole's plan tracked by its linearised
computed-torque law (the controller GPS starts from, its mean; `PlanExpert`). BC fits the
policy (GPS's network, on the state and the time left) to the expert's own MuJoCo episodes, as
many steps as MDGPS samples; DAgger (indicator schedule: round 1 the expert's episodes, then the
learner's) rolls out for as many rounds, the expert labelling every visited state. They show
how imitating a plan fares at contact; their reference is the plan itself tracked in MuJoCo
(the "plan + tracking" row: the planner run on each test hole, nothing learned).
REINFORCE (the suite's, GAE advantages, Adam) fine-tunes the straight plan's BC policy on the
training holes, every step counted (budget `reinforce_iterations` x 5 episodes per hole; by
default MDGPS's budget in the quick run, 100 iterations in the full run). Each of the three has
its own Adam step chosen on the validation holes (`CHOICES`; every learned row also runs on them,
`<start>_<method>_val_success`): BC's and DAgger's on their mean over the two plans, REINFORCE's
from the straight plan's BC at BC's chosen step. The other settings are not tuned (BC's 150
epochs with early stopping, 5 episodes per hole and round, GPS's network).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from irl.bc import BCConfig, train_bc
from irl.dagger import DAggerConfig, dagger
from policysearch.arm.peg import OUTCOMES, TRAIN_INSET, PegCost, PegInsertionEnv, PegTask
from policysearch.data import Dataset
from policysearch.gps.fitted import (
    PRIORS,
    STARTS,
    VARIANTS,
    Actor,
    PegGPS,
    PegGPSConfig,
    PegPolicyConfig,
    evaluate_actor,
    outcomes,
    policy_actor,
    sample_peg,
    start_controllers,
    step_input,
)
from policysearch.pg.train import PGConfig, make_state, update
from policysearch.policies import MLPGaussianPolicy
from reproduce.framework import Outcome, RunContext, kept_row, save_figure
from reproduce.gps_arm import COSTLIER, Choice
from reproduce.heldout import TestSet, ValidationSet
from reproduce.settings import ADDED_LATER, apply_settings, resolved_settings, setting_text

THRESHOLD = 0.8
PLANS = ("straight-plan", "over-plan")
IMITATORS = ("bc", "dagger", "reinforce")
EPISODES = 5
"""Episodes per training hole per round of BC's demos, DAgger and REINFORCE (GPS's samples per condition)."""
BC_LR, DAGGER_LR, REINFORCE_LR = 3e-3, 1e-2, 3e-4
"""The imitation rows' Adam steps, chosen on validation (`CHOICES`)."""
S_STEP_WEIGHT_DECAY = 1e-3
"""MDGPS from scratch's S-step weight decay, chosen on validation (`CHOICES`)."""


@dataclass(frozen=True)
class RunTuning:
    """One GPS run's settings, for its start and variant, chosen on validation holes (`CHOICES`)."""

    std: float = 0.02
    """Action std (normalised units) of the initial controllers and of the global policy
    (`PegGPSConfig.init_std`, `PegPolicyConfig.std`)."""
    axis_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """The cost's x, y, z weights of each point's offset (`PegCost.axis_weights`): the samples'
    cost and the C-step's (success does not depend on it)."""
    bounded: bool = False
    """The control-limited C-step (`PegGPSConfig.bounded`: a box QP about the samples' mean) or
    the paper's unconstrained LQR, the simulator clipping the actions."""
    accept: bool = field(default=False, metadata={ADDED_LATER: False})
    """The acceptance test on the samples (`PegGPSConfig.accept`, the suite's addition), or every
    step kept as in the papers."""
    weight_decay: float = field(default=0.0, metadata={ADDED_LATER: 0.0})
    """The S-step's weight decay (`PegPolicyConfig.s_step_weight_decay`, Adam's L2 term), a
    setting of the run's policy fit as its std is: none unless chosen on the run's own validation
    holes (the GPS code decays by 0.005)."""
    warm_epochs: int = field(default=PegPolicyConfig.s_step_epochs_warm,
                             metadata={ADDED_LATER: PegPolicyConfig.s_step_epochs_warm})
    """Epochs of the run's S-steps after the first fit, each starting from the previous policy
    (`PegPolicyConfig.s_step_epochs_warm`)."""
    hidden: tuple[int, ...] = field(default=PegPolicyConfig.hidden, metadata={ADDED_LATER: PegPolicyConfig.hidden})
    """The run's global policy's hidden layer widths (`PegPolicyConfig.hidden`; the GPS code's peg
    policy has two of 42)."""
    s_step_lr: float = field(default=PegPolicyConfig.s_step_lr, metadata={ADDED_LATER: PegPolicyConfig.s_step_lr})
    """The Adam step of the run's S-steps (`PegPolicyConfig.s_step_lr`)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.std) and self.std > 0):
            raise ValueError(f"a GPS run's std must be finite and positive, got {self.std!r}")
        PegCost(axis_weights=self.axis_weights)  # refuses bad weights, naming them
        if isinstance(self.warm_epochs, bool) or not (isinstance(self.warm_epochs, int) and self.warm_epochs >= 1):
            raise ValueError(f"a GPS run's warm_epochs must be an integer >= 1, got {self.warm_epochs!r}")
        self.policy_config()  # refuses a bad decay, width or step, naming it
        for name in ("bounded", "accept"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"a GPS run's {name} must be true or false, got {getattr(self, name)!r}")

    def policy_config(self, **others: Any) -> PegPolicyConfig:
        """The run's global policy and S-step settings (`POLICY_PER_RUN`), with `others`."""
        return PegPolicyConfig(**{name: getattr(self, own) for name, own in POLICY_PER_RUN.items()}, **others)

    def text(self) -> str:
        """The table's "std; cost weights; C-step" cell (with "accept" where the test is on, the
        S-step's decay where it has one, and its warm epochs, the policy's widths and the S-step's
        step where they are not the policy config's)."""
        return (f"{self.std:g}; {setting_text(self.axis_weights)}; {'bounded' if self.bounded else 'LQR'}"
                + ("; accept" if self.accept else "") + (f"; decay {self.weight_decay:g}" if self.weight_decay else "")
                + (f"; warm epochs {self.warm_epochs}" if self.warm_epochs != PegPolicyConfig.s_step_epochs_warm
                   else "")
                + (f"; hidden {setting_text(self.hidden)}" if self.hidden != PegPolicyConfig.hidden else "")
                + (f"; S-step lr {self.s_step_lr:g}" if self.s_step_lr != PegPolicyConfig.s_step_lr else ""))


PER_RUN = {"init_std": "std", "bounded": "bounded", "accept": "accept"}
"""The local loop's settings (`PegGPSConfig`) each run takes from its `RunTuning` field."""
POLICY_PER_RUN = {"std": "std", "s_step_weight_decay": "weight_decay", "s_step_epochs_warm": "warm_epochs",
                  "hidden": "hidden", "s_step_lr": "s_step_lr"}
"""The policy's settings (`PegPolicyConfig`) each run takes from its `RunTuning` field."""


SCRATCH_S_STEP_LR = 1e-3
"""Both scratch runs' S-step Adam step (`RunTuning.s_step_lr`), each chosen on its own validation
success (`CHOICES`)."""


TUNED = {
    "scratch_mdgps": RunTuning(std=0.1, axis_weights=(2.0, 2.0, 1.0), accept=True, weight_decay=S_STEP_WEIGHT_DECAY,
                               s_step_lr=SCRATCH_S_STEP_LR),
    "scratch_trajectory_kl": RunTuning(std=0.2, axis_weights=(1.0, 1.0, 1.0), s_step_lr=SCRATCH_S_STEP_LR),
    "straight_plan_mdgps": RunTuning(std=0.02, axis_weights=(2.0, 2.0, 1.0), bounded=True),
    "straight_plan_trajectory_kl": RunTuning(std=0.1, axis_weights=(2.0, 2.0, 1.0), bounded=True),
    "over_plan_mdgps": RunTuning(std=0.02, axis_weights=(1.0, 1.0, 1.0), accept=True),
    "over_plan_trajectory_kl": RunTuning(std=0.02, axis_weights=(2.0, 2.0, 1.0), accept=True),
}
"""Each GPS run's settings by start and variant, chosen on its own validation-hole success
(`CHOICES`): each method gets the settings it does best with (a tie keeps the paper's LQR C-step;
for MDGPS from scratch and from the over-the-hole plan the control limits never bind, so the
two C-steps give the same runs); the acceptance test chosen last for every run (`ACCEPT_RUNS`): on for MDGPS from
scratch and for both over-the-hole runs, off for the other three; then MDGPS from scratch's
S-step weight decay, which the earlier GPS from scratch does worse with (the other four runs,
not tuned on it, have none); last both scratch runs' S-step Adam step, a third of the policy
config's (the other four keep it)."""


@dataclass(frozen=True)
class GPSPegConfig:
    iterations: int | None = None
    """GPS iterations per start and variant (None: 4 quick, `FULL_ITERATIONS` full, the GPS code's
    MDGPS example's 12, kept against 30 on validation: `CHOICES`)."""
    test_starts: int | None = None
    """Fresh start states per test hole for each evaluation (None: 2 quick, 5 full)."""
    train_holes: int = 9
    """Training hole positions, every method's (`PegTask.hole_positions`: 4 the corners of the
    training rectangle, 9, 16, ... a finer grid over it; `CHOICES`)."""
    val_holes: int = 16
    """Validation hole positions (the env's validation split, drawn from its own seed; each at
    least 1 cm from every training and test hole, or the run is refused): 16, twice the test
    split, so that a choice does not rest on the 4 same holes for every seed."""
    train_inset: tuple[float, float] = (0.0, 0.0)
    """How far (x, y, m) the training rectangle lies in from the hole region's edges: none, the
    training grid spans the region (`CHOICES`; the env's default, `TRAIN_INSET`, is 4 cm and 5 cm);
    the validation and test holes stay where they are."""
    starts: tuple[str, ...] = STARTS
    variants: tuple[str, ...] = VARIANTS
    gps: PegGPSConfig = field(default_factory=PegGPSConfig)
    """The local loop's settings (its n_iterations is replaced by `iterations`, those of `PER_RUN`
    by each run's `RunTuning`)."""
    scratch_mdgps: RunTuning = field(default_factory=lambda: TUNED["scratch_mdgps"])
    scratch_trajectory_kl: RunTuning = field(default_factory=lambda: TUNED["scratch_trajectory_kl"])
    straight_plan_mdgps: RunTuning = field(default_factory=lambda: TUNED["straight_plan_mdgps"])
    straight_plan_trajectory_kl: RunTuning = field(default_factory=lambda: TUNED["straight_plan_trajectory_kl"])
    over_plan_mdgps: RunTuning = field(default_factory=lambda: TUNED["over_plan_mdgps"])
    over_plan_trajectory_kl: RunTuning = field(default_factory=lambda: TUNED["over_plan_trajectory_kl"])
    """Each GPS run's std and cost weights (`TUNED`, chosen on validation: `CHOICES`), e.g.
    `--set scratch_mdgps.std=0.05`."""
    horizon: int | None = field(default=None, metadata={ADDED_LATER: None})
    """Control steps per episode for every row (`PegInsertionEnv`'s horizon; None: the scene's 60,
    3 s, kept against the GPS code's 100 on validation: `CHOICES`)."""
    s_step_renormalize: bool = field(default=False, metadata={ADDED_LATER: False})
    """Every GPS run's S-step refits the policy's observation normaliser to its inputs
    (`PegPolicyConfig.renormalize`), or keeps the first fit's (`CHOICES`)."""
    cost: PegCost = field(default_factory=PegCost)
    """The cost of the rows that are not GPS's (the env's reward for REINFORCE, SAC and PPO: not
    tuned), and the terms other than the axis weights of every GPS run's."""
    baselines: bool | None = None
    """Run SAC and PPO (None: in the full run only)."""
    ppo_steps: int = 1_000_000
    """PPO's simulator-step budget (rl-zoo3's n_timesteps for Reacher-v2)."""
    sac_steps: int = 300_000
    """SAC's simulator-step budget (rl-zoo3's n_timesteps for ReacherBulletEnv-v0; the 10x check
    needs at least ten times MDGPS's steps to 80 % from any baseline that does not reach it)."""
    eval_every: int = 10_000
    """Training steps between the baselines' test evaluations."""
    imitation: bool = True
    """BC, DAgger and REINFORCE rows (module docstring)."""
    imitators: tuple[str, ...] = IMITATORS
    """Which of them (REINFORCE fits BC first, its start: BC's row comes with it)."""
    bc_lr: float = BC_LR
    """BC's Adam step (`CHOICES`)."""
    dagger_lr: float = DAGGER_LR
    """DAgger's Adam step, every round's fit (`CHOICES`)."""
    reinforce_iterations: int | None = None
    """REINFORCE's iterations of 5 episodes per training hole (None: MDGPS's budget quick, 100 full)."""
    reinforce_lr: float = REINFORCE_LR
    """REINFORCE's Adam step (`CHOICES`)."""

    def __post_init__(self) -> None:
        lrs = {"bc_lr": self.bc_lr, "dagger_lr": self.dagger_lr, "reinforce_lr": self.reinforce_lr}
        if not all(np.isfinite(v) and v > 0 for v in lrs.values()):
            raise ValueError(f"learning rates must be finite and positive, got {lrs}")
        if any(m not in IMITATORS for m in self.imitators):
            raise ValueError(f"imitators must be a subset of {IMITATORS}, got {self.imitators}")
        if not (self.variants or (self.imitation and self.imitators and set(self.starts) & set(PLANS))):
            raise ValueError("nothing to run: no GPS variants and no imitation rows (they need a plan start, "
                             f"one of {PLANS})")
        for name in ("iterations", "test_starts", "ppo_steps", "sac_steps", "eval_every", "reinforce_iterations",
                     "horizon"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        if not self.starts or any(s not in STARTS for s in self.starts):
            raise ValueError(f"starts must be a non-empty subset of {STARTS}, got {self.starts}")
        if any(v not in VARIANTS for v in self.variants):
            raise ValueError(f"variants must be a subset of {VARIANTS} (empty: no GPS rows), got {self.variants}")
        for name, own in PER_RUN.items():
            if getattr(self.gps, name) != getattr(PegGPSConfig(), name):
                raise ValueError(f"gps-peg sets gps.{name} per start and variant: --set <start>_<variant>.{own}=..., "
                                 f"e.g. scratch_mdgps.{own} (not gps.{name})")

    def unread_fields(self) -> frozenset[str]:
        """The `RunTuning` fields of the GPS runs this config does not make (a start or a variant it
        leaves out): no part of the run reads them (`settings.unread_fields`)."""
        return frozenset(_key(start, variant) for start in STARTS for variant in VARIANTS
                         if start not in self.starts or variant not in self.variants)

    def tuning(self, start: str, variant: str) -> RunTuning:
        """The GPS run's settings for `start` and `variant`."""
        if start not in STARTS or variant not in VARIANTS:
            raise ValueError(f"start must be one of {STARTS} and variant one of {VARIANTS}, got {start!r} and "
                             f"{variant!r}")
        return getattr(self, _key(start, variant))


SETTINGS = GPSPegConfig


IMITATION_FIELDS = ("imitation", "imitators", "bc_lr", "dagger_lr", "reinforce_iterations", "reinforce_lr")
BASELINE_FIELDS = ("baselines", "ppo_steps", "sac_steps", "eval_every")
GPS_ONLY_FIELDS = ("gps", "iterations", "s_step_renormalize")
"""`GPSPegConfig`'s fields by the rows that read them (`row_reads`); the others (the env's cost and
horizon, the holes, the test starts) every row reads."""
def imitation_row(plan: str) -> str:
    """The kept row of a plan's imitators (BC, DAgger, and REINFORCE from BC for the straight plan)."""
    return f"imitation_{plan.replace('-', '_')}"


IMITATION_ROWS = tuple(imitation_row(p) for p in PLANS)


def row_reads(config: Mapping[str, str], row: str) -> dict[str, str]:
    """The settings of `config` (`--set` text with every default, `resolved_settings`) that row
    `row` reads: a GPS run (its key, e.g. "scratch_mdgps") every one but the other runs'
    (`RunTuning` fields), the imitation rows' and the baselines'; a plan's imitation rows
    (`IMITATION_ROWS`) every one but the runs' and the baselines' (BC's budget is MDGPS's, so the
    local loop's settings stay in); a baseline ("sac", "ppo") every one but the runs', the local
    loop's, the imitation rows' and the other baseline's budget.
    Which rows a seed makes (`starts`, `variants`) no row reads. The rows share no random state,
    so a row made under settings that differ only where it does not read them is the same row
    (`kept_row`; a test runs it both ways)."""
    baseline, imitation = row in ("sac", "ppo"), row in IMITATION_ROWS
    if not (baseline or imitation or row in TUNED):
        raise ValueError(f"no gps-peg row {row!r}: a GPS run ({', '.join(TUNED)}), a plan's imitation rows "
                         f"({', '.join(IMITATION_ROWS)}) or a baseline (sac, ppo)")
    skip = {"starts", "variants", *(t for t in TUNED if t != row)}
    if baseline:
        skip |= {*IMITATION_FIELDS, *GPS_ONLY_FIELDS, "baselines", "sac_steps" if row == "ppo" else "ppo_steps"}
    elif imitation:
        skip |= set(BASELINE_FIELDS)
    else:
        skip |= {*IMITATION_FIELDS, *BASELINE_FIELDS}
    return {k: v for k, v in config.items() if k.split(".")[0] not in skip}


def _reached(curve: list[dict[str, float]]) -> float:
    """Training steps at the first curve point with test success >= THRESHOLD (inf: not reached)."""
    return next((c["steps"] for c in curve if c["test_success"] >= THRESHOLD), float("inf"))


def _key(start: str, variant: str) -> str:
    return f"{start.replace('-', '_')}_{variant}"


STD_GRIDS = {"scratch": (0.02, 0.05, 0.1, 0.2, 0.5), "straight-plan": (0.02, 0.1), "over-plan": (0.02, 0.1)}
WEIGHT_GRID = ((1.0, 1.0, 1.0), (2.0, 2.0, 1.0))
BOUNDED_GRID = (False, True)
IMITATION_LR_GRID = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2)
REINFORCE_LR_GRID = (1e-4, 3e-4, 1e-3)
KL_STEP_GRID = (0.5, 1.0, 2.0, 4.0)
STEP_BOUNDS_GRID = ((0.01, 10.0), (0.01, 3.0), (0.5, 3.0))
FINAL_WEIGHT_GRID = (1.0, 10.0, 50.0)
SAMPLES_GRID = (5, 10)
"""The validation grids: the std by start (crossed with the weights: the sweeps ran every pair),
the cost's weights, 1, 1, 1 or the GPS code's MDGPS peg example's 2, 2, 1 (its `wp`), and the
C-step, unconstrained (the paper's) or control-limited, at each run's chosen std and weights;
the imitation rows' Adam steps (BC's and DAgger's each on its mean validation success over the
two plans, REINFORCE's from the straight plan's BC at BC's chosen step); the local loop's KL step
and step-multiplier bounds (those of the GPS code's peg examples: [0.01, 10] by default, [0.01, 3]
in its BADMM one and [0.5, 3] in its MDGPS one), the last step's cost weight (its peg
examples' final-step cost), the samples per hole and iteration (10: twice the steps) and the
dynamics prior (the GMM or one pooled Gaussian), on MDGPS from scratch over `LOOP_SEEDS`."""
TRAIN_HOLES_GRID = (4, 9)
TRAIN_INSET_GRID = (TRAIN_INSET, (0.02, 0.025), (0.0, 0.0))
"""The training holes: a 2 x 2 or 3 x 3 grid over the training rectangle, 4 cm and 5 cm in from
the hole region's edges (there the 4 x 4 grid puts a training hole within 1 cm of one of the 16
validation holes), then, with 9 holes, that rectangle's inset from the region's edges (the env's
4 cm and 5 cm, half that, or none: the grid spans the region, every held-out hole between
training holes), also on MDGPS from scratch over `LOOP_SEEDS`."""
FULL_ITERATIONS = 12
"""The full run's GPS iterations (`GPSPegConfig.iterations` None)."""
ITERATIONS_GRID = (FULL_ITERATIONS, 30)
"""MDGPS from scratch's iterations at 9 training and 16 validation holes, over `LOOP_SEEDS`."""
ITERATIONS_WHY = (f"{COSTLIER}: 30 iterations take 2.4 times the steps of 12, and their interval's lower end "
                  "stays below 12's IQM")
HOLES_WHY = (f"{COSTLIER}: 9 holes take 2.25 times the steps of 4, and on the 16 validation holes their "
             "interval's lower end clears 4's IQM")
INSET_BEFORE = (("train_inset", setting_text(TRAIN_INSET)),)
"""The training rectangle every choice before the inset's was made with (the env's)."""
EARLIER = (("train_holes", "4"), ("val_holes", "4"), *INSET_BEFORE)
"""The split every choice before the training holes' was made on: 4 training holes over the env's
rectangle, the 4 validation holes of the first validation split (those choices are not re-made
on 9 and 16 or on the region-wide grid)."""
ACCEPT_GRID = (False, True)
ACCEPT_RUNS = tuple((start, variant) for start in ("over-plan", "scratch", "straight-plan") for variant in VARIANTS)
"""The runs (start, variant) whose acceptance test (`RunTuning.accept`) was chosen on validation, over `LOOP_SEEDS`,
at their other choices and the current split: every run, the over-the-hole ones first (where MDGPS lost a
seed's solved holes), then the others."""
ACCEPT_WHY = ("the same steps (the test draws no samples of its own): the argmax, a tie keeping the papers' "
              "every step")
PRIOR_STRENGTH_GRID = (1.0, 0.017)
"""The dynamics prior's weight per step (`PegGPSConfig.prior_strength`, in 59 samples): 59 samples,
or about one, the GPS code's (its `strength` 1; 1 / 59 = 0.017)."""
S_STEP_WEIGHT_DECAY_GRID = (0.0, 0.0002, 0.0005, S_STEP_WEIGHT_DECAY, 0.005)
"""The S-step's weight decay: none, the GPS code's 0.005 (its loss is scaled otherwise than the
suite's), a tenth of it, and the two either side of the tenth."""
EARLIER_GPS_DECAY_GRID = (0.0, 0.0005)
"""The decays tried on the earlier GPS from scratch: none, or the tenth of the GPS code's, the best
of MDGPS's grid before its finer points were run."""
DECAY_BEFORE = (("scratch_mdgps.weight_decay", setting_text(0.0)),)
"""The S-step weight decay MDGPS from scratch's choices before its own were made with (none)."""
AT_DECAY = ("scratch_mdgps.weight_decay", "scratch_mdgps.warm_epochs", "scratch_mdgps.hidden",
            "scratch_mdgps.s_step_lr")
"""MDGPS from scratch's choices made at its chosen decay (the decay's own and the later ones)."""
WARM_EPOCHS_GRID = (10, 30, 100)
"""MDGPS from scratch's epochs per S-step after the first fit (the policy config's 30, as the arm's)."""
HIDDEN_GRID = ((32, 32), (64, 64), (128, 128))
"""MDGPS from scratch's policy widths: the policy config's 64 x 64, half and twice it (the GPS code's
peg policy has two layers of 42)."""
S_STEP_LR_GRID = (0.0003, 0.001, PegPolicyConfig.s_step_lr, 0.01)
"""MDGPS from scratch's S-step Adam steps: the policy config's 3e-3, a tenth, about a third and about
three times it."""
EARLIER_GPS_LR_GRID = (0.001, PegPolicyConfig.s_step_lr)
"""The steps tried on the earlier GPS from scratch: the policy config's, and MDGPS's best."""
LR_BEFORE = {variant: ((f"scratch_{variant}.s_step_lr", setting_text(PegPolicyConfig.s_step_lr)),)
             for variant in VARIANTS}
"""The S-step Adam step each scratch run's choices before its own were made with (the policy config's)."""
HORIZON_GRID = (None, 100)
"""The episode's control steps: the scene's 60 (None) or the GPS code's peg examples' T = 100."""
HORIZON_WHY = (f"{COSTLIER}: 100 steps take 5/3 of the steps of 60 per episode, and their interval's lower end "
               "stays below 60's IQM")
FINAL_HOLD_GRID = (0, 2)
"""The last steps given the gains before them after each C-step (`PegGPSConfig.final_hold`): none,
or the two in which MuJoCo lifts the peg off the bottom and the fitted dynamics do not show it."""
LATER_WHY = ("the local loop's settings chosen after the acceptance test, on MDGPS from scratch at its own choices and "
             "the current split, over 10 tuning seeds; the argmax, a tie keeping the default")
LOOP_SEEDS = "100-109"
"""The local loop's tuning seeds: more than `gps_arm.TUNING_SEEDS`, single peg runs being chaotic."""
LOOP_WHY = ("the local loop's settings and the last step's cost weight, shared by every GPS run, chosen where the "
            "gap is, on MDGPS from scratch, over 10 tuning seeds (single runs are chaotic); the other runs are not "
            "re-tuned on them")


def _choices() -> tuple[Choice, ...]:
    out = []
    for start in STARTS:
        for variant in VARIANTS:
            k = _key(start, variant)
            t = TUNED[k]
            fixed = (("starts", start), ("variants", variant), ("imitation", "false"), ("baselines", "false"), *EARLIER)
            grids = {"std": STD_GRIDS[start], "axis_weights": WEIGHT_GRID, "bounded": BOUNDED_GRID}
            for name, grid in grids.items():
                # std and weights were chosen with the paper's LQR C-step, then the C-step at them
                others = tuple((f"{k}.{o}", setting_text(False if o == "bounded" else getattr(t, o)))
                               for o in grids if o != name)
                out.append(Choice(f"{k}.{name}", getattr(t, name), grid, f"{k}_val_success", (*fixed, *others),
                                  reproduction="gps-peg"))
    alone = (("variants", setting_text(())), ("baselines", "false"), *EARLIER)  # the imitation rows alone, no GPS run
    out += [Choice("bc_lr", BC_LR, IMITATION_LR_GRID, "bc_val_success", (*alone, ("imitators", "bc")),
                   reproduction="gps-peg"),
            Choice("dagger_lr", DAGGER_LR, IMITATION_LR_GRID, "dagger_val_success", (*alone, ("imitators", "dagger")),
                   reproduction="gps-peg"),
            Choice("reinforce_lr", REINFORCE_LR, REINFORCE_LR_GRID, "straight_plan_reinforce_val_success",
                   (*alone, ("starts", "straight-plan"), ("imitators", "reinforce"), ("bc_lr", setting_text(BC_LR))),
                   reproduction="gps-peg")]
    scratch = (("starts", "scratch"), ("variants", "mdgps"), ("imitation", "false"), ("baselines", "false"))
    loop = {"gps.kl_step": (PegGPSConfig.kl_step, KL_STEP_GRID),
            "gps.step_bounds": (PegGPSConfig.step_bounds, STEP_BOUNDS_GRID),
            "cost.final_weight": (PegCost.final_weight, FINAL_WEIGHT_GRID),
            "gps.samples_per_condition": (PegGPSConfig.samples_per_condition, SAMPLES_GRID),
            "gps.prior": (PegGPSConfig.prior, PRIORS)}
    for name, (value, grid) in loop.items():
        others = tuple((o, setting_text(v)) for o, (v, _) in loop.items() if o != name)
        out.append(Choice(name, value, grid, "scratch_mdgps_val_success", (*scratch, *EARLIER, *others),
                          reproduction="gps-peg",
                          seeds=LOOP_SEEDS, why=LOOP_WHY))
    out += [Choice("train_holes", GPSPegConfig.train_holes, TRAIN_HOLES_GRID, "scratch_mdgps_val_success",
                   (*scratch, ("val_holes", "16"), *INSET_BEFORE), reproduction="gps-peg", seeds=LOOP_SEEDS,
                   why=HOLES_WHY),
            Choice("iterations", FULL_ITERATIONS, ITERATIONS_GRID, "scratch_mdgps_val_success",
                   (*scratch, *INSET_BEFORE), reproduction="gps-peg", seeds=LOOP_SEEDS, why=ITERATIONS_WHY),
            Choice("train_inset", GPSPegConfig.train_inset, TRAIN_INSET_GRID, "scratch_mdgps_val_success", scratch,
                   reproduction="gps-peg", seeds=LOOP_SEEDS,
                   why="the same steps; the argmax: with the grid spanning the region every validation hole lies "
                       "between training holes")]
    for start, variant in ACCEPT_RUNS:
        k = _key(start, variant)
        out.append(Choice(f"{k}.accept", TUNED[k].accept, ACCEPT_GRID, f"{k}_val_success",
                          (("starts", start), ("variants", variant), ("imitation", "false"), ("baselines", "false")),
                          reproduction="gps-peg", seeds=LOOP_SEEDS, why=ACCEPT_WHY))
    out += [Choice(name, value, grid, "scratch_mdgps_val_success", scratch, reproduction="gps-peg", seeds=LOOP_SEEDS,
                   why=LATER_WHY)
            for name, value, grid in (("gps.prior_strength", PegGPSConfig.prior_strength, PRIOR_STRENGTH_GRID),
                                      ("gps.final_hold", PegGPSConfig.final_hold, FINAL_HOLD_GRID),
                                      ("s_step_renormalize", GPSPegConfig.s_step_renormalize, (False, True)),
                                      ("scratch_mdgps.weight_decay", S_STEP_WEIGHT_DECAY, S_STEP_WEIGHT_DECAY_GRID))]
    out.append(_earlier_gps_scratch("weight_decay", EARLIER_GPS_DECAY_GRID,
                                    "MDGPS's best decay before its grid's finer points"))
    out.append(Choice("horizon", GPSPegConfig.horizon, HORIZON_GRID, "scratch_mdgps_val_success", scratch,
                      reproduction="gps-peg", seeds=LOOP_SEEDS, why=HORIZON_WHY))
    out.append(Choice("scratch_mdgps.warm_epochs", TUNED["scratch_mdgps"].warm_epochs, WARM_EPOCHS_GRID,
                      "scratch_mdgps_val_success", scratch, reproduction="gps-peg", seeds=LOOP_SEEDS,
                      why="after its decay, at it: the same steps, the argmax"))
    out.append(Choice("scratch_mdgps.hidden", TUNED["scratch_mdgps"].hidden, HIDDEN_GRID,
                      "scratch_mdgps_val_success", scratch, reproduction="gps-peg", seeds=LOOP_SEEDS,
                      why="after its warm epochs, at them: the same steps, the argmax"))
    out.append(Choice("scratch_mdgps.s_step_lr", TUNED["scratch_mdgps"].s_step_lr, S_STEP_LR_GRID,
                      "scratch_mdgps_val_success", scratch, reproduction="gps-peg", seeds=LOOP_SEEDS,
                      why="after its widths, at them: the same steps, the argmax (an interior one)"))
    out.append(_earlier_gps_scratch("s_step_lr", EARLIER_GPS_LR_GRID, "MDGPS's best step"))
    return tuple(_pinned_before(c) for c in out)


def _earlier_gps_scratch(name: str, grid: tuple[float, ...], what: str) -> Choice:
    """A setting of MDGPS from scratch's tried on the earlier GPS from scratch at its own choices."""
    return Choice(f"scratch_trajectory_kl.{name}", getattr(TUNED["scratch_trajectory_kl"], name), grid,
                  "scratch_trajectory_kl_val_success",
                  (("starts", "scratch"), ("variants", "trajectory_kl"), ("imitation", "false"),
                   ("baselines", "false")), reproduction="gps-peg", seeds=LOOP_SEEDS,
                  why=f"{what}, tried on the earlier GPS from scratch at its own choices: the same steps, the argmax")


def _pinned_before(c: Choice) -> Choice:
    """A scratch run's choice with the settings that run's later choices changed pinned at what it was
    made with: MDGPS's before its decay's without it (`DECAY_BEFORE`), each scratch run's before its
    S-step's step at the policy config's (`LR_BEFORE`)."""
    if ("starts", "scratch") not in c.fixed:
        return c
    pins: tuple[tuple[str, str], ...] = ()
    for variant in VARIANTS:
        if ("variants", variant) in c.fixed:
            if variant == "mdgps" and c.setting not in AT_DECAY:
                pins += DECAY_BEFORE
            if c.setting != f"scratch_{variant}.s_step_lr":
                pins += LR_BEFORE[variant]
    return dataclasses.replace(c, fixed=(*c.fixed, *pins)) if pins else c


CHOICES = _choices()
"""`TUNED` as validation choices, at 12 iterations over the tuning seeds 100-102: each run's std
and weights the argmax of its validation success over their crossed grid with the LQR C-step,
then the C-step (LQR or control-limited) at them; the imitation rows' steps; the local loop's
KL step, step bounds, last-step weight, samples per hole and prior, each at the others' defaults,
the training holes' count, the iterations and the training rectangle, over 10 tuning seeds; then,
on the same 10 and the current split, each run's acceptance test, then the dynamics prior's
weight, the last steps' hold, the S-step's normaliser and its weight decay on MDGPS from scratch
(`LATER_WHY`), and the episode's length (`HORIZON_WHY`); MDGPS from scratch's choices before its
decay's were made without it (`DECAY_BEFORE`), its S-step's warm epochs at its decay, then its
policy's widths, then both scratch runs' S-step Adam step (each scratch run's choices before it at the
policy config's, `LR_BEFORE`).
Those before the training holes' count were made on 4 training and 4 validation holes over the
env's rectangle (`EARLIER`), the count on 16 validation holes, the iterations on 9 and 16, then
the rectangle."""


def run_setup(cfg: GPSPegConfig, start: str, variant: str,
              iterations: int) -> tuple[PegInsertionEnv, PegGPSConfig, RunTuning]:
    """A GPS run's env (its cost weights, the training holes), its local loop's settings and its
    `RunTuning`, as `run` makes them for `start` and `variant`."""
    tune = cfg.tuning(start, variant)
    env = PegInsertionEnv("train", cost=dataclasses.replace(cfg.cost, axis_weights=tune.axis_weights),
                          horizon=cfg.horizon, n_holes=cfg.train_holes, train_inset=cfg.train_inset)
    gcfg = dataclasses.replace(cfg.gps, n_iterations=iterations,
                               **{name: getattr(tune, own) for name, own in PER_RUN.items()})
    return env, gcfg, tune


def policy_setup(cfg: GPSPegConfig, start: str, variant: str) -> PegPolicyConfig:
    """A GPS run's global policy and its S-step, as `run` makes them for `start` and `variant`:
    the run's own std, weight decay, warm epochs, widths and S-step (`RunTuning`), and whether the S-step refits the
    observation normaliser (`s_step_renormalize`, every run's)."""
    tune = cfg.tuning(start, variant)
    return tune.policy_config(variant=variant, renormalize=cfg.s_step_renormalize)


def _one(val: ValidationSet, test: TestSet, cfg: GPSPegConfig, iterations: int,
         test_starts: int, start: str, variant: str, seed: int, progress: Any) -> dict[str, Any]:
    env, gcfg, tune = run_setup(cfg, start, variant, iterations)
    holes = env.holes
    gps = PegGPS(env, holes, gcfg, policy_setup(cfg, start, variant), seed=seed,
                 controllers=start_controllers(env, holes, start, tune.std))
    curve: list[dict[str, float]] = []
    steps = 0
    t0 = time.perf_counter()

    def after(rec: Any) -> None:
        nonlocal steps
        steps += rec.env_steps
        episodes = gps.evaluation_samples(test.conditions, test_starts, seed=seed * 7919 + rec.iteration)
        success = episodes.success
        local = gps.evaluate_controllers(test_starts, seed=seed * 7919 + 30_011 + rec.iteration)
        curve.append({"iteration": rec.iteration, "steps": steps, "test_success": float(success.mean()),
                      "test_by_hole": success.mean(axis=1).tolist(),
                      "test_outcomes": outcomes(env, episodes).tolist(),
                      "sample_success": rec.sample_success, "sample_cost": rec.sample_cost,
                      "controller_train_success": float(local.mean())})
        progress(f"{start} / {variant}: iteration {rec.iteration + 1}/{iterations}, "
                 f"test success {success.mean():.2f}")

    gps.train(after)
    reached = _reached(curve)
    on_train = gps.evaluation_samples(holes, test_starts, seed=seed * 7919 + 10_007)
    on_val = gps.evaluation_samples(val.conditions, test_starts, seed=seed * 7919 + 20_011)
    train, valid = on_train.success, on_val.success
    return {"start": start, "variant": variant, "tuning": tune.text(),
            "curve": curve, "test_success": curve[-1]["test_success"],
            "train_success": float(train.mean()), "val_success": float(valid.mean()), "steps": steps,
            "by_hole": {"train": train.mean(axis=1).tolist(), "val": valid.mean(axis=1).tolist(),
                        "test": curve[-1]["test_by_hole"]},
            "outcomes": {"train": outcomes(env, on_train).tolist(), "val": outcomes(env, on_val).tolist(),
                         "test": curve[-1]["test_outcomes"]},
            "controller_train_success": curve[-1]["controller_train_success"],
            "controller_train_best": max(c["controller_train_success"] for c in curve),
            "steps_to_threshold": reached,
            "seconds": time.perf_counter() - t0}


def _sb3(algo: str, env: PegInsertionEnv, test: TestSet, cfg: GPSPegConfig, test_starts: int, seed: int,
         progress: Any) -> dict[str, Any]:
    """stable-baselines3 SAC or PPO from scratch on `psuite/PegInsertion-v0` (training holes),
    rl-zoo3's settings (`gps_arm.ZOO`); its deterministic policy tested on the test holes every
    `eval_every` training steps and at the end."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from reproduce.gps_arm import ZOO

    zoo = ZOO[algo]
    budget = cfg.ppo_steps if algo == "ppo" else cfg.sac_steps
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    venv = make_vec_env(lambda: gym.make("psuite/PegInsertion-v0", cost=cfg.cost, horizon=cfg.horizon,
                                          n_holes=cfg.train_holes, train_inset=cfg.train_inset),
                        n_envs=zoo["n_envs"], seed=seed)
    norm = VecNormalize(venv) if zoo["normalize"] else None
    model = (PPO if algo == "ppo" else SAC)("MlpPolicy", norm or venv, seed=seed, device="cpu", verbose=0,
                                            **zoo["kwargs"])

    def act(i: int, x: np.ndarray, t: int) -> np.ndarray:
        obs = norm.normalize_obs(x[None]) if norm is not None else x[None]
        return np.asarray(model.predict(obs, deterministic=True)[0][0], dtype=np.float64)

    curve: list[dict[str, float]] = []

    def evaluate(steps: int) -> None:
        ok = sample_peg(env, test.conditions, act, test_starts, np.random.default_rng([seed, steps])).success
        curve.append({"steps": steps, "test_success": float(ok.mean())})
        progress(f"{algo.upper()}: {steps}/{budget} steps, test success {ok.mean():.2f}", steps / budget)

    class Curve(BaseCallback):
        next_at = cfg.eval_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += cfg.eval_every
                evaluate(self.num_timesteps)
            return True

    model.learn(total_timesteps=budget, callback=Curve())
    steps = int(model.num_timesteps)
    if not curve or curve[-1]["steps"] != steps:
        evaluate(steps)
    reached = _reached(curve)
    return {"algo": algo, "curve": curve, "test_success": curve[-1]["test_success"], "steps": steps,
            "steps_to_threshold": reached, "seconds": time.perf_counter() - t0, "source": zoo["source"]}


NAMES = {"mdgps": "MDGPS", "trajectory_kl": "GPS (KL to the previous controller)", "plan_tracking": "plan + tracking",
         "bc": "BC", "dagger": "DAgger", "reinforce": "REINFORCE (from BC)"}


class PlanExpert:
    """BC's and DAgger's oracle: for each training hole the planning model's plan (`start`, a
    path of `policysearch.gps.fitted.STARTS`), tracked by its linearised computed-torque law (the
    controller GPS starts from, its mean), labelling any state of an episode on that hole. The
    hole is read off the observation: the tip's target is the tip's position on the planning
    model (forward kinematics of q) minus its offset; a state of any other hole is refused."""

    def __init__(self, env: PegInsertionEnv, holes: np.ndarray, start: str) -> None:
        if start not in PLANS:
            raise ValueError(f"the expert follows a plan, one of {PLANS}; got {start!r}")
        self.task, self.holes, self.T = env.task, np.asarray(holes, dtype=np.float64), env.horizon
        self.nq, self.nx = env.task.robot.spec.nq, env.task.obs_dim
        controllers = start_controllers(env, self.holes, start, std=1.0)  # only the mean is used
        assert controllers is not None  # a plan start
        self.controllers = controllers

    def condition(self, x: np.ndarray) -> int:
        """The training hole (index) of a state x (nx,)."""
        tip = self.task.planned_points(x[: self.nq])[0]
        hole = (tip - x[2 * self.nq : 2 * self.nq + 3])[:2]
        gaps = np.linalg.norm(self.holes - hole, axis=1)
        i = int(np.argmin(gaps))
        if gaps[i] > 1e-6:
            raise ValueError(f"a state of hole {hole.tolist()}, for which the expert has no plan")
        return i

    def act(self, i: int, x: np.ndarray, t: int) -> np.ndarray:
        c = self.controllers[i]
        return np.clip(c.K[t] @ x + c.k[t], -1.0, 1.0)

    def label(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Expert actions for observations (B, nx + 1) (the state and the time left) at steps t (B,)."""
        X = np.asarray(obs)[:, : self.nx]
        return np.stack([self.act(self.condition(x), x, int(k)) for x, k in zip(X, np.asarray(t), strict=True)])


def _policy(env: PegInsertionEnv, seed: int) -> MLPGaussianPolicy:
    """GPS's network (`PegPolicyConfig`'s defaults), its std learnable for REINFORCE (BC's MSE
    loss ignores it)."""
    pc = PegPolicyConfig()
    return MLPGaussianPolicy(env.task.obs_dim + 1, env.task.robot.spec.nq, hidden=pc.hidden, init_std=pc.std,
                             learn_std=True, seed=seed, squash=True)


def _fit(env: PegInsertionEnv, data: Dataset, lr: float, seed: int) -> MLPGaussianPolicy:
    pol = _policy(env, seed)
    train_bc(pol, data, BCConfig(epochs=150, batch_size=256, lr=lr, patience=15, seed=seed))
    return pol


def _success(env: PegInsertionEnv, holes: np.ndarray, actor: Actor, n: int, seed: int) -> float:
    """Mean success of `actor` from n starts per hole (`evaluate_actor`)."""
    return float(evaluate_actor(env, holes, actor, n, seed).mean())


def _deterministic(env: PegInsertionEnv, pol: MLPGaussianPolicy) -> Actor:
    return policy_actor(pol, env.horizon, np.random.default_rng(0), deterministic=True)


def _learned_scores(env: PegInsertionEnv, val: ValidationSet, pol: MLPGaussianPolicy, n: int,
                    seed: int) -> dict[str, float]:
    """A learned imitation row's deterministic policy on the training and the validation holes
    (the seeds GPS's rows use for them)."""
    actor = _deterministic(env, pol)
    return {"train_success": _success(env, env.holes, actor, n, seed * 7919 + 4),
            "val_success": _success(env, val.conditions, actor, n, seed * 7919 + 20_011)}


def _imitation(env: PegInsertionEnv, val: ValidationSet, test: TestSet, cfg: GPSPegConfig, rounds: int,
               test_starts: int, start: str, seed: int, with_bc: bool,
               progress: Any) -> tuple[list[dict[str, Any]], MLPGaussianPolicy | None]:
    """The plan + tracking row (on the test holes' own plans), BC (`with_bc`) and DAgger (if in
    `cfg.imitators`) for one plan, each learner also on the validation holes; also BC's policy
    (REINFORCE's start; None when BC did not run)."""
    holes = env.holes
    M, T = len(holes), env.horizon
    t0 = time.perf_counter()
    expert = PlanExpert(env, holes, start)
    on_test = PlanExpert(env, test.conditions, start)
    planned = _success(env, test.conditions, on_test.act, test_starts, seed * 7919 + 1)
    rows = [{"start": start, "variant": "plan_tracking", "test_success": planned,
             "train_success": _success(env, holes, expert.act, test_starts, seed * 7919 + 2),
             "steps": 0, "curve": [], "steps_to_threshold": float("nan"), "seconds": time.perf_counter() - t0}]
    bc = None
    if with_bc:
        t0 = time.perf_counter()
        demos = sample_peg(env, holes, expert.act, EPISODES * rounds, np.random.default_rng([seed, 11]))
        bc = _fit(env, demos.dataset(holes), cfg.bc_lr, seed)
        s = _success(env, test.conditions, _deterministic(env, bc), test_starts, seed * 7919 + 3)
        point = [{"steps": demos.n_steps, "test_success": s}]
        rows.append({"start": start, "variant": "bc", "test_success": s, "steps": demos.n_steps, "curve": point,
                     **_learned_scores(env, val, bc, test_starts, seed),
                     "steps_to_threshold": _reached(point),
                     "seconds": time.perf_counter() - t0})
        progress(f"{start} / BC: test success {s:.2f}")
    if "dagger" not in cfg.imitators:
        return rows, bc
    t0 = time.perf_counter()
    curve: list[dict[str, float]] = []
    fitted: list[MLPGaussianPolicy] = []

    def collect(actor: Any, n: int, k: int) -> Dataset:
        def act(i: int, x: np.ndarray, t: int) -> np.ndarray:
            return np.asarray(actor(step_input(x, t, T), np.array([t])))[0]

        return sample_peg(env, holes, act, n // M, np.random.default_rng(k)).dataset(holes)

    def fit(data: Dataset) -> Any:
        pol = _fit(env, data, cfg.dagger_lr, seed)
        fitted.append(pol)
        steps = len(fitted) * EPISODES * M * T
        ok = _success(env, test.conditions, _deterministic(env, pol), test_starts, seed * 7919 + 5 + len(fitted))
        curve.append({"steps": steps, "test_success": ok})
        progress(f"{start} / DAgger: round {len(fitted)}/{rounds}, test success {ok:.2f}")
        return lambda o, t: pol.act(o, deterministic=True)

    dagger(expert, fit, collect, DAggerConfig(n_rounds=rounds, episodes_per_round=EPISODES * M), seed=seed)
    rows.append({"start": start, "variant": "dagger", "test_success": curve[-1]["test_success"],
                 **_learned_scores(env, val, fitted[-1], test_starts, seed),
                 "steps": curve[-1]["steps"], "curve": curve,
                 "steps_to_threshold": _reached(curve), "seconds": time.perf_counter() - t0})
    return rows, bc


def _reinforce(env: PegInsertionEnv, val: ValidationSet, test: TestSet, cfg: GPSPegConfig, start: dict[str, Any],
               policy: MLPGaussianPolicy, iterations: int, test_starts: int, seed: int,
               progress: Any) -> dict[str, Any]:
    """REINFORCE from a copy of BC's policy on the training holes, at the end also on the validation holes."""
    holes = env.holes
    t0 = time.perf_counter()
    pol = copy.deepcopy(policy)
    pg = PGConfig(lr=cfg.reinforce_lr, episodes_per_batch=EPISODES * len(holes))
    state = make_state(pg, pol, pol.obs_dim, seed)
    rng = np.random.default_rng([seed, 13])
    steps = start["steps"]
    curve = [{"steps": steps, "test_success": start["test_success"]}]
    every = max(1, iterations // 10)
    for it in range(iterations):
        s = sample_peg(env, holes, policy_actor(pol, env.horizon, rng), EPISODES, rng)
        update(pol, s.dataset(holes), pg, state, fitted=it > 0)
        steps += s.n_steps
        if (it + 1) % every == 0 or it + 1 == iterations:
            ok = _success(env, test.conditions, _deterministic(env, pol), test_starts, seed * 7919 + 100 + it)
            curve.append({"steps": steps, "test_success": ok})
            progress(f"{start['start']} / REINFORCE: iteration {it + 1}/{iterations}, "
                     f"test success {curve[-1]['test_success']:.2f}")
    return {"start": start["start"], "variant": "reinforce", "test_success": curve[-1]["test_success"],
            **_learned_scores(env, val, pol, test_starts, seed),
            "steps": steps, "curve": curve,
            "steps_to_threshold": _reached(curve),
            "seconds": time.perf_counter() - t0}


def outcome_counts(*ends: list[list[str]]) -> dict[str, int]:
    """How many episodes ended each way (`arm.peg.OUTCOMES`, every one, in order), over one or more
    `<run>_<split>_outcomes_by_hole` records (per hole, per episode)."""
    flat = [o for record in ends for hole in record for o in hole]
    return {o: flat.count(o) for o in OUTCOMES}


def outcome_text(ends: list[list[str]]) -> str:
    """The table's count of each way the episodes ended (those that occur), e.g. "in 29, short 6,
    edge 5"."""
    return ", ".join(f"{o} {n}" for o, n in outcome_counts(ends).items() if n)


def fewer_steps(gps_steps: float, baselines: list[dict[str, Any]], factor: float = 10.0) -> bool:
    """MDGPS reached the threshold at `gps_steps`, and every baseline reached it no sooner than
    factor x that, or did not reach it within a budget of at least factor x that (module
    docstring); False when MDGPS did not reach it or a budget was too small to tell."""
    if not np.isfinite(gps_steps):
        return False
    return all((np.isfinite(b["steps_to_threshold"]) and b["steps_to_threshold"] >= factor * gps_steps)
               or (not np.isfinite(b["steps_to_threshold"]) and b["steps"] >= factor * gps_steps) for b in baselines)


def held_out(task: PegTask, train: np.ndarray, val_holes: int, gap: float = 0.01) -> tuple[ValidationSet, TestSet]:
    """The validation and test holes beside the training holes `train`, refused if a validation
    hole lies within `gap` (m) of a training or a test hole (a draw of another size may come close
    to one)."""
    val, test = task.hole_positions("validation", val_holes), task.hole_positions("test")
    for name, other in (("training", train), ("test", test)):
        near = np.linalg.norm(val[:, None] - other[None], axis=2).min()
        if near < gap:
            raise ValueError(f"val_holes={val_holes}: a validation hole lies {100 * near:.2f} cm from a {name} hole "
                             f"(at least {100 * gap:g} cm apart); choose another number of validation holes")
    return ValidationSet(val), TestSet(test)


def hole_splits(settings: Mapping[str, str]) -> dict[str, np.ndarray]:
    """The training, validation and test holes ((n, 2) each, m; keys as in the metrics: train, val,
    test) of a run with `settings` (`--set` text, e.g. a results file's `config`), as `run` draws them."""
    cfg = apply_settings(GPSPegConfig(), settings)
    task = PegTask.load()
    train = task.hole_positions("train", cfg.train_holes, inset=cfg.train_inset)
    val, test = held_out(task, train, cfg.val_holes)
    return {"train": train, "val": np.asarray(val.conditions), "test": np.asarray(test.conditions)}


def run(ctx: RunContext) -> Outcome:
    cfg = ctx.configure(GPSPegConfig())
    iterations = cfg.iterations or (4 if ctx.quick else FULL_ITERATIONS)
    test_starts = cfg.test_starts or (2 if ctx.quick else 5)
    env = PegInsertionEnv("train", cost=cfg.cost, horizon=cfg.horizon, n_holes=cfg.train_holes,
                          train_inset=cfg.train_inset)
    val, test = held_out(env.task, env.holes, cfg.val_holes)
    baselines = (not ctx.quick) if cfg.baselines is None else cfg.baselines
    if baselines:
        import importlib.util

        if importlib.util.find_spec("stable_baselines3") is None:
            raise RuntimeError("gps-peg's SAC and PPO rows need stable-baselines3: `make baselines` installs it "
                               "(or --set baselines=false)")
    combos = [(s, v) for s in cfg.starts for v in cfg.variants]
    plans = [p for p in cfg.starts if p in PLANS] if cfg.imitation else []
    reinforcing = "straight-plan" in plans and "reinforce" in cfg.imitators
    jobs = len(combos) + len(plans) + reinforcing
    results = []
    # Each GPS run, each plan's imitation rows (with REINFORCE, which starts from BC's policy
    # object) and each baseline is kept in the seed's rows/ when done (`kept_row`, with the
    # settings it reads, `row_reads`): a seed killed later, as a long full run can be, or run again
    # after a default changed, computes only the rows not kept under the settings they read.
    config = resolved_settings(GPSPegConfig, ctx.settings) or {}
    made_with = {"seed": ctx.seed, "quick": ctx.quick, "iterations": iterations, "test_starts": test_starts}

    def keep(name: str, compute: Callable[[], dict[str, Any]], frac: float) -> dict[str, Any]:
        return kept_row(ctx.out / "rows", name, {**made_with, "row": name, "reads": row_reads(config, name)}, compute,
                        progress=lambda msg, _: ctx.progress(msg, frac))

    for j, (start, variant) in enumerate(combos):
        results.append(keep(_key(start, variant), functools.partial(
            _one, val, test, cfg, iterations, test_starts, start, variant, ctx.seed,
            lambda msg, j=j: ctx.progress(msg, j / jobs)), j / jobs))
    for j, plan in enumerate(plans, start=len(combos)):

        def imitation(plan: str = plan, j: int = j) -> dict[str, Any]:
            """One plan's imitation rows, and REINFORCE from its BC policy (kept as one)."""
            reinforce = plan == "straight-plan" and reinforcing  # from this plan's BC policy
            rows_j, bc = _imitation(env, val, test, cfg, iterations + 1, test_starts, plan, ctx.seed,
                                    "bc" in cfg.imitators or reinforce, lambda msg: ctx.progress(msg, j / jobs))
            if not reinforce:
                return {"rows": rows_j}
            assert bc is not None  # BC runs with REINFORCE
            reinforce_iterations = cfg.reinforce_iterations or (iterations + 1 if ctx.quick else 100)
            return {"rows": [*rows_j, _reinforce(env, val, test, cfg, rows_j[1], bc, reinforce_iterations, test_starts,
                                                 ctx.seed, lambda msg: ctx.progress(msg, (jobs - 1) / jobs))]}

        results.extend(keep(imitation_row(plan), imitation, j / jobs)["rows"])
    metrics: dict[str, Any] = {"iterations": iterations, "test_holes": len(test), "test_starts_per_hole": test_starts,
                               "threshold": THRESHOLD}
    rows = []
    for r in results:
        k = _key(r["start"], r["variant"])
        metrics[f"{k}_test_success"] = r["test_success"]
        metrics[f"{k}_train_success"] = r["train_success"]
        if "val_success" in r:
            metrics[f"{k}_val_success"] = r["val_success"]
        for split, per_hole in r.get("by_hole", {}).items():  # each hole's success, in the split's order
            metrics[f"{k}_{split}_success_by_hole"] = per_hole
        for split, ends in r.get("outcomes", {}).items():  # how each episode ended, per hole (arm.peg.OUTCOMES)
            metrics[f"{k}_{split}_outcomes_by_hole"] = ends
        if "controller_train_success" in r:
            metrics[f"{k}_controller_train_success"] = r["controller_train_success"]
            metrics[f"{k}_controller_train_best"] = r["controller_train_best"]
        reached = r["steps_to_threshold"]
        learned = r["variant"] != "plan_tracking"
        if learned:
            metrics[f"{k}_steps"] = r["steps"]
            metrics[f"{k}_steps_to_80_test"] = reached
            metrics[f"{k}_test_curve"] = [[c["steps"], c["test_success"]] for c in r["curve"]]
        rows.append({"start": r["start"], "variant": NAMES[r["variant"]], "test success": r["test_success"],
                     "training-hole success": r["train_success"],
                     "controllers' training-hole success (last; best)": (
                         f"{r['controller_train_success']:.2f}; {r['controller_train_best']:.2f}"
                         if "controller_train_success" in r else ""),
                     "simulator steps": r["steps"] if learned else "",
                     "steps to 80 % (test)": ("" if not learned else f"{int(reached)}" if np.isfinite(reached)
                                              else f"not reached within {r['steps']}"),
                     "test episodes' ends": outcome_text(r["outcomes"]["test"]) if "outcomes" in r else "",
                     "std; cost weights; C-step": r.get("tuning", ""), "seconds": round(r["seconds"], 1)})
    for m in ("bc", "dagger"):  # what the imitation choices select on: one learning rate for both plans
        vals = [r["val_success"] for r in results if r["variant"] == m]
        if vals:
            metrics[f"{m}_val_success"] = float(np.mean(vals))
    base = [keep(algo, functools.partial(_sb3, algo, env, test, cfg, test_starts, ctx.seed, ctx.progress), 1.0)
            for algo in (("sac", "ppo") if baselines else ())]
    for b in base:
        metrics[f"{b['algo']}_test_success"] = b["test_success"]
        metrics[f"{b['algo']}_steps"] = b["steps"]
        metrics[f"{b['algo']}_steps_to_80_test"] = b["steps_to_threshold"]
        metrics[f"{b['algo']}_test_curve"] = [[c["steps"], c["test_success"]] for c in b["curve"]]
        reached = b["steps_to_threshold"]
        rows.append({"start": "scratch", "variant": f"{b['algo'].upper()} (SB3)", "test success": b["test_success"],
                     "training-hole success": "", "controllers' training-hole success (last; best)": "",
                     "simulator steps": b["steps"],
                     "steps to 80 % (test)": f"{int(reached)}" if np.isfinite(reached)
                     else f"not reached within {b['steps']}", "test episodes' ends": "",
                     "std; cost weights; C-step": "",
                     "seconds": round(b["seconds"], 1)})
    if base:
        for start in cfg.starts:
            if "mdgps" in cfg.variants:
                metrics[f"{start.replace('-', '_')}_mdgps_10x_fewer_steps_than_model_free"] = fewer_steps(
                    metrics[f"{_key(start, 'mdgps')}_steps_to_80_test"], base)
    for start in cfg.starts:
        if set(VARIANTS) <= set(cfg.variants):
            k_m, k_t = _key(start, "mdgps"), _key(start, "trajectory_kl")
            metrics[f"{start.replace('-', '_')}_mdgps_minus_trajectory_kl_test"] = (
                metrics[f"{k_m}_test_success"] - metrics[f"{k_t}_test_success"])

    fig, axes = plt.subplots(1, len(cfg.starts), figsize=(5 * len(cfg.starts), 4), squeeze=False)
    for ax, start in zip(axes[0], cfg.starts, strict=True):
        for j, r in enumerate(x for x in results if x["start"] == start):
            if r["variant"] == "plan_tracking":
                ax.axhline(r["test_success"], color="k", ls="--", lw=1, label="plan + tracking (each test hole's plan)")
                continue
            c = np.array([[p["steps"], p["test_success"]] for p in r["curve"]])
            ax.plot(c[:, 0], c[:, 1], "o-" if r["variant"] in VARIANTS else "s--", color=f"C{j}", ms=4,
                    label=NAMES[r["variant"]])
        for j, b in enumerate(base):
            c = np.array([[p["steps"], p["test_success"]] for p in b["curve"]])
            ax.plot(c[:, 0], c[:, 1], "-", color=f"C{j + 6}", lw=1, label=f"{b['algo'].upper()} (SB3, from scratch)")
        if base:
            ax.set_xscale("log")
        ax.axhline(THRESHOLD, color="0.6", ls=":", lw=1)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("simulator steps")
        ax.set_ylabel("test success (8 unseen holes)")
        ax.set_title(f"start: {start}")
        ax.legend(fontsize=8)
    fig.suptitle(f"GPS on peg insertion with fitted dynamics (seed {ctx.seed})")
    fig.tight_layout()
    path = save_figure(fig, ctx.figure_path("gps_peg_curves"))
    plt.close(fig)
    return Outcome(metrics=metrics, figures=[path], tables={"test success": rows})
