"""``prepare``: any reasonable triangle mesh → a :class:`~neuralatlas.prepared.PreparedSurface`.

Steps: read (keeping UVs and texture) → clean → topology report → cut to a
disk → normalise (area π) → bijective parameterisation → verify. Each step
is a function of :mod:`neuralatlas.geometry` that can be called on its own.
"""
from __future__ import annotations

import datetime as _dt
import io as _io
import logging
import platform
import time
from pathlib import Path
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator, Optional, Sequence

import numpy as np

from . import __version__
from .errors import MeshError, ParameterizationError, TopologyError
from .geometry.clean import clean_mesh, triangle_areas
from .geometry.cut import cut_to_disk, seam_edges
from .geometry.distortion import area_weighted_mean, conformal_distortion, flipped_triangles, symmetric_dirichlet
from .geometry.io import read_mesh
from .geometry.normalize import area_normalization
from .geometry.parameterize import BOUNDARY_SHAPES, boundary_is_injective, parameterize_disk
from .geometry.topology import boundary_loops, euler_characteristic, topology_report
from .prepared import PreparedSurface

__all__ = ["prepare", "parameterization_metrics", "common_cut_order", "CUT_SPREAD", "CUT_SPREAD_CANDIDATES",
           "CutChoice", "disk_map_log_distortion", "choose_cut_spread"]

#: ``prepare(cut_spread=...)``'s default: how far each path of a cut through keypoints is kept off
#: the paths before it (see :func:`~neuralatlas.geometry.cut.path_through_vertices`).
CUT_SPREAD = 0.0

logger = logging.getLogger(__name__)


def parameterization_metrics(V: np.ndarray, F: np.ndarray, UV: np.ndarray) -> dict:
    """Flip count and distortion figures of a PL parameterisation.

    Symmetric Dirichlet per triangle is |J|²_F + |J⁻¹|²_F (4 at an isometry);
    the mean is area-weighted over the surface.
    """
    A = triangle_areas(V, F)
    sd = symmetric_dirichlet(V, F, UV)
    cd = conformal_distortion(V, F, UV)
    ok = np.isfinite(sd)
    return {
        "uv_flipped_triangles": int(flipped_triangles(F, UV).size),
        "uv_sym_dirichlet_median": float(np.median(sd)),
        "uv_sym_dirichlet_mean": area_weighted_mean(sd[ok], A[ok]) if ok.any() else float("inf"),
        "uv_sym_dirichlet_max": float(sd.max()),
        "uv_conformal_median": float(np.median(cd)),
    }


def common_cut_order(vertices, keypoints) -> np.ndarray:
    """The order in which to cut several shapes through their corresponding keypoints (K,).

    ``vertices``: one (#V, 3) array per shape, the mesh as given; ``keypoints``: one
    :class:`~neuralatlas.io.keypoints.Keypoints` of K rows per shape, row i the same point on every
    shape (indices into the mesh as given, or points). The chain through the keypoints in the
    returned order is the shortest on all shapes together (each shape's distances divided by its
    bounding-box diagonal; :func:`~neuralatlas.geometry.cut.shortest_common_chain`), so consecutive
    keypoints are neighbours (leg tip to the next leg tip) and the cut paths between them run the
    same way on every shape. An order that jumps across the body lets the paths pass the other
    keypoints on different sides of different shapes, and the disks then do not correspond.
    """
    from .geometry.cut import shortest_common_chain
    from .io.keypoints import KeypointError

    P, scales = [], []
    for V, kp in zip(vertices, keypoints):
        V = np.asarray(V, dtype=np.float64)
        if kp.indices is not None:
            if (kp.indices >= len(V)).any():
                raise KeypointError(f"{kp.source}: vertex index {int(kp.indices.max())} out of range "
                                    f"(the mesh has {len(V)} vertices)")
            P.append(V[kp.indices])
        else:
            P.append(np.asarray(kp.points, dtype=np.float64))
        scales.append(max(float(np.linalg.norm(V.max(0) - V.min(0))), 1e-300))
    if len({len(p) for p in P}) != 1:
        raise KeypointError("the shapes' cut keypoint files have different numbers of rows")
    return shortest_common_chain(P, scales=scales)


# ----------------------------------------------------------------------------
# how far apart to keep the paths of the cuts of shapes that are to be mapped onto each other
# ----------------------------------------------------------------------------
#: The spreads tried by ``choose_cut_spread`` (and by ``map`` / ``collection --cut-spread auto``).
CUT_SPREAD_CANDIDATES = (0.0, 1.0, 4.0)


@dataclass
class CutChoice:
    """The spread chosen for a set of shapes, their prepared surfaces and every candidate's score.

    Attributes
    ----------
    spread : float, the chosen α (``None`` when the shapes are not cut through keypoints)
    surfaces : list of PreparedSurface, one per shape, cut with ``spread``
    scores : dict α → mean disk-map log-mean SD over the pairs scored (lower is better)
    """

    spread: Optional[float]
    surfaces: list
    scores: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"spread": self.spread, "scores": {f"{a:g}": round(s, 4) for a, s in self.scores.items()},
                "rule": "least disk-map log-mean symmetric Dirichlet (neuralatlas.preparation.choose_cut_spread)"}


def _uncut(s):
    """The uncut mesh of a prepared surface: V (N, 3), F (F, 3) and each vertex's first cut copy (N,)."""
    n = int(s.J.max()) + 1
    first = np.full(n, -1, dtype=np.int64)
    order = np.arange(s.J.shape[0])[::-1]
    first[s.J[order]] = order
    V = np.zeros((n, 3))
    V[s.J] = s.V
    return V, s.J[s.F], first


def disk_map_log_distortion(src, tgt) -> float:
    """Log-mean symmetric Dirichlet of the map src → tgt through their disks:

        SD_log = exp( Σ_t a_t log SD_t / Σ_t a_t ),      a_t the source face areas,

    SD_t the symmetric Dirichlet of face t under the piecewise-linear vertex map below.

    ``src``, ``tgt``: :class:`~neuralatlas.prepared.PreparedSurface` on the same domain (both at area π,
    as ``prepare`` leaves them). Every uncut source vertex goes to the target's mesh point at its own
    disk coordinates (its first copy's, for a seam vertex); a face whose image collapses counts as
    SD 10⁶. Returns a float ≥ 4 (4 for an isometry).
    """
    from .metrics.inter_surface import face_symmetric_dirichlet

    V, F, first = _uncut(src)
    X = tgt.points_of_uv(src.UV[first] * (1 - 1e-9))
    d = face_symmetric_dirichlet(V, F, X)  # both shapes at the same area
    d = np.clip(np.where(np.isfinite(d), d, 1e6), 4.0, 1e6)
    a = triangle_areas(V, F)
    return float(np.exp((a * np.log(d)).sum() / a.sum()))


def choose_cut_spread(paths: Sequence, cuts: Sequence, *, candidates: Sequence[float] = CUT_SPREAD_CANDIDATES,
                      command: Optional[str] = None, callback=None) -> CutChoice:
    """Prepare every shape with each candidate spread and keep the one whose disks correspond best.

    Closed genus-0 shapes are cut through their corresponding keypoints along a chain of paths
    (:func:`~neuralatlas.geometry.cut.path_through_vertices`). Where a keypoint sits at the tip of a
    thin limb, the path in and the path out split the limb's tube into two strips whose widths each
    shape picks on its own; keeping each path off the ones before it (``spread`` α > 0) makes both
    shapes split it about in half. On shapes whose paths already agree the push only moves them,
    differently on each shape. Which one a set of shapes needs is decided before any map is fitted,
    by the map their cuts give for free: the identity of the disk between the parameterisations
    (the keypoints sit at the same angles on every disk). Its log-mean symmetric Dirichlet
    (:func:`disk_map_log_distortion`) measures how well the disks correspond over the bulk of the
    surface; the plain mean is ruled by a few faces that the map's optimisation fixes anyway. On the
    map benchmark's pairs it ranks the cuts as the optimised maps do (the chain for cow → spot,
    α = 4 for the ants). The rule is ours, not the paper's (whose shapes are cut by hand).

    ``paths``: K ≥ 2 mesh files; ``cuts``: one keypoint file or
    :class:`~neuralatlas.io.keypoints.Keypoints` per shape (rows in one common order, as
    :func:`~neuralatlas.cli.common.ordered_cuts` leaves them). The score of a spread is the mean of
    :func:`disk_map_log_distortion` from shape 0 to each other shape; ties keep the earlier candidate.
    Shapes that are not cut through their keypoints (open or of higher genus: ``prepare`` ignores the
    keypoints) are prepared once and returned with ``spread=None``. ``callback(α, score)`` is called
    after each candidate.
    """
    if len(paths) < 2 or len(paths) != len(cuts):
        raise ValueError("choose_cut_spread: give two or more shapes and one cut per shape")
    if not candidates:
        raise ValueError("choose_cut_spread: no candidate spreads")
    best, scores = None, {}
    for a in candidates:
        surfaces = [prepare(p, cut_through=c, cut_spread=float(a), command=command) for p, c in zip(paths, cuts)]
        if any(s.meta["cut"].get("landmarks") is None for s in surfaces):
            return CutChoice(spread=None, surfaces=surfaces, scores={})
        scores[float(a)] = float(np.mean([disk_map_log_distortion(surfaces[0], s) for s in surfaces[1:]]))
        if callback is not None:
            callback(float(a), scores[float(a)])
        if best is None or scores[float(a)] < scores[best[0]]:
            best = (float(a), surfaces)
    return CutChoice(spread=best[0], surfaces=best[1], scores=scores)


def _png_bytes(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = _io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def _cut_through(cleaned, top, keypoints, notes: list, spread: float):
    """Cleaned-mesh vertices of the cut keypoints and the cut edges through them (closed genus 0)."""
    from scipy.spatial import cKDTree

    from .geometry.cut import path_through_vertices
    from .io.keypoints import KeypointError, Keypoints, read_keypoints

    kp = keypoints if isinstance(keypoints, Keypoints) else read_keypoints(keypoints)
    if top.boundary_loops > 0 or top.genus > 0:
        notes.append(f"--cut-through ignored: the surface has genus {top.genus} and {top.boundary_loops} boundary "
                     "loops (open surfaces keep their natural boundary)")
        return None, None
    diag = float(np.linalg.norm(cleaned.V.max(0) - cleaned.V.min(0)))
    if kp.indices is not None:
        n_in = cleaned.vmap.shape[0]
        if (kp.indices >= n_in).any():
            raise KeypointError(f"{kp.source}: vertex index {int(kp.indices.max())} out of range "
                                f"(the mesh has {n_in} vertices)")
        c = cleaned.vmap[kp.indices]
        if (c < 0).any():
            raise KeypointError(f"{kp.source}: keypoint vertex {int(kp.indices[c < 0][0])} was removed by cleaning")
    else:
        d, c = cKDTree(cleaned.V).query(kp.points)
        if (d > 0.02 * diag).any():
            raise KeypointError(f"{kp.source}: a cut keypoint is {d.max() / diag:.3g} of the diagonal from the mesh")
    return np.asarray(c, dtype=np.int64), path_through_vertices(cleaned.V, cleaned.F, c, spread=spread)


def _landmark_boundary(cut, c: np.ndarray, V: np.ndarray):
    """Positions of the cut keypoints' copies on the boundary loop, and their angles (equally spaced)."""
    from .geometry.parameterize import boundary_to_circle_with_landmarks

    bnd = boundary_loops(cut.F)[0]
    expected = list(c) + list(c[-2:0:-1])
    labels = cut.J[bnd]
    start = int(np.where(labels == c[0])[0][0])
    bnd = np.roll(bnd, -start)
    labels = cut.J[bnd]
    pos = [i for i, l in enumerate(labels.tolist()) if l in set(c.tolist())]
    if [int(labels[i]) for i in pos] != [int(x) for x in expected]:
        raise ParameterizationError("the cut keypoints do not appear on the boundary in the expected order")
    angles = 2 * np.pi * np.arange(len(pos)) / len(pos)
    return bnd, np.asarray(pos), angles, boundary_to_circle_with_landmarks(V, bnd, np.asarray(pos), angles)


def _reorder(bnd: np.ndarray, bnd_uv: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Positions given along ``bnd`` re-ordered to follow ``boundary_loops(F)[0]``."""
    loop = boundary_loops(F)[0]
    where = {int(v): i for i, v in enumerate(bnd.tolist())}
    return bnd_uv[[where[int(v)] for v in loop.tolist()]]


@contextmanager
def _naming(path) -> Iterator[None]:
    """Prefix the file's name to a mesh error raised without it (every reader error names the file)."""
    try:
        yield
    except (MeshError, TopologyError) as exc:
        if str(exc).startswith(str(path)):
            raise
        raise type(exc)(f"{path}: {exc}") from None


def prepare(path: str | Path, *, boundary: str = "circle", texture: str | Path | None = None,
            slim_iterations: int = 20, command: Optional[str] = None, cut_through=None,
            cut_spread: float = CUT_SPREAD) -> PreparedSurface:
    """Turn a mesh file into a prepared surface.

    Parameters
    ----------
    path
        OBJ, PLY, OFF, STL, GLB or GLTF triangle mesh.
    boundary
        ``"circle"`` (unit disk, the default), ``"square"`` ([−s, s]², s = √π/2,
        area π) or ``"free"`` (SLIM free boundary).
    texture
        Optional texture image for a mesh with UVs.
    slim_iterations
        SLIM refinement iterations.
    command
        The command line that asked for it, recorded as provenance.
    cut_through
        A keypoint file (or :class:`~neuralatlas.io.keypoints.Keypoints`) for closed
        genus-0 surfaces: the cut runs along shortest paths through the keypoints in
        order, which land on the circle at equally spaced angles (k₁, …, k_n, k_{n−1}, …, k₂),
        so two shapes cut through corresponding keypoints get consistent disks.
    cut_spread
        With ``cut_through``: how far each path of the cut is kept off the paths before it (α of
        :func:`~neuralatlas.geometry.cut.path_through_vertices`; 0 = plain shortest paths). A path
        that leaves a limb's tip then runs down the far side of the limb from the one that came in,
        so two shapes split each limb alike.

    Returns
    -------
    PreparedSurface, whose ``meta`` holds the cleaning log, topology
    before and after cutting, timings and the metrics of :func:`parameterization_metrics`.

    Raises
    ------
    NeuralAtlasError (MeshError, TopologyError, ParameterizationError)
    """
    if boundary not in BOUNDARY_SHAPES:
        raise ParameterizationError(f"unknown boundary {boundary!r}; choose one of {', '.join(BOUNDARY_SHAPES)}")
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    def lap(name: str, t: float) -> float:
        now = time.perf_counter()
        timings[name] = round(now - t, 4)
        return now

    t = t0
    mesh = read_mesh(path, texture=texture)
    t = lap("read", t)
    with _naming(path):
        cleaned = clean_mesh(mesh.V, mesh.F)
    t = lap("clean", t)
    top_before = topology_report(cleaned.F)
    c, cut_edges = (None, None)
    if cut_through is not None:
        if boundary != "circle":
            raise ParameterizationError("--cut-through works with the circle boundary")
        c, cut_edges = _cut_through(cleaned, top_before, cut_through, mesh.notes, cut_spread)
    with _naming(path):
        cut = cut_to_disk(cleaned.V, cleaned.F, cut_edges=cut_edges)
    if cut_edges is not None:
        cut.method = f"shortest paths through {len(c)} keypoints"
    t = lap("cut", t)
    transform = area_normalization(cut.V, cut.F)
    V = transform.apply(cut.V)
    landmarks = None
    if c is not None:
        bnd, pos, angles, bnd_uv = _landmark_boundary(cut, c, V)
        uvres = parameterize_disk(V, cut.F, boundary=boundary, slim_iterations=slim_iterations,
                                  boundary_uv=_reorder(bnd, bnd_uv, cut.F))
        landmarks = {"cleaned_vertices": c.tolist(), "boundary_vertices": bnd[pos].tolist(),
                     "angles": angles.tolist()}
    else:
        uvres = parameterize_disk(V, cut.F, boundary=boundary, slim_iterations=slim_iterations)
    t = lap("parameterize", t)

    # verification
    loops = boundary_loops(cut.F)
    chi = euler_characteristic(cut.F)
    nflip = int(flipped_triangles(cut.F, uvres.UV).size)
    if len(loops) != 1 or chi != 1 or nflip or not boundary_is_injective(uvres.UV, uvres.boundary):
        raise ParameterizationError(f"verification failed: {len(loops)} boundary loops, χ={chi}, {nflip} flips")
    metrics = parameterization_metrics(V, cut.F, uvres.UV)
    area = float(triangle_areas(V, cut.F).sum())
    seam = seam_edges(cut.F, cut.J, cut.cut_edges)
    FUV = mesh.FUV[cleaned.fmap] if mesh.FUV is not None else None
    lap("verify", t)
    seconds = time.perf_counter() - t0

    meta = {
        "provenance": {
            "input": str(path),
            "input_sha256": mesh.sha256,
            "texture": mesh.texture_source,
            "tool": "neuralatlas",
            "tool_version": __version__,
            "python": platform.python_version(),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "command": command,
        },
        "read_notes": mesh.notes,
        "cleaning": cleaned.log,
        "topology_before": top_before.as_dict(),
        "cut": {"method": cut.method, "cut_edges": int(cut.cut_edges.shape[0]), "seam_edges": int(seam.shape[0]),
                "landmarks": landmarks, **({"spread": float(cut_spread)} if c is not None else {})},
        "parameterization": {"boundary": boundary, "init": uvres.init, "slim_iterations": uvres.slim_iterations,
                             "log": uvres.log},
        "summary": {
            "input_vertices": int(mesh.V.shape[0]),
            "input_faces": int(mesh.F.shape[0]),
            "vertices": int(V.shape[0]),
            "faces": int(cut.F.shape[0]),
            "genus": top_before.genus,
            "boundary_loops_before": top_before.boundary_loops,
            "euler_characteristic_before": top_before.euler_characteristic,
            "boundary_loops_after": len(loops),
            "euler_characteristic_after": chi,
            "area": area,
            "bijective": True,
            **metrics,
            "seconds": round(seconds, 3),
        },
        "timings": timings,
    }
    logger.info("prepared %s in %.2f s", path, seconds)
    return PreparedSurface(
        V=V, F=cut.F, UV=uvres.UV, J=cut.J, vmap=cleaned.vmap, fmap=cleaned.fmap, boundary=uvres.boundary,
        seam=seam, cut_edges=cut.cut_edges, transform=transform, domain=boundary, FUV=FUV,
        texture_png=_png_bytes(mesh.texture) if mesh.texture is not None else None, meta=meta,
    )
