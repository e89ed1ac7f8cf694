"""The end-to-end demo: prepare → fit → parametrize → surface-to-surface map → transfer → report.

Runs on the embedded spot mesh and a second shape generated at run time: a
smooth, non-rigid deformation of spot (anisotropic stretch plus low-frequency
sine displacements, an orientation-preserving diffeomorphism of R³, so the
copy never self-intersects) written as OBJ with the same vertex order, UVs and
texture. Because the vertex order is shared, keypoints are plain vertex ids
and the true correspondence is known: the demo reports the map's error
against it, next to the usual metrics.

>>> from neuralatlas.demo import demo_preset, run_demo        # doctest: +SKIP
>>> res = run_demo("out/demo", demo_preset("quick"))            # doctest: +SKIP
>>> res.report                                                  # doctest: +SKIP
PosixPath('out/demo/report.html')
"""
from __future__ import annotations

import logging
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from .errors import NeuralAtlasError

__all__ = ["DemoConfig", "DemoResult", "DEMO_PRESETS", "demo_preset", "run_demo", "deformed_copy",
           "farthest_point_indices", "demo_text"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoConfig:
    """Budgets (seconds) and options of :func:`run_demo`. Use :func:`demo_preset` (``quick``, ``full``)."""

    name: str = "full"
    fit_budget_s: float = 60.0          # per surface (two surfaces are fitted)
    fit_steps: Optional[int] = None     # exact steps instead of the budget (reproducible)
    parametrize_budget_s: float = 60.0
    parametrize_steps: Optional[int] = None
    map_budget_s: float = 150.0
    map_steps: Optional[int] = None
    map_preset: str = "fast"
    paper_baseline: bool = False        # also fit spot with the paper preset (same budget) as a baseline row
    eval_samples: int = 100_000         # samples of the fit evaluation
    eval_resolution: int = 256          # export resolution of the fit evaluation's Chamfer distance
    slim_iterations: int = 100          # SLIM (free boundary) baseline of the parameterisation
    keypoints: int = 10                 # farthest-point vertex ids: 4 cut through, the rest constraints …
    heldout: int = 2                    # … except the last ``heldout``, used only to measure the error
    deformation: float = 0.12           # amplitude of the sine displacements (of the largest extent)
    seed: int = 0

    def __post_init__(self):
        if self.keypoints - self.heldout < 4:
            raise NeuralAtlasError(f"the demo needs at least 4 keypoints to cut through besides the held-out ones "
                                   f"(keypoints={self.keypoints}, heldout={self.heldout})")
        if not 0 <= self.deformation <= 0.2:
            raise NeuralAtlasError(f"deformation must lie in [0, 0.2] (larger could fold the shape); got {self.deformation}")


DEMO_PRESETS = {
    # ≤ 2 minutes on 2 cores: CI and first contact.
    "quick": lambda: DemoConfig(name="quick", fit_budget_s=10.0, parametrize_budget_s=10.0, map_budget_s=20.0,
                                eval_samples=30_000),
    # ≤ 10 minutes on 2 cores.
    "full": lambda: DemoConfig(paper_baseline=True),
}


def demo_preset(name: str, **overrides) -> DemoConfig:
    """A named demo configuration with keyword overrides (unknown names and keys are errors)."""
    from .maps.presets import named_preset

    return named_preset(DEMO_PRESETS, name, overrides, what="demo")


@dataclass
class DemoResult:
    """What :func:`run_demo` did: the output folder, the report, per-stage seconds, files and figures."""

    output: Path
    report: Path
    stages: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    figures: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"output": str(self.output), "report": str(self.report), "stages_seconds": self.stages,
                "files": self.files, **self.figures}


# ----------------------------------------------------------------------------
# the second shape and the keypoints
# ----------------------------------------------------------------------------
def deformed_copy(V: np.ndarray, amplitude: float = 0.12) -> np.ndarray:
    """A smooth non-rigid deformation (N, 3) of the points V (N, 3).

    x ↦ S x + a·L·(sin(1.5π y' + 0.3), sin(1.5π z' + 1.1), sin(1.5π x' + 2.0)), with S = diag(1.2, 0.9, 1.05),
    x' the points centred and divided by the largest extent L. Its Jacobian S + D has D with one
    entry per row, |D_ij| ≤ 1.5π a, so det ≥ 1.134 − (1.5π a)³ > 0 for a ≤ 0.2 and the map is a
    diffeomorphism of R³: the copy is free of folds and self-intersections.
    """
    V = np.asarray(V, dtype=np.float64)
    c = 0.5 * (V.min(0) + V.max(0))
    L = float(np.ptp(V, axis=0).max()) or 1.0
    X = (V - c) / L
    k = 1.5 * np.pi
    d = np.c_[np.sin(k * X[:, 1] + 0.3), np.sin(k * X[:, 2] + 1.1), np.sin(k * X[:, 0] + 2.0)]
    return c + (X * np.array([1.2, 0.9, 1.05]) + amplitude * d) * L


def farthest_point_indices(V: np.ndarray, k: int, *, start: Optional[int] = None) -> np.ndarray:
    """k well-spread vertex ids (k,) by farthest-point sampling (Euclidean), from ``start`` (default: largest y)."""
    V = np.asarray(V, dtype=np.float64)
    if not 1 <= k <= len(V):
        raise NeuralAtlasError(f"cannot pick {k} of {len(V)} vertices")
    first = int(np.argmax(V[:, 1])) if start is None else int(start)
    out = [first]
    d = np.linalg.norm(V - V[first], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        out.append(i)
        d = np.minimum(d, np.linalg.norm(V - V[i], axis=1))
    return np.asarray(out, dtype=np.int64)


def _chain_order(V: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """``ids`` reordered into a short open chain (greedy nearest neighbour from an end), for a short cut."""
    P = V[ids]
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    best = None
    for s in range(len(ids)):
        order, left, length = [s], set(range(len(ids))) - {s}, 0.0
        while left:
            j = min(left, key=lambda t: D[order[-1], t])
            length += D[order[-1], j]
            order.append(j)
            left.discard(j)
        if best is None or length < best[0]:
            best = (length, order)
    return ids[np.asarray(best[1])]


def _write_deformed_obj(src_obj: Path, V_new: np.ndarray, out: Path, texture: str) -> list[Path]:
    """A copy of the OBJ ``src_obj`` with its ``v`` lines replaced by V_new and a material showing ``texture``.

    The file keeps the input's own ``v``/``vt`` indexing (faces and vertex order identical to
    ``src_obj``, which a re-export through trimesh would not: it duplicates seam vertices), plus
    ``mtllib`` and an ``.mtl`` of the same stem whose ``map_Kd`` is ``texture`` (a file name beside it).
    """
    from .io.npzfile import atomic_path

    lines = src_obj.read_text().splitlines()
    k = 0
    body = []
    for line in lines:
        if line.startswith("v "):
            if k >= len(V_new):
                raise NeuralAtlasError(f"{src_obj}: more vertices than expected")
            body.append("v {:.7g} {:.7g} {:.7g}".format(*V_new[k]))
            k += 1
        elif not line.startswith(("mtllib", "usemtl")):
            body.append(line)
    if k != len(V_new):
        raise NeuralAtlasError(f"{src_obj}: {k} vertices, expected {len(V_new)}")
    mtl = out.with_suffix(".mtl")
    with atomic_path(mtl) as tmp:
        tmp.write_text(f"newmtl {out.stem}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {texture}\n")
    first_f = next((n for n, line in enumerate(body) if line.startswith("f ")), len(body))
    body.insert(first_f, f"usemtl {out.stem}")
    header = (f"# neuralatlas demo: spot, smoothly deformed (neuralatlas.demo.deformed_copy); same vertex order\n"
              f"mtllib {mtl.name}\n")
    with atomic_path(out) as tmp:
        tmp.write_text(header + "\n".join(body) + "\n")
    return [out, mtl]


# ----------------------------------------------------------------------------
# progress
# ----------------------------------------------------------------------------
class _Stages:
    """Times the stages and shows one progress line per stage (tqdm, on stderr)."""

    def __init__(self, names: list[str], enabled: bool):
        self.names, self.enabled, self.seconds = names, enabled, {}
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=len(names), desc="demo", unit="stage", leave=True,
                            bar_format="{desc}: {n_fmt}/{total_fmt} stages |{bar}| {elapsed}")

    def run(self, name: str, fn, *a, **kw):
        if self.bar is not None:
            self.bar.set_description_str(f"demo [{name}]")
        t = time.perf_counter()
        out = fn(*a, **kw)
        self.seconds[name] = round(time.perf_counter() - t, 2)
        if self.bar is not None:
            self.bar.update(1)
            self.bar.write(f"  {name:12s} {self.seconds[name]:7.1f} s")
        return out

    def close(self):
        if self.bar is not None:
            self.bar.set_description_str("demo")
            self.bar.close()


def _time_bar(enabled: bool, budget_s: float, desc: str):
    """A callback(step, H) showing a map optimisation's progress against its time budget."""
    if not enabled:
        return None, lambda: None
    from tqdm.auto import tqdm

    bar = tqdm(total=round(budget_s), desc=desc, unit="s", leave=False, mininterval=0.5,
               bar_format="{desc}: {n:.0f}/{total:.0f} s |{bar}| {postfix}")
    t0 = time.perf_counter()

    def cb(step, H=None, **_):  # maps may pass loss=…
        done = min(time.perf_counter() - t0, bar.total)
        bar.set_postfix_str(f"step {step}", refresh=False)
        bar.update(done - bar.n)

    return cb, bar.close


# ----------------------------------------------------------------------------
# the demo
# ----------------------------------------------------------------------------
def _proxy_pair(pair):
    """The baseline of the map tables: the same pair with H = its rotation R alone (h = identity)."""
    from .maps.pair import SurfacePair
    from .maps.planar import PlanarMapConfig, ResidualPlanarMap
    from .maps.surface_to_surface import CompositeMap

    h = ResidualPlanarMap(PlanarMapConfig(**pair.H.h.config())) if hasattr(pair.H.h, "config") else ResidualPlanarMap()
    return SurfacePair(pair.src, pair.tgt, CompositeMap(h, pair.H.R.cpu().double().numpy()), pair.P, pair.Q, {})


def _ground_truth(pair, V_tgt_input: np.ndarray) -> dict:
    """Error of the map against the known correspondence (vertex i ↦ vertex i), relative to the target's diagonal."""
    c = pair.dense_correspondence()
    true = V_tgt_input[c["source_vertex"]]
    diag = float(np.linalg.norm(V_tgt_input.max(0) - V_tgt_input.min(0)))
    e = np.linalg.norm(c["target_xyz"] - true, axis=1) / diag
    return {"mean": float(e.mean()), "median": float(np.median(e)), "p95": float(np.quantile(e, 0.95)),
            "max": float(e.max()), "vertices": int(len(e))}


def run_demo(output: str | Path, config: Optional[DemoConfig] = None, *, progress: bool = True,
             command: Optional[str] = None, device: Optional[str] = None) -> DemoResult:
    """Run the whole demo into ``output`` and write ``output/report.html``; returns a :class:`DemoResult`.

    ``device``: where the maps are fitted (default CUDA when available); the later stages follow the maps.
    """
    from .data import data_path
    from .export import bake_texture_transfer, write_textured_mesh
    from .geometry.io import read_mesh
    from .io.keypoints import Keypoints
    from .maps import evaluate_map, fit_surface_map, preset
    from .maps.pair import map_surfaces
    from .maps.parametrize import ParametrizeConfig, parametrize
    from .maps.surface_to_surface import pair_preset
    from .preparation import prepare
    from .viz.report import Report
    from .viz.sections import (add_neural_parameterization_sections, add_neural_surface_map_sections,
                               add_prepared_surface_sections, add_surface_map_pair_sections)

    cfg = config or demo_preset("full")
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    st = _Stages(["shapes", "prepare", "fit"] + (["baseline"] if cfg.paper_baseline else [])
                 + ["parametrize", "map", "transfer", "report"], progress)
    t_all = time.perf_counter()
    try:
        # -- the two shapes and the keypoints ---------------------------------
        def shapes():
            spot = data_path("spot")
            mesh = read_mesh(spot)
            V2 = deformed_copy(mesh.V, cfg.deformation)
            shutil.copyfile(spot.with_name("spot_texture.png"), out / "spot_deformed_texture.png")
            tgt = _write_deformed_obj(spot, V2, out / "spot_deformed.obj", "spot_deformed_texture.png")[0]
            ids = farthest_point_indices(mesh.V, cfg.keypoints)
            n_cut = 4
            cut = _chain_order(mesh.V, ids[:n_cut])
            constraints = np.r_[cut, ids[n_cut:cfg.keypoints - cfg.heldout]]
            held = ids[cfg.keypoints - cfg.heldout:]
            for name, arr in (("keypoints", constraints), ("heldout", held)):
                np.savetxt(out / f"{name}.txt", arr, fmt="%d",
                           header=f"demo {name}: vertex ids of spot.obj and spot_deformed.obj (same order)")
            return spot, tgt, mesh.V, V2, cut, constraints, held

        spot, tgt_obj, V1, V2, cut, constraints, held = st.run("shapes", shapes)
        kp = Keypoints("indices", constraints, None, "demo keypoints")
        cut_kp = Keypoints("indices", cut, None, "demo cut keypoints")
        held_kp = Keypoints("indices", held, None, "demo held-out keypoints")

        # -- prepare ------------------------------------------------------------
        def prep():
            s = prepare(spot, cut_through=cut_kp, command=command)
            t = prepare(tgt_obj, cut_through=cut_kp, command=command)
            s.save(out / "spot.prep.npz")
            t.save(out / "spot_deformed.prep.npz")
            return s, t

        surf_s, surf_t = st.run("prepare", prep)

        # -- fit ----------------------------------------------------------------
        def fit():
            over = {"budget_s": cfg.fit_budget_s, **({"steps": cfg.fit_steps} if cfg.fit_steps else {})}
            maps = []
            for surf, name in ((surf_s, "spot"), (surf_t, "spot_deformed")):
                phi = fit_surface_map(surf, preset("fast", **over), seed=cfg.seed, progress=progress, device=device)
                phi.meta["metrics"] = evaluate_map(phi, samples=cfg.eval_samples, chamfer_samples=cfg.eval_samples,
                                                   resolution=cfg.eval_resolution)
                phi.meta["command"] = command
                phi.save(out / f"{name}.map.npz")
                maps.append(phi)
            return maps

        phi_s, phi_t = st.run("fit", fit)

        def baseline():
            over = {"budget_s": cfg.fit_budget_s, **({"steps": cfg.fit_steps} if cfg.fit_steps else {})}
            phi = fit_surface_map(surf_s, preset("paper", **over), seed=cfg.seed, progress=progress, device=device)
            # the paper network (10 residual blocks of 256) is slow to evaluate on a CPU: a fifth of the samples
            n = max(cfg.eval_samples // 5, 5_000)
            phi.meta["metrics"] = evaluate_map(phi, samples=n, chamfer_samples=n, resolution=min(cfg.eval_resolution, 128))
            phi.meta["command"] = command
            phi.save(out / "spot.paper.map.npz")
            return phi

        phi_paper = st.run("baseline", baseline) if cfg.paper_baseline else None

        # -- parametrize ----------------------------------------------------------
        def param():
            pc = ParametrizeConfig(budget_s=cfg.parametrize_budget_s, steps=cfg.parametrize_steps)
            par = parametrize(phi_s, pc, seed=cfg.seed, slim_iterations=cfg.slim_iterations, progress=progress)
            par.meta["command"] = command
            par.save(out / "spot.param.npz")
            return par

        par = st.run("parametrize", param)

        # -- surface-to-surface map --------------------------------------------------
        def smap():
            pcfg = pair_preset(cfg.map_preset, budget_s=cfg.map_budget_s,
                               **({"steps": cfg.map_steps} if cfg.map_steps else {}))
            cb, close = _time_bar(progress, cfg.map_budget_s, "map")
            try:
                pair = map_surfaces(phi_s, phi_t, kp, kp, pcfg, seed=cfg.seed, heldout=(held_kp, held_kp), callback=cb)
            finally:
                close()
            pair.meta["command"] = command
            pair.save(out / "spot_to_deformed.pair.npz")
            return pair

        pair = st.run("map", smap)

        # -- transfer -----------------------------------------------------------------
        def transfer():
            baked = bake_texture_transfer(pair)
            files = write_textured_mesh(out / "spot_transferred.obj", baked)
            glb = write_textured_mesh(out / "spot_transferred.glb", baked)[0]
            gt = _ground_truth(pair, V2)
            pts = pair.transfer(held_kp)
            held_err = [float(np.linalg.norm(np.asarray(p["xyz"]) - V2[i])) for p, i in zip(pts, held)]
            return baked, files, glb, gt, held_err

        baked, tex_files, glb, gt, held_err = st.run("transfer", transfer)

        # -- report --------------------------------------------------------------------
        def report():
            rep = Report("neuralatlas demo: spot → a deformed spot", command=command or "neuralatlas demo",
                         parameters={k: v for k, v in asdict(cfg).items() if v is not None})
            diag2 = float(np.linalg.norm(V2.max(0) - V2.min(0)))
            from .viz.sections import _png_via_file
            from .viz.transfer import render_texture_transfer

            rep.add_image(None, _png_via_file(render_texture_transfer, pair, baked, per_vertex=False,
                                              size=(1500, 600), title="spot wearing the deformed spot's texture, "
                                              "carried back through the map (left); the deformed spot (right)"),
                          caption="`spot_transferred.obj` / `.glb`: the texture baked through the map into spot's own "
                                  "UV layout")
            rep.add_section("Overview", (
                f"{cfg.keypoints} keypoints are picked on the embedded **spot** mesh: {len(cut)} to cut through, "
                f"{len(constraints) - len(cut)} more constraints, {len(held)} held out. Spot is prepared (cut "
                f"through the {len(cut)}, mapped onto the disk), overfit by a neural surface map φ, given a "
                "low-distortion neural parameterisation, and mapped onto a smoothly deformed copy of itself "
                f"(generated at run time, same vertex order) under the {len(constraints)} constraint keypoints; "
                "the copy's texture is then baked back through the map. Since the vertex order is shared, the "
                "true correspondence is known."))
            rows = {"ours": {"mean": gt["mean"], "median": gt["median"], "p95": gt["p95"], "max": gt["max"],
                             "held-out keypoints (mean)": float(np.mean(held_err)) / diag2 if held_err else None}}
            proxy = _proxy_pair(pair)
            gp = _ground_truth(proxy, V2)
            held_p = [float(np.linalg.norm(np.asarray(p["xyz"]) - V2[i])) for p, i in zip(proxy.transfer(held_kp), held)]
            rows["proxy (H = rotation)"] = {"mean": gp["mean"], "median": gp["median"], "p95": gp["p95"],
                                            "max": gp["max"], "held-out keypoints (mean)":
                                            float(np.mean(held_p)) / diag2 if held_p else None}
            rep.add_table("error against the true correspondence", rows,
                          note=f"distance between f(vᵢ) and the deformed vᵢ over all {gt['vertices']} vertices, "
                               "relative to the target's bounding-box diagonal.")
            rep.add_table("stages", {k: {"seconds": v} for k, v in st.seconds.items()},
                          note="wall-clock seconds of each stage (the report stage is still running here).")
            files = sorted(p.name for p in out.iterdir() if p.is_file() and not p.name.startswith("."))
            rep.add_text("files", "\n".join(f"- `{f}`" for f in files + ["report.html"]) +
                         "\n\nOpen `spot_transferred.obj` (with its `.mtl` and `.png`) or `spot_transferred.glb` in "
                         "any viewer; `neuralatlas info FILE` describes the `.npz` results.")
            add_prepared_surface_sections(rep, surf_s, name="spot")
            add_neural_surface_map_sections(rep, phi_s, name="spot", baselines=(
                {"paper preset (same budget)": phi_paper} if phi_paper is not None else None))
            add_neural_parameterization_sections(rep, par, phi=phi_s, name="spot")
            add_surface_map_pair_sections(rep, pair, name="spot → spot_deformed", baked=baked)
            return rep.write(out)

        report_path = st.run("report", report)
    finally:
        st.close()
    st.seconds["total"] = round(time.perf_counter() - t_all, 2)
    m, p, pm = phi_s.meta["metrics"], par.meta["metrics"], pair.meta["metrics"]
    figures = {
        "prepare": {k: surf_s.meta["summary"][k] for k in ("vertices", "faces", "genus", "uv_flipped_triangles",
                                                           "uv_sym_dirichlet_mean")},
        "fit": {k: m[k] for k in ("mean_error_rel", "normal_error_deg_mean", "chamfer_rel", "bytes")},
        "parametrize": {"d_iso_mean": p["d_iso_mean"], "flipped_triangles": p["flipped_triangles"],
                        "slim_free_d_iso_mean": p["slim_free"]["d_iso_mean"], "input_d_iso_mean": p["input"]["d_iso_mean"]},
        "map": {"d_iso_mean": pm["d_iso_mean"], "d_iso_median": pm["d_iso_median"],
                "proxy_d_iso_mean": pm["proxy"]["d_iso_mean"], "flipped_fraction": pm["flipped_fraction"],
                "vm_sd_mean": pm.get("vm_sd_mean"), "proxy_vm_sd_mean": pm["proxy"].get("vm_sd_mean"),
                "vm_flipped_area": pm.get("vm_flipped_area"), "keypoint_error_rel": pm.get("keypoint_error_rel"),
                "true_error_mean_rel": gt["mean"]},
    }
    files = sorted(p.name for p in out.iterdir() if p.is_file() and not p.name.startswith("."))
    return DemoResult(out, report_path, st.seconds, files, figures)


def demo_text(d: dict) -> str:
    """The demo's summary as printed by ``neuralatlas demo``."""
    st, r, f, p, m = d["stages_seconds"], d["prepare"], d["fit"], d["parametrize"], d["map"]
    kp = m.get("keypoint_error_rel")
    return "\n".join([
        f"demo: spot → a deformed spot, in {d['output']} ({st['total']:.0f} s)",
        f"  shapes       {st['shapes']:6.1f} s  the deformed copy and {len(d.get('files', []))} files",
        f"  prepare      {st['prepare']:6.1f} s  {r['vertices']} vertices, genus {r['genus']}, "
        f"{r['uv_flipped_triangles']} flips, sym. Dirichlet mean {r['uv_sym_dirichlet_mean']:.3f}",
        f"  fit          {st['fit']:6.1f} s  mean error {f['mean_error_rel']:.1e} of the diagonal, "
        f"normals {f['normal_error_deg_mean']:.2f}°, {f['bytes']} bytes",
        *([f"  baseline     {st['baseline']:6.1f} s  the paper preset on spot, same budget"] if "baseline" in st else []),
        f"  parametrize  {st['parametrize']:6.1f} s  D_iso mean {p['d_iso_mean']:.3f} (SLIM free "
        f"{p['slim_free_d_iso_mean']:.3f}, input {p['input_d_iso_mean']:.3f}), {p['flipped_triangles']} flips",
        # the vertex map's figures (the inter-surface literature's measure of what `transfer` delivers on the
        # mesh): the sample-based D_iso mean can be decided by one sample in a sliver of the target's UV mesh
        (f"  map          {st['map']:6.1f} s  vertex-map SD mean {m['vm_sd_mean']:.2f} (proxy "
         f"{m['proxy_vm_sd_mean']:.2f}), D_iso median {m['d_iso_median']:.2f}, flipped area "
         f"{100 * m['vm_flipped_area']:.2f}%, keypoints {'-' if kp is None else f'{kp:.1e}'}"
         if m.get("vm_sd_mean") is not None and m.get("proxy_vm_sd_mean") is not None else
         f"  map          {st['map']:6.1f} s  D_iso mean {m['d_iso_mean']:.2f} (proxy {m['proxy_d_iso_mean']:.2f}), "
         f"flipped {100 * m['flipped_fraction']:.2f}%, keypoints {'-' if kp is None else f'{kp:.1e}'}"),
        f"  transfer     {st['transfer']:6.1f} s  error against the true correspondence {m['true_error_mean_rel']:.1e} "
        "of the diagonal",
        f"  report       {st['report']:6.1f} s  {d['report']}",
    ])
