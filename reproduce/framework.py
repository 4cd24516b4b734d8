"""The reproduce framework: registered reproductions, reference numbers, checks and results files.

A reproduction is a module in `reproduce/` with a `run(ctx: RunContext) -> Outcome` function,
registered by short name in `reproduce.REGISTRY`. Its reference numbers live in
`data/references/<name>.json`:

    {
      "name": "...", "paper": "...", "citation": "...",
      "checks": [
        {"metric": "return_z", "op": "<=", "reference": 4.0, "tolerance": 0.0,
         "kind": "exact | read | read-off-figure | recalled | issue-target",
         "source": "where the number comes from", "how": "why this tolerance"}
      ]
    }

`op` is one of `within` (|value - reference| <= tolerance), `>=` (value >= reference - tolerance),
`<=` (value <= reference + tolerance) and `true` (the metric is a boolean that must hold). A check
may carry a `"quick": {...}` override of reference/tolerance for the `--quick` run; the override is
in the file so it is stated, not hidden. `"full_only"` checks need what only the full run
measures, `"quick_only"` ones stand in, in a single quick run, for a claim the full run checks
over seeds.

Claims over seeds (`psuite sweep`, `reproduce.sweep`) sit beside the per-run checks:

    "seeds": 10,                                  the full run's seed count (sweep's default)
    "over_seeds": [{"metric", "statistic": "iqm" | "mean" | "ci_low" | "ci_high", "op",
                    "reference", "tolerance", "kind", "source", "how"}],
    "comparisons": [{"label", "better", "worse", "check": {"statistic": "p" | "ci_low", "op",
                     "reference"}}],               rliable's probability of improvement
    "report": ["metric", ...],                    summarised over seeds without a check
    "profiles": {"methods": {"label": "metric"}, "range": [lo, hi], "xlabel": "..."}

A run writes `DIR/results.json`:
    {name, paper, seed, quick, command, settings, config, environment, metrics, metric_roles,
     checks: [{metric, value, reference, tolerance, op, passed, kind, source}], passed, figures,
     tables, wall_time}
and its figures as PNG in DIR. `command` is the shipped command that wrote the file and
`environment` the machine, the numerics pins in force (`policysearch.numerics`) and the package
versions it ran with, so a number quoted from the file
can be quoted with the command that printed it (the docs' results page does).
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from policysearch import numerics
from policysearch.data.atomic import atomic_write
from policysearch.data.paths import data_dir
from reproduce.heldout import metric_roles

OPS = ("within", ">=", "<=", "true")


@dataclass(frozen=True)
class RunContext:
    """What a reproduction is asked to do."""

    name: str
    """Registered short name."""
    seed: int
    """Master seed; every random choice in the run derives from it."""
    quick: bool
    """Small version (CI); the full version is the default."""
    out: Path
    """Output directory for results.json and figures."""
    progress: Callable[[str, float], None] = field(default=lambda msg, frac: None)
    """progress(message, fraction in [0, 1]) for the CLI's progress bar."""
    settings: Mapping[str, str] = field(default_factory=dict)
    """`key=value` settings (`--set`) for the reproduction's `SETTINGS` config (`reproduce.settings`)."""

    def configure(self, config: Any) -> Any:
        """`config` with this run's settings applied."""
        from reproduce.settings import apply_settings

        return apply_settings(config, self.settings) if self.settings else config

    def figure_path(self, stem: str) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        return self.out / f"{stem}.png"


@dataclass
class Outcome:
    """What a reproduction returns: metric values (JSON-friendly) and the figures it wrote."""

    metrics: dict[str, Any]
    figures: list[Path] = field(default_factory=list)
    tables: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Optional named tables (list of rows) printed by the CLI and stored in results.json."""


@dataclass(frozen=True)
class CheckResult:
    metric: str
    value: Any
    reference: Any
    tolerance: float
    op: str
    passed: bool
    kind: str
    source: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "metric": self.metric,
            "value": jsonable(self.value),
            "reference": jsonable(self.reference),
            "tolerance": self.tolerance,
            "op": self.op,
            "passed": self.passed,
            "kind": self.kind,
            "source": self.source,
        }


def save_figure(fig: Any, path: Path, *, dpi: int = 120) -> Path:
    """Write a matplotlib figure as PNG through `atomic_write` (no half-written image on a kill)."""
    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=dpi)
    return path


def references_path(name: str) -> Path:
    return data_dir() / "references" / f"{name}.json"


def load_references(name: str) -> dict[str, Any]:
    """Read and validate `data/references/<name>.json`."""
    path = references_path(name)
    if not path.exists():
        raise FileNotFoundError(f"reproduction {name!r} has no reference file at {path}")
    refs = json.loads(path.read_text())
    for key in ("name", "paper", "checks"):
        if key not in refs:
            raise ValueError(f"{path}: missing key {key!r}")
    if refs["name"] != name:
        raise ValueError(f"{path}: name is {refs['name']!r}, expected {name!r}")
    for i, chk in enumerate(refs["checks"]):
        for key in ("metric", "op", "kind", "source"):
            if key not in chk:
                raise ValueError(f"{path}: checks[{i}] is missing {key!r}")
        if chk["op"] not in OPS:
            raise ValueError(f"{path}: checks[{i}].op is {chk['op']!r}, expected one of {OPS}")
        if chk["op"] != "true" and "reference" not in chk:
            raise ValueError(f"{path}: checks[{i}] ({chk['metric']}) needs a 'reference'")
    return refs


def applies(spec: Mapping[str, Any], quick: bool) -> bool:
    """Whether a check applies to a quick (or a full) run: not `full_only` when quick, not
    `quick_only` when full."""
    return not ((quick and spec.get("full_only")) or (not quick and spec.get("quick_only")))


def evaluate_check(spec: Mapping[str, Any], metrics: Mapping[str, Any], *, quick: bool) -> CheckResult:
    """Compare one metric with its reference as the spec says; a missing or NaN metric fails."""
    spec = {**spec, **(spec.get("quick", {}) if quick else {})}
    metric, op = spec["metric"], spec["op"]
    value = metrics.get(metric)
    ref = spec.get("reference")
    tol = float(spec.get("tolerance", 0.0))
    passed = False
    if op == "true":
        passed = bool(value) if isinstance(value, bool | np.bool_) else False
    elif isinstance(value, int | float | np.number) and math.isfinite(float(value)):
        v, r = float(value), float(ref)  # type: ignore[arg-type]  # load_references ensures a reference
        if op == "within":
            passed = abs(v - r) <= tol
        elif op == ">=":
            passed = v >= r - tol
        elif op == "<=":
            passed = v <= r + tol
    return CheckResult(metric, value, ref, tol, op, bool(passed), spec["kind"], spec["source"])


def jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        f = float(x)
        return f if math.isfinite(f) else str(f)
    if isinstance(x, Path):
        return str(x)
    return x


@dataclass(frozen=True)
class RunResult:
    name: str
    paper: str
    seed: int
    quick: bool
    metrics: dict[str, Any]
    checks: list[CheckResult]
    figures: list[Path]
    tables: dict[str, list[dict[str, Any]]]
    wall_time: float
    path: Path
    command: str | None = None
    """The command line that produced the run (None: called from Python)."""
    settings: Mapping[str, str] = field(default_factory=dict)
    """The run's `--set` settings."""
    config: Mapping[str, str] | None = None
    """Every setting the run used, defaults included (`reproduce.settings.resolved_settings`;
    None: the reproduction has no settings)."""

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "paper": self.paper,
            "seed": self.seed,
            "quick": self.quick,
            "command": self.command,
            "settings": dict(self.settings),
            "config": None if self.config is None else dict(self.config),
            "environment": environment(),
            "metrics": jsonable(self.metrics),
            # Which metrics were computed on a validation or a test set (`reproduce.heldout`).
            "metric_roles": metric_roles(self.metrics),
            "checks": [c.to_dict() for c in self.checks],
            "passed": self.passed,
            "figures": [p.name for p in self.figures],
            "tables": jsonable(self.tables),
            "wall_time": self.wall_time,
        }


def environment() -> dict[str, Any]:
    """The machine and the versions of the packages the numbers depend on."""
    import importlib.metadata as md

    blas = _blas_info()  # each loaded BLAS, with its threads and the kernel set it chose (e.g. openblas Haswell)
    versions: dict[str, str | None] = {}
    for pkg in ("policy-search-suite", "numpy", "scipy", "scikit-learn", "torch", "mujoco", "pin", "casadi",
                "gymnasium", "cvxpy", "osqp", "numba", "ray", "rliable", "stable-baselines3"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = None
    return {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "cpu": _cpu(), "torch_threads": _torch_threads(), "blas_threads": _blas_threads(blas),
            "blas": [f"{p.get('internal_api')} {p.get('architecture')}" for p in blas],
            "numerics": numerics.active(), "packages": versions}


def kept_row(keep: Path | None, name: str, made_with: Any, compute: Callable[[], Any], *,
             dump: Callable[[Any], Any] = lambda row: row, load: Callable[[Any], Any] = lambda row: row,
             progress: Callable[[str, float], None] = lambda msg, frac: None) -> Any:
    """One row of a long run, kept in `keep`/<name>.row.json as soon as `compute` returns it, so
    that a seed killed later (a sweep runs an incomplete seed again whole) computes only the rows
    not yet kept. A kept row is used only where it was made with the same `made_with` (the run's
    settings and seed, and what the row is) and in the same place: package versions, processor,
    thread counts and numerics pins (`environment`). Rows must not share random state, so that a
    resumed seed's rows equal an uninterrupted run's. `dump` and `load` turn a row into JSON and
    back; `drop_kept_rows` removes the files once the run's outcome is assembled."""
    if keep is None:
        return compute()
    env = environment()
    where = {k: env[k] for k in ("python", "cpu", "torch_threads", "blas_threads", "blas", "numerics", "packages")}
    key = json.loads(json.dumps({"made_with": made_with, "environment": where}, default=str))
    path = keep / f"{name}.row.json"
    try:
        kept = json.loads(path.read_text())
    except (OSError, ValueError):
        kept = None
    if isinstance(kept, dict) and kept.get("key") == key:
        progress(f"{name}: the row kept from an earlier attempt ({path.name})", 1.0)
        return load(kept["row"])
    row = compute()
    keep.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w") as f:
        json.dump({"key": key, "row": dump(row)}, f, default=_json_default)
    return row


def _json_default(value: Any) -> Any:
    """numpy's scalars and arrays as JSON (a kept row's numbers, exactly: floats are written in full)."""
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    raise TypeError(f"a kept row holds {type(value).__name__}, which JSON does not")


def drop_kept_rows(keep: Path, names: Sequence[str]) -> None:
    """Remove the files `kept_row` wrote for `names` (the run's outcome now holds the rows)."""
    for name in names:
        (keep / f"{name}.row.json").unlink(missing_ok=True)


SIMD = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl", "avx512_vnni", "avx512_bf16")
"""The vector extensions numpy, the BLAS, numba and MuJoCo choose their code paths by."""


def _cpu() -> dict[str, Any]:
    """The processor: its model and the vector extensions the libraries dispatch on. At the same
    seed and package versions a run repeats bit for bit on the same processor; on another the
    floating-point rounding can differ, and a chaotic run (contact) then takes another path."""
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, sep, value = line.partition(":")
            if sep:
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        return {"model": platform.processor() or None}
    flags = set(fields.get("flags", "").split())
    return {"model": fields.get("model name"), "family": fields.get("cpu family"), "model_number": fields.get("model"),
            "simd": [f for f in SIMD if f in flags]}


def _blas_info() -> list[dict[str, Any]]:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    return [p for p in threadpool_info() if p.get("user_api") == "blas"]


def _blas_threads(info: list[dict[str, Any]]) -> int | None:
    blas = [p["num_threads"] for p in info]
    return int(max(blas)) if blas else None


def _torch_threads() -> int | None:
    torch = sys.modules.get("torch")
    return int(torch.get_num_threads()) if torch is not None else None


def write_results(result: RunResult) -> Path:
    """Write `result` as JSON to `result.path` atomically."""
    with atomic_write(result.path, "w") as f:
        json.dump(result.to_dict(), f, indent=2)
    return result.path


def run_reproduction(
    name: str,
    run: Callable[[RunContext], Outcome],
    *,
    seed: int,
    quick: bool,
    out: Path,
    progress: Callable[[str, float], None] | None = None,
    command: str | None = None,
    settings: Mapping[str, str] | None = None,
    settings_type: type | None = None,
) -> RunResult:
    """Run one reproduction, evaluate its checks against its reference file, write results.json
    (with every setting of `settings_type`, the reproduction's `SETTINGS`, the run used)."""
    from reproduce.settings import resolved_settings

    refs = load_references(name)
    config = resolved_settings(settings_type, settings or {})
    ctx = RunContext(name=name, seed=seed, quick=quick, out=Path(out),
                     progress=progress or (lambda msg, frac: None), settings=dict(settings or {}))
    ctx.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    outcome = run(ctx)
    wall = time.perf_counter() - t0
    # "full_only": needs what only the full run measures (e.g. a baseline it alone trains);
    # "quick_only": a single-run stand-in for a claim the full run checks over seeds (`over_seeds`).
    checks = [evaluate_check(spec, outcome.metrics, quick=quick) for spec in refs["checks"] if applies(spec, quick)]
    result = RunResult(name, refs["paper"], seed, quick, outcome.metrics, checks, outcome.figures,
                       outcome.tables, wall, ctx.out / "results.json", command, dict(ctx.settings), config)
    write_results(result)
    return result
