"""The resumable Table 1 runner (benchmarks/atlas_benchmark.py): skips finished cells, renders partial files."""
import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


sys.path.insert(0, str(ROOT))
from benchmarks import atlas_provenance as prov  # noqa: E402
from benchmarks import atlas_table as tab  # noqa: E402


def _bench():
    spec = importlib.util.spec_from_file_location("atlas_benchmark", ROOT / "benchmarks" / "atlas_benchmark.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _fake_child(calls):
    def child(spec, flag="--one"):
        calls.append({**spec, "flag": flag})
        s = spec["seed"]
        return {"chamfer": 2.0 + s, "emd": 5.0 + s, "chamfer_squared": 0.1, "emd_squared": 0.3, "normal_chamfer": 0.2,
                "normal_emd": 0.4, "correspondence_l2": 3.0 + s if spec["keypoints"] else None,
                "correspondence_l2_surface": 2.9 + s if spec["keypoints"] else None, "lr_swap_fraction": 0.0,
                "floor": {"chamfer": 1.9, "emd": 4.6, "chamfer_squared": 0.09, "emd_squared": 0.2,
                          "normal_chamfer": 0.1, "normal_emd": 0.2},
                "train_seconds": 1.0, "steps": 10}
    return child


def test_code_hash_of_a_clean_commit_is_the_hash_of_its_files():
    assert prov.code_hash(commit="HEAD") == prov.code_hash() or prov.git_commit().endswith("+dirty")
    assert prov.record_hash({"commit": "x" * 39 + "+dirty", "code_hash": "abc"}) == "abc"


def test_a_record_of_a_commit_not_in_the_repository_keeps_its_stored_hash():
    """A commit that never landed cannot be read back: the record's own code_hash decides, and a
    record of the current code stays current (not re-run because its commit is unknown)."""
    rec = {"commit": "0123456789abcdef" * 2 + "01234567", "code_hash": prov.code_hash()}
    assert not prov._has_commit(rec["commit"])
    assert prov.record_hash(rec) == prov.code_hash()
    assert prov.is_current(rec, prov.code_hash())
    assert not prov.is_current({**rec, "code_hash": "0" * 16}, prov.code_hash())


def test_an_evaluation_change_leaves_the_training_hash_alone(tmp_path):
    """evaluate.py is hashed apart: editing it changes eval_hash only; editing a training module changes code_hash."""
    import shutil

    pkg = tmp_path / "atlas"
    shutil.copytree(prov.PACKAGE, pkg)
    train0, eval0 = prov.code_hash(pkg), prov.eval_hash(pkg)
    assert (train0, eval0) == (prov.code_hash(), prov.eval_hash())
    with open(pkg / "evaluate.py", "a") as f:
        f.write("\nNEW_METRIC = 1\n")
    assert prov.code_hash(pkg) == train0 and prov.eval_hash(pkg) != eval0
    # comments, docstrings and layout do not count; code does
    src = (pkg / "losses.py").read_text()
    (pkg / "losses.py").write_text(src.replace('"""', '"""Reworded. ', 1) + "\n\n# a comment\n")
    assert prov.code_hash(pkg) == train0
    (pkg / "losses.py").write_text(src + "\nNEW_LOSS = 1\n")
    assert prov.code_hash(pkg) != train0


def test_code_tokens_drop_docstrings_and_comments_and_keep_every_other_string():
    a = b'''"""doc"""
import x  # c
def f(a):
    """doc"""
    s = "kept"
    return a + 1
'''
    assert prov.code_tokens(a) == prov.code_tokens(a.replace(b"doc", b"other doc").replace(b"# c", b"# d"))
    assert prov.code_tokens(a) == prov.code_tokens(a.replace(b"    return", b"\n    return"))  # layout
    assert prov.code_tokens(a) != prov.code_tokens(a.replace(b'"kept"', b'"kept2"'))
    assert prov.code_tokens(a) != prov.code_tokens(a.replace(b"a + 1", b"a + 2"))
    broken = b'x = """never closed\n'  # does not tokenize: hashed as it is
    assert prov.code_tokens(broken) == broken


def test_plan_puts_the_first_priority_cells_first():
    b = _bench()
    cells = b.plan(budget_collection=1800, budget_single=600)
    first = [(c["kind"], c["target"], c["method"], c["preset"], c["seed"]) for c in cells[:6]]
    assert first == [("collection", "teddy", "full", "fast", 0), ("collection", "teddy", "atlasnet-1", "fast", 0),
                     ("collection", "teddy", "full", "fast-warm", 0), ("collection", "teddy", "full", "fast", 0),
                     ("collection", "ant", "full", "fast", 0), ("collection", "ant", "atlasnet-1", "fast", 0)]
    # the fourth is the Eq. 6 variant of fast: a row of its own
    assert cells[3].get("variant") == "eq6" and b.cell_key(cells[3]) == "collection/teddy/full/fast+eq6/1800s/seed0"
    assert b.VARIANTS["eq6"] == {"chamfer": "squared"}
    assert len({b.cell_key(c) for c in cells}) == len(cells)
    seeds = [c["seed"] for c in cells if c["kind"] == "collection" and c["method"] == "full"
             and c["preset"] == "fast-warm"]
    assert seeds == [0, 0, 1, 1, 2, 2, 3, 3]


def _isolate(b, tmp_path, monkeypatch):
    """Kept atlases go under tmp_path (the runner stores their paths relative to ROOT)."""
    monkeypatch.setattr(b, "ROOT", tmp_path)
    monkeypatch.setattr(prov, "ROOT", tmp_path)   # git helpers see no repository: records carry no commit
    monkeypatch.setattr(b, "ATLASES", tmp_path / "benchmarks" / "cache" / "atlas_cells")


def _runner(tmp_path, monkeypatch, *select):
    """The runner isolated under tmp_path with a fake child: (module, the child's calls, the cells file, the
    command line's cells/data/collection/kind arguments followed by ``select``)."""
    b = _bench()
    _isolate(b, tmp_path, monkeypatch)
    calls = []
    monkeypatch.setattr(b, "_child", _fake_child(calls))
    cells = tmp_path / "cells.jsonl"
    args = ["--cells", str(cells), "--data", str(tmp_path), "--collections", "teddy", "--kinds", "collection",
            *select]
    return b, calls, cells, args


def test_runner_skips_a_finished_cell_and_renders_a_partial_table(tmp_path, monkeypatch):
    b, calls, cells, args = _runner(tmp_path, monkeypatch, "--seeds", "0", "1", "--only", "full")
    assert b.main(args + ["--limit", "1"]) == 0
    recs = b.read_cells(cells)
    assert len(recs) == 1 and len(calls) == 1
    r = recs[0]
    assert r["key"] == "collection/teddy/full/fast/1800s/seed0"
    for k in ("commit", "code_hash", "machine", "load_before", "load_after", "wall_seconds", "train_seconds"):
        assert k in r
    assert {"cpu", "cores", "torch", "threads"} <= set(r["machine"])
    # the evaluation code's hash is recorded, and the child is told where to keep the trained atlas
    assert r["eval_hash"] == b.eval_hash() and r["eval_hash"] != r["code_hash"]
    assert calls[0]["save"] == str(b.ROOT / r["atlas_file"]) and "seed0__" in calls[0]["save"] and calls[0]["save"].endswith(".atlas.npz")
    # a second invocation skips the finished cell and runs the next one
    assert b.main(args + ["--limit", "1"]) == 0
    recs = b.read_cells(cells)
    assert [x["key"] for x in recs] == ["collection/teddy/full/fast/1800s/seed0",
                                        "collection/teddy/full/fast-warm/1800s/seed0"]
    assert calls[1]["preset"] == "fast-warm" and calls[1]["seed"] == 0 and calls[1]["overrides"] == {}
    # the third is the Eq. 6 variant: its own key, its change of the preset passed to the child and recorded
    assert b.main(args + ["--limit", "1"]) == 0
    recs = b.read_cells(cells)
    assert recs[2]["key"] == "collection/teddy/full/fast+eq6/1800s/seed0" and recs[2]["variant"] == "eq6"
    assert calls[2]["preset"] == "fast" and calls[2]["overrides"] == {"chamfer": "squared"}
    assert recs[2]["overrides"] == {"chamfer": "squared"}
    # a partial (and torn) file renders: mean ± std over the seeds present and their count
    with open(cells, "a") as f:
        f.write(json.dumps({**recs[0], "key": recs[0]["key"].replace("seed0", "seed1"), "seed": 1,
                            "chamfer": 3.0}) + "\n")
        f.write('{"key": "torn')
    md = b.render(b.read_cells(cells), current_hash=b.code_hash())
    row = next(line for line in md.splitlines() if "`full` | fast |" in line)
    cols = [c.strip() for c in row.strip("|").split("|")]
    assert cols[2] == "2" and cols[5] == "2.50 ± 0.50 [2.3]"  # two seeds of Ch.; the paper's figure beside it
    assert "floor (two samples of the input)" in md and "SHORT" not in md
    assert "missed by" in md or "met" in md
    # a metric measured only on a later cell shows its own count; the paper's figure stays beside it
    with open(cells, "a") as f:
        f.write("\n" + json.dumps({**recs[0], "key": recs[0]["key"].replace("seed0", "seed2"), "seed": 2,
                            "correspondence_l2_squared": 0.7}) + "\n")
    md = b.render(b.read_cells(cells), current_hash=b.code_hash())
    row = next(line for line in md.splitlines() if "`full` | fast |" in line)
    cols = [c.strip() for c in row.strip("|").split("|")]
    assert cols[2] == "3" and cols[14] == "0.70 ± 0.00 (n = 1) [0.8]"
    assert "read as the mean squared distance (n = 1): 0.70 → met" in md
    # the area-uniform EMD has its own column and target line (the same limit as the plain EMD)
    with open(cells, "a") as f:
        f.write(json.dumps({**recs[0], "key": recs[0]["key"].replace("seed0", "seed3"), "seed": 3,
                            "emd_uniform": 5.5}) + "\n")
    md = b.render(b.read_cells(cells), current_hash=b.code_hash())
    head = next(line for line in md.splitlines() if line.startswith("| row"))
    row = next(line for line in md.splitlines() if "`full` | fast |" in line)
    hcols = [c.strip() for c in head.strip("|").split("|")]
    cols = [c.strip() for c in row.strip("|").split("|")]
    assert cols[hcols.index("EMD unif.")] == "5.50 ± 0.00 (n = 1) [5.9]"
    assert "`full`/fast, on area-uniform samples (ours): emd 5.50 (n = 1) (limit" in md
    assert "`full` | fast+eq6 | 1 |" in md
    # a code change makes cells stale: they run again
    real = b.code_hash
    monkeypatch.setattr(b, "code_hash", lambda package=prov.PACKAGE, commit=None: real(commit=commit) if commit
                        else "changed")
    n = len(calls)
    assert b.main(args + ["--limit", "1"]) == 0
    assert len(calls) == n + 1 and calls[-1]["preset"] == "fast"
    # cells of the current code and of earlier code are rows of their own, never averaged together
    dirty = "0" * 39 + "+dirty"  # (a dirty commit: the stored hash counts)
    fast = [x for x in b.read_cells(cells) if x["key"].startswith("collection/teddy/full/fast/")]
    mixed = [{**x, "commit": dirty, "code_hash": "old"} for x in fast[1:4]]  # seeds 1-3
    mixed.append({**fast[0], "commit": dirty, "code_hash": "new", "chamfer": 9.0})
    md = b.render(mixed, current_hash="new")
    cur = next(line for line in md.splitlines() if "`full` | fast |" in line)
    assert "| 1 |" in cur and "9.00 ± 0.00" in cur
    assert "`full` | fast (earlier code) | 3 |" in md and "Rows marked *(earlier code)*" in md
    assert "Rows marked" not in b.render(mixed[3:], current_hash="new")
    assert "`full`/fast (earlier code): correspondence" in md and "`full`/fast: correspondence" in md


def test_runner_completes_records_that_lack_a_later_metric(tmp_path, monkeypatch):
    """A record measured before a metric existed is re-evaluated from its kept atlas (training provenance kept),
    or, without a kept atlas, re-run only with --fill."""
    b, calls, cells, args = _runner(tmp_path, monkeypatch, "--seeds", "0", "--only", "atlasnet-1")
    assert b.main(args) == 0 and len(calls) == 1
    old = b.read_cells(cells)[0]
    assert b.incomplete(old)  # the fake evaluation has no squared correspondence
    # no kept atlas: nothing more happens without --fill
    assert b.main(args) == 0 and len(calls) == 1
    # with --fill the cell is trained again
    assert b.main(args + ["--fill"]) == 0 and len(calls) == 2 and calls[-1]["flag"] == "--one"
    # a kept atlas is re-evaluated instead, and the record keeps its training provenance
    rec = {**b.read_cells(cells)[-1], "train_seconds": 1799.0, "steps": 77}
    kept = tmp_path / rec["atlas_file"]  # stored relative to ROOT
    assert not Path(rec["atlas_file"]).is_absolute() and str(kept).startswith(str(b.ATLASES))
    kept.parent.mkdir(parents=True)
    kept.write_bytes(b"x")
    b.append_cell(cells, rec)
    assert b.main(args + ["--dry-run"]) == 0 and len(calls) == 2  # a dry run only lists it
    monkeypatch.setattr(b, "_child", lambda spec, flag="--one": calls.append({**spec, "flag": flag}) or {
        **{k: 1.0 for k in b.METRICS}, "floor": {}, "pairs": [], "eval_seconds": 3.0})
    assert b.main(args) == 0
    assert calls[-1]["flag"] == "--evaluate" and calls[-1]["atlas"] == str(kept)
    assert calls[-1]["keypoints"][0].endswith("teddy_1.vts")
    new = b.read_cells(cells)[-1]
    assert not b.incomplete(new) and new["correspondence_l2_squared"] == 1.0
    assert (new["train_seconds"], new["steps"], new["commit"]) == (1799.0, 77, rec["commit"])
    assert new["reevaluated"]["eval_hash"] == b.eval_hash() and "commit" in new["reevaluated"]
    n = len(calls)
    assert b.main(args) == 0 and len(calls) == n  # complete now: nothing to do
    # a failed re-evaluation appends nothing (the record stays as it was)
    b.append_cell(cells, rec)
    monkeypatch.setattr(b, "_child", lambda spec, flag="--one": calls.append(spec) or {"error": "boom"})
    before = len(b.read_cells(cells))
    assert b.main(args) == 0 and len(b.read_cells(cells)) == before
    # --limit counts the cells run and completed together
    assert b.main(args + ["--limit", "0"]) == 0 and len(calls) == n + 1


def test_a_kept_atlas_evaluates_as_the_trained_one(tmp_path):
    """The runner's re-evaluation of a kept atlas gives the metrics of the atlas it was saved from."""
    import numpy as np

    from neuralatlas.atlas import atlas_config, evaluate_atlas, fit_atlas, shape_from_arrays

    b = _bench()
    u = np.linspace(-1, 1, 9)
    U, V = np.meshgrid(u, u)
    P = np.c_[U.ravel(), V.ravel(), 0.2 * U.ravel() ** 2]
    i, j = np.meshgrid(np.arange(8), np.arange(8))
    a = (j * 9 + i).ravel()
    F = np.r_[np.c_[a, a + 1, a + 10], np.c_[a, a + 10, a + 9]]
    atlas = fit_atlas([shape_from_arrays(V=P, F=F, name="a"), shape_from_arrays(V=P * [1, 0.7, 1], F=F, name="b")],
                      atlas_config("fast", "full", steps=3, points=100, components=50, hidden=16, layers=2,
                                   latent_dim=4, pool=300), seed=0)
    for name in ("a", "b"):
        (tmp_path / f"{name}.txt").write_text("0\n4\n40\n80\n")
    kps = [str(tmp_path / "a.txt"), str(tmp_path / "b.txt")]
    atlas.save(tmp_path / "k.atlas.npz")
    import torch

    threads = torch.get_num_threads()
    try:
        again = b.evaluate_kept({"atlas": str(tmp_path / "k.atlas.npz"), "keypoints": kps, "seed": 0, "threads": 1,
                                "points": 150})
    finally:
        torch.set_num_threads(threads)
    ev = evaluate_atlas(atlas, keypoints=kps, seed=0, points=150)
    for k in b.METRICS:
        assert (again[k] is None and ev[k] is None) or abs(again[k] - ev[k]) <= 1e-6 * max(1.0, abs(ev[k])), k


def test_a_cell_with_far_more_seconds_per_step_than_its_row_is_named_under_the_table():
    rows = [[{"method": "full", "preset": "fast", "seed": k, "seconds_per_step": v, "steps": int(1800 / v),
              "started_utc": f"day{k}"} for k, v in enumerate([0.36, 0.36, 0.36, 0.72])],
            [{"method": "atlasnet-1", "preset": "fast", "seed": 0, "seconds_per_step": 0.9}],     # one cell: no median
            [{"method": "phi", "preset": "fast", "seed": k, "seconds_per_step": v} for k, v in enumerate([0.2, 0.27])]]
    got = tab.slow_cells(rows)
    assert len(got) == 1                      # 0.27 is 1.17 x its row's median 0.235: not slow
    assert "`full`/fast seed 3" in got[0] and "0.720 s per step" in got[0] and "median 0.360" in got[0]
    assert "50 % of the row's steps" in got[0] and "day3" in got[0]
    assert tab.slow_cells(rows, ratio=1.1) == got + [tab.slow_cells([rows[2]], ratio=1.1)[0]]


def test_a_changed_variant_or_an_override_is_a_cell_of_its_own(tmp_path, monkeypatch, capsys):
    """A cell counts as done only with the overrides it would train with now: a changed VARIANTS entry runs
    its cells again, and a runner started with --override trains a row and a key of their own (never a seed of
    the preset's row). A bad --override is a one-line error with exit 2 before any cell runs."""
    import pytest

    b, calls, cells, args = _runner(tmp_path, monkeypatch, "--seeds", "0", "--only", "full", "--presets", "fast+eq6")
    assert b.main(args) == 0 and len(calls) == 1
    assert b.main(args) == 0 and len(calls) == 1  # done: skipped
    monkeypatch.setitem(b.VARIANTS, "eq6", {"chamfer": "squared", "lambda_iso": 1e-5})
    # before it runs again, the old record is a row of its own, never a seed of the changed variant's row
    md = b.render(b.read_cells(cells), current_hash=b.code_hash())
    assert "`full` | fast+eq6 (earlier overrides) | 1 |" in md and "Rows marked *(earlier overrides)*" in md
    assert "`full` | fast+eq6 | " not in md
    assert b.main(args) == 0 and len(calls) == 2  # the variant changed: its cell runs again
    assert calls[-1]["overrides"] == {"chamfer": "squared", "lambda_iso": 1e-5}
    assert b.main(args) == 0 and len(calls) == 2
    # --override: its own key and row; the preset's cell stays done and its row unchanged
    plain = args[:-1] + ["fast"]
    assert b.main(plain) == 0 and len(calls) == 3
    over = plain + ["--override", '{"lambda_iso": 1e-05}']
    assert b.main(over) == 0 and len(calls) == 4 and calls[-1]["overrides"] == {"lambda_iso": 1e-5}
    assert b.main(over) == 0 and b.main(plain) == 0 and len(calls) == 4
    recs = b.read_cells(cells)
    assert recs[-1]["key"] == "collection/teddy/full/fast set lambda_iso=1e-05/1800s/seed0"
    assert recs[-1]["extra_overrides"] == {"lambda_iso": 1e-5}
    name = Path(recs[-1]["atlas_file"]).name  # a file name without spaces or quotes
    assert name.startswith("collection__teddy__full__fast_set_lambda_iso=1e-05__1800s__seed0__"), name
    md = b.render(recs, current_hash=b.code_hash())
    assert "`full` | fast | 1 |" in md and "`full` | fast set lambda_iso=1e-05 | 1 |" in md
    md = b.render(b.read_cells(cells), current_hash=b.code_hash())
    assert "`full` | fast+eq6 | 1 |" in md and "earlier overrides" not in md  # the new record replaced it
    for bad, why in (('{"lambda_isox": 1}', "lambda_isox is not an AtlasConfig field"), ("{bad", "--override"),
                     ("[1]", "not a JSON object"), ('{"budget_s": 5}', "budget_s: set by the runner"),
                     ('{"method": "phi"}', "method: set by the runner"), ('{"points": "x"}', 'points="x": expected'),
                     ('{"normals": 1}', "normals=1: expected"), ('{"domain": "cubes"}', "unknown domain 'cubes'")):
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            b.main(plain + ["--override", bad])
        assert e.value.code == 2 and why in capsys.readouterr().err
    assert len(calls) == 4
