"""Sources, shard round trips and dataset sharding of ``s23dr.data``."""
from __future__ import annotations

import functools
import io
import json
import tarfile

import numpy as np
import pytest
from PIL import Image

from rowfactory import tiny_row
from s23dr import data
from s23dr.data import DataError


@functools.lru_cache(maxsize=None)
def rows(n: int = 4) -> tuple[dict, ...]:
    """``n`` tiny rows alternating 2025/2026, one with rasters at other sizes."""
    out = []
    for i in range(n):
        variant = "2025" if i % 2 == 0 else "2026"
        sizes = {"gestalt": (96, 72), "depth": (32, 24)} if i == 1 else None
        out.append(tiny_row(variant, seed=i, n_points=80, raster_sizes=sizes))
    return tuple(out)


def assert_rows_equal(a: dict, b: dict) -> None:
    """Same keys; images pixel for pixel (same mode and size); everything else equal."""
    assert a.keys() == b.keys()
    for k in a:
        if k in data.IMAGE_FIELDS:
            assert len(a[k]) == len(b[k])
            for x, y in zip(a[k], b[k]):
                assert isinstance(y, Image.Image)
                assert (x.mode, x.size) == (y.mode, y.size), k
                np.testing.assert_array_equal(np.array(x), np.array(y))
        elif k in data.COLMAP_FIELDS:
            assert type(b[k]) is bytes and a[k] == b[k]
        elif _has_array(a[k]):  # generator rows may hold numpy arrays: canonical rows hold lists
            assert not _has_array(b[k]), k
            np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)
        else:
            assert a[k] == b[k], k


def _has_array(value) -> bool:
    return isinstance(value, np.ndarray) or (
        isinstance(value, (list, tuple)) and any(isinstance(v, np.ndarray) for v in value))


def write(tmp_path, rs, name="shards", shard_size=2, prefix="shard"):
    return data.write_shards(rs, tmp_path / name, shard_size=shard_size, prefix=prefix)


# --------------------------------------------------------------------------- round trip

def test_round_trip_is_lossless(tmp_path):
    paths = write(tmp_path, rows())
    assert [p.name for p in paths] == ["shard-00000.tar", "shard-00001.tar"]
    back = list(data.iter_rows(tmp_path / "shards"))
    assert len(back) == 4
    for a, b in zip(rows(), back):
        assert_rows_equal(a, b)
    depth = back[0]["depth"][0]
    assert depth.mode == "I;16" and np.array(depth).dtype == np.uint16
    # K/R/t are float32 values, exactly
    for k in ("K", "R", "t"):
        arr = np.asarray(back[1][k], dtype=np.float64)
        np.testing.assert_array_equal(arr, arr.astype(np.float32))
    assert back[1]["pose_only_in_colmap"] == rows()[1]["pose_only_in_colmap"]
    assert back[1]["gestalt"][0].size == (96, 72)


def test_float64_cameras_are_stored_as_float32(tmp_path):
    row = dict(rows()[0], K=[np.asarray(k, np.float64) + 1e-9 for k in rows()[0]["K"]])
    write(tmp_path, [row])
    back = next(data.iter_rows(tmp_path / "shards"))
    assert back["K"] == [np.asarray(k, np.float32).tolist() for k in row["K"]]


def test_member_layout(tmp_path):
    (path,) = write(tmp_path, rows()[:2])
    with tarfile.open(path) as tar:
        infos = tar.getmembers()
    names = [i.name for i in infos]
    oid0, oid1 = rows()[0]["order_id"], rows()[1]["order_id"]
    assert f"{oid0}.meta.json" in names and f"{oid0}.colmap_binary.zip" in names
    assert f"{oid1}.colmap.zip" in names and f"{oid1}.depth.02.png" in names
    assert {f"{oid0}.{m}.{i:02d}.png" for m in ("gestalt", "ade", "depth") for i in range(3)} <= set(names)
    assert all(i.mtime == 0 and i.uid == 0 and i.gid == 0 and i.mode == 0o444 for i in infos)
    with tarfile.open(path) as tar:
        meta = json.loads(tar.extractfile(f"{oid1}.meta.json").read())
    assert meta["order_id"] == oid1 and meta["_images"] == {"gestalt": 3, "ade": 3, "depth": 3}


def test_shard_bytes_are_deterministic(tmp_path):
    a = write(tmp_path, rows(), name="a")
    b = write(tmp_path, rows(), name="b")
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
    changed = [dict(r) for r in rows()]
    changed[0]["wf_edges"] = changed[0]["wf_edges"][:-1]
    c = write(tmp_path, changed, name="c")
    assert a[0].read_bytes() != c[0].read_bytes() and a[1].read_bytes() == c[1].read_bytes()


def test_unsafe_order_id_and_duplicates(tmp_path):
    row = dict(rows()[0], order_id="a/b.c d")
    write(tmp_path, [row], name="u")
    assert next(data.iter_rows(tmp_path / "u"))["order_id"] == "a/b.c d"
    with pytest.raises(DataError, match="duplicate order_id"):
        write(tmp_path, [rows()[0], rows()[0]], name="dup")
    assert not list((tmp_path / "dup").glob("*.part"))


def test_zero_view_row_round_trips(tmp_path):
    row = dict(rows()[0])
    for k in ("image_ids", "gestalt", "ade", "depth", "K", "R", "t"):
        row[k] = []
    write(tmp_path, [row])
    assert_rows_equal(row, next(data.iter_rows(tmp_path / "shards")))


# --------------------------------------------------------------------------- sources

def test_local_folder_glob_and_file(tmp_path):
    write(tmp_path, rows(), shard_size=1)
    ids = [r["order_id"] for r in rows()]
    folder = tmp_path / "shards"
    assert [r["order_id"] for r in data.iter_rows(folder)] == ids
    assert [r["order_id"] for r in data.iter_rows(str(folder / "shard-0000[13].tar"))] == [ids[1], ids[3]]
    assert [r["order_id"] for r in data.iter_rows(folder / "shard-00002.tar")] == [ids[2]]
    assert data.resolve(folder).kind == "local"
    assert len(data.list_shards(folder)) == 4


def test_a_folder_inside_a_cache_folder_is_read_but_a_cache_folder_inside_it_is_not(tmp_path):
    """The demo lives in ~/.cache/s23dr/demo; a downloaded repo holds huggingface_hub's .cache/."""
    root = tmp_path / ".cache" / "s23dr" / "demo"
    data.write_shards(rows()[:2], root / "shards", shard_size=1)
    data.write_shards(rows()[2:], root / ".cache" / "huggingface" / "download", shard_size=1)
    assert [r["order_id"] for r in data.iter_rows(root)] == [r["order_id"] for r in rows()[:2]]


def test_competition_layout(tmp_path):
    root = tmp_path / "data"
    rs = [tiny_row("2026", seed=10 + i, n_points=60, order_id=f"scene{i}") for i in range(5)]
    data.write_shards(rs[:2], root / "private", shard_size=1, prefix="test")
    data.write_shards(rs[2:], root / "public", shard_size=1, prefix="test")
    (root / "hoho26_test.py").write_text("# a loading script: ignored\n")
    (root / "README.md").write_text("readme\n")
    src = data.resolve(root)
    assert src.kind == "competition"
    rel = [str(p.relative_to(root)) for p in src.shards]
    assert rel == ["public/test-00000.tar", "public/test-00001.tar", "public/test-00002.tar",
                   "private/test-00000.tar", "private/test-00001.tar"]
    got = [r["order_id"] for r in data.load(root)]
    assert got == ["scene2", "scene3", "scene4", "scene0", "scene1"]


def test_natural_shard_order_and_split_filter(tmp_path):
    for i, r in zip((10, 2), rows()[:2]):
        data.write_shards([r], tmp_path / "train", prefix=f"part{i}")
    data.write_shards([rows()[2]], tmp_path / "validation")
    shards = data.list_shards(tmp_path, split="train")
    assert [p.name for p in shards] == ["part2-00000.tar", "part10-00000.tar"]
    for word in ("validation", "val", "VALID", "dev"):  # one split, whatever the word
        assert [p.parent.name for p in data.list_shards(tmp_path, split=word)] == ["validation"]
    with pytest.raises(DataError, match=r"split 'test' \(splits found in its paths: train, validation\)"):
        data.list_shards(tmp_path, split="test")
    # train and validation are never read together by accident: one line naming both
    with pytest.raises(DataError, match=r"several splits \(train, validation\): choose one with --split"):
        data.iter_rows(tmp_path)
    assert [r["order_id"] for r in data.iter_rows(tmp_path / "validation")] == [rows()[2]["order_id"]]


def _plain_tar(path) -> None:
    """A tar shard written with the standard library (one member; resolve() does not open it)."""
    with tarfile.open(path, "w") as tar:
        info = tarfile.TarInfo("scene0.order_id.txt")
        info.size = 6
        tar.addfile(info, io.BytesIO(b"scene0"))


def test_mixed_formats_read_the_more_common_one(tmp_path, caplog):
    """A folder (or glob) holding tar shards and parquet files reads the more common format, as
    ``datasets`` does, and names the others: e.g. a submission written into the data folder."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for name in ("shard-00000.tar", "shard-00001.tar"):
        _plain_tar(tmp_path / name)
    pq.write_table(pa.table({"order_id": ["scene0"], "wf_vertices": [[[0.0, 0.0, 0.0]]]}),
                   tmp_path / "submission.parquet")
    with caplog.at_level("WARNING", logger="s23dr.data"):
        src = data.resolve(tmp_path)
    assert [p.name for p in src.files] == ["shard-00000.tar", "shard-00001.tar"]
    assert "not read: " in caplog.text and "submission.parquet" in caplog.text
    assert [p.name for p in data.resolve(f"{tmp_path}/*").files] == ["shard-00000.tar", "shard-00001.tar"]
    for i in (1, 2):  # now parquet files are the more common format
        pq.write_table(pa.table({"order_id": [f"s{i}"]}), tmp_path / f"part-{i}.parquet")
    assert [p.name for p in data.resolve(tmp_path).files] == ["part-1.parquet", "part-2.parquet", "submission.parquet"]


@pytest.mark.parametrize("source,message", [
    ("empty", "no .tar or .parquet files under"),
    ("nonexistent/sub/dir", "does not exist"),
    ("/nonexistent", "does not exist"),
    ("justaname", "does not exist"),
    ("glob/*.tar", "no .tar or .parquet files match"),
])
def test_clear_error_for_empty_or_missing_source(tmp_path, monkeypatch, source, message):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("no shards")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(DataError, match=message):
        data.load(source)
    with pytest.raises(DataError, match=message):
        data.iter_rows(source)  # raises at once, not on the first row
    with pytest.raises(DataError, match=message):
        data.list_shards(source)


def test_row_at(tmp_path):
    write(tmp_path, rows(), shard_size=3)
    assert_rows_equal(rows()[3], data.row_at(tmp_path / "shards", 3))
    with pytest.raises(DataError, match="has no row 4"):
        data.row_at(tmp_path / "shards", 4)


# --------------------------------------------------------------------------- datasets

def test_load_yields_canonical_rows(tmp_path):
    write(tmp_path, rows())
    ds = data.load(tmp_path / "shards")
    assert ds.n_shards == 2
    back = list(ds)
    for a, b in zip(rows(), back):
        assert_rows_equal(a, b)
    assert isinstance(back[0]["K"][0][0][0], float)


def test_split_dataset_by_node_is_disjoint_and_complete(tmp_path):
    from datasets.distributed import split_dataset_by_node

    rs = [tiny_row("2025", seed=20 + i, n_points=40, n_views=2, order_id=f"s{i}") for i in range(8)]
    data.write_shards(rs, tmp_path / "sh", shard_size=2)  # 4 shards
    ds = data.load(tmp_path / "sh")
    assert ds.n_shards == 4
    parts = [[r["order_id"] for r in split_dataset_by_node(ds, rank, 2)] for rank in range(2)]
    assert all(len(p) == 4 for p in parts)
    assert not set(parts[0]) & set(parts[1])
    assert sorted(parts[0] + parts[1]) == sorted(r["order_id"] for r in rs)


def test_hub_rows_are_normalised():
    """Undecoded images ({"bytes": ...}), numpy arrays and bytearrays become canonical."""
    raw = rows()[0]
    buf = io.BytesIO()
    raw["gestalt"][0].save(buf, format="PNG")
    hub_row = dict(raw, gestalt=[{"bytes": buf.getvalue(), "path": None}] + raw["gestalt"][1:],
                   K=[np.asarray(k, np.float32) for k in raw["K"]], R=np.asarray(raw["R"], np.float32),
                   colmap_binary=bytearray(raw["colmap_binary"]))
    row = data.canonical_row(hub_row)
    assert_rows_equal(raw, row)
    assert type(row["K"][0]) is list and type(row["R"]) is list


def test_hub_webdataset_style_rows_are_mapped():
    raw = rows()[0]
    wds_row = {"__key__": raw["order_id"], "__url__": "hf://x/train-0000.tar",
               "json": {k: raw[k] for k in ("order_id", "image_ids", "K", "R", "t", "wf_vertices", "wf_edges",
                                           "wf_classifications")},
               "colmap_binary.zip": raw["colmap_binary"]}
    for m in data.IMAGE_FIELDS:
        for i, img in enumerate(raw[m]):
            wds_row[f"{m}.{i}.png"] = img
    assert_rows_equal(raw, data.canonical_row(wds_row))
    wds_row["depth.1.png"] = {"bytes": b"not a png"}  # a bad member: an error row, not an exception
    bad = data.canonical_row(wds_row)
    assert bad["order_id"] == raw["order_id"] and "cannot decode member" in bad[data.ERROR_KEY]
    assert bad["wf_edges"] == raw["wf_edges"]


# --------------------------------------------------------------------------- foreign tars

def _tar(path, members: dict[str, bytes]) -> None:
    with tarfile.open(path, "w") as tar:
        for name, blob in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(blob)
            tar.addfile(info, io.BytesIO(blob))


def _png(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def test_foreign_layout_is_mapped(tmp_path):
    raw = rows()[1]
    key = "train/000042"
    members = {f"{key}.json": json.dumps({k: raw[k] for k in ("order_id", "image_ids", "R", "t",
                                                                "pose_only_in_colmap")}).encode(),
               f"{key}.colmap.zip": raw["colmap"]}
    buf = io.BytesIO()
    np.save(buf, np.asarray(raw["K"], np.float32))
    members[f"{key}.K.npy"] = buf.getvalue()
    for m, alias in (("gestalt", "gestalt"), ("ade", "ade20k"), ("depth", "depth")):
        for i, img in enumerate(raw[m]):
            members[f"{key}.{alias}_{i}.png"] = _png(img)
    _tar(tmp_path / "foreign.tar", members)
    (row,) = list(data.iter_rows(tmp_path / "foreign.tar"))
    expected = {k: raw[k] for k in ("order_id", "image_ids", "K", "R", "t", "pose_only_in_colmap",
                                    "colmap", "gestalt", "ade", "depth")}
    assert_rows_equal(expected, row)


@pytest.mark.parametrize("members,message", [
    ({"k1.meta.json": b"{}", "k1.gestalt.00.webm": b"xx"}, "cannot map member k1.gestalt.00.webm"),
    ({"k1.meta.json": b"{}", "k1.gestalt.00.png": b"not a png"}, "cannot decode member k1.gestalt.00.png"),
    ({"k1.gestalt.00.png": "PNG", "k1.gestalt.02.png": "PNG"}, "field 'gestalt' lacks views [1]"),
    ({"k1.meta.json": b'{"_images": {"ade": 2}}', "k1.ade.00.png": "PNG"}, "2 'ade' images expected, 1 found"),
    ({"k1.meta.json": b'{"order_id": "x"}', "k1.order_id.txt": b"y"}, "repeats field 'order_id'"),
])
def test_unmappable_members_name_the_member(tmp_path, members, message):
    png = _png(Image.new("RGB", (4, 3)))
    _tar(tmp_path / "bad.tar", {k: png if v == "PNG" else v for k, v in members.items()})
    (row,) = list(data.iter_rows(tmp_path / "bad.tar"))  # an error row, not an exception
    assert set(row) == {"order_id", data.ERROR_KEY}
    assert message in row[data.ERROR_KEY] and "bad.tar" in row[data.ERROR_KEY]
    with pytest.raises(DataError) as err:  # decoding the sample directly still raises
        data.row_at(tmp_path / "bad.tar", 0)
    assert message in str(err.value)


# --------------------------------------------------------------------------- bad samples, counting

def _rewrite_tar(src, dst, edit) -> None:
    """Copy a tar, passing each member's ``(name, bytes)`` through ``edit`` (None drops it)."""
    with tarfile.open(src) as tin, tarfile.open(dst, "w", format=tarfile.USTAR_FORMAT) as tout:
        for info in tin.getmembers():
            got = edit(info.name, tin.extractfile(info).read())
            if got is None:
                continue
            name, blob = got
            new = tarfile.TarInfo(name)
            new.size = len(blob)
            tout.addfile(new, io.BytesIO(blob))


def _shards_with_bad_sample(tmp_path):
    """Two shards (2 + 1 samples); the 2nd sample's first gestalt PNG is garbage; the 3rd is fine."""
    paths = write(tmp_path, rows()[:3], name="src")
    bad_id = rows()[1]["order_id"]
    out = tmp_path / "bad"
    out.mkdir()
    _rewrite_tar(paths[0], out / paths[0].name,
                 lambda n, b: (n, b"not a png") if n == f"{bad_id}.gestalt.00.png" else (n, b))
    _rewrite_tar(paths[1], out / paths[1].name, lambda n, b: (n, b))
    return out, bad_id


def test_bad_sample_gives_an_error_row_and_the_stream_goes_on(tmp_path, caplog):
    from s23dr.sample import Scene, SceneError

    folder, bad_id = _shards_with_bad_sample(tmp_path)
    with caplog.at_level("ERROR", logger="s23dr.data"):
        back = list(data.iter_rows(folder))
    assert [r["order_id"] for r in back] == [r["order_id"] for r in rows()[:3]]
    err = back[1]
    assert set(err) == {"order_id", data.ERROR_KEY, "wf_vertices", "wf_edges", "wf_classifications"}
    assert f"cannot decode member {bad_id}.gestalt.00.png" in err[data.ERROR_KEY]
    assert err["wf_edges"] == rows()[1]["wf_edges"]  # the GT survives: the scene still scores (0)
    assert bad_id in caplog.text and "cannot decode member" in caplog.text
    assert_rows_equal(rows()[0], back[0])
    assert_rows_equal(rows()[2], back[2])
    with pytest.raises(SceneError) as exc:
        Scene.from_row(err)
    assert exc.value.order_id == bad_id and "cannot decode member" in str(exc.value)
    Scene.from_row(back[2])  # the good ones decode
    # the datasets path yields the same rows
    assert [r["order_id"] for r in data.load(folder)] == [r["order_id"] for r in back]
    assert data.count(folder) == 3


def test_error_row_for_a_repeated_member_and_an_unsafe_order_id(tmp_path):
    row = dict(rows()[0], order_id="a b")  # stored under the key sample00000000
    (path,) = write(tmp_path, [row, rows()[2]], name="src")
    # the first sample's members, one of them again, then the second sample
    with tarfile.open(path) as tin:
        infos = tin.getmembers()
        blobs = {i.name: tin.extractfile(i).read() for i in infos}
    first = [i.name for i in infos if i.name.startswith("sample00000000.")]
    members = [(n, blobs[n]) for n in first] + [(first[0], blobs[first[0]])]
    members += [(i.name, blobs[i.name]) for i in infos if i.name not in first]
    with tarfile.open(tmp_path / "dup.tar", "w") as tar:
        for n, b in members:
            info = tarfile.TarInfo(n)
            info.size = len(b)
            tar.addfile(info, io.BytesIO(b))
    back = list(data.iter_rows(tmp_path / "dup.tar"))
    assert [r["order_id"] for r in back] == ["a b", rows()[2]["order_id"]]  # order_id from meta.json
    assert "appears twice" in back[0][data.ERROR_KEY] and data.ERROR_KEY not in back[1]
    assert data.count(tmp_path / "dup.tar") == 2


def test_count_reads_headers_only(tmp_path):
    write(tmp_path, rows(), shard_size=3)  # 3 + 1
    assert data.count(tmp_path / "shards") == 4
    assert data.count(tmp_path / "shards" / "shard-00000.tar") == 3
    assert data.count(str(tmp_path / "shards" / "*.tar")) == 4
    # foreign layout: keys with folders, skipped members; the members' bytes are garbage, so
    # reading gives error rows, while counting (headers only) does not look at them
    _tar(tmp_path / "f.tar", {"a/1.meta.json": b"{", "a/1.gestalt.0.png": b"no png", "a/.hidden.txt": b"",
                              "b/1.meta.json": b"[", "README": b"x", "b/2.meta.json": b"{"})
    assert data.count(tmp_path / "f.tar") == 3
    back = list(data.iter_rows(tmp_path / "f.tar"))
    assert [r["order_id"] for r in back] == ["1", "1", "2"] and all(data.ERROR_KEY in r for r in back)
    with pytest.raises(DataError, match="hub dataset id"):
        data.count("owner/name-that-is-not-a-path")


# --------------------------------------------------------------------------- real generator

def test_make_row_round_trip(tmp_path, synth_row):
    """Rows of the real generator survive the shard round trip, and their Scenes are equal."""
    from s23dr.sample import Scene

    rs = [synth_row(0, "2025", (128, 96)), synth_row(1, "2026", (128, 96))]
    write(tmp_path, rs)
    back = list(data.load(tmp_path / "shards"))
    for a, b in zip(rs, back):
        assert_rows_equal(a, b)
        sa, sb = Scene.from_row(a), Scene.from_row(b)
        assert len(sa.views) == len(sb.views) and len(sa.points) == len(sb.points)
        for va, vb in zip(sa.views, sb.views):
            np.testing.assert_array_equal(va.depth, vb.depth)
            np.testing.assert_array_equal(va.gestalt, vb.gestalt)
            assert (va.bpo is None) == (vb.bpo is None)
