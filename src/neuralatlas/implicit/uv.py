"""The chart-decomposed implicit UV map of the poster, and its two baselines.

A texture atlas is a set of charts: connected pieces of the mesh whose
per-corner UVs agree across shared edges (:func:`uv_charts`). Every 3D
sample takes the chart and the uv of its closest surface point
(:func:`label_points`). Three networks are trained on these samples:

* :class:`~neuralatlas.implicit.networks.ChartClassifier` p → chart (softmax, cross-entropy);
* :class:`~neuralatlas.implicit.networks.ChartUVNet` (p, chart) → uv (L1), trained with the true chart
  and queried with the classifier's chart;
* baselines: a single :class:`~neuralatlas.implicit.networks.ChartUVNet` without chart input
  (``charts=0``) and :class:`~neuralatlas.implicit.networks.ColorNet` (OverfitColor, p → rgb).

Metrics on exact surface samples (:func:`evaluate_texture_nets`): chart
accuracy, uv mean absolute error (mean over u and v), colour mean
absolute error (rgb in [0, 1]) of the texture looked up at the predicted uv.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from ..errors import MeshError, ParameterizationError

__all__ = ["uv_charts", "closest_surface", "ChartSamples", "label_points", "chart_samples", "texture_lookup",
           "default_texture", "normalized_for_tools", "generate_atlas", "disk_atlas", "fit_classifier", "fit_uv_net", "fit_color_net",
           "predict_uv", "evaluate_texture_nets"]


def uv_charts(F: np.ndarray, FUV: np.ndarray, *, decimals: int = 9) -> tuple[np.ndarray, int]:
    """Charts of a UV atlas: (chart of each face (#F,) int64, number of charts K).

    Two faces are in the same chart when they share an edge whose two
    corners have the same vertex *and* the same uv on both faces.
    Charts are numbered in order of their first face.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    if FUV is None:
        raise MeshError("the mesh has no UV coordinates")
    nf = F.shape[0]
    key = np.concatenate([F.reshape(-1, 1).astype(np.float64), np.round(FUV.reshape(-1, 2), decimals)], axis=1)
    _, corner = np.unique(key, axis=0, return_inverse=True)
    corner = corner.reshape(nf, 3)
    # half-edges as (min corner id, max corner id) → faces
    a = corner[:, [0, 1, 2]].ravel()
    b = corner[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    face = np.repeat(np.arange(nf), 3)
    order = np.lexsort((hi, lo))
    lo, hi, face = lo[order], hi[order], face[order]
    same = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1])
    i, j = face[:-1][same], face[1:][same]
    A = sp.coo_matrix((np.ones(i.size), (i, j)), shape=(nf, nf))
    k, labels = connected_components(A, directed=False)
    # renumber in order of first appearance
    _, first = np.unique(labels, return_index=True)
    rank = np.empty(k, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(k)
    return rank[labels].astype(np.int64), int(k)


def closest_surface(points: np.ndarray, V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest face (N,) and barycentric coordinates (N, 3) of each point (N, 3)."""
    import igl

    P = np.ascontiguousarray(points, dtype=np.float64)
    _, I, C = igl.point_mesh_squared_distance(P, np.ascontiguousarray(V, dtype=np.float64),
                                              np.ascontiguousarray(F, dtype=np.int64))
    tri = V[F[I]]
    bary = igl.barycentric_coordinates(C, np.ascontiguousarray(tri[:, 0]), np.ascontiguousarray(tri[:, 1]),
                                       np.ascontiguousarray(tri[:, 2]))
    bary = np.clip(bary, 0.0, 1.0)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-12)
    return I.astype(np.int64), bary


@dataclass
class ChartSamples:
    """Labelled samples: points (N, 3) float32, chart (N,) int64, uv (N, 2) float32, color (N, 3) float32 or None."""

    points: np.ndarray
    chart: np.ndarray
    uv: np.ndarray
    color: Optional[np.ndarray]


def label_points(points: np.ndarray, V: np.ndarray, F: np.ndarray, FUV: np.ndarray, face_chart: np.ndarray,
                 texture: Optional[np.ndarray] = None, *, faces: Optional[np.ndarray] = None,
                 bary: Optional[np.ndarray] = None) -> ChartSamples:
    """Chart, uv (and texture colour) of the closest surface point of each point (N, 3)."""
    if faces is None:
        faces, bary = closest_surface(points, V, F)
    uv = np.einsum("nk,nkd->nd", bary, FUV[faces])
    color = None
    if texture is not None:
        color = texture_lookup(texture, torch.from_numpy(uv.astype(np.float32))).numpy()
    return ChartSamples(points=points.astype(np.float32), chart=face_chart[faces].astype(np.int64),
                        uv=uv.astype(np.float32), color=color)


def chart_samples(V: np.ndarray, F: np.ndarray, FUV: np.ndarray, face_chart: np.ndarray,
                  texture: Optional[np.ndarray], n: int, *, jitter: float, surface_share: float = 0.5,
                  seed: int = 0) -> ChartSamples:
    """n training samples: ``surface_share`` exact surface points, the rest offset by N(0, jitter²) noise."""
    from .sdf import surface_points

    rng = np.random.default_rng(seed)
    ns = int(round(surface_share * n))
    p, faces, bary = surface_points(V, F, ns, rng)
    exact = label_points(p, V, F, FUV, face_chart, texture, faces=faces, bary=bary)
    q, _, _ = surface_points(V, F, n - ns, rng)
    near = label_points(q + rng.normal(scale=jitter, size=q.shape), V, F, FUV, face_chart, texture)
    cat = lambda a, b: None if a is None else np.concatenate([a, b])  # noqa: E731
    return ChartSamples(points=cat(exact.points, near.points), chart=cat(exact.chart, near.chart),
                        uv=cat(exact.uv, near.uv), color=cat(exact.color, near.color))


def _texture_tensor(texture) -> torch.Tensor:
    if isinstance(texture, torch.Tensor):
        return texture
    t = torch.from_numpy(np.ascontiguousarray(texture[..., :3])).float()
    return t / 255.0 if texture.dtype == np.uint8 else t


def texture_lookup(texture, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear texture colours (N, 3) in [0, 1] at uv (N, 2); texture (H, W, C) uint8 (OBJ convention: v up)."""
    tex = _texture_tensor(texture).to(uv.device).permute(2, 0, 1)[None]      # (1, 3, H, W)
    grid = torch.stack([2 * uv[:, 0] - 1, 1 - 2 * uv[:, 1]], dim=-1)[None, None]   # (1, 1, N, 2)
    out = torch.nn.functional.grid_sample(tex, grid.to(tex.dtype), mode="bilinear", padding_mode="border",
                                          align_corners=False)
    return out[0, :, 0].T


def default_texture(size: int = 512, *, squares: int = 16) -> np.ndarray:
    """A colourful checkerboard (size, size, 3) uint8, for meshes without a texture."""
    y, x = np.mgrid[0:size, 0:size] / size
    check = ((np.floor(x * squares) + np.floor(y * squares)) % 2)[..., None]
    base = np.stack([x, y, 1 - 0.5 * (x + y)], axis=-1)
    img = 0.25 + 0.75 * base * (0.55 + 0.45 * check)
    return (255 * np.clip(img, 0, 1)).astype(np.uint8)


def normalized_for_tools(V: np.ndarray) -> np.ndarray:
    """V (#V, 3) centred at its bounding-box centre and scaled so the box's longest side is 1.

    Third-party geometry tools (xatlas, ...) use absolute tolerances; they must only ever see this copy.

    Raises
    ------
    MeshError
        Non-finite coordinates or a mesh of zero extent.
    """
    V = np.asarray(V, dtype=np.float64)
    if V.size == 0 or not np.isfinite(V).all():
        raise MeshError("the mesh has no vertices or non-finite coordinates")
    lo, hi = V.min(axis=0), V.max(axis=0)
    s = float((hi - lo).max())
    if not np.isfinite(s) or s <= 0:
        raise MeshError("the mesh has zero extent (all vertices coincide)")
    return (V - 0.5 * (lo + hi)) / s


def generate_atlas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per-corner UVs (#F, 3, 2) of an atlas made by the ``xatlas`` package (faces keep their order)."""
    try:
        import xatlas
    except ImportError:
        raise ParameterizationError("the mesh has no UV atlas and the optional package 'xatlas' is not "
                                    "installed; pip install xatlas (or give a mesh with UVs)") from None
    # xatlas works in float32 with absolute tolerances: at 1e12 its normals fail to normalise (it loops,
    # printing asserts), at 1e-12 it splits the mesh into hundreds of charts. Give it the mesh centred and
    # scaled to a unit bounding box; its uvs are scale-free, so nothing has to be mapped back.
    # Every chart faces up (its uv triangles counter-clockwise like the faces): with xatlas' defaults the
    # packer's chart rotation swaps u and v and mirrors charts (xatlas issue #71; all of woody, 63 % of
    # an icosphere's faces), so a texture painted on them appears mirrored and a tangent frame from the
    # UVs is left-handed. fix_winding with rotate_charts off is xatlas' own remedy.
    Vn = normalized_for_tools(V)
    atlas = xatlas.Atlas()
    atlas.add_mesh(np.ascontiguousarray(Vn, dtype=np.float32), np.ascontiguousarray(F, dtype=np.uint32))
    chart_options, pack_options = xatlas.ChartOptions(), xatlas.PackOptions()
    chart_options.fix_winding = True
    pack_options.rotate_charts = False
    atlas.generate(chart_options, pack_options)
    vmap, idx, uvs = atlas[0]
    if idx.shape[0] != F.shape[0] or not np.array_equal(vmap[idx], F):
        raise ParameterizationError("xatlas changed the faces of the mesh; cannot use its atlas")
    return np.asarray(uvs, dtype=np.float64)[idx]


def disk_atlas(path, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per-corner UVs (#F, 3, 2) in [0, 1]² from neuralatlas' prepared disk parameterisation (one chart).

    The fallback when ``xatlas`` is not installed: :func:`neuralatlas.prepare` cuts the surface to a
    disk and maps it bijectively onto the unit disk; each input face takes the uv of its cut-mesh copy.
    """
    from ..preparation import prepare

    surf = prepare(path)
    fmap, J, vmap = np.asarray(surf.fmap), np.asarray(surf.J), np.asarray(surf.vmap)
    if fmap.size != F.shape[0] or np.unique(fmap).size != F.shape[0]:
        raise ParameterizationError(f"{path}: cleaning changed the faces of the mesh; no disk atlas can be "
                                    "attached to them (pip install xatlas)")
    order = np.empty(F.shape[0], dtype=np.int64)
    order[fmap] = np.arange(fmap.size)
    Fc = np.asarray(surf.F)[order]                      # the cut face of each input face
    clean_of_corner = J[Fc]                             # (#F, 3) cleaned vertices of the cut corners
    want = vmap[F]                                      # (#F, 3) cleaned vertices of the input corners
    match = want[:, :, None] == clean_of_corner[:, None, :]
    if not match.any(axis=2).all():
        raise ParameterizationError(f"{path}: cannot match the prepared surface's corners to the mesh's")
    pos = match.argmax(axis=2)
    UV = np.asarray(surf.UV)
    lo, hi = UV.min(axis=0), UV.max(axis=0)
    UV = (UV - lo) / float((hi - lo).max()) * 0.98 + 0.01
    return UV[np.take_along_axis(Fc, pos, axis=1)]


# -- training -----------------------------------------------------------------------------------------------

def _arch(cfg, **extra) -> dict:
    return {"frequencies": cfg.frequencies, "hidden": cfg.hidden, "layers": cfg.layers, "omega0": cfg.omega0,
            **extra}


def fit_classifier(samples: ChartSamples, charts: int, cfg, *, budget_s: float, seed: int = 0, device=None):
    """p → chart with cross-entropy. Returns (net, arch, info)."""
    from .networks import ChartClassifier
    from .sdf import train_network

    torch.manual_seed(seed)
    arch = _arch(cfg, charts=charts)
    dev = torch.device("cpu") if device is None else torch.device(device)
    net = ChartClassifier(**arch).to(dev)
    P, C = torch.from_numpy(samples.points).to(dev), torch.from_numpy(samples.chart).to(dev)
    info = train_network(net, lambda i: torch.nn.functional.cross_entropy(net(P[i]), C[i]), P.shape[0],
                         lr=cfg.uv_lr, batch=cfg.uv_batch, budget_s=budget_s, steps=cfg.steps,
                         final_ratio=cfg.lr_final_ratio, seed=seed, name="classifier")
    return net, arch, info


def fit_uv_net(samples: ChartSamples, charts: int, cfg, *, budget_s: float, seed: int = 0, device=None):
    """(p, chart) → uv with the L1 loss (``charts=0``: the single UV net). Returns (net, arch, info)."""
    from .networks import ChartUVNet
    from .sdf import train_network

    torch.manual_seed(seed)
    arch = _arch(cfg, charts=charts)
    dev = torch.device("cpu") if device is None else torch.device(device)
    net = ChartUVNet(**arch).to(dev)
    P, C, UV = (torch.from_numpy(samples.points).to(dev), torch.from_numpy(samples.chart).to(dev),
                torch.from_numpy(samples.uv).to(dev))

    def loss(i):
        return (net(P[i], C[i] if charts else None) - UV[i]).abs().mean()

    info = train_network(net, loss, P.shape[0], lr=cfg.uv_lr, batch=cfg.uv_batch, budget_s=budget_s,
                         steps=cfg.steps, final_ratio=cfg.lr_final_ratio, seed=seed, name="uv")
    return net, arch, info


def fit_color_net(samples: ChartSamples, cfg, *, budget_s: float, seed: int = 0, device=None):
    """OverfitColor: p → rgb with the L1 loss. Returns (net, arch, info)."""
    from .networks import ColorNet
    from .sdf import train_network

    if samples.color is None:
        raise ValueError("samples carry no colours")
    torch.manual_seed(seed)
    arch = _arch(cfg)
    dev = torch.device("cpu") if device is None else torch.device(device)
    net = ColorNet(**arch).to(dev)
    P, RGB = torch.from_numpy(samples.points).to(dev), torch.from_numpy(samples.color).to(dev)
    info = train_network(net, lambda i: (net(P[i]) - RGB[i]).abs().mean(), P.shape[0], lr=cfg.uv_lr,
                         batch=cfg.uv_batch, budget_s=budget_s, steps=cfg.steps, final_ratio=cfg.lr_final_ratio,
                         seed=seed, name="color")
    return net, arch, info


def predict_uv(classifier, uv_net, points: torch.Tensor, *, chunk: int = 65536) -> tuple[torch.Tensor, torch.Tensor]:
    """Predicted chart (N,) int64 and uv (N, 2) at points (N, 3): the classifier's argmax conditions the UV net."""
    charts, uvs = [], []
    with torch.no_grad():
        for i in range(0, points.shape[0], chunk):
            p = points[i:i + chunk]
            c = classifier(p).argmax(dim=-1)
            charts.append(c)
            uvs.append(uv_net(p, c))
    if not charts:
        return torch.zeros(0, dtype=torch.int64, device=points.device), torch.zeros(0, 2, device=points.device)
    return torch.cat(charts), torch.cat(uvs)


def evaluate_texture_nets(samples: ChartSamples, texture, *, classifier=None, uv_net=None, single_uv=None,
                          color_net=None) -> dict:
    """Chart accuracy, uv and colour mean absolute errors of ours and of the baselines on ``samples``."""
    P = torch.from_numpy(samples.points)
    uv_true = torch.from_numpy(samples.uv)
    col_true = None if samples.color is None else torch.from_numpy(samples.color)
    out: dict = {}

    def color_err(uv):
        if col_true is None:
            return None
        return float((texture_lookup(texture, uv) - col_true).abs().mean())

    if classifier is not None and uv_net is not None:
        chart, uv = predict_uv(classifier, uv_net, P)
        out["ours"] = {"chart_accuracy": float((chart.numpy() == samples.chart).mean()),
                       "uv_mae": float((uv - uv_true).abs().mean()), "color_mae": color_err(uv)}
        with torch.no_grad():
            uv_oracle = uv_net(P, torch.from_numpy(samples.chart))
        out["ours"]["uv_mae_true_chart"] = float((uv_oracle - uv_true).abs().mean())
    if single_uv is not None:
        with torch.no_grad():
            uv = single_uv(P)
        out["single_uv"] = {"uv_mae": float((uv - uv_true).abs().mean()), "color_mae": color_err(uv)}
    if color_net is not None and col_true is not None:
        with torch.no_grad():
            c = color_net(P).clamp(0, 1)
        out["overfit_color"] = {"uv_mae": None, "color_mae": float((c - col_true).abs().mean())}
    return out
