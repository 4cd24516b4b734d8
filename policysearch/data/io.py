"""Native dataset file format: one uncompressed `.npz` archive, versioned, written atomically.

Layout (schema version 1), N episodes of lengths T_i:

    __format__            the string FORMAT_TAG
    __meta__              JSON of `DatasetMeta.to_dict()` (includes schema_version)
    lengths   (N,)        T_i
    terminated (N,)       bool
    obs       (sum(T_i + 1), *obs_shape)
    acts      (sum(T_i), *act_shape)
    rews      (sum(T_i),)
    infos/<k> (sum(T_i), ...)
    episode_info/<k> (N, ...)

No pickled objects are stored or loaded. `save_dataset` writes a temporary file beside the
target, fsyncs it and renames it over the target, so an interrupted save leaves any previous
file intact. `load_dataset` refuses, with a message naming the problem, files that are
truncated, of another format or schema version, or whose fields have inconsistent shapes.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

from policysearch.data.trajectory import SCHEMA_VERSION, Dataset, DatasetMeta, Trajectory

FORMAT_TAG = "policy-search-suite/dataset"
SUPPORTED_SCHEMA_VERSIONS = (1,)


@contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside `path`; on clean exit fsync it and rename it onto `path`.

    On any exception the temporary file is removed and `path` is untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _stack_or_empty(arrays: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(arrays) if arrays else np.zeros((0,))


def dataset_arrays(dataset: Dataset) -> dict[str, np.ndarray]:
    """The arrays `save_dataset` writes, keyed by their archive names."""
    trs = dataset.trajectories
    arrays: dict[str, np.ndarray] = {
        "__format__": np.array(FORMAT_TAG),
        "__meta__": np.array(json.dumps(dataset.meta.to_dict(), sort_keys=True)),
        "lengths": np.array([len(tr) for tr in trs], dtype=np.int64),
        "terminated": np.array([tr.terminated for tr in trs], dtype=bool),
        "obs": _stack_or_empty([tr.obs for tr in trs]),
        "acts": _stack_or_empty([tr.acts for tr in trs]),
        "rews": _stack_or_empty([tr.rews for tr in trs]),
    }
    if trs:
        for k in trs[0].infos:
            arrays[f"infos/{k}"] = np.concatenate([tr.infos[k] for tr in trs])
        for k in trs[0].episode_info:
            arrays[f"episode_info/{k}"] = np.stack([tr.episode_info[k] for tr in trs])
    return arrays


def save_dataset(dataset: Dataset, path: str | os.PathLike[str]) -> Path:
    """Write `dataset` to `path` (conventionally `*.npz`) atomically; returns the path."""
    if not isinstance(dataset, Dataset):
        raise TypeError(f"save_dataset expects a Dataset, got {type(dataset).__name__}")
    arrays = dataset_arrays(dataset)
    with atomic_write(path) as f:
        np.savez(f, allow_pickle=False, **arrays)
    return Path(path)


class DatasetFileError(ValueError):
    """A dataset file that cannot be read as a dataset of a supported schema."""


def load_dataset(path: str | os.PathLike[str]) -> Dataset:
    """Read a file written by `save_dataset`; exact inverse of it."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no dataset file at {p}")
    try:
        with np.load(p, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise DatasetFileError(
            f"{p} is not a readable dataset file (truncated, corrupted or not an .npz archive): {exc}"
        ) from exc
    return dataset_from_arrays(arrays, origin=str(p))


def dataset_from_arrays(arrays: dict[str, np.ndarray], *, origin: str = "<arrays>") -> Dataset:
    """Rebuild a `Dataset` from the archive layout described in the module docstring."""

    def need(key: str) -> np.ndarray:
        if key not in arrays:
            raise DatasetFileError(f"{origin}: missing field {key!r}; found {sorted(arrays)}")
        return arrays[key]

    tag = str(need("__format__"))
    if tag != FORMAT_TAG:
        raise DatasetFileError(f"{origin}: format tag is {tag!r}, expected {FORMAT_TAG!r}")
    try:
        meta_dict = json.loads(str(need("__meta__")))
    except json.JSONDecodeError as exc:
        raise DatasetFileError(f"{origin}: metadata is not valid JSON: {exc}") from exc
    version = meta_dict.get("schema_version")
    if version not in SUPPORTED_SCHEMA_VERSIONS:
        raise DatasetFileError(
            f"{origin}: schema_version {version!r} is not supported by this version of the suite "
            f"(supported: {list(SUPPORTED_SCHEMA_VERSIONS)}, current {SCHEMA_VERSION})"
        )
    try:
        meta = DatasetMeta.from_dict(meta_dict)
    except (TypeError, ValueError) as exc:
        raise DatasetFileError(f"{origin}: bad metadata: {exc}") from exc

    lengths = need("lengths")
    terminated = need("terminated")
    obs, acts, rews = need("obs"), need("acts"), need("rews")
    n = len(lengths)
    if lengths.ndim != 1 or not np.issubdtype(lengths.dtype, np.integer) or np.any(lengths < 0):
        raise DatasetFileError(f"{origin}: 'lengths' must be non-negative integers (N,), got {lengths.shape}")
    if terminated.shape != (n,):
        raise DatasetFileError(f"{origin}: 'terminated' has shape {terminated.shape}, expected ({n},)")
    n_steps = int(lengths.sum())
    expected = {"obs": n_steps + n, "acts": n_steps, "rews": n_steps}
    for key, arr in (("obs", obs), ("acts", acts), ("rews", rews)):
        if n and len(arr) != expected[key]:
            raise DatasetFileError(
                f"{origin}: field {key!r} has {len(arr)} rows, expected {expected[key]} "
                f"for {n} episodes of total length {n_steps}"
            )
    infos = {k.removeprefix("infos/"): v for k, v in arrays.items() if k.startswith("infos/")}
    ep_infos = {k.removeprefix("episode_info/"): v for k, v in arrays.items() if k.startswith("episode_info/")}
    for k, v in infos.items():
        if len(v) != n_steps:
            raise DatasetFileError(f"{origin}: field 'infos/{k}' has {len(v)} rows, expected {n_steps}")
    for k, v in ep_infos.items():
        if len(v) != n:
            raise DatasetFileError(f"{origin}: field 'episode_info/{k}' has {len(v)} rows, expected {n}")

    trajectories = []
    step_ends = np.cumsum(lengths)
    step_starts = step_ends - lengths
    for i in range(n):
        s, e = int(step_starts[i]), int(step_ends[i])
        try:
            trajectories.append(
                Trajectory(
                    obs=obs[s + i : e + i + 1],
                    acts=acts[s:e],
                    rews=rews[s:e],
                    terminated=bool(terminated[i]),
                    infos={k: v[s:e] for k, v in infos.items()},
                    episode_info={k: v[i] for k, v in ep_infos.items()},
                )
            )
        except (TypeError, ValueError) as exc:
            raise DatasetFileError(f"{origin}: episode {i}: {exc}") from exc
    try:
        return Dataset(tuple(trajectories), meta)
    except (TypeError, ValueError) as exc:
        raise DatasetFileError(f"{origin}: {exc}") from exc


def exchange_summary(dataset: Dataset) -> dict[str, Any]:
    """What the CLI prints after an import or export: counts, shapes, dt, source and its version."""
    prov = dataset.meta.provenance
    src = prov.get("imported_from", prov)
    return {"episodes": len(dataset), "steps": dataset.n_steps if len(dataset) else 0,
            "frames": (dataset.n_steps + len(dataset)) if len(dataset) else 0,
            "obs shape": list(dataset.obs_shape) if len(dataset) else [],
            "action shape": list(dataset.act_shape) if len(dataset) else [], "dt (s)": dataset.meta.dt,
            "source": dataset.meta.source, "source version": src.get("codebase_version") or src.get("minari_version")}
