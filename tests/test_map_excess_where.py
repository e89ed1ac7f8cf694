"""benchmarks/map_excess_where.py: the shares of a per-face energy by cut distance and by region."""
import sys
from pathlib import Path

import numpy as np
import pytest

from meshes import sphere

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.map_excess_where import excess_shares  # noqa: E402


def test_shares_partition_the_surface_and_put_the_excess_where_it_is():
    V, F = sphere(3)
    A = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    c = V[F].mean(1)
    sd = np.full(len(F), 4.0)
    hot = c[:, 0] < -0.6  # the −x cap carries all the excess
    sd[hot] = 10.0
    cut = np.flatnonzero(V[:, 0] > 0.99)  # a "cut" at the +x pole, far from the hot cap
    r = excess_shares(V, F, sd, cut)
    assert r["mean"] == pytest.approx((A * sd).sum() / A.sum())
    for part in ("cut_distance", "grid_cells"):
        assert sum(s["area"] for s in r[part].values()) == pytest.approx(1.0)
        assert sum(s["excess"] for s in r[part].values()) == pytest.approx(1.0)
    far = r["cut_distance"]["[0.2, inf)"]
    assert far["excess"] == pytest.approx(1.0)  # the hot cap is the farthest part from the cut
    assert r["cut_distance"]["[0, 0.02)"]["excess"] == 0.0
    # the grid cells of the −x quarter (x index 0) hold all of it
    assert sum(s["excess"] for k, s in r["grid_cells"].items() if k[0] == "0") == pytest.approx(1.0)
