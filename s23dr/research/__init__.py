"""Research: measured, not shipped. Nothing in ``s23dr`` outside this folder imports it by name; a
Stage-1 route reaches a research source through ``pointnet.stage1.SOURCES`` only when a route names it.

- ``vote/``: a learned Stage 1 (a per-point net voting for vertices), the source of the ``*-vote`` routes.
"""
