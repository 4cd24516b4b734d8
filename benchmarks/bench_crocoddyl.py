"""Reaching with our solvers against crocoddyl's box-FDDP on the same Pinocchio model (issue 6).

Problem (both sides): T = 50 control steps of the arm's dt, the costs of `reaching_ocp` without
the smoothness term (crocoddyl has no residual on u_t - u_{t-1}): running end-effector distance
and torque effort, terminal distance and velocity, torque limits. Differences crocoddyl's side
keeps, stated rather than hidden: one RK4 step per control interval (ours: the simulator's RK4
substeps), no joint damping (0.05 N m s on the planar arms, 0.003 on the Panda) and no joint
limits. Both start from the same IK / minimum-jerk guess. Each solution is costed with our cost
function along its own solver's trajectory: replaying crocoddyl's open-loop torques in our model
is no comparison, since the arms are open-loop unstable and the small model differences grow
(measured: 0.72 m end-effector error after 2.5 s on planar2).

Needs the bench environment (`make bench` builds .venv-bench with crocoddyl 3.2.1 and
pin 4.0.0: crocoddyl 3.2.1 beside pin 4.1.0 segfaults in ResidualModelFrameTranslation.calcDiff).
"""

from __future__ import annotations

import time

import numpy as np

from trajopt.ilqr import CasadiDiscrete, PinocchioDiscrete, ilqr
from trajopt.initial import pd_gains, reaching_guess
from trajopt.ocp import ReachWeights, reaching_ocp
from trajopt.robot import ArmModel, PinocchioRK4, arm_model
from trajopt.solve import Solver
from trajopt.transcription import transcribe

T = 50
WEIGHTS = ReachWeights(smoothness=0.0)


def crocoddyl_problem(am: ArmModel, x0: np.ndarray, target: np.ndarray, w: ReachWeights = WEIGHTS):
    """crocoddyl's ShootingProblem for the same reaching costs (crocoddyl halves squared norms)."""
    import crocoddyl

    r = am.robot
    s = r.spec
    state = crocoddyl.StateMultibody(r.pin_model)
    actuation = crocoddyl.ActuationModelFull(state)
    nu = actuation.nu
    axes = np.zeros(3)
    axes[list(s.task_axes)] = 1.0

    def reach(weight: float):
        res = crocoddyl.ResidualModelFrameTranslation(state, r.ee_frame_id, target, nu)
        return crocoddyl.CostModelResidual(state, crocoddyl.ActivationModelWeightedQuad(2.0 * weight * axes), res)

    running = crocoddyl.CostModelSum(state, nu)
    running.addCost("reach", reach(w.reach), 1.0)
    effort = crocoddyl.CostModelResidual(state, crocoddyl.ActivationModelWeightedQuad(2.0 * w.effort / s.tau_max**2),
                                         crocoddyl.ResidualModelControl(state, nu))
    running.addCost("effort", effort, 1.0)
    terminal = crocoddyl.CostModelSum(state, nu)
    terminal.addCost("reach_final", reach(w.reach_final), 1.0)
    vel = np.concatenate([np.zeros(s.nq), np.full(s.nq, 2.0 * w.final_velocity)])
    terminal.addCost("final_velocity", crocoddyl.CostModelResidual(
        state, crocoddyl.ActivationModelWeightedQuad(vel), crocoddyl.ResidualModelState(state, np.zeros(2 * s.nq), nu)),
        1.0)
    dmr = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, running)
    dmr.u_lb, dmr.u_ub = -s.tau_max, s.tau_max
    dmt = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, terminal)
    run_iam = crocoddyl.IntegratedActionModelRK(dmr, crocoddyl.RKType.four, s.dt)
    term_iam = crocoddyl.IntegratedActionModelRK(dmt, crocoddyl.RKType.four, 0.0)
    return crocoddyl.ShootingProblem(x0, [run_iam] * T, term_iam)


def solve_crocoddyl(am: ArmModel, x0: np.ndarray, target: np.ndarray, xs0: np.ndarray, us0: np.ndarray):
    import crocoddyl

    solver = crocoddyl.SolverBoxFDDP(crocoddyl_problem(am, x0, target))
    t0 = time.perf_counter()
    converged = solver.solve(list(xs0), list(us0), 200, False)
    wall = time.perf_counter() - t0
    return np.array(solver.xs), np.array(solver.us), wall, int(solver.iter), bool(converged)


def main() -> list[dict]:
    try:
        import crocoddyl  # noqa: F401
    except ImportError:
        return [{"robot": "-", "solver": "crocoddyl not installed: run `make bench` (it builds .venv-bench)",
                 "median time (ms)": None, "ratio to crocoddyl": None, "median cost diff vs crocoddyl": None}]
    rows = []
    for name in ("planar2", "panda"):
        am = arm_model(name)
        ocp = reaching_ocp(am, T=T, weights=WEIGHTS)
        model = PinocchioDiscrete(PinocchioRK4(am.robot)) if am.nq > 3 else CasadiDiscrete(am.discrete)
        ipopt = Solver(transcribe(ocp)) if name == "planar2" else None
        rng = np.random.default_rng(0)
        times: dict[str, list[float]] = {"crocoddyl box-FDDP": [], "ours: iLQR": [], "ours: IPOPT MS": []}
        costs: dict[str, list[float]] = {k: [] for k in times}
        for _ in range(5):
            q0 = am.robot.sample_initial_q(rng, 1)[0]
            target = am.robot.sample_targets(rng, 1)[0]
            x0 = np.concatenate([q0, np.zeros(am.nq)])
            xs0, us0 = reaching_guess(am, x0, target, T)
            xs_c, us_c, wall_c, _, _ = solve_crocoddyl(am, x0, target, xs0, us0)
            times["crocoddyl box-FDDP"].append(wall_c)
            costs["crocoddyl box-FDDP"].append(ocp.cost(xs_c, us_c, target))
            res = ilqr(ocp, model, x0, target, us0=us0, xs0=xs0, K0=pd_gains(am))
            times["ours: iLQR"].append(res.wall_time)
            costs["ours: iLQR"].append(res.cost)
            if ipopt is not None:
                sres = ipopt.solve(x0, target, init=(xs0, us0))
                times["ours: IPOPT MS"].append(sres.wall_time)
                costs["ours: IPOPT MS"].append(sres.cost)
        base_t = float(np.median(times["crocoddyl box-FDDP"]))
        base_c = np.array(costs["crocoddyl box-FDDP"])
        for label in times:
            if not times[label]:
                rows.append({"robot": name, "solver": f"{label}: not run (exact-Hessian IPOPT on the Panda took "
                             "~1 s per iteration; see bench_trajopt_dynamics)", "median time (ms)": None,
                             "ratio to crocoddyl": None, "median cost diff vs crocoddyl": None})
                continue
            rel = (np.array(costs[label]) - base_c) / base_c
            rows.append({"robot": name, "solver": label, "median time (ms)": 1e3 * float(np.median(times[label])),
                         "ratio to crocoddyl": float(np.median(times[label])) / base_t,
                         "median cost diff vs crocoddyl": float(np.median(rel))})
    return rows
