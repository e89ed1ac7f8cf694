"""``neuralatlas batch``: the same jobs over a dataset of shapes, on Ray (neuralatlas.batch)."""
from __future__ import annotations

import argparse
import sys

__all__ = ["register", "cmd_batch"]

EXIT_JOBS_FAILED = 3


def _options(args):
    from ..batch.jobs import JOB_KINDS, BatchOptions
    from ..errors import NeuralAtlasError

    jobs = tuple(j.strip() for j in args.jobs.split(",") if j.strip())
    bad = [j for j in jobs if j not in JOB_KINDS]
    if bad:
        raise NeuralAtlasError(f"--jobs: unknown job {bad[0]!r}; choose from {', '.join(JOB_KINDS)}")
    return BatchOptions(jobs=jobs, preset=args.preset, steps=args.steps, budget_s=args.budget, seed=args.seed,
                        energy=args.energy, boundary=args.boundary, eval_samples=args.eval_samples)


def _text(d: dict) -> str:
    lines = [f"batch {d['output']}: {d['ok']} of {d['jobs']} jobs ok ({d['cached']} already done), "
             f"{d['failed']} failed, {d['skipped']} skipped, in {d['seconds']:.1f} s",
             f"  table     {d['table']}", f"  summary   {d['summary']}"]
    lines += [f"  failed    {f['id']}: {f['error']}" for f in d["failed_jobs"][:20]]
    if len(d["failed_jobs"]) > 20:
        lines.append(f"  … and {len(d['failed_jobs']) - 20} more (see the table)")
    return "\n".join(lines)


def cmd_batch(args: argparse.Namespace) -> int:
    from ..batch.manifest import read_manifest
    from ..batch.runner import import_ray, run_batch
    from ..errors import NeuralAtlasError
    from .common import print_json

    options = _options(args)  # everything is checked before any work
    manifest = read_manifest(args.manifest, template=args.template)
    if args.cpus_per_task <= 0:
        raise NeuralAtlasError("--cpus-per-task must be positive")
    if args.gpus_per_task < 0:
        raise NeuralAtlasError("--gpus-per-task must be 0 or more (fractions allowed)")
    if args.num_cpus is not None and args.address:
        raise NeuralAtlasError("--num-cpus sizes a local cluster; it cannot be combined with --address")
    if args.num_cpus is not None and args.num_cpus < args.cpus_per_task:
        raise NeuralAtlasError(f"--num-cpus {args.num_cpus} is less than --cpus-per-task {args.cpus_per_task}")
    from ..batch.jobs import plan_jobs

    plan_jobs(manifest, options, sha256=lambda p: "")  # the map job's pairs, before any hashing or Ray
    import_ray()
    quiet = args.json or args.quiet
    res = run_batch(manifest, options, args.output, address=args.address, num_cpus=args.num_cpus,
                    cpus_per_task=args.cpus_per_task, gpus_per_task=args.gpus_per_task,
                    max_retries=args.max_retries, progress=not quiet, command=args.command_line)
    doc = res.to_dict()
    if args.json:
        print_json(doc)
    elif not args.quiet:
        print(_text(doc))
    elif doc["failed_jobs"]:
        print(f"neuralatlas batch: {len(doc['failed_jobs'])} job(s) failed; see {doc['table']}", file=sys.stderr)
    return 0 if not doc["failed_jobs"] else EXIT_JOBS_FAILED


def register(sub, common) -> None:
    """Add the ``batch`` sub-command to ``sub`` (argparse subparsers)."""
    from ..batch.jobs import JOB_KINDS
    from .checks import MAX_STEPS, OutputDir, count, finite, positive
    from .common import add_seed_option

    sb = sub.add_parser(
        "batch", parents=[common], help="run prepare/fit/parametrize/implicit/map over many shapes on Ray",
        description="Run jobs over a manifest of meshes on Ray (a local cluster by default, or --address). "
                    "Results are written under content keys in OUT/results/, finished jobs are skipped on a "
                    "re-run, each job's row goes to OUT/results.jsonl as it finishes and OUT/summary.html links "
                    f"every result. Exit 0 when every job succeeded, {EXIT_JOBS_FAILED} when some failed "
                    "(their rows say why), 2 for a bad manifest or option.")
    sb.add_argument("manifest", help="a folder of meshes, a glob ('data/*.obj'), or a .csv/.jsonl table with "
                                     "columns mesh[,name,keypoints,texture,target]")
    sb.add_argument("-o", "--output", required=True, help="output folder (results/, results.jsonl, summary.html)")
    sb.add_argument("--jobs", default="prepare,fit",
                    help=f"comma-separated jobs from {', '.join(JOB_KINDS)} (default prepare,fit; "
                         "dependencies are added: map and parametrize need fit, fit needs prepare)")
    sb.add_argument("--template", metavar="NAME", help="map every other shape onto this shape (the map job)")
    sb.add_argument("--preset", choices=["fast", "paper"], default="fast")
    sb.add_argument("--steps", type=count(1, MAX_STEPS), help="exact optimisation steps per job (reproducible; overrides --budget)")
    sb.add_argument("--budget", type=positive(), default=60.0, help="seconds of optimisation per job (default 60)")
    add_seed_option(sb)
    sb.add_argument("--energy", choices=["iso", "conf"], default="iso", help="parametrize and map distortion")
    sb.add_argument("--boundary", choices=["circle", "square", "free"], default="circle", help="prepare's boundary")
    sb.add_argument("--eval-samples", type=count(1), default=100_000, help="samples of each fit's evaluation")
    sb.add_argument("--address", help="join a running Ray cluster (auto, host:6379, ray://host:10001); "
                                      "default: start a local one")
    sb.add_argument("--num-cpus", type=count(1, 4096), help="CPUs of the local cluster (default: all)")
    sb.add_argument("--cpus-per-task", type=finite(0.0, 4096.0, lo_open=True), default=1.0, help="CPUs (and torch threads) per job (default 1)")
    sb.add_argument("--gpus-per-task", type=finite(0.0, 64.0), default=0.0, help="GPUs per job; fractions share a GPU")
    sb.add_argument("--max-retries", type=count(0, 100), default=3, help="Ray retries of a job whose worker died (default 3)")
    sb.add_argument("--json", action="store_true", help="print the batch's counts as JSON")
    # the manifest may be a glob, so read_manifest (in cmd_batch, before Ray) checks it
    sb.set_defaults(func=cmd_batch, checks=[OutputDir("output", "-o/--output")])
