"""Issue 16 (items 1, 4, 5, 7, 13) and issue 15 (vocabulary, --device): every command checks its inputs,
options and output paths before any work, with exit 2 and one line naming the option or file."""
import os
import time

import pytest

from neuralatlas.cli.main import main

from meshes import grid_disk


def _obj(path, V, F):
    with open(path, "w") as f:
        f.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in V)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    return path


@pytest.fixture
def files(tmp_path):
    """A mesh, a fake result .npz (validation never opens it), a keypoint file and a plain folder."""
    mesh = _obj(tmp_path / "disk.obj", *grid_disk(6))
    npz = tmp_path / "P.npz"
    npz.write_bytes(b"previous result")
    kp = tmp_path / "kp.txt"
    kp.write_text("0\n5\n30\n")
    folder = tmp_path / "folder"
    folder.mkdir()
    return {"mesh": str(mesh), "npz": str(npz), "kp": str(kp), "dir": str(folder), "tmp": tmp_path}


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    return [line for line in err if not line.startswith("warning:")]


def check_rejected(capsys, argv, *words):
    """exit 2, one line on stderr, naming what was wrong; validated only (no work is started)."""
    rc = main([str(a) for a in argv], dry_run=True)
    lines = _err(capsys)
    assert rc == 2, (argv, lines)
    assert len(lines) == 1 and "Traceback" not in lines[0], (argv, lines)
    for w in words:
        assert w in lines[0], (argv, lines[0], w)
    return lines[0]


# -- item 7: bad option values are exit 2 before any work --------------------------------------------------
BAD_OPTIONS = [
    (["eval", "{npz}", "--samples", "0"], "--samples"),
    (["render", "{npz}", "-o", "{tmp}/r.png", "--size", "0", "0"], "--size"),
    (["render", "{npz}", "-o", "{tmp}/r.png", "--view", "nan", "inf"], "--view"),
    (["fit", "{mesh}", "-o", "{tmp}/f.npz", "--budget", "nan"], "--budget"),
    (["fit", "{mesh}", "-o", "{tmp}/f.npz", "--budget", "0"], "--budget"),
    (["fit", "{mesh}", "-o", "{tmp}/f.npz", "--budget", "inf"], "--budget"),
    (["fit", "{mesh}", "-o", "{tmp}/f.npz", "--seed", "-1"], "--seed"),
    (["fit", "{mesh}", "-o", "{tmp}/f.npz", "--seed", str(2 ** 32)], "--seed"),
    (["fit", "{mesh}", "-o", "{tmp}/f.npz", "--device", "bogus"], "--device"),
    (["prepare", "{mesh}", "-o", "{tmp}/.npz"], "no name before .npz"),
    (["map", "{mesh}", "{mesh}", "-o", "{tmp}/.NPZ"], "no name before .NPZ"),
    (["fit", "{mesh}", "-o", "{tmp}/f.npz", "--steps", "-3"], "--steps"),
    (["fit", "{mesh}", "-o", "{tmp}/f.npz", "--steps", "1e20"], "--steps"),
    (["implicit", "{mesh}", "-o", "{tmp}/i.npz", "--samples", "0"], "--samples"),
    (["implicit", "{mesh}", "-o", "{tmp}/i.npz", "--threads", "-1"], "--threads"),
    (["atlas-eval", "{npz}", "--samples", "-5"], "--samples"),
    (["atlas-eval", "{npz}", "--samples", "0"], "--samples"),
    (["export", "{npz}", "-o", "{tmp}/e.obj", "--resolution", "-4"], "--resolution"),
    (["prepare", "{mesh}", "-o", "{tmp}/p.npz", "--slim-iterations", "-5"], "--slim-iterations"),
    (["prepare", "{mesh}", "-o", "{tmp}/p.npz", "--slim-iterations", "99999999999"], "--slim-iterations"),
    (["map", "{mesh}", "{mesh}", "-o", "{tmp}/m.npz", "--fit-budget", "-1"], "--fit-budget"),
    (["prune", "{npz}", "--amount", "2", "-o", "{tmp}/q.npz"], "--amount"),
    (["atlas", "{mesh}", "-o", "{tmp}/a.npz", "--mesh-resolution", "0"], "--mesh-resolution"),
    (["collection", "{mesh}", "{mesh}", "--keypoints", "{kp}", "{kp}", "-o", "{tmp}/c", "--steps", "0"], "--steps"),
    (["prepare", "{mesh}", "-o", "{tmp}/p.npz", "--cut-through", "{kp}", "--cut-spread", "-1"], "--cut-spread"),
    (["prepare", "{mesh}", "-o", "{tmp}/p.npz", "--cut-through", "{kp}", "--cut-spread", "nan"], "--cut-spread"),
    (["prepare", "{mesh}", "-o", "{tmp}/p.npz", "--cut-spread", "1"], "--cut-spread"),   # no cut to spread
    (["map", "{mesh}", "{mesh}", "-o", "{tmp}/m.npz", "--cut-spread", "1"], "--cut-spread"),
    (["map", "{mesh}", "{mesh}", "-o", "{tmp}/m.npz", "--keypoints-src", "{kp}", "--keypoints-tgt", "{kp}",
      "--cut-spread", "inf"], "--cut-spread"),
    (["collection", "{mesh}", "{mesh}", "--keypoints", "{kp}", "{kp}", "-o", "{tmp}/c", "--cut-spread", "-0.5"],
     "--cut-spread"),
    (["collection", "{mesh}", "{mesh}", "--keypoints", "{kp}", "{kp}", "-o", ""], "empty name"),
    (["map", "{mesh}", "{mesh}", "-o", "{tmp}/m.npz", "--report", " "], "empty name"),
]


@pytest.mark.parametrize("argv,option", BAD_OPTIONS, ids=[" ".join(a[:1] + a[3:]) for a, _ in BAD_OPTIONS])
def test_bad_option_values_exit_2_naming_the_option(files, capsys, argv, option):
    check_rejected(capsys, [a.format(**files) for a in argv], option)


# -- item 1: an output equal to an input ---------------------------------------------------------------------
def test_output_equal_to_input_is_refused(files, capsys):
    f = files
    check_rejected(capsys, ["fit", f["npz"], "-o", f["npz"]], "overwrite the input")
    link = f["tmp"] / "link.npz"
    os.symlink(f["npz"], link)  # the same file under another name
    check_rejected(capsys, ["fit", f["npz"], "-o", link], "overwrite the input")
    check_rejected(capsys, ["transfer", f["npz"], "--dense", f["npz"]], f["npz"])
    check_rejected(capsys, ["prepare", f["mesh"], "-o", f["mesh"]], "--output")           # not a .npz …
    check_rejected(capsys, ["export", f["npz"], "-o", f["npz"]], ".obj")                 # … not a mesh
    check_rejected(capsys, ["render", f["npz"], "-o", f["npz"]], ".png")
    png = f["tmp"] / "P.png"
    png.write_bytes(b"x")   # prepare writes X.png beside X.npz: that preview may not be an input either
    check_rejected(capsys, ["prepare", f["mesh"], "-o", f["tmp"] / "P.npz", "--texture", png], "overwrite the input")
    assert (f["tmp"] / "P.npz").read_bytes() == b"previous result"


# -- items 4, 5: output paths checked before the work -------------------------------------------------------------
def test_output_paths_checked_up_front(files, capsys):
    f = files
    check_rejected(capsys, ["map", f["mesh"], f["mesh"], "-o", "/proc/m.npz"], "/proc")
    existing = f["tmp"] / "existing_file"
    existing.write_text("x")
    check_rejected(capsys, ["collection", f["mesh"], f["mesh"], "--keypoints", f["kp"], f["kp"], "-o", existing],
                   "is a file, expected a folder")
    check_rejected(capsys, ["atlas", f["mesh"], "-o", f["tmp"] / "a.obj"], ".npz")
    check_rejected(capsys, ["fit", f["mesh"], "-o", f["tmp"] / "f.npz", "--report", "/proc/x"], "--report")
    check_rejected(capsys, ["fit", f["mesh"], "-o", f["dir"]], "is a folder")
    check_rejected(capsys, ["prepare", f["mesh"], "-o", existing / "sub" / "p.npz"], "is a file")
    check_rejected(capsys, ["prepare", f["mesh"], "-o", f["tmp"] / "p.npz", "--export", f["tmp"] / "p.fbx"],
                   "--export", ".obj")
    assert not (f["tmp"] / "f.npz").exists()


def test_map_missing_target_fails_before_fitting_the_source(files, capsys, monkeypatch):
    def no_fit(*a, **k):
        raise AssertionError("the source was fitted before the target was checked")

    monkeypatch.setattr("neuralatlas.cli.maps.map_for", no_fit)
    rc = main(["map", files["mesh"], str(files["tmp"] / "missing.obj"), "-o", str(files["tmp"] / "m.npz"),
               "--fit-budget", "30"])
    lines = _err(capsys)
    assert rc == 2 and len(lines) == 1 and "missing.obj" in lines[0] and "TGT" in lines[0]
    check_rejected(capsys, ["map", files["mesh"], files["mesh"], "-o", files["tmp"] / "m.npz",
                            "--keypoints-src", files["kp"]], "--keypoints-tgt")
    check_rejected(capsys, ["map", files["mesh"], files["mesh"], "-o", files["tmp"] / "m.npz",
                            "--heldout-src", files["kp"], "--heldout-tgt", files["tmp"] / "nope.txt"], "nope.txt")


# -- item 13: a folder where a file is expected says so --------------------------------------------------------------
def test_a_folder_is_not_no_such_file(files, capsys):
    for argv in (["info", files["dir"]], ["report", files["dir"], "-o", files["tmp"] / "r"],
                 ["transfer", files["dir"], "--points", files["kp"]],
                 ["prepare", files["dir"], "-o", files["tmp"] / "p.npz"], ["eval", files["dir"]]):
        line = check_rejected(capsys, argv, "folder")
        assert "no such file" not in line
    check_rejected(capsys, ["info", files["tmp"] / "nothing.npz"], "no such file")


def test_warning_printed_once(capsys):
    """The map's contradictory-keypoint warning went through the logger and the CLI (twice)."""
    import logging

    from neuralatlas.cli.common import WarnOnce, warn

    handler = logging.StreamHandler()  # the handler main() installs, with its filter
    handler.addFilter(WarnOnce())
    log = logging.getLogger("neuralatlas.maps.pair")
    log.addHandler(handler)
    try:
        msg = f"keypoints 0 and 3 are contradictory ({time.time()})"
        log.warning(msg)
        warn(msg)
        warn(msg)
    finally:
        log.removeHandler(handler)
    assert capsys.readouterr().err.count(msg) == 1


# -- issue 15 item 4: one vocabulary, --device ------------------------------------------------------------------------
def test_device_cuda_without_cuda_is_exit_2(files, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    for argv in (["fit", files["mesh"], "-o", files["tmp"] / "f.npz", "--device", "cuda"],
                 ["atlas", files["mesh"], "-o", files["tmp"] / "a.npz", "--device", "cuda"],
                 ["map", files["mesh"], files["mesh"], "-o", files["tmp"] / "m.npz", "--device", "cuda"]):
        rc = main([str(a) for a in argv])  # not a dry run: it must stop before the work
        lines = _err(capsys)
        assert rc == 2 and len(lines) == 1 and "--device cuda" in lines[0], lines
    assert not (files["tmp"] / "f.npz").exists()


def test_old_spellings_warn_and_work(files, capsys):
    from neuralatlas.cli.main import parse

    cases = [(["atlas", files["mesh"], "-o", files["tmp"] / "a.npz", "--points", "64"], "samples", 64),
             (["atlas-eval", files["npz"], "--points", "100"], "samples", 100),
             (["implicit", files["mesh"], "-o", files["tmp"] / "i.npz", "--points", "3000"], "samples", 3000),
             (["map", files["mesh"], files["mesh"], "-o", files["tmp"] / "m.npz", "--cut-src", files["kp"]],
              "cut_through_src", files["kp"])]
    for argv, dest, value in cases:
        args = parse([str(a) for a in argv])
        assert getattr(args, dest) == value
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "deprecated" in err[0], err
    # the new spellings are quiet
    args = parse(["atlas", files["mesh"], "-o", str(files["tmp"] / "a.npz"), "--samples", "64"])
    assert args.samples == 64 and capsys.readouterr().err == ""


def test_every_stochastic_command_has_seed_and_trainers_have_device():
    from neuralatlas.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    opts = {name: {s for a in p._actions for s in a.option_strings} for name, p in sub.items()}
    for name in ("fit", "parametrize", "map", "collection", "atlas", "atlas-eval", "implicit", "prune", "demo"):
        assert "--seed" in opts[name], name
    for name in ("fit", "parametrize", "map", "collection", "atlas", "implicit", "render", "prune", "demo"):
        assert "--device" in opts[name], name
    for name, o in opts.items():
        assert "--quiet" in o, name
    for name in ("prepare", "parametrize", "atlas", "collection", "map"):
        assert {"--export", "--checker"} <= opts[name], name
    assert "--cut-through" in opts["prepare"]
    assert {"--keypoints-src", "--keypoints-tgt", "--cut-through-src", "--cut-through-tgt", "--heldout-src",
            "--heldout-tgt"} <= opts["map"]
    assert {"--keypoints", "--cut-through", "--heldout"} <= opts["collection"]
    for name in ("atlas", "atlas-eval", "implicit"):
        assert "--samples" in opts[name], name


def test_good_command_lines_validate(files, capsys):
    f = files
    for argv in (["prepare", f["mesh"], "-o", f["tmp"] / "new" / "deeper" / "p.npz", "--cut-through", f["kp"]],
                 ["fit", f["mesh"], "-o", f["tmp"] / "f.npz", "--steps", "1e3", "--seed", "4294967295"],
                 ["transfer", f["npz"], "--points", f["kp"]],
                 ["collection", f["mesh"], f["mesh"], "--keypoints", f["kp"], f["kp"], "-o", f["tmp"] / "c"]):
        assert main([str(a) for a in argv], dry_run=True) == 0, (argv, capsys.readouterr().err)
    assert not (f["tmp"] / "new").exists()  # validation creates nothing


def test_export_option_is_checked_before_work(files, capsys):
    import importlib.util

    argv = ["prepare", files["mesh"], "-o", files["tmp"] / "p.npz", "--export", files["tmp"] / "mesh_uv.obj"]
    if importlib.util.find_spec("neuralatlas.export") is None:
        check_rejected(capsys, argv, "--export", "not available")
    else:
        assert main([str(a) for a in argv], dry_run=True) == 0
    # the OBJ's sidecars may not overwrite an input or another output either
    check_rejected(capsys, ["prepare", files["mesh"], "-o", files["tmp"] / "q.npz", "--export",
                            files["tmp"] / "q.obj"], "q.png")
    check_rejected(capsys, ["map", files["mesh"], files["mesh"], "-o", files["tmp"] / "m.npz", "--export",
                            files["mesh"]], "overwrite the input")


def test_atlas_bad_texture_fails_before_training_and_keeps_the_old_atlas(files, capsys, monkeypatch):
    """Issue 16 item 4: ``atlas --texture BAD`` left a new a.npz and an empty mesh folder behind."""
    def no_training(*a, **k):
        raise AssertionError("the atlas was trained before the texture was read")

    monkeypatch.setattr("neuralatlas.atlas.train.fit_atlas", no_training)
    old = files["tmp"] / "a.npz"
    old.write_bytes(b"old atlas")
    bad = files["tmp"] / "bad.png"
    bad.write_text("not an image")
    rc = main(["atlas", files["mesh"], "-o", str(old), "--texture", str(bad), "--steps", "50"])
    lines = _err(capsys)
    assert rc == 2 and len(lines) == 1 and "bad.png" in lines[0], lines
    assert old.read_bytes() == b"old atlas" and not (files["tmp"] / "a_meshes").exists()


def test_an_objs_texture_and_material_are_inputs(tmp_path, capsys):
    """`prepare spot.obj --export spot_texture.obj` used to overwrite spot_texture.png (the texture read with
    spot.obj) and exit 0; an OBJ's mtllib, its map_Kd image and the STEM_texture.png beside it are inputs."""
    V, F = grid_disk(6)
    body = "".join(f"v {x:.9g} {y:.9g} {z:.9g}\nvt {x:.9g} {y:.9g}\n" for x, y, z in V)
    body += "".join(f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}\n" for a, b, c in F)
    (tmp_path / "spot.obj").write_text(body)
    (tmp_path / "spot_texture.png").write_bytes(b"the input's texture")
    (tmp_path / "lib.obj").write_text("mtllib mats.mtl\n" + body)
    (tmp_path / "mats.mtl").write_text("newmtl m\nmap_Kd skin.png\n")
    (tmp_path / "skin.png").write_bytes(b"the material's image")
    t = tmp_path
    check_rejected(capsys, ["prepare", t / "spot.obj", "-o", t / "q.npz", "--export", t / "spot_texture.obj"],
                   "spot_texture.png", "overwrite the input")
    check_rejected(capsys, ["prepare", t / "spot.obj", "-o", t / "spot_texture.npz"], "spot_texture.png", "input")
    check_rejected(capsys, ["prepare", t / "lib.obj", "-o", t / "q.npz", "--export", t / "skin.obj"], "skin.png")
    check_rejected(capsys, ["prepare", t / "lib.obj", "-o", t / "q.npz", "--export", t / "mats.obj"], "mats.mtl")
    assert (t / "spot_texture.png").read_bytes() == b"the input's texture"
    assert (t / "skin.png").read_bytes() == b"the material's image" and (t / "mats.mtl").read_text().startswith("new")
    # an OBJ without UVs does not claim a PNG beside it (an old preview may be overwritten)
    _obj(t / "plain.obj", V, F)
    (t / "plain.png").write_bytes(b"old preview")
    assert main(["prepare", str(t / "plain.obj"), "-o", str(t / "plain.npz")], dry_run=True) == 0


def test_an_obj_with_odd_material_lines_still_validates(tmp_path):
    """mtllib lines naming a folder, a missing file or a name with a NUL byte are not inputs and crash nothing."""
    V, F = grid_disk(4)
    (tmp_path / "sub").mkdir()
    body = "mtllib sub\nmtllib missing.mtl\nmtllib bad\x00name.mtl\nmtllib\n"
    body += "".join(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in V)
    body += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    (tmp_path / "m.obj").write_text(body)
    (tmp_path / "odd.mtl").write_text("map_Kd sub\nmap_Kd bad\x00.png\nmap_Kd\n")
    (tmp_path / "m2.obj").write_text("mtllib odd.mtl\n" + body)
    for m in ("m.obj", "m2.obj"):
        assert main(["prepare", str(tmp_path / m), "-o", str(tmp_path / "q.npz")], dry_run=True) == 0


def test_files_written_into_an_output_folder_may_not_be_inputs(files, capsys):
    """collection writes DIR/collection.npz and DIR/collection.png, --report writes DIR/report.html."""
    f = files
    out = f["tmp"] / "col"
    out.mkdir()
    for name in ("collection.npz", "collection.png"):
        kp = out / name
        kp.write_text("0\n5\n30\n")
        check_rejected(capsys, ["collection", f["mesh"], f["mesh"], "--keypoints", f["kp"], kp, "-o", out],
                       "overwrite the input", name)
        assert kp.read_text() == "0\n5\n30\n"
        kp.unlink()
    rep = f["tmp"] / "rep"
    rep.mkdir()
    (rep / "report.html").write_text("0\n5\n30\n")
    check_rejected(capsys, ["prepare", f["mesh"], "-o", f["tmp"] / "p.npz", "--cut-through", rep / "report.html",
                            "--report", rep], "overwrite the input", "--report")
    check_rejected(capsys, ["map", f["mesh"], f["mesh"], "-o", f["tmp"] / "m.npz", "--keypoints-src",
                            rep / "report.html", "--keypoints-tgt", f["kp"], "--report", rep], "--report")


def test_cut_keypoint_counts_are_checked_before_any_mesh_is_prepared(files, capsys, monkeypatch):
    def no_work(*a, **k):
        raise AssertionError("a mesh was prepared before the cut keypoints were checked")

    for name in ("map_for", "prepared_for_cut_spread"):
        monkeypatch.setattr(f"neuralatlas.cli.maps.{name}", no_work)
        monkeypatch.setattr(f"neuralatlas.cli.collection.{name}", no_work)
    f = files
    four = f["tmp"] / "four.txt"
    four.write_text("0\n5\n30\n40\n")
    for argv in (["map", f["mesh"], f["mesh"], "-o", f["tmp"] / "m.npz", "--cut-through-src", f["kp"],
                  "--cut-through-tgt", four],
                 ["map", f["mesh"], f["mesh"], "-o", f["tmp"] / "m.npz", "--cut-through-src", f["kp"]],
                 ["collection", f["mesh"], f["mesh"], "--keypoints", f["kp"], f["kp"], "--cut-through", f["kp"], four,
                  "-o", f["tmp"] / "c"]):
        rc = main([str(a) for a in argv])
        lines = _err(capsys)
        assert rc == 2 and len(lines) == 1 and "different numbers of keypoints" in lines[0], (argv, lines)
    assert not (f["tmp"] / "m.npz").exists() and not (f["tmp"] / "c").exists()


def test_a_cut_spread_for_inputs_that_are_cut_already_is_said(files, capsys, monkeypatch):
    def stop(*a, **k):   # no map is fitted: the warning comes before any work
        raise KeyboardInterrupt

    monkeypatch.setattr("neuralatlas.cli.maps.map_for", stop)
    rc = main(["map", files["npz"], files["mesh"], "-o", str(files["tmp"] / "m.npz"), "--keypoints-src", files["kp"],
               "--keypoints-tgt", files["kp"], "--cut-spread", "2"])
    assert rc == 130 and "warning: --cut-spread only shapes the cut of a mesh" in capsys.readouterr().err
    assert not (files["tmp"] / "m.npz").exists()


def test_a_whole_number_out_of_range_names_its_exact_bounds(files, capsys):
    assert main(["fit", files["mesh"], "-o", str(files["tmp"] / "f.npz"), "--seed", str(2 ** 32)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "give 0 ≤ N ≤ 4294967295" in err[0]     # not 4.29497e+09
