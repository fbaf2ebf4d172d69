"""A faithful local stand-in of the Hugging Face Hub for end-to-end tests (issue 11).

The real clients (``huggingface_hub``: ``HfApi``, ``HfFileSystem``, ``hf_hub_download``,
``snapshot_download``; ``datasets.load_dataset(..., streaming=True)``) are routed here by their
own means: ``HF_ENDPOINT`` plus tmp ``HF_HOME``/``HF_HUB_CACHE``/``HF_DATASETS_CACHE``, set in the
environment of a subprocess (``StandinHub.env``). Nothing of the project is patched.

What is served (the subset of the Hub HTTP API these clients call, dataset repos only):

- ``GET /api/datasets/{repo}[/revision/{rev}]``: dataset info (``id``, ``sha``, ``siblings``,
  ``cardData`` from the README's YAML, ``gated``, ``private``, ``lastModified``, ...).
- ``GET /api/datasets/{repo}/tree/{rev}[/{path}]``: ``recursive``/``expand``, cursor pagination
  through a ``Link: <...>; rel="next"`` header (``page_size`` entries, 50 with ``expand``).
- ``POST /api/datasets/{repo}/paths-info/{rev}`` (form or JSON body), ``GET .../refs``,
  ``GET .../commits/{rev}``, ``GET /api/whoami-v2``.
- ``HEAD``/``GET /datasets/{repo}/resolve/{rev}/{path}``: small text files answered directly
  (``ETag`` = git blob id); LFS files (tar, parquet, images, ... or >= 10 MiB) answered with a 302
  to ``/repos/{repo}/{sha256}`` on a second "CDN" server (another port, so ``httpx`` drops the
  ``Authorization`` header as it does for the real CDN) with ``X-Linked-Etag``/``X-Linked-Size``. Both carry ``X-Repo-Commit``,
  ``Accept-Ranges: bytes`` and honour ``Range`` (206 / 416).
- Revisions: ``main`` plus any extra branch/tag (``refs/convert/parquet`` included), addressed by
  name (URL-encoded ``refs%2Fconvert%2Fparquet`` or not) or by their fake 40-hex commit sha.
- Errors as the Hub sends them (``X-Error-Code``/``X-Error-Message`` + JSON ``error``): unknown or
  private repo -> 401 ``RepoNotFound`` (no token) / 404 (token); gated repo file without access ->
  401 ``GatedRepo`` (no token) / 403 ``GatedRepo`` (other token), while its metadata (info, tree)
  and its ``README.md``/``.gitattributes`` stay public; unknown revision -> 404
  ``RevisionNotFound``; unknown file -> 404 ``EntryNotFound``.

Auth model: any bearer token is a valid user; a gated/private repo grants access only to the
token given in ``add_dataset``. Tokens are never logged or stored in ``requests``.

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
import hashlib
import io
import json
import os
import re
import tarfile
import threading
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Iterable, Mapping
from urllib.parse import parse_qs, unquote, urlencode, urlsplit

__all__ = [
    "StandinHub",
    "Request",
    "fake_sha",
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
_PROXY_VARS = ("http_proxy", "https_proxy", "all_proxy", "no_proxy")


def fake_sha(*parts: str) -> str:
    """A stable fake 40-hex git id derived from ``parts``."""
    return hashlib.sha1("\0".join(parts).encode()).hexdigest()


def _git_blob_id(data: bytes) -> str:
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


# ----------------------------------------------------------------------------- repo model


@dataclass(frozen=True)
class _File:
    path: str
    size: int
    blob_id: str  # git blob id of the content (or of the LFS pointer)
    sha256: str | None  # LFS oid, None for a regular git file
    source: Path
    pointer_size: int = 0


@dataclass
class _Revision:
    name: str
    sha: str
    files: dict[str, _File]
    dirs: set[str]
    card_data: dict[str, Any]

    def tree_id(self, d: str) -> str:
        return fake_sha("tree", self.sha, d)


@dataclass
class _Repo:
    repo_id: str
    gated: bool | str
    private: bool
    token: str | None
    revisions: dict[str, _Revision]

    def find_revision(self, rev: str) -> _Revision | None:
        if rev in self.revisions:
            return self.revisions[rev]
        for r in self.revisions.values():
            if len(rev) >= 7 and r.sha.startswith(rev.lower()):
                return r
        return None


def _scan(repo_id: str, name: str, folder: Path) -> _Revision:
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"not a folder: {folder}")
    files: dict[str, _File] = {}
    dirs: set[str] = set()
    for p in sorted(folder.rglob("*")):
        if not p.is_file() or ".git" in p.relative_to(folder).parts:
            continue
        rel = p.relative_to(folder).as_posix()
        data = p.read_bytes()
        parent = rel.rpartition("/")[0]
        while parent:
            dirs.add(parent)
            parent = parent.rpartition("/")[0]
        if rel.lower().endswith(LFS_SUFFIXES) or len(data) >= LFS_THRESHOLD:
            sha256 = hashlib.sha256(data).hexdigest()
            pointer = (f"version https://git-lfs.github.com/spec/v1\noid sha256:{sha256}\n"
                       f"size {len(data)}\n").encode()
            files[rel] = _File(rel, len(data), _git_blob_id(pointer), sha256, p, len(pointer))
        else:
            files[rel] = _File(rel, len(data), _git_blob_id(data), None, p)
    sha = fake_sha("commit", repo_id, name, *(f"{f.path}:{f.blob_id}" for f in files.values()))
    card: dict[str, Any] = {}
    if "README.md" in files:
        card = _card_yaml(files["README.md"].source.read_text(encoding="utf-8"))
    return _Revision(name, sha, files, dirs, card)


def _card_yaml(text: str) -> dict[str, Any]:
    import yaml

    m = re.match(r"^---\s*\n(.*?\n)---\s*(\n|$)", text, re.S)
    if not m:
        return {}
    data = yaml.safe_load(m.group(1))
    return data if isinstance(data, dict) else {}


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


class _Reply(Exception):
    def __init__(self, status: int, headers: dict[str, str] | None = None, body: bytes = b"",
                 error_code: str | None = None, message: str | None = None):
        super().__init__(status)
        self.status, self.headers, self.body = status, dict(headers or {}), body
        if message is not None:
            self.headers.setdefault("Content-Type", "application/json; charset=utf-8")
            self.headers["X-Error-Message"] = message
            self.body = json.dumps({"error": message}).encode()
        if error_code is not None:
            self.headers["X-Error-Code"] = error_code


# ----------------------------------------------------------------------------- the server


class StandinHub:
    """Context manager serving dataset repos on 127.0.0.1 like the Hugging Face Hub.

    ``with StandinHub(tmp_path / "hub") as hub: hub.add_dataset("o/n", folder)``; run the clients in
    a subprocess with ``env=hub.env()``. ``root`` holds the tmp ``HF_HOME``.
    """

    def __init__(self, root: str | os.PathLike[str], *, page_size: int = 1000):
        self.root = Path(root)
        self.page_size = page_size
        self._repos: dict[str, _Repo] = {}
        self._records: list[Request] = []
        self._lock = threading.Lock()
        self._hub: ThreadingHTTPServer | None = None
        self._cdn: ThreadingHTTPServer | None = None
        self._threads: list[threading.Thread] = []

    # -- lifecycle
    def __enter__(self) -> "StandinHub":
        self.root.mkdir(parents=True, exist_ok=True)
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

    # -- repos
    def add_dataset(self, repo_id: str, folder: str | os.PathLike[str], *, gated: bool | str = False,
                    private: bool = False, token: str | None = None,
                    revisions: Mapping[str, str | os.PathLike[str]] | None = None) -> dict[str, str]:
        """Serve ``folder`` as dataset repo ``repo_id`` (branch ``main``); returns revision -> commit sha.

        ``revisions`` adds other branches/tags (e.g. ``{"v1.0": dir, "refs/convert/parquet": dir}``).
        ``gated`` (True -> ``"auto"``, or ``"manual"``) / ``private`` repos are readable with ``token``
        only. Folders are scanned now: do not change them afterwards.
        """
        if repo_id.count("/") != 1:
            raise ValueError(f"repo_id must be 'owner/name': {repo_id!r}")
        if (gated or private) and not token:
            raise ValueError("a gated or private repo needs the token that may read it")
        revs = {"main": _scan(repo_id, "main", Path(folder))}
        for name, f in (revisions or {}).items():
            revs[name] = _scan(repo_id, name, Path(f))
        g: bool | str = ("auto" if gated is True else gated) or False
        with self._lock:
            self._repos[repo_id] = _Repo(repo_id, g, private, token, revs)
        return {name: r.sha for name, r in revs.items()}

    # -- client environment
    def env(self, token: str | None = None, *, home: str | os.PathLike[str] | None = None,
            base: Mapping[str, str] | None = None) -> dict[str, str]:
        """Environment for a client subprocess: this hub as endpoint, tmp caches, ``HF_TOKEN`` if given.

        Starts from ``base`` (default ``os.environ``) minus every ``HF_*``/``HUGGINGFACE_*`` and proxy
        variable. ``home`` overrides the ``HF_HOME`` folder (default ``root/hf_home``).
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

    # -- request handling (called from server threads)
    def _lfs_lookup(self, repo_id: str, sha256: str) -> _File | None:
        with self._lock:
            repo = self._repos.get(repo_id)
        for rev in repo.revisions.values() if repo else ():
            for f in rev.files.values():
                if f.sha256 == sha256:
                    return f
        return None

    def _repo(self, repo_id: str, token: str | None) -> _Repo:
        with self._lock:
            repo = self._repos.get(repo_id)
        if repo is None or (repo.private and token != repo.token):
            if token:
                raise _Reply(404, error_code="RepoNotFound", message="Repository not found")
            raise _Reply(401, error_code="RepoNotFound", message="Invalid username or password.")
        return repo

    @staticmethod
    def _check_gate(repo: _Repo, token: str | None, path: str) -> None:
        if not repo.gated or token == repo.token or path in PUBLIC_IN_GATED:
            return
        if token:
            raise _Reply(403, error_code="GatedRepo", message=(
                f"Access to dataset {repo.repo_id} is restricted and you are not in the authorized list. "
                f"Visit https://huggingface.co/datasets/{repo.repo_id} to ask for access."))
        raise _Reply(401, error_code="GatedRepo", message=(
            f"Access to dataset {repo.repo_id} is restricted. You must have access to it and be "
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
        last = {"id": rev.sha, "title": "Upload dataset", "date": LAST_MODIFIED}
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
            if not token:
                raise _Reply(401, message="Invalid credentials in Authorization header")
            return _json({"type": "user", "name": "standin-user", "fullname": "Stand-in User",
                          "auth": {"type": "access_token", "accessToken": {"role": "read"}}}) + ({},)
        if len(segs) < 3 or segs[0] not in ("datasets", "models", "spaces"):
            raise _Reply(404, message="Sorry, we can't find the page you are looking for.")
        if segs[0] != "datasets":  # only dataset repos exist here
            self._repo("\0", token)
        repo_id = "/".join(segs[1:3])
        repo = self._repo(repo_id, token)
        rest = segs[3:]
        extra = {"repo_id": repo_id}
        if not rest or rest[0] == "revision":
            rev = self._revision(repo, "/".join(rest[1:]) if rest else "main")
            return _json(self._info(repo, rev, blobs=_flag(query, "blobs"))) + (extra,)
        op = rest[0]
        if op == "refs" and len(rest) == 1:
            refs: dict[str, list[dict[str, str]]] = {"branches": [], "converts": [], "tags": []}
            for r in repo.revisions.values():
                kind = ("converts" if r.name.startswith("refs/convert/")
                        else "tags" if r.name.startswith("refs/tags/") or re.match(r"v?\d", r.name)
                        else "branches")
                short = r.name.rpartition("/")[2] if r.name.startswith("refs/") else r.name
                ref = r.name if r.name.startswith("refs/") else \
                    f"refs/{'tags' if kind == 'tags' else 'heads'}/{r.name}"
                refs[kind].append({"name": short, "ref": ref, "targetCommit": r.sha})
            if _flag(query, "include_prs"):
                refs["pullRequests"] = []
            return _json(refs) + (extra,)
        if op in ("tree", "paths-info", "commits") and len(rest) >= 2:
            name, tail = self._split_rev(repo, rest[1:])
            rev = self._revision(repo, name)
            if op == "commits":
                return _json([{"id": rev.sha, "title": "Upload dataset", "message": "", "authors": [
                    {"user": "standin-user"}], "date": LAST_MODIFIED}]) + (extra,)
            if op == "paths-info":
                if method != "POST":
                    raise _Reply(404, message="Not Found")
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
        raise _Reply(404, message="Sorry, we can't find the page you are looking for.")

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
        return {
            "_id": fake_sha("id", repo.repo_id)[:24], "id": repo.repo_id, "author": owner,
            "sha": rev.sha, "lastModified": LAST_MODIFIED, "createdAt": LAST_MODIFIED,
            "private": repo.private, "gated": repo.gated, "disabled": False,
            "downloads": 0, "likes": 0, "tags": _tags(rev.card_data), "cardData": rev.card_data,
            "siblings": siblings, "usedStorage": sum(f.size for f in rev.files.values()),
            "description": rev.card_data.get("pretty_name", name),
        }

    def handle_resolve(self, h: "_Handler", method: str, segs: list[str], token: str | None
                       ) -> tuple[int, dict[str, str], Any, dict[str, Any]]:
        """``/datasets/{repo}/resolve/{rev}/{path}``."""
        repo_id = "/".join(segs[1:3])
        repo = self._repo(repo_id, token)
        name, tail = self._split_rev(repo, segs[4:])
        path = "/".join(tail)
        self._check_gate(repo, token, path)
        rev = self._revision(repo, name)
        f = rev.files.get(path)
        if f is None:
            raise _Reply(404, error_code="EntryNotFound", message="Entry not found")
        common = {"X-Repo-Commit": rev.sha, "Accept-Ranges": "bytes", "Vary": "Origin, Accept"}
        if f.sha256 is not None:
            loc = (f"{self.cdn_url}/repos/{repo_id}/{f.sha256}"
                   f"?{urlencode({'filename': path.rpartition('/')[2], 'Expires': '1893456000'})}")
            headers = {**common, "Location": loc, "ETag": f'"{f.blob_id}"',
                       "X-Linked-Etag": f'"{f.sha256}"', "X-Linked-Size": str(f.size),
                       "Content-Type": "text/plain; charset=utf-8"}
            return 302, headers, b"Found. Redirecting to " + loc.encode(), {"repo_id": repo_id}
        status, headers, body, rng = _ranged(h, f)
        headers.update(common, ETag=f'"{f.blob_id}"')
        extra = {"repo_id": repo_id, "file": path if method == "GET" and status in (200, 206) else None}
        return status, headers, body, extra

    def handle_cdn(self, h: "_Handler", method: str, segs: list[str]
                   ) -> tuple[int, dict[str, str], Any, dict[str, Any]]:
        """The CDN host: ``/repos/{repo}/{sha256}`` (a signed URL: no auth needed)."""
        repo_id = "/".join(segs[1:3])
        f = self._lfs_lookup(repo_id, segs[3]) if len(segs) == 4 and segs[0] == "repos" else None
        if f is None:
            raise _Reply(404, {"Content-Type": "application/xml"}, b"<Error><Code>NoSuchKey</Code></Error>")
        status, headers, body, _ = _ranged(h, f)
        headers["ETag"] = f'"{f.sha256}"'
        return status, headers, body, {"repo_id": repo_id,
                                       "file": f.path if method == "GET" and status in (200, 206) else None}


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

    def log_message(self, format: str, *args: Any) -> None:  # no access log (and no tokens)
        pass

    def do_HEAD(self) -> None:
        self._dispatch("HEAD")

    def do_GET(self) -> None:
        self._dispatch("GET")

    def do_POST(self) -> None:
        self._dispatch("POST")

    def do_CONNECT(self) -> None:
        self._dispatch("CONNECT")

    def _body(self) -> bytes:
        if not hasattr(self, "_cached_body"):
            n = int(self.headers.get("Content-Length") or 0)
            self._cached_body = self.rfile.read(n) if n else b""
        return self._cached_body

    def form_paths(self) -> tuple[list[str], bool]:
        """``paths``/``expand`` of a paths-info body (form-encoded, as huggingface_hub sends, or JSON)."""
        raw = self._body()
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
        if method == "CONNECT" or not raw_path.startswith("/"):
            self._proxy(method)
            return
        self._body()  # keep-alive: always consume a request body
        segs = [unquote(s) for s in raw_path.split("/")[1:] if s != ""]
        query = parse_qs(query_s, keep_blank_values=True)
        token = self._token()
        try:
            if role == "cdn":
                if method not in ("GET", "HEAD"):
                    raise _Reply(405)
                status, headers, body, extra = hub.handle_cdn(self, method, segs)
            elif segs[:1] == ["api"]:
                status, headers, body, extra = hub.handle_api(self, method, segs[1:], query, token)
            elif len(segs) >= 6 and segs[0] == "datasets" and segs[3] == "resolve":
                if method not in ("GET", "HEAD"):
                    raise _Reply(405)
                status, headers, body, extra = hub.handle_resolve(self, method, segs, token)
            elif len(segs) >= 4 and segs[2] == "resolve":  # model repo URL: none exist here
                hub._repo("\0", token)
                raise AssertionError("unreachable")
            else:
                raise _Reply(404, message="Sorry, we can't find the page you are looking for.")
        except _Reply as r:
            status, headers, body = r.status, r.headers, r.body
        except Exception as e:  # a bug of the stand-in: answer 500 with the reason
            status, headers, body = 500, {"Content-Type": "text/plain"}, f"stand-in error: {e!r}".encode()
        headers.setdefault("X-Request-Id", fake_sha(str(id(self)), raw_path)[:16])
        # recorded before answering: the client may be gone by the time the answer is written
        hub._record(Request(
            method=method, path=unquote(raw_path), query=query_s, had_auth="Authorization" in self.headers,
            status=status, server=role, range=self.headers.get("Range"),
            repo_id=extra.get("repo_id"), file=extra.get("file"), raw_path=raw_path))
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
        if method == "POST":
            self._body()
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
