"""The stand-in hub (``tests/hubstandin.py``) is faithful: the real clients work against it.

Every check runs ``huggingface_hub`` / ``datasets`` in a subprocess whose environment is
``hub.env()`` (``HF_ENDPOINT`` read at import), with small ``python -c`` drivers printing JSON.
"""
from __future__ import annotations

import hashlib
import io
import json
import subprocess
import sys
import tarfile
import textwrap

import pytest

from hubstandin import StandinHub, make_parquet_repo, make_script_repo, parquet_features, row_to_webdataset

TOKEN = "hf_standinSECRETtoken0123456789"
SIZE = (64, 48)
SCRIPT, GATED, PRIVATE, PARQUET = "usm3d/hoho25k", "usm3d/hoho25k_gated", "usm3d/hoho_private", "owner/hoho-parquet"


@pytest.fixture(scope="module")
def rows(synth_row):
    return [synth_row(seed, "2025", SIZE) for seed in range(4)]


@pytest.fixture(scope="module")
def repos(tmp_path_factory, rows):
    base = tmp_path_factory.mktemp("repos")
    return {
        "script": make_script_repo(base / "script", {"train": rows[:3], "validation": rows[3:]}),
        "script_v1": make_script_repo(base / "script_v1", {"train": rows[:1]}),
        # datasets only sees a loading script named after the repo: hoho25k_gated.py here
        "gated": make_script_repo(base / "gated", {"train": rows[:1]}, name="hoho25k_gated"),
        "parquet": make_parquet_repo(base / "parquet", {"train": rows[:2], "validation": rows[2:]}),
        "base": base,
    }


@pytest.fixture(scope="module")
def hub(tmp_path_factory, repos):
    base = repos["base"]
    with StandinHub(tmp_path_factory.mktemp("hub"), page_size=3) as h:
        h.shas = {
            SCRIPT: h.add_dataset(SCRIPT, base / "script", revisions={"v1.0": base / "script_v1"}),
            GATED: h.add_dataset(GATED, base / "gated", gated=True, token=TOKEN),
            PRIVATE: h.add_dataset(PRIVATE, base / "parquet", private=True, token=TOKEN),
            PARQUET: h.add_dataset(PARQUET, base / "parquet"),
        }
        yield h


def drive(hub: StandinHub, code: str, token: str | None = None, **env_kw) -> tuple[object, str]:
    """Run ``code`` in a fresh interpreter with ``hub.env(token)``; returns (its last JSON line, stderr)."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=hub.env(token, **env_kw),
                          cwd=hub.root, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def test_env_is_the_hubs_own_and_nothing_else(hub):
    base = {"PATH": "/usr/bin", "HF_TOKEN": "caller", "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1",
            "HUGGINGFACE_HUB_CACHE": "/x", "HF_HUB_DISABLE_PROGRESS_BARS": "1", "https_proxy": "http://p:1"}
    env = hub.env(base=base)
    assert env["PATH"] == "/usr/bin" and env["HF_ENDPOINT"] == hub.url.rstrip("/")
    assert hub.url.startswith("http://127.0.0.1:")
    assert {k for k in env if k.startswith(("HF_", "HUGGINGFACE_"))} == {
        "HF_ENDPOINT", "HF_HOME", "HF_HUB_CACHE", "HF_DATASETS_CACHE", "HF_HUB_DISABLE_TELEMETRY",
        "HF_HUB_OFFLINE", "HF_UPDATE_DOWNLOAD_COUNTS"}
    assert env["HF_HUB_OFFLINE"] == "0" and env["https_proxy"] == hub.url
    assert str(hub.root) in env["HF_HUB_CACHE"] and str(hub.root) in env["HF_DATASETS_CACHE"]
    assert hub.env(TOKEN, base=base)["HF_TOKEN"] == TOKEN


def test_list_repo_files_and_revisions(hub, repos):
    out, _ = drive(hub, f"""
        import json
        from huggingface_hub import HfApi
        api = HfApi()
        info = api.dataset_info({SCRIPT!r})
        print(json.dumps({{
            "main": api.list_repo_files({SCRIPT!r}, repo_type="dataset"),
            "v1": api.list_repo_files({SCRIPT!r}, repo_type="dataset", revision="v1.0"),
            "sha": info.sha, "license": info.card_data.get("license"),
            "gated_prompt": bool(info.card_data.get("extra_gated_prompt")),
            "v1_sha": api.dataset_info({SCRIPT!r}, revision="v1.0").sha,
            "tags": [t.name for t in api.list_repo_refs({SCRIPT!r}, repo_type="dataset").tags],
        }}))
    """)
    assert out["main"] == repos["script"]
    assert "data/train/hoho25k-train-00001.tar" in out["main"] and "hoho25k.py" in out["main"]
    assert out["v1"] == repos["script_v1"] and "data/validation" not in " ".join(out["v1"])
    assert out["sha"] == hub.shas[SCRIPT]["main"] and out["v1_sha"] == hub.shas[SCRIPT]["v1.0"]
    assert out["license"] == "cc-by-nc-4.0" and out["gated_prompt"] and out["tags"] == ["v1.0"]
    assert any("cursor=" in r.query for r in hub.records), "page_size=3 must paginate the tree"


def test_hffs_streams_a_tar_with_ranges(hub, repos):
    shard = "data/train/hoho25k-train-00000.tar"
    local = (repos["base"] / "script" / shard).read_bytes()
    hub.clear()
    out, _ = drive(hub, f"""
        import json, tarfile
        from huggingface_hub import HfFileSystem
        fs = HfFileSystem()
        with fs.open("datasets/{SCRIPT}@main/{shard}", "rb") as f:
            names = [m.name for m in tarfile.open(fileobj=f, mode="r|")]
        with fs.open("datasets/{SCRIPT}@main/{shard}", "rb") as f:
            f.seek(1000)
            chunk = f.read(37)
        print(json.dumps({{"names": names, "chunk": chunk.hex(),
                          "ls": fs.ls("datasets/{SCRIPT}@main/data", detail=False)}}))
    """)
    with tarfile.open(fileobj=io.BytesIO(local)) as tar:
        assert out["names"] == tar.getnames()
    key = out["names"][0].partition(".")[0]
    assert f"{key}.colmap_binary" in out["names"] and f"{key}.json" in out["names"]
    assert bytes.fromhex(out["chunk"]) == local[1000:1037]
    assert out["ls"] == [f"datasets/{SCRIPT}@main/data/train", f"datasets/{SCRIPT}@main/data/validation"]
    assert any(r.status == 206 and r.server == "cdn" for r in hub.records)


def test_snapshot_download_fetches_only_the_pattern_once(hub, repos, tmp_path):
    code = f"""
        import json, os
        from huggingface_hub import snapshot_download
        p = snapshot_download({SCRIPT!r}, repo_type="dataset", allow_patterns=["data/validation/*"],
                              local_dir={str(tmp_path / "dl")!r})
        print(json.dumps(sorted(os.path.relpath(os.path.join(d, f), p)
                                for d, _, fs in os.walk(p) if ".cache" not in d for f in fs)))
    """
    hub.clear()
    files, _ = drive(hub, code)
    assert files == ["data/validation/hoho25k-validation-00000.tar"]
    assert hub.fetched(SCRIPT) == files
    assert (tmp_path / "dl" / files[0]).read_bytes() == (repos["base"] / "script" / files[0]).read_bytes()
    hub.clear()
    again, _ = drive(hub, code)
    assert again == files and hub.fetched() == []


def test_streaming_parquet_load_yields_the_split_with_the_cards_features(hub, rows):
    hub.clear()
    out, _ = drive(hub, f"""
        import hashlib, json
        import datasets
        ds = datasets.load_dataset({PARQUET!r}, split="validation", streaming=True)
        got = list(ds)
        print(json.dumps({{
            "splits": datasets.get_dataset_split_names({PARQUET!r}),
            "features": ds.features.to_dict(),
            "ids": [r["order_id"] for r in got],
            "colmap": [hashlib.sha256(r["colmap_binary"]).hexdigest() for r in got],
            "depth": [[im.mode, list(im.size)] for im in got[0]["depth"]],
            "K0": got[0]["K"][0],
        }}))
    """)
    assert out["splits"] == ["train", "validation"]
    assert out["features"] == parquet_features("2025").to_dict()
    assert out["ids"] == [r["order_id"] for r in rows[2:]]
    assert out["colmap"] == [hashlib.sha256(r["colmap_binary"]).hexdigest() for r in rows[2:]]
    assert out["depth"] == [["I;16", list(SIZE)]] * len(rows[2]["depth"])
    assert out["K0"] == rows[2]["K"][0].tolist()  # float32 round trip
    assert set(hub.fetched(PARQUET)) == {"README.md", "data/validation-00000-of-00001.parquet"}
    assert hub.escaped == []  # nothing left the machine (the dataset viewer is answered 404)


def test_script_repo_fails_as_the_real_hub_does(hub):
    out, _ = drive(hub, f"""
        import json
        import datasets
        try:
            datasets.load_dataset({SCRIPT!r}, streaming=True)
            print(json.dumps(None))
        except Exception as e:
            print(json.dumps([type(e).__name__, str(e)]))
    """)
    assert out == ["RuntimeError", "Dataset scripts are no longer supported, but found hoho25k.py"]


GATED_DRIVER = f"""
    import json
    import datasets
    from huggingface_hub import HfApi, hf_hub_download
    def attempt(f):
        try:
            f()
            return "ok"
        except Exception as e:
            return [type(e).__name__, getattr(getattr(e, "response", None), "status_code", None), str(e)]
    print(json.dumps({{
        "tar": attempt(lambda: hf_hub_download({GATED!r}, "data/train/hoho25k_gated-train-00000.tar",
                                               repo_type="dataset")),
        "card": attempt(lambda: hf_hub_download({GATED!r}, "README.md", repo_type="dataset")),
        "files": attempt(lambda: HfApi().list_repo_files({GATED!r}, repo_type="dataset")),
        "private": attempt(lambda: HfApi().list_repo_files({PRIVATE!r}, repo_type="dataset")),
        "missing": attempt(lambda: HfApi().dataset_info("usm3d/no_such_repo")),
        "datasets": attempt(lambda: datasets.load_dataset({GATED!r}, streaming=True)),
    }}))
"""


def test_gated_and_private_repos(hub):
    hub.clear()
    anon, err = drive(hub, GATED_DRIVER)
    assert anon["tar"][:2] == ["GatedRepoError", 401] and "authenticated" in anon["tar"][2]
    assert anon["card"] == "ok" and anon["files"] == "ok"  # the card and the file list stay public
    assert anon["private"][:2] == ["RepositoryNotFoundError", 401]
    assert anon["missing"][:2] == ["RepositoryNotFoundError", 401]
    assert anon["datasets"][0] == "DatasetNotFoundError" and "gated" in anon["datasets"][2]
    assert not any(r.had_auth for r in hub.records)

    other, _ = drive(hub, GATED_DRIVER, token="hf_someone_else")
    assert other["tar"][:2] == ["GatedRepoError", 403]
    assert f"huggingface.co/datasets/{GATED}" in other["tar"][2]
    assert other["private"][:2] == ["RepositoryNotFoundError", 404]
    assert other["missing"][:2] == ["RepositoryNotFoundError", 404]

    hub.clear()
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(GATED_DRIVER)], env=hub.env(TOKEN),
                          cwd=hub.root, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-4000:]
    ok = json.loads(proc.stdout.strip().splitlines()[-1])
    assert ok["tar"] == ok["card"] == ok["files"] == ok["private"] == "ok"
    assert ok["datasets"][:1] == ["RuntimeError"]  # with access: the script failure, as for a public repo
    assert "data/train/hoho25k_gated-train-00000.tar" in hub.fetched(GATED)
    assert all(r.had_auth for r in hub.records if r.server == "hub")
    assert TOKEN not in proc.stderr and TOKEN not in proc.stdout and TOKEN not in err
    assert all(TOKEN not in r.path + r.query for r in hub.records)


def test_script_repo_layout_2026(synth_row, tmp_path):
    row = synth_row(7, "2026", SIZE)
    files = make_script_repo(tmp_path, {"validation": [row]}, name="hoho22k_2026_trainval")
    shard = "data/validation/hoho22k_2026_trainval-validation-00000.tar"
    assert files == ["README.md", shard, "hoho22k_2026_trainval.py"]
    from PIL import Image

    with tarfile.open(tmp_path / shard) as tar:
        members = {m.name: tar.extractfile(m).read() for m in tar.getmembers()}
    key = row["order_id"]
    n = len(row["image_ids"])
    assert set(members) == {f"{key}.json", f"{key}.colmap"} | {
        f"{key}.{mod}.{i}.png" for mod in ("gestalt", "ade", "depth") for i in range(n)}
    assert members[f"{key}.colmap"] == row["colmap"]
    meta = json.loads(members[f"{key}.json"])
    assert meta["pose_only_in_colmap"] == list(row["pose_only_in_colmap"]) and "gestalt" not in meta
    depth = Image.open(io.BytesIO(members[f"{key}.depth.0.png"]))
    assert depth.mode == "I;16" and depth.tobytes() == row["depth"][0].tobytes()
    assert set(row_to_webdataset(row)) == {m.partition(".")[2] for m in members}
    assert "extra_gated_prompt:" in (tmp_path / "README.md").read_text()
    script = (tmp_path / "hoho22k_2026_trainval.py").read_text()
    compile(script, "hoho22k_2026_trainval.py", "exec")  # a plausible script (never run)
    assert "GeneratorBasedBuilder" in script and '"colmap": datasets.Value("binary")' in script
