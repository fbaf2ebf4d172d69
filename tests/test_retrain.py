"""``python -m s23dr.training.retrain`` end to end on a tiny synthetic source (the CI smoke test), its
output folder run by ``script.py --weights``, skipping and redoing steps, the input split across
processes, and the whole recipe under ``torchrun`` with two gloo processes."""
from __future__ import annotations

import dataclasses
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from s23dr.training import retrain
from s23dr.training.recipe import DEFAULT_RECIPE, RECIPES, Recipe
from s23dr.training.dataset_gen import input_shards, part_of

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
TRAIN_SCENES, TUNE_SCENES = 6, 3


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """Synthetic scenes at 256 x 192 as tar shards: ``train/`` (2 shards of 3) and ``validation/``."""
    from s23dr.data import write_shards
    from s23dr.synth import make_row

    root = tmp_path_factory.mktemp("source")
    size = (256, 192)
    write_shards((make_row(k, variant=("2025", "2026")[k % 2], image_size=size) for k in range(TRAIN_SCENES)),
                 root / "train", shard_size=3)
    write_shards((make_row(9000 + k, variant=("2025", "2026")[k % 2], image_size=size) for k in range(TUNE_SCENES)),
                 root / "validation", shard_size=TUNE_SCENES)
    return root


def smoke_args(source: Path, out: Path, recipe: str = "colmap") -> list[str]:
    """The README's smoke run: the shipped recipe shrunk to one epoch on 6 scenes."""
    return ["--data", str(source), "--split", "train", "--tune-split", "validation", "--out", str(out),
            "--recipe", recipe, "--config", "cpu", "--epochs", "1", "--batch-size", "16", "--workers", "1",
            "--threads", "1"]


@pytest.fixture(scope="module")
def smoke_run(source, tmp_path_factory) -> tuple[Path, float]:
    """A VertexNet of one epoch on 6 scenes keeps no vertex at the shipped 0.5: the edge step pairs
    every candidate instead (logged), and the recipe completes."""
    out = tmp_path_factory.mktemp("run") / "smoke"
    t0 = time.monotonic()
    handler = _Grab()
    logging.getLogger("s23dr.training.retrain").addHandler(handler)
    try:
        assert retrain.main(smoke_args(source, out)) == 0
    finally:
        logging.getLogger("s23dr.training.retrain").removeHandler(handler)
    assert any("the VertexNet keeps no vertex at 0.50" in m and "every candidate instead" in m for m in handler.lines)
    return out, time.monotonic() - t0


class _Grab(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


def test_retrain_makes_an_entry_folder(smoke_run):
    out, seconds = smoke_run
    w = out / "weights"
    assert sorted(p.name for p in w.iterdir()) == sorted([
        "vertex_net.safetensors", "vertex_net.json", "edge_net.safetensors", "edge_net.json", "entry.json",
        "baseline_tuned.json", "pointnet_tuned.json", "recipe.json"])
    assert json.loads((w / "entry.json").read_text())["method"] == "pointnet-tuned"
    tuned = json.loads((w / "pointnet_tuned.json").read_text())
    assert tuned["n_scenes"] == TUNE_SCENES and 0 <= tuned["hss"] <= 1 and tuned["hold"] == "joint"
    edge = json.loads((w / "edge_net.json").read_text())
    assert edge["config"]["features"] == "xyz_rgb_gestalt" and edge["meta"]["preset"]["train"]["val_fraction"] == 0.1
    rec = json.loads((w / "recipe.json").read_text())
    assert [(s["role"], s["split"], s["samples"]) for s in rec["sources"]] == [
        ("train", "train", TRAIN_SCENES), ("tune", "validation", TUNE_SCENES)]
    assert list(rec["steps"]) == list(retrain.STEP_NAMES) and all(s["seconds"] >= 0 for s in rec["steps"].values())
    shipped_edge = dataclasses.asdict(RECIPES["colmap"].edge_patches)
    assert rec["settings"]["recipe"]["edge_patches"] == shipped_edge
    assert rec["steps"]["edge_patches"]["headline"]["vertex_threshold_used"] == 0.0  # the fallback, recorded
    assert rec["settings"]["recipe"]["vertex_train"]["epochs"] == 1 and rec["preset"]["vertex"]["n_points"] == 128
    assert rec["code_version"]["commit"] is None or len(rec["code_version"]["commit"]) == 40
    assert rec["steps"]["vertex_patches"]["headline"]["n_patches"] > 0
    assert seconds < 180, f"the smoke run took {seconds:.0f} s"


def test_a_voting_route_ships_the_vote_net_it_used(source, tmp_path, capsys):
    """``--recipe fused-3d-vote``: the patch steps draw their vote candidates with the research vote net, the package
    step puts it where the entry's route finds it, the folder runs as the entry and ``submit build`` carries the net."""
    from s23dr.entry import VOTE_NET, net_stem, weights_folder
    from s23dr.research.vote.infer import weights_stem
    from s23dr.submit.build import build

    out = tmp_path / "vote_run"
    assert retrain.main(smoke_args(source, out, "fused-3d-vote")) == 0
    w = out / "weights"
    for suffix in (".safetensors", ".json"):
        assert (w / VOTE_NET).with_suffix(suffix).read_bytes() == net_stem(VOTE_NET).with_suffix(suffix).read_bytes()
    assert json.loads((w / "entry.json").read_text())["stage1"] == "fused-3d-vote"
    with weights_folder(w):  # the entry's route resolves its relative weights in the entry's folder
        assert weights_stem(VOTE_NET).resolve() == (w / VOTE_NET).resolve()

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import script

    sub = tmp_path / "sub.parquet"
    assert script.main(["--data", str(source / "validation"), "--weights", str(w), "--workers", "1",
                        "--limit", "2", "--fallback", "none", "--output", str(sub)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[1].split()[:2] == ["pointnet-fused-tuned", "2"], table
    built = build(tmp_path / "repo", w)
    assert {"vote/vote_net.safetensors", "vote/vote_net.json"} <= set(built.weights)
    assert (tmp_path / "repo" / "weights" / VOTE_NET).with_suffix(".safetensors").is_file()


def test_the_folder_runs_as_the_entry(smoke_run, source, tmp_path, capsys):
    """``script.py --weights DIR`` predicts with DIR's nets and thresholds, and leaves the default alone."""
    from safetensors.torch import load_file

    from s23dr.entry import DEFAULT_WEIGHTS, weights_dir, weights_folder
    from s23dr.methods import get_method

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import script

    w = smoke_run[0] / "weights"
    sub = tmp_path / "sub.parquet"
    assert script.main(["--data", str(source / "validation"), "--weights", str(w), "--workers", "1",
                        "--limit", "2", "--fallback", "none", "--output", str(sub)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[1].split()[:2] == ["pointnet-tuned", "2"] and "pointnet-tuned 2" in table[1]
    assert sub.exists() and weights_dir() == DEFAULT_WEIGHTS  # restored after the run
    with weights_folder(w):
        method = get_method("pointnet-tuned")
        tuned = json.loads((w / "pointnet_tuned.json").read_text())
        assert (method.cfg.vertex_threshold, method.cfg.edge_threshold) == (tuned["vertex_threshold"],
                                                                            tuned["edge_threshold"])
        mine = load_file(str(w / "vertex_net.safetensors"))
        assert all(torch.equal(v, mine[k]) for k, v in method.vertex_net.state_dict().items())
        assert script.default_method() == "pointnet-tuned"


def test_a_second_run_skips_every_step(smoke_run, source, caplog):
    out, _ = smoke_run
    markers = {p.name: p.read_text() for p in (out / "steps").iterdir()}
    weights = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in (out / "weights").iterdir()}
    with caplog.at_level(logging.INFO, logger="s23dr.training.retrain"):
        t0 = time.monotonic()
        retrain.main(smoke_args(source, out))
    skipped = [r.getMessage() for r in caplog.records if r.getMessage().endswith("skipped")]
    assert len(skipped) == len(retrain.STEP_NAMES), skipped
    assert {p.name: p.read_text() for p in (out / "steps").iterdir()} == markers
    # nothing to do: weights/ byte- and time-identical (recipe.json keeps the provenance of the run that made it)
    assert {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in (out / "weights").iterdir()} == weights
    assert time.monotonic() - t0 < 30


def test_from_redoes_the_later_steps_and_changed_settings_stop(smoke_run, source):
    out, _ = smoke_run
    before = {p.stem: json.loads(p.read_text())["finished"] + str(p.stat().st_mtime_ns) for p in (out / "steps").iterdir()}
    retrain.main(smoke_args(source, out) + ["--from", "tune"])
    after = {p.stem: json.loads(p.read_text())["finished"] + str(p.stat().st_mtime_ns) for p in (out / "steps").iterdir()}
    assert [k for k in retrain.STEP_NAMES if before[k] != after[k]] == ["tune"]
    assert (out / "weights" / "pointnet_tuned.json").exists()
    with pytest.raises(SystemExit, match="--from vertex_train"):
        args = smoke_args(source, out)
        args[args.index("--epochs") + 1] = "2"
        retrain.main(args)
    with pytest.raises(SystemExit, match="--from tune"):
        retrain.main(smoke_args(source, out) + ["--tune-data", str(source / "validation"), "--tune-split", "val"])


def test_w_offset_reaches_the_vertex_net_and_its_record(smoke_run, source, tmp_path):
    """``--w-offset`` is the VertexNet's setting alone: it changes ``vertex_train`` (so an old run asks for
    ``--from vertex_train``), and the net trained by the step carries it in its preset."""
    import shutil

    from s23dr.pointnet.weights import load_header

    marker = json.loads((smoke_run[0] / "steps" / "vertex_train.json").read_text())
    assert "w_offset" not in marker["inputs"]["vertex_train"]  # unset: the markers of runs made before the setting
    with pytest.raises(SystemExit, match="--from vertex_train"):
        retrain.main(smoke_args(source, smoke_run[0]) + ["--w-offset", "5"])
    settings = retrain.settings_from(RECIPES["colmap"], retrain.Sources(
        str(source), "train", None, "validation"), "cpu", epochs=1, batch_size=16, w_offset=5.0)
    assert settings.recipe.vertex_train.w_offset == 5.0 and settings.recipe.edge_train.w_offset is None
    out = tmp_path / "run"
    shutil.copytree(smoke_run[0], out)
    shutil.rmtree(out / "vertex")
    retrain.step_vertex_train(retrain.Run(settings, out, progress=False))
    assert load_header(out / "vertex" / "vertex")["meta"]["preset"]["train"]["w_offset"] == 5.0


def test_entry_merge_reaches_the_edge_patches_pipeline(smoke_run, source):
    """``--entry-merge`` is the edge patches' setting: off, the markers of earlier runs still match; on, an old run
    asks for ``--from edge_patches``, and the patches' pipeline merges as the fused entry does."""
    from s23dr.training.dataset_gen import _pipeline
    from s23dr.pointnet.variants import FUSED_MERGE

    marker = json.loads((smoke_run[0] / "steps" / "edge_patches.json").read_text())
    assert "entry_merge" not in marker["inputs"]["edge_patches"]
    with pytest.raises(SystemExit, match="--from edge_patches"):
        retrain.main(smoke_args(source, smoke_run[0]) + ["--entry-merge"])
    sources = retrain.Sources(str(source), "train", None, "validation")
    paper = retrain.settings_from(RECIPES["colmap"], sources, "cpu", epochs=1)
    entry = retrain.settings_from(RECIPES["colmap"], sources, "cpu", epochs=1, entry_merge=True)
    assert entry.recipe.edge_patches.entry_merge and entry.recipe.vertex_train == paper.recipe.vertex_train
    cfg = retrain._gen_config(retrain.Run(entry, smoke_run[0], progress=False), "edge")
    assert {k: getattr(cfg, k) for k in FUSED_MERGE} == FUSED_MERGE
    pipe = _pipeline(cfg).cfg
    assert {k: getattr(pipe, k) for k in FUSED_MERGE} == FUSED_MERGE
    old = retrain._gen_config(retrain.Run(paper, smoke_run[0], progress=False), "edge")
    assert (old.merge_distance, old.merge_view_weight, old.untriangulated_threshold) == (0.5, 0.0, None)


def test_the_shipped_weights_are_the_default_recipes_output():
    """``weights/recipe.json`` holds every setting its run used: they are ``RECIPES[DEFAULT_RECIPE]``'s, so the
    README's retrain command (no flags but the sources) makes the shipped entry again, and a changed recipe
    without a retrain of ``weights/`` fails here."""
    rec = json.loads((ROOT / "weights" / "recipe.json").read_text())
    assert rec["recipe"] == DEFAULT_RECIPE
    want = json.loads(json.dumps(dataclasses.asdict(RECIPES[DEFAULT_RECIPE])))
    if not want["edge_patches"]["entry_merge"]:  # off: as before the setting, which the shipped record predates
        del want["edge_patches"]["entry_merge"]
    made = dict(rec["settings"]["recipe"])
    made.pop("vote")  # the vote net's training, a step the recipe had then, empty for this route (docs/HISTORY.md)
    assert made == want
    assert made["vertex_train"]["w_offset"] == 5.0  # the 5x offset loss


def test_interrupted_training_resumes_from_its_checkpoint(smoke_run, source, tmp_path):
    """Without its marker, the VertexNet step continues from ``checkpoints/last`` (here: already at its last epoch)."""
    out = smoke_run[0]
    (out / "steps" / "vertex_train.json").unlink()
    last = (out / "vertex" / "checkpoints" / "last.safetensors").stat().st_mtime_ns
    settings = retrain.settings_from(RECIPES["colmap"], retrain.Sources(
        str(source), "train", None, "validation"), "cpu", epochs=1, batch_size=16)
    run = retrain.Run(settings, out, progress=False)
    assert retrain.step_vertex_train(run)["epochs"] == 1
    assert (out / "vertex" / "checkpoints" / "last.safetensors").stat().st_mtime_ns == last  # no epoch redone


def test_input_shards_split_across_processes_without_overlap(source, monkeypatch):
    every = input_shards(str(source), split="train")
    assert [s.name for s in every] == ["shard-00000", "shard-00001"]
    for n in (2, 3):
        parts = [input_shards(str(source), split="train", part=(i, n)) for i in range(n)]
        names = [s.name for p in parts for s in p]
        assert sorted(names) == sorted(s.name for s in every) and len(set(names)) == len(names)
    limited = input_shards(str(source), split="train", limit=4)
    assert [(s.name, s.limit) for s in limited] == [("shard-00000", 3), ("shard-00001", 1)]
    synth = input_shards("synth:40:2026", synth_shard_size=16, part=(1, 2))
    assert [s.synth[:2] for s in synth] == [(16, 16)]
    with pytest.raises(ValueError):
        input_shards("synth:4", split="train")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "2")
    assert part_of() == (1, 2) and part_of(4, 3) == (3, 4)
    with pytest.raises(ValueError):
        part_of(2, 2)


def test_tuning_on_the_training_rows_is_refused():
    for split, tune_split in (("train", None), (None, "validation"), ("val", "validation")):
        with pytest.raises(ValueError, match="tuned on the training rows"):
            retrain.settings_from(Recipe(), retrain.Sources("data", split, None, tune_split))
    retrain.settings_from(Recipe(), retrain.Sources("data", "train", "other", None))


def test_torchrun_two_gloo_processes_run_the_whole_recipe(smoke_run, source, tmp_path):
    """Each rank makes its share of the patches, both train under DDP, rank 0 packages and tunes (the
    shipped ``smoke`` recipe: its vertex patches are the shipped recipe's)."""
    from safetensors.torch import load_file

    out = tmp_path / "ddp"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "s23dr.training.retrain", *smoke_args(source, out, recipe="smoke"), "--device", "cpu"]
    launch = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "--no-python",
              *cmd]
    res = subprocess.run(launch, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-4000:]
    # the two parts together are exactly the one-process patches (shards are seeded by name)
    one, two = smoke_run[0] / "patches" / "vertex", out / "patches" / "vertex"
    assert sorted(p.name for p in two.iterdir()) == sorted(p.name for p in one.iterdir())
    for p in one.glob("*.safetensors"):
        mine, theirs = load_file(str(p)), load_file(str(two / p.name))
        assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine), p.name
    rec = json.loads((out / "weights" / "recipe.json").read_text())
    assert rec["environment"]["world_size"] == 2 and set(rec["steps"]) == set(retrain.STEP_NAMES)
    assert json.loads((out / "weights" / "vertex_net.json").read_text())["meta"]["world_size"] == 2
    assert (out / "weights" / "pointnet_tuned.json").exists()


def test_evaluate_reads_the_weights_folder(smoke_run, source, tmp_path):
    from s23dr.evaluate import cli
    from s23dr.entry import DEFAULT_WEIGHTS, weights_dir

    w = smoke_run[0] / "weights"
    out = tmp_path / "eval.json"
    assert cli.main(["--data", str(source / "validation"), "--methods", "pointnet-tuned", "--weights", str(w),
                          "--limit", "1", "--workers", "1", "--json", str(out)]) == 0
    (record,) = json.loads(out.read_text())["records"]
    assert record["method"] == "pointnet-tuned" and not record["failed"] and weights_dir() == DEFAULT_WEIGHTS
    with pytest.raises(SystemExit):
        cli.main(["--data", str(source / "validation"), "--weights", str(tmp_path / "none")])


def test_bare_weight_names_resolve_in_the_chosen_folder(tmp_path, monkeypatch):
    from handcrafted_baseline.methods import baseline_tuned
    from s23dr.entry import DEFAULT_WEIGHTS, weights_dir, weights_folder
    from s23dr.pointnet.variants import load_thresholds
    from s23dr.pointnet.weights import stem

    monkeypatch.chdir(tmp_path)  # bare names look in the working folder first
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "vertex_net.json").write_text("{}")
    (tmp_path / "mine" / "pointnet_tuned.json").write_text('{"vertex_threshold": 0.3, "edge_threshold": 0.7}')
    (tmp_path / "mine" / "baseline_tuned.json").write_text((DEFAULT_WEIGHTS / "baseline_tuned.json").read_text())
    assert stem("vertex_net") == DEFAULT_WEIGHTS / "vertex_net"
    with weights_folder(tmp_path / "mine") as folder:
        assert folder == weights_dir() == (tmp_path / "mine").resolve()
        assert stem("vertex_net") == folder / "vertex_net" and stem("edge_net") == Path("edge_net")  # not there
        assert load_thresholds() == {"vertex_threshold": 0.3, "edge_threshold": 0.7}
        assert baseline_tuned().params is not None
        (folder / "baseline_tuned.json").unlink()
        with pytest.raises(FileNotFoundError, match="mine"):
            baseline_tuned()
    assert weights_dir() == DEFAULT_WEIGHTS and load_thresholds() != {"vertex_threshold": 0.3, "edge_threshold": 0.7}
    with pytest.raises(FileNotFoundError):
        with weights_folder(tmp_path / "absent"):
            pass
