"""Shared helpers of the ``neuralatlas`` sub-commands.

One place for what every command does the same way: JSON output and result
printing, one-line errors, the one vocabulary of options (``--seed``,
``--device``, ``--quiet``, deprecated spellings), device resolution, progress
bars, loading results, cleaning notes and warnings. The validation layer lives
in :mod:`neuralatlas.cli.checks`, the output transaction in
:mod:`neuralatlas.cli.transaction`; both are re-exported here.
"""
from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable, Optional

from .checks import (CheckError, UsageError, count, finite, positive, seed_type, validate, InputFile, InputPath,
                     OutputFile, OutputDir, ExportFile, Distinct, MAX_STEPS, MAX_SEED)
from .transaction import OutputTransaction

__all__ = ["EXIT_USER_ERROR", "EXIT_INTERNAL", "EXIT_INTERRUPTED", "json_safe", "print_json", "report",
           "preview_path", "add_common_options", "add_device_option", "add_seed_option", "deprecated_alias",
           "resolve_device", "call_with_device", "progress_enabled", "Progress", "cleaning_notes", "warn",
           "load_map", "load_or_prepare", "map_for", "add_cut_order_option", "add_cut_spread_option",
           "prepared_for_cut_spread", "ordered_cuts", "CheckError", "UsageError", "count", "finite", "positive",
           "seed_type", "validate", "InputFile", "InputPath", "OutputFile", "OutputDir", "ExportFile", "Distinct",
           "OutputTransaction", "read_image", "MAX_STEPS", "MAX_SEED", "add_export_options", "export_into"]

EXIT_USER_ERROR = 2
EXIT_INTERNAL = 1
EXIT_INTERRUPTED = 130


# ----------------------------------------------------------------------------
# output
# ----------------------------------------------------------------------------
def json_safe(o):
    """``o`` with non-finite floats as JSON-representable values (NaN → null, ±inf → "inf"/"-inf")."""
    if isinstance(o, float) and not math.isfinite(o):
        return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
    if isinstance(o, dict):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, Path):
        return str(o)
    return o


def print_json(doc: dict) -> None:
    print(json.dumps(json_safe(doc), indent=2))


def report(args, doc: dict, text: Callable[[dict], str]) -> None:
    """Print a command's result: JSON with ``--json``, else ``text(doc)`` plus the report, export and cleaning lines."""
    if getattr(args, "json", False):
        print_json(doc)
        return
    out = text(doc)
    if doc.get("report") and str(doc["report"]) not in out:  # written by --report DIR
        out += f"\n  report    {doc['report']}"
    for f in doc.get("exported", []) or []:
        if str(f) not in out:
            out += f"\n  exported  {f}"
    if "cleaning" in doc and "cleaning  " not in out:
        out += "".join(f"\n  cleaning  {c}" for c in doc["cleaning"])
    print(out)


def preview_path(out: Path) -> Path:
    """``x.npz`` → ``x.png`` (the preview written next to a result)."""
    out = Path(out)
    return out.with_name(out.name[: -len(".npz")] + ".png") if out.name.endswith(".npz") else out.with_suffix(".png")


_WARNED: set[str] = set()


def warn(message: str) -> None:
    """One warning line on stderr, once per message (the API's logger may have printed it already)."""
    if message in _WARNED:
        return
    _WARNED.add(message)
    print(f"warning: {message}", file=sys.stderr)


class WarnOnce:
    """A logging filter: a warning already printed (by :func:`warn` or a logger) is not printed again."""

    def filter(self, record) -> bool:  # noqa: A003 - logging's name
        import logging

        if record.levelno < logging.WARNING:
            return True
        msg = record.getMessage()
        if msg in _WARNED:
            return False
        _WARNED.add(msg)
        return True


# ----------------------------------------------------------------------------
# the one vocabulary
# ----------------------------------------------------------------------------
def add_common_options(parser: argparse.ArgumentParser) -> None:
    """``-v/--verbose``, ``--debug``, ``-q/--quiet`` (on every sub-command through ``parents=``)."""
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress (INFO) to stderr")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def add_seed_option(parser: argparse.ArgumentParser, default: int = 0) -> None:
    parser.add_argument("--seed", type=seed_type, default=default,
                        help=f"random seed, 0 ≤ SEED < 2**32 (default {default})")


def add_device_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                        help="where to train or render: auto (CUDA when present, the default), cpu or cuda")


class _Deprecated(argparse.Action):
    """An old spelling that still works for one release, with a one-line warning on stderr."""

    def __init__(self, option_strings, dest, new: str = "", **kw):
        self.new = new
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"warning: {option_string} is deprecated, use {self.new} (the old spelling goes in the next release)",
              file=sys.stderr)
        setattr(namespace, self.dest, values)


def deprecated_alias(parser: argparse.ArgumentParser, old: str, new: str, dest: str, **kw) -> None:
    """Accept ``old`` as a hidden, deprecated spelling of ``new`` (same ``dest``, same ``type``/``nargs``)."""
    parser.add_argument(old, dest=dest, action=_Deprecated, new=new, help=argparse.SUPPRESS,
                        default=argparse.SUPPRESS, **kw)


def resolve_device(name: Optional[str]) -> str:
    """``--device``: ``auto`` → ``cuda`` when present else ``cpu`` (:func:`neuralatlas.device.resolve_device`).

    ``cuda`` without CUDA, or an unknown name, is a :class:`UsageError` naming the option (exit 2).
    """
    from ..device import DeviceError
    from ..device import resolve_device as _resolve

    try:
        return _resolve(name).type
    except DeviceError as exc:
        raise UsageError(f"--device {name}: {exc}") from None


def call_with_device(fn, device: str, *args, **kw):
    """``fn(*args, **kw)``, passing ``device=`` only off the CPU (and only to an API that takes it)."""
    if device != "cpu":
        if "device" not in inspect.signature(fn).parameters:
            raise UsageError(f"--device {device}: {fn.__name__} runs on the CPU only in this version")
        kw["device"] = device
    return fn(*args, **kw)


# ----------------------------------------------------------------------------
# progress
# ----------------------------------------------------------------------------
def _loss_value(loss) -> Optional[float]:
    """A loss to show, or None (a model, a non-scalar tensor, anything not a number)."""
    if isinstance(loss, dict):
        loss = loss.get("loss", loss.get("total"))
    if loss is None or isinstance(loss, bool):
        return None
    if hasattr(loss, "numel") and (not hasattr(loss, "item") or loss.numel() != 1):
        return None
    try:
        return float(loss.item() if hasattr(loss, "item") else loss)
    except (TypeError, ValueError, RuntimeError):
        return None


def progress_enabled(args) -> bool:
    """Bars only on a terminal, and not with ``--json`` or ``--quiet``."""
    if getattr(args, "json", False) or getattr(args, "quiet", False):
        return False
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):
        return False


class Progress:
    """A tqdm bar on stderr: step, loss, elapsed and the remaining budget (steps or seconds).

    ``bar.step(step, loss=None)`` fits every trainer's callback; ``bar.message(text)``
    shows a stage line. A disabled bar does nothing (no tqdm import).
    """

    def __init__(self, desc: str, *, enabled: bool, steps: Optional[int] = None, budget_s: Optional[float] = None):
        self.enabled, self.steps, self.budget_s = enabled, steps, budget_s
        self.t0 = time.perf_counter()
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            if steps is not None:
                self.bar = tqdm(total=steps, desc=desc, unit="step", leave=False, mininterval=0.5, file=sys.stderr)
            else:
                total = round(budget_s) if budget_s else None
                self.bar = tqdm(total=total, desc=desc, unit="s", leave=False, mininterval=0.5, file=sys.stderr,
                                bar_format="{desc}: {n:.0f}/{total_fmt} s |{bar}| {postfix}")

    def step(self, step: int, *args, loss=None, **_):
        """A trainer's callback: ``step(step, loss)``, ``step(step, model)`` or ``step(step, model, loss=loss)``.

        ``loss``: a number, a 0-d tensor or a dict with ``"loss"``/``"total"``; a model in the second
        place is ignored.
        """
        if self.bar is None:
            return
        if loss is None and args:
            loss = args[0]
        now = time.perf_counter()
        post = f"step {step}"
        loss = _loss_value(loss)
        if loss is not None:
            post += f", loss {loss:.3e}"
        self.bar.set_postfix_str(post, refresh=False)
        if self.steps is not None:
            self.bar.update(step - self.bar.n)
        else:
            done = min(now - self.t0, self.bar.total or float("inf"))
            self.bar.update(done - self.bar.n)

    __call__ = step

    def message(self, text: str) -> None:
        """A stage line (the implicit trainers report stages, not steps); a time bar also moves on."""
        if self.bar is not None:
            self.bar.set_description_str(str(text)[:60], refresh=False)
            if self.steps is None:
                done = min(time.perf_counter() - self.t0, self.bar.total or float("inf"))
                self.bar.update(done - self.bar.n)
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------
# loading results, cleaning notes
# ----------------------------------------------------------------------------
def cleaning_notes(surface) -> list[str]:
    """The cleaning log of a prepared surface, as ``prepare`` prints it."""
    meta = getattr(surface, "meta", None) or {}
    return [step["message"] if isinstance(step, dict) else str(step) for step in meta.get("cleaning", [])]


def load_map(path: str, device: Optional[str] = None):
    from ..maps.surface_map import NeuralSurfaceMap

    return NeuralSurfaceMap.load(path, device=device)


def load_or_prepare(path: str, command_line: Optional[str], notes: Optional[list] = None):
    """A prepared surface from a ``.npz`` result, or prepared from a mesh file (its cleaning notes → ``notes``)."""
    from ..io.npzfile import read_meta
    from ..preparation import prepare
    from ..prepared import PreparedSurface

    if path.endswith(".npz"):
        kind = read_meta(path).get("kind")
        if kind != "prepared_surface":
            from ..errors import FormatError

            raise FormatError(f"{path}: is a {kind!r} file, expected a mesh or a prepared surface")
        return PreparedSurface.load(path)
    surf = prepare(path, command=command_line)
    if notes is not None:
        notes.extend(cleaning_notes(surf))
    return surf


def add_cut_order_option(parser: argparse.ArgumentParser) -> None:
    """``--cut-order auto|given`` on the commands that cut several closed shapes through keypoints."""
    parser.add_argument("--cut-order", choices=("auto", "given"), default="auto",
                        help="order of the keypoints the closed shapes are cut through: auto (default) = the "
                             "shortest chain on all shapes together, neighbouring keypoints joined; given = "
                             "the files' row order")


def add_cut_spread_option(parser: argparse.ArgumentParser, *, auto: bool = False) -> None:
    """``--cut-spread α`` on the commands that cut closed shapes through keypoints (``auto`` where there are
    several shapes to compare: :func:`~neuralatlas.preparation.choose_cut_spread`)."""
    number = finite(0.0, 100.0)

    def spread(text: str):
        if auto and text == "auto":
            return "auto"
        try:
            return number(text)
        except argparse.ArgumentTypeError as e:
            raise argparse.ArgumentTypeError(f"{e}; give auto or a number in [0, 100]" if auto else str(e)) from None

    spread.__name__ = "spread"
    what = ("keep each path of a cut through keypoints off the paths before it, so that a path leaving a limb's "
            "tip runs down the far side of the limb and shapes split their limbs alike: 0..100, 0 = plain "
            "shortest paths")
    if auto:
        parser.add_argument("--cut-spread", type=spread, default=None, metavar="auto|ALPHA",
                            help=what + "; auto (default) = the one of 0, 1, 4 whose cuts make the shapes' disks "
                                        "correspond best (recorded in the output)")
    else:
        parser.add_argument("--cut-spread", type=spread, default=None, metavar="ALPHA", help=what + " (default 0)")


def prepared_for_cut_spread(paths, cuts, spread, command_line: Optional[str], notes: Optional[list] = None):
    """The shapes prepared with the cut spread ``--cut-spread auto`` picks, and the choice (as a dict).

    Only meshes all cut through keypoints are compared; otherwise (a fitted map or prepared surface among
    the inputs, a shape without cut keypoints, or a number given) nothing is prepared here: returns
    ``([None] * K, None)`` and each shape is prepared as usual.
    """
    nothing = [None] * len(paths), None
    if spread not in (None, "auto") or any(c is None for c in cuts) or any(str(p).endswith(".npz") for p in paths):
        return nothing
    from ..preparation import choose_cut_spread

    choice = choose_cut_spread(paths, cuts, command=command_line)
    if choice.spread is None:
        return choice.surfaces, None
    if notes is not None:
        notes.append(f"cut spread {choice.spread:g} (auto: the disks' log-mean distortion was "
                     + ", ".join(f"{v:.2f} at {a:g}" for a, v in choice.scores.items())
                     + "; --cut-spread ALPHA fixes it)")
    return choice.surfaces, choice.as_dict()


def ordered_cuts(paths, cuts, mode: str, notes: Optional[list] = None) -> list:
    """The keypoints (one :class:`Keypoints` or None per shape) to cut each shape through, in one common order.

    With ``mode="auto"`` and every shape a mesh file with a cut of the same K ≥ 3 rows, the rows are
    put in the order of :func:`~neuralatlas.preparation.common_cut_order` (said in ``notes``);
    otherwise (``given``, maps or prepared surfaces, which are cut already) the files' order is kept.
    """
    from ..geometry.io import read_mesh
    from ..io.keypoints import Keypoints, read_keypoints
    from ..preparation import common_cut_order

    kps = [None if c is None else c if isinstance(c, Keypoints) else read_keypoints(c) for c in cuts]
    if (mode != "auto" or any(k is None for k in kps) or any(str(p).endswith(".npz") for p in paths)
            or len({len(k) for k in kps}) != 1 or len(kps[0]) < 3):
        return kps
    order = common_cut_order([read_mesh(p).V for p in paths], kps)
    if notes is not None and order.tolist() != list(range(len(order))):
        notes.append("cut through the keypoints in the order " + " ".join(str(i + 1) for i in order)
                     + " (rows of the files; --cut-order given keeps theirs)")
    return [k.take(order) for k in kps]


def map_for(path: str, cut, fit_budget: float, seed: int, command_line: Optional[str], *, device: str = "cpu",
            notes: Optional[list] = None, fit_steps: Optional[int] = None, cut_spread=None, surface=None):
    """A fitted map from a map file, or prepared (cut through ``cut``, ``cut_spread`` a number or None for the
    default) and fitted from a mesh; ``surface``: the mesh's PreparedSurface, when it was prepared already."""
    from ..io.npzfile import read_meta
    from ..maps import fit_surface_map, preset
    from ..preparation import prepare

    if surface is not None:
        surf = surface
        if notes is not None:
            notes.extend(f"{Path(path).name}: {n}" for n in cleaning_notes(surf))
    elif path.endswith(".npz"):
        kind = read_meta(path).get("kind")
        if kind == "neural_surface_map":
            return load_map(path, device=device)
        if kind == "prepared_surface":
            from ..prepared import PreparedSurface

            surf = PreparedSurface.load(path)
        else:
            from ..errors import FormatError

            raise FormatError(f"{path}: is a {kind!r} file, expected a mesh or a fitted map")
    else:
        surf = prepare(path, cut_through=cut, command=command_line,
                       **({"cut_spread": cut_spread} if cut_spread not in (None, "auto") else {}))
        if notes is not None:
            notes.extend(f"{Path(path).name}: {n}" for n in cleaning_notes(surf))
    over = {"budget_s": fit_budget}
    if fit_steps is not None:
        over["steps"] = fit_steps
    return fit_surface_map(surf, preset("fast", **over), seed=seed, device=device)


# ----------------------------------------------------------------------------
# export hooks (neuralatlas.export, implemented by the export package)
# ----------------------------------------------------------------------------
EXPORT_SUFFIXES = (".obj", ".glb", ".ply")


def add_export_options(parser: argparse.ArgumentParser) -> None:
    """``--export FILE.obj|.glb|.ply`` and ``--checker`` on every command that makes UVs."""
    parser.add_argument("--export", metavar="FILE", help="also write the mesh with its UVs (.obj + .mtl/.png, .glb "
                                                          "or .ply; UVs scaled into [0, 1]²)")
    parser.add_argument("--checker", action="store_true", help="texture the exported mesh with a checkerboard")


def export_into(tx: OutputTransaction, result, target, *, texture=None, checker: bool = False,
                resolution: Optional[int] = None, surface=None, meshes=None) -> list[str]:
    """``export_result`` into a staging folder of ``tx``: the mesh and its sidecars land beside ``target`` on commit.

    ``meshes``: ``export.result_meshes(result, ...)`` when the caller computed them already.
    """
    from ..export import export_result

    target = Path(target)
    stage = tx.folder(target.parent)
    written = export_result(result, stage / target.name, texture=texture, checker=checker, resolution=resolution,
                            surface=surface, meshes=meshes)
    return [str(target.parent / Path(p).name) for p in written]


def read_image(path: str, what: str = "texture"):
    """An image file as (H, W, 3|4) uint8; one-line FormatError when missing or unreadable."""
    import numpy as np
    from PIL import Image

    from ..errors import FormatError

    p = Path(path)
    if not p.is_file():
        raise FormatError(f"{path}: no such {what} image")
    try:
        with Image.open(p) as im:
            im = im.convert("RGBA" if im.mode in ("RGBA", "LA", "P") else "RGB")
            a = np.asarray(im, dtype=np.uint8).copy()
    except Exception as exc:
        raise FormatError(f"{path}: not a readable {what} image ({exc.__class__.__name__})") from None
    if min(a.shape[:2]) < 2:
        raise FormatError(f"{path}: the {what} image is smaller than 2 × 2 pixels")
    return a
