"""A learned atlas as a result: :class:`SurfaceAtlas` (file kind ``"surface_atlas"``).

The file holds the network weights as arrays (``param.<name>``), each shape's
normalised mesh (``shape<i>.V``, ``shape<i>.F``) or point cloud subsample
(``shape<i>.points``, ``shape<i>.normals``) and normalisation
(``shape<i>.center``), the :class:`~neuralatlas.atlas.train.AtlasConfig` and the
model spec as JSON in the metadata.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from ..errors import NeuralAtlasError
from .inputs import Shape
from .model import AtlasModel, AtlasSpec

__all__ = ["SurfaceAtlas", "transfer_points", "transfer_keypoints", "KIND", "VERSION"]

KIND = "surface_atlas"
VERSION = 1
_MAX_CLOUD = 200_000


class SurfaceAtlas:
    """Domain, φ_i, ψ_i for ``n_shapes`` shapes. Coordinates: normalised unless a method says input."""

    KIND = KIND

    def __init__(self, model: AtlasModel, config: dict, shapes: Sequence[Shape], *, history=None, train=None,
                 command: str = "", meta: Optional[dict] = None):
        self.model = model.eval()
        self.config = dict(config)
        self.shapes = list(shapes)
        self.history = list(history or [])
        self.train = dict(train or {})
        self.command = command
        self.meta = meta or {}
        if len(self.shapes) != model.spec.n_shapes:
            raise NeuralAtlasError("number of shapes does not match the model")

    @property
    def n_shapes(self) -> int:
        return len(self.shapes)

    @property
    def alpha(self) -> float:
        return float(self.model.spec.alpha)

    @property
    def device(self) -> torch.device:
        """Where the networks are (see :meth:`to`); inputs and outputs stay numpy on the CPU."""
        return next(self.model.parameters()).device

    def to(self, device) -> "SurfaceAtlas":
        """Move the networks to ``device`` (``"cpu"``, ``"cuda"``, ``"auto"``) in place; returns self."""
        from .train import resolve_device

        self.model.to(resolve_device(str(device)))
        return self

    @property
    def has_chart(self) -> bool:
        return self.model.psi is not None

    def shape_index(self, key) -> int:
        """Index of a shape given its index (int or digit string) or its name."""
        names = [s.name for s in self.shapes]
        if isinstance(key, str) and key in names:
            return names.index(key)
        try:
            return self._check(int(key))
        except ValueError:
            raise NeuralAtlasError(f"no shape {key!r} in the atlas (shapes: {', '.join(names)})") from None

    def _check(self, i: int) -> int:
        if not 0 <= int(i) < self.n_shapes:
            raise NeuralAtlasError(f"shape index {i} out of range (the atlas has {self.n_shapes} shapes: "
                                   f"{', '.join(s.name for s in self.shapes)})")
        return int(i)

    # ---- evaluation in numpy -------------------------------------------------------------
    @torch.no_grad()
    def parametrisation(self, i: int, uv: np.ndarray, patch: Optional[np.ndarray] = None
                        ) -> tuple[np.ndarray, np.ndarray]:
        """φ_i at domain points ``uv (N, 2)`` → (normalised points (N, 3), unit normals (N, 3))."""
        i = self._check(i)
        dev = self.device
        x = torch.as_tensor(np.asarray(uv), dtype=torch.float32, device=dev)
        p = None if patch is None else torch.as_tensor(np.asarray(patch), dtype=torch.int64, device=dev)
        xyz, n, _ = self.model.phi(x, i, p)  # the Jacobian is propagated by hand: no autograd needed
        return xyz.double().cpu().numpy(), (n / self.alpha).double().cpu().numpy()

    @torch.no_grad()
    def chart(self, i: int, xyz: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """ψ_i of normalised points (N, 3) with unit normals (N, 3) → domain points (N, 2)."""
        i = self._check(i)
        if not self.has_chart:
            raise NeuralAtlasError("this atlas was learned without a chart map ψ (method without ψ)")
        P = torch.as_tensor(np.asarray(xyz), dtype=torch.float32, device=self.device)
        N = torch.as_tensor(np.asarray(normals), dtype=torch.float32, device=self.device) * self.alpha
        return self.model.chart(P, N, i).double().cpu().numpy()

    @torch.no_grad()
    def sample(self, i: int, n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``n`` reconstructed points of shape i drawn through the learned distribution P.

        Returns ``(uv (n, 2), patch (n,), points (n, 3) normalised, unit normals (n, 3))``.
        """
        g = torch.Generator().manual_seed(seed)
        x, patch = self.model.domain.sample(n, generator=g)
        x, patch = x.cpu(), patch.cpu()
        P, N = self.parametrisation(i, x.numpy(), patch.numpy())
        return x.double().numpy(), patch.numpy(), P, N

    def surface_normals_at(self, i: int, points: np.ndarray) -> np.ndarray:
        """Unit normals of shape i's input surface at normalised points (N, 3) (closest point)."""
        sh = self.shapes[self._check(i)]
        points = np.asarray(points, dtype=np.float64)
        if sh.kind == "mesh":
            import igl

            _, fi, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(points), np.ascontiguousarray(sh.V),
                                                       np.ascontiguousarray(sh.F))
            V, F = sh.V, sh.F
            cr = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
            fn = cr / np.linalg.norm(cr, axis=1, keepdims=True)
            return fn[np.asarray(fi, dtype=np.int64)]
        from scipy.spatial import cKDTree

        _, k = cKDTree(sh.points).query(points)
        return sh.normals[k]

    def correspond(self, i: int, j: int, points: np.ndarray, normals: Optional[np.ndarray] = None, *,
                   search_samples: int = 20_000, seed: int = 0) -> np.ndarray:
        """Normalised points of shape i (N, 3) → shape j: ``φ̃_j(ψ_i(p, n))`` (N, 3), normalised.

        Without ψ (baselines) the paper's fallback: sample P, map with φ_i, take the
        domain point whose image is closest to p and map it with φ_j.
        """
        i, j = self._check(i), self._check(j)
        points = np.asarray(points, dtype=np.float64)
        if self.has_chart:
            if normals is None:
                normals = self.surface_normals_at(i, points)
            uv = self.chart(i, points, normals)
            return self.parametrisation(j, uv)[0]
        from scipy.spatial import cKDTree

        uv, patch, P, _ = self.sample(i, search_samples, seed=seed)
        _, k = cKDTree(P).query(points)
        return self.parametrisation(j, uv[k], patch[k])[0]

    # ---- file format -------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        from ..io.npzfile import write_npz

        arrays, desc = {}, {}
        for name, t in self.model.state_dict().items():
            arrays[f"param.{name}"] = t.detach().cpu().numpy()
            desc[f"param.{name}"] = f"network weight {name} {tuple(t.shape)}"
        shapes_meta = []
        for k, sh in enumerate(self.shapes):
            arrays[f"shape{k}.center"] = np.asarray(sh.center, dtype=np.float64)
            desc[f"shape{k}.center"] = "3: centre removed by the normalisation (input coordinates)"
            if sh.kind == "mesh":
                arrays[f"shape{k}.V"], arrays[f"shape{k}.F"] = sh.V, sh.F
                fidx = sh.face_index if sh.face_index is not None else np.arange(len(sh.F))
                arrays[f"shape{k}.face_index"] = np.asarray(fidx, dtype=np.int64)
                desc[f"shape{k}.face_index"] = "#F: the input file's face id of each stored triangle"
                desc[f"shape{k}.V"] = "#V by 3 normalised vertices"
                desc[f"shape{k}.F"] = "#F by 3 triangles (zero-area ones dropped)"
            else:
                P, N = sh.points, sh.normals
                if len(P) > _MAX_CLOUD:
                    sel = np.random.default_rng(0).choice(len(P), _MAX_CLOUD, replace=False)
                    P, N = P[sel], N[sel]
                arrays[f"shape{k}.points"], arrays[f"shape{k}.normals"] = P, N
                desc[f"shape{k}.points"] = "N by 3 normalised points (subsample of at most 200000)"
                desc[f"shape{k}.normals"] = "N by 3 unit normals"
            shapes_meta.append({"name": sh.name, "source": sh.source, "kind": sh.kind, "scale": sh.scale})
        summary = {"shapes": self.n_shapes, "method": self.config.get("method"), "preset": self.config.get("name"),
                   **{k: self.train[k] for k in ("steps", "seconds") if k in self.train}}
        if self.history:
            summary["final_chamfer"] = self.history[-1].get("chamfer")
        from .. import __version__

        meta = {"spec": self.model.spec_dict(), "config": self.config, "shapes": shapes_meta,
                "history": self.history, "train": self.train, "summary": summary,
                "provenance": {"command": self.command, "neuralatlas": __version__}}
        return write_npz(path, kind=KIND, version=VERSION, arrays=arrays, descriptions=desc, meta=meta)

    @classmethod
    def load(cls, path: str | Path) -> "SurfaceAtlas":
        from ..io.npzfile import read_npz
        from ..errors import FormatError

        arrays, meta = read_npz(path, kind=KIND, max_version=VERSION)
        try:
            spec = AtlasSpec(**meta["spec"])
            model = AtlasModel(spec)
            state = {k[len("param."):]: torch.as_tensor(v) for k, v in arrays.items() if k.startswith("param.")}
            model.load_state_dict(state)
            shapes = []
            for k, sm in enumerate(meta["shapes"]):
                c = arrays[f"shape{k}.center"]
                if sm["kind"] == "mesh":
                    shapes.append(Shape(sm["name"], sm["source"], "mesh", c, float(sm["scale"]),
                                        V=arrays[f"shape{k}.V"], F=arrays[f"shape{k}.F"],
                                        face_index=arrays[f"shape{k}.face_index"]))
                else:
                    shapes.append(Shape(sm["name"], sm["source"], "points", c, float(sm["scale"]),
                                        points=arrays[f"shape{k}.points"], normals=arrays[f"shape{k}.normals"]))
        except (KeyError, TypeError, RuntimeError) as exc:
            raise FormatError(f"{path}: corrupted surface atlas ({exc.__class__.__name__}: {exc})") from None
        return cls(model, meta["config"], shapes, history=meta.get("history"), train=meta.get("train"),
                   command=meta.get("provenance", {}).get("command", ""), meta=meta)


def transfer_points(atlas: SurfaceAtlas, i: int, j: int, points_xyz: np.ndarray) -> list[dict]:
    """Send points of shape ``i`` (input coordinates, (N, 3)) to shape ``j``: ``q = φ_j(ψ_i(p))``.

    Returns one dict per point, the same JSON as a map's transfer: ``xyz`` (shape j's input
    coordinates, on its surface when j is a mesh) and, for a mesh j, ``face`` (j's input face id), ``vertices`` and ``barycentric``; ``xyz_atlas``
    is the raw φ_j output before the projection onto the surface.
    """
    i, j = atlas._check(i), atlas._check(j)
    P = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    si, sj = atlas.shapes[i], atlas.shapes[j]
    q = atlas.correspond(i, j, si.to_normalised(P))
    if sj.kind != "mesh":
        return [{"xyz": sj.to_input(x).tolist()} for x in q]
    import igl

    _, fi, C = igl.point_mesh_squared_distance(np.ascontiguousarray(q), np.ascontiguousarray(sj.V),
                                               np.ascontiguousarray(sj.F))
    fi = np.asarray(fi, dtype=np.int64)
    C = np.asarray(C)
    fidx = sj.face_index if sj.face_index is not None else np.arange(len(sj.F))
    tri = sj.V[sj.F[fi]]
    bary = _barycentric(C, tri)
    out = []
    for k in range(len(q)):
        out.append({"xyz": sj.to_input(C[k]).tolist(), "face": int(fidx[fi[k]]), "vertices": sj.F[fi[k]].tolist(),
                    "barycentric": bary[k].tolist(), "xyz_atlas": sj.to_input(q[k]).tolist()})
    return out


def transfer_keypoints(atlas: SurfaceAtlas, i, j, kp) -> list[dict]:
    """:func:`transfer_points` for a :class:`~neuralatlas.io.keypoints.Keypoints` of shape ``i``
    (vertex ids of i's mesh, ``x y z`` points or ``.vts`` rows, in i's input coordinates).
    ``i``/``j``: shape indices or names."""
    i, j = atlas.shape_index(i), atlas.shape_index(j)
    sh = atlas.shapes[i]
    P = kp.points if kp.points is not None else sh.to_input(sh.keypoint_positions(kp))
    return transfer_points(atlas, i, j, P)


def _barycentric(P: np.ndarray, tri: np.ndarray) -> np.ndarray:
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, P - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    B = np.stack([1 - v - w, v, w], 1)
    return np.clip(B, 0, 1) / np.clip(B, 0, 1).sum(1, keepdims=True)
