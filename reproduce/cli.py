"""`psuite`: the suite's command line (typer + rich).

The CLI is the application layer: it sits above every package (it is the one place that turns
algorithm callbacks into progress bars and results into tables), so it lives in `reproduce`,
which nothing else imports.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

app = typer.Typer(
    name="psuite",
    help="Policy search and imitation learning on robot arms: reproductions, demos and tools.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()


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


class _Bar:
    """Adapts the reproduce/algorithm `progress(message, fraction)` callback to a rich bar."""

    def __init__(self, progress: Progress, description: str) -> None:
        self.progress = progress
        self.task = progress.add_task(description, total=1.0)

    def __call__(self, message: str, fraction: float) -> None:
        self.progress.update(self.task, completed=max(0.0, min(1.0, fraction)), description=message)


def _progress() -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                    TimeElapsedColumn(), console=console, transient=False)


@app.command()
def reproduce(
    name: Annotated[str | None, typer.Argument(help="Registered reproduction (see --list).")] = None,
    list_: Annotated[bool, typer.Option("--list", help="List the registered reproductions.")] = False,
    quick: Annotated[bool, typer.Option("--quick", help="The small version that runs in CI.")] = False,
    seed: Annotated[int, typer.Option(help="Master seed.")] = 0,
    out: Annotated[Path | None, typer.Option(help="Output directory (default out/NAME).")] = None,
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
        console.print(f"[red]unknown reproduction {name!r}[/]; registered: {', '.join(REGISTRY)}")
        raise typer.Exit(2)
    out_dir = out if out is not None else Path("out") / name
    with _progress() as progress:
        result = run_reproduction(name, REGISTRY[name].load(), seed=seed, quick=quick, out=out_dir,
                                  progress=_Bar(progress, name))
    for title, rows in result.tables.items():
        print_rows(title, rows)
    table = Table(title=f"{name} ({'quick' if quick else 'full'}, seed {seed}): checks")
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
def demo(
    out: Annotated[Path, typer.Option(help="Output directory.")] = Path("out/demo"),
    seed: Annotated[int, typer.Option(help="Master seed.")] = 0,
    episodes: Annotated[int, typer.Option(help="Monte-Carlo episodes per gain.")] = 4000,
) -> None:
    """The flagship run: exact vs Monte-Carlo expected return of linear-Gaussian policies on the LQR task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from policysearch.envs.lqr import default_problem
    from reproduce.lqr_exact import compare_returns, demo_gains

    problem = default_problem()
    sigma = 0.5
    gains = demo_gains(problem)
    console.print(f"LQR task: n = {problem.n}, m = {problem.m}, T = {problem.T}; policy u = K x + {sigma} ε")
    with console.status("rolling out psuite/LQR-v0 ..."):
        rows = compare_returns(problem, gains, sigma, episodes, seed)
    print_rows(
        f"Exact vs Monte-Carlo expected return ({episodes} episodes each, seed {seed})",
        [{"gain": r.label, "K": r_gain.ravel().tolist(), "exact J": r.exact, "MC mean": r.mc_mean,
          "MC s.e.": r.mc_stderr, "z": r.z} for r, r_gain in zip(rows, gains.values(), strict=True)],
    )
    out.mkdir(parents=True, exist_ok=True)
    K, g = gains["K_dare"], rows[0].returns
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(g, bins=80, density=True, alpha=0.7, label=f"Monte-Carlo returns ({episodes} episodes)")
    ax.axvline(problem.expected_return(K, sigma), color="k", label="exact J(K, σ)")
    ax.axvline(g.mean(), color="C3", ls="--", label="Monte-Carlo mean")
    ax.set_xlabel("return")
    ax.set_title("LQR, DARE gain, σ = 0.5")
    ax.legend()
    fig.tight_layout()
    path = out / "lqr_returns.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    console.print(f"figure: {path}")


@app.command()
def robots(
    states: Annotated[int, typer.Option(help="Random states for the agreement check.")] = 200,
    seed: Annotated[int, typer.Option(help="Seed of the random states.")] = 0,
) -> None:
    """List the shipped arms with their limits and the measured Pinocchio-vs-MuJoCo agreement."""
    import numpy as np

    from policysearch.robots import ROBOTS, load_robot, measure_agreement

    def rng_(a: np.ndarray, b: np.ndarray) -> str:
        return ", ".join(f"[{lo:.2f}, {hi:.2f}]" for lo, hi in zip(a, b, strict=True))

    table = Table(title="Shipped arms (data/robots/<name>/model.xml)")
    for col in ("robot", "DoF", "dt (s)", "T", "joint limits (rad)", "torque limits (N m)", "damping",
                "armature"):
        table.add_column(col)
    agree = Table(title=f"Pinocchio vs MuJoCo at {states} random states (max relative difference)")
    for col in ("robot", "aba vs qacc", "crba vs mj_fullM", "bias", "gravity", "end-effector"):
        agree.add_column(col)
    for name in ROBOTS:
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


@app.command()
def demos(
    robot: Annotated[str, typer.Option(help="planar2 | planar3 | panda")] = "planar2",
    episodes: Annotated[int, typer.Option(help="Episodes to generate.")] = 20,
    seed: Annotated[int, typer.Option(help="Seed of the starts and targets.")] = 0,
    out: Annotated[Path, typer.Option(help="Output dataset file (.npz).")] = Path("demos.npz"),
    solver: Annotated[str, typer.Option(help="ilqr | ipopt")] = "ilqr",
    workers: Annotated[int, typer.Option(help="Processes (0: one per core).")] = 0,
) -> None:
    """Expert demonstrations: trajectory optimisation, TVLQR tracking in MuJoCo, saved as a Dataset."""
    from policysearch.data import save_dataset
    from trajopt.demos import DemoConfig, generate_demos, summary

    config = DemoConfig(robot=robot, n_episodes=episodes, seed=seed, solver=solver, n_workers=workers)
    with _progress() as progress:
        bar = _Bar(progress, f"{robot}: solving")
        data = generate_demos(config, progress=lambda done, total: bar(f"{robot}: solved {done}/{total}",
                                                                        done / total))
    save_dataset(data, out)
    info = summary(data)
    print_rows(f"Expert demonstrations ({robot}, seed {seed}, {solver})", [info])
    for f in data.meta.provenance.get("failed", []):
        console.print(f"[yellow]episode {f['episode']}: {f['status']}: {f['message']}[/]")
    console.print(f"dataset: {out} ({len(data)} episodes, {data.n_steps if len(data) else 0} steps)")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
