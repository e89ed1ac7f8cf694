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

``--override JSON`` trains the selected cells with more AtlasConfig overrides: a key and a row of their own
(``fast set k=v``, :func:`~benchmarks.atlas_table.preset_label`), checked before any cell runs
(:func:`check_overrides`). A cell counts as done only with the overrides it would train with now
(:func:`is_done`).

The code a cell measured and the machine are read by ``benchmarks/atlas_provenance.py``, the table is
written by ``benchmarks/atlas_table.py``. Every finished cell is appended to
``benchmarks/results/atlas_cells.jsonl`` with the git
commit, a SHA-256 of the atlas package's sources (``code_hash``), the machine (CPU model,
cores, torch version and threads), the load average before and after, the training and
wall seconds and all metrics. A cell already in the file with the current code hash (of
the modules that determine the trained atlas, :data:`MEASURED`; for a record made at a clean
commit, recomputed from that commit's sources; or with a hash that ``atlas_equivalence.py`` showed to
train the same atlases in cells of its kind, :func:`~benchmarks.atlas_provenance.record_is_of`) is skipped; when those sources changed, it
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
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterable, Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.atlas_provenance import _utc_now, code_hash, eval_hash, git_commit, machine  # noqa: E402
from benchmarks.atlas_table import (PAPER, VARIANTS, _latest, cell_overrides, is_fresh, preset_label,  # noqa: E402,F401
                                    render)
from neuralatlas.atlas.evaluate import UNIFORM_KEYS  # noqa: E402

#: AtlasConfig fields the runner sets itself (a cell's preset, method and budget; the seed is fit_atlas's)
RESERVED = ("name", "method", "budget_s", "steps")

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "shrec07"   # default of --data: the shared data beside the checkout
RESULTS = ROOT / "benchmarks" / "results"

METRICS = ("chamfer_squared", "emd_squared", "chamfer", "emd", "normal_chamfer", "normal_emd",
           "correspondence_l2", "correspondence_l2_surface", "lr_swap_fraction",
           "correspondence_l2_squared", "correspondence_l2_surface_squared",
           *(f"{k}_uniform" for k in UNIFORM_KEYS))
#: where each cell's trained atlas is kept (git-ignored; not needed to render the table)
ATLASES = ROOT / "benchmarks" / "cache" / "atlas_cells"
COLLECTIONS = ("teddy", "ant")


# ---- cells ------------------------------------------------------------------------------------
#: named changes of a preset measured as rows of their own (``preset+variant`` in keys and tables)
# VARIANTS (named variants of a preset, ``fast+eq6``) and cell_overrides live in atlas_table: the table
# needs them to tell a record of a row's current overrides from one of its earlier overrides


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
    """The keys of the records finished on the code of ``current_hash`` (or code shown equivalent for them) and
    with the overrides their row stands for now (:func:`~benchmarks.atlas_table.is_fresh`)."""
    return {r["key"] for r in records if "error" not in r and is_fresh(r, current_hash)}


def is_done(records: list[dict], cell: dict, current_hash: str) -> bool:
    """Whether ``cell`` has a finished record on the current code *and* with the overrides it would train with
    now (a record of its key is of its variant and ``extra_overrides``): a changed :data:`VARIANTS` entry
    runs the variant's cells again, like a change of the code they measure."""
    return cell_key(cell) in done_keys(records, current_hash)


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
    name = re.sub(r"[^A-Za-z0-9._+=,-]", "_", cell_key(cell).replace("/", "__"))
    return ATLASES / (name + "__" + started.replace(":", "").replace("-", "") + ".atlas.npz")


def run_cell(cell: dict, *, data: Path, threads: int, overrides: dict) -> dict:
    """Run one cell in a child process and return its full record (key, provenance, metrics)."""
    if cell["kind"] == "collection":
        files = [data / f"{cell['target']}_{k}.obj" for k in range(1, 5)]
        kps = [str(f.with_suffix(".vts")) for f in files]
    else:
        files, kps = [data / f"{cell['target']}.obj"], None
    started = _utc_now()
    overrides = cell_overrides(cell, overrides)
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


# ---- main ------------------------------------------------------------------------------------
def check_overrides(overrides, cells: list[dict]) -> dict:
    """``overrides`` if every planned cell can be configured with them, else ValueError (one line).

    They must be a JSON object of :class:`~neuralatlas.atlas.AtlasConfig` fields other than :data:`RESERVED`,
    each value of its field's type (an int where a float goes), and every cell's
    ``atlas_config(preset, method, budget_s=…, **cell_overrides(cell, overrides))`` must build.
    """
    import dataclasses

    from neuralatlas.atlas import AtlasConfig, atlas_config
    from neuralatlas.errors import NeuralAtlasError

    if not isinstance(overrides, dict):
        raise ValueError("not a JSON object")
    fields = {f.name: f for f in dataclasses.fields(AtlasConfig)}
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"{', '.join(unknown)} {'is not an AtlasConfig field' if len(unknown) == 1 else 'are not AtlasConfig fields'}")
    reserved = sorted(set(overrides) & set(RESERVED))
    if reserved:
        raise ValueError(f"{', '.join(reserved)}: set by the runner (--presets, --only, --budget-collection/-single)")
    for k, v in overrides.items():
        d = fields[k].default
        if d is None or d is dataclasses.MISSING:
            ok = v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
        elif isinstance(d, bool):
            ok = isinstance(v, bool)
        elif isinstance(d, float):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        else:
            ok = type(v) is type(d)
        if not ok:
            raise ValueError(f"{k}={json.dumps(v)}: expected a value like {json.dumps(d)}")
    for c in cells:
        try:
            atlas_config(c["preset"], c["method"], budget_s=c["budget"], **cell_overrides(c, overrides))
        except (NeuralAtlasError, TypeError, ValueError) as e:
            raise ValueError(f"{cell_key(c)}: {e}") from None
    return overrides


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
            if rec is None or not is_fresh(rec, h) or not incomplete(rec):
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
    ap.add_argument("--override", default="{}",
                    help="JSON AtlasConfig overrides for every cell (recorded); such cells are a row and a key of "
                         "their own ('fast set k=v'), never seeds of the preset's row")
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
    try:
        overrides = check_overrides(json.loads(args.override), todo)
    except ValueError as e:  # (json.JSONDecodeError is one)
        ap.error(f"--override {args.override!r}: {e}")
    if overrides:  # a row and a key of their own (atlas_table.preset_label), never a seed of the preset's row
        todo = [{**c, "extra_overrides": overrides} for c in todo]
    stop_at = _deadline(args.deadline)
    ran = 0
    if not args.render:
        for c in todo:
            if is_done(read_cells(args.cells), c, h) and not args.force:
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
