"""The Table 1 markdown of benchmarks/atlas_benchmark.py, rendered from whatever cells exist.

:func:`render` writes one table per kind, target and budget (mean ± std over the seeds present, with their count),
the sampling floor as its own row, the paper's SHREC figures beside collection rows only, cells of earlier
code in rows of their own (:func:`row_label`), the slow cells under each table (:func:`slow_cells`) and how
far each row is from the issue's targets (:func:`targets`).
"""
from __future__ import annotations

from typing import Optional

from benchmarks.atlas_provenance import is_current

__all__ = ["PAPER", "PAPER_KEYS", "EARLIER_CODE", "EARLIER_OVERRIDES", "VARIANTS", "cell_overrides",
           "overrides_current", "is_fresh", "stale_mark", "preset_label", "row_label", "render", "slow_cells",
           "targets"]

#: Table 1, SHREC columns: Chamfer, EMD, normal Chamfer, normal EMD, correspondence L2 (×10⁻²)
PAPER = {
    "atlasnet-1": ("(1) ANv1-1", 2.2, 5.4, 1.1, 1.1, 2.6),
    "atlasnet2-1": ("(2) ANv2-1", 2.0, 7.1, 1.3, 1.3, 1.3),
    "atlasnet-10": ("(3) ANv1-10", 2.3, 11.1, 1.1, 1.1, 3.5),
    "atlasnet2-10": ("(4) ANv2-10", 2.1, 13.4, 1.0, 1.1, 2.8),
    "dsr-10": ("(5) DSR-10", 3.1, 10.0, 1.3, 1.3, 2.6),
    "phi": ("(6) φ", 2.0, 6.8, 1.1, 1.1, 2.0),
    "phi-n": ("(7) φ,n", 2.1, 13.1, 0.2, 0.5, 1.4),
    "phi-n-r": ("(8) φ,n,r", 2.0, 9.6, 0.2, 0.4, 2.8),
    "phi-n-r-p": ("(9) φ,n,r,p", 2.0, 8.2, 0.2, 0.4, 1.5),
    "phi-psi-n-r-p": ("(10) φ,ψ,n,r,p", 2.2, 5.4, 0.2, 0.4, 1.0),
    "full": ("(11) φ,ψ,n,r,p,i", 2.3, 5.9, 0.2, 0.4, 0.8),
}


PAPER_KEYS = ("chamfer", "emd", "normal_chamfer", "normal_emd", "correspondence_l2")


#: what the rows of earlier code were trained with (printed under the heading when there are any)
EARLIER_CODE = ("Rows marked *(earlier code)* were trained before commit 4109e22 (21 December 2026), when `fast` and "
                "`fast-warm` trained with the printed Eq. 6 (squared distances): the formulation that `fast+eq6` "
                "measures now. `fast` has trained with the released code's Chamfer (plain distances) since "
                "(docs/atlas.md, \"The Chamfer the training uses\").")


EARLIER_OVERRIDES = ("Rows marked *(earlier overrides)* were trained on the current code but with overrides that "
                     "their row's definition no longer has (a `VARIANTS` entry changed since): the runner trains "
                     "those cells again.")

#: named variants of a preset, each a row of its own (``fast+eq6``): the overrides its cells train with
VARIANTS = {"eq6": {"chamfer": "squared"}}  # the printed Eq. 6 (squared distances) at the CPU sizes


def cell_overrides(cell: dict, overrides: Optional[dict] = None) -> dict:
    """The config overrides a cell trains with: its variant's (:data:`VARIANTS`), then ``overrides``."""
    return {**VARIANTS.get(cell.get("variant") or "", {}), **(overrides or {})}


def overrides_current(r: dict) -> bool:
    """Whether record ``r`` trained with the overrides its row stands for now (its variant's, then its
    ``extra_overrides``, the runner's ``--override``)."""
    return (r.get("overrides") or {}) == cell_overrides(r, r.get("extra_overrides"))


def is_fresh(r: dict, current_hash: Optional[str]) -> bool:
    """A record of the current code (:func:`~benchmarks.atlas_provenance.is_current`) and of its row's
    current overrides (:func:`overrides_current`)."""
    return is_current(r, current_hash) and overrides_current(r)


def preset_label(c: dict) -> str:
    """``fast``, or ``fast+eq6`` for a cell of a ``VARIANTS`` entry (benchmarks/atlas_benchmark.py), followed by
    `` set k=v,…`` for a cell trained with the runner's ``--override`` (its ``extra_overrides``): such a cell is
    a row, and a key, of its own, never a seed of the preset's row."""
    import json

    label = c["preset"] + (f"+{c['variant']}" if c.get("variant") else "")
    extra = c.get("extra_overrides")
    if extra:
        label += " set " + ",".join(f"{k}={json.dumps(v)}" for k, v in sorted(extra.items()))
    return label


def stale_mark(r: dict, current_hash: Optional[str]) -> str:
    """``""`` for a record of the current code and overrides, else ``" (earlier code)"`` or, for the current
    code trained with overrides its row no longer has, ``" (earlier overrides)"``."""
    if not is_current(r, current_hash):
        return " (earlier code)"
    return "" if overrides_current(r) else " (earlier overrides)"


def row_label(r: dict, mark: str) -> str:
    """A table row's preset label: :func:`preset_label` and the row's :func:`stale_mark`."""
    return preset_label(r) + mark


def _stats(vals):
    import numpy as np

    vals = [v for v in vals if v is not None]
    if not vals:
        return None
    return float(np.mean(vals)), float(np.std(vals)), len(vals)


def _fmt(s, digits=2) -> str:
    return "–" if s is None else f"{s[0]:.{digits}f} ± {s[1]:.{digits}f}"


def _latest(records: list[dict], current_hash: Optional[str]) -> list[dict]:
    """One record per key: the newest one of the current code and overrides (:func:`is_fresh`), else the newest."""
    by = {}
    for r in records:
        if "error" in r:
            continue
        k = r["key"]
        cur = by.get(k)
        fresh = is_fresh(r, current_hash)
        if cur is None or fresh or not is_fresh(cur, current_hash):
            by[k] = r
    return list(by.values())


def render(records: list[dict], *, current_hash: Optional[str] = None) -> str:
    """The Table 1 markdown of whatever cells exist (see the module docstring)."""
    cells = _latest(records, current_hash)
    lines = ["# Joint surface atlases: Table 1 on SHREC'07 teddy / ant, cell by cell", "",
             "Generated by `benchmarks/atlas_benchmark.py` from `atlas_cells.jsonl` (one record per finished cell: "
             "commit, atlas code hash, machine, threads, load before/after, seconds). Values ×10⁻², mean ± std over "
             "the seeds present (n = their count). **Eq. 6 Ch.** and **Eq. 13 EMD** are the paper's formulas "
             "(squared distances); **Ch.** and **EMD** are the released-code variants (mean of both directions of "
             "plain nearest-neighbour distances; mean matched plain distance), the ones whose sampling floor is "
             "consistent with the paper's table, so the paper's figures [in brackets] are set beside those. "
             "Normals scaled by α = 0.01. `corr.` = the paper's correspondence L2 (φ_j(ψ_i(p)) against the true "
             "keypoint); `corr. surf.` = the same after snapping to shape j's surface (what `transfer` gives); "
             "`L/R` = fraction of keypoints sent to the wrong side of the symmetry plane (docs/atlas.md); "
             "`corr.²` = the mean *squared* distance of the same points (ours: Sec. 4 prints the plain distance but "
             "calls it the L2 loss, a name also used for the squared error; the paper's figure is set beside both "
             "readings, and a column measured only on later cells shows its own count). **Ch. unif.** and **EMD unif.** "
             "(ours) are Ch. and EMD on reconstructed points that are uniform in area on the reconstructed surface "
             "(20 × 2000 points drawn through P, resampled by their estimated surface density; docs/atlas.md): "
             "through P the points' density is P's over φ's area element, and EMD charges a non-uniform density "
             "however well the surface fits, so these columns tell the fit from the density. The floor "
             "row is two independent samples of the input surface: differences below it are not resolved. "
             "Every method of a table has the same training budget (wall-clock, stated in its heading); "
             "evaluation runs outside it. Single-shape rows are on SHREC shapes, so the paper's single-shape "
             "figures (other shapes) are never set beside them; collection rows carry the paper's SHREC figures.",
             ""]
    marks = {stale_mark(r, current_hash) for r in cells}
    if " (earlier code)" in marks:
        lines += [EARLIER_CODE, ""]
    if " (earlier overrides)" in marks:
        lines += [EARLIER_OVERRIDES, ""]
    groups = sorted({(r["kind"], r["target"] if r["kind"] == "single" else r["target"], r["budget"]) for r in cells},
                    key=lambda g: (g[0] != "collection", g[1], -g[2]))
    for kind, target, budget in groups:
        sel = [r for r in cells if (r["kind"], r["target"], r["budget"]) == (kind, target, budget)]
        loads = [x for r in sel for x in (r.get("load_before", [None])[0], r.get("load_after", [None])[0])
                 if x is not None]
        threads = sorted({r.get("machine", {}).get("threads") for r in sel})
        cpus = sorted({r.get("machine", {}).get("cpu") or "?" for r in sel})
        short = " (SHORT budget: not the 30-minute target)" if kind == "collection" and budget < 1800 else ""
        lines += [f"## {kind}: {target}, {budget:g} s per cell{short}", "",
                  f"load average (1 min) {min(loads):.1f}-{max(loads):.1f} over these cells; torch threads "
                  f"{threads}; {', '.join(cpus)}" if loads else "", ""]
        paper = kind == "collection"
        head = ["row", "preset", "n", "Eq. 6 Ch.", "Eq. 13 EMD", "Ch.", "EMD", "Ch. unif.", "EMD unif.",
                "normal Ch.", "normal EMD"]
        if kind == "collection":
            head += ["corr.", "corr. surf.", "L/R", "corr.²"]
        head += ["steps", "train s", "stale"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        by_row = {}
        for r in sel:
            mark = stale_mark(r, current_hash)
            by_row.setdefault((r["method"], row_label(r, mark), not mark), []).append(r)
        rows = sorted(by_row, key=lambda mp: (not mp[2], list(PAPER).index(mp[0]) if mp[0] in PAPER else 99, mp[1]))
        for method, preset, current in rows:
            rs = by_row[(method, preset, current)]
            p = PAPER.get(method, (method,) + (None,) * 5)
            pk = dict(zip(PAPER_KEYS, p[1:]))

            def cell(k, d=2, paper_key=None):
                s = _stats([r.get(k) for r in rs])
                txt = _fmt(s, d)
                if s is not None and s[2] < len(rs):
                    txt += f" (n = {s[2]})"
                pkey = paper_key or k
                if paper and pkey in pk and pk[pkey] is not None and s is not None:
                    txt += f" [{pk[pkey]}]"
                return txt

            vals = [f"{p[0]} `{method}`", preset, str(len(rs)), cell("chamfer_squared"), cell("emd_squared"),
                    cell("chamfer"), cell("emd"), cell("chamfer_uniform", paper_key="chamfer"),
                    cell("emd_uniform", paper_key="emd"), cell("normal_chamfer"), cell("normal_emd")]
            if kind == "collection":
                vals += [cell("correspondence_l2"), cell("correspondence_l2_surface"), cell("lr_swap_fraction"),
                         cell("correspondence_l2_squared", paper_key="correspondence_l2")]
            stale = 0 if current else len(rs)
            vals += [_fmt(_stats([r.get("steps") for r in rs]), 0), _fmt(_stats([r.get("train_seconds") for r in rs]), 0),
                     str(stale)]
            lines.append("| " + " | ".join(vals) + " |")
        fl = {k: _stats([r.get("floor", {}).get(k) for r in sel]) for k in ("chamfer_squared", "emd_squared",
                                                                             "chamfer", "emd", "normal_chamfer",
                                                                             "normal_emd")}
        vals = ["floor (two samples of the input)", "", str(len(sel))] + [_fmt(fl[k]) for k in
                                                                          ("chamfer_squared", "emd_squared", "chamfer",
                                                                           "emd", "chamfer", "emd", "normal_chamfer",
                                                                           "normal_emd")]
        vals += ["–"] * (4 if kind == "collection" else 0) + ["", "", ""]
        lines += ["| " + " | ".join(vals) + " |", ""]
        slow = slow_cells([by_row[k] for k in rows])
        if slow:
            lines += slow + [""]
        if kind == "collection":
            lines += targets(sel, fl, current_hash=current_hash) + [""]
    return "\n".join(lines) + "\n"


def slow_cells(rows: list[list[dict]], *, ratio: float = 1.4) -> list[str]:
    """Lines naming the cells that took over ``ratio`` times their row's median seconds per step.

    The budget is wall-clock, so a cell on a slower machine (or beside other work) trains fewer steps than
    the other seeds of its row; ``rows``: the records of each row of one table (rows of one cell are skipped).
    """
    import numpy as np

    out = []
    for rs in rows:
        sps = [(r, r.get("seconds_per_step")) for r in rs if r.get("seconds_per_step")]
        if len(sps) < 2:
            continue
        med = float(np.median([v for _, v in sps]))
        for r, v in sps:
            if v > ratio * med:
                out.append(f"- Slow cell: `{r['method']}`/{preset_label(r)} seed {r['seed']} took {v:.3f} s per step "
                           f"against its row's median {med:.3f} ({r.get('steps')} steps, started "
                           f"{r.get('started_utc', '?')}): the same wall-clock budget bought "
                           f"{100 * med / v:.0f} % of the row's steps.")
    return out


def targets(sel: list[dict], floor: dict, *, current_hash: Optional[str] = None) -> list[str]:
    """Issue 17's targets for one collection table, each with how far it is missed.

    Rows of cells measured on other code than ``current_hash`` are labelled "(earlier code)" and
    compared with the `atlasnet-1` cells of the same kind."""
    out = ["Targets (issue 17): correspondence ≤ 2.6; Chamfer and EMD (released-code variants, the ones the paper's "
           "figures match) no more than 10 % of (paper − floor) above the paper's figure; the full method better "
           "than `atlasnet-1` on correspondence at this budget."]
    best, current_of = {}, {}
    for r in sel:
        mark = stale_mark(r, current_hash)
        label = row_label(r, mark)
        best.setdefault((r["method"], label), []).append(r)
        current_of[label] = mark
    for (method, preset), rs in best.items():
        if method != "full":
            continue
        c = _stats([r.get("correspondence_l2") for r in rs])
        if c:
            out.append(f"- `full`/{preset}: correspondence {c[0]:.2f} → "
                       + ("met" if c[0] <= 2.6 else f"missed by {c[0] - 2.6:.2f}"))
        for k, paper in (("chamfer", 2.3), ("emd", 5.9)):
            f = floor.get(k)
            for key, how in ((k, ""), (f"{k}_uniform", ", on area-uniform samples (ours)")):
                s = _stats([r.get(key) for r in rs])
                if s and f:
                    lim = paper + 0.1 * abs(paper - f[0])
                    n_of = f" (n = {s[2]})" if s[2] < len(rs) else ""
                    out.append(f"- `full`/{preset}{how}: {k} {s[0]:.2f}{n_of} (limit {lim:.2f}) → "
                               + ("met" if s[0] <= lim else f"missed by {s[0] - lim:.2f}"))
        an = _stats([r.get("correspondence_l2")
                     for r in best.get(("atlasnet-1", row_label({"preset": "fast"}, current_of[preset])), [])])
        if c and an:
            out.append(f"- `full`/{preset} vs `atlasnet-1`: {c[0]:.2f} vs {an[0]:.2f} → "
                       + ("better" if c[0] < an[0] else f"worse by {c[0] - an[0]:.2f}"))
        c2 = _stats([r.get("correspondence_l2_squared") for r in rs])
        if c2:
            out.append(f"- `full`/{preset}, read as the mean squared distance (n = {c2[2]}): {c2[0]:.2f} → "
                       + ("met" if c2[0] <= 2.6 else f"missed by {c2[0] - 2.6:.2f}"))
    for label in (row_label({"preset": "fast"}, m) for m in ("", " (earlier code)")):
        an2 = _stats([r.get("correspondence_l2_squared") for r in best.get(("atlasnet-1", label), [])])
        if an2:
            plain = _stats([r.get("correspondence_l2") for r in best[("atlasnet-1", label)]])
            out.append(f"- `atlasnet-1`/{label} read as the mean squared distance (n = {an2[2]}): {an2[0]:.2f} "
                       f"against the paper's 2.6 ± 0.8 for it (plain: {plain[0]:.2f})")
    return out
