"""Fewer host-dependent floating-point paths: the environment variables that stop numerical
libraries from choosing their kernels by the processor they find.

numpy, OpenBLAS, MKL, PyTorch and numba each pick their kernels at run time from the processor's
vector extensions (and MKL from its vendor), and different kernels round differently. The
suite's runs are chaotic where it matters (a line search that accepts another step, a contact
that happens or not), so a rounding difference in the 16th digit becomes another result: the
same seed and the same package versions can give other numbers on an AVX-512 Xeon than on an
AVX2 EPYC. `PINS` fixes the choices that can be fixed without changing an AVX2 host's numbers,
to kernels every x86-64 host with AVX2 and FMA has:

- `OPENBLAS_CORETYPE=Haswell`: numpy's and scipy's OpenBLAS use the AVX2 kernels and their
  blocking, not SkylakeX's or Zen's.
- `ATEN_CPU_CAPABILITY=avx2`, `ONEDNN_MAX_CPU_ISA=AVX2`: PyTorch's own kernels and oneDNN
  without their AVX-512 paths.
- `NPY_DISABLE_CPU_FEATURES`: numpy's ufunc loops without their AVX-512 targets (the names are
  numpy 2's dispatch targets; numpy refuses names it does not dispatch on).

Not pinned, and so still host-dependent: PyTorch's MKL (`MKL_CBWR=COMPATIBLE` is the only
reproducibility mode MKL honours on a processor that is not Intel's; `AVX2` reports `CNR:AUTO`
on an AMD one) and numba's code generation (`NUMBA_CPU_NAME=generic`). Both change the numbers
on an AVX2 EPYC itself, and with them a single-seed check (gps-peg's quick run) fails that
passes without them. MuJoCo, Pinocchio and CasADi are compiled without run-time dispatch.

The pins take effect only if they are set before the libraries load, so `pin()` refuses once
any of them is imported; the test suite's `tests/conftest.py` calls it first thing. This module
imports nothing but the standard library, so it can be loaded by path before numpy.
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import MutableMapping

PINS: dict[str, str] = {
    "OPENBLAS_CORETYPE": "Haswell",
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
}
"""Environment variable -> value: each library's kernel choice fixed (module docstring)."""

REQUIRED = ("avx2", "fma")
"""The processor flags the pinned kernels need (`OPENBLAS_CORETYPE=Haswell` would stop with an
illegal instruction without them)."""

LIBRARIES = ("numpy", "scipy", "torch")
"""The modules that read the pins when they load."""


def cpu_flags(cpuinfo: str = "/proc/cpuinfo") -> set[str]:
    """The processor's feature flags (empty where /proc/cpuinfo is not readable)."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                key, sep, value = line.partition(":")
                if sep and key.strip() == "flags":
                    return set(value.split())
    except OSError:
        pass
    return set()


def unpinnable_reason(flags: set[str] | None = None) -> str | None:
    """Why this host cannot run the pinned kernels, or None where it can."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return f"the pins are for x86-64 processors; this one is {platform.machine()}"
    flags = cpu_flags() if flags is None else flags
    missing = [f for f in REQUIRED if f not in flags]
    return f"this processor lacks {', '.join(missing)}" if missing else None


def pin(environ: MutableMapping[str, str] = os.environ) -> dict[str, str]:
    """Set `PINS` in `environ` (a value already there is checked, not changed) and return them.

    Raises RuntimeError if a library that reads them is already imported (they would be ignored
    silently), if this host cannot run the pinned kernels, or if `environ` sets one of them to
    another value."""
    loaded = [m for m in LIBRARIES if m in sys.modules]
    if loaded:
        raise RuntimeError(f"pin the numerics before importing {', '.join(loaded)}: they read the pins when they load")
    reason = unpinnable_reason()
    if reason is not None:
        raise RuntimeError(f"cannot pin the numerics: {reason}")
    clash = {k: environ[k] for k, v in PINS.items() if k in environ and environ[k] != v}
    if clash:
        raise RuntimeError(f"the environment sets {clash}; the pinned values are {dict((k, PINS[k]) for k in clash)}")
    for key, value in PINS.items():
        environ[key] = value
    return dict(PINS)


def active(environ: MutableMapping[str, str] = os.environ) -> dict[str, str | None]:
    """Each pin's value in `environ` (None where unset): what a run's record states."""
    return {key: environ.get(key) for key in PINS}
