"""The organisers' handcrafted 2D-lifting baseline, re-implemented and made tunable.

detect.py (2D per view) -> lift.py (2D -> 3D) -> merge.py (across views, pruning);
predict.py chains them; params.py holds every threshold; tune.py searches them.
"""
from .params import Params, load_params, save_params
from .predict import predict

__all__ = ["Params", "load_params", "save_params", "predict"]
