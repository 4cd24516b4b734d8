"""The native `.npz` format: exact round trips, refused files (truncated, other schema, wrong
shapes), interrupted saves and bad metadata."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from policysearch.data import (
    Dataset,
    DatasetFileError,
    DatasetMeta,
    load_dataset,
    save_dataset,
)
from policysearch.data import io as data_io


def test_save_load_round_trip_is_exact(tmp_path, rng: np.random.Generator, random_dataset) -> None:
    ds = random_dataset(rng)
    path = save_dataset(ds, tmp_path / "d.npz")
    back = load_dataset(path)
    assert back.equals(ds)
    assert back[0].acts.dtype == np.float32 and back[0].infos["success"].dtype == bool
    assert back.meta.provenance["nested"] == {"a": [1, 2]}
    # An empty dataset round-trips too.
    empty = Dataset((), DatasetMeta(source="empty"))
    assert load_dataset(save_dataset(empty, tmp_path / "e.npz")).equals(empty)


def test_truncated_file_is_refused(tmp_path, rng: np.random.Generator, random_dataset) -> None:
    path = save_dataset(random_dataset(rng), tmp_path / "d.npz")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetFileError, match=r"truncated, corrupted or not an \.npz"):
        load_dataset(path)


def test_other_schema_version_is_refused(tmp_path, rng: np.random.Generator, random_dataset) -> None:
    arrays = data_io.dataset_arrays(random_dataset(rng))
    meta = json.loads(str(arrays["__meta__"]))
    meta["schema_version"] = 99
    arrays["__meta__"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v99.npz", **arrays)
    with pytest.raises(DatasetFileError, match=r"schema_version 99 is not supported .*supported: \[1\]"):
        load_dataset(tmp_path / "v99.npz")


def test_wrong_shape_field_is_refused(tmp_path, rng: np.random.Generator, random_dataset) -> None:
    arrays = data_io.dataset_arrays(random_dataset(rng))
    arrays["rews"] = arrays["rews"][:-1]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DatasetFileError, match="field 'rews' has 12 rows, expected 13"):
        load_dataset(tmp_path / "bad.npz")
    arrays = data_io.dataset_arrays(random_dataset(rng))
    arrays["infos/gain"] = arrays["infos/gain"][:-2]
    np.savez(tmp_path / "bad2.npz", **arrays)
    with pytest.raises(DatasetFileError, match=r"field 'infos/gain' has shape \(11, 2, 3\), expected 13 rows"):
        load_dataset(tmp_path / "bad2.npz")
    arrays = data_io.dataset_arrays(random_dataset(rng))
    arrays["obs"] = np.concatenate([arrays["obs"][:, :2], arrays["obs"][:, :2]])[: len(arrays["obs"])]
    arrays["obs"][0, 0] = np.nan
    np.savez(tmp_path / "bad3.npz", **arrays)
    with pytest.raises(DatasetFileError, match="episode 0: obs has 1 non-finite"):
        load_dataset(tmp_path / "bad3.npz")
    with zipfile.ZipFile(tmp_path / "bad4.npz", "w") as z:
        z.writestr("hello.txt", "not a dataset")
    with pytest.raises(DatasetFileError, match="missing field '__format__'"):
        load_dataset(tmp_path / "bad4.npz")


def test_interrupted_save_leaves_previous_file_intact(tmp_path, rng: np.random.Generator, monkeypatch,
                                                      random_dataset) -> None:
    old = random_dataset(rng)
    path = save_dataset(old, tmp_path / "d.npz")
    before = path.read_bytes()

    def exploding_savez(f, **arrays):
        f.write(b"PK\x03\x04 partial bytes")
        raise KeyboardInterrupt("simulated interruption in the middle of the write")

    monkeypatch.setattr(data_io.np, "savez", exploding_savez)
    with pytest.raises(KeyboardInterrupt):
        save_dataset(random_dataset(rng), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]  # no temporary left behind
    monkeypatch.undo()
    assert load_dataset(path).equals(old)


def test_missing_file_and_bad_metadata(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="no dataset file"):
        load_dataset(tmp_path / "nope.npz")
    with pytest.raises(ValueError, match="dt must be a positive"):
        DatasetMeta(dt=-1.0)
    with pytest.raises(ValueError, match="unknown dataset metadata field"):
        DatasetMeta.from_dict({"colour": "red"})


@pytest.mark.parametrize(("make", "match"), [
    (lambda p, a: np.save(p.with_suffix(".npy"), np.zeros(3)) or p.with_suffix(".npy").rename(p),
     "single .npy array, not a dataset archive"),
    (lambda p, a: np.savez(p, **{**a, "lengths": np.array(3)}), "field 'lengths' must be non-negative integers"),
    (lambda p, a: np.savez(p, **{**a, "__meta__": np.array("[1, 2]")}), "metadata must be a JSON object"),
    (lambda p, a: np.savez(p, **{**a, "obs": np.array([{"a": 1}], dtype=object)}),
     "pickled objects, which are never loaded"),
    (lambda p, a: np.savez(p, **{**a, "extra": np.zeros(2)}), r"unknown field\(s\) \['extra'\]"),
    (lambda p, a: p.write_text("plain text"), "not a readable dataset file"),
])
def test_malformed_files_raise_the_documented_error_naming_the_field(tmp_path, make, match: str,
                                                                     random_dataset) -> None:
    """`make(path, arrays)` writes a bad file, `arrays` a good dataset's fields to spoil."""
    path = tmp_path / "bad.npz"
    make(path, data_io.dataset_arrays(random_dataset(np.random.default_rng(0))))
    with pytest.raises(DatasetFileError, match=match) as err:
        load_dataset(path)
    assert str(path) in str(err.value)
    assert "allow_pickle" not in str(err.value)
