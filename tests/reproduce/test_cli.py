"""The `psuite` command line: listing reproductions and their validation choices, and the robots'
agreement table."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from reproduce.cli import app

runner = CliRunner()


def test_cli_lists_reproductions() -> None:
    res = runner.invoke(app, ["reproduce", "--list"])
    assert res.exit_code == 0
    assert "lqr-exact" in res.output
    unknown = runner.invoke(app, ["reproduce", "no-such-thing"])  # `main` turns this into one line, exit 2
    assert isinstance(unknown.exception, ValueError) and "unknown reproduction" in str(unknown.exception)


def test_cli_choices_prints_each_choice_with_the_command_that_made_it() -> None:
    """`psuite choices NAME` prints every `CHOICES` entry of that reproduction, its chosen value and
    its tuning command whole (not wrapped: it is copied into a shell); one without any says so."""
    from reproduce.gps_peg import CHOICES

    res = runner.invoke(app, ["choices", "gps-peg"], env={"COLUMNS": "80"})
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    for c in CHOICES:
        assert f"  {c.command()}" in lines, c.setting
    assert "scratch_mdgps.s_step_lr = 0.001   grid 0.0003, 0.001, 0.003, 0.01" in res.output
    assert sum(line.startswith("  psuite sweep gps-peg ") for line in lines) == len(CHOICES)
    none = runner.invoke(app, ["choices", "lqr-exact"])
    assert none.exit_code == 0 and "lqr-exact: no CHOICES" in none.output
    unknown = runner.invoke(app, ["choices", "no-such-thing"])
    assert isinstance(unknown.exception, ValueError) and "unknown reproduction" in str(unknown.exception)


def test_cli_robots_prints_agreement() -> None:
    res = runner.invoke(app, ["robots", "--states", "10"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    for name in ("planar2", "planar3", "panda"):
        assert name in res.output
    assert "aba vs qacc" in res.output


def _psuite(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "reproduce.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize(("args", "match"), [
    (["robots", "--states", "0"], "Invalid value for '--states'"),
    (["robots", "--states", "-5"], "Invalid value for '--states'"),
    (["demos", "--seed", "-1"], "Invalid value for '--seed'"),
    (["demos", "--workers", "-2"], "Invalid value for '--workers'"),
    (["demos", "--robot", "ur5"], "--robot must be one of planar2, planar3, panda"),
    (["reproduce", "nosuch"], "unknown reproduction 'nosuch'"),
    (["import", "lerobot", "/nonexistent", "--out", "x.npz"], "is not a LeRobot dataset"),
    (["export", "minari", "missing.npz", "--out", "../escape-v0"], "is not a Minari dataset id"),
])
def test_user_errors_are_one_line_with_exit_status_2(tmp_path: Path, args: list[str], match: str) -> None:
    res = _psuite(*args, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("psuite: error:") and match in lines[0], res.stderr
    assert "Traceback" not in res.stderr


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    res = _psuite("--debug", "reproduce", "nosuch", cwd=tmp_path)
    assert res.returncode == 1 and "Traceback" in res.stderr and "unknown reproduction" in res.stderr


def test_outputs_are_checked_before_any_work_and_never_overwritten_silently(tmp_path: Path) -> None:
    existing = tmp_path / "d.npz"
    existing.write_bytes(b"precious")
    for args in (["demos", "--out", str(existing)], ["import", "lerobot", str(tmp_path), "--out", str(existing)]):
        res = _psuite(*args, cwd=tmp_path)
        assert res.returncode == 2 and "exists; pass --overwrite" in res.stderr, res.stderr
    assert existing.read_bytes() == b"precious"
    res = _psuite("demos", "--out", str(tmp_path), cwd=tmp_path)  # a directory, refused before solving
    assert res.returncode == 2 and "is a directory" in res.stderr
    (tmp_path / "file").write_text("x")
    res = _psuite("demo", "--out", str(tmp_path / "file" / "sub"), cwd=tmp_path)
    assert res.returncode == 2 and "is a file, not a directory" in res.stderr


def test_settings_print_as_given_in_tables_and_progress_bars() -> None:
    """A setting such as `methods=dart:dagger` prints as typed in the CLI's tables and progress
    bars: rich's emoji codes (`:dagger:` is a dagger glyph) and markup (`[bold]`) are off there."""
    import io

    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from reproduce import cli

    text = "planar2.methods=bc:dart:dagger:mdgps [bold]x[/bold]"
    with cli.console.capture() as captured:
        table = Table()
        table.add_column("config")
        table.add_row(text.split(" ")[0])
        cli.console.print(table)
    assert "bc:dart:dagger:mdgps" in captured.get()
    out = io.StringIO()
    progress = Progress(cli._description(), console=Console(file=out, width=120), auto_refresh=False)
    with progress:
        progress.add_task(text)
        progress.refresh()
    assert text in out.getvalue()


def test_progress_prints_throttled_lines_when_not_a_terminal() -> None:
    """In a log (no terminal) the progress bar prints a plain line at most every LOG_EVERY_S
    seconds of the clock, each with the elapsed time, the message and the percentage; on a
    terminal it prints none (rich draws the bar)."""
    import io

    from rich.console import Console
    from rich.progress import Progress

    from reproduce.cli import ProgressBar

    for terminal, expected in ((False, ["[     0 s] a (10 %)", "[    30 s] c (30 %)", "[    75 s] e (100 %)"]),
                               (True, [])):
        out = io.StringIO()
        clock = iter([0.0, 0.0, 29.9, 30.0, 59.9, 75.0]).__next__  # the bar's start, then one per call
        with Progress(console=Console(file=out, force_terminal=terminal, width=80)) as progress:
            bar = ProgressBar(progress, "start", clock=clock)
            for msg, frac in (("a", 0.1), ("b", 0.2), ("c", 0.3), ("d", 0.4), ("e", 1.5)):
                bar(msg, frac)
        lines = [ln for ln in out.getvalue().splitlines() if ln.startswith("[")]
        assert lines == expected
