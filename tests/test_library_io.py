"""Grain library files (:mod:`morpho.library`): malformed JSON and Parquet files are refused with a message
naming the file, key and row (never reshaped or defaulted; dem refuses them too), and ``morpho library --from-fits``
counts and records the unconverged fits and keeps the fit files shape standard deviations."""
import json
import os

import numpy as np
import pytest

from dem.demo import _load_params
from morpho.cli import main as morpho_main
from morpho.export import export_library
from morpho.library import GrainLibrary


ROW = "8 values (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)"


@pytest.fixture(scope="module")
def lib8():
    return GrainLibrary.from_distribution(8, seed=4, size=(1e-3, 2e-3), density=2400.0)


def _write(path, doc):
    path.write_text(json.dumps(doc))
    return path


def test_rows_of_seven_values_are_refused_not_reshaped(tmp_path, lib8):
    """8 grains of 7 values each used to be read as 7 grains (reshape(-1, 8))."""
    d = lib8.to_dict()
    d["params"] = [r[:7] for r in d["params"]]
    d.pop("n")
    p = _write(tmp_path / "short.json", d)
    with pytest.raises(ValueError) as e:
        GrainLibrary.load(p)
    msg = str(e.value)
    assert str(p) in msg and "params row 0 has 7 value(s)" in msg and ROW in msg


@pytest.mark.parametrize("row, exc, words", [
    ("short", ValueError, ["params row 3 has 5 value(s)", ROW]),
    ("long", ValueError, ["params row 3 has 9 value(s)", ROW]),
    ("string", TypeError, ["params row 3", "eps1 must be a number", "'0.9'"]),
    ("null", TypeError, ["params row 3", "rx- must be a number", "None"]),
    ("bool", TypeError, ["params row 3", "rx+ must be a number", "True"]),
    ("not a list", TypeError, ["params row 3 must be a list of " + ROW]),
    ("nan", ValueError, ["grain 3 (id '3')", "NaN or infinite ry+"]),
    ("inf", ValueError, ["grain 3 (id '3')", "NaN or infinite rz-"]),
    ("negative radius", ValueError, ["grain 3 (id '3')", "radii must be > 0", "rx-=-0.001"]),
    ("zero radius", ValueError, ["grain 3 (id '3')", "radii must be > 0", "rz+=0.0"]),
    ("eps 0", ValueError, ["grain 3 (id '3')", "open interval (0, 2)", "eps1=0.0"]),
    ("eps 2", ValueError, ["grain 3 (id '3')", "open interval (0, 2)", "eps2=2.0"]),
])
def test_every_malformed_row_is_named(tmp_path, lib8, row, exc, words):
    d = lib8.to_dict()
    r = list(d["params"][3])
    r = {"short": r[:5], "long": r + [1.0], "string": r[:6] + ["0.9", r[7]], "null": [r[0], None] + r[2:],
         "bool": [True] + r[1:], "not a list": 0.001, "nan": r[:2] + [float("nan")] + r[3:],
         "inf": r[:5] + [float("inf")] + r[6:], "negative radius": [r[0], -1e-3] + r[2:],
         "zero radius": r[:4] + [0.0] + r[5:], "eps 0": r[:6] + [0.0, r[7]], "eps 2": r[:7] + [2.0]}[row]
    d["params"][3] = r
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))  # NaN/Infinity are written as JSON's common extension, as Python reads them
    with pytest.raises(exc) as e:
        GrainLibrary.load(p)
    msg = str(e.value)
    assert str(p) in msg
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize("change, words", [
    (lambda d: d.pop("params"), ["has no 'params'", "rx+, rx-"]),
    (lambda d: d.pop("density"), ["has no 'density'", "kg/m^3"]),
    (lambda d: d.update(density=0), ["density (kg/m^3) must be finite and > 0, got 0"]),
    (lambda d: d.update(density=-5.0), ["density (kg/m^3) must be finite and > 0, got -5.0"]),
    (lambda d: d.update(density="2650"), ["density (kg/m^3) must be a real number"]),
    (lambda d: d.update(n=7), ["declares n = 7 grains but has 8 params rows"]),
    (lambda d: d.update(grain_ids=["a"] * 3), ["grain_ids has 3 entries, expected 8"]),
    (lambda d: d.update(attributes=[1, 2]), ["attributes must be an object"]),
    (lambda d: d.update(attributes={"rms": [0.1] * 7}), ["attribute 'rms' has 7 values, expected 8"]),
    (lambda d: d.update(positions=[[0, 0, 0]] * 8), ["quaternions must be a list of rows"]),
    (lambda d: d.update(version="one"), ["version must be an integer"]),
    (lambda d: d.update(metadata=[1]), ["metadata must be an object"]),
])
def test_missing_or_mistyped_keys_are_named(tmp_path, lib8, change, words):
    d = lib8.to_dict()
    change(d)
    p = _write(tmp_path / "k.json", d)
    with pytest.raises((ValueError, TypeError)) as e:
        GrainLibrary.load(p)
    msg = str(e.value)
    assert str(p) in msg
    for w in words:
        assert w in msg, msg


def _parquet_table(path):
    import pyarrow.parquet as pq

    return pq.read_table(path)


def _rewrite_parquet(path, table, meta=None):
    import pyarrow.parquet as pq

    if meta is not None:
        table = table.replace_schema_metadata({b"morpho": json.dumps(meta).encode()})
    pq.write_table(table, path)


def test_parquet_missing_or_mistyped_columns_are_named(tmp_path, lib8):
    import pyarrow as pa

    src = tmp_path / "lib.parquet"
    lib8.with_grid_poses(seed=1).save(src)
    t = _parquet_table(src)
    meta = json.loads(t.schema.metadata[b"morpho"])
    cases = [
        (t.drop(["rx_minus"]), None, ValueError, "missing column 'rx_minus'"),
        (t.drop(["quaternion_w"]), None, ValueError, "missing column 'quaternion_w'"),
        (t.drop(["grain_id"]), None, ValueError, "missing column 'grain_id'"),
        (t.rename_columns(["eps_1" if c == "eps1" else c for c in t.column_names]), None, ValueError,
         "missing column 'eps1'"),
        (t.set_column(t.column_names.index("eps2"), "eps2", pa.array(["1.0"] * 8)), None, TypeError,
         "column 'eps2' must be numeric, got string"),
        (t.set_column(0, "rx_plus", pa.array([np.nan] + [1e-3] * 7)), None, ValueError, "NaN or infinite rx+"),
        (t.set_column(0, "rx_plus", pa.array([-1e-3] * 8)), None, ValueError, "radii must be > 0"),
        (t, {k: v for k, v in meta.items() if k != "density"}, ValueError, "has no 'density'"),
        (t, dict(meta, density=0.0), ValueError, "density (kg/m^3) must be finite and > 0"),
        (t, dict(meta, attributes=["nope"]), ValueError, "missing column 'attr:nope'"),
    ]
    for k, (table, m, exc, words) in enumerate(cases):
        p = tmp_path / f"bad{k}.parquet"
        _rewrite_parquet(p, table, m if m is not None else meta)
        with pytest.raises(exc) as e:
            GrainLibrary.load(p)
        assert str(p) in str(e.value) and words in str(e.value), (k, str(e.value))
    garbage = tmp_path / "garbage.parquet"
    garbage.write_bytes(b"PAR1" + os.urandom(64))
    with pytest.raises(ValueError, match="not a readable Parquet file"):
        GrainLibrary.load(garbage)


def test_neutral_json_with_a_short_shape_is_refused(tmp_path, lib8):
    info = export_library(lib8, "json", tmp_path / "n.json")
    doc = json.loads(open(info["files"][0]).read())
    doc["grains"][2]["shape"]["radii"] = doc["grains"][2]["shape"]["radii"][:5]
    p = _write(tmp_path / "n2.json", doc)
    with pytest.raises(ValueError, match=r"grain shapes row 2 has 7 value\(s\), expected 8"):
        GrainLibrary.load(p)
    assert len(GrainLibrary.load(info["files"][0])) == 8  # the untouched file reads back


def test_dem_refuses_the_reshaped_library(tmp_path, lib8):
    """``dem triaxial`` read the 7-value library as 7 grains and ran to e 1.3e6; its loader now refuses it."""
    d = lib8.to_dict()
    d["params"] = [r[:7] for r in d["params"]]
    p = _write(tmp_path / "short.json", d)
    with pytest.raises(ValueError, match="params row 0 has 7 value"):
        _load_params(str(p))


def _fit_doc(lib, unconverged, with_std=False):
    grains = []
    for i, s in enumerate(lib.shapes):
        g = {"shape": s.to_dict(), "center": [0.01 * i, 0.0, 0.0], "quaternion": [1.0, 0.0, 0.0, 0.0],
             "rms": 1e-5, "p95": 2e-5, "converged": i not in unconverged, "grain_id": f"g{i}",
             "termination": ("maximum iterations reached" if i % 2 else "xtol not met") if i in unconverged
             else "converged"}
        if with_std:
            std = 0.01 * s.params
            g["covariance"] = np.diag((0.5 * std) ** 2).tolist()  # uncalibrated
            g["shape_std"] = std.tolist()  # calibrated afterwards: twice as wide
        grains.append(g)
    return {"format": "morpho-fit-results", "grains": grains}


def test_from_fits_reports_and_records_the_dropped_grains(tmp_path, lib8, capsys):
    fits = _write(tmp_path / "fits.json", _fit_doc(lib8, unconverged={1, 3, 4}))
    out = tmp_path / "lib.json"
    assert morpho_main(["library", "--from-fits", str(fits), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "dropped 3 of 8 fitted grains that did not converge" in text
    assert "2 x maximum iterations reached" in text and "1 x xtol not met" in text
    assert "--keep-unconverged" in text
    lib = GrainLibrary.load(out)
    assert len(lib) == 5 and lib.grain_ids == ["g0", "g2", "g5", "g6", "g7"]
    m = lib.metadata
    assert m["n_fits"] == 8 and m["skipped_unconverged"] == 3
    assert m["skipped_unconverged_reasons"] == {"maximum iterations reached": 2, "xtol not met": 1}
    out2 = tmp_path / "all.json"
    assert morpho_main(["library", "--from-fits", str(fits), "-o", str(out2), "--keep-unconverged"]) == 0
    assert "kept 3 of 8 fitted grains that did not converge" in capsys.readouterr().out
    lib = GrainLibrary.load(out2)
    assert len(lib) == 8 and lib.metadata["n_unconverged_kept"] == 3
    assert np.flatnonzero(lib.attributes["converged"] == 0).tolist() == [1, 3, 4]


def test_from_fits_keeps_the_fit_files_shape_std(tmp_path, lib8):
    """A fit file whose shape_std was calibrated after the covariance: the library carries shape_std as given,
    and the descriptor errors follow it (twice those of the uncalibrated covariance)."""
    doc = _fit_doc(lib8, unconverged=set(), with_std=True)
    lib = GrainLibrary.from_fit_results(_write(tmp_path / "f.json", doc))
    want = np.array([g["shape_std"] for g in doc["grains"]])
    np.testing.assert_allclose(lib.shape_std, want, rtol=1e-12)
    for g in doc["grains"]:
        del g["shape_std"]
    raw = GrainLibrary.from_fit_results(_write(tmp_path / "g.json", doc))
    np.testing.assert_allclose(lib.shape_std, 2 * raw.shape_std, rtol=1e-12)
    np.testing.assert_allclose(lib.attributes["flatness_std"], 2 * raw.attributes["flatness_std"], rtol=1e-9)
