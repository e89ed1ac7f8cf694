"""The validation layer of the command line: every input, option and output checked before any work.

Two halves, both declarative:

* ``type=`` callables for argparse (:func:`count`, :func:`finite`, :func:`positive`,
  :func:`seed_type`): a number that is not finite, out of range or past an upper
  bound that keeps a run finite is an argparse error (exit 2, one line naming the option);
* path checks (:class:`InputFile`, :class:`InputPath`, :class:`OutputFile`,
  :class:`OutputDir`, :class:`ExportFile`, :class:`Distinct`) and plain functions,
  listed per sub-command with ``parser.set_defaults(checks=[...])`` and run by
  :func:`validate` before the command computes anything: inputs exist and are files
  (a folder where a file is expected says so), outputs have a creatable, writable
  parent, are no input (symlinks resolved), and do not clash with a folder or file.

A failed check raises :class:`CheckError` (a :class:`~neuralatlas.errors.NeuralAtlasError`).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence

from ..errors import NeuralAtlasError

__all__ = ["CheckError", "UsageError", "Parser", "count", "finite", "positive", "seed_type", "validate",
           "InputFile", "InputPath", "OutputFile", "OutputDir", "ExportFile", "Distinct", "MAX_STEPS", "MAX_SEED",
           "MAX_SLIM_ITERATIONS", "MAX_BUDGET_S", "MAX_SAMPLES", "MAX_RESOLUTION", "MAX_THREADS"]

MAX_STEPS = 10_000_000          #: optimisation steps of any trainer
MAX_SLIM_ITERATIONS = 100_000   #: SLIM iterations
MAX_BUDGET_S = 7 * 24 * 3600.0  #: a week of wall clock
MAX_SEED = 2 ** 32 - 1
MAX_SAMPLES = 100_000_000       #: sample / point counts
MAX_RESOLUTION = 8192           #: grids, images
MAX_THREADS = 1024


class CheckError(NeuralAtlasError):
    """An input, option or output path that the command cannot use (exit 2, before any work)."""


class UsageError(CheckError):
    """Options that contradict each other or ask for what this machine does not have."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``neuralatlas COMMAND: error: …``, exit 2)."""

    def error(self, message: str):  # noqa: D401 - argparse's API
        sys.stderr.write(f"{self.prog}: error: {message.splitlines()[0] if message else 'bad usage'}\n")
        raise SystemExit(2)


# ----------------------------------------------------------------------------
# numbers (argparse type= callables)
# ----------------------------------------------------------------------------
def _number(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def count(lo: int = 1, hi: int = MAX_SAMPLES, *, zero_means: Optional[str] = None) -> Callable[[str], int]:
    """An integer in [lo, hi]; ``1e3`` is accepted when it is a whole number."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except (TypeError, ValueError):
            f = _number(text)
            if not math.isfinite(f) or f != int(f):
                raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
            v = int(f)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text} is out of range: give {lo} ≤ N ≤ {hi}"
                                             + (f" ({zero_means})" if zero_means else ""))
        return v

    parse.__name__ = "count"
    return parse


def finite(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False, hi_open: bool = False
           ) -> Callable[[str], float]:
    """A finite float in [lo, hi] (``lo_open``/``hi_open`` exclude the end)."""

    def parse(text: str) -> float:
        v = _number(text)
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text} is not finite")
        if v < lo or (lo_open and v == lo) or v > hi or (hi_open and v == hi):
            a = "(" if lo_open else "["
            b = ")" if hi_open else "]"
            raise argparse.ArgumentTypeError(f"{text} is out of range {a}{lo:g}, {hi:g}{b}")
        return v

    parse.__name__ = "number"
    return parse


def positive(hi: float = MAX_BUDGET_S) -> Callable[[str], float]:
    """A finite number > 0 and ≤ hi (budgets in seconds)."""
    return finite(0.0, hi, lo_open=True)


seed_type = count(0, MAX_SEED)


# ----------------------------------------------------------------------------
# paths
# ----------------------------------------------------------------------------
def _label(dest: str, label: Optional[str]) -> str:
    return label or ("--" + dest.replace("_", "-"))


def _values(args, dest: str) -> list[str]:
    v = getattr(args, dest, None)
    if v is None or v is False:
        return []
    return [str(x) for x in (v if isinstance(v, (list, tuple)) else [v])]


def _real(p) -> str:
    return os.path.realpath(os.path.abspath(str(p)))


class _Context:
    def __init__(self):
        self.inputs: dict[str, str] = {}   # realpath → "option value"
        self.outputs: dict[str, str] = {}


def _obj_companions(p: Path) -> list[Path]:
    """The files read with an OBJ: its ``mtllib`` files, their ``map_Kd`` images, and, for an OBJ with UVs,
    the ``STEM_texture.png`` / ``STEM.png`` that :func:`neuralatlas.geometry.io.read_mesh` picks up."""
    if p.suffix.lower() != ".obj" or not p.is_file():
        return []
    try:
        text = p.read_bytes()
    except OSError:
        return []
    out: list[Path] = []
    for line in text.splitlines():
        if line.startswith(b"mtllib"):
            for name in line.split()[1:]:
                mtl = p.parent / name.decode(errors="replace")
                out.append(mtl)
                try:
                    for ml in mtl.read_bytes().splitlines():
                        ml = ml.strip()
                        if ml.lower().startswith(b"map_") and len(ml.split()) > 1:
                            out.append(mtl.parent / ml.split()[-1].decode(errors="replace"))
                except (OSError, ValueError):  # no such file, a folder, a name with a NUL byte
                    pass
    if text.startswith(b"vt ") or b"\nvt " in text:
        out += [c for c in (p.with_name(p.stem + "_texture.png"), p.with_suffix(".png")) if c.exists()][:1]

    def exists(q: Path) -> bool:
        try:
            return q.is_file()
        except (OSError, ValueError):
            return False

    return [q for q in out if exists(q)]


class InputFile:
    """Every value of ``dest`` names an existing, readable file (optional options may be absent)."""

    dir_ok = False

    def __init__(self, dest: str, label: Optional[str] = None, *, dir_ok: bool = False,
                 when: Optional[Callable] = None):
        self.dest, self.label, self.when = dest, label, when
        self.dir_ok = dir_ok or self.dir_ok

    def __call__(self, args, ctx: _Context) -> None:
        if self.when is not None and not self.when(args):
            return
        for v in _values(args, self.dest):
            name = f"{_label(self.dest, self.label)} {v}"
            p = Path(v)
            if not p.exists():
                raise CheckError(f"{v}: no such file ({_label(self.dest, self.label)})")
            if p.is_dir() and not self.dir_ok:
                raise CheckError(f"{v}: is a folder, expected a file ({_label(self.dest, self.label)})")
            if not p.is_dir() and not p.is_file():
                raise CheckError(f"{v}: not a regular file ({_label(self.dest, self.label)})")
            if not os.access(p, os.R_OK):
                raise CheckError(f"{v}: not readable ({_label(self.dest, self.label)})")
            ctx.inputs[_real(p)] = name
            for q in _obj_companions(p):  # an OBJ's material and texture are read with it
                ctx.inputs.setdefault(_real(q), f"{name}'s {q.name}")
            if p.is_dir():  # the files a folder input holds are inputs too
                for q in p.iterdir():
                    ctx.inputs.setdefault(_real(q), name)


class InputPath(InputFile):
    """An existing file or folder (a collection folder, ``info FOLDER``)."""

    dir_ok = True


def _check_parent(path: Path, name: str) -> None:
    parent = path.parent
    while not parent.exists():
        if parent.parent == parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise CheckError(f"{path}: cannot create it, {parent} is a file ({name})")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise CheckError(f"{path}: {parent} is not writable ({name})")
    if str(parent).startswith("/proc") or str(parent).startswith("/sys"):
        raise CheckError(f"{path}: {parent} is not writable ({name})")


class OutputFile:
    """``dest`` is a file this command may write: no folder there, a creatable writable parent, no input.

    ``suffixes``: allowed endings; ``also(args, path)``: the files written beside it
    (a PNG preview, a ``.mtl``), checked the same way.
    """

    def __init__(self, dest: str = "output", label: Optional[str] = "-o/--output", *,
                 suffixes: Optional[Sequence[str]] = None, also: Optional[Callable] = None,
                 when: Optional[Callable] = None):
        self.dest, self.label, self.suffixes, self.also, self.when = dest, label, suffixes, also, when

    def _one(self, path: Path, name: str, ctx: _Context) -> None:
        if path.is_dir():
            raise CheckError(f"{path}: is a folder, expected a file name ({name})")
        if path.exists() and not path.is_file():
            raise CheckError(f"{path}: not a regular file ({name})")
        _check_parent(path, name)
        if path.exists() and not os.access(path, os.W_OK):
            raise CheckError(f"{path}: not writable ({name})")
        r = _real(path)
        if r in ctx.inputs:
            raise CheckError(f"{path}: the output would overwrite the input {ctx.inputs[r]} ({name})")
        if r in ctx.outputs:
            raise CheckError(f"{path}: written twice ({name} and {ctx.outputs[r]})")
        ctx.outputs[r] = name

    def __call__(self, args, ctx: _Context) -> None:
        if self.when is not None and not self.when(args):
            return
        name = _label(self.dest, self.label)
        for v in _values(args, self.dest):
            path = Path(v)
            if path.is_dir():
                raise CheckError(f"{path}: is a folder, expected a file name ({name})")
            if self.suffixes and not any(v.lower().endswith(s) for s in self.suffixes):
                raise CheckError(f"{v}: {name} must end in {' or '.join(self.suffixes)}")
            if self.suffixes and path.name.lower() in self.suffixes:
                raise CheckError(f"{v}: {name} has no name before {path.name} (a hidden file would be written)")
            self._one(path, name, ctx)
            for extra in (self.also(args, path) if self.also else []) or []:
                self._one(Path(extra), f"{name}, beside it", ctx)


class ExportFile(OutputFile):
    """``--export FILE``: .obj (with its .mtl and .png), .glb or .ply."""

    def __init__(self, dest: str = "export", label: Optional[str] = "--export"):
        def sidecars(args, path: Path):
            return [path.with_suffix(".mtl"), path.with_suffix(".png")] if path.suffix.lower() == ".obj" else []

        super().__init__(dest, label, suffixes=(".obj", ".glb", ".ply"), also=sidecars)

    def __call__(self, args, ctx) -> None:
        super().__call__(args, ctx)
        if _values(args, self.dest) and self.dest == "export":
            import importlib.util

            if importlib.util.find_spec("neuralatlas.export") is None:
                raise CheckError(f"{_label(self.dest, self.label)}: mesh export is not available in this build "
                                 "(the neuralatlas.export package is missing)")


class OutputDir:
    """``dest`` is a folder this command writes into: a folder or nothing there, creatable, no input."""

    def __init__(self, dest: str = "report", label: Optional[str] = None, *, when: Optional[Callable] = None,
                 files: Iterable[str] = ()):
        # ``files``: the names the command writes into the folder (each may not be an input either)
        self.dest, self.label, self.when, self.files = dest, label, when, tuple(files)

    def __call__(self, args, ctx: _Context) -> None:
        if self.when is not None and not self.when(args):
            return
        name = _label(self.dest, self.label)
        for v in _values(args, self.dest):
            if not str(v).strip():
                raise CheckError(f"{name}: an empty name is not a folder")
            path = Path(v)
            if path.exists() and not path.is_dir():
                raise CheckError(f"{v}: is a file, expected a folder ({name})")
            if path.is_dir():
                if not os.access(path, os.W_OK | os.X_OK):
                    raise CheckError(f"{v}: the folder is not writable ({name})")
            else:
                _check_parent(path, name)
            r = _real(path)
            if r in ctx.inputs:
                raise CheckError(f"{v}: the output folder is an input ({ctx.inputs[r]}) ({name})")
            for f in self.files:
                rf = _real(path / f)
                if rf in ctx.inputs:
                    raise CheckError(f"{path / f}: the output would overwrite the input {ctx.inputs[rf]} ({name})")
            for o, oname in ctx.outputs.items():
                if o == r:
                    raise CheckError(f"{v}: written twice ({name} and {oname})")
            ctx.outputs[r] = name


class Distinct:
    """The values of several options name different files (e.g. ``transfer --dense`` is not the map)."""

    def __init__(self, *dests: str):
        self.dests = dests

    def __call__(self, args, ctx: _Context) -> None:
        seen = {}
        for d in self.dests:
            for v in _values(args, d):
                r = _real(v)
                if r in seen:
                    raise CheckError(f"{v}: given as both {seen[r]} and {_label(d, None)}")
                seen[r] = _label(d, None)


def validate(args, checks: Optional[Iterable[Callable]] = None) -> None:
    """Run the checks of a parsed command (``args.checks`` by default); inputs before outputs.

    A check is an object or function called as ``check(args, ctx)`` (or ``check(args)``).
    Raises :class:`CheckError` naming the option or file.
    """
    checks = list((getattr(args, "checks", None) or []) if checks is None else checks)
    ctx = _Context()
    order = sorted(checks, key=lambda c: 0 if isinstance(c, InputFile) else 1)  # stable: inputs first
    for c in order:
        if isinstance(c, (InputFile, OutputFile, OutputDir, Distinct)):
            c(args, ctx)
        else:  # a rule between options: rule(args)
            c(args)
