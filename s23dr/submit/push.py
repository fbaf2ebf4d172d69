"""``python -m s23dr.submit push DIR --repo OWNER/NAME [--private]``: the submission repo to the hub.

``huggingface_hub``'s ``create_repo`` (a model repo, ``exist_ok``), then the repo's
``.gitattributes`` in a commit of its own, so that the hub stores the wheels and weights it
names through LFS when ``upload_folder`` uploads the rest in the next commit. The token comes
from ``HF_TOKEN`` or the saved ``hf auth login`` and is never logged. The leaderboard then
``snapshot_download``s this repo into ``/tmp/model`` and runs ``script.py`` there: ``main`` as it
is when the submission is evaluated (no revision), so the command prints the commit it made and
the repo's URL. A ``params.json`` in the folder is never uploaded (the runner writes its own,
and one in the repo would overwrite it).
"""
from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("s23dr.submit")

_REPO_ID = re.compile(r"^[\w.-]+/[\w.-]+$")


class PushError(RuntimeError):
    """The push could not be done; the message says why (never the token)."""


@dataclass(frozen=True)
class Pushed:
    """What ``push`` made: the model repo's URL, the commit's id and its URL, and the branch."""

    repo_url: str
    commit: str
    commit_url: str
    revision: str


def push(folder: str | os.PathLike, repo_id: str, private: bool = False, token: str | None = None,
         revision: str | None = None, message: str | None = None) -> Pushed:
    """Create ``repo_id`` (if needed) and upload ``folder`` to it; what was made."""
    from huggingface_hub import HfApi
    from huggingface_hub import errors as hub

    folder = Path(folder)
    if not (folder / "script.py").is_file():
        raise PushError(f"{folder} has no script.py: not a submission repo (python -m s23dr.submit build --out DIR)")
    if not _REPO_ID.match(repo_id):
        raise PushError(f"--repo {repo_id!r}: expected OWNER/NAME")
    api = HfApi(token=token)
    files = [p for p in folder.rglob("*") if p.is_file() and ".git" not in p.relative_to(folder).parts]
    size = sum(p.stat().st_size for p in files)
    try:
        url = api.create_repo(repo_id, repo_type="model", private=private, exist_ok=True)
        log.info("model repo %s%s", url, " (private)" if private else "")
        if (folder / ".gitattributes").is_file():
            api.upload_file(path_or_fileobj=str(folder / ".gitattributes"), path_in_repo=".gitattributes",
                            repo_id=repo_id, repo_type="model", revision=revision,
                            commit_message="LFS rules of the s23dr submission repo")
        log.info("uploading %d files, %.1f MB, from %s", len(files), size / 1e6, folder)
        info = api.upload_folder(folder_path=str(folder), repo_id=repo_id, repo_type="model", revision=revision,
                                 commit_message=message or "s23dr submission (python -m s23dr.submit build)",
                                 ignore_patterns=[".git/*", "**/__pycache__/*", "*.pyc", "params.json"])
    except hub.HfHubHTTPError as exc:
        status = getattr(getattr(exc, "response", None), "status_code", None)
        if status in (401, 403):
            raise PushError(f"the hub refused to let this token write to {repo_id} (HTTP {status}): log in with a "
                            f"token that has write access (`hf auth login`) or set HF_TOKEN") from None
        raise PushError(f"the hub answered HTTP {status} while pushing to {repo_id}: "
                        f"{str(exc).strip().splitlines()[0]}") from None
    except (OSError, ConnectionError) as exc:
        raise PushError(f"cannot reach the hub to push {repo_id}: {type(exc).__name__}: {exc}") from None
    pushed = Pushed(str(url), str(getattr(info, "oid", "") or ""), str(getattr(info, "commit_url", "") or info),
                    revision or "main")
    log.info("pushed %s: commit %s on %s", repo_id, pushed.commit, pushed.revision)
    return pushed
