"""Methods x data -> per-scene scores, a table per method, the paper's ablation, JSON and figures.

::

    python -m s23dr.evaluate --data DIR --methods baseline,baseline-tuned [--limit N] [--workers J]
                             [--json FILE] [--figures DIR] [--submission FILE]
    python -m s23dr.evaluate --data DIR --ablation [--no-sweep] [--limit N] [--workers J]
                             [--json FILE] [--figures DIR]
    python -m s23dr.evaluate --data DIR --sweep [--sweep-method pointnet] [--hold best|paper|joint]
                             [--vertex-grid 0.05:0.95:0.05] [--edge-grid 0.4,0.5,0.65] ...
    python -m s23dr.evaluate --data SRC --methods M --num-shards K --shard-index I --json part-I.json
    python -m s23dr.evaluate --merge part-*.json [--json all.json]     # one table from the K parts

Every method runs through ``s23dr.run.runner`` (parallel, one result per row, failures scored
as the empty solution). ``--submission FILE`` scores an existing submission against the GT
of the data, matching by ``order_id``; rows missing from it score 0 and are counted.

Besides HSS/F1/IoU every scored record has edge precision/recall (``s23dr.edge_metrics``:
a predicted edge is correct when a GT edge has both endpoints within 0.5 m, one-to-one
Hungarian matching); summaries hold their per-scene means and pooled (micro) values.

``--ablation`` prints the paper's Table I (§IV) on our data: rows ``ABLATION`` (baseline,
baseline-tuned, pointnet-noclass, pointnet-vertexclass, pointnet, then the shipped entry's
additions one at a time: pointnet-tta, pointnet-mv, pointnet-tuned (thresholds tuned elsewhere
and the sparse-scene fallback)), columns mean HSS, F1,
IoU, edge precision, edge recall, seconds per scene, then the HSS ratios full pipeline /
tuned baseline and full pipeline / baseline beside the paper's. A method that is not
registered, or that fails on the first scenes (and then every scene) with one and the same
reason (missing weights), is an ``n/a (reason)`` row. Then, unless ``--no-sweep``, the
threshold sweeps of the paper's Figs. 3-4.

Threshold sweeps (``sweep_thresholds``) need a method that follows ``ThresholdPipeline``:
``score(scene)`` runs the threshold-independent work once, ``assemble(scored, v, e)`` makes
the wireframe for thresholds ``v``/``e`` cheaply. The vertex sweep holds the edge threshold
at the paper's 0.65; the edge sweep holds the vertex threshold at the vertex sweep's best
(``--hold best``, default) or at the paper's 0.59 (``--hold paper``); ``--hold joint`` scores
every (vertex, edge) pair of the grids, takes the best pair and holds its vertex threshold
(``joint_threshold.png``: the HSS map). Both curves (mean HSS,
F1, IoU, edge precision/recall per threshold) go to ``--figures`` as
``vertex_threshold.png``, ``edge_threshold.png`` and ``threshold_sweep.json`` (and into
``--json``); the best thresholds are printed.

The package, one module a concern: ``records`` (records, submissions, summaries and the
table), ``ablation`` (Table I), ``figures`` (histograms, scene drawings), ``cli`` (this
command); the threshold sweeps are their own room, ``s23dr.run.sweep``, which the retrain recipe's
tune step uses too.

For other tools, ``records.evaluate_methods(rows, methods, ...)`` returns
``{"records": [...], "summary": {method: {...}}}``. A record is one scene of one method:
``method, order_id, index, hss, f1, iou, seconds, used, reason, failed``, the edge counts
``edge_tp, edge_n_pred, edge_n_gt, edge_precision, edge_recall`` (with GT) plus the extra
numbers the method set in ``last_metrics``; ``hss``/``f1``/``iou`` are None without GT.
``summarize(records)`` and ``format_table(summary)`` turn any list of records into the table.
"""
