"""The architecture read from the imports: every module of ``s23dr`` and ``handcrafted_baseline``
imports only its own floor and the floors below it, wherever the import sits (module level or
inside a function). The floors, lowest first:

0. the foundations: ``colors``, ``geometry``, ``depth`` (the depth-unit rule), ``bootstrap``;
1. ``sample``: a canonical row -> ``Scene``;
2. rows and scores: ``data`` (sources, members, readers, writer, inspect), ``metric`` /
   ``prism_union``, ``edge_metrics``, ``submission``;
3. the generator, ``synth``;
4. the methods: the registry, ``handcrafted_baseline``, the ``pointnet`` stages;
5. running them: ``runner``, ``gpu_check``, ``passes`` (a method over many scenes);
6. tools over runs: the threshold ``sweep``, ``viz``, the baseline's tuner, the nets' patch
   generation and training;
7. what chains them: the ``retrain`` recipe, ``submit``;
8. the scoring tool on top: ``evaluate``.
"""
from __future__ import annotations

from pathlib import Path

from s23dr.submit.build import _imports

ROOT = Path(__file__).resolve().parents[1]
FLOORS: dict[str, int] = {
    "s23dr": 0, "s23dr.colors": 0, "s23dr.geometry": 0, "s23dr.depth": 0, "s23dr.bootstrap": 0,
    "s23dr.sample": 1,
    "s23dr.data": 2, "s23dr.metric": 2, "s23dr.prism_union": 2, "s23dr.edge_metrics": 2, "s23dr.submission": 2,
    "s23dr.synth": 3,
    "s23dr.methods": 4, "handcrafted_baseline": 4, "s23dr.pointnet": 4,
    "s23dr.runner": 5, "s23dr.gpu_check": 5, "s23dr.passes": 5,
    "s23dr.sweep": 6, "s23dr.viz": 6, "handcrafted_baseline.tune": 6, "s23dr.pointnet.dataset_gen": 6,
    "s23dr.pointnet.train": 6, "s23dr.pointnet.train_data": 6, "s23dr.pointnet.train_device": 6,
    "s23dr.pointnet.train_step": 6, "s23dr.pointnet.train_plots": 6, "s23dr.pointnet.train_bench": 6,
    "s23dr.pointnet.patch_store": 6, "s23dr.pointnet.losses": 6,
    "s23dr.pointnet.retrain": 7, "s23dr.submit": 7,
    "s23dr.evaluate": 8,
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


def test_every_module_has_a_floor():
    assert all(isinstance(floor(m), int) for m in modules())


def test_no_import_runs_up_a_floor():
    up = sorted(f"{a} (floor {floor(a)}) imports {b} (floor {floor(b)})" for a, b in arrows() if floor(b) > floor(a))
    assert not up, "\n".join(up)


def test_the_issue_20_arrows_are_gone():
    """The two arrows that ran back up: the recipe's tuner lived in the scoring tool, and the
    row-to-Scene module leaned on the data folder for the depth-unit rule."""
    a = arrows()
    assert ("s23dr.pointnet.retrain", "s23dr.evaluate") not in a and ("s23dr.pointnet.retrain", "s23dr.sweep") in a
    assert not any(s == "s23dr.sample" and t.startswith("s23dr.data") for s, t in a)
    assert ("s23dr.sample", "s23dr.depth") in a and ("s23dr.data.members", "s23dr.depth") in a
