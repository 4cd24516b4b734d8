"""mkdocs build hook: the results page is generated from the `summary.json` files of sweeps
(`psuite sweep ... --out docs/results/...`) and the `results.json` files of single runs
(`psuite reproduce ... --out docs/results/...`, `psuite demo --out docs/results/demo`) under
docs/results/, so every number on it sits next to the command that printed it. Nothing here
computes a number."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from reproduce.sweep import describe_check, describe_compute

MARKER = "<!-- results: generated at build time from docs/results/*/results.json -->"


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return "-" if v is None else str(v).replace("|", "\\|")


def _table(rows: list[dict[str, Any]], cols: list[str] | None = None) -> str:
    if not rows:
        return ""
    cols = cols or list(rows[0])
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(out) + "\n"


def render(results_dir: Path) -> str:
    """Markdown for every results.json under `results_dir`, in name order."""
    parts = []
    for path in sorted(results_dir.glob("*/results.json")):
        r = json.loads(path.read_text())
        rel = path.parent.relative_to(results_dir)
        env = r.get("environment") or {}
        status = "" if not r.get("checks") else (" — all checks passed" if r["passed"] else " — **a check failed**")
        parts.append(f"## {rel.as_posix()}{status}\n")
        command = r.get("command") or "(no command recorded)"
        parts.append(f"{r.get('paper', '')}. Printed by:\n\n```sh\n{command}\n```\n")
        parts.append(f"Seed {r['seed']}, {'quick' if r['quick'] else 'full'} run, {r['wall_time']:.0f} s on "
                     f"{env.get('cpus', '?')} cores ({env.get('platform', 'unknown platform')}, Python "
                     f"{env.get('python', '?')}, torch threads {env.get('torch_threads', '?')}).\n")
        if r.get("checks"):
            parts.append(_table(r["checks"], ["metric", "value", "op", "reference", "tolerance", "kind", "passed"]))
        for title, rows in (r.get("tables") or {}).items():
            parts.append(f"**{title}**\n\n" + _table(rows))
        for fig in r.get("figures") or []:
            parts.append(f"![{fig}](results/{rel.as_posix()}/{fig})\n")
    return "\n".join(parts) if parts else "No results files yet.\n"


def _interval(lo: Any, hi: Any) -> str:
    return "-" if lo is None or hi is None else f"[{_fmt(lo)}, {_fmt(hi)}]"


def render_sweeps(results_dir: Path) -> str:
    """Markdown for every sweep's summary.json under `results_dir` (`psuite sweep ... --out`)."""
    parts = []
    for path in sorted(results_dir.glob("*/summary.json")):
        s = json.loads(path.read_text())
        rel = path.parent.relative_to(results_dir)
        env = s.get("environment") or {}
        status = " — all claims hold" if s.get("passed") else " — **a claim does not hold**"
        if "selection" in s:
            status = f" — chosen on validation: {s['selection']['best']}"
        parts.append(f"## {rel.as_posix()}{status}\n")
        parts.append(f"Seeds {s['seeds']} ({'quick' if s['quick'] else 'full'} runs), engine {s['engine']}, "
                     f"{env.get('cpus', '?')} cores. Printed by:\n\n```sh\n{s.get('command', '(no command)')}\n```\n")
        if cost := describe_compute(s.get("compute") or {}):
            parts.append(f"Compute: {cost}.\n")
        rows = []
        for c in s["checks"]:
            check = describe_check(c, _fmt)
            rows.append({"metric": c["metric"], "config": c["config"], "n": c["n"], "mean": c["mean"],
                         "IQM": c["iqm"], "95 % CI (IQM)": _interval(c["ci_low"], c["ci_high"]), "check": check,
                         "holds": c["passed"] if c["scope"] != "reported" else "-"})
        parts.append(_table(rows))
        comps = [{"comparison": c["comparison"], "config": c["config"], "n": c["n"], "P(better > worse)": c["p"],
                  "95 % CI": _interval(c["ci_low"], c["ci_high"]), "holds": c.get("passed", "-")}
                 for c in s.get("comparisons", [])]
        if comps:
            parts.append("**Probability of improvement (rliable)**\n\n" + _table(comps))
        if "selection" in s:
            sel = s["selection"]
            parts.append(f"**{sel['metric']} by configuration (IQM over seeds, validation set)**\n\n" + _table(
                [{"config": k, **v, "chosen": k == sel["best"]} for k, v in sel["by_config"].items()]))
        for f in s.get("failures", []):
            parts.append(f"- {f['config']} seed {f['seed']} failed: {_fmt(f['error'])}\n")
        for fig in s.get("figures") or []:
            parts.append(f"![{fig}](results/{rel.as_posix()}/{fig})\n")
    return "\n".join(parts)


SWEEPS = "<!-- sweeps: generated at build time from docs/results/*/summary.json -->"


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    results = Path(config["docs_dir"]) / "results"
    if SWEEPS in markdown:
        markdown = markdown.replace(SWEEPS, render_sweeps(results) or "No sweeps yet.\n")
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, render(results))
    return markdown
