"""Where the correspondence error of the table's kept collection atlases sits, keypoint by keypoint.

    .venv/bin/python benchmarks/atlas_keypoint_errors.py [--collections teddy ant] [--threads 1]
        [--out benchmarks/results/atlas_keypoint_errors.jsonl]

    .venv/bin/python benchmarks/atlas_keypoint_errors.py --picture OUT.png ATLAS.npz [ATLAS.npz ...]

No training. For every cell of ``atlas_cells.jsonl`` whose atlas is kept under
``benchmarks/cache/atlas_cells/``, every keypoint of shape i is sent to shape j as ``transfer``
sends it (q = φ_j(ψ_i(p)) snapped to shape j's surface, :func:`neuralatlas.atlas.evaluate.snap_to_surface`)
for the 12 ordered pairs of the four shapes, and one record is appended to ``--out``: the cell's key and
atlas file, the training-code hash it was trained with (``code_hash``; the runner's
``code_hash()`` is the current one), its table figure ``table_corr_surface``, commit, machine, load, and per
keypoint k (in the .vts order)

* ``error[k]``: the mean over pairs of |q − q_gt| (×10⁻², normalised coordinates of shape j);
* ``confused[k]``: in how many pairs q lies nearer another keypoint of shape j than its own partner
  (a point sent to the wrong part, not merely off its own);

and the summaries ``mean`` (the table's ``corr. surf.``), ``median`` over all pairs and keypoints,
``worst_share`` (the share of the summed per-keypoint error carried by the worst quarter of the
keypoints) and ``rest_mean`` (the mean error of the other three quarters). Per ordered pair of shapes
(n by n, zero diagonal): ``pair_error[i][j]``, the mean error of the keypoints of shape i sent to shape j,
``pair_error_worst[i][j]`` the same over the worst quarter only, and ``pose_gap[i][j]``, how far the
two shapes' keypoint sets are from a rigid motion of each other (:func:`pose_gap`; symmetric), and
``pair_pose_corr``, the Pearson correlation of ``pair_error`` with ``pose_gap`` over the n(n − 1) ordered
pairs (None when either is constant), so a reader can see whether the error follows the difference
in pose. Atlases already measured there are skipped, unless their record lacks a field added since
(``pair_pose_corr``): then a new record is appended, and the last record of an atlas is its current
one. ``--picture`` draws each given atlas's shape 0 (grey samples) with its keypoints coloured by
``error`` (two views, one row per atlas).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
from benchmarks.atlas_benchmark import DATA, RESULTS, measure_kept_atlases  # noqa: E402


def pose_gap(P: np.ndarray, Q: np.ndarray) -> float:
    """How far two keypoint sets P, Q (K, 3) are from a rigid motion of each other (×10⁻²).

    The root mean square of |R p_k + t − q_k| for the best rotation R and translation t (Kabsch, no
    reflection, no scaling): 0 for a rigid motion, and for shapes of one class in normalised coordinates
    a measure of how differently they are posed. Symmetric in P and Q.
    """
    P, Q = np.asarray(P, dtype=np.float64), np.asarray(Q, dtype=np.float64)
    A, B = P - P.mean(axis=0), Q - Q.mean(axis=0)
    U, _, Vt = np.linalg.svd(A.T @ B)
    d = np.sign(np.linalg.det(U @ Vt))
    R = (U @ np.diag([1.0, 1.0, d]) @ Vt).T                     # rotation taking A onto B
    return float(100.0 * np.sqrt(np.mean(np.sum((A @ R.T - B) ** 2, axis=1))))


def keypoint_errors(atlas, keypoints: list[np.ndarray], *, seed: int = 0) -> dict:
    """Per-keypoint transfer errors of a collection atlas; ``keypoints``: one (K, 3) array per shape, normalised.

    Returns ``error`` (K,) and ``confused`` (K,) as lists, ``mean``, ``median``, ``worst_share``, ``rest_mean``,
    ``pairs`` (the number of ordered pairs), the n by n lists ``pair_error``, ``pair_error_worst`` and
    ``pose_gap``, and ``pair_pose_corr``; see the module docstring.
    """
    from neuralatlas.atlas.evaluate import snap_to_surface

    n, K = atlas.n_shapes, keypoints[0].shape[0]
    E, C, ij = [], np.zeros(K, dtype=int), []
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            q = snap_to_surface(atlas.shapes[j], atlas.correspond(i, j, keypoints[i], seed=seed))
            D = np.linalg.norm(q[:, None, :] - keypoints[j][None, :, :], axis=2)     # (K, K): q_k to every p_l
            E.append(100.0 * D[np.arange(K), np.arange(K)])
            C += D.argmin(axis=1) != np.arange(K)
            ij.append((i, j))
    E = np.asarray(E)
    w = E.mean(axis=0)
    worst = np.argsort(w)[::-1][:max(1, K // 4)]
    pair, pair_worst, gap = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    for (i, j), e in zip(ij, E):
        pair[i, j], pair_worst[i, j] = e.mean(), e[worst].mean()
        gap[i, j] = pose_gap(keypoints[i], keypoints[j])
    off = ~np.eye(n, dtype=bool)
    x, y = gap[off], pair[off]
    corr = float(np.corrcoef(x, y)[0, 1]) if x.std() > 1e-12 and y.std() > 1e-12 else None
    return {"error": w.round(3).tolist(), "confused": C.tolist(), "pairs": len(E), "mean": float(E.mean()),
            "median": float(np.median(E)), "worst": sorted(worst.tolist()), "worst_share": float(w[worst].sum() / w.sum()),
            "rest_mean": float(np.delete(w, worst).mean()), "pair_error": pair.round(3).tolist(),
            "pair_error_worst": pair_worst.round(3).tolist(), "pose_gap": gap.round(3).tolist(),
            "pair_pose_corr": corr}


def error_picture(paths: list[Path], out: Path, *, data: Path = DATA, vmax: float = 30.0) -> Path:
    """One row per atlas: shape 0's surface samples in grey and its keypoints coloured by their mean error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from neuralatlas.atlas.evaluate import read_atlas_keypoints
    from neuralatlas.atlas.result import SurfaceAtlas

    views = [(10, -90, "front"), (10, 0, "side")]
    fig = plt.figure(figsize=(8, 3.6 * len(paths)))
    for r, path in enumerate(paths):
        atlas = SurfaceAtlas.load(path)
        name = atlas.shapes[0].name.rsplit("_", 1)[0]
        kps = read_atlas_keypoints(atlas, [data / f"{name}_{k}.vts" for k in range(1, atlas.n_shapes + 1)])
        got = keypoint_errors(atlas, kps)
        Y, _ = atlas.shapes[0].sample(6000, np.random.default_rng(0))
        for c, (el, az, _) in enumerate(views):
            ax = fig.add_subplot(len(paths), len(views), len(views) * r + c + 1, projection="3d")
            ax.scatter(Y[:, 0], Y[:, 1], Y[:, 2], c="0.55", s=1.2, linewidths=0, alpha=0.35)
            sc = ax.scatter(*kps[0].T, c=got["error"], s=40, cmap="magma_r", vmin=0, vmax=vmax, edgecolors="k",
                            linewidths=0.4, depthshade=False)
            ax.view_init(el, az, vertical_axis="y")
            ax.set_axis_off()
            ax.set_box_aspect(np.ptp(Y, axis=0), zoom=1.4)
            if c == 0:
                label = Path(path).name.replace(".atlas.npz", "").replace("collection__", "").split("__1800s")[0]
                ax.set_title(f"{label.replace('__', ' ')}: mean {got['mean']:.2f}, worst quarter "
                             f"{100 * got['worst_share']:.0f} %", loc="left", fontsize=9)
    fig.subplots_adjust(left=0.0, right=0.86, bottom=0.0, top=0.95, wspace=0.0, hspace=0.08)
    fig.colorbar(sc, cax=fig.add_axes([0.88, 0.2, 0.02, 0.6]), label="mean transfer error (×10⁻²)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=Path, default=RESULTS / "atlas_cells.jsonl")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--collections", nargs="+", default=["teddy", "ant"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=RESULTS / "atlas_keypoint_errors.jsonl")
    ap.add_argument("--picture", type=Path, default=None, metavar="PNG")
    ap.add_argument("atlases", nargs="*", type=Path, help="with --picture: the atlases to draw")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    if a.picture is not None:
        if not a.atlases:
            ap.error("--picture needs at least one atlas file")
        print(error_picture(a.atlases, a.picture, data=a.data))
        return 0
    from neuralatlas.atlas.evaluate import read_atlas_keypoints

    def measure(atlas, r):
        files = [a.data / f"{r['target']}_{k}.vts" for k in range(1, atlas.n_shapes + 1)]
        return keypoint_errors(atlas, read_atlas_keypoints(atlas, files), seed=r["seed"])

    measure_kept_atlases(measure, cells=a.cells, out=a.out, collections=a.collections, threads=a.threads,
                         kinds=("collection",),
                         extra=lambda r: {"code_hash": r.get("code_hash"),
                                          "table_corr_surface": r.get("correspondence_l2_surface")},
                         show=("mean", "median", "worst", "worst_share", "rest_mean", "pair_pose_corr"),
                         needs=("pair_pose_corr",))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
