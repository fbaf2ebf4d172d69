"""The lean submission repo: what the leaderboard snapshots into ``/tmp/model`` and runs.

``python -m s23dr.submit build --out DIR [--weights W] [--wheels]`` writes:

- ``script.py`` and the modules the entry imports: the import closure of ``script.py``, of the
  method providers and of ``bootstrap``, read off the code (every ``import``, also those inside
  functions), without the rooms only development uses (``DEV_ONLY``: the generator, training,
  evaluation, figures, this package). A module the entry imports at load time from such a room
  stops the build;
- ``weights/``: the entry's weights folder (``--weights``, default the shipped ``weights/``),
  with its ``recipe.json`` (and ``--members``, the test data's member names, in its ``entry.json``);
- ``requirements.txt``: the runtime's own packages (``bootstrap.RUNTIME``) with this checkout's
  version floors;
- ``README.md``: the model card (HF YAML; what the entry is, its recipe's data and numbers, and
  whether the weights are synthetic-trained);
- ``.gitattributes``: the wheels and weights as LFS files;
- ``packages/`` with ``--wheels`` (``wheels.download``).

No tests, benchmarks, docs or figures.
"""
from __future__ import annotations

import ast
import json
import logging
import shutil
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable

from .. import bootstrap
from ..entry import ENTRY_JSON, RECIPE_JSON, THRESHOLDS_JSON, VOTE_NET, EntryError, entry_files, net_files, read_entry, write_entry

log = logging.getLogger("s23dr.submit")

REPO = Path(__file__).resolve().parents[2]
PACKAGES_OF_REPO: tuple[str, ...] = ("s23dr", "handcrafted_baseline")
#: modules the entry runs from besides ``script.py``'s own imports (found by name at run time: the method
#: providers of ``methods._PROVIDERS``; the Stage-1 sources of ``stage1.SOURCES`` are added by ``source_roots``)
ROOTS: tuple[str, ...] = ("s23dr.bootstrap", "s23dr.gpu_check", "handcrafted_baseline.methods",
                          "s23dr.pointnet.variants")
#: rooms only development uses: never shipped (a lazy import of one is a dev-only path), except a research
#: source that the entry's Stage-1 route names
DEV_ONLY: tuple[str, ...] = ("s23dr.synth", "s23dr.evaluate", "s23dr.run.sweep", "s23dr.viz", "s23dr.submit", "s23dr.edge_metrics",
                             "s23dr.training", "s23dr.research", "handcrafted_baseline.tune",
                             "s23dr.data.__main__", "s23dr.data.download")
GITATTRIBUTES = "".join(f"{pattern} filter=lfs diff=lfs merge=lfs -text\n" for pattern in
                        ("*.whl", "*.safetensors", "*.tar", "*.tar.gz", "*.parquet", "*.zip"))


class BuildError(RuntimeError):
    """The repo cannot be built as asked; the message says why and what to do."""


@dataclass(frozen=True)
class Built:
    """What ``build`` wrote."""

    out: Path
    modules: tuple[str, ...]
    weights: tuple[str, ...]
    wheels: tuple[str, ...] = ()
    synthetic: bool | None = None
    files: dict[str, int] = field(default_factory=dict)  # relative path -> bytes
    proof: str = ""  # with wheels: what installing packages/ under the target interpreter showed

    @property
    def size(self) -> int:
        return sum(self.files.values())


# --------------------------------------------------------------------------- the code

def module_file(name: str, root: Path = REPO) -> Path | None:
    """The file of module ``name`` in this checkout (package ``__init__`` or ``.py``), or None."""
    path = root.joinpath(*name.split("."))
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    return path.with_suffix(".py") if path.with_suffix(".py").is_file() else None


def _imports(path: Path, module: str) -> Iterable[tuple[str, bool]]:
    """``(imported module, at module level)`` of every import in ``path`` (relative ones resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    top_level = set(_load_time_nodes(tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, id(node) in top_level
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield mod, id(node) in top_level
            for alias in node.names:  # ``from . import x`` may name a module
                yield f"{mod}.{alias.name}", id(node) in top_level


def _load_time_nodes(body: list[ast.stmt]) -> Iterable[int]:
    """Ids of the statements run when the module is imported: not inside functions, nor under
    ``if TYPE_CHECKING:``."""
    for stmt in body:
        yield id(stmt)
        if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        if isinstance(stmt, ast.If) and "TYPE_CHECKING" in ast.unparse(stmt.test):
            yield from _load_time_nodes(stmt.orelse)
            continue
        for name in ("body", "orelse", "finalbody", "handlers"):
            yield from _load_time_nodes([n for n in getattr(stmt, name, []) if isinstance(n, ast.stmt)]
                                        + [h for h in getattr(stmt, name, []) if isinstance(h, ast.ExceptHandler)
                                           for h in h.body])


def _is_dev_only(name: str, shipped: tuple[str, ...] = ()) -> bool:
    """Whether ``name`` lies in a development-only room and not in (or above) one of the ``shipped`` packages."""
    if any(name == s or name.startswith(s + ".") or s.startswith(name + ".") for s in shipped):
        return False
    return any(name == d or name.startswith(d + ".") for d in DEV_ONLY)


def source_roots(route: str | None) -> tuple[str, ...]:
    """The Stage-1 source modules the entry may run (imported by name): every source outside the research
    room, and the research sources of the entry's ``route``."""
    from ..pointnet.stage1 import ROUTES, SOURCES

    named = ROUTES[route].extra if route in ROUTES else ()
    return tuple(m for n, m in SOURCES.items() if not _is_dev_only(m) or n in named)


def entry_modules(root: Path = REPO, route: str | None = None) -> list[str]:
    """The repo modules the entry over the Stage-1 ``route`` may import (see the module docstring);
    ``BuildError`` when one imports a development-only room at load time."""
    roots = ROOTS + source_roots(route)
    shipped = tuple(m.rpartition(".")[0] for m in roots if _is_dev_only(m))  # research sources the route names
    seen: dict[str, Path] = {}
    todo: list[tuple[str, Path]] = [("__main__", root / "script.py")]
    todo += [(m, f) for m in roots if (f := module_file(m, root)) is not None]
    while todo:
        name, path = todo.pop()
        if name in seen:
            continue
        seen[name] = path
        for imported, eager in _imports(path, name):
            if imported.split(".")[0] not in PACKAGES_OF_REPO:
                continue
            parts = imported.split(".")
            for i in range(1, len(parts) + 1):
                mod = ".".join(parts[:i])
                if _is_dev_only(mod, shipped):
                    if eager:
                        raise BuildError(f"{path.relative_to(root)} imports {mod} at load time, but {mod} is "
                                         f"development-only (s23dr.submit.build.DEV_ONLY): import it where it "
                                         f"is used, or ship it")
                    break
                f = module_file(mod, root)
                if f is not None and mod not in seen:
                    todo.append((mod, f))
    return sorted(m for m in seen if m != "__main__")


# --------------------------------------------------------------------------- the weights and the card

def weight_files(folder: Path) -> list[Path]:
    """The files of a weights folder the entry reads (``entry.entry_files``); ``BuildError`` when the entry
    is not there, or when its Stage-1 route needs the vote net and the folder lacks it."""
    if not folder.is_dir():
        raise BuildError(f"weights folder {folder} does not exist")
    try:
        entry = read_entry(folder)
    except EntryError as exc:
        raise BuildError(str(exc)) from None
    files = entry_files(folder)
    if not (folder / ENTRY_JSON).is_file() and not any(p.suffix == ".safetensors" for p in files):
        raise BuildError(f"{folder} holds neither entry.json nor nets (*.safetensors): not an entry's weights")
    if entry.stage1 is not None and "vote" in _route_sources(entry.stage1):
        vote = net_files(folder, VOTE_NET)
        if not all(p.is_file() for p in vote):
            raise BuildError(f"{folder}'s entry.json names the Stage-1 route {entry.stage1}, which reads the vote "
                             f"net, but {' and '.join(str(p) for p in vote)} are not both there (the recipe's "
                             f"package step puts them there)")
    if not (folder / RECIPE_JSON).is_file():
        log.warning("%s has no recipe.json: the model card cannot say how the weights were made", folder)
    return files


def _route_sources(route: str) -> tuple[str, ...]:
    """The extra Stage-1 sources of ``route`` (none for a route this checkout does not know)."""
    from ..pointnet.stage1 import ROUTES

    return ROUTES[route].extra if route in ROUTES else ()


def is_synthetic(folder: Path, recipe: dict[str, Any] | None) -> bool | None:
    """True for the shipped weights (trained on our generator's scenes, as README.md says) and for
    a recipe whose sources are all generated (``synth:N``); None where the data is not known."""
    if folder.resolve() == (REPO / "weights").resolve():
        return True
    sources = (recipe or {}).get("sources") or []
    if sources and all(str(s.get("data", "")).startswith("synth:") for s in sources):
        return True
    return None


def model_card(folder: Path, synthetic: bool | None) -> str:
    """The README of the submission repo: HF YAML, then what the entry is and how it was made."""
    entry = read_entry(folder)
    recipe = _json(folder / RECIPE_JSON)
    tuned = _json(folder / THRESHOLDS_JSON) or {}
    method = entry.method or "default (s23dr script.py's choice)"
    tags = ["s23dr", "hoho25k", "wireframe", "3d-reconstruction", "challenge-submission"]
    if synthetic:
        tags.append("synthetic-data")
    front = ["---", "library_name: s23dr", "tags:", *[f"- {t}" for t in tags],
             "datasets:", "- usm3d/hoho25k", "pipeline_tag: other", "---", ""]
    lines = [f"# s23dr entry: `{method}`", "",
             "A script-competition submission for the S23DR challenge: `python script.py` reads the test "
             "shards under `/tmp/data` (`params.json` as the competition writes it) and writes the "
             "submission file of its `submission_filenames`. It is the reference implementation of the "
             "winning S23DR 2025 solution (Škvrna & Neumann, arXiv 2506.16421): COLMAP points and Gestalt "
             "vertex blobs -> candidate vertices -> VertexNet -> candidate edges -> EdgeNet.", ""]
    if synthetic:
        lines += ["> **These weights are synthetic-trained.** They were trained on scenes made by s23dr's own "
                  "generator (`s23dr/synth`), written in the HoHo schema, never on real HoHo data. The "
                  "numbers below are on such scenes: they say how the code behaves, not what it scores on "
                  "the leaderboard. Retrain on real data (`python -m s23dr.training.retrain`) before you "
                  "compete with it.", ""]
    elif synthetic is None:
        lines += ["> The data these weights were trained on is as recorded below (the recipe's sources); "
                  "whether it is real or synthetic was not recorded.", ""]
    if entry.why:
        lines += ["## Why this method", "", entry.why, ""]
    if tuned:
        lines += ["## Thresholds", "", "```json", json.dumps(tuned, indent=1, sort_keys=True), "```", ""]
    if recipe:
        lines += ["## How it was made", "", f"Recipe `{recipe.get('recipe')}` of `python -m s23dr.training.retrain`, "
                  f"code {recipe.get('code_version', {}).get('describe', '?')}, "
                  f"environment {json.dumps(recipe.get('environment', {}), sort_keys=True)}.", "",
                  "| source | data | split | samples |", "|---|---|---|---|"]
        for s in recipe.get("sources", []):
            lines.append(f"| {s.get('role')} | `{s.get('data')}` | {s.get('split') or '-'} | {s.get('samples', '?')} |")
        lines += ["", "| step | seconds | headline |", "|---|---|---|"]
        for name, step in (recipe.get("steps") or {}).items():
            head = ", ".join(f"{k} {_fmt(v)}" for k, v in (step.get("headline") or {}).items())
            lines.append(f"| {name} | {step.get('seconds', 0):.0f} | {head} |")
        lines.append("")
    lines += ["## Running it", "", "```bash",
              "python script.py --data DIR_OR_HUB_ID --output submission.parquet   # locally",
              "python script.py                      # as the competition does, with its params.json here",
              "```", "", "Missing packages are installed from `packages/` when it is there (no network); "
              "`requirements.txt` lists them. Made by `python -m s23dr.submit build`.", ""]
    return "\n".join(front + lines)


def _json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _fmt(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def runtime_requirements(requirements: Path = REPO / "requirements.txt") -> str:
    """The runtime packages (``bootstrap.RUNTIME``) with this checkout's floors; torch unpinned
    (the image's own is used, and no torch wheel is shipped)."""
    floors = bootstrap.floors(requirements)
    lines = ["# The packages the entry imports (s23dr/bootstrap.py installs missing ones from packages/).",
             "# torch: the image's own (not pinned here; packages/ holds no torch wheel)."]
    for dist in bootstrap.RUNTIME:
        if dist == "torch":
            lines.append("torch")
        else:
            lines.append(f"{dist}>={floors[dist]}" if dist in floors else dist)
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the repo

def build(out: Path, weights: Path = REPO / "weights", wheels: bool = False, python_version: str | None = None,
          platforms: tuple[str, ...] | None = None, synthetic: bool | None = None, force: bool = False,
          members: str | None = None) -> Built:
    """Write the submission repo into ``out`` (see the module docstring). ``members``: the
    ``--members`` value of the test data's layout, kept in ``weights/entry.json`` for ``script.py``
    (the competition passes no flags)."""
    if members:
        from ..data import check_members

        check_members(members)
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not force:
            raise BuildError(f"{out} exists and is not empty: choose another --out, or --force to replace it")
        shutil.rmtree(out)
    weights = Path(weights)
    files = weight_files(weights)
    modules = entry_modules(route=read_entry(weights).stage1)
    if synthetic is None:
        synthetic = is_synthetic(weights, _json(weights / "recipe.json"))
    out.mkdir(parents=True, exist_ok=True)
    shutil.copy2(REPO / "script.py", out / "script.py")
    for mod in modules:
        src = module_file(mod)
        dst = out / src.relative_to(REPO)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)
    (out / "weights").mkdir()
    for f in files:
        dst = out / "weights" / f.relative_to(weights)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, dst)
    if members:
        write_entry(out / "weights", replace(read_entry(out / "weights"), members=members))
    (out / "requirements.txt").write_text(runtime_requirements())
    (out / "README.md").write_text(model_card(weights, synthetic))
    (out / ".gitattributes").write_text(GITATTRIBUTES)
    got: tuple[str, ...] = ()
    proof = ""
    if wheels:
        from .wheels import download, prove

        got = tuple(p.name for p in download(out / "requirements.txt", out / "packages", python_version, platforms))
        proof = prove(out, modules, python_version or f"{sys.version_info.major}.{sys.version_info.minor}",
                      platforms).note
    sizes = {p.relative_to(out).as_posix(): p.stat().st_size for p in sorted(out.rglob("*")) if p.is_file()}
    built = Built(out, tuple(modules), tuple(f.relative_to(weights).as_posix() for f in files), got, synthetic, sizes,
                  proof)
    log.info("built %s: %d files, %.1f MB (code %.2f MB in %d modules, weights %.2f MB, wheels %.1f MB in %d)",
             out, len(sizes), built.size / 1e6, _mb(sizes, ("script.py", "s23dr/", "handcrafted_baseline/")),
             len(modules), _mb(sizes, ("weights/",)), _mb(sizes, ("packages/",)), len(got))
    return built


def _mb(sizes: dict[str, int], prefixes: tuple[str, ...]) -> float:
    return sum(n for p, n in sizes.items() if p.startswith(prefixes)) / 1e6

