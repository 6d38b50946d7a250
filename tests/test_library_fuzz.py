"""Seeded fuzzing of the grain-library readers (issue 27): malformed JSON libraries (the native format, the neutral
``morpho-grains`` JSON, ``morpho-fit-results``) and Parquet libraries must load cleanly or fail with a
ValueError / TypeError / OSError carrying a message, never with another exception (KeyError, IndexError,
AttributeError, ZeroDivisionError, OverflowError, MemoryError, ...).

Every case is derived from one seed, so a failure names the case that reproduces it (``_json_case(seed)``,
``_parquet_case(seed)``)."""
import copy
import json
import math

import numpy as np
import pytest

from morpho.export import export_library
from morpho.library import GrainLibrary
from morpho.reports import load_shapes

N_JSON = 500
N_PARQUET = 160
ALLOWED = (ValueError, TypeError, OSError)

WEIRD = [None, True, False, "", "x", "1.0", 0, -1, 1, 2, 0.0, -0.5, 1e-300, 1e308, -1e308, float("nan"),
         float("inf"), float("-inf"), 10 ** 400, [], {}, [[]], [None], [1, 2], [[1, 2, 3]], {"a": 1}, [[[0.1]]],
         ["a", "b"], [1e-3] * 8, [[1e-3] * 8], [[1e-3] * 7], [[1.0, 0.0, 0.0, 0.0]], {"radii": [1e-3] * 6}]


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    """The valid documents every case starts from (all three JSON formats and a Parquet library)."""
    tmp = tmp_path_factory.mktemp("fuzz_bases")
    lib = GrainLibrary.from_distribution(4, seed=8, size=(1e-3, 2e-3))
    posed = GrainLibrary(lib.params, 2500.0, grain_ids=["a", "b", "c", "d"], sources=["s"] * 4,
                         attributes={"rms": [0.1, 0.2, None, 0.4]}, metadata={"k": [1, 2]}).with_grid_poses(seed=1)
    native = posed.to_dict()
    neutral = json.loads(open(export_library(posed, "json", tmp / "n.json")["files"][0]).read())
    fits = {"format": "morpho-fit-results", "grains": [
        {"shape": s.to_dict(), "center": [0.01 * i, 0.0, 0.0], "quaternion": [1.0, 0.0, 0.0, 0.0], "rms": 1e-5,
         "p95": 2e-5, "converged": i != 2, "termination": "converged" if i != 2 else "max iterations",
         "grain_id": f"f{i}", "shape_std": (0.01 * s.params).tolist(),
         "covariance": np.diag((0.01 * s.params) ** 2).tolist()} for i, s in enumerate(posed.shapes)]}
    pq_path = tmp / "lib.parquet"
    posed.save(pq_path)
    for doc in (native, neutral, fits):  # the bases themselves load
        p = tmp / "base.json"
        p.write_text(json.dumps(doc))
        assert len(GrainLibrary.load(p)) >= 3
    return {"docs": [native, neutral, fits], "parquet": pq_path}


def _paths(node, prefix=()):
    """Every (path, container) position in a JSON tree."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


def _parent(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    return node


def _mutate_tree(doc, rng):
    """1-3 random edits: delete a key, replace a value by a weird one, shorten/lengthen/ragged a list."""
    for _ in range(int(rng.integers(1, 4))):
        paths = _paths(doc)
        if not paths:
            return doc
        path = paths[int(rng.integers(len(paths)))]
        parent, key = _parent(doc, path), path[-1]
        op = int(rng.integers(5))
        if op == 0:  # delete a key or list element
            del parent[key]
        elif op == 1:  # a weird value
            parent[key] = copy.deepcopy(WEIRD[int(rng.integers(len(WEIRD)))])
        elif op == 2 and isinstance(parent[key], list) and parent[key]:  # shorten
            del parent[key][int(rng.integers(len(parent[key]))):]
        elif op == 3 and isinstance(parent[key], list):  # lengthen with a copy or a weird element
            parent[key].append(copy.deepcopy(parent[key][0]) if parent[key] and rng.random() < 0.5
                               else copy.deepcopy(WEIRD[int(rng.integers(len(WEIRD)))]))
        elif isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):  # perturb a number
            parent[key] = [-1.0, 0.0, 2.0, 1e30, float("nan"), -parent[key]][int(rng.integers(6))]
        else:
            parent[key] = copy.deepcopy(WEIRD[int(rng.integers(len(WEIRD)))])
    return doc


def _json_case(seed, docs):
    """(bytes, description) of case ``seed``."""
    rng = np.random.default_rng(seed)
    k = int(rng.integers(len(docs)))
    doc = copy.deepcopy(docs[k])
    how = int(rng.integers(10))
    if how < 6:
        doc = _mutate_tree(doc, rng)
        data = json.dumps(doc).encode()
        what = "tree edits"
    else:
        data = json.dumps(doc).encode()
        if how == 6:  # truncated text
            data = data[:int(rng.integers(len(data)))]
            what = "truncated"
        elif how == 7:  # flipped bytes
            b = bytearray(data)
            for i in rng.integers(len(b), size=int(rng.integers(1, 6))):
                b[int(i)] = int(rng.integers(256))
            data = bytes(b)
            what = "flipped bytes"
        elif how == 8:  # garbage
            data = rng.integers(256, size=int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
            what = "garbage bytes"
        else:  # deep nesting, BOM, or a bare value
            data = [b"[" * 100000, b"\xef\xbb\xbf" + data, b"null", b"[1, 2]", b'"morpho"', b""][
                int(rng.integers(6))]
            what = "odd document"
    return data, f"json case {seed} (base {k}, {what})"


def _check(load, path, what):
    try:
        out = load(path)
    except ALLOWED as exc:
        assert str(exc).strip(), f"{what}: {type(exc).__name__} without a message"
        return "refused"
    except Exception as exc:  # noqa: BLE001 - this is what the test is about
        pytest.fail(f"{what}: {type(exc).__name__}: {exc}")
    if isinstance(out, GrainLibrary):  # a clean result must be a usable library
        assert out.params.shape == (len(out), 8) and np.isfinite(out.params).all()
        assert np.all(out.params[:, :6] > 0) and np.all((out.params[:, 6:] > 0) & (out.params[:, 6:] < 2))
        assert math.isfinite(out.density) and out.density > 0
        if len(out):
            try:  # absurd but finite radii (1e308 m) load; their mass properties are refused, never NaN
                assert np.all(np.isfinite(out.mass_properties()["mass"]))
            except ValueError as exc:
                assert "overflow the float range" in str(exc), f"{what}: {exc}"
        json.dumps(out.to_dict())
    else:
        shapes, density = out
        assert shapes and (density is None or density > 0)
    return "loaded"


def test_fuzzed_json_libraries(tmp_path, bases):
    outcomes = {"refused": 0, "loaded": 0}
    for seed in range(N_JSON):
        data, what = _json_case(seed, bases["docs"])
        p = tmp_path / f"c{seed % 7}.json"
        p.write_bytes(data)
        outcomes[_check(GrainLibrary.load, p, what)] += 1
        _check(load_shapes, p, what + ", load_shapes")
    assert outcomes["refused"] > N_JSON // 3 and outcomes["loaded"] > 10  # both paths are exercised


def _parquet_case(seed, src, dst):
    """Write case ``seed`` (a mutated copy of the Parquet library ``src``) to ``dst``; returns its description."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(10_000 + seed)
    t = pq.read_table(src)
    meta = json.loads(t.schema.metadata[b"morpho"])
    how = int(rng.integers(9))
    cols = t.column_names
    c = cols[int(rng.integers(len(cols)))]
    i = cols.index(c)
    n = t.num_rows
    if how == 0:
        t, what = t.drop([c]), f"column {c} dropped"
    elif how == 1:
        t, what = t.rename_columns([x + "_" if x == c else x for x in cols]), f"column {c} renamed"
    elif how == 2:
        arr = [pa.array(["1e-3"] * n), pa.array([True] * n), pa.array([[1.0]] * n), pa.array([1] * n),
               pa.array([None] * n, type=pa.float64()), pa.array([-1.0] * n), pa.array([np.inf] * n),
               pa.array(["x"] * n)][int(rng.integers(8))]
        t, what = t.set_column(i, c, arr), f"column {c} -> {arr.type}"
    elif how == 3:
        t, what = t.slice(0, int(rng.integers(n))), "rows sliced"
    elif how in (4, 5):
        m = _mutate_tree(copy.deepcopy(meta), rng)
        t = t.replace_schema_metadata({b"morpho": json.dumps(m).encode()})
        what = "metadata edited"
    elif how == 6:
        raw = [b"{", b"", b"[]", b"null", b"\xff\xfe", json.dumps(meta).encode()[:20]][int(rng.integers(6))]
        t, what = t.replace_schema_metadata({b"morpho": raw}), f"metadata bytes {raw[:10]!r}"
    else:
        what = None
    if what is not None:
        pq.write_table(t, dst)
        return f"parquet case {seed} ({what})"
    data = src.read_bytes()
    if how == 7:
        dst.write_bytes(data[:int(rng.integers(len(data)))])
        return f"parquet case {seed} (truncated)"
    b = bytearray(data)
    for j in rng.integers(len(b), size=int(rng.integers(1, 8))):
        b[int(j)] = int(rng.integers(256))
    dst.write_bytes(bytes(b))
    return f"parquet case {seed} (flipped bytes)"


def test_fuzzed_parquet_libraries(tmp_path, bases):
    outcomes = {"refused": 0, "loaded": 0}
    for seed in range(N_PARQUET):
        p = tmp_path / f"c{seed % 5}.parquet"
        what = _parquet_case(seed, bases["parquet"], p)
        outcomes[_check(GrainLibrary.load, p, what)] += 1
        _check(load_shapes, p, what + ", load_shapes")
    assert outcomes["refused"] > N_PARQUET // 3 and outcomes["loaded"] > 5
