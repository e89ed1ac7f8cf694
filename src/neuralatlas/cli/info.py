"""``info FILE|FOLDER``: what a result is, who made it, its config, metrics, provenance and arrays."""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import InputPath, print_json

__all__ = ["register", "cmd_info"]


def _basic(path: str) -> dict:
    """The header of a result file (used while :mod:`neuralatlas.export` is not installed)."""
    from ..io.npzfile import read_npz

    p = Path(path)
    if p.is_dir():
        p = p / "collection.npz"
    _, meta = read_npz(p)
    return {"file": str(path), "kind": meta.get("kind"), "version": meta.get("version"), "arrays": meta.get("arrays"),
            "summary": meta.get("summary"), "provenance": meta.get("provenance")}


def cmd_info(args: argparse.Namespace) -> int:
    try:
        from ..export import describe, format_description
    except ImportError:
        describe = format_description = None
    if describe is not None:
        doc = describe(args.file)
        print_json(doc) if args.json else print(format_description(doc))
        return 0
    doc = _basic(args.file)
    if args.json:
        print_json(doc)
    else:
        print(f"{args.file}: neuralatlas {doc['kind']} (format version {doc['version']})")
        for k, v in (doc.get("summary") or {}).items():
            print(f"  {k:32s} {v}")
    return 0


def _folder_is_collection(args) -> None:
    from .checks import CheckError

    p = Path(args.file)
    if p.is_dir() and not (p / "collection.npz").is_file():
        raise CheckError(f"{p}: is a folder without a collection.npz, expected a result file or a collection folder")


def register(sub, common) -> None:
    si = sub.add_parser("info", parents=[common], help="describe a neuralatlas result file or collection folder",
                        description="What a result is, the command and version that made it, its config, metrics, "
                                    "provenance and arrays.")
    si.add_argument("file", metavar="FILE", help="a neuralatlas .npz result or a collection folder")
    si.add_argument("--json", action="store_true")
    si.set_defaults(func=cmd_info, checks=[InputPath("file", "FILE"), _folder_is_collection])
