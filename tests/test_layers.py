"""The architecture read from the imports, at two granularities, wherever an import sits (module
level or inside a function).

Modules: every module of ``s23dr`` and ``handcrafted_baseline`` imports only its own floor and the
floors below it. The floors, lowest first:

0. the foundations: ``colors``, ``geometry``, ``depth`` (the depth-unit rule), ``colmap`` (the COLMAP
   model reader), ``bootstrap``, the
   entry contract (``entry``), the device and worker-pool rules (``device``, ``workers``);
1. ``sample``: a canonical row -> ``Scene``;
2. rows and scores: ``data`` (sources, members, readers, writer, inspect), ``metric`` /
   ``prism_union``, ``edge_metrics``, ``submission``;
3. the generator, ``synth``;
4. the methods: the registry, ``handcrafted_baseline``, the ``pointnet`` inference;
5. running them: ``run.runner``, ``run.passes`` (a method over many scenes), ``gpu_check``;
6. tools over runs: the threshold ``run.sweep``, ``viz``, the baseline's tuner, ``training``
   (patch generation, the nets' training, the recipe), ``research``;
7. ``submit``;
8. the scoring tool on top: ``evaluate``.

Folders (the loose modules of ``s23dr/`` are the folder ``s23dr``): every arrow between two folders
runs down ``FOLDER_FLOORS``, so the map drawn by folder has no circle and no arrow running back up.
"""
from __future__ import annotations

from pathlib import Path

from s23dr.submit.build import _imports

ROOT = Path(__file__).resolve().parents[1]
FLOORS: dict[str, int] = {
    "s23dr": 0, "s23dr.arrays": 0, "s23dr.colors": 0, "s23dr.geometry": 0, "s23dr.depth": 0, "s23dr.bootstrap": 0,
    "s23dr.entry": 0, "s23dr.device": 0, "s23dr.workers": 0, "s23dr.provenance": 0, "s23dr.colmap": 0,
    "s23dr.sample": 1,
    "s23dr.data": 2, "s23dr.metric": 2, "s23dr.prism_union": 2, "s23dr.edge_metrics": 2, "s23dr.submission": 2,
    "s23dr.synth": 3,
    "s23dr.methods": 4, "handcrafted_baseline": 4, "s23dr.pointnet": 4,
    "s23dr.run": 5, "s23dr.gpu_check": 5,
    "s23dr.run.sweep": 6, "s23dr.viz": 6, "handcrafted_baseline.tune": 6, "s23dr.training": 6, "s23dr.research": 6,
    "s23dr.submit": 7,
    "s23dr.evaluate": 8,
}
#: the folders, lowest first; an arrow between two folders runs from a higher floor to a lower one
FOLDER_FLOORS: dict[str, int] = {
    "s23dr": 0, "data": 1, "synth": 2, "viz": 2, "pointnet": 3, "handcrafted_baseline": 3, "run": 4,
    "training": 5, "research": 5, "submit": 6, "evaluate": 6,
}


def floor(module: str) -> int:
    """The floor of the longest prefix of ``module`` in ``FLOORS``."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in FLOORS:
            return FLOORS[".".join(parts[:n])]
    raise KeyError(module)


def modules() -> dict[str, Path]:
    out = {}
    for pkg in ("s23dr", "handcrafted_baseline"):
        for path in (ROOT / pkg).rglob("*.py"):
            rel = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(rel[:-1] if rel[-1] == "__init__" else rel)] = path
    return out


def arrows() -> set[tuple[str, str]]:
    """``(importer, imported)`` between the modules of the repo."""
    mods = modules()
    out = set()
    for name, path in mods.items():
        for imported, _ in _imports(path, name):
            parts = imported.split(".")
            target = next((".".join(parts[:n]) for n in range(len(parts), 0, -1) if ".".join(parts[:n]) in mods), None)
            if target and target != name and not name.startswith(target + "."):
                out.add((name, target))
    return out


def folder(module: str) -> str:
    """The folder of ``module``: ``handcrafted_baseline``, a package folder of ``s23dr``, or ``s23dr`` itself."""
    parts = module.split(".")
    if parts[0] == "handcrafted_baseline":
        return parts[0]
    return parts[1] if len(parts) > 1 and (ROOT / "s23dr" / parts[1]).is_dir() else "s23dr"


def folder_arrows() -> dict[tuple[str, str], list[str]]:
    """``(importer folder, imported folder)`` -> the module arrows behind it."""
    out: dict[tuple[str, str], list[str]] = {}
    for a, b in arrows():
        if folder(a) != folder(b):
            out.setdefault((folder(a), folder(b)), []).append(f"{a} -> {b}")
    return out


def test_every_module_has_a_floor():
    assert all(isinstance(floor(m), int) for m in modules())


def test_no_import_runs_up_a_floor():
    up = sorted(f"{a} (floor {floor(a)}) imports {b} (floor {floor(b)})" for a, b in arrows() if floor(b) > floor(a))
    assert not up, "\n".join(up)


def test_every_folder_has_a_floor():
    assert {folder(m) for m in modules()} == set(FOLDER_FLOORS)


def test_no_folder_arrow_runs_up_or_sideways():
    """Strictly down: two folders on one floor import nothing of each other, so no circle can form."""
    bad = sorted(f"{a} (floor {FOLDER_FLOORS[a]}) -> {b} (floor {FOLDER_FLOORS[b]}): {', '.join(sorted(why)[:3])}"
                 for (a, b), why in folder_arrows().items() if FOLDER_FLOORS[b] >= FOLDER_FLOORS[a])
    assert not bad, "\n".join(bad)


def test_the_shipped_stage1_imports_no_research():
    """A research source is reached by name only (``stage1.SOURCES``), when a route names it."""
    assert not any(b == "research" for (a, b) in folder_arrows() if a != "research")


def test_arrows_that_once_ran_back_up_are_gone():
    """The recipe's tuner lived in the scoring tool; the row-to-Scene module leaned on the data folder
    for the depth-unit rule; the runner and the sweep lived among the foundations."""
    a = arrows()
    assert ("s23dr.training.retrain", "s23dr.evaluate") not in a and ("s23dr.training.retrain", "s23dr.run.sweep") in a
    assert not any(s == "s23dr.sample" and t.startswith("s23dr.data") for s, t in a)
    assert ("s23dr.sample", "s23dr.depth") in a and ("s23dr.data.members", "s23dr.depth") in a
    assert not any(folder(s) == "s23dr" and folder(t) != "s23dr" for s, t in a)  # the foundations import no folder
