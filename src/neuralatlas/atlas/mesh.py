"""From distribution to domain to mesh (Sec. 3.2, Fig. 3), textures and pictures.

* :func:`domain_mesh`: threshold the learned density P on a grid and keep the
  triangles whose three corners have density ≥ ``threshold`` × the mean
  density of P's own samples (for AtlasNet squares: the whole unit square);
* :func:`atlas_meshes`: map the triangulated domain with φ_i to one 3D mesh per
  shape (the file's coordinates); the UVs are the domain coordinates, mapped
  affinely to [0, 1]² by one common frame, so one texture drawn on the shared
  domain (a checkerboard or any image) lands consistently on every shape;
* :func:`write_textured_obj` (OBJ + MTL + PNG), :func:`render_density`,
  :func:`render_shapes` (matplotlib, offscreen).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from ..io.npzfile import atomic_path

__all__ = ["domain_mesh", "atlas_meshes", "square_patch_frames", "checkerboard", "write_textured_obj", "render_density",
           "render_shapes", "AtlasMesh", "sample_texture"]


def _grid(lo: np.ndarray, hi: np.ndarray, res: int) -> tuple[np.ndarray, np.ndarray]:
    u = np.linspace(lo[0], hi[0], res)
    v = np.linspace(lo[1], hi[1], res)
    UU, VV = np.meshgrid(u, v)
    P = np.c_[UU.ravel(), VV.ravel()]
    i, j = np.meshgrid(np.arange(res - 1), np.arange(res - 1))
    a = (j * res + i).ravel()
    b, c, d = a + 1, a + res, a + res + 1
    F = np.r_[np.c_[a, b, d], np.c_[a, d, c]]
    return P, F


def _compact(P: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(F)
    remap = np.full(len(P), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return P[used], remap[F]


def domain_mesh(atlas, *, patch: int = 0, resolution: int = 128, threshold: float = 0.2, seed: int = 0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated 2D domain of one patch: ``(uv (n, 2), F (m, 3))`` (see the module docstring)."""
    dom = atlas.model.domain
    lo, hi = dom.bounds(patch)
    P, F = _grid(lo, hi, resolution)
    if dom.kind == "squares":
        return P, F
    dens = dom.density(torch.as_tensor(P, dtype=torch.float32), patch=patch).double().numpy()
    g = torch.Generator().manual_seed(seed)
    xs, ps = dom.sample(4000, generator=g)
    xs = xs[ps == patch]
    ref = float(dom.density(xs.detach(), patch=patch).mean()) if len(xs) else float(dens.max())
    keep = (dens[F] >= threshold * ref).all(axis=1)
    if not keep.any():
        keep = dens[F].min(axis=1) >= np.quantile(dens[F].min(axis=1), 0.5)
    return _compact(P, F[keep])


def square_patch_frames(patches: int, *, gutter: float = 1 / 32) -> np.ndarray:
    """Where each of ``patches`` unit squares goes in [0, 1]²: ``(patches, 3)`` rows ``(u0, v0, size)``.

    Patch p's domain point x ∈ [0, 1]² has texture coordinate ``(u0, v0) + size · x``. The squares fill a
    grid of ⌈√patches⌉ columns, row by row from the top left, one cell each, with ``gutter`` (a fraction of
    a cell) left empty on every side so that texture filtering does not bleed from one patch into the next
    (one square is the whole texture).
    Ten squares fill 10 of 16 cells, 55 % of the texture inside the gutters (a row of them used a tenth).
    """
    if patches == 1:  # nothing to bleed from: the whole texture
        return np.array([[0.0, 0.0, 1.0]])
    cols = int(np.ceil(np.sqrt(patches)))
    rows = int(np.ceil(patches / cols))
    cell = 1.0 / max(cols, rows)
    p = np.arange(patches)
    u0 = (p % cols + gutter) * cell
    v0 = 1.0 - (p // cols + 1 - gutter) * cell
    return np.c_[u0, v0, np.full(patches, cell * (1 - 2 * gutter))]


class AtlasMesh:
    """One shape's mesh: ``V (n, 3)`` file coordinates, ``F (m, 3)``, ``UV (n, 2)`` in [0, 1]², ``domain (n, 2)``."""

    def __init__(self, name, V, F, UV, domain, normals):
        self.name, self.V, self.F, self.UV, self.domain, self.normals = name, V, F, UV, domain, normals


def atlas_meshes(atlas, *, resolution: int = 128, threshold: float = 0.2) -> list[AtlasMesh]:
    """One :class:`AtlasMesh` per shape, all from the same triangulated domain (patches apart in UV).

    ``resolution``: the grid size of the domain; for AtlasNet's unit squares, of the texture they tile
    (:func:`square_patch_frames`), so ten squares at 128 are ten grids of 30 × 30 vertices, one texel size
    for every patch, and about as many faces as one square at 93."""
    dom = atlas.model.domain
    if dom.kind == "squares":  # the unit squares laid out in a grid; ``resolution`` spans the whole texture
        frames = square_patch_frames(dom.patches)
        res = max(2, int(round(resolution * frames[0, 2])))
        parts = [domain_mesh(atlas, patch=p, resolution=res, threshold=threshold) for p in range(dom.patches)]
        uvs = [fr[:2] + fr[2] * P for (P, _), fr in zip(parts, frames)]
    else:
        parts = [domain_mesh(atlas, patch=p, resolution=resolution, threshold=threshold)
                 for p in range(dom.patches)]
        allP = np.concatenate([P for P, _ in parts])
        lo, hi = allP.min(0), allP.max(0)
        s = float((hi - lo).max()) or 1.0
        uvs = [(P - lo) / s for P, _ in parts]
    out = []
    for i, sh in enumerate(atlas.shapes):
        Vs, Fs, UVs, Ds, Ns, off = [], [], [], [], [], 0
        for p, ((P, F), uv) in enumerate(zip(parts, uvs)):
            X, N = atlas.parametrisation(i, P, np.full(len(P), p, dtype=np.int64))
            Vs.append(sh.to_input(X)); Ns.append(N); Fs.append(F + off); UVs.append(uv); Ds.append(P)
            off += len(P)
        out.append(AtlasMesh(sh.name, np.concatenate(Vs), np.concatenate(Fs), np.concatenate(UVs),
                             np.concatenate(Ds), np.concatenate(Ns)))
    return out


def checkerboard(size: int = 512, squares: int = 16) -> np.ndarray:
    """A coloured checkerboard texture (size, size, 3) uint8: hue varies across the domain, so both
    the position and the orientation of the domain can be read on each shape."""
    import matplotlib

    t = (np.arange(size) + 0.5) / size
    U, V = np.meshgrid(t, t)
    chk = ((np.floor(U * squares) + np.floor(V * squares)) % 2).astype(float)
    rgb = matplotlib.colormaps["hsv"](0.85 * U)[..., :3] * (0.55 + 0.45 * V[..., None])
    rgb = rgb * (0.55 + 0.45 * chk[..., None])
    return (255 * np.clip(rgb[::-1], 0, 1)).astype(np.uint8)  # row 0 is v = 1 (image convention)


def sample_texture(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest texel colours (n, 3) in [0, 1] at ``uv (n, 2)`` ∈ [0, 1]² (v up)."""
    H, W = img.shape[:2]
    x = np.clip((uv[:, 0] * W).astype(int), 0, W - 1)
    y = np.clip(((1 - uv[:, 1]) * H).astype(int), 0, H - 1)
    return img[y, x, :3].astype(float) / 255.0


def write_textured_obj(path: str | Path, mesh: AtlasMesh, texture: np.ndarray) -> dict:
    """Write ``path`` (.obj) with ``vt`` = the mesh's UVs, plus ``.mtl`` and ``.png`` next to it (trimesh's exporter)."""
    from ..export import TexturedMesh, write_textured_mesh

    files = write_textured_mesh(path, TexturedMesh(mesh.V, mesh.F, np.clip(mesh.UV, 0, 1), texture, name=mesh.name))
    by = {p.suffix: str(p) for p in files}
    return {"obj": by[".obj"], "mtl": by[".mtl"], "texture": by[".png"]}


def render_density(atlas, path: str | Path, *, resolution: int = 256, texture: Optional[np.ndarray] = None,
                   meshes: Optional[Sequence[AtlasMesh]] = None) -> Path:
    """PNG: the learned density P (log scale) with its means, and the thresholded, textured domain."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    dom = atlas.model.domain
    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    ax = axes[0]
    if dom.kind == "squares":  # nothing is learned: P is uniform on each square; show their layout in UV
        from matplotlib.patches import Rectangle

        for p, (u0, v0, size) in enumerate(square_patch_frames(dom.patches)):
            ax.add_patch(Rectangle((u0, v0), size, size, facecolor=matplotlib.colormaps["magma"](0.75),
                                   edgecolor="k", linewidth=0.5))
            ax.text(u0 + size / 2, v0 + size / 2, str(p), ha="center", va="center", fontsize=9)
        ax.set_xlim(0, 1); ax.set_ylim(0, 1)
    else:
        for p in range(dom.patches):
            lo, hi = dom.bounds(p)
            P, _ = _grid(lo, hi, resolution)
            d = dom.density(torch.as_tensor(P, dtype=torch.float32), patch=p).numpy().reshape(resolution, resolution)
            ax.imshow(np.log10(d + 1e-3), origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]), cmap="magma",
                      alpha=1.0 if dom.patches == 1 else 0.6)
        mu = dom.means.detach().numpy()
        ax.scatter(mu[:, 0], mu[:, 1], s=0.3, c="c", alpha=0.4)
    ax.set_title(f"learned density P ({dom.kind}, K={dom.K}), log10" if dom.kind != "squares"
                 else f"{dom.patches} unit squares (uniform P), as laid out in texture coordinates")
    ax.set_aspect("equal")
    ax = axes[1]
    if meshes:
        m = meshes[0]
        tex = texture if texture is not None else checkerboard()
        col = sample_texture(tex, m.UV[m.F].mean(axis=1))
        from matplotlib.collections import PolyCollection

        ax.add_collection(PolyCollection(m.UV[m.F], facecolors=col, edgecolors="none"))
        ax.set_xlim(0, 1); ax.set_ylim(0, 1)
    ax.set_title("thresholded domain (texture coordinates)")
    ax.set_aspect("equal")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path


def render_shapes(meshes: Sequence[AtlasMesh], path: str | Path, *, texture: Optional[np.ndarray] = None,
                  max_faces: int = 30_000, up: str = "y") -> Path:
    """PNG: every shape's mesh with the shared-domain texture (flat Lambert shading, front and back views).

    ``up``: the vertical axis (``"y"``, the OBJ convention, or ``"z"``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tex = texture if texture is not None else checkerboard()
    n = len(meshes)
    fig = plt.figure(figsize=(3.6 * n, 7.0))
    axis = {"x": 0, "y": 1, "z": 2}[up]
    for k, m in enumerate(meshes):
        F = m.F
        if len(F) > max_faces:
            F = F[np.random.default_rng(0).choice(len(F), max_faces, replace=False)]
        tri = m.V[F]
        c = tri.mean(axis=(0, 1))
        r = float(np.abs(tri - c).max()) or 1.0
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
        col = sample_texture(tex, m.UV[F].mean(axis=1))
        perm = [(axis + 1) % 3, (axis + 2) % 3, axis]  # plot with the up axis as matplotlib's z
        tri_p, fn_p, c_p = tri[..., perm], fn[:, perm], c[perm]
        for row, (elev, azim) in enumerate(((20, -60), (20, 120))):
            ax = fig.add_subplot(2, n, row * n + k + 1, projection="3d")
            view = np.array([np.cos(np.radians(elev)) * np.cos(np.radians(azim)),
                             np.cos(np.radians(elev)) * np.sin(np.radians(azim)), np.sin(np.radians(elev))])
            shade = 0.35 + 0.65 * np.abs(fn_p @ view)
            ax.add_collection3d(Poly3DCollection(tri_p, facecolors=col * shade[:, None], edgecolors="none"))
            ax.set_xlim(c_p[0] - r, c_p[0] + r); ax.set_ylim(c_p[1] - r, c_p[1] + r)
            ax.set_zlim(c_p[2] - r, c_p[2] + r)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=elev, azim=azim)
            ax.set_axis_off()
            if row == 0:
                ax.set_title(m.name)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return path
