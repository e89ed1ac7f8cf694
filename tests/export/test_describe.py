"""describe / format_description on every kind of result file, and on a collection folder."""
import json

import numpy as np
import pytest

from neuralatlas.errors import FormatError
from neuralatlas.export import describe, format_description


@pytest.fixture(scope="module")
def files(flat_results, tmp_path_factory):
    from test_export import _collection

    from implicit._fixtures import analytic_surface
    from meshes import sphere
    from neuralatlas.atlas import atlas_config, fit_atlas, shape_from_arrays
    from neuralatlas.io.npzfile import write_npz

    d = tmp_path_factory.mktemp("describe")
    out = {"prepared_surface": flat_results["surface"].save(d / "flat.prep.npz")}
    phi = flat_results["phi"]
    phi.meta["command"] = "neuralatlas fit flat.prep.npz -o flat.map.npz"
    out["neural_surface_map"] = phi.save(d / "flat.map.npz")
    out["neural_parameterization"] = flat_results["par"].save(d / "flat.param.npz")
    from neuralatlas.maps.pair import SurfacePair
    from neuralatlas.maps.planar import ResidualPlanarMap
    from neuralatlas.maps.surface_to_surface import CompositeMap

    pair = SurfacePair(phi, phi, CompositeMap(ResidualPlanarMap(), np.eye(2)), np.zeros((0, 2)), np.zeros((0, 2)), {})
    pair.meta = {"config": {"energy": "iso"}, "metrics": {"d_iso_mean": 4.0}, "command": "neuralatlas map a b"}
    out["surface_map_pair"] = pair.save(d / "id.pair.npz")
    col = _collection(flat_results)
    col.meta.update({"config": {"shapes_per_step": 2}, "metrics": {"cycle_error": 0.01}})
    col.save(d / "col")
    (d / "col" / "col_a.obj").write_text("# a member\n")
    out["surface_collection"] = d / "col"
    V, F = sphere(1)
    a = fit_atlas([shape_from_arrays(V=V, F=F, name="s0")],
                  atlas_config("fast", "full", steps=2, points=100, components=50, hidden=16, layers=2, pool=500),
                  seed=0, )
    a.command = "neuralatlas atlas s0.obj"
    out["surface_atlas"] = a.save(d / "s.atlas.npz")
    imp = analytic_surface()
    imp.meta = {"config": {"charts": 2}, "metrics": {"chart_accuracy": 1.0}, "provenance": {"input": "ball.obj"}}
    out["implicit_surface"] = imp.save(d / "ball.implicit.npz")
    out["correspondence"] = write_npz(d / "c.npz", kind="correspondence", version=1,
                                      arrays={"source_vertex": np.arange(3)}, descriptions={"source_vertex": "ids"},
                                      meta={"map": "id.pair.npz"})
    return out


KINDS = ["prepared_surface", "neural_surface_map", "neural_parameterization", "surface_map_pair",
         "surface_collection", "surface_atlas", "implicit_surface", "correspondence"]


@pytest.mark.parametrize("kind", KINDS)
def test_describe_every_kind(files, kind, monkeypatch):
    import neuralatlas.maps.surface_map as sm

    def no(*a, **k):
        raise AssertionError("describe built a network")

    monkeypatch.setattr(sm.NeuralSurfaceMap, "from_arrays", classmethod(no))
    doc = describe(files[kind])
    assert doc["kind"] == kind and doc["format_version"] == 1
    assert doc["what"] and "neuralatlas" in doc["what"] or kind == "correspondence"
    json.dumps(doc)                                           # --json prints it as is
    assert doc["arrays"] and all({"name", "shape", "dtype", "description"} <= set(a) for a in doc["arrays"])
    text = format_description(doc)
    assert text.splitlines()[0].endswith(f"neuralatlas {kind} (format version 1)")
    # every file records the version and time it was written (the writer's stamp)
    assert doc["neuralatlas_version"] == "0.1.0" and "made by    neuralatlas 0.1.0" in text
    assert doc["created"] and f"created    {doc['created']}" in text
    if kind in ("neural_surface_map", "surface_map_pair", "surface_atlas"):
        assert doc["command"].startswith("neuralatlas ") and doc["command"] in text
    if kind in ("neural_parameterization", "surface_map_pair", "surface_collection", "surface_atlas", "implicit_surface"):
        assert doc["config"] and "config:" in text
    if kind in ("prepared_surface", "neural_parameterization", "surface_map_pair", "surface_collection", "implicit_surface"):
        assert doc["metrics"] and "metrics:" in text
    if kind == "prepared_surface":
        assert doc["provenance"]["input"].endswith("flat.obj") and doc["metrics"]["faces"] > 0
        v = next(a for a in doc["arrays"] if a["name"] == "V")
        assert v["dtype"] == "float64" and v["shape"][1] == 3 and "V " in text


def test_describe_a_collection_folder_lists_its_members(files):
    doc = describe(files["surface_collection"])
    assert doc["shapes"] == ["a", "b/c"]
    assert [m["name"] for m in doc["members"]] == ["col_a.obj", "collection.npz"]
    assert doc["members"][1]["kind"] == "surface_collection"
    assert "members (2):" in format_description(doc)


def test_describe_errors(tmp_path, files):
    with pytest.raises(FormatError, match="no such file"):
        describe(tmp_path / "missing.npz")
    (tmp_path / "x.npz").write_text("not a zip")
    with pytest.raises(FormatError, match="not an .npz"):
        describe(tmp_path / "x.npz")
    np.savez(tmp_path / "y.npz", a=np.zeros(3))
    with pytest.raises(FormatError, match="no metadata"):
        describe(tmp_path / "y.npz")
    with pytest.raises(FormatError, match="not a collection output"):
        describe(tmp_path)
