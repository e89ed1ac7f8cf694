"""Trial: one map-table cell with overrides of its preset, appended to map_trials.jsonl (issue 14).

    .venv/bin/python benchmarks/map_preset_trial.py PAIR METHOD --kw '{"refine_fraction": 0.9}'
        [--budget 300] [--note TEXT] [--out benchmarks/results/map_trials.jsonl]

The cell is the table's own (:func:`benchmarks.map_benchmark.run_cell`: the same cached fits, keypoints,
budget and evaluation outside the clock), with ``pair_preset`` given the overrides in this process only,
so the package and the table's cells are untouched. One torch thread. The record has the commit, the
machine, the load before and after, the overrides and the table's metrics, so a trial can be set beside
the table's cell of the same commit.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
import tempfile
from pathlib import Path
from typing import Callable, Optional, Sequence

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

OUT = HERE / "results" / "map_trials.jsonl"
KEEP = ("vm_sd_mean", "vm_sd_median", "vm_sd_p99", "vm_flipped_area", "vm_collapsed_area", "vm_coverage",
        "heldout_keypoint_error_rel", "keypoint_error_rel", "repair", "vertex_start")


def trial_parser(doc: str) -> argparse.ArgumentParser:
    """The options every map probe shares: the pair, ``--budget``, ``--note``, ``--out``."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("pair", choices=["cow_spot", "ant", "teddy"])
    ap.add_argument("--budget", type=float, default=300.0)
    ap.add_argument("--note", default="")
    ap.add_argument("--out", type=Path, default=OUT)
    return ap


def trial_cell(pair: str, method: str = "fast", budget: float = 300.0, *, trial: str, fields: Optional[dict] = None,
               patch: Optional[Callable] = None, log_key: Optional[str] = None, code_paths: Sequence[str] = (),
               out: Path = OUT) -> dict:
    """One map-table cell run as a trial, its record appended to ``out`` and returned.

    The cell is :func:`benchmarks.map_benchmark.run_cell` on the table's cached fits (made first if missing,
    outside the record, in the table's cache), with one torch thread and a cache of its own that links the
    fits and the cut choice (the cell writes its per-face energies into the cache, where the table's
    pictures come from; the linked cut choice is not recomputed). ``patch(src, tgt) -> dict`` changes the
    package in this process before the cell runs; the dict it returns (filled during the run) goes into the
    record, under ``log_key`` or merged (a key the record has already is an error). The record: the trial's
    text, ``fields``, the commit and code tree of the map table's code paths, this harness and ``code_paths``,
    the machine, the load before and after, the iterations, training seconds and the :data:`KEEP` metrics.
    """
    import torch

    torch.set_num_threads(1)
    import benchmarks.map_benchmark as mb
    from benchmarks.common import git_record, load_average, machine_record

    mb.CACHE.mkdir(parents=True, exist_ok=True)
    (src, tgt), _ = mb._fitted(pair, 60.0)
    cache = Path(tempfile.mkdtemp(prefix="map_trial_"))
    for f in [*mb.CACHE.glob("*_src_*.npz"), *mb.CACHE.glob("*_tgt_*.npz"), *mb.CACHE.glob("*_cutchoice_*.json")]:
        (cache / f.name).symlink_to(f)
    mb.CACHE = cache
    log = patch(src, tgt) if patch is not None else {}
    rec = {"trial": trial, "pair": pair, "method": method, "budget_s": budget, **(fields or {}),
           **git_record([*mb.CODE_PATHS, "benchmarks/map_preset_trial.py", *code_paths]), "machine": machine_record(),
           "started_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "load_before": load_average()}
    row = mb.run_cell(pair, method, budget, 60.0)
    rec.update({"iterations": row["iterations"], "train_seconds": row["train_seconds"],
                "metrics": {k: row["metrics"].get(k) for k in KEEP}})
    if log_key:
        rec[log_key] = log
    elif log:
        clash = sorted(set(log) & set(rec))
        if clash:
            raise ValueError(f"the trial's log would overwrite record fields {clash}")
        rec.update(log)
    rec["load_after"] = load_average()
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "a") as f:
        f.write(json.dumps(rec) + "\n")
    return rec


def main(argv=None) -> int:
    ap = trial_parser(__doc__)
    ap.add_argument("method", choices=["fast", "fast-180", "fast-mlp", "paper"])
    ap.add_argument("--kw", default="{}", help="JSON overrides of the pair preset")
    a = ap.parse_args(argv)
    kw = json.loads(a.kw)

    def patch(src, tgt):
        import neuralatlas.maps.surface_to_surface as s2s

        real = s2s.pair_preset
        s2s.pair_preset = lambda name, **o: real(name, **{**o, **kw})
        return {}

    rec = trial_cell(a.pair, a.method, a.budget, out=a.out, fields={"kw": kw}, patch=patch,
                     trial=f"preset overrides on a table cell (issue 14), benchmarks/map_preset_trial.py; {a.note}")
    print(json.dumps({k: rec[k] for k in ("pair", "method", "kw", "iterations", "metrics")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
