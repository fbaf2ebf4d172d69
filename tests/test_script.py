"""script.py end to end, in subprocesses: local --data runs, the competition mode, the method choice."""
from __future__ import annotations

import copy
import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from rowfactory import corrupt_zip, tiny_row
from s23dr.data import write_shards
from standin_methods import REPO, RUNNER, SCRIPT

COLUMNS = ["order_id", "wf_vertices", "wf_edges", "wf_classifications"]


@functools.lru_cache(maxsize=None)
def _row(seed: int) -> dict:
    return tiny_row("2025" if seed % 2 == 0 else "2026", seed=seed, n_views=2, size=(48, 36), n_points=120)


def rows(seeds, corrupt=()) -> list[dict]:
    out = []
    for s in seeds:
        row = copy.copy(_row(s))
        if s in corrupt:
            key = "colmap_binary" if "colmap_binary" in row else "colmap"
            row[key] = corrupt_zip(row[key])
        out.append(row)
    return out


def run_script(*args: str, cwd: Path, env: dict | None = None, standins: bool = True) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-c", RUNNER, *args] if standins else [sys.executable, str(SCRIPT), *args]
    full_env = {**os.environ, "S23DR_CACHE": str(cwd / "cache"), "HF_HUB_OFFLINE": "1", **(env or {})}
    return subprocess.run(cmd, cwd=cwd, env=full_env, capture_output=True, text=True, timeout=120)


def test_help_is_fast():
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "--time-limit" in proc.stdout
    assert time.monotonic() - t0 < 5


def test_local_run_one_row_per_sample_in_order_and_a_corrupt_row(tmp_path):
    data = rows(range(4), corrupt=(2,))
    write_shards(data, tmp_path / "shards", shard_size=3)
    out = tmp_path / "out" / "sub.parquet"
    proc = run_script("--data", str(tmp_path / "shards"), "--method", "standin-gt", "--fallback", "none",
                      "--workers", "2", "--output", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    table = pq.read_table(out)
    assert table.column_names == COLUMNS
    got = table.to_pylist()
    assert [r["order_id"] for r in got] == [r["order_id"] for r in data]
    assert got[2]["wf_vertices"] == [[0.0, 0.0, 0.0]] * 2 and got[2]["wf_edges"] == [[0, 1]]
    assert got[0]["wf_edges"] == data[0]["wf_edges"]
    assert "tiny2025_0002" in proc.stderr and "COLMAP" in proc.stderr  # the logged reason
    # the score table: 3 perfect scenes and one empty -> mean HSS 0.75
    line = next(l for l in proc.stdout.splitlines() if l.startswith("standin-gt"))
    assert line.split()[1:3] == ["4", "0.7500"]


@pytest.mark.slow
def test_readme_first_command_twice(tmp_path):
    """``python script.py`` (the README's first command) on a fresh cache, then again: the demo
    set is made once, each run predicts and scores its 8 scenes, and the submission lands beside
    the set, not in it (where the next run read it as 8 more, unreadable, rows)."""
    env = {**os.environ, "S23DR_CACHE": str(tmp_path / "cache")}
    shipped = json.loads((SCRIPT.parent / "weights" / "entry.json").read_text())["method"]  # the entry it runs
    for attempt in range(2):
        proc = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, timeout=600,
                              cwd=tmp_path, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        line = next(l for l in proc.stdout.splitlines() if l.split() and l.split()[0] == shipped)
        assert line.split()[1] == "8", proc.stdout
        assert "could not be read" not in proc.stderr
    (folder,) = [p for p in (tmp_path / "cache").iterdir() if p.is_dir()]
    assert sorted(p.name for p in folder.iterdir()) == ["DONE", "shard-00000.tar", "shard-00001.tar"]
    assert pq.read_table(folder.with_name(f"{folder.name}-submission.parquet")).num_rows == 8


def test_competition_mode_reads_public_then_private_and_writes_every_filename(tmp_path):
    data_dir = tmp_path / "data"
    public, private = rows([0, 1]), rows([2, 3, 4])
    write_shards(private, data_dir / "data" / "private", shard_size=2, prefix="test")
    write_shards(public, data_dir / "data" / "public", shard_size=2, prefix="test")
    (data_dir / "loader.py").write_text("# the 2026 repo's loader, ignored\n")
    work = tmp_path / "work"
    work.mkdir()
    out_dir = tmp_path / "model"
    (work / "params.json").write_text(json.dumps({
        "competition_id": "usm3d/S23DR", "competition_type": "script", "dataset": "usm3d/test-data",
        "output_path": str(out_dir), "time_limit": 600, "token": "hf_secret_should_not_be_logged",
        "submission_filenames": ["submission.parquet", "submission.json"],
    }))
    proc = run_script("--method", "standin-shifted", "--workers", "2", cwd=work,
                      env={"S23DR_COMPETITION_DATA": str(data_dir)})
    assert proc.returncode == 0, proc.stderr
    want = [r["order_id"] for r in public + private]
    table = pq.read_table(out_dir / "submission.parquet")
    assert table.column_names == COLUMNS and table.column("order_id").to_pylist() == want
    js = json.loads((out_dir / "submission.json").read_text())
    assert [r["order_id"] for r in js] == want
    assert "hf_secret" not in proc.stderr
    assert sorted(p.name for p in out_dir.iterdir()) == ["submission.json", "submission.parquet"]  # no temporary


def test_competition_mode_without_data_fails_clearly(tmp_path):
    (tmp_path / "params.json").write_text(json.dumps({"dataset": "nobody/nothing", "output_path": str(tmp_path)}))
    proc = run_script(cwd=tmp_path, env={"S23DR_COMPETITION_DATA": str(tmp_path / "missing")})
    assert proc.returncode == 1
    assert "could not download the test dataset nobody/nothing" in proc.stderr


def _script():
    sys.path.insert(0, str(REPO))
    import script

    return script


def test_real_baseline_end_to_end_in_process(tmp_path, capsys):
    from s23dr.methods import available

    if "baseline" not in available():
        pytest.skip("the baseline method is not registered yet")
    write_shards(rows([0, 1]), tmp_path / "shards")
    out = tmp_path / "s.parquet"
    assert _script().main(["--data", str(tmp_path / "shards"), "--method", "baseline", "--workers", "1",
                           "--output", str(out)]) == 0
    assert pq.read_table(out).column("order_id").to_pylist() == ["tiny2025_0000", "tiny2026_0001"]
    assert capsys.readouterr().out.splitlines()[1].startswith("baseline")


def test_unknown_methods_stop_a_local_run_but_not_the_competition():
    script = _script()
    plan = script.Plan("local", "x", (Path("s.parquet"),), "nope", "baseline", 1, None, None)
    with pytest.raises(SystemExit) as exc:
        script.check_methods(plan)
    assert exc.value.code == 2
    fixed = script.check_methods(script.Plan(**{**plan.__dict__, "mode": "competition"}))
    assert (fixed.method, fixed.fallback) == ("baseline", None)


def test_default_method_follows_the_weights(tmp_path, monkeypatch):
    script = _script()
    assert script.default_method(tmp_path) == "baseline"
    (tmp_path / "baseline_tuned.json").write_text("{}")
    assert script.default_method(tmp_path) == "baseline-tuned"
    from s23dr.entry import EDGE_NET, VERTEX_NET, net_files

    for path in net_files(tmp_path, VERTEX_NET) + net_files(tmp_path, EDGE_NET):
        path.write_bytes(b"")
    monkeypatch.setattr("s23dr.methods.available", lambda: ["baseline", "pointnet"])
    monkeypatch.setitem(sys.modules, "s23dr.pointnet.predict", None)
    assert script.default_method(tmp_path) == "pointnet"
    monkeypatch.setattr("s23dr.methods.available", lambda: ["baseline"])
    assert script.default_method(tmp_path) == "baseline-tuned"
    # the shipped choice in entry.json wins while what it names is there
    monkeypatch.setattr("s23dr.methods.available", lambda: ["baseline", "pointnet"])
    (tmp_path / "entry.json").write_text('{"method": "baseline-tuned"}')
    assert script.default_method(tmp_path) == "baseline-tuned"
    (tmp_path / "baseline_tuned.json").unlink()
    assert script.default_method(tmp_path) == "pointnet"
    # pointnet-tuned needs its thresholds file, else the paper's thresholds
    (tmp_path / "entry.json").write_text('{"method": "pointnet-tuned"}')
    assert script.default_method(tmp_path) == "pointnet"
    (tmp_path / "pointnet_tuned.json").write_text('{"vertex_threshold": 0.5, "edge_threshold": 0.5}')
    # ... and its sparse-scene fallback's baseline_tuned.json, which a sparse scene would ask for mid-run
    assert script.default_method(tmp_path) == "pointnet"
    (tmp_path / "baseline_tuned.json").write_text("{}")
    assert script.default_method(tmp_path) == "pointnet-tuned"


def test_shipped_default_is_a_registered_method():
    from s23dr.methods import available

    assert _script().default_method() in available()


def _corrupt_member(shard: Path, member: str) -> None:
    """Rewrite ``shard`` in place with ``member``'s bytes replaced by garbage."""
    import io
    import tarfile

    with tarfile.open(shard) as tar:
        items = [(i.name, tar.extractfile(i).read()) for i in tar.getmembers()]
    assert member in dict(items)
    with tarfile.open(shard, "w", format=tarfile.USTAR_FORMAT) as tar:
        for name, blob in items:
            blob = b"garbage" if name == member else blob
            info = tarfile.TarInfo(name)
            info.size = len(blob)
            tar.addfile(info, io.BytesIO(blob))


def test_a_sample_that_cannot_be_decoded_gets_the_empty_solution_and_the_run_goes_on(tmp_path):
    data = rows(range(4))
    paths = write_shards(data, tmp_path / "shards", shard_size=2)
    bad = data[1]["order_id"]
    _corrupt_member(paths[0], f"{bad}.depth.01.png")
    out = tmp_path / "sub.parquet"
    proc = run_script("--data", str(tmp_path / "shards"), "--method", "standin-gt", "--fallback", "none",
                      "--workers", "2", "--output", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    got = pq.read_table(out).to_pylist()
    assert [r["order_id"] for r in got] == [r["order_id"] for r in data]  # every sample, in order
    assert got[1]["wf_edges"] == [[0, 1]] and got[1]["wf_vertices"] == [[0.0, 0.0, 0.0]] * 2
    assert got[2]["wf_edges"] == data[2]["wf_edges"]  # the samples after it are predicted
    assert f"cannot decode member {bad}.depth.01.png" in proc.stderr
    assert "data stopped early" not in proc.stderr
    assert "4 samples in" in proc.stderr  # counted from the tar headers
    line = next(l for l in proc.stdout.splitlines() if l.startswith("standin-gt"))
    assert line.split()[1:3] == ["4", "0.7500"]  # its GT survived: it scores 0, not skipped


def test_count_samples_is_the_data_layer_count(tmp_path, monkeypatch):
    from s23dr import data as data_mod

    write_shards(rows(range(3)), tmp_path / "shards", shard_size=2)
    script = _script()
    assert script.count_samples(str(tmp_path / "shards")) == data_mod.count(tmp_path / "shards") == 3
    assert script.count_samples("owner/some-hub-dataset") is None
    calls = []
    monkeypatch.setattr(data_mod, "count", lambda source, split=None: calls.append(source) or 7)
    assert script.count_samples(str(tmp_path / "shards")) == 7 and calls  # no copy of its own
