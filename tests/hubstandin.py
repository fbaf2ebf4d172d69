"""A faithful local stand-in of the Hugging Face Hub for end-to-end tests.

The real clients (``huggingface_hub``: ``HfApi``, ``HfFileSystem``, ``hf_hub_download``,
``snapshot_download``, ``create_repo``, ``upload_file``, ``upload_folder``;
``datasets.load_dataset(..., streaming=True)``) are routed here by their own means:
``HF_ENDPOINT`` plus tmp ``HF_HOME``/``HF_HUB_CACHE``/``HF_DATASETS_CACHE``, set in the environment
of a subprocess (``StandinHub.env``). Nothing of the project is patched.

What is served (the subset of the Hub HTTP API these clients call, model and dataset repos;
``{type}`` is ``models`` or ``datasets``, ``{prefix}`` is empty for a model, ``datasets/`` for a dataset):

- ``GET /api/{type}/{repo}[/revision/{rev}]``: repo info (``id``, ``sha``, ``siblings``,
  ``cardData`` from the README's YAML, ``gated``, ``private``, ``lastModified``, ...).
- ``GET /api/{type}/{repo}/tree/{rev}[/{path}]``: ``recursive``/``expand``, cursor pagination
  through a ``Link: <...>; rel="next"`` header (``page_size`` entries, 50 with ``expand``).
- ``POST /api/{type}/{repo}/paths-info/{rev}`` (form or JSON body), ``GET .../refs``,
  ``GET .../commits/{rev}`` (the parent chain), ``GET /api/whoami-v2``.
- ``HEAD``/``GET /{prefix}{repo}/resolve/{rev}/{path}``: small text files answered directly
  (``ETag`` = git blob id); LFS files answered with a 302 to ``/repos/{repo}/{sha256}`` on a second
  "CDN" server (another port, so ``httpx`` drops the ``Authorization`` header as it does for the
  real CDN) with ``X-Linked-Etag``/``X-Linked-Size``. Both carry ``X-Repo-Commit``,
  ``Accept-Ranges: bytes`` and honour ``Range`` (206 / 416).
- Revisions: ``main`` plus any extra branch/tag (``refs/convert/parquet`` included), addressed by
  name (URL-encoded ``refs%2Fconvert%2Fparquet`` or not) or by their fake 40-hex commit sha (any
  commit of the history, not only branch heads).
- Writes, as ``create_repo`` / ``upload_file`` / ``upload_folder`` send them:
  ``POST /api/repos/create`` (JSON ``name``, ``organization``, ``type``, ``visibility``/``private``:
  an empty repo whose "initial commit" holds the Hub's ``.gitattributes``; 409 when it exists);
  ``POST /api/validate-yaml`` (the README card); ``POST /api/{type}/{repo}/preupload/{rev}``
  (``uploadMode`` "lfs" for a path the revision's ``.gitattributes`` puts in LFS or a file of
  10 MiB or more, else "regular"; ``oid`` of the file already there, ``shouldIgnore`` false);
  the LFS batch API ``POST /{prefix}{repo}.git/info/lfs/objects/batch`` (``transfer`` "basic":
  an ``upload`` action, a ``PUT`` to ``/lfs-upload/...`` on the CDN server that checks size and
  sha256, and a ``verify`` action ``POST .../objects/verify``; an object the repo already holds
  gets no action) and ``POST /api/{type}/{repo}/commit/{branch}`` (NDJSON ``header``, ``file``
  (base64), ``lfsFile``, ``deletedFile``, ``deletedFolder``: a new commit whose parent is the
  branch head, every untouched file kept).
- Errors as the Hub sends them (``X-Error-Code``/``X-Error-Message`` + JSON ``error``): unknown or
  private repo -> 401 ``RepoNotFound`` (no token) / 404 (token); gated repo file without access ->
  401 ``GatedRepo`` (no token) / 403 ``GatedRepo`` (other token), while its metadata (info, tree)
  and its ``README.md``/``.gitattributes`` stay public; unknown revision -> 404
  ``RevisionNotFound``; unknown file -> 404 ``EntryNotFound``; an ``lfsFile`` whose object was
  never uploaded, or a regular file of 10 MiB or more -> 400; a stale ``parentCommit`` -> 412.
  Any other route is answered 404 and listed in ``unserved``.

Xet: the stand-in serves no Xet storage (no ``xet-write-token``, no CAS). ``huggingface_hub`` 2.7
with ``hf_xet`` installed does not ask the server: it uploads every "lfs" file through Xet and
never falls back to the LFS batch API, so ``env()`` sets its own switch ``HF_HUB_DISABLE_XET=1``
(``env(xet=True)`` leaves it out: an upload then stops at the unserved ``xet-write-token`` route).

Auth model: any bearer token is the user ``standin-user`` (role "write"). Reading a gated/private
repo needs the token given in ``add_dataset``/``add_model`` or the one that created it; creating a
repo, preuploading, LFS batch/verify and committing need a token (401 without) and, but for
creating, the repo owner's (403 for another; a repo added without a token has no owner). Tokens
are kept in memory only: never logged, never in ``records``, never on disk.

Storage: files are content-addressed under ``root/store`` (``blobs/{git blob id}`` for regular
files, ``lfs/{sha256}`` for LFS objects); every commit is an in-memory file map onto them (or onto
the folders given to ``add_*``), so what a push stored comes back byte-identical.

``env()`` also points ``HTTP(S)_PROXY`` at the stand-in (with ``NO_PROXY=127.0.0.1``): a request
to any other host (e.g. ``datasets``' download counter on S3) never leaves the machine, it is
answered 403 and listed in ``escaped``. The dataset viewer (``datasets-server.{host}``, which
``datasets`` asks for a parquet export) is answered 404, as for a dataset without export.

The repo builders ``make_script_repo`` / ``make_parquet_repo`` write foreign layouts (a
loading-script repo like ``usm3d/hoho25k`` with webdataset tars, and a plain parquet repo) with
``tarfile`` / ``datasets`` only, never with ``s23dr.data``.
"""
from __future__ import annotations

import base64
import binascii
import hashlib
import io
import json
import os
import re
import tarfile
import threading
from dataclasses import dataclass, field as _field
from datetime import datetime, timezone
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Iterable, Mapping
from urllib.parse import parse_qs, unquote, urlencode, urlsplit

__all__ = [
    "StandinHub",
    "Request",
    "fake_sha",
    "hub_gitattributes",
    "make_script_repo",
    "make_parquet_repo",
    "parquet_features",
    "row_to_template2024",
    "row_to_webdataset",
]

LAST_MODIFIED = "2025-03-01T12:00:00.000Z"
LFS_THRESHOLD = 10 * 1024 * 1024
#: Extensions tracked by LFS in the Hub's default ``.gitattributes`` for dataset repos (subset).
LFS_SUFFIXES = (
    ".7z", ".arrow", ".bin", ".bz2", ".gz", ".h5", ".jpeg", ".jpg", ".lz4", ".npy", ".npz",
    ".parquet", ".pickle", ".pkl", ".png", ".pt", ".rar", ".safetensors", ".tar", ".tgz",
    ".tif", ".tiff", ".webp", ".xz", ".zip", ".zst", ".wav", ".mp3", ".flac",
)
#: Files of a gated repo that anyone may read (the card must be readable before asking access).
PUBLIC_IN_GATED = ("README.md", ".gitattributes")
REPO_TYPES = ("model", "dataset")
_URL_PREFIX = {"model": "", "dataset": "datasets/"}
_PROXY_VARS = ("http_proxy", "https_proxy", "all_proxy", "no_proxy")
_NOT_FOUND = "Sorry, we can't find the page you are looking for."
_UNAUTHENTICATED = "Invalid username or password."
USER = "standin-user"

#: The LFS patterns of the ``.gitattributes`` the Hub writes into a new model repo.
_MODEL_LFS = (
    "*.7z", "*.arrow", "*.bin", "*.bz2", "*.ckpt", "*.ftz", "*.gz", "*.h5", "*.joblib", "*.lfs.*",
    "*.mlmodel", "*.model", "*.msgpack", "*.npy", "*.npz", "*.onnx", "*.ot", "*.parquet", "*.pb",
    "*.pickle", "*.pkl", "*.pt", "*.pth", "*.rar", "*.safetensors", "saved_model/**/*", "*.tar.*",
    "*.tar", "*.tflite", "*.tgz", "*.wasm", "*.xz", "*.zip", "*.zst", "*tfevents*",
)
#: What a new dataset repo's ``.gitattributes`` adds to the model one.
_DATASET_LFS = (
    ("", ("*.lz4", "*.mds")),
    ("# Audio files - uncompressed", ("*.pcm", "*.sam", "*.raw")),
    ("# Audio files - compressed", ("*.aac", "*.flac", "*.mp3", "*.ogg", "*.wav")),
    ("# Image files - uncompressed", ("*.bmp", "*.gif", "*.png", "*.tiff")),
    ("# Image files - compressed", ("*.jpg", "*.jpeg", "*.webp")),
    ("# Video files - compressed", ("*.mp4", "*.webm")),
)
_LFS_ATTRS = " filter=lfs diff=lfs merge=lfs -text\n"


def fake_sha(*parts: str) -> str:
    """A stable fake 40-hex git id derived from ``parts``."""
    return hashlib.sha1("\0".join(parts).encode()).hexdigest()


def hub_gitattributes(repo_type: str = "model") -> str:
    """The ``.gitattributes`` the Hub's "initial commit" writes into a new ``repo_type`` repo (its
    patterns; a dataset's extras come after the model list here)."""
    text = "".join(p + _LFS_ATTRS for p in _MODEL_LFS)
    if repo_type == "dataset":
        for title, patterns in _DATASET_LFS:
            text += (title + "\n" if title else "") + "".join(p + _LFS_ATTRS for p in patterns)
    return text


def _git_blob_id(data: bytes) -> str:
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def _lfs_pointer(sha256: str, size: int) -> bytes:
    return f"version https://git-lfs.github.com/spec/v1\noid sha256:{sha256}\nsize {size}\n".encode()


def _repo_object_id(kind: str, repo_id: str) -> str:
    """The Hub's 24-hex ``_id`` of a repo (a dataset's as it always was here)."""
    return (fake_sha("id", repo_id) if kind == "dataset" else fake_sha("id", kind, repo_id))[:24]


def _now() -> str:
    t = datetime.now(timezone.utc)
    return t.strftime("%Y-%m-%dT%H:%M:%S.") + f"{t.microsecond // 1000:03d}Z"


# ----------------------------------------------------------------------------- .gitattributes


def _attr_regex(pattern: str) -> re.Pattern[str]:
    """A ``.gitattributes`` pattern as a regex over repo paths: a pattern with no ``/`` matches the
    base name at any depth, one with a ``/`` is anchored at the root (``**`` spans folders)."""
    anchored = "/" in pattern.rstrip("/")
    p, out, i = pattern.strip("/"), "", 0
    while i < len(p):
        if p.startswith("**/", i):
            out, i = out + "(?:.*/)?", i + 3
        elif p.startswith("/**", i) and i + 3 == len(p):
            out, i = out + "/.*", i + 3
        elif p.startswith("**", i):
            out, i = out + ".*", i + 2
        elif p[i] == "*":
            out, i = out + "[^/]*", i + 1
        elif p[i] == "?":
            out, i = out + "[^/]", i + 1
        elif p[i] == "[" and p.find("]", i + 2) > 0:
            j = p.find("]", i + 2)
            cls = p[i + 1:j]
            out, i = out + "[" + ("^" + cls[1:] if cls.startswith("!") else cls) + "]", j + 1
        else:
            out, i = out + re.escape(p[i]), i + 1
    return re.compile(out if anchored else "(?:.*/)?" + out)


def _lfs_rules(text: str) -> list[tuple[re.Pattern[str], bool]]:
    """The ``filter`` rules of a ``.gitattributes`` (later rules win, as in git)."""
    rules = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        pattern, *attrs = line.split()
        for a in attrs:
            if a == "filter=lfs":
                rules.append((_attr_regex(pattern), True))
            elif a in ("-filter", "!filter") or (a.startswith("filter=") and a != "filter=lfs"):
                rules.append((_attr_regex(pattern), False))
    return rules


def _in_lfs(rules: list[tuple[re.Pattern[str], bool]], path: str) -> bool:
    lfs = False
    for rx, value in rules:
        if rx.fullmatch(path):
            lfs = value
    return lfs


# ----------------------------------------------------------------------------- repo model


@dataclass(frozen=True)
class _File:
    path: str
    size: int
    blob_id: str  # git blob id of the content (or of the LFS pointer)
    sha256: str | None  # LFS oid, None for a regular git file
    source: Path
    pointer_size: int = 0


def _regular(path: str, data: bytes, source: Path) -> _File:
    return _File(path, len(data), _git_blob_id(data), None, source)


def _lfs(path: str, sha256: str, size: int, source: Path) -> _File:
    pointer = _lfs_pointer(sha256, size)
    return _File(path, size, _git_blob_id(pointer), sha256, source, len(pointer))


@dataclass
class _Revision:
    """A commit: its file map (a snapshot) and what it says of itself."""

    name: str  # the branch/tag it was made on (or is served as)
    sha: str
    files: dict[str, _File]
    dirs: set[str]
    card_data: dict[str, Any]
    title: str = "Upload dataset"
    message: str = ""
    date: str = LAST_MODIFIED
    parent: str | None = None
    added: tuple[str, ...] = ()
    modified: tuple[str, ...] = ()
    deleted: tuple[str, ...] = ()

    def tree_id(self, d: str) -> str:
        return fake_sha("tree", self.sha, d)


@dataclass
class _Repo:
    kind: str  # "model" or "dataset"
    repo_id: str
    gated: bool | str
    private: bool
    token: str | None  # the token that reads a gated/private repo and owns it (may write)
    revisions: dict[str, _Revision]  # refs: branch/tag name -> head
    history: dict[str, _Revision] = _field(default_factory=dict)  # every commit, by sha
    lfs_objects: dict[str, Path] = _field(default_factory=dict)  # LFS objects the repo holds: sha256 -> file
    created_at: str = LAST_MODIFIED

    def find_revision(self, rev: str) -> _Revision | None:
        if rev in self.revisions:
            return self.revisions[rev]
        for r in self.history.values():
            if len(rev) >= 7 and r.sha.startswith(rev.lower()):
                return r
        return None

    @property
    def url_path(self) -> str:
        return _URL_PREFIX[self.kind] + self.repo_id


def _layout(files: Mapping[str, _File]) -> tuple[set[str], dict[str, Any]]:
    """The folders of a file map and the card data of its ``README.md``."""
    dirs: set[str] = set()
    for rel in files:
        parent = rel.rpartition("/")[0]
        while parent and parent not in dirs:
            dirs.add(parent)
            parent = parent.rpartition("/")[0]
    card: dict[str, Any] = {}
    if "README.md" in files:
        try:
            card = _card_yaml(files["README.md"].source.read_text(encoding="utf-8"))
        except Exception:  # a card the Hub could not parse has no card data
            card = {}
    return dirs, card


def _scan(repo_id: str, name: str, folder: Path, title: str = "Upload dataset") -> _Revision:
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"not a folder: {folder}")
    files: dict[str, _File] = {}
    for p in sorted(folder.rglob("*")):
        if not p.is_file() or ".git" in p.relative_to(folder).parts:
            continue
        rel = p.relative_to(folder).as_posix()
        data = p.read_bytes()
        if rel.lower().endswith(LFS_SUFFIXES) or len(data) >= LFS_THRESHOLD:
            files[rel] = _lfs(rel, hashlib.sha256(data).hexdigest(), len(data), p)
        else:
            files[rel] = _regular(rel, data, p)
    sha = fake_sha("commit", repo_id, name, *(f"{f.path}:{f.blob_id}" for f in files.values()))
    dirs, card = _layout(files)
    return _Revision(name, sha, files, dirs, card, title=title, added=tuple(files))


def _card_yaml(text: str) -> dict[str, Any]:
    import yaml

    m = re.match(r"^---\s*\n(.*?\n)---\s*(\n|$)", text, re.S)
    if not m:
        return {}
    data = yaml.safe_load(m.group(1))
    return data if isinstance(data, dict) else {}


def _valid_path(path: Any) -> str:
    """A repo path as a commit may name it (400 otherwise)."""
    if not isinstance(path, str) or not path or path.startswith("/") or path.endswith("/") \
            or any(s in ("", ".", "..") for s in path.split("/")) or path.split("/")[0] == ".git":
        raise _Reply(400, message=f"Invalid path in commit: {path!r}")
    return path


@dataclass(frozen=True)
class Request:
    """One request the stand-in saw (never its token)."""

    method: str
    path: str  # URL-decoded path, without query
    query: str
    had_auth: bool
    status: int
    server: str  # "hub", "cdn" or "proxy"
    range: str | None = None
    repo_id: str | None = None
    file: str | None = None  # repo file whose content this request transferred (GET 200/206)
    raw_path: str = ""  # the path as sent (revisions URL-encoded, e.g. refs%2Fconvert%2Fparquet)
    repo_type: str | None = None  # "model" or "dataset" when the route names a repo
    route: str | None = None  # the route that answered (e.g. "api.commit"); None: unserved


class _Reply(Exception):
    def __init__(self, status: int, headers: dict[str, str] | None = None, body: bytes = b"",
                 error_code: str | None = None, message: str | None = None, extra: dict[str, Any] | None = None):
        super().__init__(status)
        self.status, self.headers, self.body = status, dict(headers or {}), body
        if message is not None:
            self.headers.setdefault("Content-Type", "application/json; charset=utf-8")
            self.headers["X-Error-Message"] = message
            self.body = json.dumps({"error": message, **(extra or {})}).encode()
        if error_code is not None:
            self.headers["X-Error-Code"] = error_code


# ----------------------------------------------------------------------------- the server


class StandinHub:
    """Context manager serving model and dataset repos on 127.0.0.1 like the Hugging Face Hub.

    ``with StandinHub(tmp_path / "hub") as hub: hub.add_dataset("o/n", folder)``; run the clients in
    a subprocess with ``env=hub.env()``. ``root`` holds the tmp ``HF_HOME`` and the pushed content.
    """

    def __init__(self, root: str | os.PathLike[str], *, page_size: int = 1000):
        self.root = Path(root)
        self.page_size = page_size
        self._repos: dict[tuple[str, str], _Repo] = {}
        self._grants: dict[tuple[str, str, str], int] = {}  # LFS uploads allowed: (kind, repo, oid) -> size
        self._records: list[Request] = []
        self._lock = threading.Lock()
        self._hub: ThreadingHTTPServer | None = None
        self._cdn: ThreadingHTTPServer | None = None
        self._threads: list[threading.Thread] = []

    # -- lifecycle
    def __enter__(self) -> "StandinHub":
        self.root.mkdir(parents=True, exist_ok=True)
        for sub in ("blobs", "lfs", "tmp"):
            (self.store / sub).mkdir(parents=True, exist_ok=True)
        self._hub = _Server(("127.0.0.1", 0), _Handler, self, "hub")
        self._cdn = _Server(("127.0.0.1", 0), _Handler, self, "cdn")
        for srv in (self._hub, self._cdn):
            t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def __exit__(self, *exc: object) -> None:
        for srv in (self._hub, self._cdn):
            if srv is not None:
                srv.shutdown()
                srv.server_close()
        for t in self._threads:
            t.join(timeout=5)

    @property
    def url(self) -> str:
        """The endpoint, ``http://127.0.0.1:PORT`` (what ``HF_ENDPOINT`` is set to)."""
        assert self._hub is not None, "use StandinHub as a context manager"
        return f"http://127.0.0.1:{self._hub.server_address[1]}"

    @property
    def cdn_url(self) -> str:
        assert self._cdn is not None, "use StandinHub as a context manager"
        return f"http://127.0.0.1:{self._cdn.server_address[1]}"

    @property
    def store(self) -> Path:
        """Where pushed content lies: ``blobs/{git blob id}``, ``lfs/{sha256}``."""
        return self.root / "store"

    # -- repos
    def add_dataset(self, repo_id: str, folder: str | os.PathLike[str], *, gated: bool | str = False,
                    private: bool = False, token: str | None = None,
                    revisions: Mapping[str, str | os.PathLike[str]] | None = None) -> dict[str, str]:
        """Serve ``folder`` as dataset repo ``repo_id`` (branch ``main``); returns revision -> commit sha.

        ``revisions`` adds other branches/tags (e.g. ``{"v1.0": dir, "refs/convert/parquet": dir}``).
        ``gated`` (True -> ``"auto"``, or ``"manual"``) / ``private`` repos are readable with ``token``
        only; ``token`` also owns the repo (may commit to it). Folders are scanned now: do not change
        them afterwards.
        """
        return self._add("dataset", repo_id, folder, gated=gated, private=private, token=token,
                         revisions=revisions)

    def add_model(self, repo_id: str, folder: str | os.PathLike[str], *, gated: bool | str = False,
                  private: bool = False, token: str | None = None,
                  revisions: Mapping[str, str | os.PathLike[str]] | None = None) -> dict[str, str]:
        """Serve ``folder`` as model repo ``repo_id``, as ``add_dataset`` does a dataset."""
        return self._add("model", repo_id, folder, gated=gated, private=private, token=token,
                         revisions=revisions)

    def _add(self, kind: str, repo_id: str, folder: str | os.PathLike[str], *, gated: bool | str,
             private: bool, token: str | None,
             revisions: Mapping[str, str | os.PathLike[str]] | None) -> dict[str, str]:
        if repo_id.count("/") != 1:
            raise ValueError(f"repo_id must be 'owner/name': {repo_id!r}")
        if (gated or private) and not token:
            raise ValueError("a gated or private repo needs the token that may read it")
        title = f"Upload {kind}"
        revs = {"main": _scan(repo_id, "main", Path(folder), title)}
        for name, f in (revisions or {}).items():
            revs[name] = _scan(repo_id, name, Path(f), title)
        g: bool | str = ("auto" if gated is True else gated) or False
        repo = _Repo(kind, repo_id, g, private, token, revs, history={r.sha: r for r in revs.values()})
        for r in revs.values():
            repo.lfs_objects.update({f.sha256: f.source for f in r.files.values() if f.sha256})
        with self._lock:
            self._repos[(kind, repo_id)] = repo
        return {name: r.sha for name, r in revs.items()}

    # -- client environment
    def env(self, token: str | None = None, *, home: str | os.PathLike[str] | None = None,
            base: Mapping[str, str] | None = None, xet: bool = False) -> dict[str, str]:
        """Environment for a client subprocess: this hub as endpoint, tmp caches, ``HF_TOKEN`` if given.

        Starts from ``base`` (default ``os.environ``) minus every ``HF_*``/``HUGGINGFACE_*`` and proxy
        variable. ``home`` overrides the ``HF_HOME`` folder (default ``root/hf_home``). Unless ``xet``,
        ``HF_HUB_DISABLE_XET=1``: the stand-in serves no Xet storage (see the module docstring).
        """
        src = dict(os.environ if base is None else base)
        env = {k: v for k, v in src.items()
               if not k.upper().startswith(("HF_", "HUGGINGFACE_"))
               and k.upper() not in {"TRANSFORMERS_OFFLINE", "DO_NOT_TRACK", "DISABLE_TELEMETRY"}
               and k.lower() not in _PROXY_VARS}
        hf_home = Path(home) if home is not None else self.root / "hf_home"
        env.update({
            "HF_ENDPOINT": self.url,
            "HF_HOME": str(hf_home),
            "HF_HUB_CACHE": str(hf_home / "hub"),
            "HF_DATASETS_CACHE": str(hf_home / "datasets"),
            "HF_HUB_DISABLE_TELEMETRY": "1",
            "HF_HUB_OFFLINE": "0",
            "HF_UPDATE_DOWNLOAD_COUNTS": "0",  # datasets would HEAD s3.amazonaws.com otherwise
        })
        if not xet:
            env["HF_HUB_DISABLE_XET"] = "1"
        for var in ("http_proxy", "https_proxy", "all_proxy"):
            env[var] = env[var.upper()] = self.url
        env["no_proxy"] = env["NO_PROXY"] = "127.0.0.1"
        if token:
            env["HF_TOKEN"] = token
        return env

    # -- what was seen
    @property
    def records(self) -> list[Request]:
        """Every request seen, in order."""
        with self._lock:
            return list(self._records)

    @property
    def requests(self) -> list[tuple[str, str, bool]]:
        """``(method, path, had_auth_header)`` of every request seen (path URL-decoded, no query)."""
        return [(r.method, r.path, r.had_auth) for r in self.records]

    @property
    def escaped(self) -> list[str]:
        """URLs of requests to other hosts (caught by the proxy, answered 403)."""
        return [r.path for r in self.records if r.server == "proxy" and r.status == 403]

    @property
    def unserved(self) -> list[tuple[str, str]]:
        """``(method, path)`` of the requests to the hub or CDN that no route served (answered 404/405)."""
        return [(r.method, r.path) for r in self.records if r.server != "proxy" and r.route is None]

    def fetched(self, repo_id: str | None = None) -> list[str]:
        """Repo file paths whose content was transferred (GET 200/206), in order, repeats kept."""
        return [r.file for r in self.records
                if r.file is not None and (repo_id is None or r.repo_id == repo_id)]

    def clear(self) -> None:
        """Forget the requests seen so far."""
        with self._lock:
            self._records.clear()

    def _record(self, rec: Request) -> None:
        with self._lock:
            self._records.append(rec)

    # -- what a repo holds (for tests)
    def _known(self, repo_id: str, repo_type: str | None) -> _Repo:
        with self._lock:
            found = [r for (k, i), r in self._repos.items() if i == repo_id and repo_type in (None, k)]
        if len(found) != 1:
            raise KeyError(f"{len(found)} repos {repo_id!r} of type {repo_type or 'any'}: name repo_type")
        return found[0]

    def _rev_files(self, repo_id: str, rev: str, repo_type: str | None) -> dict[str, _File]:
        r = self._known(repo_id, repo_type).find_revision(rev)
        if r is None:
            raise KeyError(f"{repo_id}: no revision {rev!r}")
        return r.files

    def lfs_paths(self, repo_id: str, rev: str = "main", *, repo_type: str | None = None) -> list[str]:
        """The files of ``rev`` stored as LFS pointers, sorted."""
        return sorted(p for p, f in self._rev_files(repo_id, rev, repo_type).items() if f.sha256)

    def regular_paths(self, repo_id: str, rev: str = "main", *, repo_type: str | None = None) -> list[str]:
        """The files of ``rev`` stored as regular git blobs, sorted."""
        return sorted(p for p, f in self._rev_files(repo_id, rev, repo_type).items() if not f.sha256)

    def commits(self, repo_id: str, rev: str = "main", *, repo_type: str | None = None) -> list[dict[str, Any]]:
        """The commits reachable from ``rev``, newest first (as ``list_repo_commits``): ``oid``,
        ``parent``, ``summary``, ``description``, ``date``, ``added``/``modified``/``deleted`` and
        ``files`` (all three, sorted)."""
        repo = self._known(repo_id, repo_type)
        r, out = repo.find_revision(rev), []
        while r is not None:
            out.append({"oid": r.sha, "parent": r.parent, "summary": r.title, "description": r.message,
                        "date": r.date, "added": sorted(r.added), "modified": sorted(r.modified),
                        "deleted": sorted(r.deleted), "files": sorted({*r.added, *r.modified, *r.deleted})})
            r = repo.history.get(r.parent) if r.parent else None
        return out

    # -- request handling (called from server threads)
    def _lfs_lookup(self, repo_id: str, sha256: str) -> _File | None:
        with self._lock:
            repos = [r for (_, i), r in self._repos.items() if i == repo_id]
        for repo in repos:
            for rev in list(repo.history.values()):
                for f in rev.files.values():
                    if f.sha256 == sha256:
                        return f
        return None

    def _repo(self, kind: str, repo_id: str, token: str | None) -> _Repo:
        with self._lock:
            repo = self._repos.get((kind, repo_id))
        if repo is None or (repo.private and token != repo.token):
            if token:
                raise _Reply(404, error_code="RepoNotFound", message="Repository not found")
            raise _Reply(401, error_code="RepoNotFound", message=_UNAUTHENTICATED)
        return repo

    @staticmethod
    def _check_writer(repo: _Repo, token: str | None) -> None:
        if not token:  # a readable (public) repo: the Hub answers 401, which clients read as not found
            raise _Reply(401, error_code="RepoNotFound", message=_UNAUTHENTICATED)
        if token != repo.token:
            raise _Reply(403, message=f"You don't have the rights to write to {repo.kind} {repo.repo_id}")

    @staticmethod
    def _check_gate(repo: _Repo, token: str | None, path: str) -> None:
        if not repo.gated or token == repo.token or path in PUBLIC_IN_GATED:
            return
        if token:
            raise _Reply(403, error_code="GatedRepo", message=(
                f"Access to {repo.kind} {repo.repo_id} is restricted and you are not in the authorized list. "
                f"Visit https://huggingface.co/{repo.url_path} to ask for access."))
        raise _Reply(401, error_code="GatedRepo", message=(
            f"Access to {repo.kind} {repo.repo_id} is restricted. You must have access to it and be "
            "authenticated to access it. Please log in."))

    @staticmethod
    def _revision(repo: _Repo, rev: str) -> _Revision:
        r = repo.find_revision(rev)
        if r is None:
            raise _Reply(404, error_code="RevisionNotFound", message=f"Invalid rev id: {rev}")
        return r

    @staticmethod
    def _split_rev(repo: _Repo, segments: list[str]) -> tuple[str, list[str]]:
        """Revision from the decoded path segments: encoded (one segment) or plain ``refs/x/y``."""
        for n in range(min(len(segments), 4), 1, -1):
            name = "/".join(segments[:n])
            if name in repo.revisions:
                return name, segments[n:]
        return segments[0], segments[1:]

    def _entry(self, rev: _Revision, path: str, expand: bool) -> dict[str, Any]:
        last = {"id": rev.sha, "title": rev.title, "date": rev.date}
        if path in rev.files:
            f = rev.files[path]
            e: dict[str, Any] = {"type": "file", "oid": f.blob_id, "size": f.size, "path": f.path}
            if f.sha256:
                e["lfs"] = {"oid": f.sha256, "size": f.size, "pointerSize": f.pointer_size}
            if expand:
                e["lastCommit"] = last
                e["securityFileStatus"] = {"status": "safe", "avScan": {"virusFound": False},
                                           "pickleImportScan": None}
            return e
        e = {"type": "directory", "oid": rev.tree_id(path), "size": 0, "path": path}
        if expand:
            e["lastCommit"] = last
        return e

    def _children(self, rev: _Revision, base: str, recursive: bool) -> list[str]:
        prefix = base + "/" if base else ""
        names = [p for p in list(rev.dirs) + list(rev.files) if p.startswith(prefix) and p != base]
        if not recursive:
            names = [p for p in names if "/" not in p[len(prefix):]]
        if recursive:
            return sorted(names)
        return sorted(names, key=lambda p: (p not in rev.dirs, p))  # a level: folders first

    def handle_api(self, h: "_Handler", method: str, segs: list[str], query: dict[str, list[str]],
                   token: str | None) -> tuple[int, dict[str, str], bytes, dict[str, Any]]:
        """``/api/...``: returns (status, headers, body, record extras)."""
        if segs == ["whoami-v2"]:
            h.route = "api.whoami"
            if not token:
                raise _Reply(401, message="Invalid credentials in Authorization header")
            return _json({"type": "user", "name": USER, "fullname": "Stand-in User", "orgs": [],
                          "auth": {"type": "access_token", "accessToken": {"role": "write"}}}) + ({},)
        if segs == ["repos", "create"] and method == "POST":
            h.route = "api.create"
            return self._create_repo(h, token)
        if segs == ["validate-yaml"] and method == "POST":
            h.route = "api.validate-yaml"
            return _validate_yaml(h.json_body())
        if len(segs) < 3 or segs[0] not in ("datasets", "models", "spaces"):
            raise _Reply(404, message=_NOT_FOUND)
        kind, repo_id = segs[0][:-1], "/".join(segs[1:3])
        rest = segs[3:]
        op = rest[0] if rest else ""
        read = method in ("GET", "HEAD")
        if read and op in ("", "revision"):
            h.route = "api.info"
        elif read and op == "refs" and len(rest) == 1:
            h.route = "api.refs"
        elif len(rest) >= 2 and ((read and op in ("tree", "commits")) or (method == "POST" and op in (
                "paths-info", "preupload", "commit"))):
            h.route = f"api.{op}"
        repo = self._repo(kind, repo_id, token)  # no space repo exists here
        extra = {"repo_id": repo_id, "repo_type": kind}
        if h.route is None:
            raise _Reply(404, message=_NOT_FOUND)
        if h.route == "api.info":
            rev = self._revision(repo, "/".join(rest[1:]) if rest else "main")
            return _json(self._info(repo, rev, blobs=_flag(query, "blobs"))) + (extra,)
        if h.route == "api.refs":
            refs: dict[str, list[dict[str, str]]] = {"branches": [], "converts": [], "tags": []}
            for r in repo.revisions.values():
                cat = ("converts" if r.name.startswith("refs/convert/")
                       else "tags" if r.name.startswith("refs/tags/") or re.match(r"v?\d", r.name)
                       else "branches")
                short = r.name.rpartition("/")[2] if r.name.startswith("refs/") else r.name
                ref = r.name if r.name.startswith("refs/") else \
                    f"refs/{'tags' if cat == 'tags' else 'heads'}/{r.name}"
                refs[cat].append({"name": short, "ref": ref, "targetCommit": r.sha})
            if _flag(query, "include_prs"):
                refs["pullRequests"] = []
            return _json(refs) + (extra,)
        if op in ("preupload", "commit"):
            if "create_pr" in query:
                raise _Reply(501, message="The stand-in hub serves no pull requests (create_pr)")
            self._check_writer(repo, token)
            name, tail = self._split_rev(repo, rest[1:])
            if tail:
                raise _Reply(404, message=_NOT_FOUND)
            if op == "preupload":
                return _json(self._preupload(repo, self._revision(repo, name), h.json_body())) + (extra,)
            return _json(self._commit(repo, name, h.body())) + (extra,)
        if op in ("tree", "paths-info", "commits"):
            name, tail = self._split_rev(repo, rest[1:])
            rev = self._revision(repo, name)
            if op == "commits":
                out, r = [], rev
                while r is not None:
                    out.append({"id": r.sha, "title": r.title, "message": r.message,
                                "authors": [{"user": USER}], "date": r.date})
                    r = repo.history.get(r.parent) if r.parent else None
                return _json(out) + (extra,)
            if op == "paths-info":
                paths, expand = h.form_paths()
                out = [self._entry(rev, p.strip("/"), expand) for p in paths
                       if p.strip("/") in rev.files or p.strip("/") in rev.dirs]
                return _json(out) + (extra,)
            base = "/".join(tail).strip("/")
            if base and base not in rev.dirs:  # a file or nothing: the Hub answers 404 for both
                raise _Reply(404, error_code="EntryNotFound", message=f"{base} does not exist on \"{name}\"")
            expand = _flag(query, "expand")
            names = self._children(rev, base, _flag(query, "recursive"))
            start = int(query.get("cursor", ["0"])[0] or 0)
            size = min(self.page_size, 50) if expand else self.page_size
            page = names[start:start + size]
            headers: dict[str, str] = {}
            if start + size < len(names):
                q = {k: v[0] for k, v in query.items()}
                q["cursor"] = str(start + size)
                link = f"{self.url}{h.path.split('?', 1)[0]}?{urlencode(q)}"
                headers["Link"] = f'<{link}>; rel="next"'
            status, hdrs, body = _json([self._entry(rev, p, expand) for p in page])
            hdrs.update(headers)
            return status, hdrs, body, extra
        raise _Reply(404, message=_NOT_FOUND)

    def _info(self, repo: _Repo, rev: _Revision, blobs: bool) -> dict[str, Any]:
        siblings = []
        for f in rev.files.values():
            s: dict[str, Any] = {"rfilename": f.path}
            if blobs:
                s.update(size=f.size, blobId=f.blob_id)
                if f.sha256:
                    s["lfs"] = {"size": f.size, "sha256": f.sha256, "pointerSize": f.pointer_size}
            siblings.append(s)
        owner, _, name = repo.repo_id.partition("/")
        info = {
            "_id": _repo_object_id(repo.kind, repo.repo_id), "id": repo.repo_id, "author": owner,
            "sha": rev.sha, "lastModified": rev.date, "createdAt": repo.created_at,
            "private": repo.private, "gated": repo.gated, "disabled": False,
            "downloads": 0, "likes": 0, "tags": _tags(rev.card_data), "cardData": rev.card_data,
            "siblings": siblings, "usedStorage": sum(f.size for f in rev.files.values()),
        }
        if repo.kind == "dataset":
            info["description"] = rev.card_data.get("pretty_name", name)
        else:
            info["modelId"] = repo.repo_id
            for key in ("pipeline_tag", "library_name"):
                if isinstance(rev.card_data.get(key), str):
                    info[key] = rev.card_data[key]
        return info

    # -- writes
    def _create_repo(self, h: "_Handler", token: str | None) -> tuple[int, dict[str, str], bytes, dict[str, Any]]:
        """``POST /api/repos/create``: an empty repo holding the Hub's "initial commit"."""
        if not token:
            raise _Reply(401, message=_UNAUTHENTICATED)
        data = h.json_body()
        kind = data.get("type") or "model"
        name, org = data.get("name"), data.get("organization") or USER
        if kind not in REPO_TYPES:
            raise _Reply(400, message=f"The stand-in hub serves model and dataset repos only, not {kind!r}")
        for part in (name, org):
            if not isinstance(part, str) or not re.fullmatch(r"[\w.-]{1,96}", part) or "--" in part \
                    or ".." in part or part.startswith(("-", ".")) or part.endswith(("-", ".")):
                raise _Reply(400, message=f"Invalid repo name: {org}/{name}")
        repo_id = f"{org}/{name}"
        private = data.get("visibility") == "private" or data.get("private") is True
        url = f"{self.url}/{_URL_PREFIX[kind]}{repo_id}"
        attrs = hub_gitattributes(kind).encode()
        files = {".gitattributes": _regular(".gitattributes", attrs, self._put_blob(attrs))}
        when = _now()
        sha = fake_sha("commit", kind, repo_id, "initial commit", when)
        dirs, card = _layout(files)
        first = _Revision("main", sha, files, dirs, card, title="initial commit", date=when,
                          added=(".gitattributes",))
        with self._lock:
            if (kind, repo_id) in self._repos:
                raise _Reply(409, message=f"You already created this {kind} repo", extra={"url": url})
            self._repos[(kind, repo_id)] = _Repo(kind, repo_id, False, private, token, {"main": first},
                                                 history={sha: first}, created_at=when)
        return _json({"url": url, "name": repo_id, "id": _repo_object_id(kind, repo_id)}) + (
            {"repo_id": repo_id, "repo_type": kind},)

    def _preupload(self, repo: _Repo, rev: _Revision, data: Mapping[str, Any]) -> dict[str, Any]:
        """Upload modes as the Hub decides them: LFS by ``rev``'s ``.gitattributes`` or by size."""
        files = data.get("files")
        if not isinstance(files, list) or not all(isinstance(f, dict) for f in files):
            raise _Reply(400, message="Invalid preupload payload: 'files' must be a list")
        attrs = rev.files.get(".gitattributes")
        rules = _lfs_rules(attrs.source.read_text(encoding="utf-8", errors="replace")) if attrs else []
        out = []
        for f in files:
            path, size = _valid_path(f.get("path")), f.get("size")
            if not isinstance(size, int) or size < 0:
                raise _Reply(400, message=f"Invalid size for {path}")
            entry: dict[str, Any] = {"path": path, "shouldIgnore": False,
                                     "uploadMode": "lfs" if size >= LFS_THRESHOLD or _in_lfs(rules, path) else "regular"}
            old = rev.files.get(path)
            if old is not None:
                entry["oid"] = old.sha256 or old.blob_id
            out.append(entry)
        return {"files": out, "commitOid": rev.sha}

    def _put_blob(self, data: bytes) -> Path:
        path = self.store / "blobs" / _git_blob_id(data)
        if not path.exists():
            tmp = self.store / "tmp" / f"{path.name}.{threading.get_ident()}"
            tmp.write_bytes(data)
            os.replace(tmp, path)
        return path

    def _commit(self, repo: _Repo, branch: str, body: bytes) -> dict[str, Any]:
        """``POST /api/{type}/{repo}/commit/{branch}``: a new commit on ``branch`` from the NDJSON body."""
        try:
            items = [json.loads(line) for line in body.splitlines() if line.strip()]
        except ValueError as e:
            raise _Reply(400, message=f"Invalid NDJSON commit payload: {e}") from None
        if not items or not isinstance(items[0], dict) or items[0].get("key") != "header":
            raise _Reply(400, message="The commit payload must start with a header")
        header = items[0].get("value") or {}
        summary = header.get("summary")
        if not isinstance(summary, str) or not summary.strip():
            raise _Reply(400, message="A commit needs a summary")
        with self._lock:
            head = repo.revisions.get(branch)
            if head is None:
                if repo.find_revision(branch) is not None:
                    raise _Reply(400, message=f"Invalid rev id: {branch} (commits go to a branch)")
                raise _Reply(404, error_code="RevisionNotFound", message=f"Invalid rev id: {branch}")
            parent = header.get("parentCommit")
            if parent is not None and parent != head.sha:
                raise _Reply(412, message="A commit has happened since. Please refresh and try again.")
            files = dict(head.files)
            for item in items[1:]:
                key, value = (item.get("key"), item.get("value") or {}) if isinstance(item, dict) else (None, {})
                if key not in ("file", "lfsFile", "deletedFile", "deletedFolder") or not isinstance(value, dict):
                    raise _Reply(400, message=f"Unknown commit operation {key!r}")
                path = _valid_path(value.get("path", "").rstrip("/") if key == "deletedFolder" else value.get("path"))
                if key == "file":
                    try:
                        content = (base64.b64decode(value.get("content", ""), validate=True)
                                   if value.get("encoding", "base64") == "base64"
                                   else str(value.get("content", "")).encode())
                    except (binascii.Error, ValueError):
                        raise _Reply(400, message=f"Invalid base64 content for {path}") from None
                    if len(content) >= LFS_THRESHOLD:
                        raise _Reply(400, message=(
                            "Your push was rejected because it contains files larger than 10 MiB. Please use "
                            f"https://git-lfs.github.com/ to store large files. Offending file: {path}"))
                    files[path] = _regular(path, content, self._put_blob(content))
                elif key == "lfsFile":
                    oid, size = value.get("oid"), value.get("size")
                    source = repo.lfs_objects.get(oid) if isinstance(oid, str) else None
                    if value.get("algo", "sha256") != "sha256" or source is None or not source.exists():
                        raise _Reply(400, message=(
                            "Your push was rejected because an LFS pointer pointed to a file that does not "
                            f"exist. Offending file: {path}"))
                    real = source.stat().st_size
                    if size is not None and size != real:
                        raise _Reply(400, message=f"LFS object {oid} of {path} has size {real}, not {size}")
                    files[path] = _lfs(path, oid, real, source)
                elif key == "deletedFile":
                    if path not in files:
                        raise _Reply(404, error_code="EntryNotFound",
                                     message=f"A file with this name doesn't exist: {path}")
                    del files[path]
                elif key == "deletedFolder":
                    inside = [p for p in files if p.startswith(path + "/")]
                    if not inside:
                        raise _Reply(404, error_code="EntryNotFound",
                                     message=f"A folder with this name doesn't exist: {path}")
                    for p in inside:
                        del files[p]
            for p in files:  # a path may not be both a file and a folder
                parent_dir = p.rpartition("/")[0]
                while parent_dir:
                    if parent_dir in files:
                        raise _Reply(400, message=f"Cannot commit {p}: {parent_dir} is a file")
                    parent_dir = parent_dir.rpartition("/")[0]
            old = head.files
            added = tuple(sorted(p for p in files if p not in old))
            modified = tuple(sorted(p for p in files if p in old and files[p].blob_id != old[p].blob_id))
            deleted = tuple(sorted(p for p in old if p not in files))
            when = _now()
            sha = fake_sha("commit", repo.kind, repo.repo_id, head.sha, summary, when, str(len(repo.history)),
                           *(f"{p}:{f.blob_id}" for p, f in sorted(files.items())))
            dirs, card = _layout(files)
            new = _Revision(branch, sha, files, dirs, card, title=summary,
                            message=str(header.get("description") or ""), date=when, parent=head.sha,
                            added=added, modified=modified, deleted=deleted)
            repo.history[sha] = new
            repo.revisions[branch] = new
        return {"success": True, "commitOid": sha, "commitUrl": f"{self.url}/{repo.url_path}/commit/{sha}",
                "hookOutput": "", "pullRequestUrl": None}

    def handle_lfs(self, h: "_Handler", kind: str, repo_id: str, op: str, token: str | None
                   ) -> tuple[int, dict[str, str], bytes, dict[str, Any]]:
        """``POST /{prefix}{repo}.git/info/lfs/objects/{batch|verify}`` (git-lfs batch API, basic transfer)."""
        repo = self._repo(kind, repo_id, token)
        self._check_writer(repo, token)
        data = h.json_body()
        extra = {"repo_id": repo_id, "repo_type": kind}
        lfs_json = {"Content-Type": "application/vnd.git-lfs+json"}
        if op == "verify":
            oid, size = data.get("oid"), data.get("size")
            source = repo.lfs_objects.get(oid) if isinstance(oid, str) else None
            if source is None or not source.exists():
                raise _Reply(404, lfs_json, json.dumps({"message": f"Object {oid} not found"}).encode())
            if size != source.stat().st_size:
                raise _Reply(422, lfs_json, json.dumps({"message": f"Object {oid} has another size"}).encode())
            return 200, lfs_json, json.dumps({"message": "ok"}).encode(), extra
        if data.get("operation") != "upload":
            raise _Reply(422, lfs_json, json.dumps(
                {"message": "The stand-in hub serves LFS uploads only (downloads go through resolve)"}).encode())
        if "basic" not in (data.get("transfers") or ["basic"]):
            raise _Reply(422, lfs_json, json.dumps({"message": "Only the basic transfer is served"}).encode())
        objects = []
        for o in data.get("objects") or []:
            oid, size = o.get("oid"), o.get("size")
            obj: dict[str, Any] = {"oid": oid, "size": size}
            if not isinstance(oid, str) or not re.fullmatch(r"[0-9a-f]{64}", oid) \
                    or not isinstance(size, int) or size < 0:
                obj["error"] = {"code": 422, "message": "Invalid object: oid must be a sha256, size an integer"}
            elif oid in repo.lfs_objects and repo.lfs_objects[oid].exists():
                pass  # already there: no action
            else:
                with self._lock:
                    self._grants[(kind, repo_id, oid)] = size
                href = (f"{self.cdn_url}/lfs-upload/{kind}/{repo_id}/{oid}?"
                        + urlencode({"size": size, "X-Amz-Expires": 3600}))
                obj["authenticated"] = True
                obj["actions"] = {
                    "upload": {"href": href, "expires_in": 3600},
                    "verify": {"href": f"{self.url}/{repo.url_path}.git/info/lfs/objects/verify", "expires_in": 3600},
                }
            objects.append(obj)
        return 200, lfs_json, json.dumps({"transfer": "basic", "objects": objects, "hash_algo": "sha256"}).encode(), extra

    def handle_upload(self, h: "_Handler", segs: list[str]) -> tuple[int, dict[str, str], bytes, dict[str, Any]]:
        """``PUT /lfs-upload/{kind}/{repo}/{sha256}`` on the CDN: an upload the batch API granted."""
        xml = {"Content-Type": "application/xml"}
        if len(segs) != 5 or segs[1] not in REPO_TYPES:
            raise _Reply(404, xml, b"<Error><Code>NoSuchKey</Code></Error>")
        h.route = "cdn.upload"
        kind, repo_id, oid = segs[1], "/".join(segs[2:4]), segs[4]
        with self._lock:
            size = self._grants.get((kind, repo_id, oid))
            repo = self._repos.get((kind, repo_id))
        if size is None or repo is None:
            raise _Reply(403, xml, b"<Error><Code>AccessDenied</Code><Message>No such upload grant</Message></Error>")
        data = h.body()
        if len(data) != size or hashlib.sha256(data).hexdigest() != oid:
            raise _Reply(400, xml, b"<Error><Code>BadDigest</Code><Message>The content does not match "
                                   b"the granted sha256 and size</Message></Error>")
        path = self.store / "lfs" / oid
        if not path.exists():
            tmp = self.store / "tmp" / f"{oid}.{threading.get_ident()}"
            tmp.write_bytes(data)
            os.replace(tmp, path)
        with self._lock:
            repo.lfs_objects[oid] = path
            self._grants.pop((kind, repo_id, oid), None)
        return 200, {"ETag": f'"{hashlib.md5(data).hexdigest()}"'}, b"", {"repo_id": repo_id, "repo_type": kind}

    # -- reads
    def handle_resolve(self, h: "_Handler", method: str, kind: str, repo_id: str, segs: list[str],
                       token: str | None) -> tuple[int, dict[str, str], Any, dict[str, Any]]:
        """``/{prefix}{repo}/resolve/{rev}/{path}`` (``segs``: the part after ``resolve``)."""
        repo = self._repo(kind, repo_id, token)
        name, tail = self._split_rev(repo, segs)
        path = "/".join(tail)
        self._check_gate(repo, token, path)
        rev = self._revision(repo, name)
        f = rev.files.get(path)
        if f is None:
            raise _Reply(404, error_code="EntryNotFound", message="Entry not found")
        common = {"X-Repo-Commit": rev.sha, "Accept-Ranges": "bytes", "Vary": "Origin, Accept"}
        extra: dict[str, Any] = {"repo_id": repo_id, "repo_type": kind}
        if f.sha256 is not None:
            loc = (f"{self.cdn_url}/repos/{repo_id}/{f.sha256}"
                   f"?{urlencode({'filename': path.rpartition('/')[2], 'Expires': '1893456000'})}")
            headers = {**common, "Location": loc, "ETag": f'"{f.blob_id}"',
                       "X-Linked-Etag": f'"{f.sha256}"', "X-Linked-Size": str(f.size),
                       "Content-Type": "text/plain; charset=utf-8"}
            return 302, headers, b"Found. Redirecting to " + loc.encode(), extra
        status, headers, body, _ = _ranged(h, f)
        headers.update(common, ETag=f'"{f.blob_id}"')
        extra["file"] = path if method == "GET" and status in (200, 206) else None
        return status, headers, body, extra

    def handle_cdn(self, h: "_Handler", method: str, segs: list[str]
                   ) -> tuple[int, dict[str, str], Any, dict[str, Any]]:
        """The CDN host: ``/repos/{repo}/{sha256}`` (a signed URL: no auth needed)."""
        repo_id = "/".join(segs[1:3])
        h.route = "cdn.get" if len(segs) == 4 and segs[0] == "repos" else None
        f = self._lfs_lookup(repo_id, segs[3]) if h.route else None
        if f is None:
            raise _Reply(404, {"Content-Type": "application/xml"}, b"<Error><Code>NoSuchKey</Code></Error>")
        status, headers, body, _ = _ranged(h, f)
        headers["ETag"] = f'"{f.sha256}"'
        return status, headers, body, {"repo_id": repo_id,
                                       "file": f.path if method == "GET" and status in (200, 206) else None}


def _validate_yaml(data: Mapping[str, Any]) -> tuple[int, dict[str, str], bytes, dict[str, Any]]:
    """``POST /api/validate-yaml``: the card's YAML header must parse to a mapping."""
    import yaml

    content = data.get("content")
    if not isinstance(content, str):
        raise _Reply(400, message="Missing content")
    m = re.match(r"^---\s*\n(.*?\n)---\s*(\n|$)", content, re.S)
    if not m:
        return _json({"warnings": [{"message": "empty or missing yaml metadata in repo card"}]}) + ({},)
    try:
        meta = yaml.safe_load(m.group(1))
    except yaml.YAMLError as e:
        err = {"errors": [{"message": f"Invalid YAML in the card metadata: {e}"}]}
        return 400, {"Content-Type": "application/json; charset=utf-8"}, json.dumps(err).encode(), {}
    if meta is not None and not isinstance(meta, dict):
        err = {"errors": [{"message": "The card metadata must be a YAML mapping"}]}
        return 400, {"Content-Type": "application/json; charset=utf-8"}, json.dumps(err).encode(), {}
    return _json({"warnings": []} if meta else
                 {"warnings": [{"message": "empty or missing yaml metadata in repo card"}]}) + ({},)


def _tags(card: Mapping[str, Any]) -> list[str]:
    tags = [f"license:{card['license']}"] if isinstance(card.get("license"), str) else []
    return tags + [t for t in card.get("tags", []) or [] if isinstance(t, str)]


def _flag(query: Mapping[str, list[str]], key: str) -> bool:
    return query.get(key, ["false"])[0].lower() in ("1", "true", "yes")


def _json(obj: Any) -> tuple[int, dict[str, str], bytes]:
    return 200, {"Content-Type": "application/json; charset=utf-8"}, json.dumps(obj).encode()


class _FileSlice:
    """A byte range of a file, streamed in chunks."""

    def __init__(self, path: Path, start: int, length: int):
        self.path, self.start, self.length = path, start, length


def _ranged(h: "_Handler", f: _File) -> tuple[int, dict[str, str], Any, str | None]:
    rng = h.headers.get("Range")
    headers = {"Content-Type": "application/octet-stream", "Accept-Ranges": "bytes",
               "Content-Disposition": f'inline; filename="{f.path.rpartition("/")[2]}"'}
    if not rng:
        return 200, headers, _FileSlice(f.source, 0, f.size), None
    m = re.fullmatch(r"\s*bytes=(\d*)-(\d*)\s*", rng)
    if not m or (m.group(1) == "" and m.group(2) == ""):
        return 200, headers, _FileSlice(f.source, 0, f.size), None  # ignored, as servers do
    a, b = m.group(1), m.group(2)
    if a == "":
        start, end = max(f.size - int(b), 0), f.size - 1
    else:
        start, end = int(a), (min(int(b), f.size - 1) if b else f.size - 1)
    if start >= f.size or start > end:
        raise _Reply(416, {"Content-Range": f"bytes */{f.size}"})
    headers["Content-Range"] = f"bytes {start}-{end}/{f.size}"
    return 206, headers, _FileSlice(f.source, start, end - start + 1), rng


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, addr: tuple[str, int], handler: type, hub: StandinHub, role: str):
        if addr[0] != "127.0.0.1":
            raise ValueError("the stand-in serves on loopback only")
        super().__init__(addr, handler)
        self.hub, self.role = hub, role

    def handle_error(self, request: Any, client_address: Any) -> None:  # quiet: clients hang up early
        pass


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server: _Server
    route: str | None = None
    _cached_body: bytes | None = None

    def log_message(self, format: str, *args: Any) -> None:  # no access log (and no tokens)
        pass

    def do_HEAD(self) -> None:
        self._dispatch("HEAD")

    def do_GET(self) -> None:
        self._dispatch("GET")

    def do_POST(self) -> None:
        self._dispatch("POST")

    def do_PUT(self) -> None:
        self._dispatch("PUT")

    def do_CONNECT(self) -> None:
        self._dispatch("CONNECT")

    def body(self) -> bytes:
        """This request's body (``Content-Length`` or chunked), read once."""
        if self._cached_body is None:
            if "chunked" in (self.headers.get("Transfer-Encoding") or "").lower():
                parts = []
                while True:
                    size = int(self.rfile.readline().split(b";")[0].strip() or b"0", 16)
                    if size == 0:
                        while self.rfile.readline() not in (b"\r\n", b"\n", b""):  # trailers
                            pass
                        break
                    parts.append(self.rfile.read(size))
                    self.rfile.readline()
                self._cached_body = b"".join(parts)
            else:
                n = int(self.headers.get("Content-Length") or 0)
                self._cached_body = self.rfile.read(n) if n else b""
        return self._cached_body

    def json_body(self) -> dict[str, Any]:
        try:
            data = json.loads(self.body() or b"{}")
        except ValueError:
            raise _Reply(400, message="Invalid JSON body") from None
        if not isinstance(data, dict):
            raise _Reply(400, message="The JSON body must be an object")
        return data

    def form_paths(self) -> tuple[list[str], bool]:
        """``paths``/``expand`` of a paths-info body (form-encoded, as huggingface_hub sends, or JSON)."""
        raw = self.body()
        if "json" in (self.headers.get("Content-Type") or ""):
            data = json.loads(raw or b"{}")
            paths = data.get("paths", [])
            return ([paths] if isinstance(paths, str) else list(paths)), bool(data.get("expand"))
        q = parse_qs(raw.decode(), keep_blank_values=True)
        return q.get("paths", []), q.get("expand", ["False"])[0].lower() in ("1", "true")

    def _token(self) -> str | None:
        auth = self.headers.get("Authorization") or ""
        if auth.lower().startswith("bearer "):
            return auth[7:].strip() or None
        if auth.lower().startswith("basic "):
            try:
                return base64.b64decode(auth[6:]).decode().partition(":")[2] or None
            except ValueError:
                return None
        return None

    def _dispatch(self, method: str) -> None:
        hub = self.server.hub
        role = self.server.role
        raw_path, _, query_s = self.path.partition("?")
        extra: dict[str, Any] = {}
        self.route, self._cached_body = None, None  # one handler serves every request of a connection
        if method == "CONNECT" or not raw_path.startswith("/"):
            self._proxy(method)
            return
        self.body()  # keep-alive: always consume a request body
        segs = [unquote(s) for s in raw_path.split("/")[1:] if s != ""]
        query = parse_qs(query_s, keep_blank_values=True)
        token = self._token()
        lfs = _lfs_route(segs)
        try:
            if role == "cdn":
                if method == "PUT" and segs[:1] == ["lfs-upload"]:
                    status, headers, body, extra = hub.handle_upload(self, segs)
                elif method in ("GET", "HEAD"):
                    status, headers, body, extra = hub.handle_cdn(self, method, segs)
                else:
                    raise _Reply(405)
            elif segs[:1] == ["api"]:
                status, headers, body, extra = hub.handle_api(self, method, segs[1:], query, token)
            elif lfs is not None and method == "POST":
                self.route = f"lfs.{lfs[2]}"
                status, headers, body, extra = hub.handle_lfs(self, *lfs, token)
            elif len(segs) >= 6 and segs[0] == "datasets" and segs[3] == "resolve":
                if method not in ("GET", "HEAD"):
                    raise _Reply(405)
                self.route = "resolve"
                status, headers, body, extra = hub.handle_resolve(
                    self, method, "dataset", "/".join(segs[1:3]), segs[4:], token)
            elif len(segs) >= 5 and segs[2] == "resolve" and segs[0] not in ("datasets", "spaces", "api"):
                if method not in ("GET", "HEAD"):
                    raise _Reply(405)
                self.route = "resolve"
                status, headers, body, extra = hub.handle_resolve(
                    self, method, "model", "/".join(segs[:2]), segs[3:], token)
            elif len(segs) >= 4 and segs[2] == "resolve" and segs[0] == "spaces":  # no space exists here
                self.route = "resolve"
                hub._repo("space", "\0", token)
                raise AssertionError("unreachable")
            else:
                raise _Reply(404, message=_NOT_FOUND)
        except _Reply as r:
            status, headers, body = r.status, r.headers, r.body
        except Exception as e:  # a bug of the stand-in: answer 500 with the reason
            status, headers, body = 500, {"Content-Type": "text/plain"}, f"stand-in error: {e!r}".encode()
        headers.setdefault("X-Request-Id", fake_sha(str(id(self)), raw_path)[:16])
        # recorded before answering: the client may be gone by the time the answer is written
        hub._record(Request(
            method=method, path=unquote(raw_path), query=query_s, had_auth="Authorization" in self.headers,
            status=status, server=role, range=self.headers.get("Range"),
            repo_id=extra.get("repo_id"), file=extra.get("file"), raw_path=raw_path,
            repo_type=extra.get("repo_type"), route=self.route))
        self._send(method, status, headers, body)

    def _proxy(self, method: str) -> None:
        """A request meant for another host: answer the dataset viewer 404, block everything else."""
        hub = self.server.hub
        host = (urlsplit(self.path).hostname or self.path.partition(":")[0]) if method != "CONNECT" \
            else self.path.partition(":")[0]
        if method != "CONNECT" and host.startswith("datasets-server."):
            status, headers, body = 404, {"Content-Type": "application/json"}, json.dumps(
                {"error": "The response is not found. Maybe it is not ready yet."}).encode()
            headers["X-Error-Code"] = "ResponseNotFound"
        else:
            status, headers, body = 403, {"Content-Type": "text/plain", "X-Standin": "egress-blocked"}, \
                b"stand-in hub: no egress from tests"
        if method in ("POST", "PUT"):
            self.body()
        url = self.path.partition("?")[0] if method != "CONNECT" else self.path
        hub._record(Request(method=method, path=url, query="", had_auth="Authorization" in self.headers,
                            status=status, server="proxy", raw_path=url))
        self._send(method if method != "CONNECT" else "GET", status, headers, body)

    def _send(self, method: str, status: int, headers: dict[str, str], body: Any) -> None:
        length = body.length if isinstance(body, _FileSlice) else len(body)
        try:
            self.send_response(status)
            for k, v in headers.items():
                self.send_header(k, v)
            self.send_header("Content-Length", str(length))
            self.end_headers()
            if method == "HEAD" or status in (204, 304):
                return
            if isinstance(body, _FileSlice):
                with open(body.path, "rb") as fh:
                    fh.seek(body.start)
                    left = body.length
                    while left > 0:
                        chunk = fh.read(min(left, 1 << 16))
                        if not chunk:
                            break
                        self.wfile.write(chunk)
                        left -= len(chunk)
            else:
                self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True


def _lfs_route(segs: list[str]) -> tuple[str, str, str] | None:
    """``(kind, repo_id, "batch"|"verify")`` of ``/{prefix}{repo}.git/info/lfs/objects/{op}``."""
    if len(segs) < 6 or segs[-4:-1] != ["info", "lfs", "objects"] or segs[-1] not in ("batch", "verify") \
            or not segs[-5].endswith(".git"):
        return None
    head = segs[:-4]
    head[-1] = head[-1][:-len(".git")]
    if len(head) == 3 and head[0] == "datasets":
        return "dataset", "/".join(head[1:]), segs[-1]
    if len(head) == 2 and head[0] not in ("datasets", "spaces", "api"):
        return "model", "/".join(head), segs[-1]
    return None


# ----------------------------------------------------------------------------- repo builders

_IMAGE_FIELDS = ("gestalt", "ade", "depth")
_BYTES_FIELDS = ("colmap_binary", "colmap")


def _png(img: Any) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def _jsonable(v: Any) -> Any:
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    return v


def row_to_webdataset(row: Mapping[str, Any]) -> dict[str, bytes]:
    """Webdataset members of one canonical row: ``{suffix: bytes}`` with key = ``order_id``.

    ``json`` holds every non-image, non-bytes field; the COLMAP bytes are a bare ``colmap_binary``
    (2025) or ``colmap`` (2026) member; images are ``{gestalt,ade,depth}.{i}.png`` (depth 16-bit).
    """
    out: dict[str, bytes] = {}
    meta = {k: _jsonable(v) for k, v in row.items() if k not in _IMAGE_FIELDS and k not in _BYTES_FIELDS}
    out["json"] = json.dumps(meta, sort_keys=True).encode()
    for k in _BYTES_FIELDS:
        if row.get(k) is not None:
            out[k] = bytes(row[k])
    for k in _IMAGE_FIELDS:
        for i, img in enumerate(row.get(k) or []):
            out[f"{k}.{i}.png"] = _png(img)
    return out


def _npy(value: Any, dtype: Any = None) -> bytes:
    import numpy as np

    buf = io.BytesIO()
    np.save(buf, np.asarray(value, dtype=dtype), allow_pickle=False)
    return buf.getvalue()


def row_to_template2024(row: Mapping[str, Any], *, cameras: str = "stacked", colmap: str = "ext") -> dict[str, bytes]:
    """Members of one canonical row as the organisers' 2024 template names them
    (``docs/hoho_format.md`` §4), with key = ``order_id`` and no ``order_id`` or ``image_ids`` member:

    - per view ``ade20k.ID.png``, ``gestalt.ID.png``, ``depthcm.ID.png`` (16-bit centimetres), ID the image id;
    - ``cameras``: "stacked" -> ``k.npy``/``r.npy``/``t.npy`` of shape (V,3,3)/(V,3,3)/(V,3,1); "per-view" ->
      ``K.ID.npy``, ``R.ID.npy``, ``t.ID.npy`` (upper case, (3,3) and (3,1));
    - the COLMAP model as its raw files: ``colmap`` "ext" -> ``cameras.bin``, ``images.bin``,
      ``points3d.bin`` (``.txt`` for a text model); "bare" -> ``cameras``, ``images``, ``points3d``;
    - the GT in ``wireframe.npz`` (``wf_vertices``, ``wf_edges``, ``edge_semantics``) and a
      ``mesh.npz`` (``mesh_vertices``, ``mesh_faces``, ``edge_semantics``);
    - ``pose_only_in_colmap.npy`` for a 2026 row.
    """
    import zipfile

    import numpy as np

    out: dict[str, bytes] = {}
    ids = [str(i) for i in row["image_ids"]]
    for field, name in (("ade", "ade20k"), ("gestalt", "gestalt"), ("depth", "depthcm")):
        for i, img in zip(ids, row[field]):
            if field == "depth":
                from PIL import Image

                img = Image.fromarray(np.rint(np.asarray(img, np.float64) / 10).astype(np.uint16))
            out[f"{name}.{i}.png"] = _png(img)
    if cameras == "stacked":
        for field, name in (("K", "k"), ("R", "r"), ("t", "t")):
            out[f"{name}.npy"] = _npy(row[field], np.float32)
    else:
        for field in ("K", "R", "t"):
            for i, v in zip(ids, row[field]):
                out[f"{field}.{i}.npy"] = _npy(v, np.float32)
    blob = row.get("colmap_binary") if row.get("colmap_binary") is not None else row["colmap"]
    with zipfile.ZipFile(io.BytesIO(bytes(blob))) as zf:
        for info in zf.infolist():
            base = info.filename.rsplit("/", 1)[-1]
            stem, _, ext = base.partition(".")
            if stem in ("cameras", "images", "points3D"):
                name = "points3d" if stem == "points3D" else stem
                out[name if colmap == "bare" else f"{name}.{ext}"] = zf.read(info)
    if row.get("wf_vertices") is not None:
        wf = {"wf_vertices": np.asarray(row["wf_vertices"], np.float32),
              "wf_edges": np.asarray(row["wf_edges"], np.int64).reshape(-1, 2),
              "edge_semantics": np.asarray(row.get("wf_classifications") or [], np.int64)}
        for name, arrays in (("wireframe", wf), ("mesh", {"mesh_vertices": np.zeros((4, 3), np.float32),
                                                           "mesh_faces": np.array([[0, 1, 2], [0, 2, 3]]),
                                                           "edge_semantics": wf["edge_semantics"]})):
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            out[f"{name}.npz"] = buf.getvalue()
    if row.get("pose_only_in_colmap") is not None:
        out["pose_only_in_colmap.npy"] = _npy(row["pose_only_in_colmap"], bool)
    return out


def _add_member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = len(data), 1_740_000_000, 0o644
    info.uname = info.gname = "hoho"
    tar.addfile(info, io.BytesIO(data))


_SCRIPT = '''"""HoHo{year} dataset: multi-view building scans with 3D roof wireframes (loading script)."""
import json
import os

import datasets

_DESCRIPTION = "Multi-view images, segmentations, depth, COLMAP reconstructions and roof wireframes."
_HOMEPAGE = "https://huggingface.co/datasets/usm3d/{name}"
_LICENSE = "cc-by-nc-4.0"
_SHARDS = {shards}


class {cls}(datasets.GeneratorBasedBuilder):
    VERSION = datasets.Version("1.0.0")

    def _info(self):
        return datasets.DatasetInfo(
            description=_DESCRIPTION,
            homepage=_HOMEPAGE,
            license=_LICENSE,
            features=datasets.Features({{
                "order_id": datasets.Value("string"),
                "image_ids": datasets.Sequence(datasets.Value("string")),
                "gestalt": datasets.Sequence(datasets.Image()),
                "ade": datasets.Sequence(datasets.Image()),
                "depth": datasets.Sequence(datasets.Image()),
                "K": datasets.Sequence(datasets.Array2D((3, 3), "float32")),
                "R": datasets.Sequence(datasets.Array2D((3, 3), "float32")),
                "t": datasets.Sequence(datasets.Array2D((3, 1), "float32")),
                "wf_vertices": datasets.Sequence(datasets.Sequence(datasets.Value("float32"))),
                "wf_edges": datasets.Sequence(datasets.Sequence(datasets.Value("int32"))),
                "wf_classifications": datasets.Sequence(datasets.Value("int32")),
                "{colmap}": datasets.Value("binary"),
            }}),
        )

    def _split_generators(self, dl_manager):
        files = dl_manager.download(_SHARDS)
        return [
            datasets.SplitGenerator(name=split, gen_kwargs={{"archives": [dl_manager.iter_archive(f) for f in paths]}})
            for split, paths in files.items()
        ]

    def _generate_examples(self, archives):
        for archive in archives:
            sample, key = {{}}, None
            for path, fh in archive:
                k, _, field = os.path.basename(path).partition(".")
                if key is not None and k != key:
                    yield key, self._decode(sample)
                    sample = {{}}
                key = k
                sample[field] = fh.read()
            if key is not None:
                yield key, self._decode(sample)

    @staticmethod
    def _decode(sample):
        row = json.loads(sample.pop("json"))
        for mod in ("gestalt", "ade", "depth"):
            keys = sorted((k for k in sample if k.startswith(mod + ".")), key=lambda k: int(k.split(".")[1]))
            row[mod] = [{{"bytes": sample[k], "path": None}} for k in keys]
        row["{colmap}"] = sample.get("{colmap}")
        return row
'''


def _card(front: dict[str, Any], body: str) -> str:
    import yaml

    return "---\n" + yaml.safe_dump(front, sort_keys=False) + "---\n\n" + body


def _variant(rows: Iterable[Mapping[str, Any]]) -> str:
    return "2026" if any("colmap" in r for r in rows) else "2025"


def make_script_repo(folder: str | os.PathLike[str], rows_by_split: Mapping[str, list[dict]],
                     name: str = "hoho25k", *, shard_size: int = 2, members: Any = None) -> list[str]:
    """Write a loading-script dataset repo like ``usm3d/hoho25k`` into ``folder``; returns its files.

    Layout: ``{name}.py`` (a ``GeneratorBasedBuilder``, never run), ``README.md`` (license, gating
    prompt, ``dataset_info`` features/splits) and ``data/{split}/{name}-{split}-{i:05d}.tar`` with
    ``shard_size`` webdataset samples each: ``members(row)`` (default ``row_to_webdataset``; e.g.
    ``row_to_template2024``).
    """
    members = members or row_to_webdataset
    folder = Path(folder)
    shards: dict[str, list[str]] = {}
    for split, rows in rows_by_split.items():
        out_dir = folder / "data" / split
        out_dir.mkdir(parents=True, exist_ok=True)
        shards[split] = []
        for i in range(0, max(len(rows), 1), shard_size):
            rel = f"data/{split}/{name}-{split}-{i // shard_size:05d}.tar"
            with tarfile.open(folder / rel, "w", format=tarfile.USTAR_FORMAT) as tar:
                for row in rows[i:i + shard_size]:
                    for suffix, data in members(row).items():
                        _add_member(tar, f"{row['order_id']}.{suffix}", data)
            shards[split].append(rel)
    all_rows = [r for rows in rows_by_split.values() for r in rows]
    colmap = "colmap" if _variant(all_rows) == "2026" else "colmap_binary"
    year = "2026" if colmap == "colmap" else "2025"
    cls = "".join(p.capitalize() for p in re.split(r"[^0-9a-zA-Z]+", name) if p) or "Hoho"
    (folder / f"{name}.py").write_text(
        _SCRIPT.format(year=year, name=name, cls=cls, colmap=colmap, shards=json.dumps(shards, indent=4)),
        encoding="utf-8")
    front = {
        "license": "cc-by-nc-4.0",
        "pretty_name": f"HoHo{year}",
        "extra_gated_prompt": ("You agree to use this dataset for non-commercial research only and "
                               "not to attempt to identify the buildings' owners."),
        "extra_gated_fields": {"Affiliation": "text", "I agree to the terms": "checkbox"},
        "dataset_info": {
            "features": parquet_features(year)._to_yaml_list(),
            "splits": [{"name": s, "num_examples": len(r)} for s, r in rows_by_split.items()],
        },
    }
    body = (f"# HoHo{year}\n\nLoad with `load_dataset(\"usm3d/{name}\", trust_remote_code=True)`; "
            "the shards are webdataset tars under `data/{split}/`.\n")
    (folder / "README.md").write_text(_card(front, body), encoding="utf-8")
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def parquet_features(variant: str = "2025") -> Any:
    """The ``datasets.Features`` of a decoded HoHo row of ``variant`` ("2025" or "2026")."""
    from datasets import Features, Image, List, Value

    f32 = Value("float32")
    feats: dict[str, Any] = {
        "order_id": Value("string"),
        "image_ids": List(Value("string")),
        "gestalt": List(Image()),
        "ade": List(Image()),
        "depth": List(Image()),
        "K": List(List(List(f32))),
        "R": List(List(List(f32))),
        "t": List(List(List(f32))),  # per view (3, 1), as the rows hold it
        "wf_vertices": List(List(f32)),
        "wf_edges": List(List(Value("int32"))),
        "wf_classifications": List(Value("int32")),
    }
    if variant == "2026":
        feats["colmap"] = Value("binary")
        feats["pose_only_in_colmap"] = List(Value("bool"))
    else:
        feats["colmap_binary"] = Value("binary")
    return Features(feats)


def _parquet_row(row: Mapping[str, Any], keys: Iterable[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in keys:
        v = row.get(k)
        if k in _IMAGE_FIELDS:
            out[k] = [{"bytes": _png(im), "path": None} for im in (v or [])]
        elif k in _BYTES_FIELDS:
            out[k] = bytes(v) if v is not None else None
        else:
            out[k] = _jsonable(v)
    return out


def make_parquet_repo(folder: str | os.PathLike[str], rows_by_split: Mapping[str, list[dict]]) -> list[str]:
    """Write a plain parquet data repo into ``folder``; returns its files.

    ``data/{split}-00000-of-00001.parquet`` per split (``datasets.Dataset.to_parquet`` with
    ``parquet_features``) and a ``README.md`` whose YAML has ``dataset_info`` and ``configs``.
    """
    import datasets
    from datasets import Dataset

    folder = Path(folder)
    (folder / "data").mkdir(parents=True, exist_ok=True)
    all_rows = [r for rows in rows_by_split.values() for r in rows]
    features = parquet_features(_variant(all_rows))
    splits = []
    for split, rows in rows_by_split.items():
        ds = Dataset.from_list([_parquet_row(r, features) for r in rows], features=features)
        path = folder / "data" / f"{split}-00000-of-00001.parquet"
        quiet = datasets.are_progress_bars_disabled()
        datasets.disable_progress_bars()
        try:
            ds.to_parquet(str(path))
        finally:
            if not quiet:
                datasets.enable_progress_bars()
        splits.append({"name": split, "num_bytes": path.stat().st_size, "num_examples": len(rows)})
    front = {
        "license": "cc-by-nc-4.0",
        "dataset_info": {"features": features._to_yaml_list(), "splits": splits},
        "configs": [{"config_name": "default",
                     "data_files": [{"split": s, "path": f"data/{s}-*"} for s in rows_by_split]}],
    }
    (folder / "README.md").write_text(_card(front, "# HoHo (parquet)\n"), encoding="utf-8")
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
