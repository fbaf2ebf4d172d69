"""What a source argument names, and which of its files belong to a split.

A source is a local file, folder or glob of data files (``.tar`` shards or ``.parquet``), the
competition's ``/tmp/data`` (shards under paths with ``public`` / ``private``), or a hub
dataset id ``owner/name``. Splits are read off file paths the same way everywhere (local
folders, globs, hub repos): a path token such as ``train``, ``validation``/``val``/``dev``,
``test``, ``public`` or ``private`` (``split_of``); ``--split val`` and ``--split validation``
are the same split (``canonical_split``). A word that is no known split name matches the
path token it equals.
"""
from __future__ import annotations

import glob as globlib
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from .names import DataError

log = logging.getLogger("s23dr.data")

#: Where the competition snapshots the test repo (``docs/hoho_format.md`` §2).
COMPETITION_DATA = Path("/tmp/data")
SHARD_SUFFIXES: tuple[str, ...] = (".tar", ".tar.gz", ".tgz")
DATA_SUFFIXES: tuple[str, ...] = (*SHARD_SUFFIXES, ".parquet")
#: path tokens that name a split, and the split they name
SPLIT_NAMES: dict[str, str] = {
    "train": "train", "training": "train",
    "validation": "validation", "valid": "validation", "val": "validation", "dev": "validation",
    "test": "test", "testing": "test",
    "public": "public", "private": "private",
}
#: splits that must never be read together by accident
EXCLUSIVE_SPLITS: frozenset[str] = frozenset({"train", "validation", "test"})

_HUB_ID = re.compile(r"^[\w.-]+/[\w.-]+$")
_TOKEN = re.compile(r"[/\\._-]+")


@dataclass(frozen=True)
class Source:
    """A resolved source: ``kind`` is "hub", "local" or "competition"; ``files`` its data files."""

    kind: str
    ref: str
    files: tuple[Path, ...] = ()
    split: str | None = None

    @property
    def shards(self) -> tuple[Path, ...]:
        """The data files (tar shards or parquet files), in reading order."""
        return self.files


def canonical_split(word: str) -> str:
    """``val``/``valid``/``dev`` -> ``validation``, ``training`` -> ``train``, ...; others as given."""
    low = word.strip().lower()
    return SPLIT_NAMES.get(low, low)


def path_tokens(path: str) -> list[str]:
    """Lower-case name tokens of a path, left to right (folders, then the file name)."""
    return [t for t in _TOKEN.split(path.lower()) if t]


def split_of(path: str) -> str | None:
    """The split a data file belongs to by its path (first split token), or None."""
    for token in path_tokens(path):
        if token in SPLIT_NAMES:
            return SPLIT_NAMES[token]
    return None


def in_split(path: str, split: str) -> bool:
    """True when ``path`` has a token naming ``split`` (synonyms included)."""
    want = canonical_split(split)
    return any(SPLIT_NAMES.get(t, t) == want for t in path_tokens(path))


def several_splits_error(ref: str, splits: Iterable[str]) -> DataError:
    """The one-line error for a source of several splits read without ``--split``."""
    names = ", ".join(sorted(splits))
    return DataError(f"{ref} has several splits ({names}): choose one with --split NAME "
                     f"(e.g. --split {sorted(splits)[0]})")


def is_hub_id(text: str) -> bool:
    """``owner/name`` that is not a path on this machine."""
    return bool(_HUB_ID.match(text)) and not text.startswith((".", "~")) and not Path(text).exists()


def resolve(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None) -> Source:
    """Detect the kind of ``source`` and list its data files in reading order (none for a hub id).

    Raises ``DataError`` for a source that does not exist, holds no data file, has no file of
    ``split``, or holds several of the train/validation/test splits while ``split`` is None.
    """
    text = os.fspath(source)
    path = Path(text).expanduser()
    if path.exists():
        base = path if path.is_dir() else path.parent
        files = _files_under(path) if path.is_dir() else [path]
        kind = "local"
        if path.is_dir():
            files, kind = _competition_order(path, _one_format(text, files))
    elif any(c in text for c in "*?["):
        static = re.split(r"[*?[]", text, maxsplit=1)[0]
        base = Path(os.path.dirname(static) or ".")
        files = sorted((Path(p) for p in globlib.glob(text, recursive=True) if _is_data_file(Path(p))),
                       key=natural_key)
        if not files:
            raise DataError(f"no .tar or .parquet files match {text!r}")
        files = _one_format(text, files)
        kind = "local"
    elif is_hub_id(text):
        return Source("hub", text, split=split)
    else:
        raise DataError(f"{text!r} does not exist (and is neither a glob nor a hub id 'owner/name')")
    if not files:
        raise DataError(f"no .tar or .parquet files under {text!r}")
    rel = {f: _relative(f, base) for f in files}
    if split is not None:
        kept = [f for f in files if in_split(rel[f], split)]
        if not kept:
            found = sorted({s for f in files if (s := split_of(rel[f]))})
            raise DataError(f"no file of {text!r} belongs to split {split!r} "
                            f"(splits found in its paths: {', '.join(found) or 'none'})")
        files = kept
    elif kind == "local":
        named = {s for f in files if (s := split_of(rel[f])) in EXCLUSIVE_SPLITS}
        if len(named) > 1:
            raise several_splits_error(text, named)
    said = (text, kind, len(files), split)
    if said not in _SAID:  # once per process: a source is resolved by every reader of it
        _SAID.add(said)
        log.info("source %s: %s, %d files%s", text, kind, len(files), f" (split {split})" if split else "")
    return Source(kind, text, tuple(files), split)


_SAID: set[tuple] = set()


def list_shards(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None) -> list[Path]:
    """The data files of a local source, in reading order."""
    src = resolve(source, split)
    if src.kind == "hub":
        raise DataError(f"{src.ref!r} is a hub dataset id: its shards are not local files "
                        f"(python -m s23dr.data download {src.ref} --split SPLIT --out DIR)")
    return list(src.files)


def natural_key(path: Any) -> list[Any]:
    """Sort key putting ``shard-2`` before ``shard-10``."""
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", str(path))]


def _is_data_file(path: Path) -> bool:
    return path.is_file() and path.name.endswith(DATA_SUFFIXES) and not path.name.startswith(".")


def _one_format(ref: str, files: list[Path]) -> list[Path]:
    """The files of the more common format where a folder or glob holds both tar shards and
    parquet files (ties: the shards), as ``datasets`` infers one builder from the most common
    extension; a warning names the others (e.g. a submission written into the data folder)."""
    tables = [f for f in files if f.name.endswith(".parquet")]
    shards = [f for f in files if not f.name.endswith(".parquet")]
    if not tables or not shards:
        return files
    keep, drop = (shards, tables) if len(shards) >= len(tables) else (tables, shards)
    said = ("one format", ref, len(files))
    if said in _SAID:  # once per process, as the source line
        return keep
    _SAID.add(said)
    log.warning("%s holds %d tar shards and %d parquet files: reading the %s only (the more common format, "
                "as datasets does); not read: %s", ref, len(shards), len(tables),
                "tar shards" if keep is shards else "parquet files", ", ".join(str(f) for f in drop[:5])
                + (f" and {len(drop) - 5} more" if len(drop) > 5 else ""))
    return keep


def _files_under(root: Path) -> list[Path]:
    """Data files below ``root``, not those in a ``.cache`` folder below it (``huggingface_hub``'s
    metadata of a downloaded repo); ``root`` itself may lie in one (``~/.cache/s23dr/demo``)."""
    return sorted((p for p in root.rglob("*") if _is_data_file(p) and ".cache" not in p.relative_to(root).parts),
                  key=natural_key)


def _relative(path: Path, base: Path) -> str:
    try:
        return str(path.relative_to(base))
    except ValueError:
        return path.name


def _competition_order(root: Path, files: list[Path]) -> tuple[list[Path], str]:
    """Public files, then private ones, then others; kind "competition" if any matched."""
    groups: dict[str, list[Path]] = {"public": [], "private": [], "other": []}
    for f in files:
        tokens = path_tokens(str(f.relative_to(root)))
        groups["public" if "public" in tokens else "private" if "private" in tokens else "other"].append(f)
    if not groups["public"] and not groups["private"]:
        return files, "local"
    if groups["other"]:
        log.warning("%s: %d files are neither public nor private; read after them: %s",
                    root, len(groups["other"]), [str(p) for p in groups["other"]])
    said = (str(root), len(groups["public"]), len(groups["private"]))
    if said not in _SAID:
        _SAID.add(said)
        log.info("%s: competition layout, %d public + %d private files", root,
                 len(groups["public"]), len(groups["private"]))
    return groups["public"] + groups["private"] + groups["other"], "competition"
