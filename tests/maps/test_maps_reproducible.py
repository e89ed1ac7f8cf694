"""Bit-reproducible ``steps=`` runs (issue 16, Deliver): every trainer twice on the CPU, all saved arrays equal."""
from pathlib import Path

import numpy as np
import pytest

import neuralatlas as na
from meshes import sphere, write_obj
from neuralatlas.io.npzfile import read_npz
from neuralatlas.io.keypoints import read_keypoints
from neuralatlas.maps import fit_surface_map, preset

CUT = [0, 5, 11]


def _arrays(path: Path) -> dict:
    folder = Path(path).is_dir()
    files = sorted(Path(path).rglob("*.npz")) if folder else [Path(path)]
    out = {}
    for f in files:
        arrays, _ = read_npz(f)
        prefix = f"{f.relative_to(path)}/" if folder else ""
        out.update({prefix + k: v for k, v in arrays.items()})
    return out


def assert_bit_identical(a: Path, b: Path):
    A, B = _arrays(a), _arrays(b)
    assert A.keys() == B.keys() and A
    differ = [k for k in A if A[k].dtype != B[k].dtype or A[k].tobytes() != B[k].tobytes()]
    assert not differ, f"{len(differ)} of {len(A)} arrays differ: {differ[:5]}"


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    d = tmp_path_factory.mktemp("repro")
    V, F = sphere(2)
    V = V * np.array([1.0, 0.8, 0.6])
    (d / "cut.txt").write_text("\n".join(map(str, CUT)))
    (d / "kp.txt").write_text("\n".join(map(str, CUT + [20, 60])))
    objs = [write_obj(d / f"s{i}.obj", V * s + s, F) for i, s in enumerate((1.0, 2.0))]
    surfaces = [na.prepare(o, cut_through=d / "cut.txt", slim_iterations=2) for o in objs]
    maps = [fit_surface_map(s, preset("fast", steps=4), seed=0) for s in surfaces]
    return dict(dir=d, surfaces=surfaces, maps=maps, kp=read_keypoints(d / "kp.txt"))


def _twice(tmp_path, make):
    paths = []
    for run in range(2):
        paths.append(make(tmp_path / f"run{run}"))
    assert_bit_identical(*paths)


def test_fit_is_bit_reproducible(small, tmp_path):
    _twice(tmp_path, lambda p: fit_surface_map(small["surfaces"][0], preset("fast", steps=6), seed=3).save(
        p.with_suffix(".npz")))


def test_parametrize_is_bit_reproducible(small, tmp_path):
    from neuralatlas.maps.parametrize import ParametrizeConfig, parametrize

    phi = small["maps"][0]
    _twice(tmp_path, lambda p: parametrize(phi, ParametrizeConfig(steps=5, batch_size=512), seed=2,
                                           slim_iterations=2).save(p.with_suffix(".npz")))


def test_map_is_bit_reproducible(small, tmp_path, monkeypatch):
    import functools

    from neuralatlas.maps import pair
    from neuralatlas.maps.pair import PairConfig, map_surfaces

    # the evaluation (50k samples, twice) is not under test and dominates the run on a loaded CPU
    monkeypatch.setattr(pair, "evaluate_pair", functools.partial(pair.evaluate_pair, samples=2000))

    src, tgt = small["maps"]
    kp = small["kp"]
    _twice(tmp_path, lambda p: map_surfaces(src, tgt, kp, kp, PairConfig(steps=5, batch_size=256, network={"hidden": 16, "layers": 2, "beta": 1.0}), seed=1).save(p.with_suffix(".npz")))


def test_collection_is_bit_reproducible(small, tmp_path):
    from neuralatlas.maps.collection import collection_preset, map_collection

    maps = small["maps"]
    kp = small["kp"]
    cfg = collection_preset("fast", steps=5, batch_size=256, network={"hidden": 16, "layers": 2, "beta": 1.0})
    _twice(tmp_path, lambda p: map_collection(maps, [kp, kp], cfg, seed=1, baseline="none", samples=500,
                                              cycle_points=50).save(p))
