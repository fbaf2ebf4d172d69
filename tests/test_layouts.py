"""Tar layouts we may meet on the real data (``docs/data_layouts.md``), written here with
``tarfile`` (not by ``write_shards``), read back through ``s23dr.data`` and ``inspect``."""
from __future__ import annotations

import functools
import io
import itertools
import json
import subprocess
import sys
import tarfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rowfactory import tiny_row
from s23dr import data
from s23dr.data.__main__ import main as data_main
from s23dr.sample import Scene

REPO = Path(__file__).resolve().parents[1]
META_FIELDS = ("order_id", "image_ids", "K", "R", "t", "wf_vertices", "wf_edges", "wf_classifications",
               "pose_only_in_colmap")


@functools.lru_cache(maxsize=None)
def rows() -> tuple[dict, ...]:
    return (tiny_row("2025", seed=11, n_points=120), tiny_row("2026", seed=12, n_points=120, pose_only=(1,)))


@dataclass(frozen=True)
class Layout:
    """How a foreign writer might name the members of one sample."""

    view: str = ".{i}"  # per-view token: ".{i}", "_{i:02d}", "-{i}", ".{id}"
    meta: str = "json"  # "json" (one KEY.json), "meta.json", "npy" / "json-each" (a member per field)
    colmap_ext: str = ""  # "" (bare KEY.colmap_binary) or ".zip"
    depth: str = "png-mm"  # "png-mm", "png-cm", "tiff-m", "npy-m"


def _png(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def _npy(value) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(value))
    return buf.getvalue()


def _depth_member(img: Image.Image, kind: str) -> tuple[str, bytes]:
    mm = np.asarray(img).astype(np.float64)
    if kind == "png-mm":
        return "png", _png(img)
    if kind == "png-cm":
        return "png", _png(Image.fromarray(np.rint(mm / 10).astype(np.uint16)))
    metres = (mm / 1000).astype(np.float32)
    if kind == "tiff-m":
        buf = io.BytesIO()
        Image.fromarray(metres, mode="F").save(buf, format="TIFF")
        return "tiff", buf.getvalue()
    return "npy", _npy(metres)


def sample_members(row: dict, layout: Layout) -> dict[str, bytes]:
    """``{member suffix: bytes}`` of one row in ``layout`` (members in a scrambled order)."""
    out: dict[str, bytes] = {}
    present = [k for k in META_FIELDS if k in row]
    if layout.meta in ("json", "meta.json"):
        out[layout.meta] = json.dumps({k: row[k] for k in present}).encode()
    else:
        for k in present:
            if layout.meta == "npy" and k not in ("order_id", "image_ids"):
                out[f"{k}.npy"] = _npy(np.asarray(row[k], dtype=np.float32 if k in "KRt" else None))
            elif k == "order_id":
                out["order_id.txt"] = row[k].encode()
            else:
                out[f"{k}.json"] = json.dumps(row[k]).encode()
    colmap = "colmap_binary" if "colmap_binary" in row else "colmap"
    out[colmap + layout.colmap_ext] = row[colmap]
    for name in data.IMAGE_FIELDS:
        for i, img in enumerate(row[name]):
            token = layout.view.format(i=i, id=row["image_ids"][i])
            if name == "depth":
                ext, blob = _depth_member(img, layout.depth)
            else:
                ext, blob = "png", _png(img)
            out[f"{name}{token}.{ext}"] = blob
    return dict(sorted(out.items(), key=lambda kv: kv[0][::-1]))


def write_tar(path: Path, samples: list[tuple[str, dict[str, bytes]]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(path, "w") as tar:
        for key, members in samples:
            for suffix, blob in members.items():
                info = tarfile.TarInfo(f"{key}.{suffix}")
                info.size = len(blob)
                tar.addfile(info, io.BytesIO(blob))
    return path


def assert_same_row(want: dict, got: dict, depth_atol: float = 0) -> None:
    assert set(want) == set(got)
    for k in want:
        if k in data.IMAGE_FIELDS:
            assert len(want[k]) == len(got[k]), k
            for a, b in zip(want[k], got[k]):
                assert a.size == b.size, k
                np.testing.assert_allclose(np.asarray(b, np.float64), np.asarray(a, np.float64), atol=depth_atol
                                           if k == "depth" else 0, err_msg=k)
            if k == "depth":
                assert all(b.mode == "I;16" or np.asarray(b).dtype == np.uint16 for b in got[k])
        elif k in data.COLMAP_FIELDS:
            assert got[k] == want[k]
        else:
            np.testing.assert_allclose(np.asarray(got[k], dtype=float), np.asarray(want[k], dtype=float),
                                       err_msg=k) if k not in ("order_id", "image_ids", "pose_only_in_colmap") \
                else None
            if k in ("order_id", "image_ids", "pose_only_in_colmap"):
                assert got[k] == want[k], k


LAYOUTS = {
    "webdataset .N, bare colmap, KEY.json": Layout(),
    "webdataset _NN": Layout(view="_{i:02d}", colmap_ext=".zip"),
    "webdataset -N, meta.json": Layout(view="-{i}", meta="meta.json"),
    "image-id keys": Layout(view=".{id}"),
    "per-field .npy": Layout(meta="npy"),
    "per-field .json": Layout(meta="json-each", colmap_ext=".zip"),
    "depth in centimetres": Layout(depth="png-cm"),
    "depth float TIFF metres": Layout(depth="tiff-m"),
    "depth .npy metres": Layout(view="_{i}", depth="npy-m"),
}


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_layout_reads_back_as_the_canonical_row(tmp_path, name):
    layout = LAYOUTS[name]
    shard = write_tar(tmp_path / "shards" / "x-000.tar",
                      [(f"sample{i:03d}", sample_members(r, layout)) for i, r in enumerate(rows())])
    back = list(data.iter_rows(shard))
    assert [r.get(data.ERROR_KEY) for r in back] == [None, None]
    # centimetres lose up to 5 mm; metres stored as float32 up to a few tenths of a mm
    atol = {"png-cm": 5.0, "tiff-m": 1.0, "npy-m": 1.0}.get(layout.depth, 0.0)
    for want, got in zip(rows(), back):
        assert_same_row(want, got, depth_atol=atol)
        Scene.from_row(got)
    assert data.count(shard) == 2


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_encoded_rows_become_the_same_scene(tmp_path, name, monkeypatch):
    """``encoded=True`` (what script.py and evaluate read): PNG members stay bytes, so a row
    crosses to a worker compressed, and ``Scene.from_row`` there gives the decoded row's Scene
    (depth units included: guessed, or fixed by the environment)."""
    import pickle

    layout = LAYOUTS[name]
    shard = write_tar(tmp_path / "x-000.tar", [(f"s{i}", sample_members(r, layout)) for i, r in enumerate(rows())])
    for unit in ("", "cm") if layout.depth == "png-cm" else ("",):
        monkeypatch.setenv(data.DEPTH_UNIT_ENV, unit)
        for plain, enc in zip(data.iter_rows(shard), data.iter_rows(shard, encoded=True)):
            assert all(isinstance(g, bytes) for g in enc["gestalt"] + enc["ade"])
            assert all(isinstance(d, bytes) for d in enc["depth"]) == (layout.depth.startswith("png"))
            assert len(pickle.dumps(enc)) < len(pickle.dumps(plain)) / 2
            a, b = Scene.from_row(plain), Scene.from_row(enc)
            for va, vb in zip(a.views, b.views):
                for k in ("gestalt", "ade", "depth"):
                    got, want = getattr(vb, k), getattr(va, k)
                    assert got.dtype == want.dtype and np.array_equal(got, want), k


def test_encoded_rows_decode_the_same_on_one_thread_and_on_several(tmp_path):
    """``Scene.from_row`` decodes a row's images side by side on cv2's thread count (one in the
    runner's workers): the scene is the same either way."""
    import cv2

    shard = write_tar(tmp_path / "x-000.tar", [(f"s{i}", sample_members(r, Layout())) for i, r in enumerate(rows())])
    before = cv2.getNumThreads()
    scenes = {}
    try:
        for threads in (1, 4):
            cv2.setNumThreads(threads)
            scenes[threads] = [Scene.from_row(r) for r in data.iter_rows(shard, encoded=True)]
    finally:
        cv2.setNumThreads(before)
    for a, b in zip(scenes[1], scenes[4]):
        for va, vb in zip(a.views, b.views):
            for k in ("gestalt", "ade", "depth"):
                assert np.array_equal(getattr(va, k), getattr(vb, k)), k


def test_encoded_rows_of_a_corrupt_png_fail_in_the_scene_not_the_stream(tmp_path):
    members = sample_members(rows()[0], Layout())
    members["gestalt.1.png"] = members["gestalt.1.png"][:40]
    shard = write_tar(tmp_path / "bad.tar", [("k", members)])
    (row,) = data.iter_rows(shard, encoded=True)
    with pytest.raises(Exception, match="view 1: cannot decode images"):
        Scene.from_row(row)


def test_inspect_maps_every_member_of_each_layout(tmp_path, capsys):
    for n, (name, layout) in enumerate(LAYOUTS.items()):
        write_tar(tmp_path / "all" / f"layout-{n:02d}.tar", [(f"s{n}", sample_members(rows()[n % 2], layout))])
    assert data_main(["inspect", str(tmp_path / "all"), "--n", str(len(LAYOUTS))]) == 0
    out = capsys.readouterr().out
    assert f"all {len(LAYOUTS)} inspected samples map cleanly and become Scenes" in out
    assert "UNMAPPED" not in out and "MISSING" not in out
    assert "s0.colmap_binary " in out and "-> colmap_binary" in out  # the bare member
    assert "-> gestalt[_00]" not in out and "s1.gestalt_00.png" in out  # _NN is a view suffix
    assert "views ordered by: ade image id" in out  # image-id keys
    assert "unit cm (guessed" in out and "unit m (guessed" in out and "converted to 16-bit mm" in out
    assert "COLMAP: colmap_binary, binary model, legacy layout" in out
    assert "COLMAP: colmap, text model" in out and "pose-only views: 1 of 3" in out
    assert "up axis -Y" in out and "up axis +Y" in out
    assert "GT: 6 vertices, 7 edges, classes: eave 2, rake 4, ridge 1" in out


def test_inspect_names_an_unknown_member_and_a_missing_field(tmp_path, capsys):
    members = sample_members(rows()[0], Layout())
    members = {("depthmap.0.exr" if k.startswith("depth.0") else k): v for k, v in members.items()}
    members["notes.yaml"] = b"a: 1"
    write_tar(tmp_path / "odd.tar", [("k", members)])
    assert data_main(["inspect", str(tmp_path / "odd.tar")]) == 1
    out = capsys.readouterr().out
    assert "k.depthmap.0.exr" in out and "UNMAPPED: unknown extension 'exr'" in out
    assert "UNMAPPED members: k.depthmap.0.exr, k.notes.yaml" in out
    assert "1 of 1 inspected samples are not understood; unmapped members: depthmap.0.exr, notes.yaml" in out
    # the Scene needs all views of depth: depth[0] missing -> it says which
    assert "depth' lacks views [0]" in out
    # a sample with no depth at all: a missing field
    no_depth = {k: v for k, v in sample_members(rows()[0], Layout()).items() if not k.startswith("depth")}
    write_tar(tmp_path / "nodepth.tar", [("k", no_depth)])
    assert data_main(["inspect", str(tmp_path / "nodepth.tar")]) == 1
    out = capsys.readouterr().out
    assert "MISSING fields the Scene needs: depth" in out and "missing fields: depth" in out


def test_unknown_extra_member_is_dropped_and_the_row_still_reads(tmp_path, caplog):
    members = sample_members(rows()[0], Layout())
    members["preview.webm"] = b"xx"
    write_tar(tmp_path / "x.tar", [("k", members)])
    with caplog.at_level("WARNING", logger="s23dr.data"):
        (row,) = data.iter_rows(tmp_path / "x.tar")
    assert data.ERROR_KEY not in row and "cannot map member k.preview.webm" in caplog.text
    Scene.from_row(row)


def test_depth_unit_can_be_fixed_by_the_environment(tmp_path, monkeypatch):
    shard = write_tar(tmp_path / "cm.tar", [("k", sample_members(rows()[0], Layout(depth="png-cm")))])
    monkeypatch.setenv(data.DEPTH_UNIT_ENV, "mm")  # wrong on purpose: taken as told
    (row,) = data.iter_rows(shard)
    want = np.rint(np.asarray(rows()[0]["depth"][0], np.float64) / 10)
    np.testing.assert_array_equal(np.asarray(row["depth"][0]), want)
    monkeypatch.setenv(data.DEPTH_UNIT_ENV, "furlong")
    (bad,) = data.iter_rows(shard)
    assert "S23DR_DEPTH_UNIT='furlong'" in bad[data.ERROR_KEY]


def test_script_on_a_bare_webdataset_layout_writes_real_rows(tmp_path):
    """The issue's failure: bare KEY.colmap_binary, KEY.K.npy, KEY.gestalt.IMAGEID.png, the rest in KEY.json."""
    import pyarrow.parquet as pq

    samples = []
    for i, r in enumerate(rows()):
        m = sample_members(r, Layout(view=".{id}"))
        meta = json.loads(m.pop("json"))
        m["K.npy"] = _npy(np.asarray(meta.pop("K"), np.float32))
        m["json"] = json.dumps(meta).encode()
        samples.append((r["order_id"], m))
    write_tar(tmp_path / "wds" / "test-000.tar", samples)
    out = tmp_path / "sub.parquet"
    proc = subprocess.run([sys.executable, str(REPO / "script.py"), "--data", str(tmp_path / "wds"), "--method",
                           "baseline", "--workers", "1", "--output", str(out)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "first sample" in proc.stderr and "read: 3 views" in proc.stderr
    table = pq.read_table(out).to_pylist()
    assert [r["order_id"] for r in table] == [r["order_id"] for r in rows()]
    assert all(np.any(np.asarray(r["wf_vertices"])) for r in table)  # predictions, not empty solutions


def test_script_says_at_once_when_samples_cannot_be_read(tmp_path):
    members = {k: v for k, v in sample_members(rows()[0], Layout()).items() if not k.startswith("ade")}
    members = {k.replace("gestalt", "segm"): v for k, v in members.items()}
    write_tar(tmp_path / "odd" / "test-000.tar", [(f"k{i}", members) for i in range(3)])
    proc = subprocess.run([sys.executable, str(REPO / "script.py"), "--data", str(tmp_path / "odd"), "--method",
                           "baseline", "--workers", "1", "--output", str(tmp_path / "sub.parquet")],
                          capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 1
    assert "FIRST SAMPLE UNREADABLE" in proc.stderr and "no member gives the field(s) ['gestalt', 'ade']" in proc.stderr
    assert f"python -m s23dr.data inspect {tmp_path / 'odd'} --n 3" in proc.stderr
    assert "3 of 3 samples could not be read" in proc.stderr
    assert (tmp_path / "sub.parquet").is_file()  # the rows are still written


# --------------------------------------------------------------------------- the first pass

@pytest.mark.parametrize("name", list(LAYOUTS))
def test_the_first_pass_gives_the_order_ids_the_readers_give(tmp_path, name):
    """``order_ids`` (tar headers and small members only) names every sample as the readers do,
    a sample that cannot be decoded included (its order_id still from its JSON or order_id.txt)."""
    layout = LAYOUTS[name]
    broken = sample_members(rows()[1], layout)
    bad = next(k for k in broken if k.startswith("gestalt"))
    broken[bad] = broken[bad][:40]
    samples = [(f"sample{i:03d}", sample_members(r, layout)) for i, r in enumerate(rows())]
    samples.insert(1, ("sample-x", broken))
    shard = write_tar(tmp_path / "shards" / "x-000.tar", samples)
    write_tar(tmp_path / "shards" / "x-001.tar", [("dir/only", sample_members(rows()[0], layout))])
    read = [r["order_id"] for r in data.iter_rows(shard.parent)]
    assert data.ERROR_KEY in list(data.iter_rows(shard))[1]
    assert data.order_ids(shard.parent) == read
    assert read[:3] == [rows()[0]["order_id"], rows()[1]["order_id"], rows()[1]["order_id"]]


@pytest.mark.skipif(not Path("/proc/self/io").exists(), reason="reads /proc/self/io (Linux)")
def test_the_first_pass_reads_no_image(tmp_path):
    """Over 8 samples of three 1 MB images and a small JSON member each, the first pass reads the
    headers and the JSON only: its bytes read (``rchar``) stay under half of one image's."""
    rng = np.random.default_rng(0)
    samples = [(f"s{k}", {"json": json.dumps({"order_id": f"scene-{k}"}).encode(),
                          **{f"{f}.0.png": rng.bytes(1 << 20) for f in ("gestalt", "ade", "depth")}})
               for k in range(8)]
    shard = write_tar(tmp_path / "x-000.tar", samples)

    def rchar() -> int:
        lines = Path("/proc/self/io").read_text().splitlines()
        return int(next(ln for ln in lines if ln.startswith("rchar:")).split()[1])

    data.order_ids(shard)  # imports, once
    before = rchar()
    assert data.order_ids(shard) == [f"scene-{k}" for k in range(8)]
    assert rchar() - before < (1 << 20) // 2


@functools.lru_cache(maxsize=None)
def rows2025() -> tuple[dict, ...]:
    """Rows of one variant (a parquet repo has one schema)."""
    return rows()[0], tiny_row("2025", seed=13, n_points=120)


def test_the_first_pass_over_parquet_reads_the_order_id_column(tmp_path):
    from hubstandin import make_parquet_repo

    make_parquet_repo(tmp_path / "repo", {"test": list(rows2025())})
    src = tmp_path / "repo" / "data"
    assert data.order_ids(src) == [r["order_id"] for r in data.iter_rows(src)] == [r["order_id"] for r in rows2025()]


# --------------------------------------------------------------------------- members by content

#: member names that say nothing of what they hold
OPAQUE = ("seg2d", "sem", "dmap")


def _opaque_members(row: dict, names: dict[str, str]) -> dict[str, bytes]:
    """``row``'s members with the image fields under the names ``names`` gives them (field -> name)."""
    out = {}
    for k, v in sample_members(row, Layout(view=".{id}")).items():
        field, dot, rest = k.partition(".")
        out[names.get(field, field) + dot + rest] = v
    return out


@pytest.mark.parametrize("fields", list(itertools.permutations(data.IMAGE_FIELDS)), ids="-".join)
def test_inspect_suggests_image_members_by_their_content(tmp_path, capsys, monkeypatch, fields):
    """KEY.seg2d.ID.png, KEY.sem.ID.png, KEY.dmap.ID.png hold gestalt / ade / depth in every
    assignment: the suggestion comes from the pixels (16-bit single channel: depth; the colours'
    palette: Gestalt or ADE20K), not the names (which get only one of the six right); with it
    the rows read are the parquet rows, and the baseline scores them the same."""
    from hubstandin import make_parquet_repo

    names = dict(zip(fields, OPAQUE))  # field -> opaque name
    shard = write_tar(tmp_path / "odd" / "x-000.tar",
                      [(r["order_id"], _opaque_members(r, names)) for r in rows2025()])
    monkeypatch.delenv(data.MEMBERS_ENV, raising=False)
    assert data_main(["inspect", str(shard), "--n", "1"]) == 1
    out = capsys.readouterr().out
    assert "MISSING fields the Scene needs: gestalt, ade, depth" in out
    want = ",".join(f"{names[f]}={f}" for f in data.IMAGE_FIELDS)
    assert f"try: --members '{want}'" in out, out

    make_parquet_repo(tmp_path / "repo", {"test": list(rows2025())})
    monkeypatch.setenv(data.MEMBERS_ENV, want)
    got = list(data.iter_rows(shard))
    expected = list(data.iter_rows(tmp_path / "repo" / "data"))
    assert len(got) == len(expected) == len(rows2025())
    for a, b in zip(expected, got):
        assert_same_row(a, b)
    scores = _baseline_scores(got)
    assert scores == _baseline_scores(expected) and any(h > 0 for h in scores), scores


def _baseline_scores(rows_: list[dict]) -> list[float]:
    """The baseline's HSS on each row, against the row's own GT."""
    from s23dr.methods import get_method
    from s23dr.metric import hss

    method = get_method("baseline")
    out = []
    for r in rows_:
        wf = method.predict(Scene.from_row(r))
        out.append(hss(wf.vertices, wf.edges, r["wf_vertices"], r["wf_edges"]).hss)
    return out


def test_image_kind_reads_depth_and_both_palettes():
    from s23dr.data.imagekind import image_kind

    r = rows()[0]
    assert [image_kind(_png(r[f][0])) for f in data.IMAGE_FIELDS] == list(data.IMAGE_FIELDS)
    assert image_kind(_npy(np.asarray(r["depth"][0], np.float32) / 1000)) == "depth"  # metres as .npy
    jpeg = io.BytesIO()
    r["gestalt"][0].convert("RGB").save(jpeg, format="JPEG", quality=90)
    assert image_kind(jpeg.getvalue()) == "gestalt"  # lossy colours still fall in the palette
    from s23dr.colors import ADE, ADE20K

    rest = [c for k, c in ADE20K.items() if k not in ADE]  # classes our generator never draws
    blocks = np.repeat(np.array(rest[:24], np.uint8).reshape(4, 6, 3), 9, axis=0).repeat(8, axis=1)
    assert image_kind(_png(Image.fromarray(blocks))) == "ade"  # any of the 150 classes counts
    photo = np.random.default_rng(0).integers(0, 256, size=(36, 48, 3), dtype=np.uint8)
    assert image_kind(_png(Image.fromarray(photo))) is None
    assert image_kind(_png(Image.fromarray(photo[..., 0]))) is None  # 8-bit grey: nothing known
