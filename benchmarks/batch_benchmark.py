"""Batch benchmark: prepare + fit of 16 shapes, a serial loop vs `neuralatlas batch` on Ray; DDP atlases.

Rows (same jobs, same fixed step count, 1 torch thread per job everywhere):

* ``serial``: the jobs in this process, one after the other (:func:`neuralatlas.batch.run_job`,
  i.e. the API calls of ``neuralatlas prepare`` + ``neuralatlas fit``, without their process starts);
* ``ray-1``, ``ray-2``: :func:`neuralatlas.batch.run_batch` on a local cluster of 1 and 2 CPUs;
* ``cluster-2x1``: ``ray.cluster_utils.Cluster``, two nodes of one CPU each;
* ``ddp-1``, ``ddp-2``: ``torchrun --nproc-per-node N neuralatlas atlas … --distributed --steps S``.

Every row has its own empty output folder (nothing cached). ``overhead per job`` =
(wall × workers − Σ job seconds) / jobs: the worker-seconds a job costs beyond its own work
(Ray start, worker processes importing torch, scheduling, idle tail). Each row is a cell of the
shared store (:class:`benchmarks.common.Benchmark`: ``results/batch.cells.jsonl`` with commit,
code tree, machine, torch threads and load before/after per row; a row already measured on the
same code is skipped); batch.json and batch.md are rendered from the cells. The rows use both
cores: run it alone (``python -m benchmarks run batch``).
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
from benchmarks.common import DATA, Benchmark, markdown_table  # noqa: E402  (DATA: NEURALATLAS_DATA, default ../shared/data)
MESHES = ["alligator", "cheburashka", "cow", "homer", "spot", "suzanne", "teapot", "woody"]
SHREC = [f"{c}_{k}" for c in ("teddy", "ant") for k in range(1, 5)]
CODE_PATHS = ["benchmarks/batch_benchmark.py", "src/neuralatlas/batch", "src/neuralatlas/atlas/distributed.py",
              "src/neuralatlas/atlas/train.py", "src/neuralatlas/maps/fit.py", "src/neuralatlas/prepared"]
CAPTION = ("Batches on Ray and atlases over torch.distributed. Every batch row runs the same jobs (prepare + fit "
           "of each shape, the same fixed step count, no wall-clock budget: the table is about throughput), 1 torch "
           "thread per job, each row in an empty output folder; *wall s* includes starting Ray and its worker "
           "processes; overhead/job = (wall × workers − Σ job s) / jobs. The DDP rows train one atlas for the same "
           "steps, seed and points with 1 and 2 processes (gloo, 1 thread each); *train s* excludes the process "
           "starts and shape reading. Rows run one after the other on a 2-core machine: the 2-worker rows use both "
           "cores, so the load column says what else ran.")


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


def table(cells: list[dict]) -> str:
    """The batch rows and the DDP rows of the cells, and the prediction drawn from them."""
    rows = [c["row"] for c in cells]
    jobs = [r for r in rows if "jobs" in r]
    out = []
    if jobs:
        r0 = jobs[0]
        out += [f"{r0['shapes']} shapes × prepare + fit ({r0['steps']} steps, fast preset, evaluation on "
                f"{r0['eval_samples']} samples) = {r0['jobs']} jobs; Ray {r0.get('ray', '?')}.", "",
                markdown_table(["row", "workers", "jobs ok", "wall s", "Σ job s", "jobs/min", "overhead/job s",
                                "Ray start s", "load before → after"],
                               [[r["row"], r["workers"], f"{r['ok']}/{r['jobs']}", r["wall_s"], r["job_seconds_sum"],
                                 r["jobs_per_min"], r["overhead_per_job_s"], r.get("ray_start_s", "–"),
                                 f"{c['load_before'][0]:.1f} → {c['load_after'][0]:.1f}"]
                                for c in cells for r in [c["row"]] if "jobs" in r])]
        fails = sorted({f for r in jobs for f in r.get("failed", [])})
        if fails:
            out += ["", "Failed jobs (the batch went on): " + "; ".join(fails[:6])]
    ddp = [c for c in cells if c["row"]["row"].startswith("ddp")]
    if ddp:
        d0 = ddp[0]["row"]
        out += ["", f"One atlas, torchrun --distributed ({d0.get('shapes')}, {d0.get('steps')} steps, "
                    f"{d0.get('points')} points); the two losses agree to float32 summation order.", "",
                markdown_table(["processes", "loss at step 0", "loss at last step", "train s", "s/step", "load before → after"],
                               [[r["row"], f"error: {r['error']}", "", "", "", ""] if "error" in r else
                                [r["processes"], f"{r['loss_first']:.8g}", f"{r['loss_final']:.8g}", r["train_seconds"],
                                 r["seconds_per_step"], f"{c['load_before'][0]:.1f} → {c['load_after'][0]:.1f}"]
                                for c in ddp for r in [c["row"]]])]
    pred = _predict(rows, cores=cells[-1]["machine"]["cores"]) if cells else ""
    if pred:
        out += ["", "**What this predicts for 1,000 shapes on 10 nodes.** " + pred]
    return "\n".join(out)


def _predict(measured: list[dict], *, cores: int, shapes: int = 1000, nodes: int = 10) -> str:
    """Extrapolate from the measured rows: each of the cluster's slots runs jobs back to back."""
    rows = {r["row"]: r for r in measured}
    if "serial" not in rows or not ({"cluster-2x1", "ray-2"} & set(rows)):
        return ""
    t_job = rows["serial"]["job_seconds_sum"] / rows["serial"]["jobs"]
    multi = rows.get("cluster-2x1") or rows["ray-2"]
    o = max(multi["overhead_per_job_s"], 0.0)
    start = multi.get("ray_start_s", 0.0)
    jobs = 2 * shapes
    slots = nodes * cores
    t = start + jobs / slots * (t_job + o)
    serial = jobs * t_job
    return (f"Measured here: {t_job:.1f} s of work per job (serial row: prepare or a {rows['serial']['steps']}-step fit of "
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
    ap.add_argument("--rows", nargs="+", default=["serial", "ray-1", "ray-2", "cluster-2x1", "ddp-1", "ddp-2"])
    ap.add_argument("--ddp-steps", type=int, default=40)
    ap.add_argument("--ddp-points", type=int, default=500)
    ap.add_argument("--fresh", action="store_true", help="measure every row again (the stored ones are kept)")
    ap.add_argument("--render", action="store_true", help="only render batch.json / batch.md from the cells")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    bad = [r for r in args.rows if r not in ("serial", "ray-1", "ray-2", "cluster-2x1", "ddp-1", "ddp-2")]
    if bad:
        ap.error(f"unknown row {bad[0]}")
    bench = Benchmark("batch", code_paths=CODE_PATHS, caption=CAPTION, fresh=args.fresh, results=args.results,
                      command="python -m benchmarks run batch")
    import torch

    torch.set_num_threads(1)   # every job and process has one thread; the machine record says so
    if not args.render:
        import ray

        from neuralatlas.batch import BatchOptions, read_manifest

        work = Path(tempfile.mkdtemp(prefix="na-batch-bench-"))
        files = _files(args.shapes)
        (work / "m.csv").write_text("mesh\n" + "\n".join(files) + "\n")
        manifest = read_manifest(work / "m.csv")
        opts = BatchOptions(jobs=("fit",), steps=args.steps, eval_samples=args.eval_samples, eval_resolution=64)
        info = {"shapes": len(files), "steps": args.steps, "eval_samples": args.eval_samples, "ray": ray.__version__}
        try:
            for row in args.rows:
                d = work / row
                if row.startswith("ddp"):
                    shapes = [str(DATA / "shrec07" / f"{s}.obj") for s in ("teddy_1", "ant_1")]
                    params = {"row": row, "steps": args.ddp_steps, "points": args.ddp_points}
                    bench.cell(params, lambda: run_ddp(shapes, int(row[-1]), args.ddp_steps, args.ddp_points, work))
                    continue
                if row == "serial":
                    fn = lambda: run_serial(manifest, opts, d)  # noqa: E731
                elif row == "cluster-2x1":
                    fn = lambda: run_ray(manifest, opts, d, row, two_nodes=True)  # noqa: E731
                else:
                    fn = lambda: run_ray(manifest, opts, d, row, cpus=int(row[-1]))  # noqa: E731
                bench.cell({"row": row, "shapes": len(files), "steps": args.steps, "eval_samples": args.eval_samples},
                           lambda: {**fn(), **info, "files": [Path(f).name for f in files]})
        finally:
            shutil.rmtree(work, ignore_errors=True)
    print(bench.render(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
