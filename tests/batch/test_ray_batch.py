"""Batches on a local Ray cluster of 2 CPUs (started once for the module, shut down at its end)."""
import json
import os
import signal
import threading
import time

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'neuralatlas[distributed]')")

from meshes import grid_disk, sphere, write_obj  # noqa: E402
from neuralatlas.batch import BatchOptions, plan_jobs, read_manifest, result_dir, run_batch  # noqa: E402

STEPS, EVAL = 20, dict(eval_samples=2000, eval_resolution=32)


@pytest.fixture(scope="module")
def cluster():
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=80 * 1024 ** 2,
             logging_level="WARNING")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch")
    m = d / "meshes"
    m.mkdir()
    write_obj(m / "s1.obj", *sphere(1))
    write_obj(m / "d6.obj", *grid_disk(6))
    write_obj(m / "d7.obj", *grid_disk(7))
    V, F = sphere(1)
    write_obj(m / "s1b.obj", V * np.array([1.0, 0.7, 1.3]), F)
    return d


def _serial_fit(mesh, tmp, seed=0):
    """What `neuralatlas prepare` then `neuralatlas fit x.prep.npz` compute, in this process."""
    import torch

    from neuralatlas import prepare
    from neuralatlas.maps import evaluate_map, fit_surface_map, preset
    from neuralatlas.prepared import PreparedSurface

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the batch's workers (--cpus-per-task 1)
    try:
        p = prepare(mesh)
        p.save(tmp / "x.prep.npz")
        phi = fit_surface_map(PreparedSurface.load(tmp / "x.prep.npz"), preset("fast", steps=STEPS), seed=seed)
        return p.meta["summary"], evaluate_map(phi, samples=EVAL["eval_samples"],
                                               chamfer_samples=EVAL["eval_samples"],
                                               resolution=EVAL["eval_resolution"])
    finally:
        torch.set_num_threads(threads)


def _rows(table):
    return [json.loads(line) for line in open(table)]


def test_batch_matches_serial_api_calls_and_rerun_does_no_work(cluster, data, tmp_path):
    man = read_manifest(data / "meshes")
    opts = BatchOptions(jobs=("fit",), steps=STEPS, **EVAL)
    res = run_batch(man, opts, data / "out", progress=False)
    assert res.counts["ok"] == 8 and res.counts["cached"] == 0
    rows = {r["id"]: r for r in _rows(res.table)}
    assert set(rows) == {f"{k}:{it.name}" for it in man.items for k in ("prepare", "fit")}
    for it in man.items[:2]:  # two shapes against the serial API (each is one prepare + fit + evaluate)
        summary, metrics = _serial_fit(it.mesh, tmp_path)
        for k in ("uv_sym_dirichlet_median", "uv_flipped_triangles", "vertices", "faces"):
            assert rows[f"prepare:{it.name}"]["metrics"][k] == pytest.approx(summary[k], rel=1e-12)
        for k in ("mean_error_rel", "p95_error_rel", "max_error_rel", "normal_error_deg_mean", "chamfer_rel"):
            assert rows[f"fit:{it.name}"]["metrics"][k] == pytest.approx(metrics[k], rel=1e-6), k
    html = res.summary.read_text()
    for r in rows.values():
        assert os.path.relpath(r["output"], data / "out") in html
    mtimes = {p: p.stat().st_mtime_ns for p in (data / "out" / "results").rglob("result.npz")}

    calls = []
    t0 = time.perf_counter()
    again = run_batch(man, opts, data / "out", progress=False, on_row=calls.append)
    assert calls == [] and again.counts["cached"] == 8 and again.counts["ok"] == 8  # no task was submitted
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert time.perf_counter() - t0 < 10
    assert len(_rows(again.table)) == 8


def test_killed_worker_is_retried_and_every_result_is_present_once(cluster, data):
    man = read_manifest(data / "meshes")
    opts = BatchOptions(jobs=("fit",), steps=150, seed=1, **EVAL)  # prepares are cached from the test above
    out = data / "out"
    killed = {}

    def killer():
        deadline = time.time() + 60
        while time.time() < deadline and not killed:
            for f in (out / "results" / "fit").glob("*/started.json"):
                try:
                    doc = json.loads(f.read_text())
                except (OSError, ValueError):
                    continue
                time.sleep(0.3)  # let it get into the fit
                if not f.exists():  # it finished meanwhile: wait for the next one
                    continue
                try:
                    os.kill(doc["pid"], signal.SIGKILL)
                except ProcessLookupError:
                    continue
                killed.update(doc, key=f.parent.name)
                return
            time.sleep(0.05)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    res = run_batch(man, opts, out, progress=False, max_retries=2)
    th.join(5)
    assert killed, "no fit started"
    assert res.counts["ok"] == 8, [r["error"] for r in res.rows]
    fits = [r for r in res.rows if r["kind"] == "fit"]
    assert len({r["key"] for r in fits}) == 4
    again = next(r for r in fits if r["key"].startswith(killed["key"]))
    assert again["pid"] != killed["pid"] and not again["cached"]  # redone by another worker
    for j in fits:
        d = result_dir(out, j)
        assert sorted(p.name for p in d.iterdir()) == ["result.npz", "row.json"]  # once, no temporary files
    assert len(_rows(res.table)) == 8


def test_bad_mesh_is_a_failed_row_and_the_others_succeed(cluster, data):
    from neuralatlas import prepare
    from neuralatlas.errors import NeuralAtlasError

    bad = data / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")  # no faces
    (data / "m.csv").write_text("mesh,name\nmeshes/s1.obj,s1\nbad.obj,bad\nmeshes/d6.obj,d6\n")
    with pytest.raises(NeuralAtlasError) as e:
        prepare(bad)
    res = run_batch(read_manifest(data / "m.csv"), BatchOptions(jobs=("fit",), steps=STEPS, **EVAL),
                    data / "out", progress=False)
    rows = {r["id"]: r for r in res.rows}
    assert rows["prepare:bad"]["status"] == "failed"
    assert rows["prepare:bad"]["error"] == str(e.value).splitlines()[0]
    assert rows["fit:bad"]["status"] == "skipped" and rows["fit:bad"]["error"] == "prepare:bad failed"
    assert all(rows[f"{k}:{n}"]["status"] == "ok" for k in ("prepare", "fit") for n in ("s1", "d6"))
    assert res.counts == {"jobs": 6, "ok": 4, "cached": 4, "failed": 1, "skipped": 1, "not_run": 0}
    import html

    assert html.escape(rows["prepare:bad"]["error"], quote=True) in res.summary.read_text()


def test_interrupted_driver_loses_nothing_finished(cluster, data):
    man = read_manifest(data / "meshes")
    opts = BatchOptions(jobs=("prepare",), boundary="square")  # new keys: nothing cached yet
    out = data / "out"
    first = []

    def interrupt(row):  # Ctrl-C arriving in the driver right after the first job finished
        first.append(row)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batch(man, opts, out, progress=False, on_row=interrupt)
    table = {r["id"]: r for r in _rows(out / "results.jsonl")}
    assert len(table) == 4 and table[first[0]["id"]]["status"] == "ok"
    assert {r["status"] for r in table.values()} <= {"ok", "interrupted"}
    # on this caller-owned runtime the running jobs finished and were recorded; the others did no work
    for r in table.values():
        if r["status"] == "interrupted":
            job = next(j for j in plan_jobs(man, opts) if j["id"] == r["id"])
            assert not (result_dir(out, job) / "result.npz").exists()
    assert not (out / ".stop").exists()  # removed once no job of the run could read it
    again = run_batch(man, opts, out, progress=False)
    assert again.counts["ok"] == 4
    assert first[0]["id"] in {r["id"] for r in again.rows if r["cached"]}  # not redone
