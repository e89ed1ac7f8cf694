"""Keypoint files: the format rules of neuralatlas.io.keypoints, each bad input's one-line error."""
import numpy as np
import pytest

from neuralatlas.io.keypoints import KeypointError, read_keypoints


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_one_index_per_line(tmp_path):
    kp = read_keypoints(_write(tmp_path, "kp.txt", "# tips\n3\n17  # nose\n\n42.0\n"))
    assert kp.kind == "indices" and kp.indices.dtype == np.int64 and kp.indices.tolist() == [3, 17, 42]
    assert kp.points is None and len(kp) == 3


def test_points_and_vts_rows(tmp_path):
    kp = read_keypoints(_write(tmp_path, "p.txt", "0.5 1 2\n-1e-3, 0, 7\n"))
    assert kp.kind == "points" and kp.indices is None
    np.testing.assert_array_equal(kp.points, [[0.5, 1, 2], [-1e-3, 0, 7]])
    kp = read_keypoints(_write(tmp_path, "a.txt", "323 0.2 -0.9 0.26\n1039 0.1 -0.75 0.16\n"))
    assert kp.kind == "vts" and kp.indices.tolist() == [323, 1039] and kp.points.shape == (2, 3)


def test_a_vts_file_of_one_row_is_not_ambiguous(tmp_path):
    kp = read_keypoints(_write(tmp_path, "one.vts", "0 7 63 8\n"))
    assert kp.kind == "vts" and kp.indices.tolist() == [0] and kp.points.tolist() == [[7, 63, 8]]
    with pytest.raises(KeypointError, match="a .vts file has rows 'index x y z'"):
        read_keypoints(_write(tmp_path, "bad.vts", "1\n2\n"))


def test_the_shrec_file_reads(data_dir):
    kp = read_keypoints(data_dir / "ant_1.vts")
    assert kp.kind == "vts" and kp.indices[0] == 323 and np.isfinite(kp.points).all()


def test_a_single_point_with_a_decimal_point_is_a_point(tmp_path):
    kp = read_keypoints(_write(tmp_path, "p.txt", "0.0 7 63\n"))
    assert kp.kind == "points" and kp.points.tolist() == [[0, 7, 63]]


BAD = {
    # issue 16.6: one-line lists were misread
    "three_on_one_line.txt": ("0 7 63\n", r"the one line '0 7 63' is ambiguous: 3 vertex indices or one x y z point"),
    "four_on_one_line.txt": ("0 7 63 8\n", r"the one line '0 7 63 8' is ambiguous: 4 vertex indices or one .vts row"),
    "two_on_one_line.txt": ("5 9\n", "2 values on one line; put one keypoint per line"),
    "six_on_one_line.txt": ("1 2 3 4 5 6\n", "6 values on one line; put one keypoint per line"),
    "five_columns.txt": ("1 2 3 4 5\n1 2 3 4 5\n", "5 columns per row"),
    # indices quoted as written
    "huge.txt": ("1e20\n", r"vertex index '1e20' is too large"),
    "huge_digits.txt": ("1\n123456789012345678901234567890\n", r":2: vertex index '123456789012345678901234567890' is too large"),
    "fraction.txt": ("1\n2.5\n", r":2: vertex index '2.5' is not a non-negative integer"),
    "negative.txt": ("-1\n", r"vertex index '-1' is not a non-negative integer"),
    "inf_index.txt": ("inf\n", r"vertex index 'inf' is not a non-negative integer"),
    "word.txt": ("1\nfoo\n", r":2: vertex index 'foo' is not a number"),
    "word_point.txt": ("1 2 x\n0.5 1 2\n", r":1: not a number"),
    "nan_point.txt": ("nan 0 0\n", "non-finite"),
    "inf_vts.txt": ("1 0 inf 0\n2 0 0 0\n", "non-finite"),
    "mixed.txt": ("1\n2 3 4\n", "different numbers of columns"),
    "empty.txt": ("", "no keypoints"),
    "comments_only.txt": ("# nothing\n\n", "no keypoints"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_keypoint_files_are_one_line_errors(tmp_path, name):
    text, pattern = BAD[name]
    p = _write(tmp_path, name, text)
    with pytest.raises(KeypointError, match=pattern) as e:
        read_keypoints(p)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(p))


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(KeypointError, match="no such keypoint file"):
        read_keypoints(tmp_path / "nope.txt")
    with pytest.raises(KeypointError, match="is a directory"):
        read_keypoints(tmp_path)


def test_out_of_range_index_reports_the_index(tmp_path):
    """The index that does not fit is reported as read, not as an overflowed int64."""
    from types import SimpleNamespace

    from neuralatlas.io.keypoints import keypoints_to_uv

    kp = read_keypoints(_write(tmp_path, "kp.txt", "1\n9007199254740991\n"))
    surface = SimpleNamespace(bbox_diagonal_input=1.0, vmap=np.zeros(10, dtype=np.int64))
    with pytest.raises(KeypointError, match="vertex index 9007199254740991 out of range .the mesh has 10 vertices"):
        keypoints_to_uv(kp, surface)
