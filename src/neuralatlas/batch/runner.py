"""Run the jobs of a batch on Ray: one task per job, dependencies as object references.

``ray.init()`` starts a local cluster on this machine unless ``address`` joins a
running one (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``). Every task is
:func:`neuralatlas.batch.jobs.run_job`; Ray retries a task whose worker died
(``max_retries``), a job that fails is a row, and the driver appends each row to
``OUT/results.jsonl`` as it arrives, then rewrites the table (one row per job) and
``OUT/summary.html`` at the end, also when interrupted. The output folder must be
on storage every node sees (a shared file system) when the cluster has several machines.
"""
from __future__ import annotations

import json
import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from ..errors import NeuralAtlasError
from .jobs import STOP_FILE, BatchOptions, plan_jobs, read_finished, run_job, write_stop
from .manifest import Manifest

__all__ = ["BatchResult", "run_batch", "import_ray", "TABLE", "SUMMARY"]

TABLE = "results.jsonl"
SUMMARY = "summary.html"


def import_ray():
    """``ray``, or a one-line NeuralAtlasError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise NeuralAtlasError("the batch command needs Ray: pip install 'neuralatlas[distributed]' "
                               "(or pip install ray)") from None
    return ray


@dataclass
class BatchResult:
    """Rows of a batch (one per job, in plan order) and where its table and summary page are."""

    rows: list
    output: Path
    seconds: float
    interrupted: bool = False
    counts: dict = field(default_factory=dict)

    @property
    def table(self) -> Path:
        return self.output / TABLE

    @property
    def summary(self) -> Path:
        return self.output / SUMMARY

    def to_dict(self) -> dict:
        return {"output": str(self.output), "table": str(self.table), "summary": str(self.summary),
                "seconds": round(self.seconds, 3), "interrupted": self.interrupted, **self.counts,
                "failed_jobs": [{"id": r["id"], "error": r["error"]} for r in self.rows
                                if r["status"] in ("failed", "skipped")]}


def _counts(rows) -> dict:
    c = {"jobs": len(rows), "ok": 0, "cached": 0, "failed": 0, "skipped": 0, "not_run": 0}
    for r in rows:
        st = r["status"]
        c[st if st in c else "not_run"] += 1
        if st == "ok" and r.get("cached"):
            c["cached"] += 1
    return c


def _append(path: Path, row: dict) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row, default=str) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _write_table(path: Path, rows: list) -> None:
    from ..io.npzfile import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text("".join(json.dumps(r, default=str) + "\n" for r in rows), encoding="utf-8")


def _not_run(job: dict, why: str) -> dict:
    return {"id": job["id"], "kind": job["kind"], "name": job["name"], "key": job["key"], "status": why,
            "seconds": 0.0, "metrics": {}, "error": None, "output": None, "cached": False}


def _ray_failure(job: dict, exc: BaseException) -> dict:
    row = _not_run(job, "failed")
    msg = str(exc).strip().splitlines()
    row["error"] = f"ray: {exc.__class__.__name__}: {msg[0] if msg else ''}"[:300]
    return row


def run_batch(manifest: Manifest, options: BatchOptions, output: str | Path, *, address: Optional[str] = None,
              num_cpus: Optional[int] = None, cpus_per_task: float = 1.0, gpus_per_task: float = 0.0,
              max_retries: int = 3, progress: bool = True, on_row: Optional[Callable[[dict], None]] = None,
              ray_init: Optional[dict] = None, command: Optional[str] = None) -> BatchResult:
    """Run (or finish) a batch and return its rows.

    Jobs whose result is already in ``output`` are not run again (``cached`` rows).
    Uses the Ray runtime this process is already connected to, else
    ``ray.init(address=address, num_cpus=num_cpus, **ray_init)`` (and shuts it down
    at the end). ``cpus_per_task`` (also the torch threads of each job) and
    ``gpus_per_task`` (fractions allowed) are Ray resources of each task.
    ``on_row(row)`` is called in the driver as each job finishes (not for the rows
    that arrive after an interrupt).

    On KeyboardInterrupt the jobs that have not started return at once (``OUT/.stop``);
    on a runtime this call started the running ones end with it, on the caller's
    runtime they finish and are recorded. The table and summary are written either
    way, then the KeyboardInterrupt is raised again.
    """
    if not cpus_per_task > 0:
        raise NeuralAtlasError("--cpus-per-task must be positive")
    if gpus_per_task < 0:
        raise NeuralAtlasError("--gpus-per-task must be 0 or more (fractions allowed)")
    if max_retries < 0:
        raise NeuralAtlasError("--max-retries must be 0 or more")
    ray = import_ray()
    out = Path(output)
    if out.exists() and not out.is_dir():
        raise NeuralAtlasError(f"{out}: the batch output must be a folder")
    jobs = plan_jobs(manifest, options)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: dict[str, dict] = {}
    for j in jobs:
        done = read_finished(out, j)
        if done is not None:
            rows[j["id"]] = {**done, "id": j["id"], "name": j["name"], "cached": True}
    table = out / TABLE
    _write_table(table, [rows[j["id"]] for j in jobs if j["id"] in rows])  # this run's table starts here

    started_ray = False
    if not ray.is_initialized():
        import logging

        kw = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING, **(ray_init or {})}
        if address is None:
            kw["num_cpus"] = num_cpus
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        ray.init(address=address, **kw)
        started_ray = True
    remote = ray.remote(run_job)
    task_opts = dict(num_cpus=cpus_per_task, num_gpus=gpus_per_task, max_retries=max_retries, retry_exceptions=False)
    threads = max(1, int(cpus_per_task))
    slots = max(1, int(ray.cluster_resources().get("CPU", 1) // cpus_per_task))

    bar = None
    if progress and sys.stderr.isatty():
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), initial=len(rows), unit="job", desc="batch", file=sys.stderr)
    refs: dict = {}       # ObjectRef -> job
    by_id: dict = {}      # job id -> ObjectRef or finished row
    by_key: dict = {}     # content key -> ObjectRef (identical inputs run once)
    run_id = uuid.uuid4().hex
    interrupted = False

    def collect(done) -> None:
        for ref in done:
            for j in refs.pop(ref):
                try:
                    row = {**ray.get(ref), "id": j["id"], "name": j["name"]}
                except Exception as exc:  # the worker died more than max_retries times, or Ray failed
                    row = _ray_failure(j, exc)
                rows[j["id"]] = row
                by_id[j["id"]] = row
                _append(table, row)
                if on_row is not None and not interrupted:
                    on_row(row)

    try:
        for j in jobs:
            if j["id"] in rows:
                by_id[j["id"]] = rows[j["id"]]
                continue
            if j["key"] in by_key:
                ref = by_key[j["key"]]
            else:
                ref = remote.options(name=j["id"], **task_opts).remote(j, *(by_id[d] for d in j["deps"]), root=str(out),
                                                          threads=threads, run=run_id)
                by_key[j["key"]] = ref
            refs.setdefault(ref, []).append(j)
            by_id[j["id"]] = ref
        ready_ids = {j["id"] for j in jobs if all(isinstance(by_id[d], dict) for d in j["deps"])}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            collect(done)
            if done:
                ready_ids |= {k["id"] for k in jobs if all(isinstance(by_id[d], dict) for d in k["deps"])}
            if bar is not None:
                c = _counts(list(rows.values()))
                running = min(slots, len([i for i in ready_ids if i not in rows]))
                bar.n = len(rows)
                bar.set_postfix(done=c["ok"], failed=c["failed"] + c["skipped"], running=running, refresh=False)
                bar.refresh()
    except KeyboardInterrupt:
        # No ray.cancel here: a cancel racing with a task's completion aborts the driver inside Ray
        # (2.61: "Check failed: ... Tried to complete task that was not pending", seen in CI). Jobs
        # that have not started see OUT/.stop and return at once; a runtime this call started is
        # shut down below, which ends the running ones; on the caller's runtime they finish and
        # their rows are recorded (a second Ctrl-C stops waiting for them).
        interrupted = True
        write_stop(out, run_id)
        if not started_ray:
            try:
                while refs:
                    collect(ray.wait(list(refs), num_returns=1, timeout=1.0)[0])
            except KeyboardInterrupt:
                pass
    finally:
        if bar is not None:
            bar.close()
        final = [rows.get(j["id"]) or _not_run(j, "interrupted" if interrupted else "not_run") for j in jobs]
        _write_table(table, final)
        res = BatchResult(final, out, time.perf_counter() - t0, interrupted=interrupted, counts=_counts(final))
        from .summary import write_summary

        write_summary(res, manifest=manifest, options=options, command=command)
        if started_ray:
            ray.shutdown()
        if interrupted and (started_ray or not refs):  # no job of this run is left to read it
            (out / STOP_FILE).unlink(missing_ok=True)
    if interrupted:
        raise KeyboardInterrupt
    return res
