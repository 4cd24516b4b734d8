"""The numerics pins (policysearch/numerics.py): in force in the test process, which tests/conftest.py
pins before numpy loads, and refused where they would be ignored or clash."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from policysearch import numerics

ROOT = Path(__file__).resolve().parents[2]
pinned = pytest.mark.skipif(numerics.unpinnable_reason() is not None, reason=f"{numerics.unpinnable_reason()}")


@pinned
def test_the_libraries_run_the_pinned_kernels() -> None:
    import torch
    from threadpoolctl import threadpool_info

    assert numerics.active() == numerics.PINS
    openblas = [p for p in threadpool_info() if p.get("internal_api") == "openblas"]
    assert openblas and {p["architecture"] for p in openblas} == {"Haswell"}
    assert torch.backends.cpu.get_cpu_capability() == "AVX2"
    from numpy._core._multiarray_umath import __cpu_features__

    assert not any(__cpu_features__.get(f) for f in numerics.PINS["NPY_DISABLE_CPU_FEATURES"].split())


def _pin_in_fresh_python(env: dict[str, str], code: str = "") -> subprocess.CompletedProcess[str]:
    path = str(ROOT / "policysearch" / "numerics.py")
    script = ("import importlib.util, sys\n"
              f"spec = importlib.util.spec_from_file_location('numerics', {path!r})\n"
              "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
              f"{code}\nprint(sorted(m.pin()))\n")
    return subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)


@pinned
def test_pinning_refuses_after_numpy_and_a_clashing_value() -> None:
    clean = {k: v for k, v in os.environ.items() if k not in numerics.PINS}
    ok = _pin_in_fresh_python(clean)
    assert ok.returncode == 0 and ok.stdout.strip() == str(sorted(numerics.PINS))
    late = _pin_in_fresh_python(clean, "import numpy")
    assert late.returncode != 0 and "before importing numpy" in late.stderr
    clash = _pin_in_fresh_python({**clean, "OPENBLAS_CORETYPE": "SkylakeX"})
    assert clash.returncode != 0 and "'OPENBLAS_CORETYPE': 'SkylakeX'" in clash.stderr


def test_a_processor_without_fma_is_named() -> None:
    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the flags check is for x86-64")
    assert numerics.unpinnable_reason({"avx", "avx2"}) == "this processor lacks fma"
    assert numerics.unpinnable_reason({"avx2", "fma", "sse2"}) is None
