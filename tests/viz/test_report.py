"""The self-contained HTML report: tables, embedded images, 3D scenes, no network, atomic writes."""
from __future__ import annotations

import base64
import html as htmllib
import io
import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from meshes import sphere
from neuralatlas.errors import NeuralAtlasError
from neuralatlas.viz import report as report_mod
from neuralatlas.viz.report import Report, ReportError, png_bytes

# Attributes and CSS that make a browser load something.
_LOADING = re.compile(r"""(?:\bsrc\s*=\s*["']?|\bhref\s*=\s*["']?|url\(\s*["']?|@import\s+["']?)\s*(https?:|//)""",
                      re.IGNORECASE)


def _img_payloads(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)]


def test_table_of_dict_rows_keeps_baselines_side_by_side():
    rep = Report("t")
    rep.add_table("metrics", {"ours": {"d_iso": 1.23456789, "flips": 0},
                              "SLIM": {"d_iso": 1.5, "flips": 12345}}, note="lower is better")
    page = rep.to_html()
    table = page[page.index("<table><thead>"):page.index("</table>", page.index("<table><thead>"))]
    rows = re.findall(r"<tr>(.*?)</tr>", table)
    assert len(rows) == 3  # header + two rows
    assert re.findall(r"<th>(.*?)</th>", rows[0]) == ["", "d_iso", "flips"]
    cells = [re.findall(r"<t[hd][^>]*>(.*?)</t[hd]>", r) for r in rows[1:]]
    assert cells[0] == ["ours", "1.235", "0"]
    assert cells[1][0] == "SLIM" and cells[1][1] == "1.5"
    assert htmllib.unescape(cells[1][2]).replace("\u2009", "") == "12345"
    assert "lower is better" in page


def test_table_of_list_rows_unions_columns_and_marks_missing():
    rep = Report("t")
    rep.add_table(None, [{"a": 1, "b": float("nan")}, {"a": 2e-9, "c": None, "d": "x<y"}])
    page = rep.to_html()
    head = re.findall(r"<thead><tr>(.*?)</tr></thead>", page)[0]
    assert re.findall(r"<th>(.*?)</th>", head) == ["a", "b", "c", "d"]
    assert "nan" in page and "2.000e-09" in page and "–" in page
    assert "x&lt;y" in page and "x<y" not in page  # escaped


@pytest.mark.parametrize("rows", [[], {}, "abc", [1, 2], [{}]])
def test_bad_tables_are_refused(rows):
    with pytest.raises(ReportError):
        Report("t").add_table("x", rows)


def test_images_from_array_bytes_and_path_are_embedded(tmp_path):
    from PIL import Image

    img = np.zeros((20, 30, 3), np.uint8)
    img[5:10, 3:7] = (255, 0, 0)
    p = tmp_path / "a.png"
    Image.fromarray(img).save(p)
    rep = Report("t")
    rep.add_image("array", img, caption="cap")
    rep.add_image("bytes", p.read_bytes())
    rep.add_image("path", p)
    rep.add_image("rgba float", np.ones((4, 4, 4)) * 0.5)
    page = rep.to_html()
    payloads = _img_payloads(page)
    assert len(payloads) == 4
    for data in payloads[:3]:
        back = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
        np.testing.assert_array_equal(back, img)
    assert np.asarray(Image.open(io.BytesIO(payloads[3]))).shape == (4, 4, 4)
    assert "<figcaption>cap</figcaption>" in page


@pytest.mark.parametrize("bad", [b"GIF89a....", np.zeros((3, 3, 2), np.uint8), np.zeros((0, 3, 3), np.uint8),
                                 np.full((2, 2, 3), 300.0), "/no/such/file.png"])
def test_bad_images_are_refused(bad):
    with pytest.raises(ReportError):
        png_bytes(bad)


def test_figure_is_embedded_and_closed():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [0, 1])
    n = len(plt.get_fignums())
    rep = Report("t")
    rep.add_figure("plot", fig)
    assert len(plt.get_fignums()) == n - 1
    from PIL import Image

    (data,) = _img_payloads(rep.to_html())
    w, h = Image.open(io.BytesIO(data)).size
    assert 150 < w < 400 and 100 < h < 300


def test_text_markup_is_escaped_and_minimal():
    rep = Report("<title>", command="neuralatlas fit a.obj -o 'b c.npz'", parameters={"preset": "fast", "budget": 10.0})
    rep.add_section("Section <1>", "intro")
    rep.add_text("t", "a **b** `c<d>`\n\n- one\n- two\n\n<script>alert(1)</script>")
    page = rep.to_html()
    assert "<strong>b</strong>" in page and "<code>c&lt;d&gt;</code>" in page
    assert "<ul><li>one</li><li>two</li></ul>" in page
    assert "<script>alert(1)" not in page and "&lt;script&gt;alert(1)" in page
    assert "<title>&lt;title&gt;</title>" in page
    assert "neuralatlas fit a.obj -o &#x27;b c.npz&#x27;" in page
    assert rep.headings == ["Section <1>", "t"]


def _scene_docs(page: str) -> list[dict]:
    m = re.search(r"window\.__naScenes = (\[.*?\]);", page, re.S)
    assert m, "no scenes in the page"
    out = []
    for b64 in json.loads(m.group(1)):
        with zipfile.ZipFile(io.BytesIO(base64.b64decode(b64))) as z:
            out.append(json.loads(z.read("index.json")))
    return out


def _walk(node):
    yield node
    for d in node.get("dependencies", []):
        yield from _walk(d)


def test_mesh_views_embed_vtkjs_and_distinct_scenes():
    V, F = sphere(2)
    rep = Report("t")
    rep.add_mesh("scalars", V, F, scalars=V[:, 2], scalar_label="height", points=V[:3], lines=F[:4, :2])
    tex = np.zeros((16, 16, 3), np.uint8)
    tex[:, 8:] = 255
    uv = np.c_[(V[:, 0] + 1) / 2, (V[:, 1] + 1) / 2]
    rep.add_mesh("textured", V, F, uv=uv, texture=tex)
    page = rep.to_html()
    assert page.count('class="na-3d"') == 2
    assert "OfflineLocalView" in page and "window.loadDataSet" in page
    assert "colour: height from" in page
    docs = _scene_docs(page)
    assert len(docs) == 2
    ids = [{n["id"] for n in _walk(d["scene"])} for d in docs]
    assert not ids[0] & ids[1], "the two scenes share VTK object ids"
    for d, idset in zip(docs, ids):
        for n in _walk(d["scene"]):  # every referenced instance exists in this scene
            for call in n.get("calls", []):
                for arg in call[1]:
                    if isinstance(arg, str) and arg.startswith("instance:${"):
                        assert arg[len("instance:${"):-1] in idset
        # all arrays the scene refers to are embedded
        hashes = {m for m in re.findall(r'"hash": "([^"]+)"', json.dumps(d["scene"]))}
        assert hashes and hashes <= set(d["hashes"])
    # first view: the mesh, the seam and the keypoint spheres are three actors
    actors = [n for n in _walk(docs[0]["scene"]) if n["type"].endswith("Actor")]
    assert len(actors) == 3
    # the baked texture: both halves of the image appear among the vertex colours of the second view
    rgb = []

    def find(o):
        if isinstance(o, dict):
            if o.get("name") == "rgb" and "ranges" in o:
                rgb.append(o)
            for v in o.values():
                find(v)
        elif isinstance(o, list):
            for v in o:
                find(v)

    find(docs[1]["scene"])
    assert rgb and rgb[0]["ranges"][0]["min"] == 0 and rgb[0]["ranges"][0]["max"] == 255


def test_page_loads_nothing_from_the_network(tmp_path):
    V, F = sphere(1)
    rep = Report("t", command="x")
    rep.add_mesh("m", V, F)
    rep.add_image("i", np.zeros((2, 2, 3), np.uint8))
    page = rep.to_html()
    assert not _LOADING.search(page), _LOADING.search(page).group(0)
    assert "kitware.github.io/vtk-js/icon" not in page  # the viewer's favicon links are neutralised
    assert '<link rel="icon" href="data:,">' in page


@pytest.mark.parametrize("kw, match", [
    (dict(V=np.zeros((3, 2)), F=np.array([[0, 1, 2]])), "V must be"),
    (dict(V=np.eye(3), F=np.array([[0, 1, 3]])), "F indices"),
    (dict(V=np.eye(3), F=np.array([[0.0, 1, 2]])), "F must be"),
    (dict(V=np.eye(3), F=np.array([[0, 1, 2]]), scalars=np.ones(2)), "one value per vertex"),
    (dict(V=np.eye(3), F=np.array([[0, 1, 2]]), uv=np.zeros((3, 2))), "both uv and texture"),
])
def test_bad_meshes_are_refused(kw, match):
    with pytest.raises(ReportError, match=match):
        Report("t").add_mesh("m", **kw)


def test_report_error_is_a_user_error():
    assert issubclass(ReportError, NeuralAtlasError)


def test_write_is_atomic_and_leaves_no_temporary_files(tmp_path, monkeypatch):
    rep = Report("t")
    rep.add_text("a", "first")
    out = rep.write(tmp_path / "r")
    assert out == tmp_path / "r" / "report.html"
    first = out.read_text()
    assert "first" in first

    rep2 = Report("t")
    rep2.add_text("a", "second")

    def boom(self, *args, **kwargs):
        Path.write_bytes(self, b"half a pa")  # a partial write, then the failure
        raise RuntimeError("disk full")

    monkeypatch.setattr(Path, "write_text", boom)
    with pytest.raises(RuntimeError):
        rep2.write(tmp_path / "r")
    monkeypatch.undo()
    assert out.read_text() == first  # the old page is intact
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["report.html"]
    rep2.write(tmp_path / "r")
    assert "second" in out.read_text()


def test_viewer_bundle_patches_apply():
    js = report_mod._viewer_script()
    assert "window.__naContext()" in js and "window.__naContextName" in js
    assert "</script" not in js


# ----------------------------------------------------------------------------
# sections and the command line
# ----------------------------------------------------------------------------
def test_unknown_result_kinds_are_refused(tmp_path, capsys):
    from neuralatlas.cli.main import main
    from neuralatlas.io.npzfile import write_npz
    from neuralatlas.viz.sections import add_result_sections

    with pytest.raises(ReportError, match="no report sections for results of kind"):
        add_result_sections(Report("t"), object())
    odd = write_npz(tmp_path / "odd.npz", kind="something_else", version=1, arrays={}, descriptions={}, meta={})
    assert main(["report", str(odd), "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "no report for files of kind 'something_else'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r" / "report.html").exists()


def test_prepare_report_option_writes_the_page(tmp_path):
    from meshes import grid_disk, write_obj
    from neuralatlas.cli.main import main

    V, F = grid_disk(10)
    obj = tmp_path / "disk.obj"
    write_obj(obj, np.c_[V, 0.2 * V[:, 0] ** 2] if V.shape[1] == 2 else V, F)
    assert main(["prepare", str(obj), "-o", str(tmp_path / "disk.npz"), "--no-preview", "--json",
                 "--report", str(tmp_path / "rep")]) == 0
    page = (tmp_path / "rep" / "report.html").read_text()
    assert "Prepared surface: disk.obj" in page and "parameterisation quality" in page
    assert "neuralatlas prepare" in page  # the command that made it
    assert page.count('class="na-3d"') == 1  # no texture: the checkerboard view only
    assert len(_img_payloads(page)) == 2  # the preview and the histogram


@pytest.mark.slow
def test_report_command_on_the_demo_results(tmp_path, capsys):
    from demo_run import demo_run
    from neuralatlas.cli.main import main

    res, _ = demo_run()
    files = [res.output / n for n in ("spot.param.npz", "spot.map.npz", "spot_to_deformed.pair.npz")]
    assert main(["report", *map(str, files), "-o", str(tmp_path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    page = Path(doc["output"]).read_text()
    for h in ("Neural parameterisation: spot", "Neural surface map: spot", "Surface-to-surface map: spot"):
        assert h in page
    assert "checkerboard through h" in page  # the parameterisation found its map among the files
    assert "SLIM, free boundary" in page and "proxy (H = rotation)" in page  # baselines side by side
    # alone, a parameterisation says how to get its pictures
    assert main(["report", str(files[0]), "-o", str(tmp_path / "alone")]) == 0
    assert "give its map file too" in (tmp_path / "alone" / "report.html").read_text()


def test_without_trame_vtk_a_mesh_view_is_a_static_picture(monkeypatch):
    from PIL import Image

    monkeypatch.setattr(report_mod, "_have_vtkjs", lambda: False)
    V, F = sphere(1)
    rep = Report("t")
    rep.add_mesh("m", V, F, scalars=V[:, 0])
    page = rep.to_html()
    assert 'class="na-3d"' not in page and "OfflineLocalView" not in page
    (data,) = _img_payloads(page)
    img = np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)
    assert img.shape[:2] == (480, 640)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50  # a shaded, coloured sphere, not a blank frame
