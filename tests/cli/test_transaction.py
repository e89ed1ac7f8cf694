"""Issue 16 Deliver 2: a command's outputs are replaced together, only on success; SIGINT keeps the old ones."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from neuralatlas.cli.main import main
from neuralatlas.cli.transaction import OutputTransaction

from meshes import grid_disk


def _snapshot(*paths):
    return {str(p): Path(p).read_bytes() for p in paths}


def _leftovers(folder: Path):
    return [p for p in folder.rglob("*") if ".tmp-" in p.name or ".neuralatlas-tmp-" in p.name or ".old-" in p.name]


def test_commit_replaces_all_and_failure_keeps_all(tmp_path):
    a, b, rep = tmp_path / "a.npz", tmp_path / "a.png", tmp_path / "rep"
    a.write_bytes(b"old a")
    b.write_bytes(b"old b")
    rep.mkdir()
    (rep / "report.html").write_text("old report")
    (rep / "keep.txt").write_text("not ours")
    old = _snapshot(a, b, rep / "report.html")
    for exc in (RuntimeError("boom"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with OutputTransaction() as tx:
                tx.path(a).write_bytes(b"new a")
                (tx.folder(rep) / "report.html").write_text("new report")
                raise exc
        assert _snapshot(a, b, rep / "report.html") == old and not _leftovers(tmp_path)
    with OutputTransaction() as tx:
        tx.path(a).write_bytes(b"new a")
        tx.path(b).write_bytes(b"new b")
        (tx.folder(rep) / "report.html").write_text("new report")
        (tx.folder(tmp_path / "made" / "here") / "x.obj").write_text("o")
        assert tx.final(tx.path(a)) == a
    assert a.read_bytes() == b"new a" and b.read_bytes() == b"new b"
    assert (rep / "report.html").read_text() == "new report" and (rep / "keep.txt").read_text() == "not ours"
    assert (tmp_path / "made" / "here" / "x.obj").read_text() == "o" and not _leftovers(tmp_path)


def test_a_failed_rename_undoes_the_commit(tmp_path, monkeypatch):
    a, b = tmp_path / "a.npz", tmp_path / "b.png"
    a.write_bytes(b"old a")
    b.write_bytes(b"old b")
    real = os.replace
    calls = []

    def flaky(src, dst):
        calls.append(dst)
        if Path(dst) == b and ".tmp-" in Path(src).name:  # the new b.png cannot be put in place
            raise OSError("disk full")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(OSError):
        with OutputTransaction() as tx:
            tx.path(a).write_bytes(b"new a")
            tx.path(b).write_bytes(b"new b")
    monkeypatch.setattr(os, "replace", real)
    assert a.read_bytes() == b"old a" and b.read_bytes() == b"old b" and not _leftovers(tmp_path)


def test_no_temporaries_when_nothing_was_made(tmp_path):
    with pytest.raises(ValueError):
        with OutputTransaction() as tx:
            tx.path(tmp_path / "new" / "x.npz")
            raise ValueError
    assert not (tmp_path / "new").exists()


# -- SIGINT during a real ``fit`` over an existing output -------------------------------------------------------------
@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    V, F = grid_disk(7)
    mesh = d / "disk.obj"
    with open(mesh, "w") as f:
        f.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in V)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    out = d / "f.npz"
    assert main(["fit", str(mesh), "-o", str(out), "--steps", "3", "--seed", "1", "--quiet"]) == 0
    return mesh, out, out.with_suffix(".png")


def _consistent_new(out: Path, png: Path, old: dict) -> bool:
    """Both outputs replaced, complete and readable (the new run's)."""
    from PIL import Image

    from neuralatlas.maps.surface_map import NeuralSurfaceMap

    new = _snapshot(out, png)
    if new[str(out)] == old[str(out)] or new[str(png)] == old[str(png)]:
        return False
    NeuralSurfaceMap.load(out)
    Image.open(png).verify()
    return True


def _sigint(*_a, **_k):
    os.kill(os.getpid(), signal.SIGINT)


@pytest.fixture()
def default_sigint():
    """Python's own SIGINT handler, as a fresh `neuralatlas` process has it: a library used by an earlier test
    in this process (Ray's driver) can leave its own, and then SIGINT raises no KeyboardInterrupt."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize("where", ["training", "after-save", "during-commit"])
def test_sigint_in_process_keeps_old_or_commits_whole(fitted, monkeypatch, capsys, where, default_sigint):
    mesh, out, png = fitted
    old = _snapshot(out, png)
    import neuralatlas.maps.fit as fit_mod
    import neuralatlas.viz.maps as viz_maps

    if where == "training":
        real_fit = fit_mod.fit_surface_map

        def fit_then_sigint(*a, **k):
            k["callback"] = lambda step, net: _sigint() if step == 2 else None
            return real_fit(*a, **k)

        monkeypatch.setattr("neuralatlas.maps.fit_surface_map", fit_then_sigint)
    elif where == "after-save":  # the npz is written (to its temporary), the preview not yet
        real_render = viz_maps.render_error_map
        monkeypatch.setattr(viz_maps, "render_error_map", lambda *a, **k: (_sigint(), real_render(*a, **k))[1])
    else:  # SIGINT while the renames run: deferred until both outputs are in place
        real_replace = os.replace
        state = {"sent": False}

        def replace_and_sigint(src, dst):
            if not state["sent"] and Path(dst) in (out, png):
                state["sent"] = True
                _sigint()
            return real_replace(src, dst)

        monkeypatch.setattr(os, "replace", replace_and_sigint)
    rc = main(["fit", str(mesh), "-o", str(out), "--steps", "4", "--seed", "2", "--quiet", "--json"])
    assert rc == 130, capsys.readouterr().err
    if where == "during-commit":
        assert _consistent_new(out, png, old)
    else:
        assert _snapshot(out, png) == old
    assert not _leftovers(out.parent)


def test_sigint_subprocess_at_several_times(fitted):
    """A real Ctrl-C at several moments of a short fit: old files byte for byte, or both new and complete."""
    mesh, out, png = fitted
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    seen = set()
    for delay in (1.0, 3.0, 5.0):
        old = _snapshot(out, png)
        p = subprocess.Popen([sys.executable, "-m", "neuralatlas", "fit", str(mesh), "-o", str(out), "--steps", "60",
                              "--seed", str(int(delay)), "--quiet"], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        assert p.returncode in (0, 130, -signal.SIGINT), err
        assert "Traceback" not in err, err
        if _snapshot(out, png) == old:
            seen.add("old")
        else:
            assert _consistent_new(out, png, old), err
            seen.add("new")
        assert not _leftovers(out.parent)
    assert seen


def test_export_of_a_map_as_obj_and_ply(fitted, capsys):
    """``export RESULT -o FILE``: a fitted map's mesh of φ (OBJ as before, PLY/GLB through trimesh), UVs in [0, 1]²."""
    import json

    import numpy as np
    import trimesh

    _, out, _ = fitted
    for name in ("phi.obj", "phi.ply"):
        target = out.parent / name
        assert main(["export", str(out), "-o", str(target), "--resolution", "12", "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        m = trimesh.load(target, process=False, force="mesh")
        assert len(m.faces) == doc["faces"] > 0 and len(m.vertices) == doc["vertices"]
        if name.endswith(".ply"):
            uv = np.asarray(m.visual.uv)
            assert uv.min() >= -1e-9 and uv.max() <= 1 + 1e-9
    assert not _leftovers(out.parent)
