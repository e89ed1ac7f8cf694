"""Jobs of a batch: what each one runs (the existing Python API call), its content key, its result.

A job is a plain dict (it travels to Ray workers): ``id`` (``"fit:teddy_1"``),
``kind``, ``name``, ``inputs`` (files), ``options`` (the job's configuration),
``deps`` (ids of the jobs whose results it reads) and ``key``: the SHA-256 of the
input files' SHA-256, the kind, the options and the dependencies' keys. Its
result lives in ``OUT/results/KIND/KEY16/`` (``result.npz`` and ``row.json``, the
latter written last, atomically: a folder with a ``row.json`` of status ``ok`` is
a finished job, skipped by every later run).
"""
from __future__ import annotations

import hashlib
import json
import os
import socket
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from ..errors import NeuralAtlasError
from .manifest import Manifest

__all__ = ["JOB_KINDS", "BatchOptions", "plan_jobs", "run_job", "result_dir", "read_finished", "KEY_VERSION",
           "STOP_FILE", "write_stop", "is_stopped"]

JOB_KINDS = ("prepare", "fit", "parametrize", "implicit", "map")
KEY_VERSION = 1  # bump when a job's code changes what it writes for the same inputs
STOP_FILE = ".stop"  # OUT/.stop: {"run": id} of the interrupted run whose jobs should not start
_NEEDS = {"fit": ("prepare",), "parametrize": ("fit",), "map": ("fit",)}


@dataclass(frozen=True)
class BatchOptions:
    """Options shared by the jobs of a batch (keyword-only; part of every content key).

    ``preset``: ``fast`` or ``paper`` for every job; ``steps``: exact optimisation steps for
    fit, parametrize, implicit (per network) and map (reproducible; else ``budget_s``
    seconds per job); ``seed``; ``energy`` (parametrize and map: iso or conf);
    ``boundary`` (prepare: circle, square, free); ``eval_samples`` and ``eval_resolution``:
    the accuracy evaluation of each fit (:func:`~neuralatlas.maps.evaluate_map`; the
    defaults are ``neuralatlas fit``'s).
    """

    jobs: tuple = ("prepare", "fit")
    preset: str = "fast"
    steps: Optional[int] = None
    budget_s: float = 60.0
    seed: int = 0
    energy: str = "iso"
    boundary: str = "circle"
    eval_samples: int = 100_000
    eval_resolution: int = 256

    def __post_init__(self):
        bad = [j for j in self.jobs if j not in JOB_KINDS]
        if bad or not self.jobs:
            raise NeuralAtlasError(f"unknown job {bad[0]!r}; choose from {', '.join(JOB_KINDS)}" if bad
                                   else "give at least one job")
        if self.preset not in ("fast", "paper"):
            raise NeuralAtlasError(f"unknown preset {self.preset!r}; choose fast or paper")
        if self.steps is not None and self.steps < 1:
            raise NeuralAtlasError("--steps must be at least 1")
        if not self.budget_s > 0:
            raise NeuralAtlasError("--budget must be positive")
        if self.energy not in ("iso", "conf"):
            raise NeuralAtlasError(f"unknown energy {self.energy!r}; choose iso or conf")
        if self.boundary not in ("circle", "square", "free"):
            raise NeuralAtlasError(f"unknown boundary {self.boundary!r}; choose circle, square or free")
        if self.eval_samples < 100 or self.eval_resolution < 8:
            raise NeuralAtlasError("--eval-samples must be at least 100 and the evaluation resolution at least 8")

    def for_job(self, kind: str) -> dict:
        """The options that define ``kind``'s result (what goes into its key)."""
        if kind == "prepare":
            return {"boundary": self.boundary}
        o = {"preset": self.preset, "seed": self.seed, "steps": self.steps,
             "budget_s": None if self.steps is not None else self.budget_s}
        if kind in ("parametrize", "map"):
            o["energy"] = self.energy
        if kind == "fit":
            o.update(eval_samples=self.eval_samples, eval_resolution=self.eval_resolution)
        return o


def _key(doc: dict) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def plan_jobs(manifest: Manifest, options: BatchOptions, *, sha256=None) -> list[dict]:
    """The jobs of a batch in dependency order (a job's ``deps`` come before it).

    Asked-for jobs pull in what they need (map and parametrize need fit, fit needs
    prepare). ``sha256(path) -> hex`` hashes the input files (default
    :func:`neuralatlas.geometry.io.file_sha256`, each file once).
    """
    from ..geometry.io import file_sha256

    cache: dict[str, str] = {}

    def h(path):
        if path not in cache:
            cache[path] = (sha256 or file_sha256)(path)
        return cache[path]

    want = set(options.jobs)
    if "map" in want and not manifest.pairs:
        raise NeuralAtlasError("the map job needs pairs: a 'target' column in the manifest or --template NAME")
    changed = True
    while changed:  # close over the dependencies
        changed = False
        for k in list(want):
            for d in _NEEDS.get(k, ()):
                if d not in want:
                    want.add(d)
                    changed = True
    jobs: dict[str, dict] = {}

    def add(kind, name, inputs, deps, extra=None):
        opts = {**options.for_job(kind), **(extra or {})}
        doc = {"v": KEY_VERSION, "kind": kind, "options": opts,
               "inputs": {k: (h(v) if v else None) for k, v in inputs.items()},
               "deps": [jobs[d]["key"] for d in deps]}
        jid = f"{kind}:{name}"
        jobs[jid] = {"id": jid, "kind": kind, "name": name, "inputs": inputs, "options": opts, "deps": list(deps),
                     "key": _key(doc)}
        return jid

    for it in manifest.items:
        if "prepare" in want:
            add("prepare", it.name, {"mesh": it.mesh, "keypoints": it.keypoints, "texture": it.texture}, [])
        if "fit" in want:
            add("fit", it.name, {}, [f"prepare:{it.name}"])
        if "parametrize" in want:
            add("parametrize", it.name, {}, [f"fit:{it.name}"])
        if "implicit" in want:
            add("implicit", it.name, {"mesh": it.mesh, "texture": it.texture}, [])
    if "map" in want:
        for a, b in manifest.pairs:
            ia, ib = manifest.item(a), manifest.item(b)
            add("map", f"{a}->{b}", {"keypoints_src": ia.keypoints, "keypoints_tgt": ib.keypoints},
                [f"fit:{a}", f"fit:{b}"])
    return list(jobs.values())


def result_dir(root: str | Path, job: dict) -> Path:
    """``root/results/KIND/KEY16``: where ``job``'s result and its ``row.json`` live."""
    return Path(root) / "results" / job["kind"] / job["key"][:16]


def read_finished(root: str | Path, job: dict) -> Optional[dict]:
    """The row of a finished (status ok) job whose result file is present, else None."""
    d = result_dir(root, job)
    try:
        row = json.loads((d / "row.json").read_text())
    except (OSError, ValueError):
        return None
    if row.get("status") != "ok" or row.get("key") != job["key"] or not (d / "result.npz").is_file():
        return None
    return row


def write_stop(root: str | Path, run: str) -> Path:
    """Ask the jobs of run ``run`` that have not started yet to return at once (``OUT/.stop``)."""
    path = Path(root) / STOP_FILE
    _write_json(path, {"run": run, "time": time.time()})
    return path


def is_stopped(root: str | Path, run: Optional[str]) -> bool:
    """True when ``OUT/.stop`` names run ``run`` (a job of an interrupted run)."""
    if run is None:
        return False
    try:
        return json.loads((Path(root) / STOP_FILE).read_text()).get("run") == run
    except (OSError, ValueError, AttributeError):
        return False


def _one_line(exc: BaseException) -> str:
    s = str(exc).strip()
    return s.splitlines()[0] if s else exc.__class__.__name__


def _scalars(d: dict, prefix: str = "") -> dict:
    """The numeric (and short string) entries of a metrics dict, nested dicts flattened with '.'."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_scalars(v, f"{prefix}{k}."))
        elif isinstance(v, bool) or v is None:
            out[prefix + k] = v
        elif isinstance(v, (int, float)):
            out[prefix + k] = v if isinstance(v, int) else float(v)
        elif hasattr(v, "item") and getattr(v, "size", 2) == 1:
            out[prefix + k] = v.item()
    return out


# -- the jobs: each is the API call the CLI command makes, nothing more --------------------------------

def _run_prepare(job, deps, out: Path) -> dict:
    from ..preparation import prepare

    i = job["inputs"]
    surf = prepare(i["mesh"], boundary=job["options"]["boundary"], texture=i.get("texture"),
                   cut_through=i.get("keypoints"), command=f"neuralatlas batch ({job['id']})")
    surf.save(out)
    return _scalars(surf.meta["summary"])


def _run_fit(job, deps, out: Path) -> dict:
    from ..maps import evaluate_map, fit_surface_map, preset
    from ..prepared import PreparedSurface

    o = job["options"]
    surf = PreparedSurface.load(deps[0]["output"])
    cfg = preset(o["preset"], **({"steps": o["steps"]} if o["steps"] else {"budget_s": o["budget_s"]}))
    phi = fit_surface_map(surf, cfg, seed=o["seed"], progress=False)
    metrics = evaluate_map(phi, samples=o["eval_samples"], chamfer_samples=o["eval_samples"],
                           resolution=o["eval_resolution"])
    phi.meta["metrics"] = metrics
    phi.meta["command"] = f"neuralatlas batch ({job['id']})"
    phi.save(out)
    return {**_scalars(metrics), "iterations": phi.meta["fit"]["iterations"]}


def _run_parametrize(job, deps, out: Path) -> dict:
    from ..maps.parametrize import ParametrizeConfig, parametrize
    from ..maps.surface_map import NeuralSurfaceMap

    o = job["options"]
    phi = NeuralSurfaceMap.load(deps[0]["output"])
    cfg = ParametrizeConfig(energy=o["energy"], steps=o["steps"], budget_s=o["budget_s"] or 120.0)
    res = parametrize(phi, cfg, seed=o["seed"], progress=False)
    res.meta["command"] = f"neuralatlas batch ({job['id']})"
    res.save(out)
    return _scalars(res.meta["metrics"])


def _run_implicit(job, deps, out: Path) -> dict:
    from ..implicit import fit_implicit, preset

    o, i = job["options"], job["inputs"]
    cfg = preset(o["preset"], **({"steps": o["steps"]} if o["steps"] else {"budget_s": o["budget_s"]}))
    surf = fit_implicit(i["mesh"], cfg, texture=i.get("texture"), seed=o["seed"], threads=None,
                        command=f"neuralatlas batch ({job['id']})")
    surf.save(out)
    m = surf.metrics
    return _scalars({k: m[k] for k in ("sdf_surface_error_rel", "chamfer_rel", "chart_accuracy", "uv_mae",
                                       "color_mae", "charts", "bytes", "compression_ratio") if k in m})


def _run_map(job, deps, out: Path) -> dict:
    from ..io.keypoints import read_keypoints
    from ..maps.pair import map_surfaces
    from ..maps.surface_map import NeuralSurfaceMap
    from ..maps.surface_to_surface import pair_preset

    o, i = job["options"], job["inputs"]
    src, tgt = (NeuralSurfaceMap.load(d["output"]) for d in deps)
    kps = read_keypoints(i["keypoints_src"]) if i.get("keypoints_src") else None
    kpt = read_keypoints(i["keypoints_tgt"]) if i.get("keypoints_tgt") else None
    cfg = pair_preset(o["preset"], energy=o["energy"],
                      **({"steps": o["steps"]} if o["steps"] else {"budget_s": o["budget_s"]}))
    pair = map_surfaces(src, tgt, kps, kpt, cfg, seed=o["seed"])
    pair.meta["command"] = f"neuralatlas batch ({job['id']})"
    pair.save(out)
    return _scalars(pair.meta["metrics"])


_RUNNERS = {"prepare": _run_prepare, "fit": _run_fit, "parametrize": _run_parametrize, "implicit": _run_implicit,
            "map": _run_map}


def _write_json(path: Path, doc: dict) -> None:
    from ..io.npzfile import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1, default=str))


def run_job(job: dict, *deps: dict, root: str, threads: Optional[int] = None, run: Optional[str] = None) -> dict:
    """Run one job (in a Ray worker or in-process) and return its row; never raises for a failed job.

    ``deps``: the rows of the jobs in ``job["deps"]``, in order. ``run``: the id of
    the batch run that submitted it; a job that starts after that run was interrupted
    (:func:`write_stop`) returns status ``interrupted`` and does no work. A user error
    (:class:`~neuralatlas.errors.NeuralAtlasError`) gives status ``failed`` with its
    one-line message, any other exception ``failed`` with ``internal error: …``, a failed
    dependency ``skipped``. Only successful rows are written to ``row.json`` (after the
    result), so a failure is tried again by the next run.
    """
    d = result_dir(root, job)
    done = read_finished(root, job)
    if done is not None:  # a retried task whose first attempt had finished
        return {**done, "cached": True}
    row = {"id": job["id"], "kind": job["kind"], "name": job["name"], "key": job["key"], "status": "failed",
           "seconds": 0.0, "metrics": {}, "error": None, "output": None, "host": socket.gethostname(),
           "pid": os.getpid(), "cached": False}
    if is_stopped(root, run):
        return {**row, "status": "interrupted"}
    bad = [r for r in deps if r.get("status") != "ok"]
    if bad:
        return {**row, "status": "skipped", "error": f"{bad[0]['id']} {bad[0].get('status')}"}
    d.mkdir(parents=True, exist_ok=True)
    for stale in d.glob(".*.tmp"):  # left by an attempt whose worker died mid-write
        stale.unlink(missing_ok=True)
    _write_json(d / "started.json", {"pid": os.getpid(), "host": row["host"], "time": time.time()})
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    out = d / "result.npz"
    t0 = time.perf_counter()
    try:
        metrics = _RUNNERS[job["kind"]](job, deps, out)
        row.update(status="ok", metrics=metrics, output=str(out))
    except NeuralAtlasError as exc:
        row["error"] = _one_line(exc)
    except Exception as exc:  # a bug: recorded, the batch goes on
        row["error"] = f"internal error: {exc.__class__.__name__}: {_one_line(exc)}"
        row["traceback"] = traceback.format_exc(limit=8)
    row["seconds"] = round(time.perf_counter() - t0, 3)
    if row["status"] == "ok":
        _write_json(d / "row.json", row)
    (d / "started.json").unlink(missing_ok=True)
    return row
