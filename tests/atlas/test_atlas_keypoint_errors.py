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


def test_pair_errors_match_a_loop_and_rigid_copies_have_no_pose_gap():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(8, 3))
    at = _Atlas(P, np.array([0.0, 0.2, 0.0]))
    got = keypoint_errors(at, at.kps)
    pair = np.asarray(got["pair_error"])
    worst = got["worst"]
    for i in range(3):
        assert pair[i, i] == 0.0
        for j in range(3):
            if i != j:
                e = 100 * np.linalg.norm(at.correspond(i, j, at.kps[i]) - at.kps[j], axis=1)
                assert pair[i, j] == pytest.approx(e.mean(), abs=1e-3)
                assert got["pair_error_worst"][i][j] == pytest.approx(e[worst].mean(), abs=1e-3)
    # the three shapes are rigid motions of one keypoint set: no pose gap, so no correlation either
    np.testing.assert_allclose(got["pose_gap"], 0.0, atol=1e-3)
    assert got["pair_pose_corr"] is None


class _PosedAtlas:
    """Three shapes of one keypoint set, shape s with its last two keypoints moved by s·0.3 (another pose);
    a keypoint of shape i lands at its partner on shape j plus an offset of length err[i, j] (×10⁻²)."""

    def __init__(self, P, err):
        self.kps = []
        for s in range(3):
            kp = P.copy()
            kp[-2:] += 0.3 * s * np.array([1.0, 0.5, 0.0])
            self.kps.append(kp)
        self.shapes = [_Cloud(np.r_[kp, kp + [0.0, 0.0, 1.0]]) for kp in self.kps]
        self.err, self.n_shapes = err, 3

    def correspond(self, i, j, points, *, seed=0):
        return self.kps[j] + [self.err[i, j] / 100, 0.0, 0.0]


def test_pair_pose_correlation_against_numpy_over_the_ordered_pairs():
    from benchmarks.atlas_keypoint_errors import pose_gap

    P = np.random.default_rng(4).normal(size=(6, 3)) * 3.0
    err = np.array([[0.0, 2.0, 7.0], [3.0, 0.0, 4.0], [9.0, 1.0, 0.0]])
    at = _PosedAtlas(P, err)
    with pytest.MonkeyPatch.context() as mp:        # no snapping: the offsets stay as given
        import neuralatlas.atlas.evaluate as ev
        mp.setattr(ev, "snap_to_surface", lambda shape, q: q)
        got = keypoint_errors(at, at.kps)
    np.testing.assert_allclose(got["pair_error"], err, atol=1e-3)
    gaps, errs = [], []
    for i in range(3):
        for j in range(3):
            if i != j:
                gaps.append(pose_gap(at.kps[i], at.kps[j]))
                errs.append(err[i, j])
    assert got["pair_pose_corr"] == pytest.approx(np.corrcoef(gaps, errs)[0, 1], abs=1e-6)
    assert gaps[0] > 0 and gaps[1] > gaps[0]        # shape 2 is further from shape 0 than shape 1 is


def test_pose_gap_against_scipys_alignment_and_blind_to_rigid_motions():
    from scipy.spatial.transform import Rotation

    from benchmarks.atlas_keypoint_errors import pose_gap

    rng = np.random.default_rng(2)
    P = rng.normal(size=(12, 3))
    Q = P + 0.1 * rng.normal(size=P.shape)                     # another pose
    A, B = P - P.mean(axis=0), Q - Q.mean(axis=0)
    _, rssd = Rotation.align_vectors(B, A)                       # best rotation of A onto B, root sum of squares
    ref = 100 * rssd / np.sqrt(len(P))
    assert pose_gap(P, Q) == pytest.approx(ref, rel=1e-6)
    assert pose_gap(Q, P) == pytest.approx(ref, rel=1e-6)
    R = Rotation.random(random_state=3).as_matrix()
    assert pose_gap(P @ R.T + [1.0, -2.0, 3.0], Q) == pytest.approx(ref, rel=1e-6)
    assert pose_gap(P, P @ R.T + 5.0) == pytest.approx(0.0, abs=1e-9)
    # a mirror image is not a rigid motion
    assert pose_gap(P, P * [-1.0, 1.0, 1.0]) > 10.0


def test_kept_atlases_with_a_record_lacking_a_needed_field_are_measured_again(tmp_path, monkeypatch):
    import json

    import neuralatlas.atlas.result as result
    from benchmarks.atlas_benchmark import measure_kept_atlases, read_cells

    files = [tmp_path / f"a{k}.atlas.npz" for k in range(3)]
    for f in files:
        f.write_bytes(b"")
    cells = tmp_path / "cells.jsonl"
    cells.write_text("".join(json.dumps({"key": f"collection/teddy/full/fast/1800s/seed{k}", "kind": "collection",
                                         "target": "teddy", "method": "full", "preset": "fast", "seed": k,
                                         "atlas_file": str(f)}) + "\n" for k, f in enumerate(files)))
    out = tmp_path / "out.jsonl"
    out.write_text(json.dumps({"atlas_file": str(files[0]), "old": 1}) + "\n"                  # lacks "new"
                   + json.dumps({"atlas_file": str(files[1]), "old": 1, "new": 2}) + "\n")     # complete
    monkeypatch.setattr(result.SurfaceAtlas, "load", staticmethod(lambda p: str(p)))
    seen = []

    def measure(atlas, r):
        seen.append(atlas)
        return {"old": 1, "new": 3}

    assert measure_kept_atlases(measure, cells=cells, out=out, collections=["teddy"], threads=1,
                                needs=("new",)) == 2
    assert sorted(seen) == sorted([str(files[0]), str(files[2])])
    last = {r["atlas_file"]: r for r in read_cells(out)}
    assert last[str(files[0])]["new"] == 3 and last[str(files[1])]["new"] == 2 and last[str(files[2])]["new"] == 3
    # without needs, every atlas with any record counts as done
    assert measure_kept_atlases(measure, cells=cells, out=out, collections=["teddy"], threads=1) == 0
