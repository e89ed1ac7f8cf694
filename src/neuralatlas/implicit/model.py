"""A textured neural implicit surface: the fitted networks, their frame, texture and metrics; fit and I/O.

>>> from neuralatlas.implicit import fit_implicit, preset      # doctest: +SKIP
>>> surf = fit_implicit("spot.obj", preset("fast", budget_s=90))
>>> surf.metrics["chart_accuracy"], surf.bytes()
>>> surf.save("spot.implicit.npz")
"""
from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from ..errors import FormatError, MeshError, NeuralAtlasError
from ..io.npzfile import read_npz, write_npz
from . import networks as nets
from .config import ImplicitConfig, preset as _preset, texture_budgets

__all__ = ["ImplicitSurface", "fit_implicit", "load_mesh_for_implicit", "KIND", "VERSION", "torch_threads"]

logger = logging.getLogger(__name__)

KIND = "implicit_surface"
VERSION = 1
OURS = ("sdf", "classifier", "uv")
ATLAS_SOURCES = ("auto", "file", "xatlas", "disk")
BASELINE_NETWORK = {"overfit_color": "color", "single_uv": "single_uv"}


@contextmanager
def torch_threads(n: Optional[int]):
    """Temporarily use ``n`` torch threads (None: leave as is). Small networks run fastest on one."""
    if not n:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


class ImplicitSurface:
    """Networks of a neural implicit surface with a chart-decomposed UV map.

    Points are given in the *input* frame of the mesh unless a method says
    otherwise; ``to_unit(x) = (x − center) / scale`` maps them into the
    unit-ball frame where the networks live.

    Attributes
    ----------
    networks : dict name → torch.nn.Module ("sdf", "classifier", "uv"; baselines "color", "single_uv")
    archs : dict name → architecture dict (to rebuild the networks)
    center : (3,) float64, scale : float
    texture : (H, W, C) uint8 or None
    charts : int (K)
    meta : dict (config, metrics, training, provenance)
    """

    KIND = KIND

    def __init__(self, networks: dict, archs: dict, center: np.ndarray, scale: float, texture: Optional[np.ndarray],
                 charts: int, meta: dict):
        self.networks = networks
        self.archs = archs
        self.center = np.asarray(center, dtype=np.float64)
        self.scale = float(scale)
        self.texture = texture
        self.charts = int(charts)
        self.meta = meta
        self.source = ""          # the file it was loaded from, for messages
        for n in networks.values():
            n.eval()

    # -- evaluation --------------------------------------------------------------------------------------
    @property
    def metrics(self) -> dict:
        return self.meta.get("metrics", {})

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.center) / self.scale

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance estimate (N,) at input-frame points (N, 3), in input units."""
        from .sdf import _batched

        return _batched(self.networks["sdf"], self.to_unit(points)).astype(np.float64) * self.scale

    def uv(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted chart (N,) and uv (N, 2) at input-frame points (N, 3)."""
        from .uv import predict_uv

        c, uv = predict_uv(self.networks["classifier"], self.networks["uv"],
                           torch.from_numpy(self.to_unit(points).astype(np.float32)))
        return c.numpy(), uv.numpy().astype(np.float64)

    def bytes(self, names=OURS, *, sparse: bool = False) -> int:
        """float32 bytes of the named networks' weights (default: ours, SDF + classifier + UV net)."""
        return int(sum(nets.model_bytes(self.networks[n], sparse=sparse) for n in names if n in self.networks))

    def sparsity(self, names=OURS) -> float:
        """Fraction of zero weights (matrices only, not biases) in the named networks."""
        tot = zero = 0
        for n in names:
            for k, p in self.networks[n].named_parameters():
                if p.dim() >= 2:
                    tot += p.numel()
                    zero += int((p == 0).sum())
        return zero / max(tot, 1)

    def mesh(self, *, resolution: int = 128) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Marching-cubes mesh with predicted per-corner UVs: V (#V, 3) input frame, F (#F, 3), FUV (#F, 3, 2).

        Each face takes the chart most of its corners are classified into and
        its corners' uv are predicted in that chart, so seams stay sharp.
        """
        from .sdf import marching_cubes_mesh

        Vu, F = marching_cubes_mesh(self.networks["sdf"], resolution=resolution)
        if F.shape[0] == 0:
            return np.zeros((0, 3)), F, np.zeros((0, 3, 2))
        P = torch.from_numpy(Vu.astype(np.float32))
        with torch.no_grad():
            prob = torch.softmax(self.networks["classifier"](P), dim=-1)
        face_chart = prob[torch.from_numpy(F)].sum(dim=1).argmax(dim=-1)            # (#F,)
        corners = P[torch.from_numpy(F.ravel())]
        with torch.no_grad():
            uv = self.networks["uv"](corners, face_chart.repeat_interleave(3)).numpy().reshape(-1, 3, 2)
        return Vu * self.scale + self.center, F, uv.astype(np.float64)

    def export_obj(self, path: str | Path, *, resolution: int = 128) -> Path:
        """Write the textured marching-cubes mesh as OBJ + MTL + PNG (opens in any viewer)."""
        from ..export import export_result

        return export_result(self, path, resolution=resolution,
                             texture=None if self.texture is not None else _default_texture())[0]

    # -- I/O ---------------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        arrays, desc = {}, {}
        for name, net in self.networks.items():
            for k, v in net.state_dict().items():
                key = f"net.{name}.{k}"
                arrays[key] = v.detach().cpu().numpy()
                desc[key] = f"{name} network parameter {k}"
        arrays["center"] = self.center
        desc["center"] = "(3,) centre of the unit-ball frame (input units)"
        if self.texture is not None:
            arrays["texture"] = self.texture
            desc["texture"] = "(H, W, C) uint8 texture image, OBJ uv convention (v up)"
        meta = dict(self.meta)
        meta.update({"scale": self.scale, "charts": self.charts, "archs": self.archs,
                     "networks": list(self.networks), "bytes": self.bytes(),
                     "bytes_sparse": self.bytes(sparse=True)})
        return write_npz(path, kind=KIND, version=VERSION, arrays=arrays, descriptions=desc, meta=meta)

    @classmethod
    def load(cls, path: str | Path) -> "ImplicitSurface":
        arrays, meta = read_npz(path, kind=KIND, max_version=VERSION)
        try:
            networks = {}
            for name in meta["networks"]:
                net = nets.build(name_kind(name), meta["archs"][name])
                prefix = f"net.{name}."
                state = {k[len(prefix):]: torch.from_numpy(np.array(v)) for k, v in arrays.items()
                         if k.startswith(prefix)}
                net.load_state_dict(state)
                networks[name] = net
            surf = cls(networks, meta["archs"], arrays["center"], meta["scale"], arrays.get("texture"),
                       meta["charts"], meta)
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise FormatError(f"{path}: corrupted implicit surface ({exc.__class__.__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
        surf.source = str(path)
        return surf


def name_kind(name: str) -> str:
    return {"sdf": "sdf", "classifier": "classifier", "uv": "uv", "single_uv": "uv", "color": "color"}[name]


def _default_texture():
    from .uv import default_texture

    return default_texture()


def load_mesh_for_implicit(path: str | Path, *, texture: str | Path | None = None, atlas: str = "auto"):
    """Read a mesh and give it a usable atlas: (MeshData, FUV (#F, 3, 2), atlas source string).

    ``atlas``: "auto" (the file's UVs, else xatlas when installed, else the prepared disk
    parameterisation), "file" (must have UVs), "xatlas", "disk". A texture given for a mesh
    without UVs is an error.
    """
    from ..geometry.io import read_mesh
    from .uv import disk_atlas, generate_atlas

    if atlas not in ATLAS_SOURCES:
        raise NeuralAtlasError(f"unknown atlas source {atlas!r}; choose one of {', '.join(ATLAS_SOURCES)}")
    mesh = read_mesh(path, texture=texture)
    cr = np.cross(mesh.V[mesh.F[:, 1]] - mesh.V[mesh.F[:, 0]], mesh.V[mesh.F[:, 2]] - mesh.V[mesh.F[:, 0]])
    area = np.linalg.norm(cr, axis=1)
    if not (area > 0).any() or not np.isfinite(area).all():
        raise MeshError(f"{path}: every triangle has zero area" if np.isfinite(area).all()
                        else f"{path}: coordinates too large (triangle areas overflow)")
    if mesh.FUV is not None and atlas in ("auto", "file"):
        return mesh, mesh.FUV, "file"
    if atlas == "file":
        raise MeshError(f"{path}: the mesh has no UV coordinates")
    if atlas == "auto":
        try:
            import xatlas  # noqa: F401
            atlas = "xatlas"
        except ImportError:
            logger.warning("xatlas is not installed; using the prepared disk parameterisation as a one-chart atlas")
            atlas = "disk"
    if atlas == "xatlas":
        return mesh, generate_atlas(mesh.V, mesh.F), "xatlas"
    return mesh, disk_atlas(path, mesh.V, mesh.F), "disk"


def fit_implicit(mesh_path: str | Path, config: Optional[ImplicitConfig] = None, *, texture: str | Path | None = None,
                 atlas: str = "auto", seed: int = 0, threads: Optional[int] = 1, command: Optional[str] = None,
                 progress=None, device="cpu") -> ImplicitSurface:
    """Fit the OverfitSDF network, the chart classifier, the UV net and (optionally) both baselines.

    Parameters
    ----------
    mesh_path : a triangle mesh; watertight, or open with a winding number that still separates inside/outside.
    config : :class:`ImplicitConfig` (default ``preset("fast")``); ``budget_s`` covers sampling and all fits.
    texture : image overriding the mesh's texture (the mesh must have UVs).
    atlas : "auto" | "file" | "xatlas" | "disk" (see :func:`load_mesh_for_implicit`).
    threads : torch threads during the fit (1 is fastest for these small networks on a shared CPU).
    progress : optional callable(str) told about each stage.
    device : str or torch.device where the networks train ("cpu" default, "cuda", "auto"; see
        :func:`neuralatlas.device.resolve_device`). Sampling, evaluation and the returned networks are on the CPU;
        the initial weights and batches are drawn on the CPU, so only the arithmetic differs between devices.
        With ``config.steps`` set, two CPU runs with the same seed give bit-identical networks.

    Raises
    ------
    MeshError, ParameterizationError, DeviceError (CUDA asked for and not available)
    """
    from .sdf import check_sign, evaluate_sdf, fit_sdf, importance_samples, unit_ball_frame
    from .uv import (chart_samples, default_texture, evaluate_texture_nets, fit_classifier, fit_color_net,
                     fit_uv_net, uv_charts)

    from ..device import resolve_device
    from ..seeding import reproducible

    dev = resolve_device(device)
    cfg = config or _preset("fast")
    say = progress or (lambda s: logger.info(s))
    t0 = time.perf_counter()
    mesh, FUV, atlas_source = load_mesh_for_implicit(mesh_path, texture=texture, atlas=atlas)
    center, scale = unit_ball_frame(mesh.V)
    V = (mesh.V - center) / scale
    F = mesh.F
    ambiguous = check_sign(V, F, name=str(mesh_path))
    face_chart, K = uv_charts(F, FUV)
    tex = mesh.texture
    tex_for_metrics = tex if tex is not None else default_texture()
    budget = cfg.budget_s
    training: dict = {}
    with torch_threads(threads), reproducible(seed):
        say(f"sampling {cfg.sdf_points} importance samples from {cfg.sdf_points * cfg.sdf_oversample} uniform points")
        samples = importance_samples(V, F, cfg.sdf_points, beta=cfg.beta, oversample=cfg.sdf_oversample,
                                     surface_fraction=cfg.sdf_surface_fraction, seed=seed)
        train_s = chart_samples(V, F, FUV, face_chart, tex_for_metrics, cfg.uv_points, jitter=cfg.uv_jitter, seed=seed)
        eval_s = chart_samples(V, F, FUV, face_chart, tex_for_metrics, cfg.eval_points, jitter=0.0,
                               surface_share=1.0, seed=seed + 1000)
        prep_s = time.perf_counter() - t0

        def left():
            return max(budget - (time.perf_counter() - t0), 1.0)

        networks, archs = {}, {}
        say("fitting the SDF network")
        net, info = fit_sdf(samples, hidden=cfg.sdf_hidden, layers=cfg.sdf_layers, activation=cfg.sdf_activation,
                            lr=cfg.sdf_lr, batch=cfg.sdf_batch, budget_s=left() * cfg.share_sdf, steps=cfg.steps,
                            final_ratio=cfg.lr_final_ratio, seed=seed, device=dev)
        networks["sdf"], archs["sdf"], training["sdf"] = net, {"hidden": cfg.sdf_hidden, "layers": cfg.sdf_layers,
                                                               "activation": cfg.sdf_activation}, info
        parts = texture_budgets(cfg, left())
        say("fitting the chart classifier")
        networks["classifier"], archs["classifier"], training["classifier"] = fit_classifier(
            train_s, K, cfg, budget_s=parts["classifier"], seed=seed, device=dev)
        say("fitting the chart-conditioned UV net")
        parts["uv"] = max(parts["classifier"] + parts["uv"] - training["classifier"]["seconds"], 1.0)
        networks["uv"], archs["uv"], training["uv"] = fit_uv_net(train_s, K, cfg, budget_s=parts["uv"], seed=seed, device=dev)
        ours_s = training["classifier"]["seconds"] + training["uv"]["seconds"]
        if cfg.baselines:                       # each baseline trains as long as ours did (one budget rule)
            say("fitting the OverfitColor baseline")
            networks["color"], archs["color"], training["color"] = fit_color_net(
                train_s, cfg, budget_s=ours_s, seed=seed, device=dev)
            say("fitting the single UV net baseline")
            networks["single_uv"], archs["single_uv"], training["single_uv"] = fit_uv_net(
                train_s, 0, cfg, budget_s=ours_s, seed=seed, device=dev)
        fit_seconds = time.perf_counter() - t0
        for net in networks.values():
            net.cpu()
        say("evaluating")
        geo = evaluate_sdf(networks["sdf"], V, F, points=cfg.eval_points, mc_resolution=cfg.mc_resolution, seed=seed + 1)
        tx = evaluate_texture_nets(eval_s, tex_for_metrics, classifier=networks["classifier"], uv_net=networks["uv"],
                                   single_uv=networks.get("single_uv"), color_net=networks.get("color"))
    input_bytes = Path(mesh_path).stat().st_size
    texture_bytes = Path(mesh.texture_source).stat().st_size if mesh.texture_source else None
    surf = ImplicitSurface(networks, archs, center, scale, tex, K, {})
    ours_bytes = surf.bytes()
    metrics = {**geo, **tx["ours"], "charts": K, "bytes": ours_bytes, "sdf_bytes": surf.bytes(("sdf",)),
               "input_bytes": input_bytes, "texture_bytes": texture_bytes,
               "compression_ratio": input_bytes / ours_bytes, "sparsity": surf.sparsity(),
               "baselines": {k: {**v, "bytes": surf.bytes((BASELINE_NETWORK[k],))} for k, v in tx.items() if k != "ours"}}
    surf.meta = {"summary": {k: metrics[k] for k in ("sdf_surface_error_rel", "chamfer_rel", "chart_accuracy",
                                                      "uv_mae", "color_mae", "bytes", "input_bytes")},
                 "metrics": metrics, "config": cfg.to_dict(), "training": training,
                 "seconds": {"prepare": round(prep_s, 3), "fit": round(fit_seconds, 3)}, "device": str(dev),
                 "texture_is_default": tex is None,
                 "provenance": {"input": str(Path(mesh_path).resolve()), "sha256": mesh.sha256,
                                "texture": mesh.texture_source, "atlas": atlas_source, "seed": seed,
                                "sign_ambiguous_fraction": ambiguous, "command": command,
                                "mesh_notes": list(mesh.notes)}}
    return surf
