"""Golden outputs: what the suite's solvers print for fixed problems, kept as files so that a change
to their numbers is a decision, not an accident.

    plans.npz          the expert demonstrations' plans, gains and executed episodes (planar2 x 8,
                       panda x 2, seed 0), iLQR's cost and regulariser per iteration on one reach
                       per arm (exact and Gauss-Newton Hessians), the costs our iLQR reaches on the
                       crocoddyl benchmark's problems (`benchmarks/bench_crocoddyl.py`), TVLQR on a
                       random system and the exact LQR's Riccati gains; tests hold the code to
                       it at 1e-12 (relative, where values exceed 1).
    ilqr_<arm>.json    iLQR's iteration log (cost, regulariser, accepted step) on that reach.
    gps_iteration.json two iterations of MDGPS (and its variants) on 4 planar2 conditions.
    environment.json   the processor, pins and packages that wrote them (see `environment`).

The numbers are those of the pinned numerics (`policysearch/numerics.py`: OpenBLAS, numpy, ATen
and oneDNN on the kernels of an AVX2+FMA host; MKL and numba still choose by the host).
`tests/conftest.py` pins them before anything loads numpy, and this script does when run;
`make install` takes the package versions of `constraints.txt`. environment.json says on which
processor the files were written; whether they hold on a processor of another kind (an AVX-512
Xeon) is for that host's test run to show, and a failure names what differs from
environment.json.

Regenerate (a conscious act: the tests then hold the code to the new numbers):

    .venv/bin/python tests/golden/golden.py
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def _load(path: Path) -> Any:
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


if __name__ == "__main__":  # the files are written under the pins, which must precede numpy
    _load(HERE.parents[1] / "policysearch" / "numerics.py").pin()

import numpy as np  # noqa: E402

from policysearch.arm.model import load_robot  # noqa: E402
from policysearch.envs.lqr import default_problem  # noqa: E402
from policysearch.gps.mdgps import GPS, GPSConfig  # noqa: E402
from trajopt.demos import DemoConfig, generate_demos  # noqa: E402
from trajopt.dynamics import arm_model  # noqa: E402
from trajopt.ilqr import ILQRConfig, ilqr  # noqa: E402
from trajopt.initial import pd_gains, reaching_guess  # noqa: E402
from trajopt.models import discrete_model  # noqa: E402
from trajopt.ocp import ReachWeights, reaching_ocp  # noqa: E402
from trajopt.tvlqr import tvlqr  # noqa: E402

HESSIANS = ("exact", "gauss_newton")


def _bench_crocoddyl() -> Any:
    return _load(HERE.parents[1] / "benchmarks" / "bench_crocoddyl.py")


def environment() -> dict[str, Any]:
    """What the numbers depend on besides the code: the processor, the BLAS kernels, the pins and
    the package versions (without the thread counts, which the tests set)."""
    import importlib.metadata as md

    from reproduce.framework import environment as env

    record = env()
    packages = {d.metadata["Name"].lower(): d.version for d in md.distributions()}
    return {**{k: record[k] for k in ("python", "cpu", "blas", "numerics")}, "packages": dict(sorted(packages.items()))}


def differences() -> str:
    """How this machine differs from the one that wrote the files (for a failing test's message)."""
    path = HERE / "environment.json"
    if not path.exists():
        return "environment.json is missing: regenerate the golden files"
    then, now = json.loads(path.read_text()), environment()
    diff = [f"{key}: written with {then.get(key)!r}, here {now[key]!r}"
            for key in now if key != "packages" and then.get(key) != now[key]]
    old = then.get("packages", {})
    diff += [f"{pkg} {old.get(pkg)} there, {v} here" for pkg, v in now["packages"].items() if old.get(pkg) != v]
    return "; ".join(diff) if diff else "the same processor, pins and packages as environment.json"


def ilqr_reach(robot: str, hessian: str):
    """iLQR on one reach of `robot` (start and target from seed 1), from the IK guess."""
    am = arm_model(robot)
    ocp = reaching_ocp(am)
    rng = np.random.default_rng(1)
    q0, target = am.robot.sample_initial_q(rng, 1)[0], am.robot.sample_targets(rng, 1)[0]
    x0 = np.concatenate([q0, np.zeros(am.nq)])
    xs0, us0 = reaching_guess(am, x0, target, ocp.T)
    return ilqr(ocp, discrete_model(am), x0, target, us0=us0, xs0=xs0, K0=pd_gains(am),
                config=ILQRConfig(hessian=hessian))


def plans() -> dict[str, np.ndarray]:
    """The arrays of plans.npz (module docstring)."""
    out: dict[str, np.ndarray] = {}
    for robot, n in (("planar2", 8), ("panda", 2)):
        d = generate_demos(DemoConfig(robot=robot, n_episodes=n, seed=0, n_workers=1))
        for key in ("x_ref", "u_ref", "K"):
            out[f"demos_{robot}_{key}"] = np.stack([tr.infos[key] for tr in d])
        out[f"demos_{robot}_obs"] = np.stack([tr.obs for tr in d])
        out[f"demos_{robot}_acts"] = np.stack([tr.acts for tr in d])
        out[f"demos_{robot}_cost"] = np.array([float(tr.episode_info["cost"]) for tr in d])
        out[f"demos_{robot}_iterations"] = np.array([int(tr.episode_info["iterations"]) for tr in d])
    for robot in ("planar2", "panda"):
        for hessian in HESSIANS:
            r = ilqr_reach(robot, hessian)
            key = f"ilqr_{robot}_{hessian}"
            out[key + "_costs"] = np.array([log.cost for log in r.trace if log.iteration == 0 or log.step is not None])
            out[key + "_mus"] = np.array([log.regularization for log in r.trace])
            out[key + "_xs"], out[key + "_us"], out[key + "_K"] = r.xs, r.us, r.K
            out[key + "_iterations"] = np.array(r.iterations)
    bench = _bench_crocoddyl()
    for robot in ("planar2", "panda"):
        am = arm_model(robot)
        twin = bench.crocoddyl_twin(am)
        ocp, model = bench.twin_ocp(twin), discrete_model(twin)
        rng = np.random.default_rng(0)
        costs: dict[str, list[float]] = {h: [] for h in HESSIANS}
        for _ in range(5):  # the benchmark's five problems
            q0, target = am.robot.sample_initial_q(rng, 1)[0], am.robot.sample_targets(rng, 1)[0]
            x0 = np.concatenate([q0, np.zeros(am.nq)])
            xs0, us0 = reaching_guess(twin, x0, target, bench.T)
            for h in HESSIANS:
                res = ilqr(ocp, model, x0, target, us0=us0, xs0=xs0, K0=pd_gains(twin), config=ILQRConfig(hessian=h))
                costs[h].append(res.cost)
        for h, c in costs.items():
            out[f"croc_{robot}_{h}"] = np.array(c)
    rng = np.random.default_rng(2)
    A, B = np.eye(4) + 0.1 * rng.standard_normal((30, 4, 4)), rng.standard_normal((30, 4, 2))
    Q, R = np.diag([10.0, 10, 1, 1]), np.diag([0.1, 0.2])
    out["tvlqr_K"], out["tvlqr_P"] = tvlqr(A, B, Q, R, 10 * Q)
    out["lqr_riccati_K"], out["lqr_riccati_P"] = default_problem(n=3, m=2, T=25, seed=4, gamma=0.95).riccati_gains()
    return out


def ilqr_log(robot: str) -> dict[str, list[dict[str, Any]]]:
    """iLQR's iteration logs on the reach of `ilqr_reach`, per Hessian."""
    return {h: [dataclasses.asdict(log) for log in ilqr_reach(robot, h).trace] for h in HESSIANS}


GPS_VARIANTS = {"model": {}, "fitted": {"dynamics": "fitted"}, "trajectory_kl": {"variant": "trajectory_kl"}}
GPS_FIELDS = ("env_steps", "sample_distance", "train_success", "kl", "eta", "repairs", "s_step_loss", "rejected")


def gps_iterations() -> dict[str, list[dict[str, float]]]:
    """Two MDGPS iterations per variant on 4 planar2 conditions (demos seed 3, no smoothness term)."""
    weights = ReachWeights(smoothness=0.0)
    demos = generate_demos(DemoConfig(n_episodes=4, seed=3, n_workers=1, weights=weights))
    robot = load_robot("planar2")
    out = {}
    for tag, kw in GPS_VARIANTS.items():
        cfg = GPSConfig(n_iterations=2, samples_per_condition=2, kl_step=0.2, weights=weights, **kw)
        res = GPS.from_demos(robot, demos, cfg, seed=0).train()
        out[tag] = [{**{k: float(getattr(h, k)) for k in GPS_FIELDS},
                     "train_final_distance": float(h.extras["train_final_distance"])} for h in res.history]
    return out


def main() -> None:
    np.savez(HERE / "plans.npz", **plans())
    for robot in ("planar2", "panda"):
        (HERE / f"ilqr_{robot}.json").write_text(json.dumps(ilqr_log(robot), indent=1) + "\n")
    (HERE / "gps_iteration.json").write_text(json.dumps(gps_iterations(), indent=1) + "\n")
    (HERE / "environment.json").write_text(json.dumps(environment(), indent=1) + "\n")
    print(f"wrote {', '.join(p.name for p in sorted(HERE.glob('*.*')) if p.suffix in ('.npz', '.json'))}",
          file=sys.stderr)


if __name__ == "__main__":
    main()
