"""The rehearsal: a submission repo run the way the leaderboard runs it, then a report.

``python -m s23dr.submit check DIR --data SRC [--bare [--image runner|minimal|lean]] [--python PY]
[--variant 2025|2026] [--guard auto|seccomp|shim|python]``:

1. a copy of DIR as the harness's ``output_path`` (``/tmp/model`` there), with a
   ``params.json`` of the competition's fields (2025: ``submission.parquet``, 2026:
   ``submission.json``);
2. SRC's samples laid out as the competition's ``/tmp/data``: public then private tar shards
   beside a ``.py`` loader, without their GT (a test set has none). A SRC that already has that
   layout (paths with ``public`` / ``private``) is copied as it is, bytes and member names kept;
3. ``python script.py`` in the copy as the runner starts it: under the runner's seccomp filter
   (``sandbox.guard``; the ``LD_PRELOAD`` shim only where seccomp cannot be installed), with the
   environment the runner's image sets (``HOME``, ``HF_HOME``, ``HF_HUB_ENABLE_HF_TRANSFER``, a
   fresh ``HOME``), the given interpreter (``--bare``: a fresh one laid out as ``--image``, the
   runner's by default, ``bare.fresh``), killed at the time limit. ``script.py`` finds the data
   through ``S23DR_COMPETITION_DATA`` (``/tmp/data`` itself may hold something else here);
4. the report: which guard ran, exit status and time, whether the entry tried to connect (the
   shim and the Python guard count attempts; the filter, like the runner's, does not), the
   submission file and its columns, one row per sample in order (public, then private), each
   sample's method and failure, the packages the entry installed from ``packages/``, and the
   scores where SRC has GT (``s23dr.metric``, here, not in the rehearsal).

Any defect (a failed run, a kill, a missing file, column or row, a failed sample, a connect
attempt, a traceback in the log) makes ``ok`` false and the command exit 1.
"""
from __future__ import annotations

import json
import logging
import math
import os
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..entry import read_entry
from .sandbox import CONNECT_LOG_ENV, Finished, connect_attempts, guard, run_as_harness

log = logging.getLogger("s23dr.submit")

SUBMISSION_COLS: tuple[str, ...] = ("order_id", "wf_vertices", "wf_edges", "wf_classifications")
#: the competition fields of each variant's params.json (ids: the rehearsal's own)
VARIANTS: dict[str, dict[str, Any]] = {
    "2025": {"competition_id": "s23dr-check/S23DR2025", "dataset": "s23dr-check/hoho25k-test",
             "submission_filenames": ["submission.parquet"]},
    "2026": {"competition_id": "s23dr-check/S23DR2026", "dataset": "s23dr-check/hoho22k-2026-test",
             "submission_filenames": ["submission.json"]},
}
GT_FIELDS: tuple[str, ...] = ("wf_vertices", "wf_edges", "wf_classifications")
SHARD_SIZE = 25
LOADER = '''"""Stand-in for the organisers' loading script of the test repo (s23dr.submit check).

The leaderboard's /tmp/data holds one beside the public and private shards; s23dr's entry
reads the shards and never runs it.
"""
'''


class CheckError(RuntimeError):
    """The rehearsal could not be set up (bad folder or data); the message says why."""


@dataclass(frozen=True)
class CheckConfig:
    """How the rehearsal runs (the CLI's flags)."""

    variant: str = "2025"
    time_limit: float = 600.0
    python: str | None = None  # None: this interpreter
    bare: bool = False
    limit: int | None = None
    split: str | None = None
    private_fraction: float = 0.5
    workdir: Path | None = None
    guard: str = "auto"
    image: str = "runner"  # with bare: image.NAMES


@dataclass
class Report:
    """What the rehearsal saw; ``ok`` when nothing is a defect."""

    lines: list[str] = field(default_factory=list)
    defects: list[str] = field(default_factory=list)
    scores: dict[str, float] = field(default_factory=dict)
    rows: list[dict[str, Any]] = field(default_factory=list)  # per sample: order_id, part, method, ...
    workdir: Path | None = None
    seconds: float = math.nan

    @property
    def ok(self) -> bool:
        return not self.defects

    def say(self, line: str) -> None:
        self.lines.append(line)

    def defect(self, line: str) -> None:
        self.defects.append(line)

    def text(self) -> str:
        out = list(self.lines)
        out.append("")
        if self.defects:
            out.append(f"DEFECTS ({len(self.defects)}):")
            out += [f"  - {d}" for d in self.defects]
            if self.workdir is not None:
                out.append(f"the rehearsal's files (log, data, copy of the repo) are kept in {self.workdir}")
        else:
            out.append("OK: the entry ran as the leaderboard runs it and wrote a complete submission")
        return "\n".join(out)


# --------------------------------------------------------------------------- the data

@dataclass(frozen=True)
class Laid:
    """The test data as laid out: order ids (public then private), their part, and their GT."""

    order_ids: tuple[str, ...]
    parts: tuple[str, ...]
    gt: dict[str, Any]
    copied: bool  # SRC's own files (True) or rewritten in s23dr's layout


def lay_out(src: str, split: str | None, limit: int | None, private_fraction: float, out: Path) -> Laid:
    """SRC's samples as the competition's ``/tmp/data`` in ``out`` (the module docstring)."""
    from ..data import ERROR_KEY, iter_rows, resolve, write_shards
    from ..sample import Wireframe

    source = resolve(src, split)
    ids, parts, gt = [], [], {}
    if source.kind == "competition" and limit is None:
        root = Path(src)
        for f in source.files:
            dst = out / f.relative_to(root)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, dst)
        (out / "hoho_test.py").write_text(LOADER)
        for row, part in _with_parts(source):
            ids.append(str(row["order_id"]))
            parts.append(part)
            if row.get("wf_vertices") is not None and ERROR_KEY not in row:
                gt[ids[-1]] = Wireframe(row["wf_vertices"], row["wf_edges"])
        return Laid(tuple(ids), tuple(parts), gt, copied=True)
    kept = []
    for n, row in enumerate(iter_rows(src, split)):
        if limit is not None and n >= limit:
            break
        if ERROR_KEY in row:
            raise CheckError(f"sample {row.get('order_id')} of {src} cannot be read ({row[ERROR_KEY]}): "
                             f"run `python -m s23dr.data inspect {src}`")
        oid = str(row["order_id"])
        if row.get("wf_vertices") is not None and row.get("wf_edges") is not None:
            gt[oid] = Wireframe(row["wf_vertices"], row["wf_edges"])
        kept.append({k: v for k, v in row.items() if k not in GT_FIELDS})
        ids.append(oid)
    if not kept:
        raise CheckError(f"{src} gave no samples")
    n_private = int(round(len(kept) * private_fraction)) if len(kept) > 1 else 0
    n_public = len(kept) - n_private
    write_shards(kept[:n_public], out / "data" / "public", shard_size=SHARD_SIZE, prefix="test-public")
    if n_private:
        write_shards(kept[n_public:], out / "data" / "private", shard_size=SHARD_SIZE, prefix="test-private")
    (out / "hoho_test.py").write_text(LOADER)
    return Laid(tuple(ids), tuple(["public"] * n_public + ["private"] * n_private), gt, copied=False)


def _with_parts(source):
    """``(row, "public" | "private")`` of a competition source's rows, from the file each came from."""
    from ..data import read_shard

    for f in source.files:
        part = "public" if "public" in str(f).lower() else "private" if "private" in str(f).lower() else "other"
        for row in read_shard(f):
            yield row, part


# --------------------------------------------------------------------------- the run

def check(folder: str | os.PathLike, src: str, cfg: CheckConfig = CheckConfig()) -> Report:
    """Rehearse the leaderboard's run of the submission repo ``folder`` on ``src``."""
    folder = Path(folder)
    if not (folder / "script.py").is_file():
        raise CheckError(f"{folder} has no script.py: not a submission repo (python -m s23dr.submit build --out DIR)")
    if cfg.variant not in VARIANTS:
        raise CheckError(f"--variant {cfg.variant!r}: expected one of {', '.join(VARIANTS)}")
    work = Path(cfg.workdir) if cfg.workdir else Path(tempfile.mkdtemp(prefix="s23dr-check-"))
    work.mkdir(parents=True, exist_ok=True)
    rep = Report(workdir=work)
    model, data, home = work / "model", work / "data", work / "home"
    for d in (model, data, home):
        if d.exists():
            shutil.rmtree(d)
    shutil.copytree(folder, model, ignore=shutil.ignore_patterns(".git", "__pycache__", "*.pyc"))
    params = {"competition_id": VARIANTS[cfg.variant]["competition_id"], "competition_type": "script",
              "submission_id_col": "order_id", "submission_cols": list(SUBMISSION_COLS),
              "output_path": str(model), "time_limit": cfg.time_limit, "dataset": VARIANTS[cfg.variant]["dataset"],
              "submission_filenames": VARIANTS[cfg.variant]["submission_filenames"]}
    (model / "params.json").write_text(json.dumps(params, indent=1))
    laid = lay_out(src, cfg.split, cfg.limit, cfg.private_fraction, data)
    n_pub = laid.parts.count("public")
    spec = os.environ.get("S23DR_MEMBERS")
    if laid.copied and spec and read_entry(model / "weights").members != spec:
        rep.say(f"note: SRC is read here with --members '{spec}', but the repo's weights/entry.json does not carry it, "
                f"so script.py reads the copied files without it (build the repo with --members '{spec}')")
    rep.say(f"submission repo {folder} -> {model} (output_path), variant {cfg.variant}, time limit {cfg.time_limit:.0f} s")
    rep.say(f"data {src} -> {data}: {n_pub} public + {len(laid.order_ids) - n_pub} private samples"
            + (" (its own files, copied)" if laid.copied else " (s23dr layout, GT removed)")
            + f"; GT for {len(laid.gt)} of them kept for scoring")

    python = _interpreter(rep, work, cfg)
    try:
        g = guard(work / "guard", cfg.guard)
    except RuntimeError as exc:
        raise CheckError(str(exc)) from None
    rep.say(f"network: {g.describe()}")
    connects, report_file, run_log = work / "connects.log", work / "run-report.jsonl", work / "run.log"
    for f in (connects, report_file):
        f.unlink(missing_ok=True)
    env = _harness_env(python, home, data, work, g.env, {CONNECT_LOG_ENV: str(connects),
                                                         "S23DR_RUN_REPORT": str(report_file)})
    finished = run_as_harness(python, model, env, cfg.time_limit, run_log, g.launcher)
    rep.seconds = finished.seconds
    _judge_run(rep, finished, run_log, connects, cfg, g.counts_attempts)
    _judge_file(rep, model / params["submission_filenames"][0], laid, report_file)
    if rep.ok and not cfg.workdir:
        shutil.rmtree(work, ignore_errors=True)
        rep.workdir = None
    return rep


def _interpreter(rep: Report, work: Path, cfg: CheckConfig) -> str:
    """The interpreter that runs ``script.py``: ``--python`` or this one, or with ``--bare`` a fresh
    environment laid out as ``--image`` over the image's Python version (found on this machine)."""
    if not cfg.bare:
        python = cfg.python or sys.executable
        rep.say(f"interpreter: {python}")
        return python
    from .bare import fresh, installed, interpreter_info, lean
    from .image import ImageError, find_interpreter, image

    try:
        img = lean() if cfg.image == "lean" else image(cfg.image)
    except ImageError as exc:
        raise CheckError(str(exc)) from None
    over = cfg.python or (find_interpreter(img.python) if img.python else sys.executable)
    if over is None:
        raise CheckError(f"the {img.name} image runs Python {img.python}, which is not on this machine: install it "
                         f"(e.g. `pyenv install {img.python}`) or name one with --python")
    version = interpreter_info(over)[0]
    if img.python and not version.startswith(img.python + "."):
        rep.say(f"note: --python {over} is Python {version}; the {img.name} image's is {img.python}")
    try:
        python = str(fresh(work, over, img))
    except RuntimeError as exc:
        raise CheckError(f"cannot lay out the {img.name} image over {over}: {exc}") from None
    have = {re.sub(r"[-_.]+", "-", d).lower(): v for d, v in installed(Path(python)).items()}
    shown = [f"{d} {have[d]}" for d in ("torch", "numpy", "pandas", "huggingface-hub", "pip") if d in have]
    rep.say(f"interpreter: a fresh environment {python} over Python {version} ({over}), {img.describe()}; "
            f"holds {len(have)} distributions: {', '.join(shown)}")
    return python


def _harness_env(python: str, home: Path, data: Path, work: Path, guard_env: dict[str, str],
                 extra: dict[str, str]) -> dict[str, str]:
    """The environment the runner gives the entry: what its image sets (``image.runner()``: ``HOME``,
    ``HF_HOME``, ``HF_HUB_ENABLE_HF_TRANSFER``, ...) over a fresh ``HOME``, the interpreter's folder
    first on ``PATH``, nothing of this shell's Python or hub settings."""
    from .image import runner

    home.mkdir(parents=True, exist_ok=True)
    tmp = work / "tmp"
    tmp.mkdir(exist_ok=True)
    path = os.pathsep.join([str(Path(python).parent), "/usr/local/bin", "/usr/bin", "/bin"])
    env = {"PATH": path, "LANG": "C.UTF-8", "TMPDIR": str(tmp), **runner().environment(home),
           "S23DR_COMPETITION_DATA": str(data), **extra}
    for key, value in guard_env.items():
        env[key] = os.pathsep.join([value, env[key]]) if key == "PYTHONPATH" and env.get(key) else value
    return env


def _judge_run(rep: Report, finished: Finished, run_log: Path, connects: Path, cfg: CheckConfig,
               counted: bool = True) -> None:
    text = run_log.read_text(errors="replace") if run_log.is_file() else ""
    if finished.killed:
        rep.defect(f"killed at the time limit ({cfg.time_limit:.0f} s): the leaderboard uploads the file as it is "
                   f"then, the rows not yet predicted holding the empty solution (none if it had not been written)")
    elif finished.returncode != 0:
        rep.defect(f"script.py exited {finished.returncode}; the log's last lines: "
                   + " | ".join(text.strip().splitlines()[-3:]))
    rep.say(f"run: exit status {finished.returncode if not finished.killed else 'killed'}, {finished.seconds:.1f} s"
            f" (log {run_log})")
    installed = [l.split(": ", 1)[-1] for l in text.splitlines() if "from " in l and "installing " in l]
    for line in installed:
        rep.say(f"packages: {line}")
    missing = [l for l in text.splitlines() if "missing packages:" in l]
    for line in missing:
        rep.defect(line.split(": ", 1)[-1] if "s23dr.bootstrap" in line else line)
    attempts = connect_attempts(connects)
    if not counted:
        rep.say("network: attempts are not counted under the seccomp filter (a refused call is an EPERM in "
                "the entry's own log)")
    elif attempts:
        rep.defect(f"the entry tried to connect {len(attempts)} times (all refused, as on the leaderboard): "
                   f"{', '.join(sorted(set(attempts))[:5])}")
    else:
        rep.say("network: no connect() attempted")
    if "Traceback (most recent call last)" in text:
        first = text.index("Traceback (most recent call last)")
        rep.defect("a traceback in the log: " + " | ".join(text[first:].strip().splitlines()[-2:]))


def _judge_file(rep: Report, path: Path, laid: Laid, report_file: Path) -> None:
    from ..submission import read_rows, wireframe_of

    if not path.is_file():
        rep.defect(f"no submission file {path.name}: the leaderboard would have nothing to upload")
        return
    try:
        rows = read_rows(path)
    except Exception as exc:
        rep.defect(f"{path.name} cannot be read: {type(exc).__name__}: {exc}")
        return
    cols = list(rows[0]) if rows else []
    missing = [c for c in SUBMISSION_COLS if rows and c not in rows[0]]
    rep.say(f"file: {path.name}, {len(rows)} rows, columns {', '.join(cols)}")
    if missing:
        rep.defect(f"{path.name} lacks the columns {missing} of submission_cols")
    got = [str(r.get("order_id")) for r in rows]
    want = list(laid.order_ids)
    if got != want:
        absent = [o for o in want if o not in set(got)]
        extra = [o for o in got if o not in set(want)]
        dup = len(got) - len(set(got))
        what = [f"{len(absent)} samples have no row ({', '.join(absent[:3])}{' ...' if len(absent) > 3 else ''})"
                if absent else "", f"{len(extra)} rows are not samples" if extra else "",
                f"{dup} duplicate rows" if dup else "",
                "the rows are not in the samples' order (public, then private)"
                if not absent and not extra and not dup else ""]
        rep.defect("; ".join(w for w in what if w))
    per = {}
    if report_file.is_file():
        for line in report_file.read_text().splitlines():
            r = json.loads(line)
            per[r["order_id"]] = r
    from ..metric import hss

    scores = []
    by_id = {str(r.get("order_id")): r for r in rows}
    for oid, part in zip(laid.order_ids, laid.parts):
        row = by_id.get(oid)
        info = per.get(oid, {})
        entry: dict[str, Any] = {"order_id": oid, "part": part, "method": info.get("method", "?"),
                                 "seconds": info.get("seconds"), "reason": info.get("reason")}
        if row is not None:
            try:
                wf = wireframe_of(row)
                bad = _invalid(wf)
            except Exception as exc:
                wf, bad = None, f"{type(exc).__name__}: {exc}"
            if bad:
                rep.defect(f"row {oid} is not a valid wireframe: {bad}")
            entry.update(vertices=len(wf.vertices) if wf is not None else 0,
                         edges=len(wf.edges) if wf is not None else 0, empty=bool(wf is None or wf.is_empty))
            if oid in laid.gt and wf is not None and not bad:
                g = laid.gt[oid]
                r = hss(wf.vertices, wf.edges, g.vertices, g.edges)
                entry.update(hss=float(r.hss), f1=float(r.f1), iou=float(r.iou))
        elif oid in laid.gt:
            entry.update(hss=0.0, f1=0.0, iou=0.0)
        if info.get("failed"):
            rep.defect(f"sample {oid} failed: {info.get('reason')}")
        if "hss" in entry:
            scores.append(entry)
        rep.rows.append(entry)
    rep.say("")
    rep.say(f"{'#':>4} {'part':<8} {'order_id':<28} {'method':<16} {'V':>4} {'E':>4} {'s':>6} {'HSS':>6}  note")
    for n, e in enumerate(rep.rows):
        note = e.get("reason") or ("empty solution" if e.get("empty") else "")
        hs = f"{e['hss']:.3f}" if "hss" in e else "-"
        sec = f"{e['seconds']:.2f}" if e.get("seconds") is not None else "-"
        rep.say(f"{n:>4} {e['part']:<8} {e['order_id'][:28]:<28} {e['method'][:16]:<16} {e.get('vertices', '-'):>4} "
                f"{e.get('edges', '-'):>4} {sec:>6} {hs:>6}  {note}")
    if scores:
        rep.scores = {k: float(np.mean([e[k] for e in scores])) for k in ("hss", "f1", "iou")}
        rep.scores["n"] = len(scores)
        for part in ("public", "private"):
            got_part = [e["hss"] for e in scores if e["part"] == part]
            if got_part:
                rep.scores[f"hss_{part}"] = float(np.mean(got_part))
        rep.say("")
        rep.say(f"scores over {len(scores)} samples with GT: mean HSS {rep.scores['hss']:.4f}, F1 "
                f"{rep.scores['f1']:.4f}, IoU {rep.scores['iou']:.4f}"
                + "".join(f"; {p} {rep.scores[f'hss_{p}']:.4f}" for p in ("public", "private")
                          if f"hss_{p}" in rep.scores))
    seconds = [e["seconds"] for e in rep.rows if e.get("seconds") is not None]
    if seconds:
        rep.say(f"time: {rep.seconds:.1f} s in all, {np.mean(seconds):.2f} s per sample in the workers")


def _invalid(wf) -> str | None:
    if not np.isfinite(wf.vertices).all():
        return "non-finite vertices"
    if len(wf.edges) and (wf.edges.min() < 0 or wf.edges.max() >= len(wf.vertices)):
        return "an edge index out of range"
    if wf.classes is not None and len(wf.classes) != len(wf.edges):
        return f"{len(wf.classes)} classifications for {len(wf.edges)} edges"
    return None
