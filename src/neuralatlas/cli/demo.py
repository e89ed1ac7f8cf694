"""``demo``: the whole pipeline on the embedded spot mesh → DIR/report.html."""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import OutputDir, OutputTransaction, add_device_option, add_seed_option, progress_enabled, report, resolve_device

__all__ = ["register", "cmd_demo"]


def cmd_demo(args: argparse.Namespace) -> int:
    """prepare → fit → parametrize → map → transfer on the embedded spot mesh; DIR/report.html (neuralatlas.demo)."""
    from ..demo import demo_preset, demo_text, run_demo

    cfg = demo_preset("quick" if args.quick else "full", seed=args.seed)
    # every file is written into a staging folder inside DIR and moved into DIR only when the whole
    # run (report included) succeeded: a failure or Ctrl-C leaves a previous demo's files as they were
    with OutputTransaction() as tx:
        stage = tx.folder(args.output)
        res = run_demo(stage, cfg, progress=progress_enabled(args), command=args.command_line, device=args.device)
        res.output, res.report = Path(args.output), Path(tx.final(res.report))
    report(args, res.to_dict(), demo_text)
    return 0


def register(sub, common) -> None:
    sd = sub.add_parser("demo", parents=[common], help="the whole pipeline on the embedded spot mesh → DIR/report.html",
                        description="prepare → fit → parametrize → surface-to-surface map (with keypoints) onto a "
                                    "deformed spot → texture transfer, then a self-contained DIR/report.html.")
    sd.add_argument("-o", "--output", default="out/demo", help="output folder (default out/demo)")
    sd.add_argument("--quick", action="store_true", help="short budgets: 50 s of training instead of 390 s")
    add_seed_option(sd)
    add_device_option(sd)
    sd.add_argument("--json", action="store_true")
    sd.set_defaults(func=cmd_demo, checks=[OutputDir("output", "-o/--output"), _device_rule])


def _device_rule(args) -> None:
    args.device = resolve_device(args.device)
