"""Fuzzing every reader (issue 16, Deliver): generated mesh files, point clouds, keypoint files and npz metadata.

Each case must give a valid result or a neuralatlas user error (NeuralAtlasError: MeshError, FormatError,
KeypointError, ...) whose message is one line and names the file — never another exception, never a hang
(each case runs under a hard time limit). ``NEURALATLAS_FUZZ_EXAMPLES`` sets the examples per reader
(default 100: about 600 cases, a few seconds).
"""
import json
import os
import signal
import string
from contextlib import contextmanager

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import neuralatlas  # noqa: E402,F401
import neuralatlas.atlas.inputs  # noqa: E402,F401  (import the heavy modules outside the time limits)
import neuralatlas.geometry.io  # noqa: E402,F401
import trimesh  # noqa: E402,F401
from neuralatlas.errors import NeuralAtlasError  # noqa: E402

EXAMPLES = int(os.environ.get("NEURALATLAS_FUZZ_EXAMPLES", "100"))
CASE_SECONDS = 20.0     # generous: the suite shares a loaded CPU; a hang runs forever
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])


class CaseTimeout(Exception):
    pass


@contextmanager
def time_limit(seconds=CASE_SECONDS):
    def boom(signum, frame):
        raise CaseTimeout(f"a reader ran longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def check(read, path, valid=None):
    """Run ``read(path)``: a valid result, or a one-line NeuralAtlasError naming the file."""
    try:
        with time_limit():
            out = read(path)
    except NeuralAtlasError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, f"multi-line message: {msg!r}"
        assert str(path) in msg, f"the message does not name the file: {msg!r}"
        return None
    if valid is not None:
        valid(out)
    return out


# -- building blocks -----------------------------------------------------------------------------------
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
    st.integers(-5, 40).map(str),
    st.sampled_from(["1e308", "-1e308", "1e-320", "nan", "inf", "-0", "0x1p3", "1,5", "", "e", "--1", "1e999"]),
)
INDEX = st.one_of(st.integers(-6, 12).map(str), st.sampled_from(["0", "-0", "99999999999999999999", "1.5", "a",
                                                                    "1e3", "+1", "1/", "/1", "1//", "1/2/3/4"]))
GARBAGE = st.text(alphabet=string.printable + "\x00éλ\u2028", max_size=30)


def _mesh_valid(m):
    assert m.V.ndim == 2 and m.V.shape[1] == 3 and m.F.ndim == 2 and m.F.shape[1] == 3
    assert m.F.shape[0] > 0 and m.F.min() >= 0 and m.F.max() < m.V.shape[0]
    assert np.isfinite(m.V).all()
    if m.FUV is not None:
        assert m.FUV.shape == (m.F.shape[0], 3, 2)


obj_line = st.one_of(
    st.tuples(st.just("v"), NUMBERS, NUMBERS, NUMBERS).map(" ".join),
    st.tuples(st.just("v"), st.integers(-3, 3), st.integers(-3, 3), st.integers(-3, 3)).map(lambda t: " ".join(map(str, t))),
    st.tuples(st.just("vt"), NUMBERS, NUMBERS).map(" ".join),
    st.tuples(st.just("vn"), NUMBERS, NUMBERS, NUMBERS).map(" ".join),
    st.lists(INDEX, min_size=0, max_size=5).map(lambda ix: "f " + " ".join(ix)),
    st.lists(st.integers(1, 8), min_size=3, max_size=4).map(lambda ix: "f " + " ".join(map(str, ix))),
    st.sampled_from(["g x", "o y", "s 1", "usemtl m", "mtllib missing.mtl", "# c", "", "l 1 2", "p 1"]),
    GARBAGE,
)


@FUZZ
@given(lines=st.lists(obj_line, max_size=25))
def test_fuzz_obj(tmp_path_factory, lines):
    from neuralatlas.geometry.io import read_mesh

    p = tmp_path_factory.mktemp("obj") / "m.obj"
    p.write_text("\n".join(lines) + "\n", errors="surrogatepass")
    check(read_mesh, p, _mesh_valid)


@FUZZ
@given(nv=st.one_of(st.integers(-2, 6).map(str), st.sampled_from(["abc", "1e3", "", "999999999999"])),
       nf=st.one_of(st.integers(-1, 4).map(str), st.sampled_from(["x", ""])),
       body=st.lists(st.one_of(st.lists(NUMBERS, max_size=5).map(" ".join), GARBAGE), max_size=12),
       header=st.sampled_from(["OFF", "OFF ", "COFF", "NOFF", "off", "", "OFF\n#c"]))
def test_fuzz_off(tmp_path_factory, nv, nf, body, header):
    from neuralatlas.geometry.io import read_mesh

    p = tmp_path_factory.mktemp("off") / "m.off"
    p.write_text(f"{header}\n{nv} {nf} 0\n" + "\n".join(body) + "\n", errors="surrogatepass")
    check(read_mesh, p, _mesh_valid)


PLY_TYPES = st.sampled_from(["float", "double", "int", "uchar", "float32", "quux", "list uchar int"])


@st.composite
def ply_files(draw):
    fmt = draw(st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian", "bogus"]))
    nv = draw(st.one_of(st.integers(0, 8).map(str), st.sampled_from(["abc", "-1", "", "1e2", "99999999"])))
    props = draw(st.lists(st.tuples(PLY_TYPES, st.sampled_from(["x", "y", "z", "nx", "ny", "nz", "red", "x"])),
                          min_size=0, max_size=7))
    if draw(st.booleans()):
        props = [("float", k) for k in ("x", "y", "z", "nx", "ny", "nz")]
    faces = draw(st.sampled_from([None, "face", "tristrips"]))
    nf = draw(st.integers(0, 4))
    head = ["ply", f"format {fmt} 1.0", f"element vertex {nv}"] + [f"property {t} {k}" for t, k in props]
    if faces:
        head += [f"element {faces} {nf}", "property list uchar int vertex_indices"]
    head.append("end_header")
    if draw(st.booleans()):
        head.insert(draw(st.integers(0, len(head))), draw(GARBAGE).replace("\n", " "))
    if fmt == "ascii":
        body = "\n".join(" ".join(draw(st.lists(NUMBERS, max_size=7))) for _ in range(draw(st.integers(0, 10))))
        data = body.encode("utf-8", "surrogatepass")
    else:
        data = draw(st.one_of(st.binary(max_size=300),
                              st.lists(st.floats(width=32, allow_nan=True), max_size=60).map(
                                  lambda xs: np.asarray(xs, dtype="<f4").tobytes())))
    return ("\n".join(head) + "\n").encode("utf-8", "surrogatepass") + data


@FUZZ
@given(data=ply_files())
def test_fuzz_ply_mesh_and_cloud_readers(tmp_path_factory, data):
    from neuralatlas.atlas.inputs import read_shape
    from neuralatlas.geometry.io import read_mesh

    p = tmp_path_factory.mktemp("ply") / "m.ply"
    p.write_bytes(data)
    check(read_mesh, p, _mesh_valid)

    def shape_valid(s):
        X = s.V if s.kind == "mesh" else s.points
        assert np.isfinite(X).all() and np.abs(X).max() <= 1 + 1e-6

    check(read_shape, p, shape_valid)


@FUZZ
@given(rows=st.lists(st.lists(st.one_of(NUMBERS, INDEX), max_size=5).map(" ".join), max_size=8),
       ext=st.sampled_from([".xyz", ".txt", ".pts"]))
def test_fuzz_point_cloud_tables(tmp_path_factory, rows, ext):
    from neuralatlas.atlas.inputs import read_shape

    p = tmp_path_factory.mktemp("xyz") / f"c{ext}"
    p.write_text("\n".join(rows) + "\n")
    check(read_shape, p)


@FUZZ
@given(rows=st.lists(st.one_of(st.lists(st.one_of(INDEX, NUMBERS), min_size=0, max_size=5).map(" ".join),
                               GARBAGE, st.sampled_from(["# c", "1 # 2 3", "1, 2, 3", "\t4\t"])), max_size=8),
       ext=st.sampled_from([".txt", ".vts", ""]))
def test_fuzz_keypoint_files(tmp_path_factory, rows, ext):
    from neuralatlas.io.keypoints import read_keypoints

    p = tmp_path_factory.mktemp("kp") / f"k{ext}"
    p.write_text("\n".join(rows) + "\n", errors="surrogatepass")

    def valid(kp):
        assert len(kp) > 0
        if kp.indices is not None:
            assert kp.indices.dtype == np.int64 and (kp.indices >= 0).all() and kp.indices.max() < 2**53
        if kp.points is not None:
            assert kp.points.shape == (len(kp), 3) and np.isfinite(kp.points).all()

    check(read_keypoints, p, valid)


JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-3, 10**20), st.floats(allow_nan=False),
                              st.text(max_size=6)),
                    lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(st.text(max_size=6), c, max_size=3)),
                    max_leaves=8)
KINDS = st.sampled_from(["prepared_surface", "neural_surface_map", "neural_parameterization", "surface_map_pair",
                         "surface_collection", "surface_atlas", "implicit_surface", "fit_checkpoint", "other"])


@st.composite
def npz_metadata(draw):
    arrays = {"a": np.zeros(draw(st.integers(0, 3)), dtype=draw(st.sampled_from(["float64", "int64", "uint8"])))}
    spec = {"shape": list(arrays["a"].shape), "dtype": str(arrays["a"].dtype), "description": "x"}
    meta = {"format": "neuralatlas", "kind": draw(KINDS), "version": 1, "arrays": {"a": spec}}
    for _ in range(draw(st.integers(0, 4))):        # break some entries, add others
        key = draw(st.sampled_from(["format", "kind", "version", "arrays", "provenance", "config", "metrics",
                                    "network", "archs", "networks", "scale", "charts", "surface", "shapes"]))
        meta[key] = draw(JSON)
    if draw(st.booleans()):
        meta["arrays"] = {"a": {k: (draw(JSON) if draw(st.booleans()) else v) for k, v in spec.items()
                                if draw(st.integers(0, 4))}}
    return meta, arrays


@FUZZ
@given(case=npz_metadata())
def test_fuzz_npz_metadata(tmp_path_factory, case):
    import neuralatlas as na
    from neuralatlas.io.npzfile import read_npz

    meta, arrays = case
    p = tmp_path_factory.mktemp("npz") / "f.npz"
    payload = dict(arrays)
    payload["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(p, "wb") as f:
        np.savez(f, **payload)
    got = check(read_npz, p)
    if got is not None:
        assert isinstance(got[1]["version"], int) and isinstance(got[1]["arrays"], dict)
    check(na.load, p)
