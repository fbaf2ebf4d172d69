"""The numpy COLMAP reader (``s23dr.colmap``) gives what pycolmap gives, bit for bit and in order."""
from __future__ import annotations

import io
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest

from s23dr import colmap, sample

pycolmap = pytest.importorskip("pycolmap")


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.strides == b.strides and np.array_equal(a, b)


def _assert_same_as_pycolmap(blob: bytes) -> None:
    images, pts = sample.read_colmap_zip(blob)
    ref_images, ref = sample._read_colmap_pycolmap(blob)
    assert list(images) == list(ref_images)  # pycolmap's image order
    for name in images:
        a, b = images[name], ref_images[name]
        assert _same(a["point_ids"], b["point_ids"])
        for f in ("K", "R", "t"):
            assert _same(getattr(a["camera"], f), getattr(b["camera"], f)), (name, f)
        assert a["camera"].size == b["camera"].size
    for f in ("xyz", "rgb", "ids", "track_len"):
        assert _same(getattr(pts, f), getattr(ref, f)), f


def _files(blob: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(blob)) as zf:
        return {Path(n).name: zf.read(n) for n in zf.namelist()}


def _zip(files: dict[str, bytes], folder: str = "") -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in files.items():
            zf.writestr(folder + name, data)
    return buf.getvalue()


def _unordered_map_order(keys: list[int]) -> list[int]:
    """libstdc++'s ``unordered_map`` filled one key at a time, element by element (reference)."""
    primes = [13, 29, 59, 127, 257, 541, 1109, 2357, 5087, 10273, 20753, 42043]
    buckets, nodes = 1, []  # nodes: the singly linked list as a Python list
    for k in keys:
        if len(nodes) + 1 > (buckets if buckets > 1 else 0):  # rehash on growth, as _M_need_rehash
            buckets = primes[primes.index(buckets) + 1] if buckets > 1 else 13
            old, nodes = nodes, []
            for x in old:
                _insert(nodes, x, buckets)
        _insert(nodes, k, buckets)
    return nodes


def _insert(nodes: list[int], key: int, buckets: int) -> None:
    run = [i for i, x in enumerate(nodes) if x % buckets == key % buckets]
    nodes.insert(run[0] if run else 0, key)


@pytest.mark.parametrize("n", [0, 1, 12, 13, 14, 29, 30, 200, 600])
def test_hash_order_is_libstdcpp_unordered_map_order(n):
    rng = np.random.default_rng(n)
    keys = rng.choice(5 * n + 10, size=n, replace=False)
    assert np.array_equal(keys[colmap.hash_order(keys)], _unordered_map_order(keys.tolist()))


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_synthetic_models_read_as_pycolmap_reads_them(synth_row, variant):
    for seed in (11, 12):
        row = synth_row(seed, variant)
        blob = bytes(row["colmap_binary"] if variant == "2025" else row["colmap"])
        colmap.read_zip(blob)  # the numpy reader covers the models the generator writes
        _assert_same_as_pycolmap(blob)


def _shuffled_text(files: dict[str, bytes], rng: np.random.Generator) -> dict[str, bytes]:
    """The text model with its points and images in another file order (as an older COLMAP wrote
    them: in its hash maps' order), comments kept at the top."""
    out = dict(files)
    lines = files["points3D.txt"].split(b"\n")
    head = [ln for ln in lines if ln.startswith(b"#")]
    body = [ln for ln in lines if ln and not ln.startswith(b"#")]
    out["points3D.txt"] = b"\n".join(head + [body[i] for i in rng.permutation(len(body))]) + b"\n"
    lines = files["images.txt"].split(b"\n")
    head = [ln for ln in lines if ln.startswith(b"#")]
    body = [ln for ln in lines if not ln.startswith(b"#")]
    pairs = [body[i:i + 2] for i in range(0, len(body) - 1, 2)]
    out["images.txt"] = b"\n".join(head + [ln for i in rng.permutation(len(pairs)) for ln in pairs[i]]) + b"\n"
    return out


def test_text_models_in_any_file_order_read_as_pycolmap(synth_row):
    files = _files(bytes(synth_row(12, "2026")["colmap"]))
    blob = _zip(_shuffled_text(files, np.random.default_rng(0)), folder="sparse/0/")
    _assert_same_as_pycolmap(blob)


def test_binary_points_in_any_file_order_read_as_pycolmap(synth_row):
    files = _files(bytes(synth_row(11, "2025")["colmap_binary"]))
    data = files["points3D.bin"]
    (n,), off, records = struct.unpack_from("<Q", data, 0), 8, []
    for _ in range(n):  # the records, to write them back in another order
        (length,) = struct.unpack_from("<Q", data, off + 43)
        records.append(data[off:off + 51 + 8 * length])
        off += 51 + 8 * length
    order = np.random.default_rng(1).permutation(n)
    files["points3D.bin"] = data[:8] + b"".join(records[i] for i in order)
    _assert_same_as_pycolmap(_zip(files))


def test_what_the_reader_does_not_cover_goes_to_pycolmap(synth_row):
    files = _files(bytes(synth_row(12, "2026")["colmap"]))
    lines = files["cameras.txt"].decode().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    f = lines[first].split()
    lines[first] = " ".join([f[0], "FOV", f[2], f[3], f[4], f[5], f[6], f[7], "0.01"])
    files["cameras.txt"] = ("\n".join(lines) + "\n").encode()
    blob = _zip(files)
    with pytest.raises(colmap.Unsupported):
        colmap.read_zip(blob)
    _assert_same_as_pycolmap(blob)  # read_colmap_zip falls back to pycolmap
    broken = dict(_files(bytes(synth_row(11, "2025")["colmap_binary"])))
    broken["points3D.bin"] = broken["points3D.bin"][:-8]
    with pytest.raises(colmap.Unsupported):
        colmap.read_zip(_zip(broken))


def test_a_model_in_a_folder_of_the_zip_is_found(synth_row):
    blob = bytes(synth_row(11, "2025")["colmap_binary"])
    nested = _zip(_files(blob), folder="model/sparse/")
    assert list(colmap.read_zip(nested).images) == list(colmap.read_zip(blob).images)


def test_a_text_model_without_points_reads_as_pycolmap(synth_row):
    files = _files(bytes(synth_row(12, "2026")["colmap"]))
    files["points3D.txt"] = b"# 3D point list with one line of data per point:\n"
    blob = _zip(files)
    model = colmap.read_zip(blob)
    assert len(model.ids) == 0 and model.xyz.shape == (0, 3) and model.rgb.shape == (0, 3)
    images, pts = sample.read_colmap_zip(blob)
    ref_images, ref = sample._read_colmap_pycolmap(blob)
    assert list(images) == list(ref_images) and len(pts) == len(ref) == 0


def test_integer_and_float_tokens_parse_as_python_does():
    rng = np.random.default_rng(4)
    ints = [str(x) for x in rng.integers(-10**12, 10**12, 2000)] + ["-1", "0", "007", "-0", str(10**17)]
    floats = [f"{x:.17g}" for x in rng.normal(0, 5, 2000)] + ["1e-05", "-0.0", "3", "2.5E+3"]
    for tokens, parse, py in ((ints, colmap._ints, int), (floats, lambda b, s, e: colmap._parse(b, s, e, np.float64), float)):
        buf = np.frombuffer(("  ".join(tokens) + "\r\n").encode(), np.uint8)
        s, e = colmap._tokens(buf)
        got = parse(buf, s, e)
        want = np.array([py(t) for t in tokens])
        assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
    for bad in ("1.5", "-", "12a", "--1"):
        buf = np.frombuffer(bad.encode(), np.uint8)
        with pytest.raises(colmap.Unsupported):
            colmap._ints(buf, *colmap._tokens(buf))
