from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(params=[0], ids=lambda s: f"seed{s}")
def seed(request: pytest.FixtureRequest) -> int:
    """Seed fixture; widen `params` locally to sweep seeds."""
    return int(request.param)


@pytest.fixture
def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)
