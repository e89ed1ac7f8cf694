"""``neuralatlas demo`` writes its ~20 files through the output transaction: a previous demo folder
is replaced only when the whole run succeeded (issue 16 Deliver 2)."""
import shutil
from pathlib import Path

import pytest

import neuralatlas.demo as demo_mod
import neuralatlas.preparation as preparation
from neuralatlas.cli.main import main

from demo_run import demo_run


def _old_demo(folder: Path) -> dict:
    folder.mkdir(parents=True)
    files = {"report.html": b"old report", "spot_deformed.obj": b"old obj", "spot.map.npz": b"old map",
             "mine.txt": b"a user's file"}
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return files


def _state(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("exc, code", [(RuntimeError("boom in prepare"), 1), (KeyboardInterrupt(), 130)])
def test_demo_failure_keeps_the_previous_folder(tmp_path, monkeypatch, exc, code):
    """The real pipeline writes its first files (deformed spot, texture, keypoints) then fails: nothing changes."""
    out = tmp_path / "demo"
    old = _old_demo(out)

    def failing_prepare(*a, **kw):
        staged = [p for p in out.rglob("*") if p.is_file() and ".neuralatlas-tmp-" in str(p)]
        assert any(p.name == "spot_deformed.obj" for p in staged)  # the shapes stage wrote into the staging folder
        raise exc

    monkeypatch.setattr(preparation, "prepare", failing_prepare)
    assert main(["demo", "--quick", "-o", str(out), "--quiet"]) == code
    assert _state(out) == old  # byte for byte, no new file, no staging folder left
    assert sorted(p.name for p in out.iterdir()) == sorted(old)


def test_demo_failure_into_a_new_folder_leaves_nothing(tmp_path, monkeypatch):
    out = tmp_path / "new" / "demo"
    monkeypatch.setattr(preparation, "prepare", lambda *a, **kw: (_ for _ in ()).throw(RuntimeError("boom")))
    assert main(["demo", "--quick", "-o", str(out), "--quiet"]) == 1
    assert not (tmp_path / "new").exists()


def test_demo_success_replaces_the_files_and_reports_final_paths(tmp_path, monkeypatch, capsys):
    """A successful run (the shared test-budget demo's files, copied by a stand-in run_demo) lands in DIR."""
    res0, _ = demo_run()
    seen = {}

    def fake_run_demo(output, cfg, **kw):
        output = Path(output)
        seen["output"] = output
        assert output.parent == out and output.name.startswith(".neuralatlas-tmp-")
        for p in res0.output.iterdir():
            if p.is_file():
                shutil.copyfile(p, output / p.name)
        return demo_mod.DemoResult(output, output / "report.html", dict(res0.stages), list(res0.files),
                                   dict(res0.figures))

    out = tmp_path / "demo"
    old = _old_demo(out)
    monkeypatch.setattr(demo_mod, "run_demo", fake_run_demo)
    assert main(["demo", "--quick", "-o", str(out), "--json"]) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    assert d["output"] == str(out) and d["report"] == str(out / "report.html")
    new = _state(out)
    for name in res0.files + ["report.html"]:
        assert new[name] == (res0.output / name).read_bytes()
    assert new["mine.txt"] == old["mine.txt"]  # files the demo does not write are left alone
    assert not seen["output"].exists() and not [p for p in out.iterdir() if p.name.startswith(".")]
