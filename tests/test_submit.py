"""``python -m s23dr.submit build / check / push``: the lean repo, and the rehearsal of the
leaderboard's run of it (the runner's seccomp filter, or the ``LD_PRELOAD`` shim where it cannot
be installed; the runner image's environment; a bare interpreter laid out as an image that gets
the rest from the repo's ``packages/`` only)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from s23dr.data import write_shards
from s23dr.submit.build import BuildError, build, entry_modules
from s23dr.submit.check import VARIANTS, CheckConfig, check

REPO = Path(__file__).resolve().parents[1]
#: the method the shipped weights/entry.json names: what the lean repo runs
SHIPPED = json.loads((REPO / "weights" / "entry.json").read_text())["method"]
SIZE = (256, 192)
DEV_ONLY_FILES = ("s23dr/synth/__init__.py", "s23dr/evaluate/__init__.py", "s23dr/run/sweep.py", "s23dr/viz/__init__.py",
                  "s23dr/training/train.py", "s23dr/training/retrain.py", "s23dr/training/dataset_gen.py",
                  "s23dr/research/__init__.py", "s23dr/research/vote/infer.py", "handcrafted_baseline/tune.py",
                  "s23dr/submit/__init__.py")


def submit(*args: str, timeout: int = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "s23dr.submit", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def data(tmp_path_factory, synth_row) -> dict[str, Path]:
    """Four synthetic scenes with GT per variant, as tar shards."""
    root = tmp_path_factory.mktemp("src")
    out = {}
    for variant, seeds in (("2025", (40, 41, 42, 43)), ("2026", (50, 51, 52, 53))):
        out[variant] = root / variant
        write_shards([synth_row(s, variant, SIZE) for s in seeds], out[variant], shard_size=4)
    return out


@pytest.fixture(scope="module")
def lean(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lean") / "repo"
    build(out)
    return out


def test_build_writes_a_lean_repo(lean):
    files = {p.relative_to(lean).as_posix() for p in lean.rglob("*") if p.is_file()}
    assert {"script.py", "requirements.txt", "README.md", ".gitattributes", "weights/recipe.json",
            "weights/entry.json", "weights/vertex_net.safetensors", "weights/edge_net.safetensors",
            "s23dr/bootstrap.py", "s23dr/run/runner.py", "s23dr/pointnet/predict.py", "s23dr/pointnet/variants.py",
            "s23dr/pointnet/stage1/lines3d.py", "s23dr/entry.py",
            "handcrafted_baseline/methods.py"} <= files
    assert not any(f.startswith(("tests/", "benchmarks/", "docs/")) for f in files)
    assert not set(DEV_ONLY_FILES) & files
    reqs = (lean / "requirements.txt").read_text()
    for name in ("numpy>=", "pycolmap>=3.12", "webdataset>=", "datasets>=", "safetensors>=", "torch"):
        assert name in reqs, name
    for dev in ("numba", "manifold3d", "optuna", "matplotlib", "pytest"):
        assert dev not in reqs, dev
    card = (lean / "README.md").read_text()
    assert card.startswith("---\nlibrary_name: s23dr\n") and "\n---\n" in card
    assert "These weights are synthetic-trained" in card and "| train | `data/train2*/*.tar`" in card
    assert "*.whl filter=lfs" in (lean / ".gitattributes").read_text()


def test_build_command_prints_its_size_and_refuses_to_overwrite(tmp_path):
    proc = submit("build", "--out", str(tmp_path / "r"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("MB; weights: synthetic-trained") and f"{tmp_path / 'r'}: " in proc.stdout
    again = submit("build", "--out", str(tmp_path / "r"))
    assert again.returncode == 2 and "exists and is not empty" in again.stderr and "Traceback" not in again.stderr


def test_wheels_for_manylinux2014_alone_fail_loudly_on_pycolmap(tmp_path):
    """pycolmap >= 3.12 ships manylinux_2_28 wheels only: with the old tags alone there is no wheel
    set, and the build says which requirement, instead of taking pycolmap 0.6.1."""
    proc = submit("build", "--out", str(tmp_path / "r"), "--wheels", "--python-version", "3.10",
                  "--platform", "manylinux2014_x86_64", timeout=600)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "no wheel set for Python 3.10, platform tag manylinux2014_x86_64" in proc.stderr
    assert "pycolmap>=3.12 (from versions: 0.4.0, 0.5.0, 0.6.0, 0.6.1)" in proc.stderr


def test_a_load_time_import_of_a_dev_only_room_stops_the_build(tmp_path):
    """A copy of the tree where the entry's own sample.py imports the generator when loaded."""
    for part in ("script.py", "s23dr", "handcrafted_baseline"):
        src = REPO / part
        (shutil.copytree if src.is_dir() else shutil.copy2)(src, tmp_path / part)
    assert "s23dr.synth" not in entry_modules(tmp_path)  # the demo's lazy import is a dev-only path
    sample = tmp_path / "s23dr" / "sample.py"
    sample.write_text(sample.read_text() + "\nfrom .synth import make_row  # noqa\n")
    with pytest.raises(BuildError, match="s23dr/sample.py imports s23dr.synth at load time"):
        entry_modules(tmp_path)


@pytest.mark.parametrize("variant, name", [("2025", "submission.parquet"), ("2026", "submission.json")])
def test_check_runs_the_lean_repo_as_the_harness_does(lean, data, tmp_path, variant, name):
    rep = check(lean, str(data[variant]), CheckConfig(variant=variant, workdir=tmp_path / "w"))
    assert rep.ok, rep.text()
    text = rep.text()
    assert "network: guard seccomp: the runner's seccomp filter, EPERM for connect 42" in text
    assert "attempts are not counted under the seccomp filter" in text
    assert f"file: {name}, 4 rows, columns order_id, wf_vertices, wf_edges, wf_classifications" in text
    assert [r["part"] for r in rep.rows] == ["public", "public", "private", "private"]
    assert all(r["method"] == SHIPPED for r in rep.rows)
    assert rep.scores["n"] == 4 and 0 < rep.scores["hss"] <= 1
    params = json.loads((tmp_path / "w" / "model" / "params.json").read_text())
    assert params["submission_filenames"] == [name] and params["output_path"] == str(tmp_path / "w" / "model")
    # the test set has no GT: the entry never saw it (so it never imported the scorer)
    from s23dr.data import iter_rows

    assert all(r.get("wf_vertices") is None for r in iter_rows(tmp_path / "w" / "data"))


def _with_first(lean: Path, folder: Path, code: str) -> Path:
    """A copy of the lean repo whose ``script.py`` runs ``code`` first in ``main``."""
    shutil.copytree(lean, folder)
    script = folder / "script.py"
    head = "def main(argv: list[str] | None = None) -> int:\n"
    assert head in script.read_text()
    script.write_text(script.read_text().replace(head, head + code, 1))
    return folder


def test_check_finds_the_defects(lean, data, tmp_path):
    """A run past the time limit, and an entry that tries the network (a copy of the repo whose
    script.py opens a socket first), under the shim and under the Python-level guard; under the
    seccomp filter the same connect fails with EPERM, uncounted, as on the leaderboard."""
    slow = check(lean, str(data["2025"]), CheckConfig(time_limit=2, workdir=tmp_path / "slow"))
    assert not slow.ok and any("killed at the time limit (2 s)" in d for d in slow.defects)
    # killed before script.py wrote its file (start-up takes longer than 2 s here), or after: then the file
    # holds every sample's row, the empty solution where nothing was predicted
    text = slow.text()
    assert (any("no submission file submission.parquet" in d for d in slow.defects)
            or "file: submission.parquet, 4 rows" in text), text
    chatty = _with_first(lean, tmp_path / "chatty", (
        "    import socket\n    try:\n        socket.create_connection(('127.0.0.1', 9), timeout=1)\n"
        "    except OSError as exc:\n        print('connect:', exc)\n"))
    for guard, says in (("shim", "guard shim: an LD_PRELOAD shim"), ("python", "guard python: a Python-level guard")):
        rep = check(chatty, str(data["2025"]), CheckConfig(limit=2, guard=guard, workdir=tmp_path / guard))
        assert says in rep.text()
        assert [d for d in rep.defects if "the entry tried to connect 1 times" in d], rep.text()
    rep = check(chatty, str(data["2025"]), CheckConfig(limit=2, guard="seccomp", workdir=tmp_path / "seccomp"))
    assert rep.ok and "guard seccomp" in rep.text(), rep.text()
    assert "connect: [Errno 1] Operation not permitted" in (tmp_path / "seccomp" / "run.log").read_text()


def test_a_worker_talking_over_a_socketpair_fails_under_seccomp_only(lean, data, tmp_path):
    """What the shim lets through and the runner does not: a send on a socketpair (as a worker
    pool's duplex pipe does). The rehearsal under the filter fails as the leaderboard would."""
    talky = _with_first(lean, tmp_path / "talky", "    import socket\n    a, b = socket.socketpair()\n"
                                                  "    a.sendall(b'job')\n    assert b.recv(3) == b'job'\n")
    shim = check(talky, str(data["2025"]), CheckConfig(limit=1, guard="shim", workdir=tmp_path / "shim"))
    assert shim.ok, shim.text()
    filt = check(talky, str(data["2025"]), CheckConfig(limit=1, guard="seccomp", workdir=tmp_path / "seccomp"))
    assert not filt.ok and "guard seccomp" in filt.text()
    assert any("PermissionError: [Errno 1] Operation not permitted" in d for d in filt.defects), filt.defects


def test_check_command_exits_1_on_a_defect(lean, data):
    bad = submit("check", str(lean), "--data", str(data["2026"]), "--limit", "1", "--time-limit", "1")
    assert bad.returncode == 1 and "DEFECTS" in bad.stdout and "the rehearsal's files" in bad.stdout
    assert "Traceback" not in bad.stderr


def test_the_runner_image_says_what_it_lacks(lean, data, tmp_path, monkeypatch):
    """No Python 3.10 here: one line that says so; a 3.10 whose pip finds no torch 2.4.0: the
    image cannot be laid out, in pip's words."""
    from s23dr.submit import image
    from s23dr.submit.check import CheckError

    find = image.find_interpreter
    monkeypatch.setattr(image, "find_interpreter", lambda version: None)
    with pytest.raises(CheckError, match=r"the runner image runs Python 3\.10, which is not on this machine"):
        check(lean, str(data["2025"]), CheckConfig(bare=True, limit=1, workdir=tmp_path / "a"))
    monkeypatch.setattr(image, "find_interpreter", find)
    if find("3.10") is None:
        pytest.skip("no Python 3.10 on this machine: the second half needs one")
    lacking = tmp_path / "runner_image.txt"
    lacking.write_text("#! python 3.10\n#! env HOME={home}\ntorch==2.4.0\n")
    (tmp_path / "empty").mkdir()
    monkeypatch.setattr(image, "RUNNER_IMAGE", lacking)
    monkeypatch.setenv("S23DR_CACHE", str(tmp_path / "cache"))
    for key, value in (("PIP_NO_INDEX", "1"), ("PIP_FIND_LINKS", str(tmp_path / "empty")),
                       ("PIP_CONFIG_FILE", os.devnull)):
        monkeypatch.setenv(key, value)
    with pytest.raises(CheckError, match=r"(?s)cannot lay out the runner image over .*python3\.10.*"
                                         r"No matching distribution found for torch==2\.4\.0"):
        check(lean, str(data["2025"]), CheckConfig(bare=True, limit=1, workdir=tmp_path / "b"))


# --------------------------------------------------------------------------- the bare interpreter

@pytest.fixture(scope="module")
def with_wheels(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheels") / "repo"
    build(out, wheels=True)
    return out


@pytest.mark.slow
def test_bare_interpreter_without_wheels_names_what_is_missing(lean, data, tmp_path):
    rep = check(lean, str(data["2025"]), CheckConfig(bare=True, image="lean", limit=1, workdir=tmp_path / "w"))
    assert not rep.ok
    line = next(d for d in rep.defects if "missing packages:" in d)
    assert "pycolmap" in line and "webdataset" in line and "python -m s23dr.submit build --out DIR --wheels" in line
    assert "script.py exited 3" in " ".join(rep.defects)


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_wheels_make_the_repo_run_in_a_bare_interpreter(with_wheels, data, tmp_path, variant):
    """``build --wheels`` -> ``check`` in a fresh environment holding only
    torch, numpy, pandas, pyarrow, pillow and huggingface_hub (the lean image), connect() refused by the shim."""
    wheels = {p.name.split("-")[0].lower() for p in (with_wheels / "packages").glob("*.whl")}
    assert {"pycolmap", "opencv_python_headless", "webdataset", "datasets", "safetensors", "scipy"} <= wheels
    assert "torch" not in wheels
    rep = check(with_wheels, str(data[variant]), CheckConfig(variant=variant, bare=True, image="lean",
                                                             guard="shim", workdir=tmp_path / "w"))
    assert rep.ok, rep.text()
    text = rep.text()
    assert "a fresh environment" in text and "image lean" in text and "no connect() attempted" in text
    installed = next(l for l in rep.lines if l.startswith("packages: installing"))
    assert "pycolmap" in installed and "(pip --no-index: no network)" in installed
    assert all(r["method"] == SHIPPED for r in rep.rows) and rep.scores["n"] == 4


@pytest.mark.slow
def test_an_image_without_torch_runs_the_tuned_baseline(with_wheels, data, tmp_path):
    """An interpreter without torch (the wheels hold none): every other package comes from
    packages/, the PointNet methods are unavailable, said in the log and as the report's one
    defect, and the entry writes the tuned baseline's wireframes instead of failing."""
    from s23dr.submit.bare import fresh, lean
    from s23dr.submit.image import Image

    no_torch = Image("lean-without-torch", None, tuple(p for p in lean().requirements if not p.startswith("torch")))
    python = fresh(tmp_path, None, no_torch)
    rep = check(with_wheels, str(data["2025"]), CheckConfig(python=str(python), limit=2, workdir=tmp_path / "w"))
    (defect,) = rep.defects  # the run is sound, but the entry is not the one built: the report says so
    assert defect.startswith("missing packages: torch") and "the leaderboard image brings its own" in defect
    log = (tmp_path / "w" / "run.log").read_text()
    assert "missing packages: torch" in log and "the methods that need them are unavailable" in log
    assert "methods pointnet*: unavailable, package 'torch' is not installed" in log
    assert all(r["method"] == "baseline-tuned" for r in rep.rows)


# --------------------------------------------------------------------------- push, through the stand-in hub

@pytest.mark.slow
def test_push_round_trips_through_the_hub(with_wheels, data, tmp_path):
    """``push`` creates the private model repo and uploads the repo (weights and wheels as LFS);
    what the leaderboard would ``snapshot_download`` is the same files, and passes ``check``."""
    from hubstandin import StandinHub

    token = "hf_standinSECRETtoken0123456789"
    repo = "standin-user/s23dr-entry"
    params = with_wheels / "params.json"  # a rehearsal's left in the folder: the runner writes its own
    params.write_text('{"time_limit": 1}\n')
    with StandinHub(tmp_path / "hub") as hub:
        env = hub.env(token) | {"PYTHONPATH": str(REPO)}
        try:
            push = subprocess.run([sys.executable, "-m", "s23dr.submit", "push", str(with_wheels), "--repo", repo,
                                   "--private"], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=900)
        finally:
            params.unlink()
        assert push.returncode == 0, push.stderr[-3000:]
        assert "params.json" not in hub.regular_paths(repo) + hub.lfs_paths(repo)
        assert token not in push.stdout + push.stderr and "/commit/" in push.stdout
        head = hub.commits(repo)[0]["oid"]
        assert f"commit {head} on main: " in push.stdout and f"model repo: {hub.url}/{repo}" in push.stdout
        assert "do not push to it again until that evaluation is done" in push.stdout
        lfs = hub.lfs_paths(repo)
        assert {"weights/vertex_net.safetensors", "weights/edge_net.safetensors"} <= set(lfs)
        assert {p for p in lfs if p.startswith("packages/")} == {
            f"packages/{w.name}" for w in (with_wheels / "packages").glob("*.whl")}
        assert "script.py" in hub.regular_paths(repo) and not hub.unserved
        assert [c["summary"] for c in hub.commits(repo)][:2] == [
            "s23dr submission (python -m s23dr.submit build)", "LFS rules of the s23dr submission repo"]
        got = tmp_path / "model"
        fetch = subprocess.run([sys.executable, "-c", "import sys; from huggingface_hub import snapshot_download; "
                                "snapshot_download(sys.argv[1], repo_type='model', local_dir=sys.argv[2])",
                                repo, str(got)], env=env, capture_output=True, text=True, timeout=600)
        assert fetch.returncode == 0, fetch.stderr[-3000:]
        again = subprocess.run([sys.executable, "-m", "s23dr.submit", "push", str(with_wheels), "--repo", repo],
                               env=hub.env(None) | {"PYTHONPATH": str(REPO)}, cwd=tmp_path, capture_output=True,
                               text=True, timeout=300)  # no token: one clear line
        assert again.returncode == 2 and "Traceback" not in again.stderr
        assert "refused to let this token write" in again.stderr or "401" in again.stderr
    sent = {p.relative_to(with_wheels).as_posix(): p.read_bytes() for p in with_wheels.rglob("*") if p.is_file()}
    back = {p.relative_to(got).as_posix(): p.read_bytes() for p in got.rglob("*")
            if p.is_file() and ".cache" not in p.relative_to(got).parts}
    assert back == sent
    rep = check(got, str(data["2026"]), CheckConfig(variant="2026", limit=2, workdir=tmp_path / "w"))
    assert rep.ok, rep.text()


def test_members_given_at_build_reach_script_py_in_the_competition(tmp_path):
    """Test shards whose names need ``--members`` (copied as they are, public and private): the
    repo built without the value cannot read them, which the rehearsal shows; built with
    ``--members`` the value travels in ``weights/entry.json`` and the entry reads every sample."""
    from test_layouts import write_tar
    from test_template2024 import foreign, row

    comp = tmp_path / "comp"
    write_tar(comp / "data" / "public" / "test-public-00000.tar", [(row("2025")["order_id"], foreign(row("2025")))])
    write_tar(comp / "data" / "private" / "test-private-00000.tar", [(row("2026")["order_id"], foreign(row("2026")))])
    spec = "dmap=depth:cm,intr=K"
    plain, mapped = tmp_path / "plain", tmp_path / "mapped"
    assert submit("build", "--out", str(plain)).returncode == 0
    assert submit("build", "--out", str(mapped), "--members", spec).returncode == 0
    assert json.loads((mapped / "weights" / "entry.json").read_text())["members"] == spec
    bad = submit("check", str(plain), "--data", str(comp), "--members", spec)
    assert bad.returncode == 1 and "does not carry it" in bad.stdout
    run_log = Path(bad.stdout.split("(log ", 1)[1].split(")", 1)[0])  # kept: the check failed
    assert "FIRST SAMPLE UNREADABLE" in run_log.read_text()
    good = submit("check", str(mapped), "--data", str(comp), "--members", spec)
    assert good.returncode == 0, good.stdout[-3000:] + good.stderr[-2000:]
    assert "(its own files, copied)" in good.stdout and "2 rows" in good.stdout


# --------------------------------------------------------------------------- the runner's images, from the hub

RUNNER_IMAGE_SWITCH = "S23DR_TEST_RUNNER_IMAGE"


@pytest.fixture(scope="module")
def snapshotted310(tmp_path_factory) -> Path:
    """A repo built with ``--wheels --python-version 3.10`` (so proven under 3.10), pushed to the
    stand-in hub and ``snapshot_download``ed back as the runner fetches it."""
    from hubstandin import StandinHub

    from s23dr.submit.image import find_interpreter

    if find_interpreter("3.10") is None:
        pytest.skip("no Python 3.10 on this machine (pyenv install 3.10): the runner's images need it")
    root = tmp_path_factory.mktemp("snap310")
    built = submit("build", "--out", str(root / "repo"), "--wheels", "--python-version", "3.10", timeout=1800)
    assert built.returncode == 0, built.stderr[-3000:]
    assert "wheels proven: packages/ installs into a fresh Python 3.10" in built.stdout, built.stdout
    repo = "standin-user/s23dr-entry-310"
    with StandinHub(root / "hub") as hub:
        env = hub.env("hf_standin0123456789") | {"PYTHONPATH": str(REPO)}
        push = subprocess.run([sys.executable, "-m", "s23dr.submit", "push", str(root / "repo"), "--repo", repo],
                              env=env, cwd=root, capture_output=True, text=True, timeout=900)
        assert push.returncode == 0, push.stderr[-3000:]
        fetch = subprocess.run([sys.executable, "-c", "import sys; from huggingface_hub import snapshot_download; "
                                "snapshot_download(sys.argv[1], repo_type='model', local_dir=sys.argv[2])",
                                repo, str(root / "model")], env=env, capture_output=True, text=True, timeout=600)
        assert fetch.returncode == 0, fetch.stderr[-3000:]
    shutil.rmtree(root / "model" / ".cache", ignore_errors=True)
    return root / "model"


@pytest.mark.slow
def test_the_minimal_image_gets_everything_but_torch_from_packages(snapshotted310, data, tmp_path):
    """The strictest base, the runner's Python 3.10 and pip only: every package but torch comes
    from packages/ (exceptiongroup too, needed only under 3.11), under the seccomp filter; the
    entry without torch writes the tuned baseline's wireframes and says why."""
    assert list(snapshotted310.glob("packages/exceptiongroup-*.whl"))
    rep = check(snapshotted310, str(data["2025"]), CheckConfig(bare=True, image="minimal", limit=2,
                                                               workdir=tmp_path / "w"))
    text = rep.text()
    assert "image minimal (Python 3.10: nothing but pip" in text and "guard seccomp" in text
    (defect,) = rep.defects
    assert defect.startswith("missing packages: torch"), rep.text()
    installed = next(l for l in rep.lines if l.startswith("packages: installing"))
    assert "pycolmap" in installed and "numpy" in installed
    assert all(r["method"] == "baseline-tuned" for r in rep.rows) and len(rep.rows) == 2


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get(RUNNER_IMAGE_SWITCH),
                    reason=f"lays out the runner's image (torch 2.4.0 with its CUDA wheels, about 5 GB, from PyPI) "
                           f"once per machine: set {RUNNER_IMAGE_SWITCH}=1")
@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_the_runner_image_runs_the_entry_from_the_hub(snapshotted310, data, tmp_path, variant):
    """The leaderboard as it runs: the repo from the hub, the runner's image (Python 3.10, torch
    2.4.0, numpy < 2, pandas 2.2.2, huggingface_hub 0.24.6, ...), its environment and its filter."""
    rep = check(snapshotted310, str(data[variant]), CheckConfig(variant=variant, bare=True, workdir=tmp_path / "w"))
    assert rep.ok, rep.text()
    text = rep.text()
    assert "image runner (Python 3.10: torch==2.4.0" in text and "torch 2.4.0" in text and "guard seccomp" in text
    assert all(r["method"] == SHIPPED for r in rep.rows) and rep.scores["n"] == 4
    env = json.loads((tmp_path / "w" / "model" / "params.json").read_text())
    assert env["submission_filenames"] == [VARIANTS[variant]["submission_filenames"][0]]
