"""Manifests, job plans and content keys (no Ray needed)."""
import json
import sys

import pytest

from meshes import grid_disk, sphere, write_obj
from neuralatlas.batch.jobs import BatchOptions, plan_jobs
from neuralatlas.batch.manifest import ManifestError, read_manifest
from neuralatlas.errors import NeuralAtlasError


@pytest.fixture
def meshes(tmp_path):
    write_obj(tmp_path / "a.obj", *sphere(1))
    write_obj(tmp_path / "b.obj", *grid_disk(6))
    (tmp_path / "a.vts").write_text("0\n5\n9\n")
    (tmp_path / "b.vts").write_text("1\n7\n12\n")
    return tmp_path


def test_folder_glob_and_tables_give_the_same_items(meshes):
    folder = read_manifest(meshes)
    glob = read_manifest(str(meshes / "*.obj"))
    (meshes / "m.csv").write_text("mesh,name\na.obj,a\nb.obj,b\n")
    (meshes / "m.jsonl").write_text(json.dumps({"mesh": "a.obj"}) + "\n" + json.dumps({"mesh": "b.obj"}) + "\n")
    for m in (glob, read_manifest(meshes / "m.csv"), read_manifest(meshes / "m.jsonl")):
        assert m.items == folder.items
    assert [it.name for it in folder.items] == ["a", "b"] and folder.pairs == ()


def test_pairs_from_target_column_and_template(meshes):
    (meshes / "m.csv").write_text("mesh,keypoints,target\na.obj,a.vts,b\nb.obj,b.vts,\n")
    m = read_manifest(meshes / "m.csv")
    assert m.pairs == (("a", "b"),) and m.item("a").keypoints == str((meshes / "a.vts").resolve())
    assert read_manifest(meshes / "m.csv", template="a").pairs == (("a", "b"), ("b", "a"))


@pytest.mark.parametrize("table, message", [
    ("mesh\nnope.obj\n", "no such mesh file 'nope.obj'"),
    ("mesh,colour\na.obj,red\n", "unknown column 'colour'"),
    ("mesh,name\na.obj,x\nb.obj,x\n", "the name 'x' is used twice"),
    ("mesh,target\na.obj,zz\nb.obj,\n", "'zz' is not a shape of the manifest"),
    ("mesh,target\na.obj,a\n", "cannot be mapped onto itself"),
    ("mesh,keypoints,target\na.obj,a.vts,b\nb.obj,,\n", "'b' has no keypoints"),
    ("mesh,keypoints\na.obj,zz.vts\n", "no such keypoints file"),
    ("name\nx\n", "needs a header with a 'mesh' column"),
    ("mesh\n", "has no rows"),
])
def test_bad_tables_are_one_line_errors(meshes, table, message):
    (meshes / "m.csv").write_text(table)
    with pytest.raises(ManifestError, match=message) as e:
        read_manifest(meshes / "m.csv")
    assert "\n" not in str(e.value)


def test_bad_sources(meshes, tmp_path_factory):
    empty = tmp_path_factory.mktemp("empty")
    with pytest.raises(ManifestError, match="no mesh files"):
        read_manifest(empty)
    with pytest.raises(ManifestError, match="matches no mesh files"):
        read_manifest(str(empty / "*.obj"))
    with pytest.raises(ManifestError, match="no such manifest"):
        read_manifest(empty / "missing.csv")
    (meshes / "m.jsonl").write_text("[1, 2]\n")
    with pytest.raises(ManifestError, match="each line must be a JSON object"):
        read_manifest(meshes / "m.jsonl")


def test_plan_adds_dependencies_and_keys_follow_content_and_options(meshes):
    m = read_manifest(meshes, template="b")
    jobs = plan_jobs(m, BatchOptions(jobs=("map",), steps=5))
    ids = [j["id"] for j in jobs]
    assert ids == ["prepare:a", "fit:a", "prepare:b", "fit:b", "map:a->b"]
    for j in jobs:  # dependency order
        assert all(ids.index(d) < ids.index(j["id"]) for d in j["deps"])
    key = {j["id"]: j["key"] for j in jobs}
    again = {j["id"]: j["key"] for j in plan_jobs(m, BatchOptions(jobs=("map",), steps=5))}
    assert again == key  # deterministic
    other = {j["id"]: j["key"] for j in plan_jobs(m, BatchOptions(jobs=("map",), steps=6))}
    assert other["prepare:a"] == key["prepare:a"] and other["fit:a"] != key["fit:a"]
    write_obj(meshes / "a.obj", *sphere(2))  # new content: a's jobs and the map change, b's do not
    new = {j["id"]: j["key"] for j in plan_jobs(read_manifest(meshes, template="b"), BatchOptions(jobs=("map",),
                                                                                                   steps=5))}
    assert new["prepare:a"] != key["prepare:a"] and new["fit:a"] != key["fit:a"]
    assert new["map:a->b"] != key["map:a->b"] and new["fit:b"] == key["fit:b"]


def test_options_are_checked(meshes):
    for kw, msg in [({"jobs": ("fit", "bake")}, "unknown job 'bake'"), ({"steps": 0}, "at least 1"),
                    ({"preset": "slow"}, "unknown preset"), ({"budget_s": -1.0}, "positive")]:
        with pytest.raises(NeuralAtlasError, match=msg):
            BatchOptions(**kw)
    with pytest.raises(NeuralAtlasError, match="the map job needs pairs"):
        plan_jobs(read_manifest(meshes), BatchOptions(jobs=("map",)))


def test_missing_ray_is_one_line(monkeypatch):
    from neuralatlas.batch.runner import import_ray

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(NeuralAtlasError, match=r"needs Ray: pip install 'neuralatlas\[distributed\]'"):
        import_ray()


def test_cli_rejects_bad_input_before_work(meshes, tmp_path, capsys):
    from neuralatlas.cli.main import main

    out = tmp_path / "out"
    assert main(["batch", str(meshes / "nope"), "-o", str(out)]) == 2
    assert main(["batch", str(meshes), "-o", str(out), "--jobs", "fit,bake"]) == 2
    assert main(["batch", str(meshes), "-o", str(out), "--cpus-per-task", "0"]) == 2
    assert main(["batch", str(meshes), "-o", str(out), "--jobs", "map"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(e.startswith("neuralatlas") and ": error: " in e for e in err), err
    assert not out.exists()  # nothing was started


def test_parametrize_and_map_jobs_are_the_api_results(tmp_path):
    """In-process (no Ray): each row's metrics are those stored in its result file, loadable with na.load."""
    import neuralatlas as na
    from neuralatlas.batch.jobs import _scalars, run_job

    V, F = sphere(1)
    write_obj(tmp_path / "a.obj", V, F)
    write_obj(tmp_path / "b.obj", V * [1.2, 0.9, 1.0], F)
    m = read_manifest(tmp_path, template="b")
    rows = {}
    for j in plan_jobs(m, BatchOptions(jobs=("parametrize", "map"), steps=3, eval_samples=500, eval_resolution=16)):
        rows[j["id"]] = run_job(j, *(rows[d] for d in j["deps"]), root=str(tmp_path / "out"), threads=1)
        assert rows[j["id"]]["status"] == "ok", rows[j["id"]]["error"]
    assert set(rows) == {"prepare:a", "fit:a", "parametrize:a", "prepare:b", "fit:b", "parametrize:b", "map:a->b"}
    for jid in ("parametrize:a", "map:a->b"):
        res = na.load(rows[jid]["output"])
        assert _scalars(res.meta["metrics"]) == rows[jid]["metrics"]
    assert rows["map:a->b"]["metrics"]["iterations"] == 3 + 3  # fast: 3 MLP steps, then 3 vertex-stage steps


def test_a_job_of_a_stopped_run_does_no_work_and_other_runs_are_not_stopped(meshes, tmp_path):
    """``OUT/.stop`` names one run: its jobs return ``interrupted`` untouched, any other run's jobs run."""
    from neuralatlas.batch.jobs import STOP_FILE, is_stopped, result_dir, run_job, write_stop

    out = tmp_path / "out"
    out.mkdir()
    job = next(j for j in plan_jobs(read_manifest(meshes), BatchOptions(jobs=("prepare",))) if j["name"] == "b")
    write_stop(out, "run-a")
    assert is_stopped(out, "run-a") and not is_stopped(out, "run-b") and not is_stopped(out, None)
    row = run_job(job, root=str(out), threads=1, run="run-a")
    assert row["status"] == "interrupted" and row["output"] is None
    assert not result_dir(out, job).exists()  # not even its folder or started.json
    row = run_job(job, root=str(out), threads=1, run="run-b")
    assert row["status"] == "ok" and (result_dir(out, job) / "row.json").is_file()
    (out / STOP_FILE).write_text("not json")  # a damaged stop file stops nothing
    assert not is_stopped(out, "run-a")
