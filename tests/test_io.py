"""Tests of morpho.io: point-cloud and mesh formats, units."""
import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho.io import read_mesh, read_points, unit_factor, write_mesh, write_points


@pytest.fixture
def cloud():
    return np.random.default_rng(0).normal(size=(200, 3))


@pytest.mark.parametrize("ext", [".ply", ".pcd", ".xyz", ".txt", ".csv", ".npy", ".npz"])
def test_point_roundtrip(tmp_path, cloud, ext):
    p = tmp_path / f"c{ext}"
    write_points(p, cloud)
    back = read_points(p)
    assert back.shape == cloud.shape and back.dtype == np.float64
    atol = 1e-6 if ext in (".ply", ".pcd") else 0.0
    np.testing.assert_allclose(back, cloud, atol=atol, rtol=1e-6 if atol else 0)
    assert not list(tmp_path.glob(".*tmp*"))


def test_units_and_scale(tmp_path, cloud):
    p = tmp_path / "c.npy"
    write_points(p, cloud, units="mm")  # stored in millimetres
    np.testing.assert_allclose(np.load(p), cloud * 1e3)
    np.testing.assert_allclose(read_points(p, units="mm"), cloud)
    np.testing.assert_allclose(read_points(p, units="mm", scale=2.0), 2 * cloud)
    assert unit_factor("um") == 1e-6 and unit_factor(None) == 1.0 and unit_factor(0.5, 2) == 1.0
    with pytest.raises(ValueError, match="unit"):
        unit_factor("parsec")
    with pytest.raises(ValueError):
        unit_factor(-1.0)


def test_text_with_header_and_extra_columns(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("x,y,z,intensity\n1,2,3,9\n4,5,6,9\n")
    np.testing.assert_array_equal(read_points(p), [[1, 2, 3], [4, 5, 6]])
    q = tmp_path / "bad.xyz"
    q.write_text("1 2\n3 4\n")
    with pytest.raises(ValueError, match="three numeric columns"):
        read_points(q)


def test_nan_rows_rejected(tmp_path):
    p = tmp_path / "c.npy"
    a = np.ones((10, 3))
    a[3, 1] = np.nan
    np.save(p, a)
    with pytest.raises(ValueError, match="NaN"):
        read_points(p)


@pytest.mark.parametrize("ext", [".stl", ".obj", ".ply"])
def test_mesh_roundtrip_and_samples(tmp_path, ext):
    m = PolySuperellipsoid((1.0, 0.6, 0.8, 0.9, 0.7, 0.4), 0.6, 1.3).mesh(8)
    p = tmp_path / f"m{ext}"
    write_mesh(p, m, units="mm")
    back = read_mesh(p, units="mm")
    assert back.is_watertight
    assert back.volume == pytest.approx(m.volume, rel=1e-5)
    v = read_points(p, units="mm")
    assert len(v) == len(back.vertices)
    s = read_points(p, units="mm", sample=500)
    assert s.shape == (500, 3)
    assert np.all(np.abs(s).max(axis=0) <= np.abs(m.vertices).max(axis=0) + 1e-6)


def test_missing_and_unknown(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_points(tmp_path / "none.ply")
    p = tmp_path / "c.foo"
    p.write_text("1 2 3")
    with pytest.raises(ValueError, match="unsupported"):
        read_points(p)
    with pytest.raises(ValueError, match="unsupported"):
        write_points(tmp_path / "c.foo", np.ones((3, 3)))


def test_shared_ems_clouds_read(shared_data):
    p = read_points(shared_data / "point_clouds" / "noisy_pointCloud_example_1.ply")
    assert p.shape == (1288, 3)


# ---------------------------------------------------------------------- strict readers (issue 13, item 3)
_HEAD = "ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"


def _binary_ply(tmp_path, cloud, keep_rows):
    p = tmp_path / "full.ply"
    write_points(p, cloud)
    data = p.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    out = tmp_path / "cut.ply"
    out.write_bytes(data[:end + keep_rows * 24 + 5])  # keep_rows whole rows and 5 bytes of the next one
    return out


def test_truncated_binary_ply_is_an_error_not_zero_padding(tmp_path, cloud):
    # before: open3d padded the missing rows (zeros or uninitialised memory) and the cloud was fitted
    p = _binary_ply(tmp_path, cloud, 120)
    with pytest.raises(ValueError, match=r"cut\.ply: the header declares 200 vertices .* only 120 complete .*row 121"):
        read_points(p)


def test_ascii_ply_short_malformed_and_nan(tmp_path):
    rows = ["1 2 3", "4 5 6", "7 8 9"]
    p = tmp_path / "short.ply"
    p.write_text(_HEAD.format(n=5) + "\n".join(rows) + "\n")
    with pytest.raises(ValueError, match=r"short\.ply: the header declares 5 vertices .* after 3 vertex rows"):
        read_points(p)
    p = tmp_path / "badnum.ply"
    p.write_text(_HEAD.format(n=3) + "1 2 x\n4 5 6\n7 8 9\n")  # before: "1 distinct points"
    with pytest.raises(ValueError, match=r"badnum\.ply: line 8 \(vertex row 1\): 'x' is not a number"):
        read_points(p)
    p = tmp_path / "cols.ply"
    p.write_text(_HEAD.format(n=3) + "1 2 3\n4 5\n7 8 9\n")
    with pytest.raises(ValueError, match=r"cols\.ply: line 9 \(vertex row 2\): expected 3 values, found 2"):
        read_points(p)
    p = tmp_path / "nan.ply"
    p.write_text(_HEAD.format(n=3) + "1 2 3\n4 5 6\n7 inf 9\n")
    with pytest.raises(ValueError, match=r"nan\.ply: line 10 \(vertex row 3\) has a NaN or infinite"):
        read_points(p)
    p = tmp_path / "ok.ply"
    p.write_text(_HEAD.format(n=3) + "\n".join(rows) + "\n")
    np.testing.assert_array_equal(read_points(p), [[1, 2, 3], [4, 5, 6], [7, 8, 9]])


def test_binary_ply_nan_names_the_row(tmp_path, cloud):
    c = cloud.copy()
    c[17, 1] = np.nan
    p = tmp_path / "n.ply"
    write_points(p, np.where(np.isfinite(c), c, 0.0))
    data = bytearray(p.read_bytes())
    end = data.index(b"end_header\n") + len(b"end_header\n")
    data[end + 17 * 24 + 8:end + 17 * 24 + 16] = np.float64(np.nan).tobytes()
    p.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"n\.ply: vertex row 18 has a NaN"):
        read_points(p)


def test_pcd_ascii_and_binary_strict(tmp_path, cloud):
    head = ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
            "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")
    p = tmp_path / "s.pcd"
    p.write_text(head.format(n=4) + "1 2 3\n4 5 6\n")
    with pytest.raises(ValueError, match=r"s\.pcd: the header declares 4 points .* after 2 data rows"):
        read_points(p)
    p.write_text(head.format(n=2) + "1 2 3\n4 five 6\n")
    with pytest.raises(ValueError, match=r"s\.pcd: line 12 \(point row 2\): 'five' is not a number"):
        read_points(p)
    p.write_text(head.format(n=2) + "1 2 3\nnan nan nan\n")
    with pytest.raises(ValueError, match=r"s\.pcd: line 12 \(point row 2\) has a NaN"):
        read_points(p)
    b = tmp_path / "b.pcd"
    write_points(b, cloud)  # open3d binary
    full = b.read_bytes()
    np.testing.assert_allclose(read_points(b), cloud, rtol=1e-6, atol=1e-6)
    b.write_bytes(full[:-100])
    with pytest.raises(ValueError, match=r"b\.pcd: the header declares 200 points but .* only 191 complete"):
        read_points(b)


def test_text_tables_strict(tmp_path):
    p = tmp_path / "t.xyz"
    p.write_text("1 2 3\n4 5\n6 7 8\n")
    with pytest.raises(ValueError, match=r"t\.xyz: line 2 \(data row 2\): expected 3 values, found 2"):
        read_points(p)
    p = tmp_path / "t.csv"
    p.write_text("x,y,z\n1,2,3\n\n4,5,oops\n")
    with pytest.raises(ValueError, match=r"t\.csv: line 4 \(data row 2\): 'oops' is not a number"):
        read_points(p)
    p.write_text("x,y,z\n1,2,3\n4,-inf,5\n")
    with pytest.raises(ValueError, match=r"t\.csv: line 3 \(data row 2\) has a NaN or infinite"):
        read_points(p)
    p.write_bytes("x (\xb5m),y,z\n1,2,3\n".encode("latin-1"))
    with pytest.raises(ValueError, match=r"t\.csv: not UTF-8"):
        read_points(p)
