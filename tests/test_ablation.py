"""Edge precision/recall, the paper's Table I (ablation) and the threshold sweeps of ``s23dr.evaluate``.

Nothing here needs trained weights: stand-in methods take the pointnet names in a
monkeypatched registry, and a stand-in pipeline implements ``sweep.ThresholdPipeline`` (``s23dr.run.sweep``'s).
"""
from __future__ import annotations

import copy
import functools
import json
from dataclasses import dataclass

import numpy as np
import pytest

from rowfactory import tiny_row
from s23dr import methods
from s23dr.run import runner
from s23dr.evaluate import ablation as ablation_table
from s23dr.evaluate import cli
from s23dr.run import sweep
from s23dr.data import ERROR_KEY, write_shards
from s23dr.edge_metrics import EdgePR, edge_precision_recall, pooled
from s23dr.metric import hss
from s23dr.sample import Scene, Wireframe

# --------------------------------------------------------------------------- edge precision / recall

SQUARE = np.array([[0, 0, 0], [4, 0, 0], [4, 4, 0], [0, 4, 0]], dtype=float)
RING = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])


def pr(pv, pe, gv=SQUARE, ge=RING) -> EdgePR:
    return edge_precision_recall(pv, pe, gv, ge)


def test_edge_pr_perfect_and_reversed_endpoints():
    assert pr(SQUARE, RING) == EdgePR(4, 4, 4, 1.0, 1.0)
    assert pr(SQUARE, RING[:, ::-1]) == EdgePR(4, 4, 4, 1.0, 1.0)  # either orientation
    perm = [2, 0, 3, 1]  # vertex order does not matter, only positions
    inv = np.argsort(perm)
    assert pr(SQUARE[perm], inv[RING]) == EdgePR(4, 4, 4, 1.0, 1.0)


def test_edge_pr_one_extra_and_one_missing():
    extra = np.vstack([RING, [[0, 2]]])  # a diagonal the GT does not have
    assert pr(SQUARE, extra) == EdgePR(4, 5, 4, 0.8, 1.0)
    assert pr(SQUARE, RING[:3]) == EdgePR(3, 3, 4, 1.0, 0.75)
    dup = np.vstack([RING, [[1, 0]]])  # the same edge twice: one-to-one, the copy is wrong
    assert pr(SQUARE, dup) == EdgePR(4, 5, 4, 0.8, 1.0)


def test_edge_pr_endpoint_distance_threshold():
    off = SQUARE.copy()
    off[0] += [0.6, 0.0, 0.0]  # vertex 0 is 0.6 m off: its two edges are wrong
    assert pr(off, RING) == EdgePR(2, 4, 4, 0.5, 0.5)
    near = SQUARE.copy()
    near[0] += [0.0, 0.3, 0.4]  # 0.5 m exactly: still within
    assert pr(near, RING) == EdgePR(4, 4, 4, 1.0, 1.0)


def test_edge_pr_matching_is_maximal_and_empty_sides():
    # two GT edges close together: a greedy nearest choice could take the wrong one
    gv = np.array([[0, 0, 0], [3, 0, 0], [0, 0.45, 0], [3, 0.45, 0]], dtype=float)
    ge = np.array([[0, 1], [2, 3]])
    pv = np.array([[0, 0.3, 0], [3, 0.3, 0], [0, -0.3, 0], [3, -0.3, 0]], dtype=float)
    pe = np.array([[0, 1], [2, 3]])  # the first is near both GT edges, the second only the first
    assert pr(pv, pe, gv, ge) == EdgePR(2, 2, 2, 1.0, 1.0)
    assert pr(np.zeros((0, 3)), np.zeros((0, 2))) == EdgePR(0, 0, 4, 0.0, 0.0)
    assert pr(SQUARE, RING, np.zeros((0, 3)), np.zeros((0, 2))) == EdgePR(0, 4, 0, 0.0, 1.0)
    assert pr(SQUARE, np.array([[0, 9], [0, 1]])) == EdgePR(1, 1, 4, 1.0, 0.25)  # out-of-range index ignored
    total = pooled([EdgePR(4, 5, 4, 0.8, 1.0), EdgePR(0, 1, 6, 0.0, 0.0)])
    assert total == EdgePR(4, 6, 10, 4 / 6, 0.4)


# --------------------------------------------------------------------------- stand-ins

@functools.lru_cache(maxsize=None)
def _row(seed: int) -> dict:
    return tiny_row("2025" if seed % 2 == 0 else "2026", seed=seed, n_views=2, size=(48, 36), n_points=120)


def rows(n: int) -> list[dict]:
    return [copy.copy(_row(k)) for k in range(n)]


class _Fn:
    def __init__(self, fn):
        self.fn = fn
        self.name = "standin"

    def predict(self, scene: Scene) -> Wireframe:
        return self.fn(scene)


def _drop3(scene):  # "baseline": misses 3 of the 7 GT edges
    gt = scene.gt
    return Wireframe(gt.vertices, gt.edges[:-3])


def _shift(scene):  # "baseline-tuned": every vertex 0.3 m off
    gt = scene.gt
    return Wireframe(gt.vertices + [0.3, 0.0, 0.0], gt.edges)


def _extra(scene):  # "pointnet-noclass": one wrong edge (0-2 is not a house edge)
    gt = scene.gt
    return Wireframe(gt.vertices, np.vstack([gt.edges, [[0, 2]]]))


def _no_weights(scene):
    raise FileNotFoundError("weights/vertex_net.json is missing")


STANDINS = {"baseline": _drop3, "baseline-tuned": _shift, "pointnet-noclass": _extra,
            "pointnet-vertexclass": lambda s: s.gt, "pointnet": lambda s: s.gt, "pointnet-tta": lambda s: s.gt,
            "pointnet-mv": lambda s: s.gt, "pointnet-tuned": lambda s: s.gt}


@pytest.fixture
def registry(monkeypatch):
    """A registry where the ablation's names are stand-ins; returns ``put(name, fn)``."""
    methods.available()  # import the real providers first, so they cannot overwrite the stand-ins
    monkeypatch.setattr(runner, "_METHODS", {})  # no instances cached under these names

    def put(name, make):
        monkeypatch.setitem(methods._FACTORIES, name, make)

    for name, fn in STANDINS.items():
        put(name, lambda fn=fn: _Fn(fn))
    return put


# --------------------------------------------------------------------------- Table I

def test_ablation_table_on_two_scenes(registry):
    data = rows(2)
    report = ablation_table.ablation(data, workers=1, progress=False)
    table = {e["method"]: e for e in report["table"]}
    assert [e["method"] for e in report["table"]] == [m for _, m in ablation_table.ABLATION]
    assert [e["label"] for e in report["table"]][-4:] == ["+ edge classification", "+ test-time rotations",
                                                          "+ multi-view triangulation", "+ tuned thresholds, sparse fallback"]
    assert all(e["status"] == "ok" and e["n"] == 2 for e in table.values())
    full, tuned, base, noclass = (table[m] for m in ("pointnet", "baseline-tuned", "baseline", "pointnet-noclass"))
    assert full["hss"] == pytest.approx(1.0) and full["edge_precision"] == 1.0 and full["edge_recall"] == 1.0
    assert base["edge_precision"] == 1.0 and base["edge_recall"] == pytest.approx(4 / 7)
    assert tuned["edge_precision"] == 1.0 and tuned["f1"] == 1.0 and tuned["iou"] < 1  # 0.3 m: within 0.5 m
    assert noclass["edge_precision"] == pytest.approx(7 / 8) and noclass["edge_recall"] == 1.0
    assert noclass["edge_precision_pooled"] == pytest.approx(14 / 16)
    want = np.mean([hss(np.asarray(r["wf_vertices"]) + [0.3, 0, 0], r["wf_edges"], r["wf_vertices"],
                        r["wf_edges"]).hss for r in data])
    assert tuned["hss"] == pytest.approx(want)
    ratios = {(r["numerator"], r["denominator"]): r for r in report["ratios"]}
    assert ratios[("pointnet", "baseline-tuned")]["hss"] == pytest.approx(1.0 / want)
    assert ratios[("pointnet", "baseline")]["hss"] == pytest.approx(1.0 / base["hss"])
    assert ratios[("pointnet", "baseline")]["paper_hss"] == pytest.approx(0.286 / 0.148)
    text = ablation_table.format_ablation(report)
    for label, _ in ablation_table.ABLATION:
        assert label in text
    assert "edge P" in text and "HSS ratio pointnet / baseline-tuned" in text and "(paper 1.227)" in text
    assert len(report["records"]) == 2 * len(ablation_table.ABLATION) and all("edge_precision" in r for r in report["records"])


def test_ablation_unavailable_methods_are_na_rows(registry, monkeypatch):
    registry("pointnet", lambda: _Fn(_no_weights))  # registered, but every scene fails for one reason
    monkeypatch.delitem(methods._FACTORIES, "pointnet-vertexclass")
    data = rows(4)
    data[1] = {"order_id": "broken", ERROR_KEY: "shard-0.tar: cannot decode member broken.depth.00.png",
               "wf_vertices": data[1]["wf_vertices"], "wf_edges": data[1]["wf_edges"]}
    report = ablation_table.ablation(data, workers=1, progress=False)
    table = {e["method"]: e for e in report["table"]}
    assert table["pointnet-vertexclass"]["status"] == "n/a"
    assert table["pointnet-vertexclass"]["reason"] == "not registered"
    assert table["pointnet"]["status"] == "n/a"
    assert table["pointnet"]["reason"] == "FileNotFoundError: weights/vertex_net.json is missing"
    assert "pointnet" in report["unavailable"] and "pointnet" not in report["summary"]
    # the bad sample is one failed scene, scored as the empty solution: not a reason to drop a method
    base = table["baseline"]
    assert base["status"] == "ok" and base["n"] == 4 and base["n_failed"] == 1
    assert all(r["hss"] is None for r in report["ratios"] if r["numerator"] == "pointnet")  # the full pipeline is n/a
    text = ablation_table.format_ablation(report)
    assert "n/a (not registered)" in text and "n/a (FileNotFoundError: weights/vertex_net.json is missing)" in text
    assert "HSS ratio pointnet / baseline: n/a" in text


# --------------------------------------------------------------------------- threshold sweeps

@dataclass
class _Scored:
    vertices: np.ndarray
    vprob: np.ndarray
    edges: np.ndarray
    eprob: np.ndarray


class SweepStandin:
    """A ``ThresholdPipeline``: GT vertices at probability ``p_gt``, 3 far-away fake vertices at
    0.3 (with a fake edge at 0.9), GT edges at 0.7, two wrong GT-vertex edges at 0.5."""

    calls = {"score": 0, "assemble": 0}

    def __init__(self, p_gt: float = 0.8, vertex_threshold: float = 0.59, edge_threshold: float = 0.65):
        self.name = "standin-sweep"
        self.p_gt, self.v, self.e = p_gt, vertex_threshold, edge_threshold

    def score(self, scene: Scene) -> _Scored:
        SweepStandin.calls["score"] += 1
        gt = scene.gt
        n = len(gt.vertices)
        fakes = gt.vertices[:3] + [20.0, 0.0, 0.0]
        edges = np.vstack([gt.edges, [[0, 2], [1, 3]], [[n, n + 1]]])
        eprob = np.r_[np.full(len(gt.edges), 0.7), 0.5, 0.5, 0.9]
        return _Scored(np.vstack([gt.vertices, fakes]), np.r_[np.full(n, self.p_gt), np.full(3, 0.3)], edges, eprob)

    def assemble(self, s: _Scored, vertex_threshold: float, edge_threshold: float) -> Wireframe:
        SweepStandin.calls["assemble"] += 1
        keep = s.vprob >= vertex_threshold
        remap = np.cumsum(keep) - 1
        ok = keep[s.edges].all(axis=1) & (s.eprob >= edge_threshold)
        return Wireframe(s.vertices[keep], remap[s.edges[ok]])

    def predict(self, scene: Scene) -> Wireframe:
        return self.assemble(self.score(scene), self.v, self.e)


def test_stand_in_follows_the_protocol():
    assert sweep.supports_sweep(SweepStandin()) and isinstance(SweepStandin(), sweep.ThresholdPipeline)
    assert not sweep.supports_sweep(_Fn(_drop3))


def test_sweep_finds_the_thresholds_and_scores_each_scene_once(registry):
    registry("pointnet", SweepStandin)
    SweepStandin.calls.update(score=0, assemble=0)
    grid = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    sw = sweep.sweep_thresholds(rows(2), "pointnet", workers=1, vertex_grid=grid, edge_grid=grid, progress=False)
    assert sw["status"] == "ok" and sw["n"] == 2 and sw["n_failed"] == 0
    v, e = sw["vertex"], sw["edge"]
    assert v["thresholds"] == [*grid[:5], 0.59, *grid[5:]]  # the paper's value joins the grid
    assert e["thresholds"] == [*grid[:6], 0.65, *grid[6:]]
    assert SweepStandin.calls == {"score": 2, "assemble": 2 * 10 * 10}
    assert v["edge_threshold"] == 0.65
    assert v["best"] == 0.59 and v["best_hss"] == pytest.approx(1.0)  # plateau (0.3, 0.8]: nearest the paper's
    at = dict(zip(v["thresholds"], zip(v["hss"], v["f1"], v["iou"], v["edge_precision"])))
    assert at[0.3][1] == pytest.approx(0.8) and at[0.3][3] == pytest.approx(7 / 8)  # fakes kept: 6/9 precise
    assert at[0.4][0] == pytest.approx(1.0) and at[0.8][0] == pytest.approx(1.0)
    assert at[0.9][0] == 0.0  # nothing kept: the empty solution
    assert e["vertex_threshold"] == 0.59 and e["best"] == 0.65
    eat = dict(zip(e["thresholds"], zip(e["hss"], e["f1"], e["iou"], e["edge_precision"], e["edge_recall"])))
    assert eat[0.5][1] == 1.0 and eat[0.5][2] < 1.0 and eat[0.5][3] == pytest.approx(7 / 9)  # F1 is unaffected
    assert eat[0.6][0] == pytest.approx(1.0) and eat[0.7][0] == pytest.approx(1.0) and eat[0.8][0] == 0.0
    assert "best vertex threshold 0.59" in sweep.format_sweep(sw)


def test_sweep_holds_the_best_vertex_threshold_not_the_papers(registry):
    registry("pointnet", lambda: SweepStandin(p_gt=0.5))  # GT vertices die above 0.5
    grid = (0.2, 0.4, 0.5, 0.7)
    best = sweep.sweep_thresholds(rows(2), "pointnet", vertex_grid=grid, edge_grid=grid, progress=False)
    assert best["vertex"]["best"] == 0.5 and best["edge"]["vertex_threshold"] == 0.5
    assert best["edge"]["best"] == 0.65 and best["edge"]["best_hss"] == pytest.approx(1.0)
    paper = sweep.sweep_thresholds(rows(2), "pointnet", vertex_grid=grid, edge_grid=grid, hold="paper",
                                      progress=False)
    assert paper["edge"]["vertex_threshold"] == 0.59 and max(paper["edge"]["hss"]) == 0.0
    assert paper["vertex"] == best["vertex"]


class JointStandin(SweepStandin):
    """GT edges at 0.6 (all lost at the held 0.65), half the GT vertices at 0.45: only a joint search finds (<=0.45, <=0.6)."""

    def score(self, scene: Scene) -> _Scored:
        s = super().score(scene)
        n = len(scene.gt.vertices)
        s.vprob[: n // 2] = 0.45
        s.eprob[: len(scene.gt.edges)] = 0.6
        return s


def test_joint_sweep_finds_the_best_pair_that_one_at_a_time_misses(registry, tmp_path):
    from s23dr.metric import hss

    registry("pointnet", JointStandin)
    grid = (0.2, 0.4, 0.5, 0.6, 0.7)
    one = sweep.sweep_thresholds(rows(2), "pointnet", vertex_grid=grid, edge_grid=grid, progress=False)
    assert max(one["vertex"]["hss"]) == 0.0 and one["vertex"]["best"] == 0.59  # every GT edge lost at 0.65
    assert one["edge"]["best_hss"] < 0.9
    sw = sweep.sweep_thresholds(rows(2), "pointnet", vertex_grid=grid, edge_grid=grid, hold="joint", progress=False)
    jt = sw["joint"]
    assert (jt["best_vertex"], jt["best_edge"]) == (0.4, 0.6) and jt["best_hss"] == pytest.approx(1.0)
    assert sw["edge"]["vertex_threshold"] == 0.4 and sw["edge"]["best"] == 0.6
    assert sw["vertex"] == one["vertex"]  # the held-edge curve is unchanged
    # every cell is the mean of the per-scene HSS that assemble() gives there
    pipe = JointStandin()
    scenes = [Scene.from_row(r) for r in rows(2)]
    for i, v in enumerate(jt["vertex_thresholds"]):
        for j, e in enumerate(jt["edge_thresholds"]):
            wfs = [pipe.assemble(pipe.score(sc), v, e) for sc in scenes]
            want = np.mean([hss(w.vertices, w.edges, sc.gt.vertices, sc.gt.edges).hss for w, sc in zip(wfs, scenes)])
            assert jt["hss"][i][j] == pytest.approx(want, abs=1e-9)
    assert "joint grid (6 x 6): best vertex 0.40, edge 0.60" in sweep.format_sweep(sw)
    assert sweep.best_thresholds(sw, "src")["vertex_threshold"] == 0.4
    paths = sweep.sweep_figures(sw, tmp_path)
    assert (tmp_path / "joint_threshold.png") in paths and (tmp_path / "joint_threshold.png").stat().st_size > 0


def test_sweep_of_a_method_without_the_protocol_is_na(registry):
    registry("pointnet", lambda: _Fn(_drop3))
    sw = sweep.sweep_thresholds(rows(2), "pointnet", vertex_grid=(0.5,), edge_grid=(0.5,), progress=False)
    assert sw["status"] == "n/a" and "score()/assemble()" in sw["reason"]
    assert "n/a" in sweep.format_sweep(sw)
    assert sweep.sweep_thresholds(rows(1), "no-such-method", progress=False)["reason"] == "not registered"


def test_command_line_ablation_with_sweeps(registry, tmp_path, capsys):
    registry("pointnet", SweepStandin)
    write_shards(rows(3), tmp_path / "shards")
    figs = tmp_path / "figs"
    code = cli.main(["--data", str(tmp_path / "shards"), "--ablation", "--workers", "2", "--limit", "2",
                          "--vertex-grid", "0.1:0.9:0.2", "--edge-grid", "0.3,0.6,0.8",
                          "--json", str(tmp_path / "r.json"), "--figures", str(figs)])
    assert code == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "+ vertex classification" in out and "HSS ratio pointnet / baseline" in out
    assert "best vertex threshold 0.59" in out and "best edge threshold 0.65" in out
    report = json.loads((tmp_path / "r.json").read_text())
    assert [e["status"] for e in report["ablation"]["table"]] == ["ok"] * len(ablation_table.ABLATION)
    assert report["sweep"]["vertex"]["thresholds"] == [0.1, 0.3, 0.5, 0.59, 0.7, 0.9]
    assert report["sweep"]["n"] == 2
    for name in ("vertex_threshold.png", "edge_threshold.png", "hss_hist.png"):
        assert (figs / name).stat().st_size > 0
    assert json.loads((figs / "threshold_sweep.json").read_text())["edge"]["best"] == 0.65


def test_saved_thresholds_feed_pointnet_tuned(registry, tmp_path):
    from s23dr.pointnet.variants import load_thresholds

    registry("pointnet", lambda: SweepStandin(p_gt=0.5))
    write_shards(rows(2), tmp_path / "shards")
    out = tmp_path / "tuned.json"
    assert cli.main(["--data", str(tmp_path / "shards"), "--sweep", "--workers", "1", "--vertex-grid", "0.2,0.4,0.5,0.7",
                          "--edge-grid", "0.2,0.4,0.5,0.7", "--save-thresholds", str(out)]) == 0
    saved = json.loads(out.read_text())
    assert saved["source"] == str(tmp_path / "shards") and saved["n_scenes"] == 2
    assert load_thresholds(out) == {"vertex_threshold": 0.5, "edge_threshold": 0.65}
    with pytest.raises(FileNotFoundError, match="--save-thresholds"):
        load_thresholds(tmp_path / "none.json")
    with pytest.raises(SystemExit):
        cli.parse_args(["--data", "x", "--methods", "baseline", "--save-thresholds", str(out)])
