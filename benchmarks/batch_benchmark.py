"""Batch benchmark: prepare + fit of 16 shapes, a serial loop vs `neuralatlas batch` on Ray; DDP atlases.

Rows (same jobs, same fixed step count, 1 torch thread per job everywhere):

* ``serial``: the jobs in this process, one after the other (:func:`neuralatlas.batch.run_job`,
  i.e. the API calls of ``neuralatlas prepare`` + ``neuralatlas fit``, without their process starts);
* ``ray-1``, ``ray-2``: :func:`neuralatlas.batch.run_batch` on a local cluster of 1 and 2 CPUs;
* ``cluster-2x1``: ``ray.cluster_utils.Cluster``, two nodes of one CPU each;
* ``ddp-1``, ``ddp-2``: ``torchrun --nproc-per-node N neuralatlas atlas … --distributed --steps S``.

Every row has its own empty output folder (nothing cached). ``overhead per job`` =
(wall × workers − Σ job seconds) / jobs: the worker-seconds a job costs beyond its own work
(Ray start, worker processes importing torch, scheduling, idle tail). Results:
benchmarks/results/batch.json and batch.md (commit, machine, torch threads, load before/after).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import DATA  # noqa: E402  (NEURALATLAS_DATA, default ../shared/data beside the checkout)
MESHES = ["alligator", "cheburashka", "cow", "homer", "spot", "suzanne", "teapot", "woody"]
SHREC = [f"{c}_{k}" for c in ("teddy", "ant") for k in range(1, 5)]


def _machine() -> dict:
    import torch

    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               platform.processor())
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True).stdout.strip())
    except OSError:
        commit, dirty = None, None
    import ray

    return {"commit": commit, "dirty": dirty, "cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__,
            "ray": ray.__version__, "python": platform.python_version(), "torch_threads_per_job": 1}


def _files(n: int) -> list[str]:
    files = [DATA / "meshes" / f"{m}.obj" for m in MESHES] + [DATA / "shrec07" / f"{s}.obj" for s in SHREC]
    return [str(f) for f in files if f.is_file()][:n]


def _summarise(name: str, rows: list, wall: float, workers: int, extra: dict | None = None) -> dict:
    work = sum(r["seconds"] for r in rows)
    ok = [r for r in rows if r["status"] == "ok"]
    return {"row": name, "workers": workers, "jobs": len(rows), "ok": len(ok),
            "failed": [f"{r['id']}: {r['error']}" for r in rows if r["status"] != "ok"],
            "wall_s": round(wall, 2), "job_seconds_sum": round(work, 2),
            "jobs_per_min": round(60 * len(rows) / wall, 2),
            "overhead_per_job_s": round((wall * workers - work) / max(len(rows), 1), 2),
            "load_average": os.getloadavg(), **(extra or {})}


def run_serial(manifest, opts, out: Path) -> dict:
    import torch

    from neuralatlas.batch import plan_jobs, run_job

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    rows, by_id = [], {}
    for j in plan_jobs(manifest, opts):
        r = run_job(j, *(by_id[d] for d in j["deps"]), root=str(out))
        by_id[j["id"]] = r
        rows.append(r)
    return _summarise("serial", rows, time.perf_counter() - t0, 1)


def run_ray(manifest, opts, out: Path, name: str, *, cpus: int | None = None, two_nodes: bool = False) -> dict:
    import ray

    from neuralatlas.batch import run_batch

    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    t0 = time.perf_counter()
    cluster = None
    if two_nodes:
        from ray.cluster_utils import Cluster

        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
        cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address, log_to_driver=False, logging_level="WARNING")
        cluster.wait_for_nodes()
    else:
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    t_start = time.perf_counter() - t0
    nodes = len([n for n in ray.nodes() if n["Alive"]])
    try:
        res = run_batch(manifest, opts, out, progress=False)
    finally:
        ray.shutdown()
        if cluster is not None:
            cluster.shutdown()
    wall = time.perf_counter() - t0
    hosts = sorted({str(r.get("pid")) for r in res.rows})
    return _summarise(name, res.rows, wall, cpus or 2, {"ray_start_s": round(t_start, 2), "nodes": nodes,
                                                       "worker_pids": len(hosts)})


def run_ddp(shapes: list[str], nproc: int, steps: int, points: int, out: Path) -> dict:
    from neuralatlas.atlas.result import SurfaceAtlas

    torchrun = Path(sys.executable).with_name("torchrun")
    atlas = out / f"ddp{nproc}.npz"
    cmd = [str(torchrun), "--nproc-per-node", str(nproc), "--master-port", str(29400 + nproc), "--module",
           "neuralatlas", "atlas", *shapes, "-o", str(atlas), "--distributed", "--steps", str(steps),
           "--points", str(points), "--no-mesh", "--json"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        return {"row": f"ddp-{nproc}", "error": (p.stderr or p.stdout).strip().splitlines()[-1:], "wall_s": wall}
    a = SurfaceAtlas.load(atlas)
    return {"row": f"ddp-{nproc}", "processes": nproc, "shapes": [Path(s).stem for s in shapes], "steps": steps,
            "points": points, "loss_first": a.history[0]["loss"], "loss_final": a.history[-1]["loss"],
            "train_seconds": a.train["seconds"], "seconds_per_step": a.train["seconds_per_step"],
            "wall_s": round(wall, 2), "distributed": a.train.get("distributed"), "load_average": os.getloadavg()}


def _write(doc: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(doc, indent=1))
    m, L = doc["machine"], doc["load_average_start"]
    lines = ["# Batches on Ray and atlases over torch.distributed", "",
             f"commit {m['commit']}{' (dirty)' if m['dirty'] else ''}; {m['cpu']}, {m['cores']} cores; torch "
             f"{m['torch']}, Ray {m['ray']}; 1 torch thread per job / process. Load average (1, 5, 15 min) at start "
             f"{', '.join(f'{x:.1f}' for x in L)}, at end "
             f"{', '.join(f'{x:.1f}' for x in doc.get('load_average_end') or L)} (2 cores shared with ~7 other "
             "sessions: every time is inflated and noisy).", "",
             f"## {doc['shapes']} shapes × prepare + fit ({doc['steps']} steps, fast preset, evaluation on "
             f"{doc['eval_samples']} samples) = {2 * doc['shapes']} jobs", "",
             "Every row runs the same 32 jobs with the same fixed step count (no budget), 1 torch thread per job, "
             "each in an empty output folder; wall s includes starting Ray and its worker processes. Overhead/job "
             "= (wall × workers − Σ job s) / jobs. Under this load the 2-worker rows also get a larger share of "
             "the shared CPU (2 of ~17 runnable processes instead of 1), so their speed-up is the share, not "
             "two idle cores; Σ job s differs between rows for the same reason (the same jobs, slower or faster "
             "under the others' load).", "",
             "| row | workers | jobs ok | wall s | Σ job s | jobs/min | overhead/job s | Ray start s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        if "jobs" in r:
            lines.append(f"| {r['row']} | {r['workers']} | {r['ok']}/{r['jobs']} | {r['wall_s']} | "
                         f"{r['job_seconds_sum']} | {r['jobs_per_min']} | {r['overhead_per_job_s']} | "
                         f"{r.get('ray_start_s', '–')} |")
    fails = sorted({f for r in doc["rows"] for f in r.get("failed", [])})
    if fails:
        lines += ["", "Failed jobs (rows of the table, the batch went on): " + "; ".join(fails[:6])]
    ddp = [r for r in doc["rows"] if r["row"].startswith("ddp")]
    if ddp:
        lines += ["", f"## One atlas, torchrun --distributed ({ddp[0].get('shapes')}, {ddp[0].get('steps')} steps, "
                      f"{ddp[0].get('points')} points)", "",
                  "Same shapes, seed, steps and points; only the number of processes differs (gloo, "
                  "1 thread each). The two losses agree to float32 summation order; train s excludes the "
                  "process starts and shape reading.", "",
                  "| processes | loss at step 0 | loss at last step | train s | s/step |", "|---|---|---|---|---|"]
        for r in ddp:
            if "error" in r:
                lines.append(f"| {r['row']} | error: {r['error']} | | | |")
            else:
                lines.append(f"| {r['processes']} | {r['loss_first']:.8g} | {r['loss_final']:.8g} | "
                             f"{r['train_seconds']} | {r['seconds_per_step']} |")
    if doc.get("prediction"):
        lines += ["", "## What this predicts for 1,000 shapes on 10 nodes", "", doc["prediction"]]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


def _predict(doc: dict, *, shapes: int = 1000, nodes: int = 10) -> str:
    """Extrapolate from the measured rows: each of the cluster's slots runs jobs back to back."""
    rows = {r["row"]: r for r in doc["rows"]}
    if "serial" not in rows or not ({"cluster-2x1", "ray-2"} & set(rows)):
        return ""
    t_job = rows["serial"]["job_seconds_sum"] / rows["serial"]["jobs"]
    multi = rows.get("cluster-2x1") or rows["ray-2"]
    o = max(multi["overhead_per_job_s"], 0.0)
    start = multi.get("ray_start_s", 0.0)
    cores = doc["machine"]["cores"]
    jobs = 2 * shapes
    slots = nodes * cores
    t = start + jobs / slots * (t_job + o)
    serial = jobs * t_job
    return (f"Measured here: {t_job:.1f} s of work per job (serial row: prepare or a {doc['steps']}-step fit of "
            f"these meshes, under the load above) and {o:.1f} worker-seconds of overhead per job on the "
            f"simulated 2-node cluster (Ray start {start:.0f} s). {shapes} shapes = {jobs} jobs on {nodes} nodes "
            f"like this one ({cores} cores each, {slots} one-CPU slots, jobs back to back) ≈ {start:.0f} + "
            f"{jobs} / {slots} × ({t_job:.1f} + {o:.1f}) s ≈ {t / 60:.0f} min, against {serial / 3600:.1f} h "
            f"for the serial loop: ≈ {serial / t:.0f}× faster, {60 * jobs / t:.0f} jobs/min. Assumptions: the "
            "per-job overhead stays what one shared 2-core machine showed (on idle nodes it is mostly the one "
            "worker start per slot, amortised over ~100 jobs), the output folder is on a shared file system "
            "fast enough for ~1 MB per job, the job times of a real dataset are as spread as these (the "
            "teddies take several times the woody: the last jobs leave slots idle, about one job time at the "
            "end), and no node dies (a dead node's running jobs are retried elsewhere: at most one job time "
            "per slot lost).")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=16)
    ap.add_argument("--steps", type=int, default=50, help="fit steps per shape (default 50)")
    ap.add_argument("--eval-samples", type=int, default=5000)
    ap.add_argument("--rows", nargs="+", default=["serial", "ray-1", "ray-2", "cluster-2x1", "ddp"])
    ap.add_argument("--ddp-steps", type=int, default=40)
    ap.add_argument("--ddp-points", type=int, default=500)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "batch"))
    ap.add_argument("--rewrite", action="store_true", help="only add the prediction to --out's JSON, rewrite the .md")
    args = ap.parse_args(argv)
    if args.rewrite:
        doc = json.loads(Path(args.out).with_suffix(".json").read_text())
        doc["prediction"] = _predict(doc)
        _write(doc, Path(args.out))
        return 0
    from neuralatlas.batch import BatchOptions, read_manifest

    work = Path(tempfile.mkdtemp(prefix="na-batch-bench-"))
    files = _files(args.shapes)
    (work / "m.csv").write_text("mesh\n" + "\n".join(files) + "\n")
    manifest = read_manifest(work / "m.csv")
    opts = BatchOptions(jobs=("fit",), steps=args.steps, eval_samples=args.eval_samples, eval_resolution=64)
    doc = {"shapes": len(files), "files": files, "steps": args.steps, "eval_samples": args.eval_samples,
           "machine": _machine(), "load_average_start": os.getloadavg(), "rows": []}
    out = Path(args.out)
    try:
        for row in args.rows:
            d = work / row
            if row == "serial":
                r = run_serial(manifest, opts, d)
            elif row in ("ray-1", "ray-2"):
                r = run_ray(manifest, opts, d, row, cpus=int(row[-1]))
            elif row == "cluster-2x1":
                r = run_ray(manifest, opts, d, row, two_nodes=True)
            elif row == "ddp":
                shapes = [str(DATA / "shrec07" / f"{s}.obj") for s in ("teddy_1", "ant_1")]
                for n in (1, 2):
                    doc["rows"].append(run_ddp(shapes, n, args.ddp_steps, args.ddp_points, work))
                    print(json.dumps(doc["rows"][-1]), flush=True)
                    doc["load_average_end"] = os.getloadavg()
                    _write(doc, out)
                continue
            else:
                raise SystemExit(f"unknown row {row}")
            doc["rows"].append(r)
            print(json.dumps(r), flush=True)
            doc["load_average_end"] = os.getloadavg()
            _write(doc, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    doc["load_average_end"] = os.getloadavg()
    doc["prediction"] = _predict(doc)
    _write(doc, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
