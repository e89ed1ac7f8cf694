"""benchmarks/atlas_keypoint_errors.py: per-keypoint transfer errors against a loop over pairs and keypoints."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from benchmarks.atlas_keypoint_errors import keypoint_errors  # noqa: E402


class _Cloud:
    kind = "cloud"

    def __init__(self, points):
        self.points = points


class _Atlas:
    """Three shapes = one keypoint set moved rigidly (clouds made of the keypoints plus filler points); the
    correspondence is exact except that keypoints 0 and 1 are exchanged and keypoint 2 is pushed by ``push``."""

    def __init__(self, P, push):
        rng = np.random.default_rng(3)
        self.kps, self.shapes = [], []
        for s in range(3):
            Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            kp = P @ Q.T + rng.normal(size=3)
            filler = kp[2] + push @ Q.T * np.linspace(0.0, 1.0, 11)[:, None]   # a segment on the cloud
            self.kps.append(kp)
            self.shapes.append(_Cloud(np.r_[kp, filler]))
        self.P, self.push, self.n_shapes = P, push, 3

    def correspond(self, i, j, points, *, seed=0):
        assert np.allclose(points, self.kps[i])
        q = self.kps[j].copy()
        q[[0, 1]] = q[[1, 0]]
        q[2] = self.shapes[j].points[-1]            # the far end of the filler segment
        return q + 1e-9


def test_keypoint_errors_match_a_loop_and_count_a_swap_as_confused():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(8, 3))
    P[2] = [5.0, 5.0, 5.0]                          # keypoint 2 far from the others: pushed, not confused
    push = np.array([0.3, 0.0, 0.0])
    at = _Atlas(P, push)
    got = keypoint_errors(at, at.kps)
    # the slow reference: every ordered pair, every keypoint
    ref = np.zeros(8)
    for i in range(3):
        for j in range(3):
            if i != j:
                q = at.correspond(i, j, at.kps[i])
                ref += 100 * np.linalg.norm(q - at.kps[j], axis=1)
    ref /= 6
    d01 = 100 * np.linalg.norm(P[0] - P[1])
    assert got["pairs"] == 6
    assert np.allclose(got["error"], ref, atol=1e-3)
    assert got["error"][0] == pytest.approx(d01, abs=1e-3) and got["error"][2] == pytest.approx(30.0, abs=1e-3)
    assert got["confused"] == [6, 6, 0, 0, 0, 0, 0, 0]
    assert got["mean"] == pytest.approx(ref.mean(), abs=1e-3) and got["median"] == pytest.approx(0.0, abs=1e-3)
    assert sorted(got["worst"]) == [0, 1]           # the worst quarter of 8 keypoints: the swapped pair
    assert got["worst_share"] == pytest.approx(2 * d01 / (2 * d01 + 30.0), abs=1e-4)
    assert got["rest_mean"] == pytest.approx(30.0 / 6, abs=1e-4)
