"""Table 1 of "Learning Joint Surface Atlases", filled cell by cell and across sessions.

A *cell* is one training + evaluation: (kind, target, method, preset, budget, seed) with
kind ``collection`` (the four shapes of a SHREC'07 class, correspondence over the ``.vts``
keypoints) or ``single`` (one shape). Cells run one at a time, each in its own process
(its time and peak RSS are its own), in a fixed priority order (:func:`plan`):

1. the full method (``fast``), ``atlasnet-1``, the full method with our warm start
   (``fast-warm``) and with the printed Eq. 6 instead of the released code's Chamfer
   (``fast+eq6``, a :data:`VARIANTS` entry: a preset changed by named overrides, a row of its own)
   on the teddy and ant collections, seeds 0-3 (seed-major);
2. single-shape rows (full, atlasnet-1) on teddy_1 and ant_1;
3. the other ablations and baselines on both collections, seed 0; then seeds 1-3.

Every finished cell is appended to ``benchmarks/results/atlas_cells.jsonl`` with the git
commit, a SHA-256 of the atlas package's sources (``code_hash``), the machine (CPU model,
cores, torch version and threads), the load average before and after, the training and
wall seconds and all metrics. A cell already in the file with the current code hash (of
the modules that determine the trained atlas, :data:`MEASURED`; for a record made at a clean
commit, recomputed from that commit's sources) is skipped; when those sources changed, it
is run again (the old record stays, in a row of its own marked "(earlier code)"). ``evaluate.py`` is hashed on
its own (``eval_hash``): a change there re-runs nothing, because a metric's definition never
changes under its name (a new definition is a new key). A metric added later is blank for
the cells measured before it, and its column shows its own count. Each cell's atlas is kept
in ``benchmarks/cache/atlas_cells/`` (git-ignored; ``atlas_file`` in the record). After the
new cells (or where the deadline or ``--limit`` stopped them), a run re-evaluates, among the
cells it selects, the kept atlases of records that lack a metric added since (training
provenance kept, the new evaluation dated in ``reevaluated``); ``--fill`` then trains again the
cells whose atlas is not there (in a fresh clone, whose cache is empty, that is every cell
lacking the metric: about 30 minutes each), a new measurement that replaces the old one in the
table while the old record stays in the file. ``--render`` (and every run) writes ``atlas_cells.md`` from whatever
cells exist: mean ± std over the seeds present, with their count, per table of one kind and
budget, the sampling floor as its own row, Eq. 6 / Eq. 13 and the released-code variants
side by side, and the paper's SHREC figures only beside collection rows.

    python benchmarks/atlas_benchmark.py --deadline 01:00           # run cells until 01:00 UTC
    python benchmarks/atlas_benchmark.py --budget-collection 600 --budget-single 300 --limit 4
    python benchmarks/atlas_benchmark.py --render                   # only the table
    python benchmarks/atlas_benchmark.py --fill --deadline 06:00    # then bring older cells up to the metrics
"""
from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterable, Optional

from neuralatlas.atlas.evaluate import UNIFORM_KEYS

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "shrec07"   # default of --data: the shared data beside the checkout
RESULTS = ROOT / "benchmarks" / "results"
PACKAGE = ROOT / "src" / "neuralatlas" / "atlas"

#: Table 1, SHREC columns: Chamfer, EMD, normal Chamfer, normal EMD, correspondence L2 (×10⁻²)
PAPER = {
    "atlasnet-1": ("(1) ANv1-1", 2.2, 5.4, 1.1, 1.1, 2.6),
    "atlasnet2-1": ("(2) ANv2-1", 2.0, 7.1, 1.3, 1.3, 1.3),
    "atlasnet-10": ("(3) ANv1-10", 2.3, 11.1, 1.1, 1.1, 3.5),
    "atlasnet2-10": ("(4) ANv2-10", 2.1, 13.4, 1.0, 1.1, 2.8),
    "phi": ("(6) φ", 2.0, 6.8, 1.1, 1.1, 2.0),
    "phi-n": ("(7) φ,n", 2.1, 13.1, 0.2, 0.5, 1.4),
    "phi-n-r": ("(8) φ,n,r", 2.0, 9.6, 0.2, 0.4, 2.8),
    "phi-n-r-p": ("(9) φ,n,r,p", 2.0, 8.2, 0.2, 0.4, 1.5),
    "phi-psi-n-r-p": ("(10) φ,ψ,n,r,p", 2.2, 5.4, 0.2, 0.4, 1.0),
    "full": ("(11) φ,ψ,n,r,p,i", 2.3, 5.9, 0.2, 0.4, 0.8),
}
PAPER_KEYS = ("chamfer", "emd", "normal_chamfer", "normal_emd", "correspondence_l2")
METRICS = ("chamfer_squared", "emd_squared", "chamfer", "emd", "normal_chamfer", "normal_emd",
           "correspondence_l2", "correspondence_l2_surface", "lr_swap_fraction",
           "correspondence_l2_squared", "correspondence_l2_surface_squared",
           *(f"{k}_uniform" for k in UNIFORM_KEYS))
#: where each cell's trained atlas is kept (git-ignored; not needed to render the table)
ATLASES = ROOT / "benchmarks" / "cache" / "atlas_cells"
COLLECTIONS = ("teddy", "ant")


# ---- cells ------------------------------------------------------------------------------------
#: what the rows of earlier code were trained with (printed under the heading when there are any)
EARLIER_CODE = ("Rows marked *(earlier code)* were trained before commit 4109e22 (21 December 2026), when `fast` and "
                "`fast-warm` trained with the printed Eq. 6 (squared distances): the formulation that `fast+eq6` "
                "measures now. `fast` has trained with the released code's Chamfer (plain distances) since "
                "(docs/atlas.md, \"The Chamfer the training uses\").")
#: named changes of a preset measured as rows of their own (``preset+variant`` in keys and tables)
VARIANTS = {"eq6": {"chamfer": "squared"}}  # the printed Eq. 6 (squared distances) at the CPU sizes


def preset_label(c: dict) -> str:
    """``fast``, or ``fast+eq6`` for a cell of a :data:`VARIANTS` entry."""
    return c["preset"] + (f"+{c['variant']}" if c.get("variant") else "")


def is_current(r: dict, current_hash: Optional[str]) -> bool:
    """Whether record ``r`` was measured on the code of ``current_hash`` (always, without a hash)."""
    return current_hash is None or record_hash(r) == current_hash


def row_label(r: dict, current: bool) -> str:
    """A table row's preset label: :func:`preset_label`, marked "(earlier code)" for cells of other code."""
    return preset_label(r) + ("" if current else " (earlier code)")


def cell_key(c: dict) -> str:
    return f"{c['kind']}/{c['target']}/{c['method']}/{preset_label(c)}/{c['budget']:g}s/seed{c['seed']}"


def plan(*, budget_collection: float, budget_single: float, seeds: Iterable[int] = (0, 1, 2, 3),
         collections: Iterable[str] = COLLECTIONS) -> list[dict]:
    """All cells in priority order (see the module docstring)."""
    seeds, colls = list(seeds), list(collections)
    first = [("full", "fast"), ("atlasnet-1", "fast"), ("full", "fast-warm"), ("full", "fast+eq6")]
    cells = []

    def add(kind, target, method, preset, seed):
        preset, _, variant = preset.partition("+")
        c = {"kind": kind, "target": target, "method": method, "preset": preset, "seed": seed,
             "budget": budget_collection if kind == "collection" else budget_single}
        if variant:
            c["variant"] = variant
        if all(cell_key(c) != cell_key(o) for o in cells):
            cells.append(c)

    for seed in seeds:
        for coll in colls:
            for m, p in first:
                add("collection", coll, m, p, seed)
    for coll in colls:  # (the warm start is for collections: single shapes use fast)
        for m in ("full", "atlasnet-1"):
            add("single", f"{coll}_1", m, "fast", seeds[0])
    rest = [m for m in PAPER if m not in ("full", "atlasnet-1")]
    for seed in seeds:
        for coll in colls:
            for m in rest:
                add("collection", coll, m, "fast", seed)
    return cells


#: the modules whose code determines the trained atlas (report.py and mesh.py draw pictures only;
#: evaluate.py is hashed on its own, :data:`EVALUATION`)
MEASURED = ("__init__.py", "domain.py", "inputs.py", "losses.py", "model.py", "result.py",
            "train.py", "distributed.py")
EVALUATION = ("evaluate.py",)
_HASH_AT: dict = {}
_HAS_COMMIT: dict = {}


def code_tokens(src: bytes) -> bytes:
    """A module's code without its comments, docstrings and layout: what the hash covers.

    The tokens of ``src`` (``tokenize``) minus comments, blank lines and statements that are only a
    string literal (docstrings), indentation as INDENT/DEDENT whatever its width; so a reworded
    docstring or comment leaves a cell current and any change to the code does not. A source that
    does not tokenize is taken as it is.
    """
    import io
    import tokenize

    skip = {tokenize.COMMENT, tokenize.NL, tokenize.ENCODING}
    try:
        toks = [t for t in tokenize.tokenize(io.BytesIO(src).readline) if t.type not in skip]
    except (tokenize.TokenError, SyntaxError, IndentationError):
        return src
    starts = {tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT}
    out, i = [], 0
    while i < len(toks):
        t = toks[i]
        if t.type == tokenize.STRING and (i == 0 or toks[i - 1].type in starts):
            j = i
            while j < len(toks) and toks[j].type == tokenize.STRING:
                j += 1
            if j == len(toks) or toks[j].type in (tokenize.NEWLINE, tokenize.ENDMARKER):
                i = j  # a statement that is only a string literal: a docstring
                continue
        out.append(f"{t.type}:{'' if t.type == tokenize.INDENT else t.string}")
        i += 1
    return "\n".join(out).encode()


def code_hash(package: Path = PACKAGE, *, commit: Optional[str] = None) -> str:
    """SHA-256 (16 hex digits) over the measured atlas modules (:data:`MEASURED`, name and
    :func:`code_tokens` of the content: docstrings and comments do not count).

    With ``commit``, the sources as committed there (``git show``), so a record made at a clean
    commit can be checked against the current code whatever hash definition it was written with.
    """
    return _sources_hash(MEASURED, package, commit)


def eval_hash(package: Path = PACKAGE, *, commit: Optional[str] = None) -> str:
    """The same hash over the evaluation code (:data:`EVALUATION`); recorded, never a reason to re-run."""
    return _sources_hash(EVALUATION, package, commit)


def _sources_hash(modules: tuple, package: Path, commit: Optional[str]) -> str:
    if commit is not None:
        if (commit, modules) not in _HASH_AT:
            h = hashlib.sha256()
            rel = package.relative_to(ROOT)
            for name in modules:
                p = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{rel / name}"], capture_output=True)
                if p.returncode == 0:
                    h.update(name.encode() + b"\0" + code_tokens(p.stdout) + b"\0")
            _HASH_AT[(commit, modules)] = h.hexdigest()[:16]
        return _HASH_AT[(commit, modules)]
    h = hashlib.sha256()
    for name in modules:
        f = package / name
        if f.is_file():
            h.update(name.encode() + b"\0" + code_tokens(f.read_bytes()) + b"\0")
    return h.hexdigest()[:16]


def record_hash(rec: dict) -> Optional[str]:
    """The code hash a record measured: from its commit when that was clean and is in this repository,
    else the stored one."""
    c = rec.get("commit")
    if c and not c.endswith("+dirty") and len(c) == 40 and _has_commit(c):
        try:
            return code_hash(commit=c)
        except (OSError, ValueError):
            pass
    return rec.get("code_hash")


def _has_commit(commit: str) -> bool:
    """Whether ``commit`` is in this repository (a commit that never landed, or a shallow clone's
    missing history, is not: its sources cannot be read, so the record's stored hash stands)."""
    if commit not in _HAS_COMMIT:
        try:
            p = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"],
                               capture_output=True)
            _HAS_COMMIT[commit] = p.returncode == 0
        except OSError:  # no git
            _HAS_COMMIT[commit] = False
    return _HAS_COMMIT[commit]


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import torch

        tv = torch.__version__
    except ImportError:  # pragma: no cover
        tv = None
    return {"cpu": cpu, "cores": os.cpu_count(), "torch": tv, "python": platform.python_version()}


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def git_commit() -> Optional[str]:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", *(
                                   f"src/neuralatlas/atlas/{m}" for m in MEASURED + EVALUATION)],
                               capture_output=True, text=True).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "") if out.returncode == 0 else None
    except OSError:
        return None


def measure_kept_atlases(measure, *, cells: Path, out: Path, collections: Iterable[str], threads: int,
                         kinds: Optional[Iterable[str]] = None, extra=None, show: Iterable[str] = (),
                         needs: Iterable[str] = ()) -> int:
    """Append ``measure(atlas, cell)`` for every kept atlas of ``cells`` not yet in ``out``; returns how many.

    A cell counts when its ``atlas_file`` exists under the checkout, its ``target`` is in ``collections``
    and (given ``kinds``) its ``kind`` is one of them. Each record of ``out`` is the cell's key, method,
    preset, target, seed and atlas file, ``extra(cell)`` if given, commit, machine, threads, start and
    load before and after, and the dict ``measure`` returns; ``show`` names the keys printed per atlas.
    A record of ``out`` that lacks one of ``needs`` (a field added since) does not count as done: the
    atlas is measured again and its new record appended, so readers take an atlas's last record.
    Used by the probes that need no training (``atlas_dense_gaps.py``, ``atlas_keypoint_errors.py``).
    """
    from neuralatlas.atlas.result import SurfaceAtlas

    needs = tuple(needs)
    done = {r["atlas_file"] for r in read_cells(out) if all(k in r for k in needs)}
    todo = {}
    for r in read_cells(cells):
        f = r.get("atlas_file")
        if (f and r.get("target") in collections and (kinds is None or r.get("kind") in kinds)
                and (ROOT / f).is_file() and f not in done):
            todo[f] = r
    for f, r in todo.items():
        rec = {"key": r["key"], "method": r["method"], "preset": r["preset"], "target": r["target"],
               "seed": r["seed"], "atlas_file": f, **(extra(r) if extra else {}), "commit": git_commit(),
               "machine": {**machine(), "threads": threads}, "started_utc": _utc_now(),
               "load_before": list(os.getloadavg())}
        rec.update(measure(SurfaceAtlas.load(ROOT / f), r))
        rec["load_after"] = list(os.getloadavg())
        with open(out, "a") as fh:
            fh.write(json.dumps(rec) + "\n")
        print(json.dumps({k: rec[k] for k in ("key", *show)}), flush=True)
    return len(todo)


def read_cells(path: Path) -> list[dict]:
    """Every record of a cells file (blank or broken lines are skipped: a killed writer leaves at most one)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out


def done_keys(records: list[dict], current_hash: str) -> set[str]:
    return {r["key"] for r in records if record_hash(r) == current_hash and "error" not in r}


# ---- one cell (child process) ------------------------------------------------------------------
def run_one(spec: dict) -> dict:
    """Train and evaluate one cell (in a child process); returns the metrics record."""
    import resource

    import torch

    torch.set_num_threads(spec["threads"])
    from neuralatlas.atlas import atlas_config, fit_atlas, read_shape

    shapes = [read_shape(p) for p in spec["shapes"]]
    cfg = atlas_config(spec["preset"], spec["method"], budget_s=spec["budget"], **spec.get("overrides", {}))
    t0 = time.perf_counter()
    atlas = fit_atlas(shapes, cfg, seed=spec["seed"])
    train_s = time.perf_counter() - t0
    if spec.get("save"):
        Path(spec["save"]).parent.mkdir(parents=True, exist_ok=True)
        atlas.save(spec["save"])
    out = _evaluation(atlas, spec)
    out.update({"train_seconds": round(train_s, 1),
                "steps": atlas.train["steps"], "seconds_per_step": atlas.train["seconds_per_step"],
                "warm_start": atlas.train.get("warm_start"), "torch_threads": torch.get_num_threads(),
                "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)})
    return out


def _evaluation(atlas, spec: dict) -> dict:
    """The metrics part of a record: every key of :data:`METRICS`, the floor, the pairs, the seconds."""
    from neuralatlas.atlas import evaluate_atlas

    t1 = time.perf_counter()
    ev = evaluate_atlas(atlas, keypoints=spec.get("keypoints"), seed=spec["seed"], points=spec.get("points", 2000))
    out = {k: ev.get(k) for k in METRICS}
    out.update({"floor": ev["floor"], "pairs": ev.get("pairs"), "eval_seconds": round(time.perf_counter() - t1, 1)})
    return out


def evaluate_kept(spec: dict) -> dict:
    """Evaluate a kept atlas (``spec["atlas"]``) again, in a child process: the metrics part of a record."""
    import torch

    torch.set_num_threads(spec["threads"])
    from neuralatlas.atlas.result import SurfaceAtlas

    return _evaluation(SurfaceAtlas.load(spec["atlas"]), spec)


def incomplete(rec: dict) -> bool:
    """Whether a record lacks a metric the evaluation now computes (it was measured before that metric existed)."""
    keys = METRICS if rec.get("kind") == "collection" else [k for k in METRICS if "correspondence" not in k
                                                             and k != "lr_swap_fraction"]
    return "error" not in rec and any(k not in rec for k in keys)


def reevaluate_cell(rec: dict, *, data: Path, threads: int) -> dict:
    """A record's kept atlas evaluated by the current evaluation code: the record with its metrics replaced.

    Training provenance (commit, code hash, seconds, steps, load during training) stays; the new
    evaluation is dated in ``reevaluated`` (UTC, commit, evaluation hash, load, the one it replaces).
    On failure, ``{"error": …}`` alone.
    """
    kps = ([str(data / f"{rec['target']}_{k}.vts") for k in range(1, 5)] if rec["kind"] == "collection" else None)
    spec = {"atlas": str(ROOT / rec["atlas_file"]), "keypoints": kps, "seed": rec["seed"], "threads": threads}
    started = _utc_now()
    load = list(os.getloadavg())
    got = _child(spec, flag="--evaluate")
    if "error" in got:
        return got
    eh = eval_hash()
    return {**rec, **got, "eval_hash": eh,
            "reevaluated": {"utc": started, "commit": git_commit(), "eval_hash": eh, "load_before": load,
                            "load_after": list(os.getloadavg()), "previous_eval_hash": rec.get("eval_hash"),
                            "previous": rec.get("reevaluated")}}


def _child(spec: dict, flag: str = "--one") -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(spec["threads"]), MKL_NUM_THREADS=str(spec["threads"]))
    p = subprocess.run([sys.executable, __file__, flag, json.dumps(spec)], capture_output=True, text=True,
                       env=env, cwd=ROOT)
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def atlas_path(cell: dict, started: str) -> Path:
    """Where a cell's trained atlas is kept: one file per key and start time (a re-run keeps the older one)."""
    return ATLASES / (cell_key(cell).replace("/", "__") + "__" + started.replace(":", "").replace("-", "") + ".atlas.npz")


def run_cell(cell: dict, *, data: Path, threads: int, overrides: dict) -> dict:
    """Run one cell in a child process and return its full record (key, provenance, metrics)."""
    if cell["kind"] == "collection":
        files = [data / f"{cell['target']}_{k}.obj" for k in range(1, 5)]
        kps = [str(f.with_suffix(".vts")) for f in files]
    else:
        files, kps = [data / f"{cell['target']}.obj"], None
    started = _utc_now()
    overrides = {**VARIANTS.get(cell.get("variant") or "", {}), **overrides}
    spec = {"shapes": [str(f) for f in files], "keypoints": kps, "method": cell["method"], "preset": cell["preset"],
            "seed": cell["seed"], "budget": cell["budget"], "threads": threads, "overrides": overrides,
            "save": str(atlas_path(cell, started))}
    rec = {"key": cell_key(cell), **cell, "overrides": overrides, "commit": git_commit(), "code_hash": code_hash(),
           "eval_hash": eval_hash(), "atlas_file": str(atlas_path(cell, started).relative_to(ROOT)),
           "machine": {**machine(), "threads": threads},
           "started_utc": started,
           "load_before": list(os.getloadavg())}
    t0 = time.perf_counter()
    rec.update(_child(spec))
    rec["wall_seconds"] = round(time.perf_counter() - t0, 1)
    rec["load_after"] = list(os.getloadavg())
    return rec


def append_cell(path: Path, rec: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(rec) + "\n")
        f.flush()
        os.fsync(f.fileno())


# ---- the table -------------------------------------------------------------------------------
def _stats(vals):
    import numpy as np

    vals = [v for v in vals if v is not None]
    if not vals:
        return None
    return float(np.mean(vals)), float(np.std(vals)), len(vals)


def _fmt(s, digits=2) -> str:
    return "–" if s is None else f"{s[0]:.{digits}f} ± {s[1]:.{digits}f}"


def _latest(records: list[dict], current_hash: Optional[str]) -> list[dict]:
    """One record per key: the newest one with the current code hash, else the newest (stale)."""
    by = {}
    for r in records:
        if "error" in r:
            continue
        k = r["key"]
        cur = by.get(k)
        fresh = record_hash(r) == current_hash
        if cur is None or fresh or record_hash(cur) != current_hash:
            by[k] = r
    return list(by.values())


def render(records: list[dict], *, current_hash: Optional[str] = None) -> str:
    """The Table 1 markdown of whatever cells exist (see the module docstring)."""
    cells = _latest(records, current_hash)
    lines = ["# Joint surface atlases: Table 1 on SHREC'07 teddy / ant, cell by cell", "",
             "Generated by `benchmarks/atlas_benchmark.py` from `atlas_cells.jsonl` (one record per finished cell: "
             "commit, atlas code hash, machine, threads, load before/after, seconds). Values ×10⁻², mean ± std over "
             "the seeds present (n = their count). **Eq. 6 Ch.** and **Eq. 13 EMD** are the paper's formulas "
             "(squared distances); **Ch.** and **EMD** are the released-code variants (mean of both directions of "
             "plain nearest-neighbour distances; mean matched plain distance), the ones whose sampling floor is "
             "consistent with the paper's table, so the paper's figures [in brackets] are set beside those. "
             "Normals scaled by α = 0.01. `corr.` = the paper's correspondence L2 (φ_j(ψ_i(p)) against the true "
             "keypoint); `corr. surf.` = the same after snapping to shape j's surface (what `transfer` gives); "
             "`L/R` = fraction of keypoints sent to the wrong side of the symmetry plane (docs/atlas.md); "
             "`corr.²` = the mean *squared* distance of the same points (ours: Sec. 4 prints the plain distance but "
             "calls it the L2 loss, a name also used for the squared error; the paper's figure is set beside both "
             "readings, and a column measured only on later cells shows its own count). **Ch. unif.** and **EMD unif.** "
             "(ours) are Ch. and EMD on reconstructed points that are uniform in area on the reconstructed surface "
             "(20 × 2000 points drawn through P, resampled by their estimated surface density; docs/atlas.md): "
             "through P the points' density is P's over φ's area element, and EMD charges a non-uniform density "
             "however well the surface fits, so these columns tell the fit from the density. The floor "
             "row is two independent samples of the input surface: differences below it are not resolved. "
             "Every method of a table has the same training budget (wall-clock, stated in its heading); "
             "evaluation runs outside it. Single-shape rows are on SHREC shapes, so the paper's single-shape "
             "figures (other shapes) are never set beside them; collection rows carry the paper's SHREC figures.",
             ""]
    if not all(is_current(r, current_hash) for r in cells):
        lines += [EARLIER_CODE, ""]
    groups = sorted({(r["kind"], r["target"] if r["kind"] == "single" else r["target"], r["budget"]) for r in cells},
                    key=lambda g: (g[0] != "collection", g[1], -g[2]))
    for kind, target, budget in groups:
        sel = [r for r in cells if (r["kind"], r["target"], r["budget"]) == (kind, target, budget)]
        loads = [x for r in sel for x in (r.get("load_before", [None])[0], r.get("load_after", [None])[0])
                 if x is not None]
        threads = sorted({r.get("machine", {}).get("threads") for r in sel})
        cpus = sorted({r.get("machine", {}).get("cpu") or "?" for r in sel})
        short = " (SHORT budget: not the 30-minute target)" if kind == "collection" and budget < 1800 else ""
        lines += [f"## {kind}: {target}, {budget:g} s per cell{short}", "",
                  f"load average (1 min) {min(loads):.1f}-{max(loads):.1f} over these cells; torch threads "
                  f"{threads}; {', '.join(cpus)}" if loads else "", ""]
        paper = kind == "collection"
        head = ["row", "preset", "n", "Eq. 6 Ch.", "Eq. 13 EMD", "Ch.", "EMD", "Ch. unif.", "EMD unif.",
                "normal Ch.", "normal EMD"]
        if kind == "collection":
            head += ["corr.", "corr. surf.", "L/R", "corr.²"]
        head += ["steps", "train s", "stale"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        by_row = {}
        for r in sel:
            current = is_current(r, current_hash)
            by_row.setdefault((r["method"], row_label(r, current), current), []).append(r)
        rows = sorted(by_row, key=lambda mp: (not mp[2], list(PAPER).index(mp[0]) if mp[0] in PAPER else 99, mp[1]))
        for method, preset, current in rows:
            rs = by_row[(method, preset, current)]
            p = PAPER.get(method, (method,) + (None,) * 5)
            pk = dict(zip(PAPER_KEYS, p[1:]))

            def cell(k, d=2, paper_key=None):
                s = _stats([r.get(k) for r in rs])
                txt = _fmt(s, d)
                if s is not None and s[2] < len(rs):
                    txt += f" (n = {s[2]})"
                pkey = paper_key or k
                if paper and pkey in pk and pk[pkey] is not None and s is not None:
                    txt += f" [{pk[pkey]}]"
                return txt

            vals = [f"{p[0]} `{method}`", preset, str(len(rs)), cell("chamfer_squared"), cell("emd_squared"),
                    cell("chamfer"), cell("emd"), cell("chamfer_uniform", paper_key="chamfer"),
                    cell("emd_uniform", paper_key="emd"), cell("normal_chamfer"), cell("normal_emd")]
            if kind == "collection":
                vals += [cell("correspondence_l2"), cell("correspondence_l2_surface"), cell("lr_swap_fraction"),
                         cell("correspondence_l2_squared", paper_key="correspondence_l2")]
            stale = 0 if current else len(rs)
            vals += [_fmt(_stats([r.get("steps") for r in rs]), 0), _fmt(_stats([r.get("train_seconds") for r in rs]), 0),
                     str(stale)]
            lines.append("| " + " | ".join(vals) + " |")
        fl = {k: _stats([r.get("floor", {}).get(k) for r in sel]) for k in ("chamfer_squared", "emd_squared",
                                                                             "chamfer", "emd", "normal_chamfer",
                                                                             "normal_emd")}
        vals = ["floor (two samples of the input)", "", str(len(sel))] + [_fmt(fl[k]) for k in
                                                                          ("chamfer_squared", "emd_squared", "chamfer",
                                                                           "emd", "chamfer", "emd", "normal_chamfer",
                                                                           "normal_emd")]
        vals += ["–"] * (4 if kind == "collection" else 0) + ["", "", ""]
        lines += ["| " + " | ".join(vals) + " |", ""]
        slow = slow_cells([by_row[k] for k in rows])
        if slow:
            lines += slow + [""]
        if kind == "collection":
            lines += targets(sel, fl, current_hash=current_hash) + [""]
    return "\n".join(lines) + "\n"


def slow_cells(rows: list[list[dict]], *, ratio: float = 1.4) -> list[str]:
    """Lines naming the cells that took over ``ratio`` times their row's median seconds per step.

    The budget is wall-clock, so a cell on a slower machine (or beside other work) trains fewer steps than
    the other seeds of its row; ``rows``: the records of each row of one table (rows of one cell are skipped).
    """
    import numpy as np

    out = []
    for rs in rows:
        sps = [(r, r.get("seconds_per_step")) for r in rs if r.get("seconds_per_step")]
        if len(sps) < 2:
            continue
        med = float(np.median([v for _, v in sps]))
        for r, v in sps:
            if v > ratio * med:
                out.append(f"- Slow cell: `{r['method']}`/{preset_label(r)} seed {r['seed']} took {v:.3f} s per step "
                           f"against its row's median {med:.3f} ({r.get('steps')} steps, started "
                           f"{r.get('started_utc', '?')}): the same wall-clock budget bought "
                           f"{100 * med / v:.0f} % of the row's steps.")
    return out


def targets(sel: list[dict], floor: dict, *, current_hash: Optional[str] = None) -> list[str]:
    """Issue 17's targets for one collection table, each with how far it is missed.

    Rows of cells measured on other code than ``current_hash`` are labelled "(earlier code)" and
    compared with the `atlasnet-1` cells of the same kind."""
    out = ["Targets (issue 17): correspondence ≤ 2.6; Chamfer and EMD (released-code variants, the ones the paper's "
           "figures match) no more than 10 % of (paper − floor) above the paper's figure; the full method better "
           "than `atlasnet-1` on correspondence at this budget."]
    best, current_of = {}, {}
    for r in sel:
        current = is_current(r, current_hash)
        label = row_label(r, current)
        best.setdefault((r["method"], label), []).append(r)
        current_of[label] = current
    for (method, preset), rs in best.items():
        if method != "full":
            continue
        c = _stats([r.get("correspondence_l2") for r in rs])
        if c:
            out.append(f"- `full`/{preset}: correspondence {c[0]:.2f} → "
                       + ("met" if c[0] <= 2.6 else f"missed by {c[0] - 2.6:.2f}"))
        for k, paper in (("chamfer", 2.3), ("emd", 5.9)):
            f = floor.get(k)
            for key, how in ((k, ""), (f"{k}_uniform", ", on area-uniform samples (ours)")):
                s = _stats([r.get(key) for r in rs])
                if s and f:
                    lim = paper + 0.1 * abs(paper - f[0])
                    n_of = f" (n = {s[2]})" if s[2] < len(rs) else ""
                    out.append(f"- `full`/{preset}{how}: {k} {s[0]:.2f}{n_of} (limit {lim:.2f}) → "
                               + ("met" if s[0] <= lim else f"missed by {s[0] - lim:.2f}"))
        an = _stats([r.get("correspondence_l2")
                     for r in best.get(("atlasnet-1", row_label({"preset": "fast"}, current_of[preset])), [])])
        if c and an:
            out.append(f"- `full`/{preset} vs `atlasnet-1`: {c[0]:.2f} vs {an[0]:.2f} → "
                       + ("better" if c[0] < an[0] else f"worse by {c[0] - an[0]:.2f}"))
        c2 = _stats([r.get("correspondence_l2_squared") for r in rs])
        if c2:
            out.append(f"- `full`/{preset}, read as the mean squared distance (n = {c2[2]}): {c2[0]:.2f} → "
                       + ("met" if c2[0] <= 2.6 else f"missed by {c2[0] - 2.6:.2f}"))
    for label in (row_label({"preset": "fast"}, c) for c in (True, False)):
        an2 = _stats([r.get("correspondence_l2_squared") for r in best.get(("atlasnet-1", label), [])])
        if an2:
            plain = _stats([r.get("correspondence_l2") for r in best[("atlasnet-1", label)]])
            out.append(f"- `atlasnet-1`/{label} read as the mean squared distance (n = {an2[2]}): {an2[0]:.2f} "
                       f"against the paper's 2.6 ± 0.8 for it (plain: {plain[0]:.2f})")
    return out


# ---- main ------------------------------------------------------------------------------------
def _deadline(text: Optional[str]) -> Optional[float]:
    """``HH:MM`` UTC (today, or tomorrow if already past) → a time.time() value."""
    if not text:
        return None
    now = _dt.datetime.now(_dt.timezone.utc)
    hh, mm = (int(x) for x in text.split(":"))
    t = now.replace(hour=hh, minute=mm, second=0, microsecond=0)
    if t < now - _dt.timedelta(hours=12):
        t += _dt.timedelta(days=1)
    return t.timestamp()


def _complete(todo: list[dict], args, h: str, stop_at: Optional[float], table: Path, overrides: dict,
              limit: Optional[int]) -> int:
    """Bring finished cells up to the current evaluation, at most ``limit`` of them.

    First every kept atlas whose record lacks a metric added since is evaluated again (a few
    minutes each); then, with ``--fill``, the cells whose atlas was not kept are trained again (a
    new measurement that replaces the old one in the table; the old record stays in the file).
    Returns how many cells were re-evaluated or re-run (or would be, with ``--dry-run``).
    """
    n = 0
    latest = {r["key"]: r for r in _latest(read_cells(args.cells), h)}
    for fill in (False, True):
        if fill and not args.fill:
            break
        for c in todo:
            if limit is not None and n >= limit:
                return n
            rec = latest.get(cell_key(c))
            if rec is None or record_hash(rec) != h or not incomplete(rec):
                continue
            kept = bool(rec.get("atlas_file")) and (ROOT / rec["atlas_file"]).is_file()
            if kept == fill:
                continue
            need = (c["budget"] if fill else 0) + (240 if c["kind"] == "collection" else 60)
            if stop_at is not None and time.time() + need > stop_at:
                print(f"skip completing {cell_key(c)}: needs ~{need:.0f} s, past the deadline", flush=True)
                continue
            what = "re-run (--fill)" if fill else "re-evaluate"
            if args.dry_run:
                print(f"would {what} {cell_key(c)}")
                n += 1
                continue
            print(f"{what} {cell_key(c)}: its record lacks {[k for k in METRICS if k not in rec]} …", flush=True)
            new = (run_cell(c, data=args.data, threads=args.threads, overrides=overrides) if fill
                   else reevaluate_cell(rec, data=args.data, threads=args.threads))
            if "error" in new and not fill:
                print(f"  failed: {new['error']} (the record stays as it was)", flush=True)
                continue
            append_cell(args.cells, new)
            if "error" not in new:
                latest[new["key"]] = new
            n += 1
            table.write_text(render(read_cells(args.cells), current_hash=h))
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--evaluate", help=argparse.SUPPRESS)
    ap.add_argument("--data", type=Path, default=DATA, help="folder with the SHREC'07 {name}_{k}.obj/.vts files")
    ap.add_argument("--cells", type=Path, default=RESULTS / "atlas_cells.jsonl")
    ap.add_argument("--table", type=Path, default=None, help="markdown output (default: beside --cells, .md)")
    ap.add_argument("--budget-collection", type=float, default=1800.0)
    ap.add_argument("--budget-single", type=float, default=600.0)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    ap.add_argument("--collections", nargs="+", default=list(COLLECTIONS))
    ap.add_argument("--only", nargs="+", default=None, metavar="METHOD", help="only cells of these methods")
    ap.add_argument("--presets", nargs="+", default=None, metavar="PRESET",
                    help="only cells of these presets (a variant as PRESET+VARIANT, e.g. fast+eq6)")
    ap.add_argument("--kinds", nargs="+", default=["collection", "single"], choices=["collection", "single"])
    ap.add_argument("--override", default="{}", help="JSON AtlasConfig overrides for every cell (recorded)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--limit", type=int, default=None, help="run at most this many cells")
    ap.add_argument("--deadline", default=None, help="HH:MM UTC: start no cell that could not finish by then")
    ap.add_argument("--force", action="store_true", help="run cells even when done with the current code")
    ap.add_argument("--fill", action="store_true",
                    help="after the new cells, re-run finished cells whose record lacks a metric added since and "
                         "whose atlas was not kept (kept atlases are always re-evaluated instead)")
    ap.add_argument("--render", action="store_true", help="only render the table from the cells file")
    ap.add_argument("--dry-run", action="store_true", help="print the cells that would run")
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(json.loads(args.one))))
        return 0
    if args.evaluate:
        print(json.dumps(evaluate_kept(json.loads(args.evaluate))))
        return 0
    table = args.table or args.cells.with_suffix(".md")
    h = code_hash()
    todo = [c for c in plan(budget_collection=args.budget_collection, budget_single=args.budget_single,
                            seeds=args.seeds, collections=args.collections)
            if c["kind"] in args.kinds and (args.only is None or c["method"] in args.only)
            and (args.presets is None or preset_label(c) in args.presets)]
    overrides = json.loads(args.override)
    stop_at = _deadline(args.deadline)
    ran = 0
    if not args.render:
        for c in todo:
            done = done_keys(read_cells(args.cells), h)
            if cell_key(c) in done and not args.force:
                print(f"skip {cell_key(c)} (done with code {h})", flush=True)
                continue
            if args.limit is not None and ran >= args.limit:
                break
            # a cell needs its budget plus set-up and evaluation (about 2 min for a collection)
            need = c["budget"] + (150 if c["kind"] == "collection" else 60)
            if stop_at is not None and time.time() + need > stop_at:
                print(f"stop: {cell_key(c)} needs ~{need:.0f} s, past the deadline", flush=True)
                break
            if args.dry_run:
                print(f"would run {cell_key(c)}")
                ran += 1
                continue
            print(f"run {cell_key(c)} …", flush=True)
            rec = run_cell(c, data=args.data, threads=args.threads, overrides=overrides)
            append_cell(args.cells, rec)
            ran += 1
            print(f"  {rec.get('error') or {k: rec.get(k) for k in ('chamfer', 'emd', 'correspondence_l2', 'train_seconds')}}",
                  flush=True)
            table.write_text(render(read_cells(args.cells), current_hash=h))
        left = None if args.limit is None else max(args.limit - ran, 0)
        ran += _complete(todo, args, h, stop_at, table, overrides, left)
    if args.dry_run:
        print(f"would run or re-evaluate {ran} cell(s); {table} left as it is")
        return 0
    table.parent.mkdir(parents=True, exist_ok=True)
    table.write_text(render(read_cells(args.cells), current_hash=h))
    print(f"wrote {table} ({ran} cell(s) run or re-evaluated)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
