"""The .npz container: round trips of every dtype and metadata kind, every malformed-metadata branch."""
import json
import os
import zipfile

import numpy as np
import pytest

from neuralatlas.errors import FormatError
from neuralatlas.io.npzfile import MAGIC, atomic_path, read_meta, read_npz, validate_meta, write_npz

DTYPES = ["bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
          "float16", "float32", "float64", "complex64", "complex128", "<U5", "|S3"]


def _array(dtype, rng):
    dt = np.dtype(dtype)
    if dt.kind == "b":
        return rng.random((3, 4)) > 0.5
    if dt.kind in "iu":
        info = np.iinfo(dt)
        return np.array([[info.min, info.max, 0], [1, 2, 3]], dtype=dt)
    if dt.kind == "f":
        return np.array([[np.inf, -np.inf, np.nan], [0.1, -0.0, np.finfo(dt).tiny]], dtype=dt)
    if dt.kind == "c":
        return (rng.normal(size=(2, 2)) + 1j * rng.normal(size=(2, 2))).astype(dt)
    if dt.kind == "U":
        return np.array(["ab", "évé", ""], dtype=dt)
    return np.array([b"ab", b"\x00x", b""], dtype=dt)


@pytest.mark.parametrize("dtype", DTYPES)
def test_round_trip_of_every_dtype(tmp_path, dtype):
    a = _array(dtype, np.random.default_rng(0))
    p = write_npz(tmp_path / "a.npz", kind="test", version=3, arrays={"a": a}, descriptions={"a": "an array"}, meta={})
    arrays, meta = read_npz(p, kind="test", max_version=3)
    b = arrays["a"]
    assert b.dtype == a.dtype and b.shape == a.shape
    np.testing.assert_array_equal(b, a)
    assert meta["arrays"]["a"] == {"shape": list(a.shape), "dtype": str(a.dtype), "description": "an array"}


def test_round_trip_of_shapes_and_metadata_kinds(tmp_path):
    from pathlib import Path

    arrays = {"scalar": np.float64(2.5), "empty": np.zeros((0, 3)), "big": np.arange(24).reshape(2, 3, 4),
              "bytes": np.frombuffer(b"\x89PNG", dtype=np.uint8)}
    meta = {"nested": {"a": [1, 2.5, None, True, "s"], "b": {"c": {}}}, "numpy_scalar": np.float32(1.5),
            "numpy_int": np.int64(7), "numpy_array": np.arange(3), "path": Path("/x/y"), "unicode": "évé ∂",
            "provenance": {"input": "/x", "sha256": "0" * 64}, "config": {"steps": 3}, "none": None}
    p = write_npz(tmp_path / "m.npz", kind="k", version=0, arrays=arrays, descriptions={k: k for k in arrays}, meta=meta)
    got, m = read_npz(p)
    for k, v in arrays.items():
        np.testing.assert_array_equal(got[k], v)
        assert got[k].shape == np.shape(v)
    assert m["nested"] == meta["nested"] and m["numpy_scalar"] == 1.5 and m["numpy_int"] == 7
    assert m["numpy_array"] == [0, 1, 2] and m["path"] == "/x/y" and m["unicode"] == "évé ∂" and m["none"] is None
    assert m["format"] == MAGIC and m["kind"] == "k" and m["version"] == 0
    assert read_meta(p) == m
    # readable with nothing but numpy and json, no pickles
    with np.load(p, allow_pickle=False) as z:
        assert json.loads(bytes(z["__meta__"]).decode())["kind"] == "k"


def test_write_refuses_objects_and_undescribed_arrays(tmp_path):
    with pytest.raises(TypeError, match="dtype object"):
        write_npz(tmp_path / "o.npz", kind="k", version=1, arrays={"o": np.array([{}], dtype=object)},
                  descriptions={"o": "x"}, meta={})
    with pytest.raises(KeyError, match="no description"):
        write_npz(tmp_path / "o.npz", kind="k", version=1, arrays={"o": np.zeros(2)}, descriptions={}, meta={})
    with pytest.raises(TypeError, match="not JSON serialisable"):
        write_npz(tmp_path / "o.npz", kind="k", version=1, arrays={}, descriptions={}, meta={"x": object()})
    assert not list(tmp_path.iterdir())       # nothing half-written is left


def test_atomic_path_keeps_the_old_file_on_failure(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_text("new")
            raise RuntimeError
    assert p.read_text() == "old" and os.listdir(tmp_path) == ["out.txt"]
    with atomic_path(p) as tmp:
        tmp.write_text("new")
    assert p.read_text() == "new" and os.listdir(tmp_path) == ["out.txt"]


def _raw(path, meta, arrays=None, *, meta_bytes=None):
    """A file with arbitrary (possibly malformed) metadata, bypassing write_npz."""
    payload = {k: np.asarray(v) for k, v in (arrays or {}).items()}
    b = meta_bytes if meta_bytes is not None else json.dumps(meta).encode()
    payload["__meta__"] = np.frombuffer(b, dtype=np.uint8)
    with open(path, "wb") as f:
        np.savez(f, **payload)
    return path


def _good(**over):
    m = {"format": MAGIC, "kind": "k", "version": 1,
         "arrays": {"a": {"shape": [2], "dtype": "float64", "description": "x"}}}
    m.update(over)
    return m


SPEC = {"shape": [2], "dtype": "float64", "description": "x"}
MALFORMED = {
    "meta_is_a_list": ([1, 2], "not a neuralatlas file"),
    "meta_is_a_string": ("neuralatlas", "not a neuralatlas file"),
    "other_format": (_good(format="numpy"), "not a neuralatlas file"),
    "no_format": ({k: v for k, v in _good().items() if k != "format"}, "not a neuralatlas file"),
    "kind_missing": ({k: v for k, v in _good().items() if k != "kind"}, "'kind' must be a non-empty string"),
    "kind_number": (_good(kind=3), "'kind' must be a non-empty string"),
    "kind_empty": (_good(kind=""), "'kind' must be a non-empty string"),
    "version_string": (_good(version="abc"), "'version' must be a non-negative integer, got 'abc'"),
    "version_float": (_good(version=1.5), "'version' must be a non-negative integer"),
    "version_bool": (_good(version=True), "'version' must be a non-negative integer"),
    "version_negative": (_good(version=-1), "'version' must be a non-negative integer"),
    "version_missing": ({k: v for k, v in _good().items() if k != "version"}, "'version' must be"),
    "version_null": (_good(version=None), "'version' must be"),
    "arrays_list": (_good(arrays=[SPEC]), "'arrays' must be an object, got list"),
    "arrays_missing": ({k: v for k, v in _good().items() if k != "arrays"}, "'arrays' must be an object, got nothing"),
    "arrays_string": (_good(arrays="a"), "'arrays' must be an object, got str"),
    "spec_not_object": (_good(arrays={"a": [2]}), "the spec of array 'a' must be an object"),
    "spec_without_shape": (_good(arrays={"a": {"dtype": "float64"}}), "array 'a' has no valid 'shape'"),
    "shape_string": (_good(arrays={"a": {**SPEC, "shape": "2"}}), "array 'a' has no valid 'shape'"),
    "shape_negative": (_good(arrays={"a": {**SPEC, "shape": [-2]}}), "array 'a' has no valid 'shape'"),
    "shape_float": (_good(arrays={"a": {**SPEC, "shape": [2.0]}}), "array 'a' has no valid 'shape'"),
    "shape_nested": (_good(arrays={"a": {**SPEC, "shape": [[2]]}}), "array 'a' has no valid 'shape'"),
    "spec_without_dtype": (_good(arrays={"a": {"shape": [2]}}), "array 'a' has no valid 'dtype'"),
    "dtype_number": (_good(arrays={"a": {**SPEC, "dtype": 8}}), "array 'a' has no valid 'dtype'"),
    "description_number": (_good(arrays={"a": {**SPEC, "description": 1}}), "'description' of array 'a'"),
    "shape_mismatch": (_good(arrays={"a": {**SPEC, "shape": [3]}}), "array 'a' does not match its metadata"),
    "dtype_mismatch": (_good(arrays={"a": {**SPEC, "dtype": "int64"}}), "array 'a' does not match its metadata"),
    "array_missing": (_good(arrays={"a": SPEC, "b": SPEC}), "array 'b' missing"),
    "array_undescribed": (_good(arrays={}), "array 'a' is not described"),
    "provenance_list": (_good(provenance=["x"]), "'provenance' must be an object"),
    "config_string": (_good(config="x"), "'config' must be an object"),
}


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_every_malformed_metadata_branch_is_a_one_line_format_error(tmp_path, name):
    meta, pattern = MALFORMED[name]
    p = _raw(tmp_path / f"{name}.npz", meta, {"a": np.zeros(2)})
    with pytest.raises(FormatError, match=pattern) as e:
        read_npz(p)
    assert str(e.value).startswith(str(p)) and "\n" not in str(e.value)
    with pytest.raises(FormatError):
        validate_meta(meta, {"a": np.zeros(2)})


BROKEN_BYTES = {
    "not_json": (b"{nope", "corrupted file"),
    "not_utf8": (b"\xff\xfe\x00", "corrupted file"),
    "deep": (b"[" * 100000 + b"]" * 100000, "corrupted file"),
}


@pytest.mark.parametrize("name", sorted(BROKEN_BYTES))
def test_metadata_that_is_not_json(tmp_path, name):
    b, pattern = BROKEN_BYTES[name]
    p = _raw(tmp_path / f"{name}.npz", None, {}, meta_bytes=b)
    with pytest.raises(FormatError, match=pattern) as e:
        read_npz(p)
    assert "\n" not in str(e.value)


def test_metadata_stored_as_another_dtype(tmp_path):
    p = tmp_path / "f.npz"
    np.savez(p, __meta__=np.zeros(3, dtype=np.float64))
    with pytest.raises(FormatError, match="metadata is not a byte string"):
        read_npz(p)


def test_kind_and_version_checks(tmp_path):
    p = write_npz(tmp_path / "a.npz", kind="a", version=5, arrays={}, descriptions={}, meta={})
    with pytest.raises(FormatError, match="is a 'a' file, expected 'b'"):
        read_npz(p, kind="b")
    with pytest.raises(FormatError, match="format version 5 is newer .*reads up to 4"):
        read_npz(p, max_version=4)
    assert read_npz(p, kind="a", max_version=5)[1]["version"] == 5


def test_files_that_are_not_neuralatlas_files(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        read_npz(tmp_path / "missing.npz")
    with pytest.raises(FormatError, match="is a directory"):
        read_npz(tmp_path)
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(FormatError, match="not an .npz archive"):
        read_npz(tmp_path / "text.npz")
    np.savez(tmp_path / "plain.npz", x=np.zeros(2))
    with pytest.raises(FormatError, match="no metadata"):
        read_npz(tmp_path / "plain.npz")
    # a truncated archive
    good = write_npz(tmp_path / "g.npz", kind="k", version=1, arrays={"a": np.arange(1000.0)},
                     descriptions={"a": "x"}, meta={})
    data = good.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError):
        read_npz(tmp_path / "cut.npz")
    # a pickled member is refused, not unpickled
    with zipfile.ZipFile(tmp_path / "pk.npz", "w") as z:
        z.writestr("__meta__.npy", _npy_bytes(np.frombuffer(json.dumps(_good(arrays={})).encode(), np.uint8)))
        z.writestr("o.npy", _npy_bytes(np.array([{}], dtype=object)))
    with pytest.raises(FormatError, match="corrupted file"):
        read_npz(tmp_path / "pk.npz")


def _npy_bytes(a):
    import io

    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def test_every_file_records_when_and_by_what_it_was_written(tmp_path):
    import datetime as dt

    from neuralatlas import __version__
    from neuralatlas.export.describe import describe

    before = dt.datetime.now(dt.timezone.utc).replace(microsecond=0)
    # a caller's stale stamp (a re-saved file) is replaced by the new one
    p = write_npz(tmp_path / "w.npz", kind="pair", version=1, arrays={"a": np.zeros(2)}, descriptions={"a": "x"},
                  meta={"written": {"at": "1999-01-01T00:00:00+00:00", "by": "neuralatlas 0.0.1"}})
    _, m = read_npz(p)
    at = dt.datetime.fromisoformat(m["written"]["at"])
    assert before <= at <= dt.datetime.now(dt.timezone.utc) and m["written"]["by"] == f"neuralatlas {__version__}"
    doc = describe(p)  # a kind without provenance of its own: info shows the stamp, not "not recorded"
    assert doc["created"] == m["written"]["at"] and doc["neuralatlas_version"] == __version__
