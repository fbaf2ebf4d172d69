"""The organisers' own 2024 tar conventions (``docs/hoho_format.md`` §4) and ``--members`` for
layouts nobody foresaw: tars written here with ``tarfile`` (``hubstandin.row_to_template2024``),
read locally, through ``inspect``, and through a gated loading-script repo on the stand-in hub,
where they score as the same rows from a parquet repo."""
from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from hubstandin import StandinHub, make_parquet_repo, make_script_repo, row_to_template2024
from rowfactory import tiny_row
from test_layouts import write_tar
from s23dr import data
from s23dr.data.__main__ import main as data_main
from s23dr.sample import Scene

REPO = Path(__file__).resolve().parents[1]
TOKEN = "hf_standinSECRETtoken0123456789"
FORMS = {  # (variant, cameras, COLMAP files)
    "2025, stacked k/r/t, cameras.bin": ("2025", "stacked", "ext"),
    "2025, per-view K/R/t, bare COLMAP files": ("2025", "per-view", "bare"),
    "2026, stacked k/r/t, cameras.txt": ("2026", "stacked", "ext"),
    "2026, per-view K/R/t, bare COLMAP files": ("2026", "per-view", "bare"),
}


@functools.lru_cache(maxsize=None)
def row(variant: str) -> dict:
    return tiny_row(variant, seed=21, n_points=150, pose_only=(1,) if variant == "2026" else ())


def assert_same_scene(want: Scene, got: Scene, depth_atol: float) -> None:
    assert got.order_id == want.order_id and got.variant == want.variant
    np.testing.assert_array_equal(got.points.xyz, want.points.xyz)
    np.testing.assert_array_equal(got.gt.vertices, want.gt.vertices)
    np.testing.assert_array_equal(got.gt.edges, want.gt.edges)
    np.testing.assert_array_equal(got.gt.classes, want.gt.classes)
    for a, b in zip(want.views, got.views, strict=True):
        assert a.image_id == b.image_id
        np.testing.assert_array_equal(b.gestalt, a.gestalt)
        np.testing.assert_array_equal(b.ade, a.ade)
        np.testing.assert_allclose(b.depth, a.depth, atol=depth_atol)
        assert (a.bpo is None) == (b.bpo is None)
        if a.bpo is not None:
            np.testing.assert_allclose(b.bpo.K, a.bpo.K, rtol=1e-6)
            np.testing.assert_allclose(b.bpo.R, a.bpo.R, atol=1e-6)
        np.testing.assert_allclose(b.colmap.R, a.colmap.R, atol=1e-12)
        np.testing.assert_array_equal(b.point_idx, a.point_idx)


@pytest.mark.parametrize("form", list(FORMS))
def test_template2024_members_read_as_the_canonical_row(tmp_path, form):
    variant, cameras, colmap = FORMS[form]
    want = row(variant)
    shard = write_tar(tmp_path / "t.tar", [(want["order_id"], row_to_template2024(want, cameras=cameras,
                                                                                  colmap=colmap))])
    (plain,) = data.iter_rows(shard)
    (encoded,) = data.iter_rows(shard, encoded=True)
    assert data.ERROR_KEY not in plain, plain.get(data.ERROR_KEY)
    assert plain["order_id"] == want["order_id"]  # the sample key: no order_id member
    assert plain["image_ids"] == want["image_ids"]  # the view tokens, sorted: no image_ids member
    assert plain["wf_classifications"] == list(want["wf_classifications"])  # edge_semantics
    assert ("colmap_binary" in plain) == (variant == "2025")  # the raw files, zipped as the variant's field
    assert all(isinstance(d, bytes) for d in encoded["depth"]) and encoded["__depth_unit__"] == "cm"
    scene = Scene.from_row(want)
    # centimetres: within 5 mm; the unit comes from the name (a guess would call 11 m in cm millimetres
    # only past 20 m: docs/data_layouts.md), in the data layer and in the worker alike
    assert_same_scene(scene, Scene.from_row(plain), depth_atol=0.0051)
    assert_same_scene(scene, Scene.from_row(encoded), depth_atol=0.0051)


def test_depthcm_is_centimetres_even_where_a_guess_would_say_millimetres(tmp_path):
    """A far scene (median depth 25 m = 2,500 cm): the guess would read the PNG as millimetres."""
    want = dict(row("2025"))
    want["depth"] = [Image.fromarray((np.asarray(d, np.uint16) * 2 + 3000 * (np.asarray(d) > 0)).astype(np.uint16))
                     for d in want["depth"]]
    shard = write_tar(tmp_path / "far.tar", [(want["order_id"], row_to_template2024(want))])
    for encoded in (False, True):
        (got,) = data.iter_rows(shard, encoded=encoded)
        depth = Scene.from_row(got).views[0].depth
        np.testing.assert_allclose(depth, Scene.from_row(want).views[0].depth, atol=0.0051)


def test_inspect_names_the_2024_members(tmp_path, capsys):
    for variant in ("2025", "2026"):
        write_tar(tmp_path / "all" / f"t{variant}.tar", [(row(variant)["order_id"], row_to_template2024(
            row(variant), cameras="per-view" if variant == "2026" else "stacked",
            colmap="bare" if variant == "2026" else "ext"))])
    assert data_main(["inspect", str(tmp_path / "all"), "--n", "2"]) == 0
    out = capsys.readouterr().out
    assert "all 2 inspected samples map cleanly and become Scenes" in out
    assert "UNMAPPED" not in out and "not a HoHo field" not in out
    first = row("2025")["image_ids"][0]
    assert f".depthcm.{first}.png" in out and f"-> depth[{first}] (in cm)" in out
    assert "unit cm (named by the member;" in out
    assert ".k.npy" in out and "-> K" in out and ".points3d.bin" in out and "-> COLMAP points3D" in out
    assert "COLMAP files zipped into the row: cameras, images, points3D" in out
    assert "renamed: mesh.npz:edge_semantics -> wf_classifications" in out
    assert "unused (not HoHo fields): mesh.npz:mesh_vertices, mesh.npz:mesh_faces" in out
    assert "image_ids: none stored; taken from the view tokens (sorted)" in out
    assert "COLMAP: colmap_binary, binary model" in out and "COLMAP: colmap, text model" in out


def test_an_incomplete_colmap_model_is_named(tmp_path):
    members = row_to_template2024(row("2025"))
    del members["points3d.bin"]
    shard = write_tar(tmp_path / "x.tar", [("k", members)])
    (bad,) = data.iter_rows(shard)
    assert "the COLMAP model's files lack ['points3D'] (has ['cameras', 'images'])" in bad[data.ERROR_KEY]
    assert bad["wf_vertices"] == np.asarray(row("2025")["wf_vertices"], np.float32).tolist()  # GT from the npz


# --------------------------------------------------------------------------- --members

def foreign(want: dict) -> dict[str, bytes]:
    """The 2024 members renamed as nobody foresaw: depth ``dmap.ID.png`` in cm, ``intr.npy``."""
    members = row_to_template2024(want)
    out = {}
    for k, v in members.items():
        if k.startswith("depthcm."):
            k = "dmap." + k.split(".", 1)[1]
        elif k == "k.npy":
            k = "intr.npy"
        out[k] = v
    return out


def test_inspect_suggests_the_members_flag_and_the_flag_maps_them(tmp_path, capsys, monkeypatch):
    shard = write_tar(tmp_path / "odd" / "x.tar", [(row("2025")["order_id"], foreign(row("2025")))])
    assert data_main(["inspect", str(shard)]) == 1
    out = capsys.readouterr().out
    first = row("2025")["image_ids"][0]
    assert f"-> dmap[{first}]  (not a HoHo field: unused)" in out and "MISSING fields the Scene needs: depth, K" in out
    assert "try: --members 'dmap=depth,intr=K'" in out and "try --members 'dmap=depth,intr=K'" in out
    monkeypatch.delenv(data.MEMBERS_ENV, raising=False)
    assert data_main(["inspect", str(shard), "--members", "intr=K,dmap=depth:cm"]) == 0
    out = capsys.readouterr().out
    assert "unit cm (named by the member;" in out and f"-> depth[{first}] (in cm)" in out
    monkeypatch.setenv(data.MEMBERS_ENV, "intr=K,dmap=depth:cm")
    (got,) = data.iter_rows(shard)
    assert_same_scene(Scene.from_row(row("2025")), Scene.from_row(got), depth_atol=0.0051)


def test_a_bad_members_flag_is_one_clear_line(tmp_path):
    for spec, says in (("dmap", "expected NAME=FIELD"), ("dmap=dpeth", "'dpeth' is not a field of a HoHo row"),
                       ("dmap=gestalt:cm", "a unit is given for depth only")):
        proc = subprocess.run([sys.executable, "-m", "s23dr.data", "inspect", str(tmp_path), "--members", spec],
                              capture_output=True, text=True, cwd=REPO, timeout=120)
        assert proc.returncode == 2 and says in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_script_with_the_members_flag_writes_real_rows(tmp_path):
    shard = write_tar(tmp_path / "odd" / "test-000.tar", [(r["order_id"], foreign(r)) for r in (row("2025"),)])
    out = tmp_path / "sub.parquet"
    cmd = [sys.executable, str(REPO / "script.py"), "--data", str(shard.parent), "--method", "baseline",
           "--workers", "1", "--output", str(out)]
    proc = subprocess.run(cmd + ["--members", "intr=K,dmap=depth:cm"], capture_output=True, text=True,
                          cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (got,) = pq.read_table(out).to_pylist()
    assert np.any(np.asarray(got["wf_vertices"]))  # a prediction, not the empty solution


# --------------------------------------------------------------------------- through the stand-in hub

def test_template2024_in_a_gated_script_repo_scores_as_the_parquet_rows(tmp_path, synth_row):
    """The same synthetic rows, as 2024-template tars in a gated loading-script repo and as a
    parquet repo: the entry writes the same submission and the same scores from both (depth is
    kept whole centimetres here, so that ``depthcm`` loses nothing)."""
    rows = []
    for seed in range(3):
        r = dict(synth_row(seed, "2025", (64, 48)))
        r["depth"] = [Image.fromarray((np.rint(np.asarray(d, np.float64) / 10) * 10).astype(np.uint16))
                      for d in r["depth"]]
        rows.append(r)
    make_script_repo(tmp_path / "script", {"validation": rows}, name="hoho25k", members=row_to_template2024)
    make_parquet_repo(tmp_path / "parquet", {"validation": rows})
    subs, tables = [], []
    with StandinHub(tmp_path / "hub") as hub:
        hub.add_dataset("usm3d/hoho25k", tmp_path / "script", gated=True, token=TOKEN)
        hub.add_dataset("owner/hoho-parquet", tmp_path / "parquet")
        for n, repo in enumerate(("usm3d/hoho25k", "owner/hoho-parquet")):
            out = tmp_path / f"sub{n}.parquet"
            proc = subprocess.run([sys.executable, str(REPO / "script.py"), "--data", repo, "--split", "validation",
                                   "--method", "baseline", "--workers", "1", "--output", str(out)],
                                  env=hub.env(TOKEN) | {"PYTHONPATH": str(REPO)}, cwd=tmp_path,
                                  capture_output=True, text=True, timeout=600)
            assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-4000:]
            subs.append(pq.read_table(out).to_pylist())
            tables.append(proc.stdout)
        assert hub.fetched("usm3d/hoho25k")  # the tars came through the hub's own routes
    assert [r["order_id"] for r in subs[0]] == [r["order_id"] for r in rows]
    assert subs[0] == subs[1]
    assert tables[0] == tables[1] and "baseline" in tables[0]
