"""`psuite sweep` on Ray against a sequential loop, same seeds, same run:

- 8 seeds of the quick lqr-exact reproduction, one after another in this process
  (`reproduce.sweep.run_seed`, threads pinned to 1 as in a sweep task), then the sweep's
  summary (`summarize`: the same rliable intervals), against
  `reproduce.sweep.run_sweep` over the same seeds on an embedded local Ray (one CPU per task),
  end to end: starting Ray, the workers' imports, the summary and shutting Ray down included.
  The ratio sequential / Ray is the speed-up (2 cores here: at most 2);
- Ray's own costs: `ray.init`, `ray.shutdown`, and the round trip of a trivial task once the
  workers are up; with the summary's time (serial on both sides) they bound the ratio: the
  last row is sequential / (the seeds' walls spread over the cores + ray.init + ray.shutdown +
  the summary), the speed-up if Ray cost nothing else;
- the same sweep joining a Ray already running on this machine (`address=`, as `--address` joins
  a cluster; the head is started before the clock and stopped after it): what the sweep costs
  when Ray's start and stop are not its own. Its workers still start and import the suite;
- what the cores themselves give: the same seeds in a plain process pool (spawned, as many
  processes as cores, no Ray), end to end, and each seed's own wall there against its wall
  alone. Two seeds at once on two cores need not each run as fast as one alone (shared caches,
  memory bandwidth, a virtual machine's cores); a seed's wall alone over its wall run together
  (medians), times the cores, is the speed-up this machine allows any engine on this work.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

SEEDS = tuple(range(8))
NAME = "lqr-exact"


def _sequential(out: Path) -> tuple[float, list[float], float]:
    """The seeds one after another, then the same summary the sweep writes (rliable intervals):
    (total wall, each seed's wall, the summary's wall)."""
    from reproduce.sweep import SweepSpec, run_seed, summarize

    walls = []
    t0 = time.perf_counter()
    for seed in SEEDS:
        res = run_seed(NAME, seed, True, {}, str(out / "default" / f"seed-{seed}"), 1)
        if not res["ok"]:
            raise RuntimeError(f"{NAME} seed {seed} failed:\n{res['traceback']}")
        walls.append(res["wall_time"])
    t1 = time.perf_counter()
    summarize(SweepSpec(NAME, SEEDS, True, out), [{}])
    t2 = time.perf_counter()
    return t2 - t0, walls, t2 - t1


def _on_ray(out: Path) -> tuple[float, bool]:
    from reproduce.sweep import SweepSpec, run_sweep

    t0 = time.perf_counter()
    run = run_sweep(SweepSpec(NAME, SEEDS, True, out))
    return time.perf_counter() - t0, bool(run.summary["passed"])


def _joined(out: Path) -> tuple[float, bool]:
    from reproduce.sweep import SweepSpec, local_head, run_sweep

    with local_head() as address:
        t0 = time.perf_counter()
        run = run_sweep(SweepSpec(NAME, SEEDS, True, out, address=address))
        wall = time.perf_counter() - t0
    return wall, bool(run.summary["passed"])


def _pool(out: Path) -> tuple[float, list[float]]:
    """The seeds in a plain spawned process pool, one process per core: (total wall, each seed's
    own wall as `run_seed` measured it)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from reproduce.sweep import run_seed

    cpus = min(os.cpu_count() or 1, len(SEEDS))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(cpus, mp_context=mp.get_context("spawn")) as pool:
        res = list(pool.map(run_seed, [NAME] * len(SEEDS), SEEDS, [True] * len(SEEDS), [{}] * len(SEEDS),
                            [str(out / "default" / f"seed-{s}") for s in SEEDS], [1] * len(SEEDS)))
    wall = time.perf_counter() - t0
    for r in res:
        if not r["ok"]:
            raise RuntimeError(f"{NAME} seed {r['seed']} failed in the pool:\n{r['traceback']}")
    return wall, [r["wall_time"] for r in res]


def _ray_overheads(n: int = 200) -> tuple[float, float, float]:
    import ray

    from reproduce.sweep import QUIET_RAY

    t0 = time.perf_counter()
    ray.init(num_cpus=os.cpu_count(), **QUIET_RAY)
    init = time.perf_counter() - t0

    @ray.remote(num_cpus=1)
    def nothing() -> None:
        return None

    ray.get([nothing.remote() for _ in range(4)])  # workers started
    t0 = time.perf_counter()
    for _ in range(n):
        ray.get(nothing.remote())
    per_task = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    ray.shutdown()
    return init, per_task, time.perf_counter() - t0


def main() -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        seq, walls, summary = _sequential(Path(tmp) / "sequential")
        par, passed = _on_ray(Path(tmp) / "ray")
        joined, joined_passed = _joined(Path(tmp) / "joined")
        pool, together = _pool(Path(tmp) / "pool")
    init, per_task, shutdown = _ray_overheads()
    cpus = os.cpu_count() or 1
    workers = min(cpus, len(SEEDS))
    spread = sum(walls) / workers
    # medians: a process's first seed also imports the suite (once in the loop, once per pool process)
    alone, paired = float(np.median(walls)), float(np.median(together))
    allowed = workers * alone / paired
    return [
        {"what": f"{len(SEEDS)} quick {NAME} seeds, one after another", "wall (s)": seq,
         "note": f"per seed {min(walls):.2f}-{max(walls):.2f} s"},
        {"what": f"the same seeds, psuite sweep on Ray ({cpus} CPUs, 1 per task)", "wall (s)": par,
         "note": f"summary passed: {passed}; the seeds' walls over {cpus} cores {spread:.1f} s"},
        {"what": "ratio sequential / Ray (target >= 1.7 on 2 cores)", "wall (s)": seq / par, "note": ""},
        {"what": "ray.init (embedded local)", "wall (s)": init, "note": ""},
        {"what": "ray.shutdown", "wall (s)": shutdown, "note": ""},
        {"what": "a trivial task's round trip, workers up", "wall (s)": per_task,
         "note": f"{1e3 * per_task:.2f} ms per task"},
        {"what": "the summary (its bootstrap intervals; serial on both sides)", "wall (s)": summary, "note": ""},
        {"what": "bound on the ratio from these costs", "wall (s)": seq / (spread + init + shutdown + summary),
         "note": "sequential / (seeds over the cores + ray.init + ray.shutdown + summary)"},
        {"what": "the same sweep joining a Ray already running here (address=)", "wall (s)": joined,
         "note": f"summary passed: {joined_passed}; Ray's start and stop not on the clock"},
        {"what": "ratio sequential / joined", "wall (s)": seq / joined, "note": "not the target row: "
         "that one counts Ray's start"},
        {"what": f"the same seeds in a plain process pool ({workers} spawned, no Ray)",
         "wall (s)": pool, "note": f"ratio sequential / pool {seq / pool:.2f}"},
        {"what": "a seed's wall run together in the pool / alone (medians)", "wall (s)": paired / alone,
         "note": f"per seed {min(together):.2f}-{max(together):.2f} s together"},
        {"what": "the speed-up the cores allow this work", "wall (s)": allowed,
         "note": f"{workers} x (a seed's wall alone / together); Ray's ratio above against it"},
    ]
