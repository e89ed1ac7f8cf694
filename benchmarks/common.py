"""The shared benchmark harness: provenance records, a training clock and a resumable cell store.

Every benchmark splits its table into *cells* (one mesh × method, one collection, …),
each run as a unit and appended to ``benchmarks/results/NAME.cells.jsonl`` the moment
it finishes. A later run skips the cells already measured at the same *code commit*
(the same git content of the benchmark's declared code paths) with a clean tree
there, so a run killed half-way resumes where it stopped; ``render`` rebuilds
``NAME.json`` and ``NAME.md`` from whatever cells exist.

    from benchmarks.common import Benchmark, TrainingClock

    bench = Benchmark("fit", code_paths=["src/neuralatlas/maps", "benchmarks/fit_benchmark.py"],
                      caption="Every preset trains for the same wall-clock ...")
    for mesh in meshes:
        bench.cell({"mesh": mesh}, lambda: run_one(mesh))    # skipped if already done at this code commit
    bench.render(markdown_from_rows)                          # NAME.json + NAME.md

Every cell record carries: ``commit`` and ``dirty`` (git HEAD and whether the declared
code paths had uncommitted changes), ``code_commit`` and ``code_tree`` (the last commit
touching the code paths and their git object ids), ``code_digest`` (the code's definitions, blind to
which file holds them: a cell stays current across a pure move of code, see :func:`same_code`), ``machine`` (CPU model, cores,
torch version and threads, Python, platform), ``load_before`` / ``load_after``
(1, 5, 15 min load averages), ``wall_s`` (the cell's wall-clock) and ``row`` (the
benchmark's own figures, which must include the training seconds of every method).

:class:`TrainingClock` keeps evaluation and probes off a time budget: library loops
that read ``time.perf_counter`` through a patched module see a clock that stops
while ``clock.paused()`` is active (see :meth:`TrainingClock.patch`).
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Optional

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(os.environ.get("NEURALATLAS_BENCH_RESULTS", ROOT / "benchmarks" / "results"))
DATA = Path(os.environ.get("NEURALATLAS_DATA", ROOT.parent / "shared" / "data"))

__all__ = ["ROOT", "RESULTS", "DATA", "Benchmark", "TrainingClock", "machine_record", "git_record",
           "load_average", "code_commit", "code_tree", "code_digest", "same_code", "markdown_table"]


# -- provenance ---------------------------------------------------------------------------------------------

def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages, rounded to 0.01 ([] where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_record() -> dict:
    """CPU model (from /proc/cpuinfo), cores, torch version and threads, Python and platform."""
    rec = {"cpu_model": _cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
           "platform": platform.platform()}
    try:
        import torch

        rec.update({"torch": torch.__version__, "torch_threads": torch.get_num_threads()})
    except ImportError:                        # pragma: no cover - the package needs torch
        rec.update({"torch": None, "torch_threads": None})
    return rec


def _git(*args: str, repo: Path = ROOT) -> Optional[str]:
    try:
        r = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def code_commit(paths: Iterable[str]) -> Optional[str]:
    """The last commit that touched any of ``paths`` (``git log -1 --format=%H -- PATHS``)."""
    return _git("log", "-1", "--format=%H", "--", *paths) or None


def code_tree(paths: Iterable[str], rev: str = "HEAD") -> dict:
    """Git object id of each path at ``rev`` (``git rev-parse REV:PATH``; None where it does not exist).

    Equal ids mean identical content, whatever the history: the staleness check compares
    them, so a rebase or squash merge of the results' branch does not make them stale.
    """
    return {p: _git("rev-parse", f"{rev}:{p}") for p in paths}


# Top-level names whose assignment is bookkeeping, not measured code (see :func:`code_digest`).
_UNMEASURED_NAMES = {"__all__", "CODE_PATHS"}


def _definitions(src: str) -> list[str]:
    """``ast.dump`` of every top-level statement of a module, minus imports, docstrings and bookkeeping.

    Imports are dropped at every depth (which module a name comes from is not what a figure measures),
    and with them an ``if`` left with nothing in it (``if TYPE_CHECKING:``), as are the docstrings of the module, its classes and functions (the strings that open a body), and
    top-level assignments to ``__all__`` and ``CODE_PATHS``. A syntax error gives the source itself.
    """
    import ast

    try:
        tree = ast.parse(src)
    except SyntaxError:
        return [src]

    def docstring(node) -> bool:
        return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)

    class _Strip(ast.NodeTransformer):
        def visit_Import(self, node):
            return None

        visit_ImportFrom = visit_Import

        def visit_If(self, node):            # ``if TYPE_CHECKING:`` with only imports in it: nothing is left
            self.generic_visit(node)
            if not node.body and not node.orelse:
                return None
            node.body = node.body or [ast.Pass()]
            return node

        def _body(self, node):
            self.generic_visit(node)
            body = node.body[1:] if node.body and docstring(node.body[0]) else node.body
            node.body = body or [ast.Pass()]
            return node

        visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _body

    out = []
    for i, node in enumerate(tree.body):
        if i == 0 and docstring(node):
            continue
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        if targets and all(isinstance(t, ast.Name) and t.id in _UNMEASURED_NAMES for t in targets):
            continue
        node = _Strip().visit(node)
        if node is not None:
            out.append(ast.dump(node, annotate_fields=False, include_attributes=False))
    return out


_DIGESTS: dict = {}


def code_digest(paths: Iterable[str], rev: str = "HEAD", *, repo: Path = ROOT) -> Optional[str]:
    """SHA-256 (16 hex digits) of the code under ``paths`` at ``rev``, blind to where each definition lives.

    The Python files under the paths contribute the multiset of their top-level definitions
    (:func:`_definitions`: imports, docstrings, comments, layout, ``__all__`` and ``CODE_PATHS`` do not
    count), pooled over all files; every other file contributes its git object id. So moving a function
    from one module to another (splitting a file by concept) leaves the digest unchanged, while any edit
    of a definition changes it. Paths missing at ``rev`` contribute nothing; None where git cannot
    list or read ``rev`` (not a checkout, a shallow clone without that commit).
    """
    import hashlib

    paths = sorted(set(paths))
    sha = _git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}", repo=repo)
    if sha is None:
        return None
    key = (str(repo), sha, tuple(paths))
    if key in _DIGESTS:
        return _DIGESTS[key]
    listing = _git("ls-tree", "-r", sha, "--", *paths, repo=repo) if paths else ""
    if listing is None:
        return None
    items = []
    for line in listing.splitlines():
        meta, name = line.split("\t", 1)
        blob = meta.split()[2]
        if name.endswith(".py"):
            src = _git("cat-file", "blob", blob, repo=repo)
            if src is None:
                return None
            items += [hashlib.sha256(d.encode()).hexdigest() for d in _definitions(src)]
        else:
            items.append(f"{name}:{blob}")
    digest = hashlib.sha256("\n".join(sorted(items)).encode()).hexdigest()[:16]
    _DIGESTS[key] = digest
    return digest


def same_code(record: dict, now: dict, paths: Iterable[str]) -> bool:
    """Whether a cell ``record`` measured the code that ``now`` (a :func:`git_record` of ``paths``) describes.

    The same object ids of the declared paths, or else the same :func:`code_digest`: the record's own
    (``code_digest``, or recomputed at its clean ``commit`` over the paths it declared) against the
    current paths' digest at HEAD. A record with uncommitted changes only matches by object ids.
    """
    if record.get("code_tree") is not None and record.get("code_tree") == now.get("code_tree"):
        return True
    if record.get("dirty") or not record.get("commit"):
        return False
    theirs = record.get("code_digest") or code_digest(list(record.get("code_tree") or paths), rev=record["commit"])
    mine = now.get("code_digest") or code_digest(paths)
    return theirs is not None and theirs == mine


def git_record(paths: Iterable[str] = ()) -> dict:
    """``commit`` (HEAD), ``code_commit`` (last commit touching ``paths``), ``code_tree`` (their object ids at HEAD)
    and ``dirty`` (uncommitted changes under ``paths``)."""
    paths = list(paths)
    status = _git("status", "--porcelain", "--", *paths) if paths else _git("status", "--porcelain")
    return {"commit": _git("rev-parse", "HEAD"), "code_commit": code_commit(paths) if paths else None,
            "code_tree": code_tree(paths), "code_digest": code_digest(paths) if paths else None,
            "dirty": bool(status) if status is not None else None}


# -- training clock -----------------------------------------------------------------------------------------

class _ClockedTime:
    """Stands in for the ``time`` module inside a patched module: ``perf_counter`` is the clock's."""

    def __init__(self, clock: "TrainingClock"):
        self._clock = clock

    def perf_counter(self) -> float:
        return self._clock.now()

    def __getattr__(self, name):
        return getattr(time, name)


class TrainingClock:
    """A wall clock that stops while probes or evaluation run.

    ``now()`` is ``time.perf_counter()`` minus the time spent inside ``paused()``;
    ``training_s`` is the time since ``start()`` minus the paused time, and
    ``paused_s`` the time spent probing. ``patch(module, ...)`` makes the modules'
    ``time.perf_counter`` read this clock, so a library loop whose budget follows
    elapsed time (``neuralatlas.maps.schedule.StepBudget``) does not count probes
    run from its callback.
    """

    def __init__(self):
        self.paused_s = 0.0
        self._pause_start: Optional[float] = None
        self._t0: Optional[float] = None

    def now(self) -> float:
        t = time.perf_counter()
        if self._pause_start is not None:
            t = self._pause_start
        return t - self.paused_s

    def start(self) -> "TrainingClock":
        self._t0 = self.now()
        return self

    @property
    def training_s(self) -> float:
        return self.now() - (self._t0 if self._t0 is not None else self.now())

    @contextmanager
    def paused(self):
        if self._pause_start is not None:          # nested: the outer pause already stops the clock
            yield
            return
        self._pause_start = time.perf_counter()
        try:
            yield
        finally:
            self.paused_s += time.perf_counter() - self._pause_start
            self._pause_start = None

    @contextmanager
    def patch(self, *modules):
        """Within the block, each module's global ``time`` reads this clock's ``perf_counter``."""
        saved = [(m, m.time) for m in modules]
        try:
            for m in modules:
                m.time = _ClockedTime(self)
            yield self
        finally:
            for m, t in saved:
                m.time = t


# -- the cell store -----------------------------------------------------------------------------------------

def _key(params: dict) -> str:
    return json.dumps(params, sort_keys=True)


class Benchmark:
    """One results table: its code paths, caption and the cells measured so far.

    Parameters
    ----------
    name : results file stem (``results/NAME.cells.jsonl``, ``NAME.json``, ``NAME.md``).
    code_paths : repository paths whose last change the figures depend on (the staleness check reads them).
    caption : the table's caption; it must state the budget rule.
    fresh : ignore (but keep) the cells already stored, measure everything again.
    """

    def __init__(self, name: str, *, code_paths: list[str], caption: str, results: Path = RESULTS,
                 fresh: bool = False, command: Optional[str] = None):
        self.name = name
        self.code_paths = list(code_paths)
        self.caption = caption
        self.results = Path(results)
        self.store = self.results / f"{name}.cells.jsonl"
        self.command = command or "python -m benchmarks run " + name
        self.git = git_record(self.code_paths)
        self.fresh = fresh
        self._cells: dict[str, dict] = {}
        self._read_store()

    def _read_store(self) -> None:
        """(Re)load the store: every cell's last record wins, so cells other drivers appended count too."""
        if self.store.exists():
            for line in self.store.read_text().splitlines():
                if line.strip():
                    rec = json.loads(line)
                    self._cells[_key(rec["params"])] = rec

    def current(self, params: dict) -> Optional[dict]:
        """The stored record of ``params`` if it was measured at this code commit from a clean tree."""
        rec = self._cells.get(_key(params))
        if (rec is None or self.fresh or rec.get("dirty") or self.git["dirty"] or rec.get("started") is None
                or not same_code(rec, self.git, self.code_paths)):
            return None
        return rec

    def cell(self, params: dict, run: Callable[[], dict], *, log=sys.stderr) -> dict:
        """Measure one cell (``run()`` returns its row) unless it is current; append it to the store."""
        rec = self.current(params)
        if rec is not None:
            print(f"[{self.name}] {params}: done at {rec['code_commit'][:10]}, skipped", file=log, flush=True)
            return rec
        print(f"[{time.strftime('%H:%M:%S')}] [{self.name}] {params} ...", file=log, flush=True)
        rec = {"params": params, "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
               **self.git, "machine": machine_record(), "load_before": load_average()}
        t = time.perf_counter()
        row = run()
        rec.update({"wall_s": round(time.perf_counter() - t, 2), "load_after": load_average(), "row": row})
        rec["machine"]["torch_threads"] = machine_record()["torch_threads"]   # as the cell left it
        self.results.mkdir(parents=True, exist_ok=True)
        with open(self.store, "a") as f:
            f.write(json.dumps(rec, default=_json_default) + "\n")
        self._cells[_key(params)] = rec
        print(f"[{time.strftime('%H:%M:%S')}] [{self.name}] {params}: {rec['wall_s']} s", file=log, flush=True)
        return rec

    def cells(self) -> list[dict]:
        """Every stored cell (current or not), in the order they were first measured."""
        return list(self._cells.values())

    def document(self) -> dict:
        cells = self.cells()
        commits = [c["commit"] for c in cells]
        return {"benchmark": self.name, "command": self.command, "caption": self.caption,
                "code_paths": self.code_paths, "commit": commits[0] if commits else None,
                "commits": sorted(set(commits)), "dirty": any(c.get("dirty") for c in cells),
                "load_before": cells[0]["load_before"] if cells else None,
                "load_after": cells[-1]["load_after"] if cells else None,
                "machine": cells[-1]["machine"] if cells else machine_record(), "cells": cells}

    def render(self, table: Callable[[list[dict]], str]) -> str:
        """Write NAME.json (the document) and NAME.md (caption, ``table(cells)``, provenance) from the cells.

        The store is read again first: two drivers of one benchmark (``--cells`` halves run side by side)
        each render every cell either has finished, not only their own.
        """
        self._read_store()
        doc = self.document()
        cells = doc["cells"]
        lines = [f"# {self.name}", "", self.caption, "", table(cells), "", "Provenance (per cell: commit, load "
                 "average 1/5/15 min before → after, wall-clock of the cell):", ""]
        for c in cells:
            lines.append(f"- {_key(c['params'])}: {c['commit'][:10] if c['commit'] else '?'}"
                         f"{' (dirty)' if c.get('dirty') else ''}, load {c['load_before']} → {c['load_after']}, "
                         f"{c['wall_s']:.0f} s, {c['started']}")
        if cells:
            m = doc["machine"]
            lines += ["", f"Machine: {m['cpu_model']}, {m['cores']} cores, torch {m['torch']} "
                      f"({m['torch_threads']} threads), Python {m['python']}. Regenerate: `{self.command}`."]
        md = "\n".join(lines) + "\n"
        self.results.mkdir(parents=True, exist_ok=True)
        (self.results / f"{self.name}.json").write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
        (self.results / f"{self.name}.md").write_text(md)
        return md


def _json_default(x):
    try:
        import numpy as np

        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
    except ImportError:                        # pragma: no cover
        pass
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def markdown_table(header: list[str], rows: list[list]) -> str:
    """A Markdown table from a header and rows of already-formatted cells."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(v) for v in r) + " |" for r in rows]
    return "\n".join(out)
