"""A saved surface-to-surface map: the two surface maps, h, keypoints and metrics; transfer of points.

``kind = "surface_map_pair"``: arrays ``src/…`` and ``tgt/…`` (the two
neural surface maps with their prepared surfaces, as in their own files),
``h/…`` (weights of h), ``P``, ``Q`` (keypoint pre-images in Ω), ``R``;
metadata: configuration, metrics (ours and the proxy), history, provenance.
An analytic target is stored by name.
"""
from __future__ import annotations

import logging
import time
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from ..errors import FormatError, NeuralAtlasError
from ..io.keypoints import Keypoints, keypoints_to_uv
from ..io.npzfile import read_npz, write_npz
from .analytic import AnalyticSurface, analytic_target
from .planar import PlanarMapConfig, ResidualPlanarMap
from .surface_map import NeuralSurfaceMap
from .surface_to_surface import CompositeMap, PairConfig, evaluate_pair, fit_rotation, optimize_pair

__all__ = ["SurfacePair", "landmark_constraints", "inconsistent_keypoints", "map_surfaces", "KIND"]

logger = logging.getLogger(__name__)

KIND = "surface_map_pair"


def landmark_constraints(surface) -> tuple[np.ndarray, list]:
    """Boundary landmarks of a surface cut through keypoints: their uv (L, 2) and cleaned-vertex ids."""
    lm = (surface.meta.get("cut") or {}).get("landmarks")
    if not lm:
        return np.zeros((0, 2)), []
    return surface.UV[np.asarray(lm["boundary_vertices"], dtype=np.int64)], list(lm["cleaned_vertices"])


def _interior_keypoints(kp: Keypoints, surface, cut_clean: list) -> tuple[np.ndarray, np.ndarray]:
    """uv (K, 2) of the keypoints that are not cut landmarks, and the mask of those kept (over kp)."""
    uv = keypoints_to_uv(kp, surface)
    if kp.indices is not None and cut_clean:
        keep = ~np.isin(surface.vmap[kp.indices], np.asarray(cut_clean))
    else:
        keep = np.ones(len(kp), dtype=bool)
    return uv, keep


class SurfacePair:
    """f: S → T with f ∘ φ = ψ ∘ H; see :mod:`neuralatlas.maps.surface_to_surface`."""

    def __init__(self, src: NeuralSurfaceMap, tgt, H: CompositeMap, P: np.ndarray, Q: np.ndarray, meta: dict):
        self.src, self.tgt, self.H, self.P, self.Q, self.meta = src, tgt, H, P, Q, meta

    # ---------------------------------------------------------------- transfer
    @torch.no_grad()
    def transfer_uv(self, uv: np.ndarray) -> np.ndarray:
        """H on domain points (N, 2) → (N, 2)."""
        return self.H(torch.as_tensor(uv, dtype=torch.float32)).double().numpy()

    def transfer(self, kp: Keypoints) -> list[dict]:
        """Send source keypoints (input vertex ids or points in the source's original coordinates) to T.

        Returns one dict per point: ``xyz`` in the target's original coordinates and, for a
        mesh target, ``face`` (input-file face of the target) with ``vertices`` (its input
        vertex ids) and ``barycentric`` coordinates w.r.t. those vertices.
        """
        uv = keypoints_to_uv(kp, self.src.surface)
        q = self.transfer_uv(uv)
        r = np.linalg.norm(q, axis=1)
        q = np.where((r > 1)[:, None], q / np.maximum(r, 1e-12)[:, None] * (1 - 1e-9), q)
        if isinstance(self.tgt, AnalyticSurface):
            x = self.tgt(torch.as_tensor(q, dtype=torch.float32)).double().numpy()
            return [{"xyz": p.tolist()} for p in x]
        ts = self.tgt.surface
        from ..geometry.sampling import locate_uv

        faces, bary = locate_uv(ts.F, ts.UV, q, snap=True)  # the sliver between boundary polygon and circle
        pts = np.einsum("nk,nkd->nd", bary, ts.V[ts.F[faces]])
        xyz = ts.to_input_coordinates(pts)
        clean_to_input = np.full(int(ts.J.max()) + 1, -1, dtype=np.int64)
        ok = ts.vmap >= 0
        clean_to_input[ts.vmap[ok][::-1]] = np.where(ok)[0][::-1]
        out = []
        for k in range(len(q)):
            f = int(faces[k])
            out.append({"xyz": xyz[k].tolist(), "face": int(ts.fmap[f]),
                        "vertices": clean_to_input[ts.J[ts.F[f]]].tolist(), "barycentric": bary[k].tolist()})
        return out

    def target_uv_of_source_vertices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For every vertex of the source's prepared (cut) mesh: target face (#V,), barycentrics (#V, 3), target Ω uv (#V, 2)."""
        if isinstance(self.tgt, AnalyticSurface):
            raise NeuralAtlasError("texture transfer needs a mesh target")
        from ..geometry.sampling import locate_uv

        q = self.transfer_uv(self.src.surface.UV)
        r = np.linalg.norm(q, axis=1)
        q = np.where((r > 1)[:, None], q / np.maximum(r, 1e-12)[:, None] * (1 - 1e-9), q)
        ts = self.tgt.surface
        faces, bary = locate_uv(ts.F, ts.UV, q, snap=True)
        return faces, bary, q

    def transfer_texture(self, out_dir: str | Path, *, name: str = "transfer", checker: int = 16,
                         texture: Optional[np.ndarray] = None, size: int = 1024, layout: str = "auto") -> dict:
        """Write the source mesh (original coordinates) with the target's texture baked through the map.

        OBJ + MTL + PNG and a GLB (``out_dir/name.*``). The texture is baked into the source's own UV
        layout (else xatlas, else its prepared disk; ``layout``) by
        :func:`neuralatlas.export.bake_texture_transfer`: every texel reads the target's texture (or
        ``texture``, or a checkerboard of ``checker`` squares over the target's disk when the target
        has none) with the per-corner UVs of the target face it maps to, so no chart seam smears.
        Returns the written paths.
        """
        from ..export import bake_texture_transfer, write_textured_mesh

        out = Path(out_dir)
        mesh = bake_texture_transfer(self, texture=texture, size=size, layout=layout, checker=checker)
        files = write_textured_mesh(out / f"{name}.obj", mesh)
        glb = write_textured_mesh(out / f"{name}.glb", mesh)[0]
        by = {p.suffix[1:]: str(p) for p in files}
        return {"obj": by["obj"], "mtl": by["mtl"], "png": by["png"], "glb": str(glb)}

    def dense_correspondence(self) -> dict:
        """Every vertex of the source input mesh (kept by cleaning) → target face, barycentrics, xyz."""
        ids = np.where(self.src.surface.vmap >= 0)[0]
        pts = self.transfer(Keypoints("indices", ids, None, "all vertices"))
        return {"source_vertex": ids, "target_xyz": np.array([p["xyz"] for p in pts]),
                "target_face": np.array([p.get("face", -1) for p in pts], dtype=np.int64),
                "target_vertices": np.array([p.get("vertices", [-1, -1, -1]) for p in pts], dtype=np.int64),
                "barycentric": np.array([p.get("barycentric", [0, 0, 0]) for p in pts])}

    # ---------------------------------------------------------------- I/O
    def save(self, path: str | Path) -> Path:
        arrays, desc = {}, {}
        sa, sd, sm = self.src.to_arrays()
        for k, v in sa.items():
            arrays[f"src/{k}"], desc[f"src/{k}"] = v, "source map: " + sd[k]
        meta = dict(self.meta)
        meta["src"] = sm
        if isinstance(self.tgt, AnalyticSurface):
            meta["tgt"] = {"analytic": self.tgt.name}
        else:
            ta, td, tm = self.tgt.to_arrays()
            for k, v in ta.items():
                arrays[f"tgt/{k}"], desc[f"tgt/{k}"] = v, "target map: " + td[k]
            meta["tgt"] = tm
        for k, v in self.H.h.state_dict().items():
            arrays[f"h/{k}"], desc[f"h/{k}"] = v.detach().cpu().numpy(), "weight of h"
        arrays["R"], desc["R"] = np.asarray(self.H.R.cpu().numpy(), dtype=np.float64), "2x2 rotation applied to h's input"
        if hasattr(self.H, "dQ"):
            arrays["dQ"] = self.H.dQ.detach().cpu().numpy().astype(np.float64)
            desc["dQ"] = "#Vc by 2: displacement of H at each vertex of the source's cut mesh (vertex stage)"
        arrays["P"], desc["P"] = self.P, "K by 2: source keypoint pre-images in the domain"
        arrays["Q"], desc["Q"] = self.Q, "K by 2: target keypoint pre-images in the domain"
        return write_npz(path, kind=KIND, version=1, arrays=arrays, descriptions=desc, meta=meta)

    @classmethod
    def load(cls, path: str | Path) -> "SurfacePair":
        arrays, meta = read_npz(path, kind=KIND, max_version=1)

        def sub(prefix):
            return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}

        try:
            src = NeuralSurfaceMap.from_arrays(sub("src/"), meta["src"], source=str(path), device="cpu")
            tgt = (analytic_target(meta["tgt"]["analytic"]) if "analytic" in meta["tgt"] else
                   NeuralSurfaceMap.from_arrays(sub("tgt/"), meta["tgt"], source=str(path), device="cpu"))
            h = ResidualPlanarMap(PlanarMapConfig(**meta["config"]["network"]))
            h.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in sub("h/").items()})
        except (KeyError, TypeError, RuntimeError) as exc:
            raise FormatError(f"{path}: corrupted surface map pair ({exc.__class__.__name__})") from None
        m = {k: v for k, v in meta.items() if k not in ("format", "kind", "version", "arrays", "src", "tgt")}
        H = CompositeMap(h, arrays["R"])
        if "dQ" in arrays:
            from .refine import VertexRefinedMap

            if arrays["dQ"].shape != (src.surface.UV.shape[0], 2):
                raise FormatError(f"{path}: corrupted surface map pair (dQ does not match the source mesh)")
            H = VertexRefinedMap(H, src.surface, torch.from_numpy(np.array(arrays["dQ"], dtype=np.float32)))
        return cls(src, tgt, H, arrays["P"], arrays["Q"], m)


def inconsistent_keypoints(P: np.ndarray, Q: np.ndarray, *, threshold: float = 0.5) -> list[str]:
    """Warnings for interior keypoint pairs that the two cuts place far apart in Ω.

    ``P``, ``Q``: (K, 2) interior keypoint pre-images in Ω_S and Ω_T. After the best
    rotation R, a pair with |R Pᵢ − Qᵢ| > ``threshold`` (Ω has radius 1) almost always
    means that the cut paths pass the keypoint on different sides on the two shapes,
    so no continuous h can match it: cut through that keypoint too.
    """
    if len(P) == 0:
        return []
    R = fit_rotation(P, Q)
    d = np.linalg.norm(P @ R.T - Q, axis=1)
    return [f"keypoint constraint {i} lies {d[i]:.2f} apart in the two disks (radius 1): the cuts probably "
            f"pass it on different sides; add it to --cut-through" for i in np.flatnonzero(d > threshold)]


def map_surfaces(src: NeuralSurfaceMap, tgt, kp_src: Optional[Keypoints], kp_tgt: Optional[Keypoints],
                 config: Optional[PairConfig] = None, *, seed: int = 0,
                 heldout: Optional[tuple[Keypoints, Keypoints]] = None, callback=None) -> SurfacePair:
    """Optimise a keypoint-constrained map between two fitted surfaces (or onto an analytic target).

    Constraints: the boundary landmarks of surfaces cut through keypoints (same angles
    on both) and every other keypoint (interior). Returns a :class:`SurfacePair` whose
    ``meta["metrics"]`` holds ours, ``proxy`` (H = R) and, with ``heldout``, held-out errors.
    ``callback(step, H)`` is called after every optimisation step.
    """
    cfg = config or PairConfig()
    Ls, cut_s = landmark_constraints(src.surface)
    if isinstance(tgt, AnalyticSurface):
        Lt, cut_t = np.zeros((0, 2)), []
        if kp_src is not None or kp_tgt is not None:
            raise NeuralAtlasError("keypoints are not supported for analytic targets")
        Ls = np.zeros((0, 2))
    else:
        Lt, cut_t = landmark_constraints(tgt.surface)
    if Ls.shape != Lt.shape:
        raise NeuralAtlasError(f"the two surfaces were cut through different numbers of keypoints "
                               f"({len(cut_s)} and {len(cut_t)})")
    Ps, Qs = [Ls], [Lt]
    Pk = Qk_xyz = None
    if kp_src is not None:
        if kp_tgt is None or len(kp_src) != len(kp_tgt):
            raise NeuralAtlasError(f"keypoint counts differ: {len(kp_src)} on the source, "
                                   f"{0 if kp_tgt is None else len(kp_tgt)} on the target")
        us, keep_s = _interior_keypoints(kp_src, src.surface, cut_s)
        ut, keep_t = _interior_keypoints(kp_tgt, tgt.surface, cut_t)
        keep = keep_s & keep_t
        Ps.append(us[keep])
        Qs.append(ut[keep])
        Pk, Qk_xyz = us, tgt.surface.evaluate_uv(ut).points
    P, Q = np.concatenate(Ps), np.concatenate(Qs)
    warnings = inconsistent_keypoints(P[Ls.shape[0]:], Q[Ls.shape[0]:])
    for w in warnings:
        logger.warning(w)
    H, info = optimize_pair(src, tgt, P, Q, cfg, seed=seed, callback=callback)
    ho = None
    if heldout is not None:
        hs, ht = heldout
        if len(hs) != len(ht):
            raise NeuralAtlasError(f"held-out keypoint counts differ: {len(hs)} and {len(ht)}")
        ho = (keypoints_to_uv(hs, src.surface), tgt.surface.evaluate_uv(keypoints_to_uv(ht, tgt.surface)).points)
    t0 = time.perf_counter()
    ours = evaluate_pair(H, src, tgt, Pk, Qk_xyz, heldout=ho)
    proxy_H = CompositeMap(ResidualPlanarMap(PlanarMapConfig(**cfg.network)), np.asarray(info["rotation"]))
    proxy = evaluate_pair(proxy_H, src, tgt, Pk, Qk_xyz, heldout=ho)
    metrics = {**ours, "seconds": info["seconds"], "iterations": info["iterations"], "proxy": proxy,
               "eval_seconds": round(time.perf_counter() - t0, 3)}
    metrics["lr_reductions"] = info.get("lr_reductions", 0)
    if "repair" in info:
        metrics["repair"] = info["repair"]
    if "vertex_start" in info:
        metrics["vertex_start"] = info["vertex_start"]
    meta = {"config": asdict(cfg), "seed": seed, "metrics": metrics, "warnings": warnings, "history": info["history"],
            "events": info.get("events", []),
            "rotation": info["rotation"], "keypoints": {"constraints": int(P.shape[0]), "landmarks": int(Ls.shape[0])}}
    return SurfacePair(src, tgt, H, P, Q, meta)
