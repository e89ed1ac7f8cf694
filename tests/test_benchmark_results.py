"""Results in benchmarks/results/ must describe the code they measure (issue 18), and the harness must work.

A results file written by ``benchmarks.common.Benchmark`` records, per cell, the git
object ids of the code paths its benchmark declares (``code_tree``). The file is
*fresh* when every cell was measured from a clean tree with the same content of those
paths as HEAD has now, or with the same *code digest* (``benchmarks.common.code_digest``: the
definitions under the paths, blind to which file holds each, so a file split by concept keeps
its cells); older files without ``code_tree`` fall back to
``git merge-base --is-ancestor LAST_CODE_COMMIT CELL_COMMIT``. A file that is not
fresh must be listed, with a reason, in benchmarks/results/STALE.json; the listed
files are reported as skipped (``pytest -rs`` prints the reasons).
"""
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT))

from benchmarks.common import Benchmark, TrainingClock, code_digest, code_tree, machine_record, same_code  # noqa: E402


def _git(*args):
    try:
        r = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def _stale_list() -> dict:
    p = RESULTS / "STALE.json"
    return json.loads(p.read_text()) if p.exists() else {}


def _results_files() -> list[str]:
    """Every results table: NAME.json (not the .cells.jsonl stores), and NAME.md without a NAME.json."""
    names = sorted(p.name for p in RESULTS.glob("*.json") if p.name != "STALE.json")
    names += sorted(p.name for p in RESULTS.glob("*.md") if not p.with_suffix(".json").exists())
    return names


def _needs_git():
    if _git("rev-parse", "--is-inside-work-tree") != "true":
        pytest.skip("not a git checkout (or git is not installed): cannot date the results")


def _stale_reasons(doc: dict) -> list[str]:
    """Why a harness results document does not describe HEAD's code ([] when it does)."""
    missing = [k for k in ("benchmark", "code_paths", "caption", "machine", "cells") if k not in doc]
    if missing:
        return [f"not written by benchmarks.common (no {', '.join(missing)})"]
    if not doc["cells"]:
        return ["no cells"]
    now = code_tree(doc["code_paths"])
    shallow = _git("rev-parse", "--is-shallow-repository") == "true"
    last = _git("log", "-1", "--format=%H", "--", *doc["code_paths"])
    out = []
    for c in doc["cells"]:
        for k in ("commit", "machine", "load_before", "load_after", "wall_s", "row"):
            if c.get(k) is None:
                out.append(f"cell {c.get('params')}: no {k}")
        for k in ("cpu_model", "cores", "torch", "torch_threads"):
            if (c.get("machine") or {}).get(k) is None:
                out.append(f"cell {c.get('params')}: machine record without {k}")
        if c.get("dirty"):
            out.append(f"cell {c['params']}: measured with uncommitted changes in {doc['code_paths']}")
        if c.get("code_tree") is not None:
            if same_code(c, {"code_tree": now}, doc["code_paths"]):
                continue
            changed = [p for p in sorted(set(doc["code_paths"]) | set(c["code_tree"]))
                       if c["code_tree"].get(p) != now.get(p)]
            out.append(f"cell {c['params']} (commit {str(c.get('commit'))[:10]}): {', '.join(changed)} changed since")
        elif shallow:
            pytest.skip("shallow clone: the commit history needed to date these results is missing")
        elif last and c.get("commit") and _git("merge-base", "--is-ancestor", last, c["commit"]) is None:
            out.append(f"cell {c['params']}: code paths last changed in {last[:10]}, after its commit {c['commit'][:10]}")
    return out


@pytest.mark.parametrize("name", _results_files())
def test_results_file_is_current_or_listed_stale(name):
    """Fails for a results file that claims to be current but was measured on other code."""
    _needs_git()
    stale = _stale_list()
    if name in stale:
        print(f"{name}: listed stale: {stale[name]}")
        pytest.skip(f"{name} listed in STALE.json: {stale[name]}")
    if not name.endswith(".json"):
        pytest.fail(f"{name} has no {Path(name).stem}.json with its provenance: regenerate it with "
                    f"`python -m benchmarks run {Path(name).stem}` or list it in benchmarks/results/STALE.json")
    doc = json.loads((RESULTS / name).read_text())
    reasons = _stale_reasons(doc)
    assert not reasons, (f"{name} is stale: " + "; ".join(reasons[:5]) +
                         f". Rerun `python -m benchmarks run {Path(name).stem}` or list it in STALE.json with a reason.")
    md = RESULTS / f"{Path(name).stem}.md"
    assert md.exists() and doc["caption"] in md.read_text(), f"{md.name} was not rendered from {name}"


def test_stale_list_names_existing_files_with_reasons():
    files = set(_results_files())
    for name, reason in _stale_list().items():
        assert name in files, f"STALE.json lists {name}, which is not a results file"
        assert isinstance(reason, str) and len(reason) > 10, f"STALE.json: {name} needs a reason"


# -- the harness itself ---------------------------------------------------------------------------------------

def test_training_clock_excludes_paused_time():
    clock = TrainingClock().start()
    time.sleep(0.05)
    with clock.paused():
        frozen = clock.now()
        time.sleep(0.2)
        assert clock.now() == frozen                 # the clock stands still while paused
    time.sleep(0.05)
    assert 0.08 <= clock.training_s < 0.2
    assert 0.2 <= clock.paused_s < 0.35


def test_training_clock_patch_keeps_probes_off_a_step_budget():
    """A StepBudget read through a patched module does not count the time spent paused."""
    import neuralatlas.maps.schedule as schedule

    clock = TrainingClock()
    with clock.patch(schedule):
        clock.start()
        budget = schedule.StepBudget(steps=None, budget_s=0.3, final_ratio=0.1)
        with clock.paused():
            time.sleep(0.4)                           # longer than the whole budget
        assert not budget.done(1)
        assert budget.elapsed() < 0.1
    assert schedule.time is time                      # restored


def test_cell_store_resumes_and_renders(tmp_path, monkeypatch):
    calls = []

    def make():
        b = Benchmark("demo", code_paths=["benchmarks/common.py"], caption="Caption: same budget.", results=tmp_path)
        b.git = {**b.git, "dirty": False}             # as on a clean checkout
        return b

    b = make()
    for k in (1, 2):
        b.cell({"k": k}, lambda: calls.append(k) or {"value": k, "train_seconds": 0.0})
    assert calls == [1, 2]
    b = make()
    b.cell({"k": 1}, lambda: calls.append(1) or {"value": 1})          # current: skipped
    b.cell({"k": 3}, lambda: calls.append(3) or {"value": 3})
    assert calls == [1, 2, 3]
    b2 = make()
    b2.git = {**b2.git, "code_tree": {"benchmarks/common.py": "0" * 40}, "code_digest": "0" * 16}  # changed code
    b2.cell({"k": 1}, lambda: calls.append(1) or {"value": 1})
    assert calls == [1, 2, 3, 1]
    md = b2.render(lambda cells: "\n".join(f"| {c['row']['value']} |" for c in cells))
    doc = json.loads((tmp_path / "demo.json").read_text())
    assert [c["params"]["k"] for c in doc["cells"]] == [1, 2, 3]
    assert "Caption: same budget." in md and "| 2 |" in md
    for c in doc["cells"]:
        assert c["wall_s"] >= 0 and len(c["load_before"]) == 3 and c["machine"]["cores"] >= 1
    if _git("rev-parse", "--is-inside-work-tree") == "true":
        assert _stale_reasons(doc) == [] or all("changed since" in r for r in _stale_reasons(doc))
        doc["cells"][0]["code_tree"] = {"benchmarks/common.py": "0" * 40}
        doc["cells"][0]["code_digest"] = "0" * 16
        assert any("changed since" in r for r in _stale_reasons(doc))


def test_two_drivers_of_one_store_render_each_others_cells(tmp_path):
    def make():
        b = Benchmark("pair", code_paths=["benchmarks/common.py"], caption="Caption: same budget.", results=tmp_path)
        b.git = {**b.git, "dirty": False}
        return b

    a, b = make(), make()                       # both started before either cell finished
    a.cell({"k": 1}, lambda: {"value": 1})
    b.cell({"k": 2}, lambda: {"value": 2})
    a.cell({"k": 1}, lambda: {"value": 10})     # current in a's view: skipped
    md = a.render(lambda cells: "\n".join(f"| {c['row']['value']} |" for c in cells))
    assert "| 1 |" in md and "| 2 |" in md and "| 10 |" not in md
    assert [c["params"]["k"] for c in json.loads((tmp_path / "pair.json").read_text())["cells"]] == [1, 2]


def test_machine_record_fields():
    m = machine_record()
    assert m["cores"] >= 1 and m["torch"] and m["torch_threads"] >= 1 and m["cpu_model"]


# -- the code digest: blind to where a definition lives, not to what it does ---------------------------------

_MODULE = '''"""A module."""
from math import sqrt

__all__ = ["area", "Box"]
SCALE = 2.0


def area(a, b):
    """The area."""
    return SCALE * a * b  # a comment


class Box:
    """A box."""

    def volume(self, h):
        import math
        return math.prod((h, h))
'''


def _git_in(repo, *args):
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True,
                   env={"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
                        "GIT_COMMITTER_EMAIL": "t@t", "PATH": "/usr/bin:/bin"})
    return subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()


def _commit(repo, files: dict, message: str) -> str:
    for name in list((repo / "pkg").glob("*.py")) if (repo / "pkg").exists() else []:
        name.unlink()
    for name, text in files.items():
        (repo / name).parent.mkdir(parents=True, exist_ok=True)
        (repo / name).write_text(text)
    _git_in(repo, "add", "-A")
    return _git_in(repo, "commit", "-q", "-m", message)


@pytest.fixture
def scratch_repo(tmp_path):
    """An empty git repository, and _MODULE cut into its head and the body of its class Box."""
    if subprocess.run(["git", "--version"], capture_output=True).returncode != 0:
        pytest.skip("git is not installed")
    repo = tmp_path / "r"
    repo.mkdir()
    _git_in(repo, "init", "-q")
    head, box = _MODULE.split("\n\n\nclass Box:")
    return repo, head, box


def test_code_digest_is_blind_to_moves_docstrings_and_imports_but_not_to_edits(scratch_repo):
    """A file split by concept keeps the digest (so its cells stay current); an edited body changes it."""
    repo, head, box = scratch_repo
    one = _commit(repo, {"pkg/a.py": _MODULE, "pkg/data.txt": "x"}, "one file")
    moved = _commit(repo, {"pkg/a.py": head.replace("A module.", "Areas, reworded.") + "\n# moved out\n",
                           "pkg/box.py": "from .a import SCALE\n__all__ = ['Box']\n\n\nclass Box:" + box,
                           "pkg/data.txt": "x"}, "split")
    d = lambda rev, paths=("pkg",): code_digest(list(paths), rev, repo=repo)
    assert d(one) is not None and d(one) == d(moved)
    assert d(one, ["pkg/a.py"]) == d(moved, ["pkg/a.py", "pkg/box.py"])
    edited = _commit(repo, {"pkg/a.py": head.replace("SCALE * a * b", "SCALE * a * b + 0"),
                            "pkg/box.py": "class Box:" + box, "pkg/data.txt": "x"}, "an edit")
    assert d(edited) != d(moved)
    data = _commit(repo, {"pkg/a.py": head, "pkg/box.py": "class Box:" + box, "pkg/data.txt": "y"}, "data")
    assert d(data) != d(moved)
    renamed = _commit(repo, {"pkg/a.py": head.replace("def area(", "def surface("), "pkg/box.py": "class Box:" + box,
                             "pkg/data.txt": "x"}, "a renamed function")
    assert d(renamed) != d(moved)
    assert code_digest(["pkg"], "0" * 40, repo=repo) is None


def test_same_code_accepts_a_moved_definition_and_rejects_a_dirty_record(scratch_repo):
    repo, head, box = scratch_repo
    one = _commit(repo, {"pkg/a.py": _MODULE}, "one file")
    moved = _commit(repo, {"pkg/a.py": head, "pkg/box.py": "class Box:" + box}, "split")
    rec = {"commit": one, "dirty": False, "code_tree": {"pkg/a.py": "1" * 40},
           "code_digest": code_digest(["pkg/a.py"], one, repo=repo)}
    now = {"code_tree": {"pkg/a.py": "2" * 40, "pkg/box.py": "3" * 40},
           "code_digest": code_digest(["pkg/a.py", "pkg/box.py"], moved, repo=repo)}
    assert same_code(rec, now, ["pkg/a.py", "pkg/box.py"])
    assert not same_code({**rec, "dirty": True}, now, ["pkg/a.py", "pkg/box.py"])
    assert not same_code(rec, {**now, "code_digest": "0" * 16}, ["pkg/a.py", "pkg/box.py"])
    assert same_code({**rec, "code_digest": None, "dirty": True, "code_tree": now["code_tree"]}, now, [])
