"""Reproductions of classic experiments, each registered under a short name.

Modules are imported only when their reproduction runs, so `psuite reproduce --list` is fast.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from reproduce.framework import Outcome, RunContext


@dataclass(frozen=True)
class Entry:
    module: str
    """Module under `reproduce` holding `run(ctx) -> Outcome`."""
    summary: str
    """One line for `psuite reproduce --list`."""

    def load(self) -> Callable[[RunContext], Outcome]:
        return importlib.import_module(f"reproduce.{self.module}").run


REGISTRY: dict[str, Entry] = {
    "lqr-exact": Entry(
        "lqr_exact", "Monte-Carlo return and gradient of a linear-Gaussian policy vs the exact LQR answers"
    ),
}
