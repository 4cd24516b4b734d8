"""gps-arm-planar3: the gps-arm pipeline on the redundant three-link arm (planar3).

With gps-arm's planar2 budget (64 training conditions, 12 MDGPS iterations) the planar3 policies
reach about 60 % of held-out targets and fail a quarter of their own training conditions
(`psuite demo --robot planar3`). Two causes, measured on the validation set: the global policy
has not finished fitting the optimiser's controllers after 12 iterations (its training-condition
success still rises), and 64 conditions are too few for a three-joint arm's starts and targets
(training success near 1 with validation far below it). This reproduction gives MDGPS the
conditions, iterations, KL step and warm S-step epochs chosen on validation (`CHOICES`, each
with its tuning sweep over seeds 100-102) and reports test success over the declared seeds
(data/references/gps-arm-planar3.json: IQM over 5 seeds >= 0.9).

BC, DART and DAgger run beside it on the same demos, with planar2's chosen imitation settings
(learning rates, noise, tube; not re-made on planar3) and the same network as MDGPS. `--set`
takes `PipelineConfig`'s fields (`--set gps.n_iterations=30`, `--set n_conditions=128`).
"""

from __future__ import annotations

import dataclasses

from reproduce.framework import Outcome, RunContext
from reproduce.gps_arm import Choice, PipelineConfig, gps_config, pipelines_outcome

CONDITIONS = 128
"""Training conditions solved by the optimiser (`CHOICES`)."""
ITERATIONS = 60
"""MDGPS iterations (`CHOICES`)."""
KL_STEP = 0.5
"""MDGPS's KL step (`CHOICES`; gps-arm's default for planar3)."""
WARM_EPOCHS = 30
"""MDGPS's S-step epochs after the first fit (`CHOICES`; planar2's 10 is not planar3's choice)."""

SETTINGS = PipelineConfig
PLANAR3 = PipelineConfig(robot="planar3", n_conditions=CONDITIONS, methods=("bc", "dart", "dagger", "mdgps"),
                         gps=gps_config("planar3", n_iterations=ITERATIONS, kl_step=KL_STEP,
                                        s_step_epochs_warm=WARM_EPOCHS))
QUICK = PipelineConfig(robot="planar3", n_conditions=32, n_validation=50, n_test=50, rounds=3,
                       methods=("dart", "mdgps"), gps=gps_config("planar3", n_iterations=6, samples_per_condition=3))
"""One seed, under a minute (its checks are quick references, not the claim)."""

CHOICES = (
    Choice("gps.n_iterations", ITERATIONS, (12, 30, 60), "planar3_mdgps_val_success",
           (("methods", "mdgps"), ("n_conditions", "64")),
           "at 12 the policy still fails a third of its own training conditions", reproduction="gps-arm-planar3"),
    Choice("n_conditions", CONDITIONS, (64, 128), "planar3_mdgps_val_success",
           (("methods", "mdgps"), ("gps.n_iterations", str(ITERATIONS))),
           "at 64 the policy fits its training conditions and not the validation ones",
           reproduction="gps-arm-planar3"),
    Choice("gps.kl_step", KL_STEP, (0.2, 0.5, 1.0), "planar3_mdgps_val_success",
           (("methods", "mdgps"), ("n_conditions", str(CONDITIONS)), ("gps.n_iterations", str(ITERATIONS))),
           "0.2 and 1.0 each fall short of it on validation", reproduction="gps-arm-planar3"),
    Choice("gps.s_step_epochs_warm", WARM_EPOCHS, (10, 30), "planar3_mdgps_val_success", (("methods", "mdgps"),),
           "planar2's choice tried here: the argmax, 10 and 30 costing the same steps", reproduction="gps-arm-planar3"),
)
"""planar3's settings chosen on validation success, in order (each sweep fixes the choices before
it). The imitation settings are not re-made here."""


def run(ctx: RunContext) -> Outcome:
    cfg = ctx.configure(QUICK if ctx.quick else PLANAR3)
    if cfg.robot != "planar3":
        raise ValueError(f"gps-arm-planar3 runs the planar3 arm, got robot={cfg.robot!r} "
                         f"(gps-arm runs planar2 and the Panda)")
    return pipelines_outcome(ctx, [dataclasses.replace(cfg, seed=ctx.seed)])
