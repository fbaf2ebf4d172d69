"""Hub dataset ids, in both repo kinds, with the ``datasets`` this project installs (>= 4).

- A *plain data repo* (parquet or webdataset files, splits from the card or the file names)
  is read by ``datasets.load_dataset(id, split=..., streaming=True)``.
- A *loading-script repo* (``NAME.py`` at its root, as ``usm3d/hoho25k`` and
  ``usm3d/hoho22k_2026_trainval`` are) cannot be: ``datasets`` 4 removed loading scripts and
  raises ``RuntimeError: Dataset scripts are no longer supported``. Its data files (tar
  shards, parquet) are read straight from the repo instead, streamed through
  ``huggingface_hub.HfFileSystem`` and decoded by our own readers; no remote code runs. The
  split of each file comes from its path (``sources.split_of``; no split token: ``train``).
- ``trust_remote_code=True`` (``--trust-remote-code``) runs the organisers' script through
  ``datasets.load_dataset(..., trust_remote_code=True)`` only where that still exists
  (``datasets`` < 4). We chose this: by default no downloaded code is executed and every
  source, hub or ``/tmp/data``, goes through the same member mapping, so what ``inspect``
  shows is what the entry reads; the flag is there to compare against the organisers'
  decoding on an old ``datasets``. With ``datasets`` >= 4 the flag is ignored, with a warning.

Tokens come from the usual places (``HF_TOKEN``, the saved ``hf auth login``, or an explicit
``token``, e.g. ``params.json``'s) and are never logged. Refused access (gated, private,
missing repo or revision, no connection) is a one-line ``DataError`` naming the dataset page.
"""
from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from typing import Any, Iterator
from urllib.parse import quote

from .members import canonical_row
from .names import DataError
from .shards import is_parquet, read_parquet, read_tar
from .sources import DATA_SUFFIXES, canonical_split, natural_key, several_splits_error, split_of

log = logging.getLogger("s23dr.data")
for _client in ("httpx", "httpx2"):  # one INFO line per HTTP request otherwise
    logging.getLogger(_client).setLevel(logging.WARNING)

HUB_PAGE = "https://huggingface.co/datasets/{repo}"
#: read block of a streamed hub file
STREAM_BLOCK = 8 << 20


@dataclass(frozen=True)
class HubRepo:
    """A hub dataset repo at one revision: its files, and its loading script if it has one."""

    repo_id: str
    revision: str | None
    files: tuple[str, ...]
    token: str | None = None

    @property
    def script(self) -> str | None:
        """``NAME.py`` at the root: what ``datasets`` 4 refuses to load."""
        name = f"{self.repo_id.rsplit('/', 1)[-1]}.py"
        return name if name in self.files else None

    @property
    def data_files(self) -> list[str]:
        return sorted((f for f in self.files if f.endswith(DATA_SUFFIXES)), key=natural_key)

    def splits(self) -> dict[str, list[str]]:
        """Data files by split, read off their paths."""
        out: dict[str, list[str]] = {}
        for f in self.data_files:
            out.setdefault(split_of(f) or "train", []).append(f)
        return out

    def files_of(self, split: str | None) -> tuple[str, list[str]]:
        """``(split, files)``; ``split`` None is allowed only when the repo has one split."""
        splits = self.splits()
        if not splits:
            raise DataError(f"{self.repo_id} holds no .tar or .parquet data files")
        if split is None:
            if len(splits) > 1:
                raise several_splits_error(self.repo_id, splits)
            split = next(iter(splits))
        want = canonical_split(split)
        if want not in splits:
            raise DataError(f"{self.repo_id} has no split {split!r} (its splits: {', '.join(sorted(splits))})")
        return want, splits[want]

    def url(self, path: str) -> str:
        """The ``HfFileSystem`` path of one of its files."""
        rev = f"@{quote(self.revision, safe='')}" if self.revision else ""
        return f"datasets/{self.repo_id}{rev}/{path}"


def resolve_token(token: str | None = None) -> str | None:
    """An explicit token, else ``HF_TOKEN`` or the saved login (``huggingface_hub.get_token``)."""
    if token:
        return token
    from huggingface_hub import get_token

    return get_token()


@contextlib.contextmanager
def hub_errors(repo_id: str, revision: str | None = None) -> Iterator[None]:
    """Turn the hub client's errors into one-line ``DataError``s that say what to do."""
    from datasets.exceptions import DatasetNotFoundError
    from huggingface_hub import errors

    page = HUB_PAGE.format(repo=repo_id)
    try:
        yield
    except errors.GatedRepoError as exc:
        raise DataError(f"access to the gated dataset {repo_id} was refused: accept its terms at {page} "
                        f"with your account, then log in (`hf auth login`) or set HF_TOKEN "
                        f"(HTTP {_status(exc)})") from None
    except errors.RevisionNotFoundError:
        raise DataError(f"{repo_id} has no revision {revision!r} ({page})") from None
    except errors.RepositoryNotFoundError as exc:
        raise DataError(f"dataset {repo_id} was not found, or it is private and this token cannot read it "
                        f"({page}; log in with `hf auth login` or set HF_TOKEN) (HTTP {_status(exc)})") from None
    except DatasetNotFoundError as exc:  # datasets' own word for gated, private and missing repos
        if "gated" in str(exc):
            raise DataError(f"access to the gated dataset {repo_id} was refused: accept its terms at {page} "
                            f"with your account, then log in (`hf auth login`) or set HF_TOKEN") from None
        raise DataError(f"dataset {repo_id} was not found, or it is private and this token cannot read it "
                        f"({page}; log in with `hf auth login` or set HF_TOKEN)") from None
    except errors.OfflineModeIsEnabled:
        raise DataError(f"cannot read {repo_id}: HF_HUB_OFFLINE is set") from None
    except errors.HfHubHTTPError as exc:
        if _status(exc) in (401, 403):
            raise DataError(f"access to {repo_id} was refused (HTTP {_status(exc)}): accept its terms at {page} "
                            f"and log in (`hf auth login`) or set HF_TOKEN") from None
        raise DataError(f"the hub answered HTTP {_status(exc)} for {repo_id}: {_first_line(exc)}") from None
    except (ConnectionError, OSError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"cannot reach the hub for {repo_id} ({type(exc).__name__}: {_first_line(exc)})") from None
    except Exception as exc:
        if type(exc).__module__.startswith("httpx"):  # connection refused, timeouts
            raise DataError(f"cannot reach the hub for {repo_id} ({type(exc).__name__}: {_first_line(exc)})") from None
        raise


def _status(exc: Exception) -> int | None:
    response = getattr(exc, "response", None)
    return getattr(response, "status_code", None)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def open_repo(repo_id: str, revision: str | None = None, token: str | None = None) -> HubRepo:
    """List a dataset repo's files at ``revision`` (default branch when None)."""
    from huggingface_hub import HfApi

    token = resolve_token(token)
    with hub_errors(repo_id, revision):
        files = HfApi().list_repo_files(repo_id, repo_type="dataset", revision=revision, token=token)
    return HubRepo(repo_id, revision, tuple(files), token)


def hub_dataset(repo_id: str, split: str | None = None, revision: str | None = None, token: str | None = None,
                trust_remote_code: bool = False, encoded: bool = False):
    """A ``datasets.IterableDataset`` of canonical rows of one split of a hub dataset
    (``encoded``: image files stay bytes, ``members`` docstring)."""
    import datasets

    repo = open_repo(repo_id, revision, token)
    old_datasets = int(datasets.__version__.split(".")[0]) < 4
    if repo.script and trust_remote_code and old_datasets:
        log.warning("%s: running its loading script %s (--trust-remote-code, datasets %s)",
                    repo_id, repo.script, datasets.__version__)
        return _with_datasets(repo, split, trust_remote_code=True, encoded=encoded)
    if trust_remote_code:
        log.warning("--trust-remote-code ignored: datasets %s has no loading scripts; %s is read %s",
                    datasets.__version__, repo_id,
                    "from its data files" if repo.script else "as a plain data repo")
    if repo.script is None:
        return _with_datasets(repo, split, encoded=encoded)
    split, files = repo.files_of(split)
    log.info("%s is a loading-script repo (%s): reading its %d %s files of split %s directly",
             repo_id, repo.script, len(files), split, split)
    return datasets.IterableDataset.from_generator(iter_hub_files, gen_kwargs={
        "files": files, "repo_id": repo.repo_id, "revision": repo.revision, "token": repo.token, "encoded": encoded})


def _with_datasets(repo: HubRepo, split: str | None, trust_remote_code: bool = False, encoded: bool = False):
    import datasets

    kw: dict[str, Any] = {"revision": repo.revision, "token": repo.token, "streaming": True}
    if trust_remote_code:
        kw["trust_remote_code"] = True
    with hub_errors(repo.repo_id, repo.revision):
        if split is None:
            parts = datasets.load_dataset(repo.repo_id, **kw)
            names = list(parts)
            if len(names) > 1:
                raise several_splits_error(repo.repo_id, names)
            ds = parts[names[0]]
        else:
            names = _split_names(repo, kw)
            match = [n for n in names if canonical_split(n) == canonical_split(split)] if names else [split]
            if not match:
                raise DataError(f"{repo.repo_id} has no split {split!r} (its splits: {', '.join(names)})")
            ds = datasets.load_dataset(repo.repo_id, split=match[0], **kw)
    log.info("%s: split %s through datasets.load_dataset(streaming=True)", repo.repo_id,
             split or names[0])
    if encoded:  # images as {"bytes", "path"}, not PIL: decoded in the workers (Scene.from_row)
        ds = ds.decode(False)
    return ds.map(canonical_row, remove_columns=ds.column_names, fn_kwargs={"encoded": encoded})


def _split_names(repo: HubRepo, kw: dict[str, Any]) -> list[str]:
    import datasets

    try:
        return list(datasets.get_dataset_split_names(repo.repo_id, **{k: v for k, v in kw.items()
                                                                       if k != "streaming"}))
    except Exception as exc:  # no split info: let load_dataset decide
        log.debug("%s: no split names (%s)", repo.repo_id, exc)
        return []


def iter_hub_files(files: list[str], repo_id: str, revision: str | None = None,
                   token: str | None = None, encoded: bool = False) -> Iterator[dict]:
    """Canonical rows of hub data files, each streamed through ``HfFileSystem``."""
    from huggingface_hub import HfFileSystem

    hub = HubRepo(repo_id, revision, (), token)
    fs = HfFileSystem(token=token)
    for path in files:
        where = f"hf://{hub.url(path)}"
        log.info("streaming %s", where)
        with hub_errors(hub.repo_id, hub.revision), fs.open(hub.url(path), "rb", block_size=STREAM_BLOCK) as f:
            yield from (read_parquet(f, where, encoded) if is_parquet(path) else read_tar(f, where, encoded))
