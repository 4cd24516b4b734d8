from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from types import ModuleType


def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# Before numpy or torch load: OpenBLAS's, numpy's, ATen's and oneDNN's kernels pinned to those of an
# AVX2+FMA host, so the golden files and the rounding-level checks see fewer host differences
# (policysearch/numerics.py, loaded by path: importing the package would import numpy first).
# Subprocesses (Ray workers, process pools, the CLI tests) inherit the variables.
numerics = _load(Path(__file__).resolve().parents[1] / "policysearch" / "numerics.py")
UNPINNED = numerics.unpinnable_reason()
"""Why the numerics are not pinned on this host (None: they are); the golden tests skip then."""
if UNPINNED is None:
    numerics.pin()

import numpy as np  # noqa: E402
import pytest  # noqa: E402

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(params=[0], ids=lambda s: f"seed{s}")
def seed(request: pytest.FixtureRequest) -> int:
    """Seed fixture; widen `params` locally to sweep seeds."""
    return int(request.param)


@pytest.fixture
def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


@pytest.fixture(scope="session")
def reach_weights():
    """The reach cost without its smoothness term, that of `demos`."""
    from trajopt.ocp import ReachWeights

    return ReachWeights(smoothness=0.0)


@pytest.fixture(scope="session")
def demos(reach_weights):
    """Four planar2 reaching demonstrations (iLQR + TVLQR in MuJoCo, seed 3, `reach_weights`), the
    conditions the GPS, oracle and pipeline tests start from (`tests/golden/golden.py` makes its
    GPS iterations from the same ones)."""
    from trajopt.demos import DemoConfig, generate_demos

    return generate_demos(DemoConfig(n_episodes=4, seed=3, n_workers=1, weights=reach_weights))


@pytest.fixture(scope="session")
def golden() -> ModuleType:
    """tests/golden/golden.py: the functions that produce the golden files, and their folder."""
    if UNPINNED is not None:
        pytest.skip(f"the golden files hold for the pinned numerics (policysearch/numerics.py); {UNPINNED}")
    return _load(Path(__file__).resolve().parent / "golden" / "golden.py")
