"""Hub ids end to end, through the stand-in hub (``tests/hubstandin.py``): a loading-script repo
like ``usm3d/hoho25k`` and a plain parquet repo, read by ``script.py``, ``s23dr.evaluate`` and
``python -m s23dr.data`` in subprocesses whose ``HF_ENDPOINT`` is the stand-in."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from hubstandin import StandinHub, make_parquet_repo, make_script_repo

REPO = Path(__file__).resolve().parents[1]
TOKEN = "hf_standinSECRETtoken0123456789"
SIZE = (64, 48)
SCRIPT, GATED, PARQUET, PRIVATE = "usm3d/hoho25k", "usm3d/hoho25k_gated", "owner/hoho-parquet", "owner/private"


@pytest.fixture(scope="module")
def rows(synth_row):
    return [synth_row(seed, "2025", SIZE) for seed in range(5)]


@pytest.fixture(scope="module")
def hub(tmp_path_factory, rows):
    base = tmp_path_factory.mktemp("repos")
    make_script_repo(base / "script", {"train": rows[:2], "validation": rows[2:]})
    make_script_repo(base / "script_v1", {"train": rows[4:]})
    make_script_repo(base / "gated", {"train": rows[:1]}, name="hoho25k_gated")
    make_parquet_repo(base / "parquet", {"train": rows[:2], "validation": rows[2:]})
    with StandinHub(tmp_path_factory.mktemp("hub")) as h:
        h.add_dataset(SCRIPT, base / "script", revisions={"v1.0": base / "script_v1"})
        h.add_dataset(GATED, base / "gated", gated=True, token=TOKEN)
        h.add_dataset(PARQUET, base / "parquet")
        h.add_dataset(PRIVATE, base / "parquet", private=True, token=TOKEN)
        yield h


def run(hub: StandinHub, args: list[str], cwd: Path, token: str | None = None) -> subprocess.CompletedProcess:
    env = hub.env(token) | {"PYTHONPATH": str(REPO)}  # python -m s23dr... from any folder
    proc = subprocess.run([sys.executable, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert "Traceback" not in proc.stderr, proc.stderr[-4000:]
    return proc


def ids_of(path: Path) -> list[str]:
    return [r["order_id"] for r in pq.read_table(path, columns=["order_id"]).to_pylist()]


def entry(split: str | None, repo: str, out: Path, *extra: str) -> list[str]:
    cmd = [str(REPO / "script.py"), "--data", repo, "--method", "baseline", "--workers", "1", "--output", str(out)]
    return cmd + (["--split", split] if split else []) + list(extra)


def test_script_repo_one_split_through_its_data_files(hub, rows, tmp_path):
    hub.clear()
    out = tmp_path / "sub.parquet"
    proc = run(hub, entry("validation", SCRIPT, out, "--trust-remote-code"), tmp_path)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert ids_of(out) == [r["order_id"] for r in rows[2:]]  # exactly the validation rows, in order
    assert "loading-script repo (hoho25k.py)" in proc.stderr and "--trust-remote-code ignored" in proc.stderr
    assert "first sample" in proc.stderr and "read: " in proc.stderr
    fetched = hub.fetched(SCRIPT)
    assert fetched and all(f.startswith("data/validation/") for f in fetched)  # train never read


def test_no_split_stops_with_the_list_of_splits(hub, tmp_path):
    for repo in (SCRIPT, PARQUET):
        proc = run(hub, entry(None, repo, tmp_path / "sub.parquet"), tmp_path)
        assert proc.returncode == 1
        assert f"{repo} has several splits (train, validation): choose one with --split NAME" in proc.stderr
        assert not (tmp_path / "sub.parquet").exists()
    for repo in (SCRIPT, PARQUET):
        proc = run(hub, ["-m", "s23dr.evaluate", "--data", repo, "--methods", "baseline"], tmp_path)
        assert proc.returncode == 2 and f"{repo} has several splits (train, validation)" in proc.stderr


def test_parquet_repo_through_datasets_and_evaluate(hub, rows, tmp_path):
    out = tmp_path / "sub.parquet"
    proc = run(hub, entry("val", PARQUET, out), tmp_path)  # "val" is the validation split
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert ids_of(out) == [r["order_id"] for r in rows[2:]]
    assert "through datasets.load_dataset(streaming=True)" in proc.stderr
    report = tmp_path / "eval.json"
    proc = run(hub, ["-m", "s23dr.evaluate", "--data", PARQUET, "--split", "validation", "--methods", "baseline",
                     "--workers", "1", "--json", str(report)], tmp_path)
    assert proc.returncode == 0, proc.stderr[-4000:]
    records = json.loads(report.read_text())["records"]
    assert sorted(r["order_id"] for r in records) == sorted(r["order_id"] for r in rows[2:])
    assert not any(r["failed"] for r in records)  # images read undecoded (ds.decode(False)), decoded per scene
    proc = run(hub, ["-m", "s23dr.evaluate", "--data", SCRIPT, "--split", "train", "--methods", "baseline",
                     "--workers", "1", "--json", str(report)], tmp_path)  # the loading-script repo
    assert proc.returncode == 0, proc.stderr[-4000:]
    records = json.loads(report.read_text())["records"]
    assert sorted(r["order_id"] for r in records) == sorted(r["order_id"] for r in rows[:2])


def test_revision_and_inspect_of_a_hub_id(hub, rows, tmp_path):
    proc = run(hub, ["-m", "s23dr.data", "inspect", SCRIPT, "--revision", "v1.0", "--n", "5"], tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.count("\nsample ") + proc.stdout.startswith("sample ") == 1  # v1.0 holds one row
    assert f"{rows[4]['order_id']}.colmap_binary " in proc.stdout and "-> colmap_binary" in proc.stdout
    assert "all 1 inspected samples map cleanly" in proc.stdout
    proc = run(hub, ["-m", "s23dr.data", "inspect", PARQUET, "--split", "train", "--n", "1"], tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "columns (" in proc.stdout and "Scene: OK" in proc.stdout
    proc = run(hub, ["-m", "s23dr.data", "inspect", SCRIPT, "--revision", "no-such-tag"], tmp_path)
    assert proc.returncode == 2 and "has no revision 'no-such-tag'" in proc.stderr


def test_gated_repo_message_and_tokens(hub, rows, tmp_path):
    page = f"https://huggingface.co/datasets/{GATED}"
    proc = run(hub, entry(None, GATED, tmp_path / "a.parquet"), tmp_path)
    assert proc.returncode == 1
    assert f"access to the gated dataset {GATED} was refused: accept its terms at {page}" in proc.stderr
    proc = run(hub, ["-m", "s23dr.data", "inspect", GATED], tmp_path, token=TOKEN)  # HF_TOKEN
    assert proc.returncode == 0 and TOKEN not in proc.stdout + proc.stderr
    # a private plain repo read through datasets: refused without the token, read with it
    proc = run(hub, ["-m", "s23dr.data", "inspect", PRIVATE, "--split", "train", "--n", "1"], tmp_path)
    assert proc.returncode == 2
    assert f"dataset {PRIVATE} was not found, or it is private and this token cannot read it" in proc.stderr
    assert f"https://huggingface.co/datasets/{PRIVATE}" in proc.stderr
    proc = run(hub, ["-m", "s23dr.data", "inspect", PRIVATE, "--split", "train", "--n", "1"], tmp_path, token=TOKEN)
    assert proc.returncode == 0 and TOKEN not in proc.stdout + proc.stderr
    # the competition: params.json's token, the test repo snapshot into an empty /tmp/data stand-in
    (tmp_path / "params.json").write_text(json.dumps({"dataset": GATED, "token": TOKEN, "time_limit": 600,
                                                      "output_path": str(tmp_path / "model")}))
    env = hub.env() | {"S23DR_COMPETITION_DATA": str(tmp_path / "data")}
    proc = subprocess.run([sys.executable, str(REPO / "script.py"), "--method", "baseline", "--workers", "1"],
                          env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert ids_of(tmp_path / "model" / "submission.parquet") == [rows[0]["order_id"]]
    assert TOKEN not in proc.stdout + proc.stderr


def test_download_one_split_then_read_it_locally(hub, rows, tmp_path):
    from s23dr import data

    out = tmp_path / "local"
    cmd = ["-m", "s23dr.data", "download", SCRIPT, "--split", "validation", "--out", str(out)]
    hub.clear()
    proc = run(hub, cmd, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = sorted(str(p.relative_to(out)) for p in out.rglob("*.tar"))
    assert got and all(g.startswith("data/validation/") for g in got)
    assert sorted(hub.fetched(SCRIPT)) == sorted(got + ["README.md"])
    hub.clear()
    assert run(hub, cmd, tmp_path).returncode == 0 and hub.fetched(SCRIPT) == []  # nothing fetched again
    assert [r["order_id"] for r in data.iter_rows(out)] == [r["order_id"] for r in rows[2:]]
