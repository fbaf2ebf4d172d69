"""A learned Stage 1 (issue 19, not in the paper): a per-point network over the fused cloud votes for
the nearest roof vertex, and the vote clusters become candidates.

VoteNet-style: every point of the cloud (COLMAP points and the aligned depth points fused into
its holes, ``fusion.py``) gets an objectness score (is a GT vertex within ``obj_radius``?) and an
offset to its nearest GT vertex. The voted positions (point + offset) of the confident points
are clustered (``cluster.py``), each cluster scored by its summed objectness, and the best ones
farther than a clearance from the handcrafted candidates join them (``CandidateConfig.vote``,
route ``fused-vote`` of ``stage1.py``).

- ``config.py``: ``VoteConfig`` (inference: weights, thresholds, clustering, cap) and
  ``VoteNetConfig`` (the network);
- ``features.py``: the per-point inputs (``SceneContext``'s Gestalt / ADE labels, dot distances,
  colour, point source, position), the neighbour lists and the training targets;
- ``model.py``: the network (a PointNet with two kNN neighbourhoods, max-pooled linear edge
  functions, three rounds);
- ``cluster.py``: votes -> clusters (density peaks, vectorised);
- ``infer.py``: the candidates of a scene;
- ``train.py``: ``python -m s23dr.pointnet.vote``: feature cache, training, threshold choice on held-out
  training scenes.

Only ``config`` is imported here, so ``candidates.py`` can name ``VoteConfig`` without loading torch.
"""
from .config import VoteConfig, VoteNetConfig, VoteTrainConfig

__all__ = ["VoteConfig", "VoteNetConfig", "VoteTrainConfig"]
