"""`psuite`: the suite's command line (typer + rich).

The CLI is the application layer: it sits above every package (it is the one place that turns
algorithm callbacks into progress bars and results into tables), so it lives in `reproduce`,
which nothing else imports.

User errors (a bad argument, a missing or malformed file, an output that exists) print one line,
`psuite: error: ...`, and exit with status 2; `--debug` (anywhere on the command line) shows the
traceback instead. Every argument and output path is checked before any work starts.
"""

from __future__ import annotations

import os
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

app = typer.Typer(
    name="psuite",
    help="Policy search and imitation learning on robot arms: reproductions, demos and tools.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
# Piped output (logs, CI, README captures) gets 120 columns instead of rich's default 80.
# No emoji codes: settings such as `methods=dart:dagger` print as given, not with a dagger glyph.
console = Console(width=None if sys.stdout.isatty() else 120, emoji=False)
USER_ERRORS = (ValueError, TypeError, FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError,
               PermissionError, ImportError)
"""What a user's input causes (bad values, missing, malformed or existing files, a missing extra):
one line, exit 2. Anything else is a bug and keeps its traceback."""
ROBOT_NAMES = ("planar2", "planar3", "panda")


@app.callback()
def _root(debug: Annotated[bool, typer.Option("--debug", help="Show the traceback of an error.")] = False) -> None:
    """Policy search and imitation learning on robot arms: reproductions, demos and tools."""


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists():
        p = p.parent
    return p


def _check_writable(path: Path, option: str) -> None:
    """The nearest existing ancestor of `path` must be a writable directory."""
    base = _nearest_existing(path)
    if not base.is_dir():
        raise NotADirectoryError(f"{option} {path}: {base} is a file, not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise PermissionError(f"{option} {path}: {base} is not writable")


def output_file(path: Path, *, overwrite: bool, option: str = "--out") -> Path:
    """Check an output file path before any work: not a directory, not existing unless
    `overwrite`, in a writable place."""
    if path.is_dir():
        raise IsADirectoryError(f"{option} {path} is a directory; give a file name (e.g. {path / 'data.npz'})")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{option} {path} exists; pass --overwrite to replace it")
    _check_writable(path, option)
    return path


def output_dir(path: Path, *, option: str = "--out") -> Path:
    """Check an output directory before any work: not a file, in a writable place."""
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{option} {path} exists and is not a directory")
    _check_writable(path, option)
    return path


def _robot(name: str) -> str:
    if name not in ROBOT_NAMES:
        raise ValueError(f"--robot must be one of {', '.join(ROBOT_NAMES)}, got {name!r}")
    return name


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def print_rows(title: str, rows: list[dict[str, Any]]) -> None:
    """A list of dicts as a rich table (column order from the first row)."""
    if not rows:
        return
    table = Table(title=title)
    for col in rows[0]:
        table.add_column(str(col))
    for row in rows:
        table.add_row(*(_fmt(row.get(c)) for c in rows[0]))
    console.print(table)


class ProgressBar:
    """Adapts the reproduce/algorithm `progress(message, fraction)` callback to a rich bar. When
    the console is not a terminal (a log file, CI), rich draws no bar, so the bar also prints a
    plain line (elapsed time, message, percentage), at most one every `LOG_EVERY_S` seconds."""

    LOG_EVERY_S = 30.0

    def __init__(self, progress: Progress, description: str,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.progress = progress
        self.task = progress.add_task(description, total=1.0)
        self.clock = clock
        self.start = self.clock()
        self.last_line = -float("inf")

    def __call__(self, message: str, fraction: float) -> None:
        fraction = max(0.0, min(1.0, fraction))
        self.progress.update(self.task, completed=fraction, description=message)
        now = self.clock()
        if not self.progress.console.is_terminal and now - self.last_line >= self.LOG_EVERY_S:
            self.last_line = now
            self.progress.console.print(f"[{now - self.start:6.0f} s] {message} ({100 * fraction:.0f} %)",
                                        markup=False, highlight=False)


def _description() -> TextColumn:
    """A progress bar's message column, plain text: a message naming settings (`dart:dagger`,
    `[...]`) prints as given, neither as an emoji nor as markup."""
    return TextColumn("{task.description}", style="bold", markup=False)


def _progress() -> Progress:
    return Progress(_description(), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                    TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(), console=console, transient=False)


@app.command()
def reproduce(
    name: Annotated[str | None, typer.Argument(help="Registered reproduction (see --list).")] = None,
    list_: Annotated[bool, typer.Option("--list", help="List the registered reproductions.")] = False,
    quick: Annotated[bool, typer.Option("--quick", help="The small version that runs in CI.")] = False,
    seed: Annotated[int, typer.Option(min=0, help="Master seed.")] = 0,
    out: Annotated[Path | None, typer.Option(help="Output directory (default out/NAME).")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="key=value: a setting of the reproduction's "
                                                               "config (repeatable).")] = None,
) -> None:
    """Re-run a paper's experiment, compare with its reference numbers, write results.json and figures."""
    from reproduce import REGISTRY
    from reproduce.framework import load_references, run_reproduction

    if list_ or name is None:
        table = Table(title="Reproductions")
        table.add_column("name")
        table.add_column("paper")
        table.add_column("what it checks")
        for key, entry in REGISTRY.items():
            table.add_row(key, load_references(key)["paper"], entry.summary)
        console.print(table)
        return
    if name not in REGISTRY:
        raise ValueError(f"unknown reproduction {name!r}; registered: {', '.join(REGISTRY)}")
    out_dir = output_dir(out if out is not None else Path("out") / name)
    from reproduce.settings import check_settings
    from reproduce.sweep import single_command

    settings = _settings(set_ or [])
    check_settings(REGISTRY[name].settings_type(), settings, name=name)
    with _progress() as progress:
        result = run_reproduction(name, REGISTRY[name].load(), seed=seed, quick=quick, out=out_dir,
                                  progress=ProgressBar(progress, name),
                                  command=single_command(name, seed, quick, settings, out_dir), settings=settings,
                                  settings_type=REGISTRY[name].settings_type())
    for title, rows in result.tables.items():
        print_rows(title, rows)
    over = load_references(name).get("over_seeds")
    scope = "single seed; the claims over seeds are psuite sweep's" if over else "single seed"
    table = Table(title=f"{name} ({'quick' if quick else 'full'}, seed {seed}, {scope}): checks")
    for col in ("metric", "value", "op", "reference", "tolerance", "kind", "passed"):
        table.add_column(col)
    for c in result.checks:
        table.add_row(c.metric, _fmt(c.value), c.op, _fmt(c.reference), _fmt(c.tolerance), c.kind,
                      "[green]yes[/]" if c.passed else "[red]NO[/]")
    console.print(table)
    console.print(f"results: {result.path}   figures: {', '.join(str(p) for p in result.figures)}")
    console.print(f"passed: {'[green]true[/]' if result.passed else '[red]false[/]'}  "
                  f"({result.wall_time:.1f} s)")
    if not result.passed:
        raise typer.Exit(1)


@app.command()
def sweep(
    name: Annotated[str, typer.Argument(help="Registered reproduction (psuite reproduce --list), or demo "
                                             "(gps-arm's planar2 pipeline as psuite demo runs it).")],
    out: Annotated[Path, typer.Option(help="Output directory: DIR/<config>/seed-<k>/results.json, summary.json.")],
    seeds: Annotated[str | None, typer.Option(help="Seeds, e.g. 0-9 or 0,2,5 (default: the reproduction's "
                                                   "declared seed count for the full run, 0-2 quick).")] = None,
    quick: Annotated[bool, typer.Option("--quick", help="The small version of each run.")] = False,
    set_: Annotated[list[str] | None, typer.Option("--set", help="key=v1,v2: a grid over a setting (repeatable; "
                                                               "the product of all is run).")] = None,
    address: Annotated[str | None, typer.Option(help="Ray cluster to join (default: an embedded local Ray).")] = None,
    cpus_per_task: Annotated[int, typer.Option(min=1, help="CPUs (and threads) of each seed's task.")] = 1,
    select: Annotated[str | None, typer.Option(help="A validation metric (..._val_...): report the configuration "
                                                    "with its highest IQM over seeds. A tuning sweep: its exit "
                                                    "status is the selection's, not the checks'.")] = None,
) -> None:
    """Run a reproduction over seeds and settings as Ray tasks; summary.json with IQMs and intervals."""
    from rich.progress import MofNCompleteColumn, TimeRemainingColumn

    from reproduce.framework import load_references
    from reproduce.sweep import SweepSpec, parse_grid, parse_seeds, run_sweep

    if name == "demo":  # the flagship pipeline: gps-arm's planar2 run with `psuite demo`'s methods
        from reproduce.gps_arm import DEMO_SETTINGS

        name, set_ = "gps-arm", [f"{k}={v}" for k, v in DEMO_SETTINGS.items()] + list(set_ or [])
    refs = load_references(name) if name in __import__("reproduce").REGISTRY else None
    if seeds is None:
        n = 3 if quick or refs is None else int(refs.get("seeds", 3))
        seeds = f"0-{n - 1}"
    spec = SweepSpec(name=name, seeds=parse_seeds(seeds), quick=quick, out=output_dir(out),
                     grid=parse_grid(set_ or []), address=address, cpus_per_task=cpus_per_task, select=select)
    with Progress(_description(), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("eta"), TimeRemainingColumn(), console=console) as progress:
        bar = progress.add_task(f"{name}: seeds", total=None)

        def tick(done: int, total: int, message: str) -> None:
            progress.update(bar, completed=done, total=total, description=f"{name}: {message}")
            if not console.is_terminal:  # a log: no bar is drawn, so one line per finished seed
                console.print(f"{name}: {done}/{total}: {message}", markup=False, highlight=False)

        run = run_sweep(spec, progress=tick)
    if select is None:
        _print_summary(run.summary)
    for f in run.summary["failures"] if select is not None else []:
        console.print(f"[red]{f['config']} seed {f['seed']} failed: {f['error']}[/]")
    for label, seed, source in run.reused:
        console.print(f"{label} seed {seed}: the same run as {source}'s, copied from there")
    console.print(f"ran {len(run.ran)} seed(s), {len(run.skipped)} already complete; summary: {run.summary_path}")
    if select is not None:
        sel = run.summary["selection"]
        print_rows(f"{sel['metric']} by configuration (IQM over seeds; validation set)",
                   [{"config": k, **v, "chosen": k == sel["best"]} for k, v in sel["by_config"].items()])
        if sel["best"] is None:
            short = ", ".join(f"{k} ({n} of {len(spec.seeds)} seeds)" for k, n in sel["incomplete"].items())
            console.print(f"[red]no choice: not every configuration ran on every seed: {short}; the same command "
                          "runs the missing seeds[/]")
        else:
            console.print(f"chosen: {sel['best']}")
        if run.summary["failures"] or sel["best"] is None:
            raise typer.Exit(1)
        return
    if not run.summary["passed"]:
        raise typer.Exit(1)


@app.command()
def choices(
    name: Annotated[str, typer.Argument(help="Registered reproduction (psuite reproduce --list).")],
) -> None:
    """Each setting the reproduction's defaults took on its validation set: the value, the grid, the
    validation metric and the `psuite sweep` command that made the choice, with the settings chosen
    after it pinned at the values it was made with; run again, it prints every grid point's IQM and
    interval."""
    from reproduce import REGISTRY
    from reproduce.settings import setting_text

    if name not in REGISTRY:
        raise ValueError(f"unknown reproduction {name!r}; registered: {', '.join(REGISTRY)}")
    made = REGISTRY[name].choices()
    if not made:
        console.print(f"{name}: no CHOICES: none of its settings is recorded as chosen by a tuning sweep")
        return
    for c in made:
        grid = ", ".join(setting_text(v) for v in c.grid)
        console.print(f"[bold]{c.setting}[/] = {setting_text(c.value)}   grid {grid}   on {c.metric}"
                      + (f"\n  why: {c.why}" if c.why else ""), soft_wrap=True)
        console.print(f"  {c.command()}", soft_wrap=True, markup=False, highlight=False)


def _print_summary(summary: dict[str, Any]) -> None:
    from reproduce.sweep import describe_check, describe_compute

    rows = []
    for c in summary["checks"]:
        ci = "-" if c["ci_low"] is None else f"[{c['ci_low']:.4g}, {c['ci_high']:.4g}]"
        check = describe_check(c)
        rows.append({"metric": c["metric"], "config": c["config"], "n": c["n"], "mean": c["mean"], "IQM": c["iqm"],
                     "95 % CI (IQM)": ci, "check": check, "passed": c["passed"]})
    print_rows(f"{summary['name']} over seeds {summary['seeds']} ({'quick' if summary['quick'] else 'full'}, "
               f"engine {summary['engine']})", rows)
    comps = [{"comparison": c["comparison"], "config": c["config"], "n": c["n"], "P(better > worse)": c["p"],
              "95 % CI": "-" if c["ci_low"] is None else f"[{c['ci_low']:.3g}, {c['ci_high']:.3g}]",
              "passed": c.get("passed", "-")} for c in summary["comparisons"]]
    print_rows("probability of improvement (rliable)", comps)
    for f in summary["failures"]:
        console.print(f"[red]{f['config']} seed {f['seed']} failed: {f['error']}[/]")
    if cost := describe_compute(summary.get("compute") or {}):
        console.print(f"compute: {cost}", soft_wrap=True)
    if summary.get("withheld"):
        console.print(f"a tuning sweep: {len(summary['withheld'])} test metric(s) withheld from this summary "
                      "(the seeds' results files keep them)")


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Output directory.")] = Path("out/demo"),
    seed: Annotated[int, typer.Option(min=0, help="Master seed.")] = 0,
    robot: Annotated[str, typer.Option(help="planar2 | planar3 | panda")] = "planar2",
    conditions: Annotated[int, typer.Option(min=2, help="Training conditions solved by the optimiser.")] = 64,
) -> None:
    """The flagship pipeline: trajopt demos -> BC, DART, DAgger -> MDGPS -> REINFORCE, on validation and test sets."""
    from policysearch.arm.model import load_robot
    from policysearch.data import save_dataset
    from reproduce.framework import RunResult, write_results
    from reproduce.gps_arm import PipelineConfig, metrics_of, run_pipeline, write_outputs

    output_dir(out)
    cfg = PipelineConfig(robot=_robot(robot), n_conditions=conditions, seed=seed)
    command = shlex.join(["psuite", "demo", "--robot", robot, "--conditions", str(conditions), "--seed", str(seed),
                          "--out", str(out)])
    console.print(f"{robot}: {cfg.n_conditions} training conditions, {cfg.n_validation} validation and "
                  f"{cfg.n_test} test starts/targets, seed {seed}")
    t0 = time.perf_counter()
    with _progress() as progress:
        result = run_pipeline(cfg, progress=ProgressBar(progress, "pipeline"))
    tol = load_robot(robot).spec.success_distance
    title = (f"{robot}: reaching ({cfg.n_test} test and {cfg.n_validation} validation starts/targets, "
             f"success = final distance < {1000 * tol:.0f} mm), seed {seed}")
    rows = [m.row() for m in result.methods]
    print_rows(title, rows)
    files = write_outputs(result, out)
    save_dataset(result.demos, out / f"{robot}_demos.npz")
    path = write_results(RunResult("demo", "the flagship pipeline (reproduce.gps_arm.run_pipeline)", seed, False,
                                   metrics_of(result), [], files[:1], {title: rows}, time.perf_counter() - t0,
                                   out / "results.json", command))
    console.print(f"figure: {files[0]}")
    console.print(f"policies: {', '.join(str(f) for f in files[1:])}")
    console.print(f"demos: {out / f'{robot}_demos.npz'}   results: {path}")


@app.command()
def robots(
    states: Annotated[int, typer.Option(min=1, help="Random states for the agreement check.")] = 200,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the random states.")] = 0,
) -> None:
    """List the shipped arms (and task scenes, such as the Panda with its peg) with their limits
    and the measured Pinocchio-vs-MuJoCo agreement."""
    import numpy as np

    from policysearch.arm.model import ROBOTS, SCENES, load_robot, measure_agreement

    def rng_(a: np.ndarray, b: np.ndarray) -> str:
        return ", ".join(f"[{lo:.2f}, {hi:.2f}]" for lo, hi in zip(a, b, strict=True))

    table = Table(title="Shipped arms (data/robots/<name>/model.xml)")
    for col in ("robot", "DoF", "dt (s)", "T", "joint limits (rad)", "torque limits (N m)", "damping",
                "armature"):
        table.add_column(col)
    agree = Table(title=f"Pinocchio vs MuJoCo at {states} random states (max relative difference)")
    for col in ("robot", "aba vs qacc", "crba vs mj_fullM", "bias", "gravity", "end-effector"):
        agree.add_column(col)
    for name in ROBOTS + SCENES:
        r = load_robot(name)
        s = r.spec
        table.add_row(name, str(s.nq), f"{s.dt:g}", str(s.horizon), rng_(s.q_low, s.q_high),
                      ", ".join(f"{t:g}" for t in s.tau_max), ", ".join(f"{d:g}" for d in s.damping),
                      ", ".join(f"{a:g}" for a in s.armature))
        a = measure_agreement(r, n_states=states, seed=seed)
        agree.add_row(name, *(f"{x:.1e}" for x in (a.forward_dynamics, a.mass_matrix, a.bias, a.gravity,
                                                     a.ee_position)))
    console.print(table)
    console.print(agree)


@app.command("peg-gps")
def peg_gps(
    start: Annotated[str, typer.Option(help="scratch | straight-plan | over-plan")] = "scratch",
    hole: Annotated[list[int] | None, typer.Option(
        "--hole", help="A training hole of gps-peg's grid, 0-8 (x-major from the region's corner (0.40, -0.15); "
                       "4 its centre; repeatable; default 4).")] = None,
    iterations: Annotated[int | None, typer.Option(min=1, help="Iterations of the local loop (default: "
                                                               "gps-peg's, FULL_ITERATIONS).")] = None,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    hold: Annotated[int, typer.Option(min=0, help="With the last iteration's plan against MuJoCo, also the "
                                                   "controllers with their last HOLD steps' gains those of the "
                                                   "step before (0: not).")] = 2,
    starts: Annotated[int, typer.Option(min=1, help="MuJoCo's start states per hole for the plan's check.")] = 20,
) -> None:
    """The earlier GPS's local loop on fitted dynamics as gps-peg runs it (`PegTrajectoryGPS`, its
    training grid and the start's `TUNED` settings), on chosen training holes, one row per
    iteration: the samples' mean cost, success and tip distance, the KL against its bound, the
    step multiplier, how the samples ended (`arm.peg.OUTCOMES`) and the share that had reached the
    bottom at an earlier step but were not there at the last. Then, per hole, what the last
    C-step planned against MuJoCo (`PegTrajectoryGPS.planned_against_simulated`): the tip's height
    above the hole's bottom over the last steps on the fitted dynamics and in MuJoCo (the
    controllers' means), the episode cost each expects, and how MuJoCo's episodes ended; with
    `--hold`, the same for the controllers whose last steps keep an earlier step's gains."""
    from policysearch.arm.peg import OUTCOMES
    from policysearch.gps.fitted import PegTrajectoryGPS, start_controllers
    from reproduce.gps_peg import FULL_ITERATIONS, GPSPegConfig, run_setup

    env, gcfg, tune = run_setup(GPSPegConfig(), start, "trajectory_kl", iterations or FULL_ITERATIONS)
    chosen = list(hole) if hole else [len(env.holes) // 2]
    if any(not 0 <= k < len(env.holes) for k in chosen):
        raise ValueError(f"--hole must be a training hole's index, 0 to {len(env.holes) - 1}, got {chosen}")
    holes = env.holes[chosen]
    centre = env.task.region.reshape(2, 2).mean(axis=1)
    console.print(f"{start}, settings {tune.text()}; holes (cm from the region's centre): "
                  + "; ".join(f"{k}: {100 * (h[0] - centre[0]):+.0f}, {100 * (h[1] - centre[1]):+.0f}"
                              for k, h in zip(chosen, holes, strict=True)), soft_wrap=True)
    gps = PegTrajectoryGPS(env, holes, gcfg, seed=seed, controllers=start_controllers(env, holes, start, tune.std))
    steps = 0

    def show(r: Any) -> None:
        nonlocal steps
        steps += r.env_steps
        console.print(f"iteration {r.iteration:3d}  steps {steps:7d}  cost {r.sample_cost:9.2f}  "
                      f"success {r.sample_success:.2f}  tip {r.extras['tip_distance']:.3f} m  "
                      f"KL {r.kl:8.2f} / {r.extras['epsilon']:8.2f}  multiplier {r.step_mult:.3f}  "
                      f"{r.wall_time:.1f} s  ends: " + ", ".join(f"{o} {r.extras[f'ends_{o}']:.2f}" for o in OUTCOMES
                                                            if r.extras[f"ends_{o}"] > 0)
                      + f"  (at the bottom earlier, not at the end: {r.extras['left_bottom']:.2f})", soft_wrap=True)

    gps.train(show)
    for h in (0, hold) if hold else (0,):
        check = gps.planned_against_simulated(starts, seed + 1, hold=h)
        what = "the last controllers" + (f", their last {h} steps at step {env.horizon - h - 1}'s gains" if h else "")
        print_rows(f"{what}: the tip's height above the hole's bottom (mm) over the last steps as the last C-step "
                   "planned it (the fitted dynamics) and in MuJoCo, and the env's episode cost of each",
                   _plan_rows(check, chosen, starts, env.horizon))


def _plan_rows(check: Any, holes: list[int], starts: int, T: int, last: int = 5) -> list[dict[str, Any]]:
    import numpy as np

    rows = []
    for i, k in enumerate(holes):
        names, counts = np.unique(check.ends[i], return_counts=True)
        for where, height, cost, ends in (
                ("fitted model", check.planned_height[i], check.planned_cost[i], ""),
                (f"MuJoCo (mean of {starts})", check.simulated_height[i].mean(axis=0), check.simulated_cost[i],
                 ", ".join(f"{o} {int(n)}" for o, n in zip(names, counts, strict=True)))):
            steps = {f"t={t}": f"{1000 * height[t]:.1f}" for t in range(T - last + 1, T + 1)}
            rows.append({"hole": k, "where": where, **steps, "episode cost": f"{cost:.1f}", "ends": ends})
    return rows


@app.command("peg-holes")
def peg_holes(
    path: Annotated[Path, typer.Argument(help="A gps-peg run's or sweep's directory (every results.json under it).")],
    split: Annotated[str, typer.Option(help="train | val | test")] = "test",
    run: Annotated[list[str] | None, typer.Option("--run", help="A GPS run, e.g. scratch_mdgps (repeatable; "
                                                               "default: every run with per-hole success).")] = None,
    figures: Annotated[Path | None, typer.Option(help="The figures' directory (default: PATH, or its own).")] = None,
) -> None:
    """Each hole's success over the seeds against where it lies: its distance to the nearest
    training hole and from the region's centre, inside the training rectangle or not
    (`reproduce.gps_peg_holes`)."""
    from reproduce.gps_peg_holes import hole_figure, hole_reports

    reports = hole_reports(path, split, tuple(run or ()))
    where = output_dir(figures if figures is not None else (path if path.is_dir() else path.parent),
                       option="--figures")
    for rep in reports:
        print_rows(f"gps-peg {rep.config}: success per {split} hole (IQM [95 % CI] over seeds "
                   f"{', '.join(map(str, rep.seeds))}), nearest the centre first", rep.rows())
        if rep.ends:
            print_rows(f"gps-peg {rep.config}: how the {split} episodes ended (arm.peg.OUTCOMES), over every hole "
                       "and seed", rep.end_rows())
        name = f"peg_holes_{split}.png" if len(reports) == 1 else f"peg_holes_{split}.{rep.config}.png"
        console.print(f"figure: {hole_figure(rep, where / name)}")


@app.command()
def demos(
    robot: Annotated[str, typer.Option(help="planar2 | planar3 | panda")] = "planar2",
    episodes: Annotated[int, typer.Option(min=1, help="Episodes to generate.")] = 20,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the starts and targets.")] = 0,
    out: Annotated[Path, typer.Option(help="Output dataset file (.npz).")] = Path("demos.npz"),
    solver: Annotated[str, typer.Option(help="ilqr | ipopt")] = "ilqr",
    workers: Annotated[int, typer.Option(min=0, help="Processes (0: one per core).")] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out.")] = False,
) -> None:
    """Expert demonstrations: trajectory optimisation, TVLQR tracking in MuJoCo, saved as a Dataset."""
    from policysearch.data import save_dataset
    from trajopt.demos import DemoConfig, generate_demos, summary

    output_file(out, overwrite=overwrite)
    config = DemoConfig(robot=_robot(robot), n_episodes=episodes, seed=seed, solver=solver, n_workers=workers)
    with _progress() as progress:
        bar = ProgressBar(progress, f"{robot}: solving")
        data = generate_demos(config, progress=lambda done, total: bar(f"{robot}: solved {done}/{total}",
                                                                        done / total))
    save_dataset(data, out)
    info = summary(data)
    print_rows(f"Expert demonstrations ({robot}, seed {seed}, {solver})", [info])
    for f in data.meta.provenance.get("failed", []):
        console.print(f"[yellow]episode {f['episode']}: {f['status']}: {f['message']}[/]")
    console.print(f"dataset: {out} ({len(data)} episodes, {data.n_steps if len(data) else 0} steps)")


@app.command()
def train(
    algo: Annotated[str, typer.Argument(help="bc | dart | dagger | reinforce | natural | fd | mdgps | "
                                             "reps | pilco")],
    out: Annotated[Path, typer.Option(help="Run directory: policy.pt, config.yaml, results.json, tb/ (TensorBoard).")],
    data: Annotated[str | None, typer.Option(help="Demonstrations: a native .npz, a LeRobot v3.0 directory or a "
                                                  "Minari id.")] = None,
    env: Annotated[str | None, typer.Option(help="Gymnasium id (default: the env the data were recorded in).")] = None,
    env_kwargs: Annotated[str | None, typer.Option(help="The env's keywords, e.g. robot=panda (default: the "
                                                        "dataset's robot).")] = None,
    config: Annotated[Path | None, typer.Option(help="YAML file of settings (nested keys of the algorithm's "
                                                     "configuration).")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="key=value, after --config (e.g. bc.lr=1e-3, "
                                                                 "policy.hidden=64:64); repeatable.")] = None,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the policy's initialisation and of every rollout.")] = 0,
    init: Annotated[Path | None, typer.Option(help="Policy file to fine-tune from (reinforce, natural, fd, "
                                                           "reps).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Write into an existing --out.")] = False,
) -> None:
    """Train one learner on your dataset or env; the policy, config, results and TensorBoard logs go to --out."""
    from reproduce.evaluate import parse_env_kwargs
    from reproduce.train import TrainSpec, load_config_file, prepare, run

    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"--out {out} exists and is not empty; pass --overwrite to write into it")
    output_dir(out)
    settings = load_config_file(config) if config is not None else {}
    settings.update(_settings(set_ or []))
    prepared = prepare(TrainSpec(algo=algo, out=out, data=data, env_id=env, env_kwargs=parse_env_kwargs(env_kwargs),
                                 settings=settings, seed=seed, init=init))
    with _progress() as progress:
        results = run(prepared, progress=ProgressBar(progress, f"{algo}: starting"))
    rows = [{"algo": algo, "env": results["env_id"], "sim_steps": results.get("sim_steps"),
             "labels": results.get("labels"), "wall_time_s": results["wall_time"]}]
    print_rows(f"psuite train {algo} (seed {seed})", rows)
    if results["evaluation"]:
        print_rows(f"final evaluation ({prepared.config.eval_episodes} episodes, seeds from "
                   f"{results['eval_seed']})", [{"metric": k, **v} for k, v in results["evaluation"].items()])
    console.print(f"policy: {out / 'policy.pt'}   config: {out / 'config.yaml'}   "
                  f"TensorBoard: tensorboard --logdir {out / 'tb'}")


def _settings(items: list[str]) -> dict[str, str]:
    from reproduce.settings import key_values

    return dict(key_values(items, "--set"))


@app.command("eval")
def eval_(
    policy: Annotated[Path, typer.Argument(help="Policy file (.pt) written by psuite train or save_policy.")],
    env: Annotated[str | None, typer.Option(help="Gymnasium id (default: the env the policy was trained for).")] = None,
    env_kwargs: Annotated[str | None, typer.Option(help="The env's keywords (default: those it was trained "
                                                        "with, for the same env).")] = None,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes (episode i reset with seed + i).")] = 10,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the first episode.")] = 0,
    video: Annotated[Path | None, typer.Option(help="Write the episodes, in sequence, as an mp4.")] = None,
    perturb: Annotated[str | None, typer.Option(help="Scale the simulated arm: mass=1.1,damping=2.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --video.")] = False,
) -> None:
    """Evaluate a saved policy: success and return with 95 % intervals, and optionally a video."""
    from reproduce.evaluate import evaluate_file, parse_env_kwargs, parse_perturb

    if not policy.is_file():
        raise FileNotFoundError(f"POLICY {policy}: no such file")
    if video is not None:
        if video.suffix.lower() != ".mp4":
            raise ValueError(f"--video {video}: the video is written as mp4; name it .mp4")
        output_file(video, overwrite=overwrite, option="--video")
    scales = parse_perturb(perturb)
    with _progress() as progress:
        bar = ProgressBar(progress, "evaluating")
        info, result = evaluate_file(policy, env_id=env, env_kwargs=parse_env_kwargs(env_kwargs), episodes=episodes,
                                     seed=seed, video=video, perturb=scales,
                                     progress=lambda i, n: bar(f"episode {i}/{n}", i / n))
    kwargs = ", ".join(f"{k}={v}" for k, v in info["env_kwargs"].items())
    print_rows(f"{policy} on {info['env_id']}({kwargs}), {episodes} episodes from seed {seed}", result.rows())
    if video is not None:
        console.print(f"video: {video} ({len(result.frames)} frames)")


@app.command()
def irl(
    method: Annotated[str, typer.Argument(help="maxmargin | projection (gridworld trajectories) | mmp (paths on "
                                               "maps)")],
    data: Annotated[str, typer.Option(help="Expert trajectories in the gridworld, or example paths on maps "
                                           "(irl.mmp.paths_dataset); .npz, LeRobot or Minari.")],
    out: Annotated[Path, typer.Option(help="Run directory: reward.npz, policy.pt (paths.npz for mmp), "
                                           "results.json.")],
    env: Annotated[str, typer.Option(help="The tabular env the trajectories are from.")] = "psuite/GridWorld-v0",
    env_kwargs: Annotated[str | None, typer.Option(help="Its keywords, e.g. size=16,macro=4,weights_seed=0.")] = None,
    gamma: Annotated[float, typer.Option(help="Discount of the feature expectations.")] = 0.99,
    epsilon: Annotated[float, typer.Option(help="Stop when the margin (or distance) is at most this.")] = 1e-3,
    iterations: Annotated[int, typer.Option(min=1, help="Iteration budget (mmp: subgradient iterations).")] = 30,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the initial random policy.")] = 0,
    step_size: Annotated[float, typer.Option(help="mmp: alpha_0 of the subgradient steps (ratliff-2006-mmp's "
                                                  "validation choice).")] = 80.0,
    regularizer: Annotated[float, typer.Option(help="mmp: lambda.")] = 1e-2,
    overwrite: Annotated[bool, typer.Option(help="Write into an existing --out.")] = False,
) -> None:
    """Inverse RL: reward weights and a policy from expert data (Abbeel & Ng 2004; Ratliff et al. 2006)."""
    from reproduce.evaluate import parse_env_kwargs
    from reproduce.inverse import IRLSpec, run_irl

    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"--out {out} exists and is not empty; pass --overwrite to write into it")
    output_dir(out)
    spec = IRLSpec(method=method, data=data, out=out, env_id=env, env_kwargs=parse_env_kwargs(env_kwargs),
                   gamma=gamma, epsilon=epsilon, max_iterations=iterations, seed=seed, step_size=step_size,
                   regularizer=regularizer)
    with _progress() as progress:
        results = run_irl(spec, progress=ProgressBar(progress, method))
    keys = ("episodes", "converged", "policies_found", "mixture_distance", "true_value_of_expert_estimate",
            "true_value_of_mixture", "cosine_to_true_weights", "final_train_path_loss")
    rows: list[dict[str, Any]] = [{k: results[k] for k in keys if k in results}]
    print_rows(f"psuite irl {method} ({results['episodes']} expert episodes)", rows)
    learned = out / ("paths.npz" if method == "mmp" else "policy.pt")
    console.print(f"reward weights: {out / 'reward.npz'}   {'paths' if method == 'mmp' else 'policy'}: {learned}")


FORMATS = ("lerobot", "minari")


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"FORMAT must be one of {', '.join(FORMATS)}, got {fmt!r}")


@app.command("import")
def import_(
    fmt: Annotated[str, typer.Argument(metavar="FORMAT", help="lerobot | minari")],
    src: Annotated[str, typer.Argument(help="LeRobot dataset directory; Minari dataset directory or local id.")],
    out: Annotated[Path, typer.Option(help="Output dataset file (.npz).")],
    obs_key: Annotated[str | None, typer.Option(help="Observation feature (LeRobot default observation.state; "
                                                     "Minari: key of a dict observation).")] = None,
    image_key: Annotated[list[str] | None, typer.Option(help="LeRobot image feature to carry (repeatable).")] = None,
    strict: Annotated[bool, typer.Option(help="Refuse files that disagree with their export sidecar (default: "
                                              "import the files' values and record the disagreement).")] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out.")] = False,
) -> None:
    """Import a LeRobotDataset v3.0 or a Minari dataset into the suite's native format."""
    from policysearch.data import save_dataset

    _check_format(fmt)
    output_file(out, overwrite=overwrite)
    with _progress() as progress:
        bar = ProgressBar(progress, f"importing {fmt}")
        tick = lambda i, n: bar(f"importing {fmt}: episode {i}/{n}", i / n)  # noqa: E731
        if fmt == "lerobot":
            from policysearch.data.lerobot import import_lerobot

            data = import_lerobot(src, obs_key=obs_key or "observation.state", image_keys=image_key or (),
                                  strict=strict, progress=tick)
        else:
            from policysearch.data.minari import import_minari

            data = import_minari(src, obs_key=obs_key, strict=strict, progress=tick)
    save_dataset(data, out)
    _print_exchange(f"imported {fmt}: {src}", data)
    console.print(f"dataset: {out}")


@app.command("export")
def export(
    fmt: Annotated[str, typer.Argument(metavar="FORMAT", help="lerobot | minari")],
    path: Annotated[Path, typer.Argument(help="Native dataset file (.npz).")],
    out: Annotated[str, typer.Option(help="LeRobot: output directory. Minari: dataset id (namespace/name-vN).")],
    root: Annotated[Path | None, typer.Option(help="Minari: datasets root (default MINARI_DATASETS_PATH).")] = None,
    task: Annotated[str | None, typer.Option(help="LeRobot: task string for every episode.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output.")] = False,
) -> None:
    """Export a native dataset as a LeRobotDataset v3.0 directory or a Minari dataset."""
    from policysearch.data import load_dataset

    _check_format(fmt)
    if fmt == "lerobot":
        target = Path(out)
        if target.exists() and not overwrite:
            raise FileExistsError(f"--out {target} exists; pass --overwrite to replace it")
        output_dir(target)
    else:
        from policysearch.data.minari import check_dataset_id

        check_dataset_id(out)
        if root is not None:
            output_dir(root, option="--root")
    data = load_dataset(path)
    with _progress() as progress:
        bar = ProgressBar(progress, f"exporting {fmt}")
        tick = lambda i, n: bar(f"exporting {fmt}: episode {i}/{n}", i / n)  # noqa: E731
        if fmt == "lerobot":
            from policysearch.data.lerobot import export_lerobot

            dst = export_lerobot(data, out, task=task, overwrite=overwrite, progress=tick)
        else:
            from policysearch.data.minari import export_minari

            dst = export_minari(data, out, root=root, overwrite=overwrite, progress=tick)
    _print_exchange(f"exported {path} as {fmt}", data)
    console.print(f"written: {dst}")


def _print_exchange(title: str, data: Any) -> None:
    from policysearch.data.io import exchange_summary

    print_rows(title, [exchange_summary(data)])


def _error(message: str) -> None:
    print(f"psuite: error: {' '.join(str(message).split())}", file=sys.stderr)


def main(argv: list[str] | None = None) -> None:
    """The `psuite` entry point: user errors as one line and exit status 2 (module docstring)."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    try:
        code = app(args=args, prog_name="psuite", standalone_mode=False)
    except Exception as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # the help was printed
            raise SystemExit(0) from None
        if type(exc).__name__ == "Abort":
            _error("aborted")
            raise SystemExit(130) from None
        if hasattr(exc, "format_message") and hasattr(exc, "exit_code"):  # a usage error (click's ClickException)
            _error(exc.format_message())
            raise SystemExit(int(exc.exit_code)) from None
        if isinstance(exc, USER_ERRORS) and not debug:
            _error(f"{exc} (--debug shows the traceback)")
            raise SystemExit(2) from None
        raise
    raise SystemExit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
