"""The stand-in hub (``tests/hubstandin.py``) is faithful: the real clients work against it.

Every check runs ``huggingface_hub`` / ``datasets`` in a subprocess whose environment is
``hub.env()`` (``HF_ENDPOINT`` read at import), with small ``python -c`` drivers printing JSON:
reads of dataset and model repos, and pushes (``create_repo`` + ``upload_file`` + ``upload_folder``,
as ``python -m s23dr.submit push`` makes them) read back with ``snapshot_download``. A few payloads
no client sends (an LFS pointer to nothing, an ungranted upload) go raw through ``http.client``.
"""
from __future__ import annotations

import base64
import hashlib
import io
import json
import subprocess
import sys
import tarfile
import textwrap
from urllib.parse import urlsplit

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


def drive(hub: StandinHub, code: str, token: str | None = None, args: tuple[str, ...] = (), **env_kw
          ) -> tuple[object, str]:
    """Run ``code`` (with ``args``) in a fresh interpreter with ``hub.env(token)``; returns (its last JSON
    line, stderr)."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], env=hub.env(token, **env_kw),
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
        "HF_HUB_OFFLINE", "HF_UPDATE_DOWNLOAD_COUNTS", "HF_HUB_DISABLE_XET"}
    assert env["HF_HUB_DISABLE_XET"] == "1" and "HF_HUB_DISABLE_XET" not in hub.env(base=base, xet=True)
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


# ----------------------------------------------------------------------------- pushing (model repos)

PUSHED, OTHER = "standin-user/s23dr-entry", "hf_someone_else"
ATTRS = "*.whl filter=lfs diff=lfs merge=lfs -text\n*.safetensors filter=lfs diff=lfs merge=lfs -text\n"
#: a client driver's helper: ``["ok", f()]``, or the error's type, HTTP status and message
ATTEMPT = """
    def attempt(f):
        try:
            return ["ok", f()]
        except Exception as e:
            return [type(e).__name__, getattr(getattr(e, "response", None), "status_code", None), str(e)]
"""
PUSH_DRIVER = """
    import json, sys
    from huggingface_hub import HfApi
    repo, folder, private = sys.argv[1], sys.argv[2], sys.argv[3] == "private"
    api = HfApi()
""" + ATTEMPT + """
    out = {"create": attempt(lambda: str(api.create_repo(repo, repo_type="model", private=private, exist_ok=True)))}
    out["attrs"] = attempt(lambda: api.upload_file(path_or_fileobj=folder + "/.gitattributes",
                                                   path_in_repo=".gitattributes", repo_id=repo, repo_type="model").oid)
    out["folder"] = attempt(lambda: api.upload_folder(folder_path=folder, repo_id=repo, repo_type="model",
                                                      commit_message="Submission").oid)
    out["again"] = attempt(lambda: str(api.create_repo(repo, repo_type="model", private=private, exist_ok=True)))
    print(json.dumps(out))
"""


def push(hub: StandinHub, repo: str, folder, token: str | None = TOKEN, private: bool = True,
         **env_kw) -> tuple[dict, subprocess.CompletedProcess]:
    """``create_repo`` + ``upload_file(.gitattributes)`` + ``upload_folder``, as ``s23dr.submit push`` does."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(PUSH_DRIVER), repo, str(folder),
                           "private" if private else "public"], env=hub.env(token, **env_kw), cwd=hub.root,
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc


def entry_folder(base) -> dict[str, bytes]:
    """A submission-like folder: text files, a small wheel and safetensors, a file over 10 MiB."""
    import random
    import zipfile

    import numpy as np
    from safetensors.numpy import save

    wheel = io.BytesIO()
    with zipfile.ZipFile(wheel, "w") as zf:
        zf.writestr("s23dr_entry/__init__.py", "VERSION = '0.1'\n")
        zf.writestr("s23dr_entry-0.1.dist-info/METADATA", "Metadata-Version: 2.1\nName: s23dr-entry\nVersion: 0.1\n")
    files = {
        ".gitattributes": ATTRS.encode(),
        "README.md": b"---\nlicense: apache-2.0\ntags:\n- s23dr\n---\n# An S23DR entry\n",
        "script.py": b"print('hello')\n",
        "config/model.json": b'{"layers": 2}\n',
        "packages/s23dr_entry-0.1-py3-none-any.whl": wheel.getvalue(),
        "weights/model.safetensors": save({"w": np.arange(12, dtype=np.float32)}),
        "weights/shards.dat": random.Random(0).randbytes(10 * 1024 * 1024 + 17),  # no pattern: LFS by size
    }
    for rel, data in files.items():
        (base / rel).parent.mkdir(parents=True, exist_ok=True)
        (base / rel).write_bytes(data)
    return files


def tree_of(folder) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and ".cache" not in p.relative_to(folder).parts}


@pytest.fixture(scope="module")
def pushed(hub, tmp_path_factory):
    folder = tmp_path_factory.mktemp("entry")
    files = entry_folder(folder)
    hub.clear()
    out, proc = push(hub, PUSHED, folder)
    return {"out": out, "proc": proc, "files": files, "folder": folder, "records": hub.records}


def test_push_creates_a_private_model_repo_lfs_by_gitattributes_and_size(hub, pushed):
    out, records = pushed["out"], pushed["records"]
    assert out["create"] == ["ok", f"{hub.url}/{PUSHED}"] and out["again"] == out["create"]  # 409 -> exist_ok
    assert out["attrs"][0] == out["folder"][0] == "ok", out
    assert hub.lfs_paths(PUSHED) == ["packages/s23dr_entry-0.1-py3-none-any.whl", "weights/model.safetensors",
                                     "weights/shards.dat"]
    assert hub.regular_paths(PUSHED) == [".gitattributes", "README.md", "config/model.json", "script.py"]
    commits = hub.commits(PUSHED)
    assert [c["summary"] for c in commits] == ["Submission", "Upload .gitattributes with huggingface_hub",
                                               "initial commit"]
    assert commits[0]["oid"] == out["folder"][1] and commits[1]["oid"] == out["attrs"][1]
    assert [c["parent"] for c in commits] == [commits[1]["oid"], commits[2]["oid"], None]
    assert commits[1]["modified"] == [".gitattributes"]  # the Hub's initial one, replaced
    assert commits[0]["added"] == sorted(set(pushed["files"]) - {".gitattributes"})  # unchanged: not re-sent
    routes = [r.route for r in records]
    assert {"api.create", "api.validate-yaml", "api.preupload", "lfs.batch", "lfs.verify", "cdn.upload",
            "api.commit"} <= set(routes) and None not in routes  # every request was served
    puts = [r for r in records if r.route == "cdn.upload"]
    assert len(puts) == 3 and all(r.server == "cdn" and not r.had_auth and r.status == 200 for r in puts)
    assert sorted(r.path.rpartition("/")[2] for r in puts) == sorted(
        hashlib.sha256(pushed["files"][p]).hexdigest() for p in hub.lfs_paths(PUSHED))
    assert [r.status for r in records if r.route == "api.create"] == [200, 409]
    text = pushed["proc"].stdout + pushed["proc"].stderr
    assert TOKEN not in text and all(TOKEN not in r.path + r.query for r in records)
    assert not any(TOKEN.encode() in p.read_bytes() for p in hub.root.rglob("*") if p.is_file()
                   and "hf_home" not in p.parts)


def test_snapshot_download_of_the_pushed_repo_is_byte_identical(hub, pushed, tmp_path):
    hub.clear()
    out, _ = drive(hub, f"""
        import json
        from huggingface_hub import HfApi, snapshot_download
        path = snapshot_download({PUSHED!r}, repo_type="model", local_dir={str(tmp_path / "dl")!r})
        info = HfApi().model_info({PUSHED!r}, files_metadata=True)
        print(json.dumps({{"path": path, "sha": info.sha, "private": info.private,
                          "lfs": sorted(s.rfilename for s in info.siblings if s.lfs)}}))
    """, token=TOKEN)
    assert tree_of(tmp_path / "dl") == pushed["files"]
    assert out["sha"] == hub.commits(PUSHED)[0]["oid"] and out["private"] is True
    assert out["lfs"] == hub.lfs_paths(PUSHED)
    assert sorted(hub.fetched(PUSHED)) == sorted(pushed["files"])
    cdn = {r.file for r in hub.records if r.server == "cdn" and r.file}
    assert cdn == set(hub.lfs_paths(PUSHED))  # LFS content came from the CDN, the rest from resolve
    assert not any(r.path.startswith("/models/") for r in hub.records)  # model URLs have no prefix
    assert hub.unserved == []


def test_pushed_private_repo_reads_and_writes_as_the_hub_does(hub, pushed):
    code = f"""
        import json, sys
        from huggingface_hub import HfApi, hf_hub_download
        def attempt(f):
            try:
                f()
                return "ok"
            except Exception as e:
                return [type(e).__name__, getattr(getattr(e, "response", None), "status_code", None), str(e)]
        api = HfApi()
        out = {{"info": attempt(lambda: api.model_info({PUSHED!r})),
               "file": attempt(lambda: hf_hub_download({PUSHED!r}, "weights/model.safetensors"))}}
        if "write" in sys.argv:
            out["upload"] = attempt(lambda: api.upload_file(path_or_fileobj=b"x", path_in_repo="x.txt",
                                                            repo_id={PUSHED!r}))
        print(json.dumps(out))
    """
    before = hub.commits(PUSHED)
    anon, _ = drive(hub, code, args=("write",))
    assert anon["info"][:2] == anon["file"][:2] == anon["upload"][:2] == ["RepositoryNotFoundError", 401]
    other, _ = drive(hub, code, token=OTHER, args=("write",))
    assert other["info"][:2] == other["file"][:2] == other["upload"][:2] == ["RepositoryNotFoundError", 404]
    assert hub.commits(PUSHED) == before  # nothing written
    mine, _ = drive(hub, code, token=TOKEN)  # the owner reads it (and wrote it: see the push)
    assert mine == {"info": "ok", "file": "ok"}


def test_second_push_adds_a_commit_on_the_first_and_keeps_its_files(hub, tmp_path):
    repo = "standin-user/two-pushes"
    folder = tmp_path / "entry"
    (folder / "weights").mkdir(parents=True)
    (folder / ".gitattributes").write_text(ATTRS)
    (folder / "README.md").write_text("---\nlicense: mit\n---\n")
    (folder / "old.txt").write_text("first push only\n")
    (folder / "weights" / "a.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")
    first, _ = push(hub, repo, folder, private=False)
    assert first["folder"][0] == "ok", first
    (folder / "old.txt").unlink()
    (folder / "weights" / "b.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      b")
    hub.clear()
    out, _ = drive(hub, f"""
        import json
        from huggingface_hub import HfApi
        api = HfApi()
        info = api.upload_folder(folder_path={str(folder)!r}, repo_id={repo!r}, commit_message="Second",
                                 delete_patterns=["*.txt"])
        print(json.dumps({{"oid": info.oid, "log": [c.commit_id for c in api.list_repo_commits({repo!r})],
                          "files": api.list_repo_files({repo!r}),
                          "files_at_first": api.list_repo_files({repo!r}, revision={first["folder"][1]!r})}}))
    """, token=TOKEN)
    commits = hub.commits(repo)
    second, one = commits[0], commits[1]
    assert second["oid"] == out["oid"] and second["parent"] == one["oid"] == first["folder"][1]
    assert second["added"] == ["weights/b.safetensors"] and second["deleted"] == ["old.txt"]
    assert second["modified"] == []
    assert out["log"] == [c["oid"] for c in commits]  # the client's commit log is the stand-in's
    assert out["files"] == [".gitattributes", "README.md", "weights/a.safetensors", "weights/b.safetensors"]
    assert "old.txt" in out["files_at_first"] and "weights/b.safetensors" not in out["files_at_first"]
    assert hub.lfs_paths(repo) == ["weights/a.safetensors", "weights/b.safetensors"]
    assert hub.lfs_paths(repo, one["oid"]) == ["weights/a.safetensors"]
    # the object already held is not uploaded again: one PUT, for b
    assert [r.path.rpartition("/")[2] for r in hub.records if r.route == "cdn.upload"] == [
        hashlib.sha256((folder / "weights" / "b.safetensors").read_bytes()).hexdigest()]


def test_push_without_a_token_fails_401_with_the_clients_error(hub, tmp_path):
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / ".gitattributes").write_text(ATTRS)
    hub.clear()
    out, _ = push(hub, "standin-user/anonymous", tmp_path / "e", token=None)
    assert out["create"][:2] == ["HfHubHTTPError", 401] and "Invalid username or password" in out["create"][2]
    assert out["folder"][:2] == ["RepositoryNotFoundError", 401]
    with pytest.raises(KeyError):
        hub.commits("standin-user/anonymous")  # nothing was created
    assert not any(r.had_auth for r in hub.records)
    # a repo is its owner's: another token may not commit to a public one either
    hub.add_model("standin-user/public-entry", tmp_path / "e", token=TOKEN)
    other, _ = push(hub, "standin-user/public-entry", tmp_path / "e", token=OTHER, private=False)
    assert other["create"][0] == "ok"  # exist_ok: 409
    assert other["attrs"][:2] == ["HfHubHTTPError", 403] and "rights" in other["attrs"][2]


def test_xet_uploads_are_not_served(hub, tmp_path):
    """hf_xet installed: huggingface_hub uploads "lfs" files through Xet whatever the server says,
    so only HF_HUB_DISABLE_XET (set by env()) takes it to the LFS batch API; without it, the push
    stops at the unserved xet-write-token route, and says so."""
    pytest.importorskip("hf_xet")
    folder = tmp_path / "e"
    (folder / "w").mkdir(parents=True)
    (folder / ".gitattributes").write_text(ATTRS)
    (folder / "w" / "m.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")
    hub.clear()
    out, _ = push(hub, "standin-user/xet", folder, xet=True)
    assert out["attrs"][0] == "ok"  # a regular file needs no Xet
    assert out["folder"][0] != "ok" and "xet-write-token" in out["folder"][2]  # hf_xet's ConnectionError
    assert hub.unserved == [("GET", "/api/models/standin-user/xet/xet-write-token/main")]
    assert hub.lfs_paths("standin-user/xet") == []


def test_add_model_serves_a_prepared_folder(hub, tmp_path):
    folder = tmp_path / "m"
    entry_folder(folder)  # served as scanned: LFS by the stand-in's suffix list or by size
    sha = hub.add_model("owner/prepared", folder)["main"]
    hub.clear()
    out, _ = drive(hub, """
        import hashlib, json
        from huggingface_hub import HfApi, hf_hub_download
        api = HfApi()
        p = hf_hub_download("owner/prepared", "weights/model.safetensors")
        print(json.dumps({"sha": api.model_info("owner/prepared").sha,
                          "files": api.list_repo_files("owner/prepared"),
                          "st": hashlib.sha256(open(p, "rb").read()).hexdigest(),
                          "script": open(hf_hub_download("owner/prepared", "script.py")).read(),
                          "dataset": api.repo_exists("owner/prepared", repo_type="dataset")}))
    """)
    assert out["sha"] == sha and out["files"] == sorted(tree_of(folder))
    assert out["st"] == hashlib.sha256((folder / "weights/model.safetensors").read_bytes()).hexdigest()
    assert out["script"] == "print('hello')\n" and out["dataset"] is False
    assert ("GET", "/owner/prepared/resolve/main/script.py", False) in hub.requests
    assert hub.unserved == []


def _post(hub: StandinHub, path: str, body: bytes, token: str | None = TOKEN, method: str = "POST",
          base: str | None = None) -> tuple[int, bytes]:
    """A raw request (http.client: no proxy), for payloads no client would send."""
    import http.client

    url = urlsplit(base or hub.url)
    conn = http.client.HTTPConnection(url.hostname, url.port, timeout=30)
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    conn.request(method, path, body=body, headers={**headers, "Content-Type": "application/x-ndjson"})
    resp = conn.getresponse()
    out = resp.status, resp.read()
    conn.close()
    return out


def test_commit_rules_the_hub_enforces(hub, tmp_path):
    repo = "standin-user/rules"
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "a.txt").write_text("a\n")
    first = hub.add_model(repo, tmp_path / "r", token=TOKEN)["main"]
    out, _ = drive(hub, f"""
        import json
        from huggingface_hub import HfApi
        api = HfApi()
        {textwrap.indent(textwrap.dedent(ATTEMPT), "        ").strip()}
        print(json.dumps({{
            "missing": attempt(lambda: api.delete_file("nope.txt", {repo!r}).oid),
            "b": attempt(lambda: api.upload_file(path_or_fileobj=b"b", path_in_repo="b.txt", repo_id={repo!r}).oid),
            "stale": attempt(lambda: api.upload_file(path_or_fileobj=b"c", path_in_repo="c.txt", repo_id={repo!r},
                                                     parent_commit={first!r}).oid),
            "pr": attempt(lambda: api.upload_file(path_or_fileobj=b"d", path_in_repo="d.txt", repo_id={repo!r},
                                                  create_pr=True).oid),
        }}))
    """, token=TOKEN)
    assert out["missing"][:2] == ["RemoteEntryNotFoundError", 404]
    assert out["b"][0] == "ok" and hub.commits(repo)[0]["oid"] == out["b"][1]
    assert out["stale"][:2] == ["HfHubHTTPError", 412]
    assert out["pr"][:2] == ["HfHubHTTPError", 501]  # pull requests: not served
    assert hub.regular_paths(repo) == ["a.txt", "b.txt"]

    header = json.dumps({"key": "header", "value": {"summary": "raw"}}).encode() + b"\n"
    ghost = json.dumps({"key": "lfsFile", "value": {"path": "w.bin", "algo": "sha256", "oid": "0" * 64,
                                                    "size": 3}}).encode()
    status, body = _post(hub, f"/api/models/{repo}/commit/main", header + ghost)
    assert status == 400 and b"LFS pointer pointed to a file that does not exist" in body
    big = json.dumps({"key": "file", "value": {"path": "big.txt", "encoding": "base64", "content":
                                               base64.b64encode(b"x" * (10 * 1024 * 1024)).decode()}}).encode()
    status, body = _post(hub, f"/api/models/{repo}/commit/main", header + big)
    assert status == 400 and b"larger than 10 MiB" in body
    assert _post(hub, f"/api/models/{repo}/commit/main", header, token=None)[0] == 401
    assert _post(hub, f"/api/models/{repo}/commit/main", header, token=OTHER)[0] == 403
    status, _ = _post(hub, f"/lfs-upload/model/{repo}/{'0' * 64}", b"abc", method="PUT", base=hub.cdn_url)
    assert status == 403  # no upload without a grant from the batch API
    assert hub.regular_paths(repo) == ["a.txt", "b.txt"] and len(hub.commits(repo)) == 2
