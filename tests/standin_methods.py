"""Stand-in methods for the runner, script and evaluator tests (registered on import).

- ``standin-gt``: the scene's GT (HSS 1); ``standin-shifted``: GT moved 0.3 m (HSS < 1);
- ``standin-empty``: no edges; ``standin-raise``: raises; ``standin-crash``: kills its worker
  process on scenes whose order_id ends in "2"; ``standin-hang``: sleeps 60 s;
- ``standin-slow``: GT after ``SLOW_SECONDS``; ``standin-slow2``: the same (a slow fallback);
- ``standin-slow-points``: after ``SLOW_SECONDS``, the edge between the first two COLMAP points
  (no GT needed: test data has none).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from s23dr.methods import register
from s23dr.sample import Scene, Wireframe

SLOW_SECONDS = 0.4

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "script.py"
#: ``python -c`` code that runs script.py as __main__ after registering these methods (inherited by
#: the forked workers); its arguments follow it
RUNNER = (
    "import runpy, sys\n"
    f"sys.path[:0] = [{str(REPO)!r}, {str(REPO / 'tests')!r}]\n"
    "import standin_methods\n"
    f"sys.argv = [{str(SCRIPT)!r}] + sys.argv[1:]\n"
    f"runpy.run_path({str(SCRIPT)!r}, run_name='__main__')\n"
)


class _Standin:
    name = "standin"

    def __init__(self, fn):
        self._fn = fn
        self.last_metrics: dict = {}

    def predict(self, scene: Scene) -> Wireframe:
        out = self._fn(scene)
        self.last_metrics = {"n_vertices": int(len(out.vertices))}
        return out


def _gt(scene: Scene) -> Wireframe:
    return scene.gt if scene.gt is not None else Wireframe.empty()


def _shifted(scene: Scene) -> Wireframe:
    gt = _gt(scene)
    return Wireframe(gt.vertices + np.array([0.3, 0.0, 0.0]), gt.edges, gt.classes)


def _raise(scene: Scene) -> Wireframe:
    raise RuntimeError("stand-in failure")


def _crash(scene: Scene) -> Wireframe:
    if scene.order_id.endswith("2"):
        os._exit(3)
    return _gt(scene)


def _hang(scene: Scene) -> Wireframe:
    time.sleep(60)
    return _gt(scene)


def _slow(scene: Scene) -> Wireframe:
    time.sleep(SLOW_SECONDS)
    return _gt(scene)


def _slow_points(scene: Scene) -> Wireframe:
    time.sleep(SLOW_SECONDS)
    return Wireframe(scene.points.xyz[:2].astype(np.float64), np.array([[0, 1]]))


STANDINS = {
    "standin-gt": _gt, "standin-shifted": _shifted, "standin-empty": lambda s: Wireframe(np.zeros((0, 3)), np.zeros((0, 2))),
    "standin-raise": _raise, "standin-crash": _crash, "standin-hang": _hang,
    "standin-slow": _slow, "standin-slow2": _slow, "standin-slow-points": _slow_points,
}
for _name, _fn in STANDINS.items():
    register(_name)(lambda fn=_fn: _Standin(fn))
