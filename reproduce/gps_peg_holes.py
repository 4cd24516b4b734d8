"""Where on the block gps-peg's policies succeed: each hole's success against where it lies.

`psuite peg-holes DIR` reads every gps-peg results.json under DIR (one run's directory or a
sweep's), draws each run's holes again from the settings it recorded (`config`: the training
grid, its inset, the validation count; `gps_peg.hole_splits`), and reports, per hole of one
split, its position and distance from the hole region's centre (q_home holds the peg 10 cm above
it), its distance to the nearest training hole, whether it lies inside the training rectangle,
and each GPS run's success on it over the seeds (IQM and 95 % stratified-bootstrap interval,
`reproduce.statistics.interval_estimates`, of the `<run>_<split>_success_by_hole` metrics: the
share of the run's evaluation starts that go in on the hole), and how the run's episodes on the
split ended over every hole and seed (`arm.peg.OUTCOMES`, from `<run>_<split>_outcomes_by_hole`
where the results record it). A figure plots success against the distance from the centre and
maps the holes. Test holes are refused for a tuning sweep's runs (a `--select` sweep: its summary
withholds them).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SPLITS = ("train", "val", "test")
SUFFIX = "_success_by_hole"
ENDS = "_outcomes_by_hole"


@dataclass(frozen=True)
class HoleReport:
    """One configuration's holes of one split and each run's success on them over the seeds."""

    config: str
    split: str
    seeds: tuple[int, ...]
    holes: np.ndarray
    """(n, 2) hole centres [m]."""
    train: np.ndarray
    """(m, 2) the training holes [m]."""
    centre: np.ndarray
    """(2,) the hole region's centre [m]."""
    rectangle: tuple[float, float, float, float]
    """x_lo, x_hi, y_lo, y_hi of the training rectangle [m]."""
    region: tuple[float, float, float, float]
    success: dict[str, list[dict[str, Any]]]
    """run -> per hole, `interval_estimates` over the seeds."""
    ends: dict[str, dict[str, int]] = field(default_factory=dict)
    """run -> how many of its episodes on the split ended each way (`arm.peg.OUTCOMES`), over
    every hole and seed; only the runs whose every seed records it."""

    @property
    def nearest_train(self) -> np.ndarray:
        """Each hole's distance to the nearest training hole [m]."""
        return np.linalg.norm(self.holes[:, None] - self.train[None], axis=2).min(axis=1)

    @property
    def inside(self) -> np.ndarray:
        x_lo, x_hi, y_lo, y_hi = self.rectangle
        return ((self.holes[:, 0] >= x_lo - 1e-12) & (self.holes[:, 0] <= x_hi + 1e-12)
                & (self.holes[:, 1] >= y_lo - 1e-12) & (self.holes[:, 1] <= y_hi + 1e-12))

    @property
    def from_centre(self) -> np.ndarray:
        """Each hole's distance from the region's centre, below the start posture's peg [m]."""
        return np.linalg.norm(self.holes - self.centre, axis=1)

    def rows(self) -> list[dict[str, Any]]:
        """One row per hole, nearest the region's centre first."""
        off, near, inside = 100 * (self.holes - self.centre), 100 * self.nearest_train, self.inside
        out = []
        for i in np.argsort(self.from_centre, kind="stable"):
            row: dict[str, Any] = {"hole": int(i), "x, y (cm)": f"{off[i, 0]:+.1f}, {off[i, 1]:+.1f}",
                                   "from the centre (cm)": round(100 * float(self.from_centre[i]), 1),
                                   "to a training hole (cm)": round(float(near[i]), 1),
                                   "inside the training rectangle": bool(inside[i])}
            for run, per_hole in self.success.items():
                e = per_hole[i]
                row[run] = f"{e['iqm']:.2f} [{e['ci_low']:.2f}, {e['ci_high']:.2f}]" if e["n"] else "-"
            out.append(row)
        return out


    def end_rows(self) -> list[dict[str, Any]]:
        """One row per run: each way its episodes ended, their count and share."""
        out = []
        for run, counts in self.ends.items():  # every outcome, in OUTCOMES' order (`gps_peg.outcome_counts`)
            total = sum(counts.values())
            out.append({"run": run, "episodes": total, **{o: f"{n} ({n / total:.2f})" for o, n in counts.items()}})
        return out


def _tuning_sweep(path: Path) -> bool:
    """Whether the results file sits in a `--select` sweep (DIR/<config>/seed-k/results.json)."""
    for d in path.parents[:3]:
        s = d / "summary.json"
        if s.is_file():
            try:
                return json.loads(s.read_text()).get("selection") is not None
            except (OSError, json.JSONDecodeError):
                return False
    return False


def hole_reports(root: Path, split: str = "test", runs: Sequence[str] = ()) -> list[HoleReport]:
    """The reports of every configuration found under `root` (module docstring)."""
    from reproduce.gps_peg import GPSPegConfig, hole_splits, outcome_counts
    from reproduce.settings import apply_settings, recorded_config
    from reproduce.statistics import interval_estimates
    from reproduce.sweep import config_label

    if split not in SPLITS:
        raise ValueError(f"--split must be one of {', '.join(SPLITS)}, got {split!r}")
    if not root.exists():
        raise ValueError(f"{root} does not exist")
    files = sorted(root.rglob("results.json")) if root.is_dir() else [root]
    groups: dict[str, list[dict[str, Any]]] = {}
    for p in files:
        try:
            r = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{p}: not a results file ({exc})") from exc
        if not isinstance(r, dict) or r.get("name") != "gps-peg":
            continue
        if r.get("config") is None:
            raise ValueError(f"{p} does not record the settings it ran with (`config`, written since results "
                             "files record every setting): run it again to place its holes")
        if split == "test" and _tuning_sweep(p):
            raise ValueError(f"{p} is a tuning sweep's run (its summary has a selection): its test holes are "
                             "withheld; use --split val or train")
        groups.setdefault(config_label(r.get("settings") or {}), []).append(r)
    if not groups:
        raise ValueError(f"no gps-peg results.json under {root}")
    from policysearch.arm.peg import PegTask

    task = PegTask.load()
    x_lo, x_hi, y_lo, y_hi = (float(v) for v in task.region)
    reports = []
    for label, rs in sorted(groups.items()):
        recorded = [recorded_config(GPSPegConfig, r["config"]) or {} for r in rs]
        if len({json.dumps(c, sort_keys=True) for c in recorded}) > 1:
            raise ValueError(f"{root}: the runs of {label!r} ran with different settings (a default changed "
                             "between them); report them apart")
        config: Mapping[str, str] = recorded[0]
        layout = hole_splits(config)
        cfg = apply_settings(GPSPegConfig(), config)
        dx, dy = cfg.train_inset
        names = sorted({k[: -len(f"_{split}{SUFFIX}")] for r in rs for k in r["metrics"]
                        if k.endswith(f"_{split}{SUFFIX}")})
        unknown = sorted(set(runs) - set(names))
        if unknown:
            raise ValueError(f"--run {', '.join(unknown)}: not in {label!r}'s results (it has {', '.join(names)})")
        chosen = [n for n in names if n in runs] if runs else names
        n_holes = len(layout[split])
        success = {}
        for name in chosen:
            per_seed = np.full((len(rs), n_holes), np.nan)
            for j, r in enumerate(rs):
                v = r["metrics"].get(f"{name}_{split}{SUFFIX}")
                if v is not None:
                    if len(v) != n_holes:
                        raise ValueError(f"seed {r['seed']}'s {name}_{split}{SUFFIX} has {len(v)} holes, its "
                                         f"settings place {n_holes}")
                    per_seed[j] = v
            success[name] = [interval_estimates(per_seed[:, i]) for i in range(n_holes)]
        ends = {}
        for name in chosen:
            recorded_ends = [r["metrics"].get(f"{name}_{split}{ENDS}") for r in rs]
            if all(e is not None for e in recorded_ends):
                ends[name] = outcome_counts(*recorded_ends)
        reports.append(HoleReport(label, split, tuple(sorted(r["seed"] for r in rs)), layout[split], layout["train"],
                                  np.array([(x_lo + x_hi) / 2, (y_lo + y_hi) / 2]),
                                  (x_lo + dx, x_hi - dx, y_lo + dy, y_hi - dy), (x_lo, x_hi, y_lo, y_hi), success,
                                  ends))
    return reports


def hole_figure(report: HoleReport, path: Path) -> Path:
    """Success against the distance from the region's centre, and the holes on the block."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from reproduce.framework import save_figure

    fig, (ax, ax_map) = plt.subplots(1, 2, figsize=(11, 4.2))
    near = 100 * report.from_centre
    for j, (run, per_hole) in enumerate(report.success.items()):
        m = np.array([[e["iqm"], e["ci_low"], e["ci_high"]] if e["n"] else [np.nan] * 3 for e in per_hole])
        x = near + 0.12 * (j - (len(report.success) - 1) / 2)  # side by side where runs share a hole
        ax.errorbar(x, m[:, 0], yerr=[m[:, 0] - m[:, 1], m[:, 2] - m[:, 0]], fmt="o", ms=4, capsize=2,
                    color=f"C{j}", label=run)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("distance from the hole region's centre (cm)")
    ax.set_ylabel(f"success on the hole ({report.split}), IQM over seeds")
    ax.legend(fontsize=7)
    c = report.centre  # the map in cm from the region's centre, as the table
    x_lo, x_hi, y_lo, y_hi = (100 * (v - c[k // 2]) for k, v in enumerate(report.region))
    ax_map.add_patch(Rectangle((x_lo, y_lo), x_hi - x_lo, y_hi - y_lo, fill=False, color="0.6", ls=":"))
    r_lo, r_hi, s_lo, s_hi = (100 * (v - c[k // 2]) for k, v in enumerate(report.rectangle))
    ax_map.add_patch(Rectangle((r_lo, s_lo), r_hi - r_lo, s_hi - s_lo, fill=False, color="k", lw=1))
    train, holes = 100 * (report.train - c), 100 * (report.holes - c)
    ax_map.plot(train[:, 0], train[:, 1], "kx", label="training holes")
    first = next(iter(report.success.values()), None)
    colour = (np.array([e["iqm"] if e["n"] else np.nan for e in first]) if first is not None
              else np.full(len(report.holes), np.nan))
    dots = ax_map.scatter(holes[:, 0], holes[:, 1], c=colour, cmap="viridis", vmin=0, vmax=1, s=60,
                          edgecolors="k", label=f"{report.split} holes")
    for i, h in enumerate(holes):
        ax_map.annotate(str(i), h, textcoords="offset points", xytext=(5, 4), fontsize=7)
    fig.colorbar(dots, ax=ax_map, label=f"{next(iter(report.success), '')} success")
    ax_map.set_aspect("equal")
    ax_map.set_xlabel("x from the centre (cm)")
    ax_map.set_ylabel("y from the centre (cm)")
    ax_map.legend(fontsize=7, loc="lower right")
    ax_map.set_title("the hole region (dotted) and the training rectangle", fontsize=9)
    fig.suptitle(f"gps-peg {report.config}: success per {report.split} hole over seeds "
                 f"{', '.join(map(str, report.seeds))}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path
