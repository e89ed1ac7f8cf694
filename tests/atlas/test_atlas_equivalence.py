"""Equivalent atlas code (benchmarks/atlas_equivalence.py): the check, and the runner's use of its records."""
import json
import sys
from pathlib import Path

import pytest

from meshes import sphere, write_obj

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from benchmarks import atlas_equivalence as eqv  # noqa: E402
from benchmarks import atlas_provenance as prov  # noqa: E402
from benchmarks import atlas_table as tab  # noqa: E402

K1 = {"kind": "collection", "target": "teddy", "method": "full", "preset": "fast", "variant": "", "overrides": {}}
K2 = {**K1, "target": "ant"}


def _eq(a, b, kinds, equal=True, new=()):
    """An equivalence record as the check writes it (``equal=False``: the kinds compared, none equal)."""
    runs = [{"cell_kind": prov.cell_kind(k), "equal": equal} for k in kinds]
    runs += [{"cell_kind": prov.cell_kind(k), "equal": True, "new_kind": True} for k in new]
    return {"from": a, "to": b, "equal": equal, "runs": runs,
            "kinds_equivalent": [prov.cell_kind(k) for k in kinds] if equal else []}


def _write(path, recs):
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))


def test_equivalence_is_symmetric_and_transitive_per_kind_and_only_over_equal_records(tmp_path):
    f = tmp_path / "eq.jsonl"
    k1 = prov.cell_kind(K1)
    _write(f, [_eq("A", "B", [K1]), _eq("C", "B", [K1, K2]), _eq("C", "D", [K1], equal=False)])
    assert prov.same_atlas_code("A", "C", k1, f) and prov.same_atlas_code("C", "A", k1, f)
    assert not prov.same_atlas_code("A", "D", k1, f) and not prov.same_atlas_code("D", "C", k1, f)
    assert prov.equivalent_hashes("A", k1, f) == {"A", "B", "C"}
    # the ant cells were compared only between B and C: a check of the teddies says nothing of them
    k2 = prov.cell_kind(K2)
    assert prov.same_atlas_code("B", "C", k2, f) and not prov.same_atlas_code("A", "C", k2, f)
    assert prov.same_atlas_code("X", "X", k1, tmp_path / "missing.jsonl") and not prov.same_atlas_code(None, "A", k1, f)


def test_a_method_new_in_two_checks_does_not_join_them_and_a_broken_line_is_skipped(tmp_path):
    f = tmp_path / "eq.jsonl"
    dsr = {**K1, "method": "dsr-10"}
    _write(f, [_eq("A", "B", [K1], new=[dsr]), _eq("A", "C", [K1], new=[dsr])])
    with open(f, "a") as fh:  # a writer killed mid-line, a hand edit, a record of another shape
        fh.write('null\n[1]\n{"from": "A", "to": "E", "kinds_equivalent": null}\n{"commit": 5, "kinds_equivalent": []}\n'
                 '{"from": "A", "to": "E", "equ')
    assert prov.same_atlas_code("B", "C", prov.cell_kind(K1), f)
    assert not prov.same_atlas_code("B", "C", prov.cell_kind(dsr), f)


def test_cells_of_an_equivalent_hash_stay_current_for_the_runner_and_the_table(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("atlas_benchmark", ROOT / "benchmarks" / "atlas_benchmark.py")
    b = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(b)
    rec = {"key": "collection/teddy/full/fast/1800s/seed0", **K1, "code_hash": "OLD"}  # no commit: stored hash
    f = tmp_path / "eq.jsonl"
    monkeypatch.setattr(prov, "EQUIVALENCES", f)
    assert b.done_keys([rec], "NEW") == set() and not prov.is_current(rec, "NEW")
    _write(f, [_eq("OLD", "NEW", [K1], equal=False)])
    assert b.done_keys([rec], "NEW") == set()
    _write(f, [_eq("OLD", "NEW", [K2])])  # another kind's equivalence
    assert b.done_keys([rec], "NEW") == set()
    _write(f, [_eq("OLD", "NEW", [K1])])
    assert b.done_keys([rec], "NEW") == {rec["key"]} and prov.is_current(rec, "NEW")
    newer = {**rec, "code_hash": "OTHER"}  # the newest record is of other code: the equivalent one is shown
    assert tab._latest([rec, newer], "NEW") == [rec]


def test_a_record_reads_both_hashes_back_from_its_commits(tmp_path):
    import subprocess

    log = subprocess.run(["git", "-C", str(ROOT), "log", "--format=%H", "-n", "200", "--", "src/neuralatlas/atlas"],
                         capture_output=True, text=True).stdout.split()
    by_hash = {}
    for c in log:
        by_hash.setdefault(prov.code_hash(commit=c), c)
        if len(by_hash) == 2:
            break
    if len(by_hash) < 2:
        pytest.skip("no two commits of different atlas code in this checkout's history")
    (h1, c1), (h2, c2) = by_hash.items()
    f = tmp_path / "eq.jsonl"
    _write(f, [{**_eq("stale-stored", "also-stale", [K1]), "base_commit": c1, "commit": c2}])
    k = prov.cell_kind(K1)
    assert prov.same_atlas_code(h1, h2, k, f)  # the commits' hashes count, not the stored ones
    assert not prov.same_atlas_code("stale-stored", "also-stale", k, f)


@pytest.fixture
def blobs(tmp_path):
    """A tiny SHREC-like data folder: blob_1..4 (spheres stretched apart), the inputs of one collection."""
    V, F = sphere(1)
    for k in range(1, 5):
        write_obj(tmp_path / f"blob_{k}.obj", V * [1 + 0.1 * k, 1, 1], F)
    return tmp_path


def _fake(results):
    """A ``_child`` that answers from ``results[side]`` (side: "base" or "new", told by the source path)."""
    def child(spec):
        return results["base" if Path(spec["src"]).parent.name == "base" else "new"]
    return child


GOOD = {"parameters": "p", "losses": "l", "steps": 2, "budgeted_parameters": "q", "budgeted_steps": 40,
        "budgeted_losses": "m", "evaluation": "e", "round_trip": True, "seconds_per_step": 0.1, "module": "m"}
BLOB = {"kind": "collection", "target": "blob", "method": "phi", "preset": "fast", "variant": "", "overrides": {}}


@pytest.mark.parametrize("new, equal", [
    (GOOD, True),
    ({**GOOD, "parameters": "p2"}, False),
    ({**GOOD, "budgeted_steps": 41}, False),       # the budgeted path planned other steps
    ({**GOOD, "evaluation": "e2"}, False),         # the evaluation of the same atlas differs
    ({**GOOD, "round_trip": False}, False),
    ({**GOOD, "seconds_per_step": 0.2}, False),    # twice as slow: budgeted cells would train fewer steps
    ({"error": "RuntimeError: boom"}, False),
])
def test_the_verdict_of_a_check(new, equal, blobs, tmp_path, monkeypatch):
    monkeypatch.setattr(eqv, "_child", _fake({"base": GOOD, "new": new}))
    out = tmp_path / "eq.jsonl"
    rec = eqv.check("HEAD", steps=2, data=blobs, kinds=[BLOB], out=out, progress=lambda s: None)
    assert rec["equal"] is equal and json.loads(out.read_text().splitlines()[-1])["equal"] is equal


@pytest.mark.parametrize("base, new, verdict", [
    ({"error": "NeuralAtlasError: unknown atlas method 'x'; choose one of full"}, GOOD, "new"),
    ({"error": "NeuralAtlasError: unknown preset 'y'; choose one of fast"}, GOOD, "new"),
    ({"error": "NeuralAtlasError: unknown atlas options: dsr"}, GOOD, "new"),
    ({"error": "RuntimeError: boom"}, GOOD, "different"),
    (GOOD, {"error": "NeuralAtlasError: unknown atlas method 'phi'"}, "different"),  # HEAD removed the method
])
def test_new_kinds_and_errors(base, new, verdict, blobs, tmp_path, monkeypatch):
    monkeypatch.setattr(eqv, "_child", _fake({"base": base, "new": new}))
    rec = eqv.check("HEAD", steps=2, data=blobs, kinds=[BLOB], out=tmp_path / "eq.jsonl", progress=lambda s: None)
    run = rec["runs"][0]
    assert bool(run.get("new_kind")) == (verdict == "new") and run["equal"] == (verdict == "new")
    assert rec["kinds_equivalent"] == []  # a new kind has nothing to carry over


def test_one_grossly_slower_kind_is_left_out_and_the_others_stay(blobs, tmp_path, monkeypatch):
    kinds = [BLOB, {**BLOB, "method": "atlasnet-1"}, {**BLOB, "method": "phi-n"}]
    seen = []

    def child(spec):
        seen.append(spec["method"])
        slow = spec["method"] == "atlasnet-1" and Path(spec["src"]).parent.name == "new"
        return {**GOOD, "seconds_per_step": 0.3 if slow else 0.1}

    monkeypatch.setattr(eqv, "_child", child)
    out = tmp_path / "eq.jsonl"
    out.write_text('{"torn": ')  # a line a killed writer left: the record must start a line of its own
    rec = eqv.check("HEAD", steps=2, data=blobs, kinds=kinds, out=out, progress=lambda s: None)
    assert not rec["equal"] and len(rec["kinds_equivalent"]) == 2
    assert prov.cell_kind(kinds[1]) not in rec["kinds_equivalent"]
    assert json.loads(out.read_text().splitlines()[-1])["kinds_equivalent"] == rec["kinds_equivalent"]


def test_the_kinds_of_the_real_cells_are_the_kinds_the_check_plans():
    """What the runner records (run_cell: the variant's overrides) is what the check compares (cell_overrides)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("atlas_benchmark", ROOT / "benchmarks" / "atlas_benchmark.py")
    b = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(b)
    planned = {prov.cell_kind({**c, "overrides": b.cell_overrides(c)})
               for c in b.plan(budget_collection=1, budget_single=1, seeds=[0])}
    recs = [r for r in b.read_cells(ROOT / "benchmarks" / "results" / "atlas_cells.jsonl")
            if "error" not in r and not r.get("overrides", {}).keys() - {"chamfer"}]
    assert recs and any(r.get("variant") for r in recs)
    missing = {prov.cell_kind(r) for r in recs if r["budget"] in (600.0, 1800.0)} - planned
    assert not missing, missing


def test_the_check_finds_a_commit_equivalent_to_itself(blobs, tmp_path, monkeypatch):
    # one kind's 2-step timing is noise (its own ratio went past SLOWER_ONE beside `make demo`); the verdict tests
    # gate both limits
    monkeypatch.setattr(eqv, "SLOWER", float("inf"))
    monkeypatch.setattr(eqv, "SLOWER_ONE", float("inf"))
    out = tmp_path / "eq.jsonl"
    rec = eqv.check("HEAD", steps=2, data=blobs, kinds=[{**BLOB, "overrides": eqv.SMALL}], out=out,
                    progress=lambda s: None)
    run = rec["runs"][0]
    assert run["equal"] and rec["equal"], run
    for side in ("base", "new"):  # each side imported its own extracted copy, not the checkout's
        assert Path(run[side]["module"]).parents[2].name == side
        assert str(ROOT / "src") not in run[side]["module"]
    assert run["new"]["steps"] == 2 and run["new"]["budgeted_steps"] > 50  # past the 50 calibration steps
    assert run["new"]["round_trip"] and "evaluation" in run["new"]


def test_the_digest_sees_one_changed_step(blobs):
    import torch

    import neuralatlas

    spec = {"shapes": [str(blobs / f"blob_{k}.obj") for k in range(1, 5)], "method": "phi", "preset": "fast",
            "steps": 2, "seed": 0, "overrides": {"points": 100, "components": 50, "hidden": 16, "layers": 2},
            "src": str(Path(neuralatlas.__file__).resolve().parents[1])}
    threads = torch.get_num_threads()
    try:
        a, b = eqv.run_digest(spec), eqv.run_digest(spec)
        c = eqv.run_digest({**spec, "overrides": {**spec["overrides"], "lr": 5.001e-3}})
    finally:
        torch.set_num_threads(threads)
    for k in eqv.COMPARED:
        assert a[k] == b[k]  # bit-reproducible, the budgeted run too
    assert c["parameters"] != a["parameters"]  # a change of the fourth digit of the step size shows
    assert c["budgeted_parameters"] != a["budgeted_parameters"]
