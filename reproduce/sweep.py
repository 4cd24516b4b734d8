"""`psuite sweep`: a reproduction over seeds and a grid of settings, as Ray tasks, summarised with
intervals.

    DIR/<config>/seed-<k>/results.json   each run's own results file (`run_reproduction`)
    DIR/<config>/seed-<k>/error.txt      the traceback of a run that failed
    DIR/summary.json                     per check and config over seeds: n, mean, IQM, 95 % intervals
    DIR/profiles.png                     performance profiles of the methods a reproduction compares

Ray is the engine: without an address it starts an embedded local Ray on this machine's cores;
with one (a head's `host:6379`, a Ray Client `ray://host:10001`, or `auto`) the same command
runs on an existing cluster, whose nodes need the suite installed and DIR on a shared file
system (`local_head` starts a head here). Each task pins torch's and the BLAS libraries'
threads (and the suite's worker processes) to its CPUs, because results depend on the thread
count, and records them in its results file. A rerun skips every seed whose results file is complete and
was made with the same settings, defaults included (a file that does not record them, or made
before a default changed, is run again), so a killed sweep loses only the seeds that were
running; a failed seed is reported with its traceback and does not stop the others. A seed
whose run, so resolved, is complete in another configuration's directory of the same DIR (a
tuning command re-run with an earlier default pinned) is copied from there, not run again.

summary.json's keys: name, command (the `psuite sweep` line that re-makes it), environment,
engine ("ray"), address, quick, seeds, configs, checks (per check and config: metric, config,
scope "per seed" | "over seeds" | "reported", n, missing, mean, iqm, ci_low, ci_high,
mean_ci_low, mean_ci_high, min, max, passed), comparisons (rliable's probability of
improvement p with its interval), failures, figures, compute (the seeds' wall times per config,
their total and the least time a sweep of them takes on this machine's cores: `compute`), passed,
this_run (tasks run, skipped, reused of them, wall time), and selection with `--select` (the configuration with
the best validation IQM) and withheld (the test metrics such a tuning sweep leaves out of its
summary, table and figures: its tuner sees no test number).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from policysearch.data.atomic import atomic_write
from reproduce.heldout import metric_role, select_by

ENGINE = "ray"
QUIET_RAY: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.ERROR, "log_to_driver": False}
"""`ray.init`'s keywords for a Ray this module starts (the sweep's embedded one, `local_head`'s)."""
_HOLD_HEAD = "import sys; from reproduce.sweep import hold_head; hold_head(int(sys.argv[1]))"


def parse_seeds(text: str) -> tuple[int, ...]:
    """"0-9", "0,2,5", "3" or "0-3,8" -> seeds in order, without repeats."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        lo, dash, hi = part.partition("-")
        try:
            rng = range(int(lo), int(hi) + 1) if dash else range(int(lo), int(lo) + 1)
        except ValueError as exc:
            raise ValueError(f"--seeds takes ranges like 0-9 or lists like 0,2,5; got {text!r}") from exc
        if len(rng) == 0 or rng.start < 0:
            raise ValueError(f"--seeds: {part!r} is empty or negative")
        seeds += [s for s in rng if s not in seeds]
    if not seeds:
        raise ValueError(f"--seeds gives no seeds: {text!r}")
    return tuple(seeds)


def parse_grid(items: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """["gps.kl_step=0.05,0.1", "dagger_tube=0.1"] -> {key: (values...)}."""
    grid: dict[str, tuple[str, ...]] = {}
    for item in items:
        key, eq, values = item.partition("=")
        if not eq or not key.strip() or not values.strip():
            raise ValueError(f"--set takes key=value[,value...], got {item!r}")
        if key.strip() in grid:
            raise ValueError(f"--set gives {key.strip()!r} twice")
        grid[key.strip()] = tuple(v.strip() for v in values.split(",") if v.strip())
    return grid


def configurations(grid: Mapping[str, Sequence[str]]) -> list[dict[str, str]]:
    """The grid's cartesian product, in a stable order ([{}] without a grid)."""
    keys = sorted(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))] or [{}]


def config_label(settings: Mapping[str, str]) -> str:
    """A directory-safe label of one configuration ("default" without settings)."""
    if not settings:
        return "default"
    return ",".join(f"{k}={v}" for k, v in sorted(settings.items())).replace("/", "_")


def _expected_config(name: str, settings: Mapping[str, str]) -> dict[str, str] | None:
    """Every setting a run of `name` with `settings` uses, defaults included (results.json's `config`)."""
    from reproduce import REGISTRY
    from reproduce.settings import resolved_settings

    return resolved_settings(REGISTRY[name].settings_type(), settings)


def complete_results(path: Path, name: str, seed: int, quick: bool, settings: Mapping[str, str],
                      config: Mapping[str, str] | None) -> dict[str, Any] | None:
    """The results file at `path` if it is a complete one of exactly this run, else None. The run
    is its `config`, every setting it reads with the defaults included, not the `--set` it was
    launched with: a file launched with other settings that resolve to the same run is complete
    (e.g. a tuning command that pins an earlier default's value, run where that value is the
    default); a file made before a default changed is not, unless the run never reads that
    setting, `settings.unread_fields`; one made before a setting was added,
    `settings.ADDED_LATER`, is when that setting is at the value the runs before it used."""
    from reproduce import REGISTRY
    from reproduce.settings import read_keys, recorded_config, unread_fields

    kind = REGISTRY[name].settings_type()
    try:
        r = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    unread = unread_fields(kind, settings)
    ok = (isinstance(r, dict) and r.get("name") == name and r.get("seed") == seed and r.get("quick") == quick
          and "passed" in r and "metrics" in r
          and read_keys(recorded_config(kind, r.get("config")), unread) == read_keys(config, unread))
    return r if ok else None


def single_command(name: str, seed: int, quick: bool, settings: Mapping[str, str], out: Path) -> str:
    """The `psuite reproduce` command that makes one seed of a sweep on its own."""
    args = ["psuite", "reproduce", name, *(["--quick"] if quick else []), "--seed", str(seed), "--out", str(out)]
    for k, v in sorted(settings.items()):
        args += ["--set", f"{k}={v}"]
    return shlex.join(args)


def seeds_text(seeds: Sequence[int]) -> str:
    """(0, 1, 2, 5) -> "0-2,5": what `parse_seeds` reads back."""
    parts: list[str] = []
    run: list[int] = []
    for s in [*seeds, None]:
        if s is not None and run and s == run[-1] + 1:
            run.append(s)
            continue
        if run:
            parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [] if s is None else [s]
    return ",".join(parts)


def describe_check(c: Mapping[str, Any], fmt: Callable[[Any], str] = str) -> str:
    """The check column of a summary record: the claim over seeds (and, where too few seeds have a
    value, that it is not decided), the seeds passing a per-seed check, or "reported"."""
    if c["scope"] == "over seeds":
        text = f"{c['statistic']} {c['op']} {fmt(c['reference'])}"
        if c["n"] < c.get("seeds_required", 0):
            text += f" (needs {c['seeds_required']} seeds, has {c['n']})"
        return text
    if c["scope"] == "reported":
        return f"reported ({c['missing']} seed(s) without a value)" if c.get("missing") else "reported"
    return f"{c.get('seeds_passed', '?')}/{c['n']} seeds pass"


def duration_text(seconds: float) -> str:
    """A wall time as people read it: seconds, minutes, or hours from 1.5 h."""
    if seconds >= 5400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"


def describe_compute(cost: Mapping[str, Any]) -> str:
    """One line of a summary's `compute` record ("" when no seed has a results file)."""
    per = cost.get("per_config") or {}
    if not per:
        return ""
    lo, hi = min(c["min"] for c in per.values()), max(c["max"] for c in per.values())
    return (f"each seed {duration_text(lo)} to {duration_text(hi)} (its run's wall time), "
            f"{duration_text(cost['seed_wall_total'])} in all; on {cost['parallel_tasks']} parallel task(s) the "
            f"sweep takes at least {duration_text(cost['least_sweep_wall'])}")


def sweep_command(spec: SweepSpec) -> str:
    """The `psuite sweep` command that runs (or re-summarises) `spec`."""
    args = ["psuite", "sweep", spec.name, "--seeds", seeds_text(spec.seeds), *(["--quick"] if spec.quick else [])]
    for k, values in spec.grid.items():
        args += ["--set", f"{k}={','.join(values)}"]
    if spec.select is not None:
        args += ["--select", spec.select]
    if spec.address is not None:
        args += ["--address", spec.address]
    if spec.cpus_per_task != 1:
        args += ["--cpus-per-task", str(spec.cpus_per_task)]
    return shlex.join([*args, "--out", str(spec.out)])


def run_seed(name: str, seed: int, quick: bool, settings: Mapping[str, str], out: str, threads: int) -> dict[str, Any]:
    """One seed of a sweep (the Ray task): threads pinned, the reproduction run, its results file
    written; an exception is caught, its traceback written to error.txt and returned."""
    os.environ["PSUITE_CPUS"] = str(threads)  # the suite's own worker processes and simulation threads
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    out_dir = Path(out)
    t0 = time.perf_counter()
    try:
        import torch
        from threadpoolctl import threadpool_limits

        from reproduce import REGISTRY
        from reproduce.framework import run_reproduction

        torch.set_num_threads(threads)
        with threadpool_limits(limits=threads):
            result = run_reproduction(name, REGISTRY[name].load(), seed=seed, quick=quick, out=out_dir,
                                      command=single_command(name, seed, quick, settings, out_dir), settings=settings,
                                      settings_type=REGISTRY[name].settings_type())
        (out_dir / "error.txt").unlink(missing_ok=True)
        return {"seed": seed, "settings": dict(settings), "ok": True, "passed": result.passed,
                "wall_time": time.perf_counter() - t0}
    except Exception as exc:
        tb = traceback.format_exc()
        with atomic_write(out_dir / "error.txt", "w") as f:
            f.write(tb)
        return {"seed": seed, "settings": dict(settings), "ok": False, "error": f"{type(exc).__name__}: {exc}",
                "traceback": tb, "wall_time": time.perf_counter() - t0}


@dataclass(frozen=True)
class SweepSpec:
    name: str
    seeds: tuple[int, ...]
    quick: bool
    out: Path
    grid: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    address: str | None = None
    """A Ray cluster to join (None: an embedded local Ray)."""
    cpus_per_task: int = 1
    select: str | None = None
    """A validation metric to choose the configuration by (the highest IQM over seeds); a test
    metric is refused (`reproduce.heldout.select_by`)."""


@dataclass
class SweepRun:
    spec: SweepSpec
    ran: list[dict[str, Any]]
    """The tasks run this time (seeds already complete are skipped)."""
    skipped: list[tuple[str, int]]
    """The seeds not run: complete already, or copied from a configuration beside (`reused`)."""
    summary: dict[str, Any]
    summary_path: Path
    reused: list[tuple[str, int, str]] = field(default_factory=list)
    """(configuration, seed, the configuration its files were copied from): `same_run_beside`."""


def run_sweep(spec: SweepSpec, *, progress: Callable[[int, int, str], None] | None = None,
              ray_init: Mapping[str, Any] | None = None) -> SweepRun:
    """Run the seeds and configurations of `spec` not yet complete, then summarise all of them."""
    from reproduce import REGISTRY
    from reproduce.settings import check_settings

    if spec.name not in REGISTRY:
        raise ValueError(f"unknown reproduction {spec.name!r}; registered: {', '.join(REGISTRY)}")
    if spec.cpus_per_task < 1:
        raise ValueError(f"--cpus-per-task must be at least 1, got {spec.cpus_per_task}")
    configs = configurations(spec.grid)
    for cfg in configs:
        check_settings(REGISTRY[spec.name].settings_type(), cfg, name=spec.name)
    if spec.select is not None and metric_role(spec.select) != "validation":
        select_by({}, spec.select, {})  # the error, before any work: a test metric, or not a validation one
    todo, skipped, reused = [], [], []
    for cfg in configs:
        expected = _expected_config(spec.name, cfg)
        for seed in spec.seeds:
            d = spec.out / config_label(cfg) / f"seed-{seed}"
            if complete_results(d / "results.json", spec.name, seed, spec.quick, cfg, expected) is not None:
                skipped.append((config_label(cfg), seed))
            elif (source := same_run_beside(spec, cfg, seed, expected)) is not None:
                _copy_seed(source, d)
                skipped.append((config_label(cfg), seed))
                reused.append((config_label(cfg), seed, source.parent.name))
            else:
                todo.append((cfg, seed, d))
    ran: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    if todo:
        ran = _run_on_ray(spec, todo, progress, ray_init or {})
    summary = summarize(spec, configs)
    # This invocation: the tasks it ran and its wall time (Ray's start and the summary included).
    summary["this_run"] = {"tasks": len(ran), "skipped": len(skipped), "reused": len(reused),
                           "wall_time": time.perf_counter() - t0}
    path = spec.out / "summary.json"
    with atomic_write(path, "w") as f:
        json.dump(summary, f, indent=2)
    return SweepRun(spec, ran, skipped, summary, path, reused)


def same_run_beside(spec: SweepSpec, cfg: Mapping[str, str], seed: int,
                    expected: Mapping[str, str] | None) -> Path | None:
    """A seed directory of another configuration of the same `--out` whose results file is a
    complete one of this run (`complete_results`: the same settings resolved, e.g. a tuning
    command run again with an earlier default pinned, beside the directory it ran in before the
    default changed), or None."""
    here = config_label(cfg)
    for p in sorted(spec.out.glob(f"*/seed-{seed}/results.json")):
        if p.parent.parent.name != here and complete_results(p, spec.name, seed, spec.quick, cfg, expected):
            return p.parent
    return None


def _copy_seed(source: Path, dest: Path) -> None:
    """Copy a seed directory to `dest` whole or not at all (a partial copy is never left)."""
    tmp = dest.with_name(f".{dest.name}.copying")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(source, tmp)
    shutil.rmtree(dest, ignore_errors=True)
    os.replace(tmp, dest)


def _run_on_ray(spec: SweepSpec, todo: list[tuple[dict[str, str], int, Path]],
                progress: Callable[[int, int, str], None] | None, ray_init: Mapping[str, Any]) -> list[dict[str, Any]]:
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = dict(QUIET_RAY)
        if spec.address is None:
            kwargs["num_cpus"] = os.cpu_count()
        ray.init(address=spec.address, **{**kwargs, **ray_init})
    try:
        task = ray.remote(num_cpus=spec.cpus_per_task)(run_seed)
        pending = {task.remote(spec.name, seed, spec.quick, cfg, str(d), spec.cpus_per_task): (cfg, seed, d)
                   for cfg, seed, d in todo}
        results: list[dict[str, Any]] = []
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            cfg, seed, d = pending.pop(done[0])
            try:
                res = ray.get(done[0])
            except Exception as exc:  # the worker or Ray itself died (killed, out of memory): no task wrote it
                res = lost_task(d, seed, cfg, exc)
            results.append(res)
            if progress is not None:
                state = "done" if res["ok"] else f"FAILED ({res['error']})"
                progress(len(results), len(todo), f"{config_label(cfg)} seed {seed} {state}")
        return results
    finally:
        if started_here:
            ray.shutdown()


def lost_task(out_dir: Path, seed: int, settings: Mapping[str, str], exc: BaseException) -> dict[str, Any]:
    """A task that returned nothing (its worker or Ray itself died): its error.txt written, as a
    failed run's is, so that the summary lists it as failed; the task's result record."""
    error = f"{type(exc).__name__}: {exc}"
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_write(out_dir / "error.txt", "w") as f:
        f.write(f"{error}\n")
    return {"seed": seed, "settings": dict(settings), "ok": False, "error": error, "traceback": str(exc)}


def hold_head(num_cpus: int) -> None:
    """`local_head`'s child: start a Ray head, print its address, and stop it when stdin closes."""
    import ray

    ray.init(num_cpus=num_cpus, **QUIET_RAY)
    print(ray.get_runtime_context().gcs_address, flush=True)
    sys.stdin.read()
    ray.shutdown()


@contextlib.contextmanager
def local_head(num_cpus: int | None = None) -> Iterator[str]:
    """A Ray head node on this machine, held by a child process, for sweeps to join with
    `address=` (`--address`): yields its address and stops it (and only it) on exit.

    The command-line equivalent is `ray start --head`, but `ray stop` stops every Ray on the
    machine; the benchmark and the tests use this one.
    """
    cpus = num_cpus or os.cpu_count() or 1
    with tempfile.TemporaryFile("w+") as err:  # a file, not a pipe nobody reads while the head runs
        child = subprocess.Popen([sys.executable, "-c", _HOLD_HEAD, str(cpus)], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, stderr=err, text=True)
        try:
            address = child.stdout.readline().strip() if child.stdout else ""
            if not address:
                child.wait(timeout=60)
                err.seek(0)
                raise RuntimeError(f"the local Ray head did not start (exit code {child.returncode}):\n{err.read()}")
            yield address
        finally:
            if child.stdin:
                child.stdin.close()
            try:
                child.wait(timeout=60)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()


# --- the summary -------------------------------------------------------------------------------


def _load(out: Path, name: str, quick: bool, seeds: Sequence[int], cfg: Mapping[str, str]) -> dict[int, dict]:
    found = {}
    expected = _expected_config(name, cfg)
    for seed in seeds:
        p = out / config_label(cfg) / f"seed-{seed}" / "results.json"
        if (r := complete_results(p, name, seed, quick, cfg, expected)) is not None:
            found[seed] = r
    return found


def _check_passes(spec: Mapping[str, Any], value: Any) -> bool:
    from reproduce.framework import evaluate_check

    return evaluate_check({**spec, "metric": "_"}, {"_": value}, quick=False).passed


def summarize(spec: SweepSpec, configs: Sequence[Mapping[str, str]]) -> dict[str, Any]:
    """summary.json's content (module docstring): per check and config, over the seeds found."""
    from reproduce.framework import applies, environment, load_references
    from reproduce.statistics import interval_estimates, probability_of_improvement

    refs = load_references(spec.name)
    hidden = _withheld(refs) if spec.select is not None else set()
    per_seed = [c for c in refs["checks"] if applies(c, spec.quick) and c["metric"] not in hidden]
    over = [{**c, **(c.get("quick", {}) if spec.quick else {})} for c in refs.get("over_seeds", [])
            if not (spec.quick and c.get("full_only")) and c["metric"] not in hidden]
    report = [m for m in refs.get("report", []) if m not in hidden]
    compared = [c for c in refs.get("comparisons", []) if not {c["better"], c["worse"]} & hidden]
    checks, comparisons, failures, walls = [], [], [], {}
    for cfg in configs:
        runs = _load(spec.out, spec.name, spec.quick, spec.seeds, cfg)
        label = config_label(cfg)
        walls[label] = [float(runs[s]["wall_time"]) for s in sorted(runs) if "wall_time" in runs[s]]
        for seed in spec.seeds:
            err = spec.out / label / f"seed-{seed}" / "error.txt"
            if seed not in runs and err.exists():
                failures.append({"config": label, "seed": seed, "error": err.read_text().strip().splitlines()[-1]})
        seeds = sorted(runs)
        for c in per_seed:
            values = [runs[s]["metrics"].get(c["metric"]) for s in seeds]
            passed = [next((x["passed"] for x in runs[s]["checks"] if x["metric"] == c["metric"]), False)
                      for s in seeds]
            checks.append({"metric": c["metric"], "config": label, "scope": "per seed", **interval_estimates(values),
                           "seeds_passed": int(sum(passed)), "passed": bool(seeds) and all(passed)})
        for c in over:
            values = [runs[s]["metrics"].get(c["metric"]) for s in seeds]
            stats = interval_estimates(values)
            statistic = c.get("statistic", "iqm")
            need = int(c.get("seeds", refs.get("seeds", 1))) if not spec.quick else 1
            ok = stats["n"] >= need and stats.get(statistic) is not None and _check_passes(c, stats[statistic])
            checks.append({"metric": c["metric"], "config": label, "scope": "over seeds", **stats,
                           "statistic": statistic, "op": c["op"], "reference": c.get("reference"),
                           "tolerance": c.get("tolerance", 0.0), "kind": c["kind"], "source": c["source"],
                           "seeds_required": need, "passed": bool(ok)})
        for metric in report:
            values = [runs[s]["metrics"].get(metric) for s in seeds]
            checks.append({"metric": metric, "config": label, "scope": "reported", **interval_estimates(values),
                           "passed": True})
        for comp in compared:
            if spec.quick and comp.get("full_only"):
                continue
            x = [runs[s]["metrics"].get(comp["better"]) for s in seeds]
            y = [runs[s]["metrics"].get(comp["worse"]) for s in seeds]
            poi = probability_of_improvement(x, y)
            rec = {"comparison": comp["label"], "config": label, "better": comp["better"], "worse": comp["worse"],
                   **poi}
            if "check" in comp:
                stat = comp["check"].get("statistic", "p")
                rec["passed"] = poi.get(stat) is not None and _check_passes(comp["check"], poi[stat])
                rec["check"] = comp["check"]
            comparisons.append(rec)
    profiled = (refs.get("profiles") or {}).get("methods", {}).values()
    figures = [] if set(profiled) & hidden else _profiles(spec, refs, configs)
    out: dict[str, Any] = {"name": spec.name, "command": sweep_command(spec), "environment": environment(),
                           "engine": ENGINE, "address": spec.address, "quick": spec.quick,
           "seeds": list(spec.seeds), "configs": [dict(c) for c in configs], "checks": checks,
           "comparisons": comparisons, "failures": failures, "figures": figures,
           "compute": compute(walls, spec.cpus_per_task),
           "passed": all(c["passed"] for c in checks) and all(c.get("passed", True) for c in comparisons)
           and not failures}
    if spec.select is not None:
        out["selection"] = selection(spec, configs)
        out["withheld"] = sorted(hidden)
    return out


def _withheld(refs: Mapping[str, Any]) -> set[str]:
    """The test metrics among a reproduction's checks, reports, comparisons and profiles: what a
    tuning sweep (--select) leaves out of its summary, table and figures, so that its tuner sees
    no test number (the seeds' own results files keep them)."""
    names = [c["metric"] for c in [*refs["checks"], *refs.get("over_seeds", [])]] + list(refs.get("report", []))
    names += [m for c in refs.get("comparisons", []) for m in (c["better"], c["worse"])]
    names += list((refs.get("profiles") or {}).get("methods", {}).values())
    return {m for m in names if metric_role(m) == "test"}


def compute(walls: Mapping[str, Sequence[float]], cpus_per_task: int = 1,
            cpus: int | None = None) -> dict[str, Any]:
    """What the seeds found cost, from their results files' wall times (each run's own, measured
    as it ran, beside whatever else shared the machine): per config the seeds' n, min, max and
    total (s); over all, the total and the least wall time a sweep of them can take on `cpus`
    cores (this machine's by default), `cpus_per_task` each: the longer of the longest seed and
    the total spread evenly over the parallel tasks."""
    per = {k: {"n": len(w), "min": min(w), "max": max(w), "total": sum(w)} for k, w in walls.items() if w}
    every = [x for w in walls.values() for x in w]
    slots = max(1, (cpus or os.cpu_count() or 1) // cpus_per_task)
    total = sum(every)
    return {"per_config": per, "seed_wall_total": total, "parallel_tasks": slots,
            "least_sweep_wall": max([total / slots, *every]) if every else 0.0}


def selection(spec: SweepSpec, configs: Sequence[Mapping[str, str]]) -> dict[str, Any]:
    """The configuration with the highest IQM over seeds of the validation metric `spec.select`;
    none (best None, `incomplete` naming the configurations short of seeds) unless every
    configuration has a complete results file for every seed: a grid point that did not run is
    not a choice lost."""
    from reproduce.statistics import interval_estimates

    assert spec.select is not None
    stats: dict[str, dict[str, Any]] = {}
    roles: dict[str, str] = {}
    incomplete: dict[str, int] = {}  # configuration: seeds with a results file, where fewer than the sweep's
    for cfg in configs:
        runs = _load(spec.out, spec.name, spec.quick, spec.seeds, cfg)
        for r in runs.values():
            roles.update(r.get("metric_roles", {}))
        stats[config_label(cfg)] = interval_estimates([r["metrics"].get(spec.select) for r in runs.values()])
        if len(runs) < len(spec.seeds):
            incomplete[config_label(cfg)] = len(runs)
    iqm = {k: (v["iqm"] if v["iqm"] is not None else float("nan")) for k, v in stats.items()}
    best = None if incomplete else select_by(iqm, spec.select, roles)
    return {"metric": spec.select, "statistic": "iqm", "best": best, "incomplete": incomplete,
            "settings": next((dict(c) for c in configs if config_label(c) == best), None),
            "by_config": {k: {s: v[s] for s in ("n", "iqm", "ci_low", "ci_high")} for k, v in stats.items()}}


def _profiles(spec: SweepSpec, refs: Mapping[str, Any], configs: Sequence[Mapping[str, str]]) -> list[str]:
    """Performance profiles of the methods the reproduction compares (its `profiles` entry)."""
    prof = refs.get("profiles")
    if not prof:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from reproduce.framework import save_figure
    from reproduce.statistics import performance_profiles

    files = []
    for cfg in configs:
        runs = _load(spec.out, spec.name, spec.quick, spec.seeds, cfg)
        if not runs:
            continue
        scores = {m: [r["metrics"].get(k) for r in runs.values()] for m, k in prof["methods"].items()}
        lo, hi = prof.get("range", (0.0, 1.0))
        taus = np.linspace(float(lo), float(hi), 101)
        point, ci = performance_profiles(scores, taus)
        fig, ax = plt.subplots(figsize=(6.5, 4))
        for method, p in point.items():
            ax.plot(taus, p, label=method)
            ax.fill_between(taus, ci[method][0], ci[method][1], alpha=0.15)
        ax.set_xlabel(prof.get("xlabel", "score"))
        ax.set_ylabel("fraction of seeds with score > tau")
        ax.set_title(f"{spec.name} ({config_label(cfg)}), {len(runs)} seeds, 95 % intervals")
        ax.legend(fontsize=8)
        fig.tight_layout()
        name = "profiles.png" if len(configs) == 1 else f"profiles-{config_label(cfg)}.png"
        save_figure(fig, spec.out / name)
        plt.close(fig)
        files.append(name)
    return files
