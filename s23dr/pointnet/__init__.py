"""The paper's method at inference: what ``script.py`` runs, Stage 1 to the wireframe.

- ``stage1/``: coarse vertex candidates, by named routes (the paper's clusters, the depth fallback,
  the lines lifted to 3D; ``fusion.py`` fuses aligned depth into the cloud's holes first);
- ``patches.py``: the nets' point patches; ``pairs.py``: the edge proposals; ``merge.py``,
  ``multiview.py``: vertices merged, and triangulated from the Gestalt dots;
- ``config.py``, ``models.py``, ``weights.py``, ``forward.py``: VertexNet / EdgeNet, on disk and in
  the fast forward; ``net_server.py``: one process holding the nets for the runner's workers;
- ``predict.py``: the pipeline; ``variants.py``: its named variants, registered as methods.

Training is ``s23dr.training``; research that is not shipped, ``s23dr.research``.
"""
