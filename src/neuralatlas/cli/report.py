"""``neuralatlas report RESULT... -o DIR`` and the ``--report DIR`` option of result-producing commands.

A command that produces a result adds the option with :func:`add_report_option`
and, after saving, calls :func:`write_report_for`::

    add_report_option(parser)                       # in build_parser
    ...
    if args.report:                                 # in cmd_x, after result.save(...)
        doc["report"] = str(write_report_for(result, args.report, args=args))

The page is the same one ``neuralatlas report`` builds from the saved file.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Iterable, Optional

__all__ = ["add_report_option", "write_report_for", "args_parameters", "register", "cmd_report"]

#: argparse attributes that are not parameters of the computation.
_NOT_PARAMETERS = {"func", "command_line", "json", "verbose", "debug", "report", "command", "no_preview", "checks",
                   "quiet"}


def add_report_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--report DIR`` (write DIR/report.html for the command's result) to a sub-command's parser."""
    parser.add_argument("--report", metavar="DIR",
                        help="also write a self-contained HTML report of the result to DIR/report.html")


def args_parameters(args: argparse.Namespace) -> dict:
    """The options of a parsed command line that shaped its result (for the report's parameter table)."""
    return {k: v for k, v in vars(args).items() if k not in _NOT_PARAMETERS and v is not None and v is not False}


def write_report_for(results: Any, directory: str | Path, *, args: Optional[argparse.Namespace] = None,
                     command: Optional[str] = None, parameters: Optional[dict] = None,
                     title: Optional[str] = None, **section_kw) -> Path:
    """Write ``directory/report.html`` with the sections of one result or a list of results.

    ``args`` (the parsed command line) fills in ``command`` and ``parameters``; ``section_kw``
    go to the sections of every result (e.g. ``phi=`` for a parameterisation).
    """
    from ..viz.report import Report
    from ..viz.sections import add_result_sections, result_kind

    items = list(results) if isinstance(results, (list, tuple)) else [results]
    if args is not None:
        command = command or getattr(args, "command_line", None)
        parameters = parameters if parameters is not None else args_parameters(args)
    kinds = [result_kind(r).replace("_", " ") for r in items]
    rep = Report(title or f"neuralatlas: {', '.join(dict.fromkeys(kinds))}", command=command, parameters=parameters)
    t0 = time.perf_counter()
    for r in items:
        add_result_sections(rep, r, **section_kw)
    path = rep.write(directory)
    import logging

    logging.getLogger(__name__).info("report %s in %.1f s", path, time.perf_counter() - t0)
    return path


def _load_results(paths: Iterable[str]) -> list[tuple[str, str, Any]]:
    """(path, kind, object) of each file; unknown kinds are a clear error before any work is done."""
    from .. import load
    from ..io.npzfile import read_meta
    from ..viz.report import ReportError
    from ..viz.sections import SECTION_WRITERS

    metas = []
    for p in paths:
        if Path(p).is_dir() and (Path(p) / "collection.npz").is_file():  # a collection folder, as load() reads it
            p = str(Path(p) / "collection.npz")
        kind = read_meta(p).get("kind")
        if kind not in SECTION_WRITERS:
            raise ReportError(f"{p}: no report for files of kind {kind!r} "
                              f"(known: {', '.join(sorted(SECTION_WRITERS))})")
        metas.append((p, kind))
    return [(p, kind, load(p)) for p, kind in metas]


def _surface_key(obj) -> Optional[str]:
    meta = getattr(obj, "meta", None) or {}
    prov = meta.get("map_provenance") or meta.get("provenance") or {}
    return prov.get("surface_sha256")


def cmd_report(args: argparse.Namespace) -> int:
    """Build one page from saved results; a parameterisation finds its map among the other files."""
    from .common import OutputTransaction
    from .common import report as _print_doc

    t0 = time.perf_counter()
    loaded = _load_results(args.results)
    maps = {_surface_key(o): o for _, kind, o in loaded if kind == "neural_surface_map"}
    from ..viz.report import Report
    from ..viz.sections import add_result_sections

    made_by = {Path(p).name: (o.meta or {}).get("command") or ((o.meta or {}).get("provenance") or {}).get("command")
               for p, _, o in loaded}
    rep = Report(args.title or f"neuralatlas report: {', '.join(Path(p).name for p, _, _ in loaded)}",
                 command=args.command_line, parameters={k: v or "–" for k, v in made_by.items()})
    for p, kind, obj in loaded:
        kw = {}
        if kind == "neural_parameterization":
            phi = maps.get(_surface_key(obj))
            if phi is not None:
                kw["phi"] = phi
        add_result_sections(rep, obj, **kw)
    with OutputTransaction() as tx:
        tmp = rep.write(tx.folder(args.output))
        size = Path(tmp).stat().st_size
        out = tx.final(tmp)
    doc = {"output": str(out), "results": [p for p, _, _ in loaded], "bytes": size,
           "seconds": round(time.perf_counter() - t0, 2)}
    _print_doc(args, doc, lambda d: f"wrote {d['output']} ({d['bytes'] / 1e6:.1f} MB, {len(d['results'])} "
                                    f"result(s), {d['seconds']:.1f} s)")
    return 0


def register(sub, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``report`` sub-command to ``neuralatlas``'s sub-parsers."""
    sr = sub.add_parser("report", parents=[common], help="self-contained HTML report of saved results",
                        description="Build DIR/report.html (one file, opens offline: tables, pictures, plots and "
                                    "interactive 3D views) from prepared surfaces, maps, parameterisations and "
                                    "map pairs. Give a parameterisation's map file too for its pictures.")
    sr.add_argument("results", nargs="+", metavar="RESULT", help="neuralatlas .npz result files (or collection folders)")
    sr.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for report.html")
    sr.add_argument("--title", help="page title")
    sr.add_argument("--json", action="store_true")
    from .common import InputPath, OutputDir

    sr.set_defaults(func=cmd_report, checks=[InputPath("results", "RESULT"), OutputDir("output", "-o/--output"),
                                             _folders_are_collections])
    return sr


def _folders_are_collections(args) -> None:
    from .checks import CheckError

    for p in args.results:
        if Path(p).is_dir() and not (Path(p) / "collection.npz").is_file():
            raise CheckError(f"{p}: is a folder without a collection.npz, expected a result file or a collection "
                             "folder")
