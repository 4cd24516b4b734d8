"""The reproduce framework: reference files, check operators, quick overrides and results files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from reproduce import REGISTRY
from reproduce import framework as fw
from reproduce.cli import app
from reproduce.framework import Outcome, RunContext, evaluate_check, load_references, run_reproduction

runner = CliRunner()


def test_every_registered_reproduction_has_a_valid_reference_file() -> None:
    for name in REGISTRY:
        refs = load_references(name)
        assert refs["checks"], name
        for chk in refs["checks"]:
            assert chk["kind"] in {"exact", "read", "read-off-figure", "recalled", "issue-target"}, chk


@pytest.mark.parametrize(
    "op,ref,tol,value,passed",
    [
        ("within", 1.0, 0.1, 1.05, True),
        ("within", 1.0, 0.1, 1.2, False),
        (">=", 0.95, 0.0, 0.95, True),
        (">=", 0.95, 0.0, 0.949, False),
        ("<=", 4.0, 0.0, 4.1, False),
        ("<=", 4.0, 0.5, 4.1, True),
        ("true", None, 0.0, True, True),
        ("true", None, 0.0, 1, False),  # a number is not a boolean verdict
        ("<=", 4.0, 0.0, float("nan"), False),
        (">=", 0.0, 0.0, None, False),  # a missing metric fails
    ],
)
def test_check_operators(op, ref, tol, value, passed) -> None:
    spec = {"metric": "m", "op": op, "reference": ref, "tolerance": tol, "kind": "exact", "source": "test"}
    assert evaluate_check(spec, {"m": value} if value is not None else {}, quick=False).passed is passed


def test_quick_override_is_applied_only_in_quick_runs() -> None:
    spec = {"metric": "m", "op": ">=", "reference": 0.9, "kind": "issue-target", "source": "t",
            "quick": {"reference": 0.5}}
    assert evaluate_check(spec, {"m": 0.6}, quick=True).passed
    assert not evaluate_check(spec, {"m": 0.6}, quick=False).passed


def test_failing_reproduction_writes_results_and_exits_nonzero(tmp_path: Path, monkeypatch) -> None:
    ref = {"name": "always-fails", "paper": "none", "checks": [
        {"metric": "x", "op": ">=", "reference": 1.0, "kind": "exact", "source": "test"}]}
    (tmp_path / "always-fails.json").write_text(json.dumps(ref))
    monkeypatch.setattr(fw, "references_path", lambda name: tmp_path / f"{name}.json")

    def run(ctx: RunContext) -> Outcome:
        return Outcome(metrics={"x": 0.5})

    result = run_reproduction("always-fails", run, seed=0, quick=True, out=tmp_path / "o")
    assert not result.passed
    saved = json.loads((tmp_path / "o" / "results.json").read_text())
    assert saved["passed"] is False and saved["checks"][0]["value"] == 0.5
    assert set(saved) >= {"name", "paper", "seed", "quick", "metrics", "checks", "passed"}

    from reproduce import Entry

    monkeypatch.setitem(REGISTRY, "always-fails", Entry("lqr_exact", "test"))
    monkeypatch.setattr(Entry, "load", lambda self: run)
    res = runner.invoke(app, ["reproduce", "always-fails", "--quick", "--out", str(tmp_path / "cli")])
    assert res.exit_code == 1, res.output
    assert "passed: false" in res.output


def test_the_environment_names_the_processor_and_the_blas_kernels() -> None:
    """A run repeats bit for bit only on the same processor (chaotic runs take another path where
    the rounding differs), so results.json names it: the model from /proc/cpuinfo, the vector
    extensions the libraries dispatch on, and each BLAS's chosen kernel set."""
    from reproduce.framework import SIMD, environment

    env = environment()
    cpu = env["cpu"]
    assert set(cpu["simd"]) <= set(SIMD)
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        text = cpuinfo.read_text()
        assert cpu["model"] and f"model name\t: {cpu['model']}" in text
        flags = next(line for line in text.splitlines() if line.startswith("flags")).split(":", 1)[1].split()
        assert cpu["simd"] == [f for f in SIMD if f in flags]
    assert env["blas"] and all(len(k.split(" ", 1)) == 2 for k in env["blas"])
    assert env["packages"]["scikit-learn"] is not None  # the GMM prior's EM
