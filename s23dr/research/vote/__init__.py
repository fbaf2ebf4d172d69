"""A learned Stage 1 (research, not in the paper, in no entry): a per-point network over the fused cloud
votes for the nearest roof vertex, and the vote clusters become candidates.

VoteNet-style: every point of the cloud (COLMAP points and the aligned depth points fused into
its holes, ``pointnet/fusion.py``) gets an objectness score (is a GT vertex within ``obj_radius``?)
and an offset to its nearest GT vertex. The voted positions (point + offset) of the confident
points are clustered (``cluster.py``), each cluster scored by its summed objectness, and the best
ones farther than a clearance from the handcrafted candidates join them: the Stage-1 source
``vote`` (``source.py``) of the routes ``fused-vote`` and ``fused-3d-vote``.

- ``config.py``: ``VoteConfig`` (inference: weights, thresholds, clustering, cap) and
  ``VoteNetConfig`` (the network);
- ``features.py``: the per-point inputs (``SceneContext``'s Gestalt / ADE labels, dot distances,
  colour, point source, position), the neighbour lists and the training targets;
- ``model.py``: the network (a PointNet with two kNN neighbourhoods, max-pooled linear edge
  functions, three rounds);
- ``cluster.py``: votes -> clusters (density peaks, vectorised);
- ``infer.py``: the candidates of a scene; ``source.py``: the same as a Stage-1 source;
- ``train.py``: ``python -m s23dr.research.vote``: feature cache, training, threshold choice on
  held-out training scenes.

Its net lies in ``weights/research/vote/``; docs/notes_vote.md has what it measured.
"""
