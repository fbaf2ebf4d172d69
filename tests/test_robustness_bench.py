"""benchmarks/robustness.py: its paired statistics, its cells, its cache (a second run predicts nothing)."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from s23dr.synth.corrupt import PRESETS

_spec = importlib.util.spec_from_file_location(
    "robustness", Path(__file__).resolve().parents[1] / "benchmarks" / "robustness.py")
robustness = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(robustness)


def test_paired_share_kept_and_change():
    clean = np.array([0.5, 0.6, 0.7, 0.8])
    p = robustness.paired(clean, clean * 0.9)
    assert p["kept"] == pytest.approx(0.9) and p["kept_se"] == pytest.approx(0.0, abs=1e-12)
    assert p["diff"] == pytest.approx(-0.065) and p["mean"] == pytest.approx(0.585)
    q = robustness.paired(clean, clean + np.array([0.1, -0.1, 0.1, -0.1]))
    assert q["diff"] == pytest.approx(0.0) and q["diff_se"] == pytest.approx(0.1 * np.sqrt(4 / 3) / np.sqrt(4))


def test_cells_are_clean_first_then_each_preset_at_each_severity():
    c = robustness.cells((1, 3))
    assert c[0][:2] == ("none", 0) and c[0][2].is_clean()
    assert len(c) == 1 + 2 * len(PRESETS)
    assert ("fewer views", 3, PRESETS["fewer views"][2]) in c
    assert [n for n, _s, _c in robustness.cells((2,), ("outliers",))] == ["none", "outliers"]


def test_method_specs_set_only_triangulation_fields():
    m = robustness.make_method("pointnet-fused-tuned+multiview.rejection=all+multiview.gate_px=12")
    assert m.cfg.multiview.rejection == "all" and m.cfg.multiview.gate_px == 12
    with pytest.raises(ValueError):
        robustness.make_method("pointnet-fused-tuned+vertex_threshold=0.3")


def test_a_run_is_cached_and_resumed(tmp_path, capsys):
    args = ["--scenes", "1", "--variants", "2025", "--image-size", "256", "192", "--corruptions", "fewer views",
            "--severities", "3", "--methods", "baseline-tuned", "--entry", "baseline-tuned", "--workers", "1",
            "--cache", str(tmp_path / "c"), "--figure", str(tmp_path / "f.png"), "--json", str(tmp_path / "s.json")]
    robustness.main(args)
    (f,) = (tmp_path / "c").glob("*.jsonl")
    recs = [json.loads(x) for x in f.read_text().splitlines()]
    assert {(r["corruption"], r["severity"]) for r in recs} == {("none", 0), ("fewer views", 3)}
    assert (tmp_path / "f.png").stat().st_size > 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert set(summary["2025"]["baseline-tuned"]) == {"none|0", "fewer views|3"}
    f.write_text(f.read_text().splitlines()[0] + "\n")  # as if cut off after the clean row
    robustness.main(args)
    again = [json.loads(x) for x in f.read_text().splitlines()]
    assert len(again) == 2 and again[1]["hss"] == recs[1]["hss"]  # only the missing one predicted, the same
    assert "fewer views | 3" in capsys.readouterr().out
