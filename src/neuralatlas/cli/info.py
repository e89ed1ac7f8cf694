"""``info FILE|FOLDER``: what a result is, who made it, its config, metrics, provenance and arrays."""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import InputPath, print_json

__all__ = ["register", "cmd_info"]


def cmd_info(args: argparse.Namespace) -> int:
    from ..export import describe, format_description

    doc = describe(args.file)
    print_json(doc) if args.json else print(format_description(doc))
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
