"""One scene of several meshes (source beside target in the report): one camera, so the views turn together."""
import numpy as np

from neuralatlas.viz.scene import side_by_side

from meshes import sphere


def test_parts_are_placed_left_to_right_without_overlap_and_keep_their_colours():
    V, F = sphere(2)
    red = np.zeros((4, 4, 3), np.uint8)
    red[..., 0] = 200
    blue = np.zeros((len(V), 3), np.uint8)
    blue[:, 2] = 180
    uv = np.full((len(V), 2), 0.5)
    V2, F2, rgb, (s0, s1) = side_by_side([{"V": V, "F": F, "uv": uv, "texture": red},
                                          {"V": 2.0 * V + 5.0, "F": F, "rgb": blue}], gap=0.25, min_faces=1000)
    n0 = len(V2) - len(V)                      # the textured part was subdivided, the coloured one was not
    assert len(F2) >= 1000 + len(F) and n0 > len(V)
    a, b = V2[:n0], V2[n0:]
    assert a[:, 0].max() < b[:, 0].min()       # left to right, no overlap
    gap = b[:, 0].min() - a[:, 0].max()
    assert np.isclose(gap, 0.25 * 4.0)         # gap × the widest part (the scaled sphere, width 4)
    assert np.allclose(b, 2.0 * V + 5.0 + s1)  # a part moves rigidly by its shift (markers use the same shift)
    assert np.allclose((a.min(0) + a.max(0))[1:], 0) and np.allclose((b.min(0) + b.max(0))[1:], 0)
    assert np.all(rgb[:n0] == [200, 0, 0]) and np.all(rgb[n0:] == [0, 0, 180])
    assert F2.min() == 0 and F2.max() == len(V2) - 1 and F2[len(F2) - len(F):].min() == n0
