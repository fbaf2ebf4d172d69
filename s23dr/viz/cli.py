"""``python -m s23dr.viz {sheet,scene3d,wireframes} --data SRC --index I --out PNG``: one row of a source drawn."""
from __future__ import annotations

import argparse
import logging
from typing import Sequence

from ..data import COMPETITION_DATA, DataError, add_source_args, row_at, source_options
from ..sample import Scene, SceneError, Wireframe
from . import draw_scene3d, draw_sheet, draw_wireframes


def _prediction(args: argparse.Namespace, scene: Scene) -> Wireframe | None:
    if args.pred:
        from ..submission import read_submission

        preds = read_submission(args.pred)
        if scene.order_id not in preds:
            raise SystemExit(f"{args.pred} has no row for scene {scene.order_id!r}")
        return preds[scene.order_id]
    if args.method:
        from ..methods import get_method

        return get_method(args.method).predict(scene)
    return None


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m s23dr.viz {sheet,scene3d,wireframes} --data SRC --index I --out PNG``."""
    parser = argparse.ArgumentParser(prog="python -m s23dr.viz", description=__doc__.split("\n")[0])
    parser.add_argument("kind", choices=("sheet", "scene3d", "wireframes"))
    add_source_args(parser, required=False, default=str(COMPETITION_DATA),
                    help="hub id, shard folder/glob, /tmp/data")
    parser.add_argument("--index", type=int, default=0, help="row number in the source")
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--pred", help="submission (.parquet/.json) holding a prediction for the scene")
    parser.add_argument("--method", help="registered method to predict the scene with")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    try:
        scene = Scene.from_row(row_at(args.data, args.index, **source_options(args)))
    except (DataError, SceneError) as exc:  # one line, no traceback
        raise SystemExit(f"cannot draw row {args.index} of {args.data}: {exc}") from None
    if args.kind == "sheet":
        draw_sheet(scene, args.out)
    elif args.kind == "scene3d":
        draw_scene3d(scene, _prediction(args, scene), args.out)
    else:
        draw_wireframes(scene, _prediction(args, scene), args.out)

