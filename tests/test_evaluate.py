"""The evaluator: per-method tables on a few scenes, and scoring a submission file."""
from __future__ import annotations

import copy
import functools
import json

import numpy as np
import pytest

import standin_methods  # noqa: F401  (registers the stand-in methods)
from rowfactory import tiny_row
from s23dr.evaluate import cli
from s23dr.evaluate import records
from s23dr.data import write_shards
from s23dr.metric import hss
from s23dr.run.runner import predict_rows
from s23dr.submission import SubmissionWriter


@functools.lru_cache(maxsize=None)
def _row(seed: int) -> dict:
    return tiny_row("2025" if seed % 2 == 0 else "2026", seed=seed, n_views=2, size=(48, 36), n_points=120)


def rows(n: int) -> list[dict]:
    return [copy.copy(_row(k)) for k in range(n)]


def test_table_per_method_on_three_scenes():
    report = records.evaluate_methods(rows(3), ["standin-gt", "standin-shifted"], workers=2, progress=False)
    recs = report["records"]
    assert len(recs) == 6 and {r["method"] for r in recs} == {"standin-gt", "standin-shifted"}
    assert set(recs[0]) >= {"method", "order_id", "hss", "f1", "iou", "seconds", "used", "reason", "failed"}
    assert recs[0]["n_vertices"] == 6  # an extra metric the method returned
    gt, shifted = report["summary"]["standin-gt"], report["summary"]["standin-shifted"]
    assert gt["n"] == 3 and gt["hss"] == pytest.approx(1.0, abs=1e-6) and gt["q5"] == pytest.approx(1.0, abs=1e-6)
    assert 0 < shifted["hss"] < 1 and shifted["f1"] == 1.0  # 0.3 m is inside the vertex threshold
    for key in ("q5", "q25", "q50", "q75", "q95", "sec_median", "sec_mean", "n_failed"):
        assert key in gt
    table = records.format_table(report["summary"])
    assert "standin-shifted" in table and "q95" in table and "1.0000" in table


def test_submission_scoring_matches_direct_scoring_and_counts_missing(tmp_path):
    data = rows(3)
    path = tmp_path / "submission.parquet"
    direct = {}
    with SubmissionWriter(path) as writer:
        def keep(r):
            if r.index != 1:  # scene 1 is left out of the file
                writer.write_wireframe(r.order_id, r.wireframe)
            direct[r.order_id] = r.wireframe
        predict_rows(data, "standin-shifted", fallback=None, on_result=keep, progress=False)
    out = records.score_submission(data, path, workers=1)
    recs = {r["order_id"]: r for r in out["records"]}
    for k, row in enumerate(data):
        oid = row["order_id"]
        want = 0.0 if k == 1 else hss(direct[oid].vertices, direct[oid].edges, row["wf_vertices"], row["wf_edges"]).hss
        assert recs[oid]["hss"] == pytest.approx(want, abs=1e-12)
    summary = out["summary"]["submission:submission.parquet"]
    assert out["missing"] == [data[1]["order_id"]] and summary["n_missing"] == 1 and summary["n"] == 3
    assert summary["hss"] == pytest.approx(np.mean([r["hss"] for r in out["records"]]))


def test_command_line_writes_json_and_figures(tmp_path, capsys):
    write_shards(rows(3), tmp_path / "shards")
    figs = tmp_path / "figs"
    code = cli.main(["--data", str(tmp_path / "shards"), "--methods", "standin-gt,standin-shifted",
                          "--workers", "1", "--limit", "2", "--json", str(tmp_path / "r.json"),
                          "--figures", str(figs), "--draw", "2"])
    assert code == 0
    out = capsys.readouterr().out
    assert "standin-gt" in out and "standin-shifted" in out
    report = json.loads((tmp_path / "r.json").read_text())
    assert len(report["records"]) == 4 and set(report["summary"]) == {"standin-gt", "standin-shifted"}
    assert (figs / "hss_hist.png").stat().st_size > 0
    assert len(list(figs.glob("scene_*.png"))) == 4  # 2 scenes x 2 methods


def test_parts_of_the_rows_score_disjointly_and_merge_to_the_whole(tmp_path, capsys):
    """--num-shards/--shard-index (or RANK/WORLD_SIZE): each part scores its own rows; --merge joins them."""
    rs = [tiny_row("2025" if i % 2 else "2026", seed=40 + i, order_id=f"s{i}") for i in range(5)]
    write_shards(rs, tmp_path / "shards", shard_size=2)  # 3 files: 2 + 2 + 1 rows
    whole = tmp_path / "whole.json"
    common = ["--data", str(tmp_path / "shards"), "--methods", "baseline", "--workers", "1"]
    assert cli.main([*common, "--json", str(whole)]) == 0
    parts = []
    for i in range(2):
        parts.append(tmp_path / f"part{i}.json")
        assert cli.main([*common, "--num-shards", "2", "--shard-index", str(i), "--json", str(parts[-1])]) == 0
    ids = [{r["order_id"] for r in json.loads(p.read_text())["records"]} for p in parts]
    assert not ids[0] & ids[1] and ids[0] | ids[1] == {r["order_id"] for r in rs}
    capsys.readouterr()
    merged = tmp_path / "merged.json"
    assert cli.main(["--merge", *map(str, parts), "--json", str(merged)]) == 0
    assert "baseline" in capsys.readouterr().out
    got, want = (json.loads(p.read_text())["summary"]["baseline"] for p in (merged, whole))
    assert got["n_rows"] == want["n_rows"] == 5 and abs(got["hss"] - want["hss"]) < 1e-12
    assert cli.main(["--merge", str(parts[0]), str(parts[0])]) == 1  # overlapping parts are refused
    with pytest.raises(SystemExit):  # a part needs --json, and no sweep
        cli.main([*common, "--num-shards", "2", "--shard-index", "0"])
