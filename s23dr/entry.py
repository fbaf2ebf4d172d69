"""The entry contract: the layout of a weights folder and its ``entry.json``, read and written here only.

A weights folder is an *entry*, what ``script.py`` runs (``--weights DIR``; the repository's
``weights/`` by default)::

    entry.json                       which method runs, over which Stage-1 route, why, and the
                                     test data's member names (``Entry``)
    vertex_net.{safetensors,json}    the nets (safetensors + a JSON config each)
    edge_net.{safetensors,json}
    pointnet_tuned.json              the tuned thresholds of the ``pointnet*-tuned`` methods
    baseline_tuned.json              the tuned baseline's parameters (also the sparse-scene fallback)
    recipe.json                      how the retrain recipe made it (settings, data, times, versions)
    vote/vote_net.{safetensors,json} the vote net, for a Stage-1 route with learned vote candidates

The repository's ``weights/`` holds its folders by role: the shipped entry at the top
(``DEFAULT_WEIGHTS``), the nets of the paper's ablation (COLMAP-only Stage 1) in
``weights/ablation/`` (``ABLATION``), research nets no entry runs under ``weights/research/``
(``RESEARCH``).

Which folder the methods read is ``weights_dir()``; ``use_weights(DIR)`` (or the ``weights_folder``
context) chooses another for this process and the worker processes it starts later: the choice
travels in the environment variable ``S23DR_WEIGHTS``, which only this module reads and writes.
``net_stem`` is the one rule that finds a net by name.
"""
from __future__ import annotations

import dataclasses
import json
import os
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
ABLATION = DEFAULT_WEIGHTS / "ablation"
RESEARCH = DEFAULT_WEIGHTS / "research"
WEIGHTS_ENV = "S23DR_WEIGHTS"

ENTRY_JSON = "entry.json"
RECIPE_JSON = "recipe.json"
THRESHOLDS_JSON = "pointnet_tuned.json"
BASELINE_JSON = "baseline_tuned.json"
VERTEX_NET = "vertex_net"
EDGE_NET = "edge_net"
VOTE_NET = "vote/vote_net"
NET_SUFFIXES = (".safetensors", ".json")

#: called with the new folder whenever ``use_weights`` changes it (the runner drops the method
#: instances it built with the previous folder's weights)
ON_CHANGE: list[Callable[[Path], None]] = []


class EntryError(ValueError):
    """An ``entry.json`` that cannot be read as an entry; the message names the file and the fault."""


@dataclass(frozen=True)
class Entry:
    """What ``entry.json`` says."""

    method: str | None = None  # the registered method ``script.py`` runs by default (None: its own choice)
    #: the Stage-1 route the nets were trained on (a key of ``pointnet.stage1.ROUTES``; None: the method's own)
    stage1: str | None = None
    why: str = ""  # how the entry was made and chosen, in a sentence or two (the model card shows it)
    members: str | None = None  # the ``--members`` value of the test data's layout (``s23dr.submit build``)


# --------------------------------------------------------------------------- which folder

def weights_dir() -> Path:
    """The folder the methods read their weights from (``DEFAULT_WEIGHTS`` unless ``use_weights``)."""
    return Path(os.environ.get(WEIGHTS_ENV) or DEFAULT_WEIGHTS)


def use_weights(folder: str | os.PathLike | None) -> Path:
    """Read the methods' weights from ``folder`` from now on, here and in worker processes started
    later (``None``: ``DEFAULT_WEIGHTS`` again); ``FileNotFoundError`` for a folder that is not there."""
    if folder is None:
        os.environ.pop(WEIGHTS_ENV, None)
    else:
        path = Path(folder).expanduser().resolve()
        if not path.is_dir():
            raise FileNotFoundError(f"weights folder {path} does not exist")
        os.environ[WEIGHTS_ENV] = str(path)
    now = weights_dir()
    for callback in ON_CHANGE:
        callback(now)
    return now


@contextmanager
def weights_folder(folder: str | os.PathLike | None) -> Iterator[Path]:
    """``use_weights(folder)`` for the duration of a ``with`` block, then the previous folder again."""
    previous = os.environ.get(WEIGHTS_ENV)
    try:
        yield use_weights(folder)
    finally:
        use_weights(previous)


def weights_file(name: str, folder: Path | None = None) -> Path:
    """``name`` (one of the layout's files) in ``folder``, default ``weights_dir()``."""
    return (folder if folder is not None else weights_dir()) / name


def net_stem(path_or_name: str | os.PathLike) -> Path:
    """The stem of a net (``STEM.safetensors`` + ``STEM.json``; a suffix given is dropped): an absolute
    path as it is; a relative one where its JSON is, trying the working folder, then ``weights_dir()``,
    then ``RESEARCH``; as given when none holds it (loading it then says what is missing)."""
    p = Path(path_or_name)
    if p.suffix in NET_SUFFIXES:
        p = p.with_suffix("")
    if p.is_absolute():
        return p
    for candidate in (p, weights_dir() / p, RESEARCH / p):
        if candidate.with_suffix(".json").exists():
            return candidate
    return p


# --------------------------------------------------------------------------- entry.json

def read_entry(folder: Path | None = None) -> Entry:
    """The ``Entry`` of ``folder`` (default ``weights_dir()``); ``Entry()`` where it has no ``entry.json``;
    ``EntryError`` for one that is not a JSON object of the known keys with string values."""
    path = weights_file(ENTRY_JSON, folder)
    if not path.is_file():
        return Entry()
    try:
        raw = json.loads(path.read_text())
    except ValueError as exc:
        raise EntryError(f"{path} is not JSON: {exc}") from None
    known = {f.name for f in dataclasses.fields(Entry)}
    if not isinstance(raw, dict) or set(raw) - known:
        extra = sorted(set(raw) - known) if isinstance(raw, dict) else type(raw).__name__
        raise EntryError(f"{path}: not an entry (unknown {extra}; the keys are {', '.join(sorted(known))})")
    bad = [k for k, v in raw.items() if v is not None and not isinstance(v, str)]
    if bad:
        raise EntryError(f"{path}: {', '.join(bad)} must be strings")
    return Entry(**{k: v for k, v in raw.items() if v is not None})


def write_entry(folder: Path, entry: Entry) -> Path:
    """Write ``entry`` as ``folder/entry.json`` (atomically; defaults left out, so older readers agree)."""
    doc = {f.name: getattr(entry, f.name) for f in dataclasses.fields(Entry)
           if getattr(entry, f.name) != f.default}
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ENTRY_JSON
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)
    return path


# --------------------------------------------------------------------------- the files

def net_files(folder: Path, name: str) -> tuple[Path, ...]:
    """The two files of the net ``name`` in ``folder``."""
    return tuple((folder / name).with_suffix(s) for s in NET_SUFFIXES)


def required_files(method: str) -> tuple[str, ...]:
    """The files of the layout (relative paths) that ``method`` reads from its weights folder."""
    if method.startswith("pointnet"):
        nets = () if method == "pointnet-noclass" else tuple(
            f"{n}{s}" for n in (VERTEX_NET, EDGE_NET) for s in NET_SUFFIXES
            if method != "pointnet-vertexclass" or n == VERTEX_NET)
        tuned = (THRESHOLDS_JSON, BASELINE_JSON) if method.endswith("-tuned") else ()
        return nets + tuned
    return (BASELINE_JSON,) if method == "baseline-tuned" else ()


def missing_files(folder: Path, method: str) -> list[str]:
    """``required_files(method)`` that ``folder`` lacks."""
    return [name for name in required_files(method) if not (folder / name).is_file()]


def entry_files(folder: Path) -> list[Path]:
    """The files of ``folder`` an entry reads (what a submission ships): its JSON files and nets at the
    top, and the vote net where it has one."""
    top = sorted(p for p in folder.glob("*") if p.is_file() and p.suffix in NET_SUFFIXES)
    vote = [p for p in net_files(folder, VOTE_NET) if p.is_file()]
    return top + vote
