"""The command reference ``docs/cli.md``, generated from the parsers.

    python -m neuralatlas.cli.reference -o docs/cli.md     # regenerate
    python -m neuralatlas.cli.reference --check docs/cli.md  # exit 1 when it is stale

The text depends only on the parsers (a fixed width, no terminal size), so the
test ``tests/cli/test_reference.py`` can compare it with the committed file.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

__all__ = ["render_markdown", "main"]

WIDTH = 100
_COMMON = {"help", "verbose", "debug", "quiet"}


def _usage(parser: argparse.ArgumentParser) -> str:
    fmt = argparse.HelpFormatter(prog=parser.prog, width=WIDTH)
    fmt.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups, prefix="")
    return fmt.format_help().strip()


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _option(action: argparse.Action) -> Optional[tuple[str, str, str]]:
    if action.help == argparse.SUPPRESS:
        return None
    if action.option_strings:
        names = ", ".join(f"`{s}`" for s in action.option_strings)
        if action.nargs != 0:
            mv = action.metavar or (action.dest.upper() if not action.choices else "{" + ",".join(action.choices) + "}")
            mv = " ".join(mv) if isinstance(mv, tuple) else mv
            names += f" `{mv}`" if action.nargs in (None, 1) else f" `{mv} …`"
    else:
        names = f"`{action.metavar or action.dest}`"
    help_ = action.help or ""
    if action.choices and "{" not in names:
        help_ = f"{help_} (one of: {', '.join(map(str, action.choices))})".strip()
    default = ("" if action.default is None or action.default is False or action.default == argparse.SUPPRESS
               or action.nargs == 0 else f"`{action.default}`")
    if isinstance(action.default, list):
        default = "`" + " ".join(map(str, action.default)) + "`"
    return names, _cell(help_), default


def _deprecated(parser: argparse.ArgumentParser) -> list[str]:
    from .common import _Deprecated

    return [f"`{a.option_strings[0]}` → `{a.new}`" for a in parser._actions if isinstance(a, _Deprecated)]


def render_markdown(parser: Optional[argparse.ArgumentParser] = None) -> str:
    """The reference of every sub-command as markdown."""
    from .main import build_parser

    parser = parser or build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    out = ["# Command reference", "",
           "Generated from the parsers by `python -m neuralatlas.cli.reference -o docs/cli.md`; "
           "`tests/cli/test_reference.py` fails when this file is stale.", "",
           "Every command also takes `-v/--verbose` (log to stderr), `--debug` (tracebacks) and `-q/--quiet` "
           "(no progress bars; bars are also off when stderr is not a terminal and with `--json`). "
           "Bad input, options or output paths are one line on stderr and exit code 2, before any work; "
           "a bug exits 1; Ctrl-C exits 130 and leaves the previous outputs as they were. A command's files "
           "are replaced together, only when the whole command succeeded.", "",
           "| command | what it does |", "|---|---|"]
    out += [f"| [`{name}`](#neuralatlas-{name}) | {_cell(helps.get(name, ''))} |" for name in sub.choices]
    for name, p in sub.choices.items():
        out += ["", f"## neuralatlas {name}", ""]
        if p.description:
            out += [_cell(p.description), ""]
        out += ["```", _usage(p), "```", "", "| option | meaning | default |", "|---|---|---|"]
        for a in p._actions:
            if a.dest in _COMMON:
                continue
            row = _option(a)
            if row is not None:
                out.append(f"| {row[0]} | {row[1]} | {row[2]} |")
        dep = _deprecated(p)
        if dep:
            out += ["", "Deprecated spellings (still accepted for one release, with a warning): " + ", ".join(dep)
                    + "."]
    return "\n".join(out) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m neuralatlas.cli.reference", description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", help="write the markdown here (default: stdout)")
    ap.add_argument("--check", metavar="FILE", help="exit 1 when FILE differs from the generated text")
    args = ap.parse_args(argv)
    text = render_markdown()
    if args.check:
        same = Path(args.check).is_file() and Path(args.check).read_text(encoding="utf-8") == text
        if not same:
            print(f"{args.check} is stale: run python -m neuralatlas.cli.reference -o {args.check}", file=sys.stderr)
        return 0 if same else 1
    if args.output:
        Path(args.output).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
