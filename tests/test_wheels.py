"""``packages/`` complete for its target: the dependency closure with environment markers
evaluated for the target interpreter (not the one that builds), proven by an install into a
fresh target environment that holds nothing but pip.

The wheels are real wheel files written by the test into a local index that pip is pointed at
through its own environment variables (``PIP_NO_INDEX``, ``PIP_FIND_LINKS``): pip resolves,
downloads and installs them as it would from PyPI."""
from __future__ import annotations

import base64
import hashlib
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from s23dr.submit.image import find_interpreter
from s23dr.submit.wheels import WheelError, download, prove, target_environment

PY310 = find_interpreter("3.10")
needs_310 = pytest.mark.skipif(PY310 is None, reason="no Python 3.10 on this machine (pyenv install 3.10)")


def make_wheel(folder: Path, name: str, version: str, requires: tuple[str, ...] = (), code: str = "",
               extras: tuple[str, ...] = ()) -> Path:
    """A pure-Python wheel of ``name`` whose module holds ``code``."""
    mod = name.replace("-", "_")
    info = f"{mod}-{version}.dist-info"
    files = {f"{mod}/__init__.py": code or f"VERSION = {version!r}\n",
             f"{info}/METADATA": "Metadata-Version: 2.1\n" f"Name: {name}\n" f"Version: {version}\n"
                                 + "".join(f"Provides-Extra: {e}\n" for e in extras)
                                 + "".join(f"Requires-Dist: {r}\n" for r in requires),
             f"{info}/WHEEL": "Wheel-Version: 1.0\nGenerator: s23dr-test\nRoot-Is-Purelib: true\nTag: py3-none-any\n"}
    record = []
    for path, text in files.items():
        digest = base64.urlsafe_b64encode(hashlib.sha256(text.encode()).digest()).rstrip(b"=").decode()
        record.append(f"{path},sha256={digest},{len(text.encode())}")
    files[f"{info}/RECORD"] = "\n".join(record + [f"{info}/RECORD,,"]) + "\n"
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{mod}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(out, "w") as z:
        for path, text in files.items():
            z.writestr(path, text)
    return out


@pytest.fixture
def index(tmp_path, monkeypatch) -> Path:
    """A local index: ``top`` needs ``anyio-like`` which needs ``groups`` only under Python < 3.11
    and ``newonly`` only from 3.11 on, plus an extra that pulls ``withextra``."""
    idx = tmp_path / "index"
    make_wheel(idx, "top", "1.0", ("anyiolike>=1.0", "feat[x]>=2"))
    make_wheel(idx, "anyiolike", "1.2", ('groups>=1.0.2; python_version < "3.11"',
                                         'newonly; python_version >= "3.11"', "trio; extra == 'trio'"),
               extras=("trio",))
    make_wheel(idx, "groups", "1.2.2", ("tinydep",))
    make_wheel(idx, "tinydep", "0.3")
    make_wheel(idx, "newonly", "9.0")
    make_wheel(idx, "feat", "2.1", ('withextra; extra == "x"',), extras=("x",))
    make_wheel(idx, "withextra", "0.1")
    monkeypatch.setenv("PIP_NO_INDEX", "1")  # pip's own switches: nothing but the local index
    monkeypatch.setenv("PIP_FIND_LINKS", str(idx))
    monkeypatch.delenv("PIP_EXTRA_INDEX_URL", raising=False)
    monkeypatch.setenv("PIP_CONFIG_FILE", os.devnull)
    return idx


def _names(folder: Path) -> set[str]:
    return {p.name.split("-")[0] for p in folder.glob("*.whl")}


def test_the_closure_follows_the_targets_markers(tmp_path, index):
    reqs = tmp_path / "requirements.txt"
    reqs.write_text("torch\ntop>=1.0\n")
    host = f"{sys.version_info.major}.{sys.version_info.minor}"
    assert host != "3.10"  # the case of the bug: pip evaluates markers for the interpreter that runs it
    download(reqs, tmp_path / "p310", "3.10")
    # groups (and its own dependency) added for 3.10, newonly (asked for by this interpreter) dropped
    assert _names(tmp_path / "p310") == {"top", "anyiolike", "groups", "tinydep", "feat", "withextra"}
    download(reqs, tmp_path / "p311", "3.11")
    assert _names(tmp_path / "p311") == {"top", "anyiolike", "newonly", "feat", "withextra"}


def test_a_missing_target_dependency_stops_the_build_with_pips_words(tmp_path, index):
    (index / "groups-1.2.2-py3-none-any.whl").unlink()
    reqs = tmp_path / "requirements.txt"
    reqs.write_text("top\n")
    with pytest.raises(WheelError, match=r"no wheel set for Python 3\.10.*groups"):
        download(reqs, tmp_path / "p", "3.10")


def test_marker_environment_of_the_target():
    env = target_environment("3.10", ("manylinux_2_28_aarch64", "linux_aarch64"), "3.10.13")
    assert env["python_version"] == "3.10" and env["python_full_version"] == "3.10.13"
    assert (env["sys_platform"], env["platform_machine"], env["platform_system"]) == ("linux", "aarch64", "Linux")
    assert target_environment("3.12", ("manylinux2014_x86_64",))["platform_machine"] == "x86_64"


@needs_310
def test_prove_installs_into_a_fresh_310_with_only_pip_and_imports_the_modules(tmp_path, index):
    repo = tmp_path / "repo"
    repo.mkdir()
    (repo / "requirements.txt").write_text("torch\ntop>=1.0\n")
    (repo / "entry_mod.py").write_text("import top, anyiolike, groups, withextra\n")
    (repo / "needs_torch.py").write_text("import top\nimport torch\n")
    download(repo / "requirements.txt", repo / "packages", "3.10")
    proof = prove(repo, ["entry_mod", "needs_torch"], "3.10")
    assert proof.ran and proof.python == PY310, proof
    assert {d.split()[0] for d in proof.installed} == {"top", "anyiolike", "groups", "tinydep", "feat", "withextra"}
    assert proof.need_torch == ("needs_torch",) and "1 of the entry's 2 modules import" in proof.note
    # the wheelhouse as pip alone makes it (markers for this interpreter) fails the proof
    subprocess.run([sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--python-version", "3.10",
                    "-d", str(repo / "bad"), "top"], check=True, capture_output=True)
    assert "groups" not in _names(repo / "bad")
    (repo / "packages").rename(repo / "good")
    (repo / "bad").rename(repo / "packages")
    with pytest.raises(WheelError, match=r"does not install into a fresh Python 3\.10.*groups"):
        prove(repo, ["entry_mod"], "3.10")


def test_prove_says_so_where_the_target_is_not_here(tmp_path):
    proof = prove(tmp_path, ["x"], "3.99")
    assert not proof.ran and proof.note.startswith("NOT PROVEN: Python 3.99, the target, is not on this machine")
    other = prove(tmp_path, ["x"], "3.10", ("macosx_11_0_arm64",))
    assert not other.ran and "target platform (darwin arm64) is not this machine's" in other.note
