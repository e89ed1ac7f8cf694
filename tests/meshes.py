"""Small generated meshes for tests: V (#V, 3) float64, F (#F, 3) int64."""
from __future__ import annotations

import numpy as np


def grid_disk(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A flat square grid (a disk), n × n vertices in [0, 1]², slightly bumped in z."""
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="xy")
    V = np.stack([x.ravel(), y.ravel(), 0.05 * np.sin(3 * x.ravel()) * np.cos(2 * y.ravel())], axis=1)
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            F += [[a, b, d], [a, d, c]]
    return V, np.asarray(F, dtype=np.int64)


def ring_disk(rings: int = 16, phase: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The unit disk as concentric rings of points (ring k turned by phase·k), Delaunay-triangulated:
    UV (#V, 2) and F (#F, 3), every triangle counter-clockwise."""
    from matplotlib.tri import Triangulation

    pts = [[0.0, 0.0]]
    for k in range(1, rings + 1):
        r = k / rings
        n = max(6, int(2 * np.pi * r * rings))
        t = np.arange(n) / n * 2 * np.pi + phase * k
        pts += list(np.c_[r * np.cos(t), r * np.sin(t)])
    UV = np.array(pts)
    F = Triangulation(UV[:, 0], UV[:, 1]).triangles.astype(np.int64)
    e1, e2 = UV[F[:, 1]] - UV[F[:, 0]], UV[F[:, 2]] - UV[F[:, 0]]
    neg = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    F[neg] = F[neg][:, [0, 2, 1]]
    return UV, F


def sphere(subdivisions: int = 3):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def torus(major: float = 1.0, minor: float = 0.35, sections: int = 40, tube: int = 16):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, sections, endpoint=False),
                       np.linspace(0, 2 * np.pi, tube, endpoint=False), indexing="ij")
    V = np.stack([(major + minor * np.cos(v)) * np.cos(u), (major + minor * np.cos(v)) * np.sin(u),
                  minor * np.sin(v)], axis=-1).reshape(-1, 3)
    F = []
    for i in range(sections):
        for j in range(tube):
            a = i * tube + j
            b = ((i + 1) % sections) * tube + j
            c = i * tube + (j + 1) % tube
            d = ((i + 1) % sections) * tube + (j + 1) % tube
            F += [[a, b, d], [a, d, c]]
    return V, np.asarray(F, dtype=np.int64)


def double_torus(resolution: int = 48):
    """Genus-2 surface: marching cubes of the union of two overlapping tori."""
    import igl

    lin = np.linspace(-2.2, 2.2, resolution)
    lz = np.linspace(-0.8, 0.8, resolution // 2)
    X, Y, Z = np.meshgrid(lin, lin * 0.6, lz, indexing="ij")
    GV = np.stack([X.ravel(order="F"), Y.ravel(order="F"), Z.ravel(order="F")], axis=1)

    def tor(p, cx):
        q = np.sqrt((p[:, 0] - cx) ** 2 + p[:, 1] ** 2) - 0.85
        return np.sqrt(q**2 + p[:, 2] ** 2) - 0.35

    S = np.minimum(tor(GV, -0.9), tor(GV, 0.9))
    V, F = igl.marching_cubes(S, GV, resolution, resolution, resolution // 2, 0.0)[:2]
    return np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)


def sphere_with_holes(subdivisions: int = 3, holes: int = 3):
    """An icosphere with ``holes`` caps removed (a sphere with that many boundary loops)."""
    V, F = sphere(subdivisions)
    centers = np.array([[1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 1, 0]], dtype=float)[:holes]
    cen = V[F].mean(axis=1)
    keep = np.ones(F.shape[0], dtype=bool)
    for c in centers:
        keep &= np.linalg.norm(cen - c, axis=1) > 0.3
    F = F[keep]
    used = np.unique(F)
    remap = -np.ones(V.shape[0], dtype=np.int64)
    remap[used] = np.arange(used.size)
    return V[used], remap[F]


def write_obj(path, V, F):
    with open(path, "w") as f:
        for v in V:
            f.write(f"v {v[0]:.17g} {v[1]:.17g} {v[2]:.17g}\n")
        for t in F:
            f.write(f"f {t[0] + 1} {t[1] + 1} {t[2] + 1}\n")
    return path


def flat_ellipse(a: float = 2.0, b: float = 1.0, n: int = 40):
    """A flat elliptic disk (z = 0) triangulated by Delaunay: no corners, anisotropic against a circle."""
    from scipy.spatial import Delaunay

    t = np.linspace(0, 2 * np.pi, 4 * n, endpoint=False)
    B = np.c_[a * np.cos(t), b * np.sin(t)]
    h = 2 * a / n
    xs, ys = np.meshgrid(np.arange(-a, a, h * 0.9), np.arange(-b, b, h * 0.9))
    P = np.c_[xs.ravel(), ys.ravel()]
    P = P[(P[:, 0] / a) ** 2 + (P[:, 1] / b) ** 2 < (1 - 0.6 * h / b) ** 2]
    UV = np.r_[B, P]
    F = Delaunay(UV).simplices
    return np.c_[UV, np.zeros(len(UV))], np.asarray(F, dtype=np.int64)
