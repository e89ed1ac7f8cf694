"""Issue 16 Deliver "fuzz suite" (CLI half): hypothesis-generated option values and paths against every
command's validation layer.

Every generated command line must end in exit 0 (validation passed, and then the parsed values really are
finite, in range and the outputs are no inputs) or exit 2 with one line on stderr and the previous output
untouched: never exit 1, never a traceback, never a hang (a hypothesis deadline per case). The validation
runs in-process through ``main(argv, dry_run=True)``: it stops where the work would start. A few real runs
of the cheap commands close the loop. ``NEURALATLAS_FUZZ_EXAMPLES`` raises the number of cases (default 300).
"""
import math
import os
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from neuralatlas.cli.checks import MAX_SEED, MAX_STEPS  # noqa: E402
from neuralatlas.cli.main import main, parse  # noqa: E402

from meshes import grid_disk  # noqa: E402

EXAMPLES = int(os.environ.get("NEURALATLAS_FUZZ_EXAMPLES", "300"))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    import torch  # noqa: F401 - imported once here, not inside the first timed case (--device resolution)

    d = tmp_path_factory.mktemp("fuzz")
    V, F = grid_disk(5)
    mesh = d / "mesh.obj"
    with open(mesh, "w") as f:
        f.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in V)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    (d / "res.npz").write_bytes(b"previous output")
    (d / "old.png").write_bytes(b"previous picture")
    (d / "kp.txt").write_text("0\n4\n20\n")
    (d / "folder").mkdir()
    (d / "plain").write_text("a file")
    os.symlink(d / "res.npz", d / "alias.npz")
    return d


NUMBERS = st.one_of(
    st.integers(-10, 10), st.integers(-2 ** 70, 2 ** 70),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "1e20", "1e7", "1e3", "-0", "0", "1", "0.5", "abc", "", "2**32",
                     "4294967295", "4294967296", "99999999999", "3.7"]),
).map(str)

IN_PATHS = ["mesh.obj", "res.npz", "kp.txt", "folder", "missing.obj", "alias.npz", "plain", "plain/x.obj"]
OUT_PATHS = ["new.npz", "res.npz", "alias.npz", "mesh.obj", "folder", "plain/x.npz", "/proc/x/o.npz",
             "sub/dir/o.npz", "o.png", "old.png", "o.obj", "o.glb", "o.ply", "o.fbx", "newdir"]

# command → (positional inputs, {option: kind}); kinds: num, in, out, dir, flag, or a list of choices
COMMANDS = {
    "prepare": (["in"], {"-o": "out", "--boundary": ["circle", "square", "free", "tri"], "--texture": "in",
                         "--cut-through": "in", "--cut-spread": "num", "--slim-iterations": "num", "--export": "out",
                         "--report": "dir"}),
    "fit": (["in"], {"-o": "out", "--budget": "num", "--steps": "num", "--seed": "num",
                     "--device": ["auto", "cpu", "bogus"], "--resume": "in", "--checkpoint": "out", "--report": "dir"}),
    "eval": (["in"], {"--samples": "num", "--resolution": "num", "--seed": "num"}),
    "export": (["in"], {"-o": "out", "--resolution": "num", "--checker": "flag"}),
    "parametrize": (["in"], {"-o": "out", "--budget": "num", "--steps": "num", "--seed": "num", "--export": "out"}),
    "info": (["in"], {}),
    "map": (["in", "in"], {"-o": "out", "--keypoints-src": "in", "--keypoints-tgt": "in", "--heldout-src": "in",
                           "--heldout-tgt": "in", "--budget": "num", "--fit-budget": "num", "--steps": "num",
                           "--seed": "num", "--export": "out", "--report": "dir",
                           "--cut-spread": ["auto", "0", "4", "-1", "nan", "x"]}),
    "transfer": (["in"], {"--points": "in", "--dense": "out", "--texture-out": "dir"}),
    "demo": ([], {"-o": "dir", "--seed": "num"}),
    "atlas": (["in"], {"-o": "out", "--budget": "num", "--steps": "num", "--samples": "num", "--points": "num",
                       "--seed": "num", "--mesh-resolution": "num", "--threshold": "num", "--texture": "in"}),
    "atlas-eval": (["in"], {"--samples": "num", "--seed": "num", "--keypoints": "in"}),
    "implicit": (["in"], {"-o": "out", "--budget": "num", "--steps": "num", "--samples": "num", "--threads": "num",
                          "--seed": "num", "--export-obj": "out", "--view": "num2"}),
    "render": (["in"], {"-o": "out", "--size": "num2", "--view": "num2", "--threads": "num", "--texture": "in"}),
    "prune": (["in"], {"-o": "out", "--amount": "num", "--rounds": "num", "--retrain-budget": "num",
                       "--steps": "num", "--seed": "num"}),
    "report": (["in"], {"-o": "dir"}),
    "collection": (["in", "in"], {"-o": "dir", "--keypoints": "in2", "--budget": "num", "--steps": "num",
                                  "--samples": "num", "--seed": "num", "--shapes-per-step": "num",
                                  "--cut-spread": ["auto", "1", "1e9"]}),
}


@st.composite
def command_lines(draw):
    name = draw(st.sampled_from(sorted(COMMANDS)))
    positional, options = COMMANDS[name]
    argv = [name] + [draw(st.sampled_from(IN_PATHS)) for _ in positional]
    for opt, kind in options.items():
        if not draw(st.booleans()) and not (opt == "-o" and draw(st.integers(0, 4))):
            continue
        if kind == "flag":
            argv.append(opt)
        elif kind == "num":
            argv += [opt, draw(NUMBERS)]
        elif kind == "num2":
            argv += [opt, draw(NUMBERS), draw(NUMBERS)]
        elif kind == "in":
            argv += [opt, draw(st.sampled_from(IN_PATHS))]
        elif kind == "in2":
            argv += [opt, draw(st.sampled_from(IN_PATHS)), draw(st.sampled_from(IN_PATHS))]
        elif kind in ("out", "dir"):
            argv += [opt, draw(st.sampled_from(OUT_PATHS))]
        else:
            argv += [opt, draw(st.sampled_from(kind))]
    if name == "prune" and "--amount" not in argv:
        argv += ["--amount", draw(NUMBERS)]
    return argv


def _abs(world: Path, argv):
    known = set(IN_PATHS) | set(OUT_PATHS)
    return [str(world / a) if a in known and not a.startswith("/") else a for a in argv]


def _snapshot(world: Path) -> dict:
    return {p.name: p.read_bytes() for p in world.iterdir() if p.is_file() and not p.is_symlink()}


def _accepted_values_are_sane(args) -> None:
    """What passed validation is what the work may start with."""
    for k, v in vars(args).items():
        for x in (v if isinstance(v, list) else [v]):
            if isinstance(x, float):
                assert math.isfinite(x), (k, x)
    if getattr(args, "steps", None) is not None:
        assert 1 <= args.steps <= MAX_STEPS
    if getattr(args, "seed", None) is not None:
        assert 0 <= args.seed <= MAX_SEED
    for k in ("budget", "fit_budget", "retrain_budget"):
        if getattr(args, k, None) is not None:
            assert 0 < getattr(args, k) < math.inf, k
    for k in ("samples", "resolution", "mesh_resolution", "rounds"):
        if getattr(args, k, None) is not None:
            assert getattr(args, k) >= 1, k
    ins = {os.path.realpath(v) for k in ("mesh", "input", "map", "result", "src", "tgt", "atlas")
           for v in [getattr(args, k, None)] if isinstance(v, str)}
    for k in ("output", "export", "dense", "checkpoint", "export_obj"):
        v = getattr(args, k, None)
        if isinstance(v, str):
            assert os.path.realpath(v) not in ins, (k, v)


@settings(max_examples=EXAMPLES, deadline=5000, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(argv=command_lines())
def test_validation_layer_exit_0_or_one_line_exit_2(world, capsys, argv):
    argv = _abs(world, argv)
    before = _snapshot(world)
    rc = main(argv, dry_run=True)
    out, err = capsys.readouterr()
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("warning:")]
    hypothesis.event(f"{argv[0]} exit {rc}")
    assert rc in (0, 2), (argv, rc, err)
    assert "Traceback" not in err, (argv, err)
    assert _snapshot(world) == before, argv                     # validation writes nothing
    assert not [p for p in world.rglob("*") if p.name in ("sub", "newdir")], argv
    if rc == 2:
        assert len(lines) == 1 and "error" in lines[0], (argv, err)
    else:
        assert lines == [], (argv, err)
        _accepted_values_are_sane(parse(argv))
        capsys.readouterr()


@settings(max_examples=max(6, EXAMPLES // 50), deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(out=st.sampled_from(["mesh.obj", "folder", "plain/x.npz", "fresh.npz", "kp.txt"]),
       slim=st.sampled_from(["0", "3", "-5", "nan", "1e12"]))
def test_real_prepare_runs_exit_0_with_output_or_2_with_old_output(world, capsys, out, slim):
    """The loop closed on a cheap command: exit 0 writes a loadable result, exit 2 leaves everything as it was."""
    from neuralatlas.prepared import PreparedSurface

    before = _snapshot(world)
    target = world / out
    rc = main(["prepare", str(world / "mesh.obj"), "-o", str(target), "--slim-iterations", slim, "--no-preview",
               "--quiet", "--json"])
    _, err = capsys.readouterr()
    hypothesis.event(f"prepare exit {rc}")
    assert rc in (0, 2) and "Traceback" not in err, (out, slim, err)
    if rc == 0:
        assert PreparedSurface.load(target).F.shape[1] == 3
        target.unlink()
    else:
        assert len(err.strip().splitlines()) == 1, err
        assert _snapshot(world) == before
