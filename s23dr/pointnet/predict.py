"""The paper's inference pipeline (§III-B) as a ``predict(scene) -> Wireframe`` method.

    candidates (Stage 1) -> vertex patches -> VertexNet -> keep p >= 0.59, apply offsets
    (-> triangulate from the Gestalt dots, ``multiview``: not in the paper)
    -> merge refined vertices closer than ``merge_distance`` -> pair proposals (pairs.py)
    -> edge patches -> EdgeNet -> keep p >= 0.65 -> Wireframe (edge classes: Gestalt votes)

The named variants of this pipeline (the paper's ablation rows, and what is not in the paper) are
one table, ``variants.VARIANTS``.

Weights are loaded by name with ``weights.load_model`` (``vertex_net``, ``edge_net`` of the
weights folder by default) on first use; the patch sizes follow the loaded models'
``n_points``. ``last_metrics`` holds per-stage timings and counts of the latest scene.

The pipeline follows ``sweep.ThresholdPipeline``: ``score(scene)`` runs Stage 1 and VertexNet
on every candidate once; ``assemble(scored, vertex_threshold, edge_threshold)`` thresholds,
merges, proposes pairs and runs EdgeNet once per distinct kept-vertex set (cached in the
scored scene), so threshold sweeps re-threshold edges for free. ``predict`` is
``assemble(score(scene), cfg.vertex_threshold, cfg.edge_threshold)``. Without the edge
classifier the edge threshold is ``noclass_min_score`` on the proposals' Gestalt score.

For speed, all test-time turns of all candidates go through the VertexNet in one forward, all
proposals through the EdgeNet in one; both run channels-last with their BatchNorms folded
(``ChannelsLast``), on ``cfg.threads`` torch threads.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from ..arrays import unique_sorted
from ..sample import Scene, Wireframe
from . import net_server
from .forward import ChannelsLast, run_patches
from .fusion import unfused
from .merge import merge_vertices
from .multiview import MultiViewConfig, dot_candidates, triangulate
from .pairs import PairConfig, Proposals, collinear_redundant, propose_pairs
from .patches import VERTEX_CHANNELS, EdgePatchConfig, SceneContext, VertexPatchConfig, edge_patches, vertex_patches
from .stage1 import Route, find_candidates, stage_scene
from .stage1.candidates import Candidates, concat_candidates

if TYPE_CHECKING:  # torch is imported on first use only
    import torch

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PipelineConfig:
    """Inference settings; thresholds are the paper's best (0.59 vertex, 0.65 edge)."""

    vertex_weights: str = "vertex_net"
    edge_weights: str = "edge_net"
    use_vertex_classifier: bool = True
    use_edge_classifier: bool = True
    vertex_threshold: float = 0.59
    edge_threshold: float = 0.65
    apply_offsets: bool = True
    #: test-time augmentation (not in the paper): average VertexNet's offset and logit over this
    #: many turns about the up axis (the ``cpu`` nets are trained with random turns); 1 = off
    tta_rotations: int = 1
    max_offset: float = 2.0  # m: predicted offsets are clipped to the patch half size
    #: multi-view refinement (not in the paper, multiview.py): triangulate the refined vertices
    #: from the Gestalt vertex dots; None = off
    multiview: MultiViewConfig | None = None
    merge_distance: float = 0.5  # m: refined vertices closer than this are merged (greedy, by confidence)
    #: merge weight = probability * (1 + views the vertex was triangulated from) ** this (not in the paper; 0: the
    #: probability alone): a vertex the dots of many views placed absorbs the less certain ones near it, and moves
    #: least in the weighted mean
    merge_view_weight: float = 0.0
    #: a vertex triangulated from no view's dots is kept only at this probability or more (and at the vertex
    #: threshold; not in the paper; None: the vertex threshold alone)
    untriangulated_threshold: float | None = None
    #: edges by Gestalt support (no EdgeNet): proposals with ``score`` (pairs.py) at least this;
    #: 1.4 is best among 0.9..1.5 on 25 synthetic val scenes of each variant (not in the paper)
    noclass_min_score: float = 1.4
    drop_isolated: bool = False  # drop vertices without an edge (not in the paper)
    suppress_collinear: bool = True  # drop an edge i-j when kept edges i-k, k-j run along it (not in the paper)
    collinear_dist: float = 0.4  # m: how close k must be to the segment i-j
    #: sparse-scene fallback (not in the paper): a scene where fewer than ``fallback_min_edges``
    #: edges survive (a cloud too sparse for Stage 1) gets this method's wireframe; None = off
    fallback: str | None = None
    fallback_min_edges: int = 2
    batch_size: int = 1024  # patches per forward (all turns of ~250 candidates: one forward)
    #: run the nets channels-last with their BatchNorms folded (``ChannelsLast``): the same
    #: outputs within float rounding (checked against the net when built), ~2x faster on a CPU
    fast_forward: bool = True
    #: torch CPU threads for the nets' forwards (restored after), None = leave torch's setting.
    #: These layers are small: on the 2-core dev machine 1 thread was several times faster
    #: than 2 under load and no slower idle (benchmarks/profile_entry.py --threads, docs/RESULTS.md)
    threads: int | None = 1
    device: str | None = None  # None: S23DR_DEVICE, else cuda when available (device.torch_device)
    seed: int = 0
    #: Stage 1 (``stage1.ROUTES``; default ``colmap``: the paper's plus the depth fallback). A route that fuses
    #: depth into the cloud's holes (fusion.py, not in the paper) makes both nets' patches read the fused cloud
    stage1: Route = field(default_factory=Route)
    vertex_patch: VertexPatchConfig = field(default_factory=VertexPatchConfig)
    edge_patch: EdgePatchConfig = field(default_factory=EdgePatchConfig)
    pairs: PairConfig = field(default_factory=PairConfig)


def sigmoid(logit: np.ndarray) -> np.ndarray:
    """The nets' probabilities: ``1 / (1 + exp(-logit))``, the logits clipped to +-60 first (the same
    values for every real logit, and no overflow warning from a broken device's huge ones)."""
    return 1.0 / (1.0 + np.exp(-np.clip(logit, -60.0, 60.0)))


def tta_rotation_matrices(n: int) -> np.ndarray:
    """(n, 3, 3) float32 turns by ``2 pi k / n`` about +z, k = 0 .. n-1 (the test-time rotations)."""
    a = 2 * np.pi * np.arange(n) / n
    c, s = np.cos(a), np.sin(a)
    rot = np.zeros((n, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    return rot.astype(np.float32)


class PointNetPipeline:
    """Candidates -> VertexNet -> proposals -> EdgeNet (see the module docstring)."""

    def __init__(self, cfg: PipelineConfig = PipelineConfig(), name: str = "pointnet"):
        self.cfg = cfg
        self.name = name
        self._vertex_net = None
        self._edge_net = None
        self._device = None
        self._fallback = None
        self._fast: dict[int, tuple] = {}
        self.last_metrics: dict[str, float] = {}

    # ------------------------------------------------------------------ models

    @property
    def device(self):
        """The nets' device, chosen once per pipeline (``device.torch_device``)."""
        if self._device is None:
            from ..device import torch_device

            self._device = torch_device(self.cfg.device)
        return self._device

    def _load(self, name: str):
        """The net ``name`` on this pipeline's device, or, in a worker of a ``NetServer``, its
        ``RemoteNet`` (the config only: the server holds the weights and runs the forwards)."""
        from .weights import load_model, stem

        path = stem(name).with_suffix(".json")
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing: train it with `python -m s23dr.training.train` "
                                    f"(or use pointnet-noclass, which needs no weights)")
        client = net_server.client()
        if client is not None:
            return client.net(name)
        return load_model(name, device=self.device)

    @property
    def vertex_net(self):
        """The VertexNet (loaded on first use)."""
        if self._vertex_net is None:
            self._vertex_net = self._load(self.cfg.vertex_weights)
        return self._vertex_net

    @property
    def edge_net(self):
        """The EdgeNet (loaded on first use)."""
        if self._edge_net is None:
            self._edge_net = self._load(self.cfg.edge_weights)
        return self._edge_net

    def _forward(self, net):
        """``net``'s channels-last forward (``ChannelsLast``), built once per net."""
        key = id(net)
        if self._fast.get(key, (None,))[0] is not net:
            self._fast[key] = (net, ChannelsLast(net) if self.cfg.fast_forward else None)
        return self._fast[key][1]

    def _run(self, net, points: np.ndarray, n_valid: np.ndarray) -> list[np.ndarray]:
        """Outputs of ``net`` for (P, N, C) patches (``forward.run_patches``), or, for a
        ``RemoteNet``, of the server's forward, batched there with other scenes' patches."""
        if isinstance(net, net_server.RemoteNet):
            return net.run(points, n_valid)
        return run_patches(net, self._forward(net), points, n_valid, self.cfg.batch_size, self.device,
                           self.cfg.threads)

    # ------------------------------------------------------------------ stages

    def refine(self, ctx: SceneContext, cands: Candidates, rng: np.random.Generator
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stage 2 for every candidate: refined positions (K, 3), is-vertex probabilities (K,) and the
        number of views each was triangulated from (K,; 0 = not triangulated, or no ``multiview``).

        Without the vertex classifier: the candidate centres, probability 1, and the member
        count as the merge weight is used instead (see ``assemble``).
        """
        cfg = self.cfg
        views = np.zeros(len(cands), np.int64)
        if not cfg.use_vertex_classifier or len(cands) == 0:
            return cands.centers.copy(), np.ones(len(cands)), views
        net = self.vertex_net
        patch_cfg = replace(cfg.vertex_patch, source_flag=net.conf.in_channels > VERTEX_CHANNELS)  # as trained
        patches = vertex_patches(ctx, cands.centers, [cands.get(k) for k in range(len(cands))], patch_cfg,
                                 rng, n_points=net.conf.n_points)
        offset, logit = self.vertex_outputs(net, patches)
        xyz = cands.centers.copy()
        if cfg.apply_offsets:
            xyz += ctx.from_frame(np.clip(offset, -cfg.max_offset, cfg.max_offset))
        prob = sigmoid(logit)
        if cfg.multiview is not None:  # the dots belong to the candidates the threshold keeps (``ownership``)
            xyz, views = triangulate(ctx.scene, xyz, cfg.multiview, owners=prob >= cfg.vertex_threshold)
        return xyz, prob, views

    def vertex_outputs(self, net, patches) -> tuple[np.ndarray, np.ndarray]:
        """VertexNet offsets (K, 3) and logits (K,), averaged over ``tta_rotations`` turns about +z.

        All turns of all patches go through the net together (one forward up to ``batch_size``).
        """
        n = max(1, int(self.cfg.tta_rotations))
        k = len(patches.points)
        rots = tta_rotation_matrices(n)  # (n, 3, 3)
        points = np.repeat(patches.points[None], n, axis=0)  # (n, K, N, C)
        points[..., :3] = np.einsum("rkpj,rij->rkpi", patches.points[None, ..., :3], rots)
        offset, _score, logit = self._run(net, points.reshape(n * k, *patches.points.shape[1:]),
                                          np.tile(patches.n_valid, n))
        offset = np.einsum("rki,rij->rkj", offset.reshape(n, k, 3), rots)  # back to the patch frame
        return offset.mean(axis=0), logit.reshape(n, k).mean(axis=0)

    def edge_probabilities(self, ctx: SceneContext, vertices: np.ndarray, props: Proposals,
                           rng: np.random.Generator) -> np.ndarray:
        """Stage 3: EdgeNet probability (P,) of each proposal (the Gestalt score without the classifier)."""
        cfg = self.cfg
        if len(props) == 0:
            return np.zeros(0)
        if not cfg.use_edge_classifier:
            return props.score.astype(np.float64)
        net = self.edge_net
        patch_cfg = replace(cfg.edge_patch, features=net.conf.features)  # the features the net was trained on
        patches = edge_patches(ctx, vertices[props.pairs[:, 0]], vertices[props.pairs[:, 1]], patch_cfg, rng,
                               n_points=net.conf.n_points)
        (logit,) = self._run(net, patches.points, patches.n_valid)
        return sigmoid(logit)

    def kept(self, prob: np.ndarray, vertex_threshold: float, views: np.ndarray | None = None) -> np.ndarray:
        """Which refined candidates are vertices (all of them without the vertex classifier); with ``views``
        (triangulation views per candidate) the untriangulated ones need ``untriangulated_threshold`` too."""
        if not self.cfg.use_vertex_classifier:
            return np.ones(len(prob), bool)
        keep = prob >= vertex_threshold
        t0 = self.cfg.untriangulated_threshold
        if t0 is not None and views is not None:
            keep &= (views > 0) | (prob >= t0)
        return keep

    def merged(self, xyz: np.ndarray, prob: np.ndarray, cands: Candidates, keep: np.ndarray,
               views: np.ndarray | None = None) -> np.ndarray:
        """The kept refined candidates merged within ``merge_distance`` (weights: probability times
        ``(1 + views) ** merge_view_weight``, or member count without the vertex classifier)."""
        return self.merge_groups(xyz, prob, cands, keep, views)[0]

    def merge_groups(self, xyz: np.ndarray, prob: np.ndarray, cands: Candidates, keep: np.ndarray,
                     views: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``merged``'s vertices (V, 3) and the merged vertex of each kept candidate (``keep.sum()``,)."""
        cfg = self.cfg
        if not cfg.use_vertex_classifier:
            weight = cands.sizes()[keep].astype(np.float64)
        else:
            weight = prob[keep]
            if cfg.merge_view_weight and views is not None:
                weight = weight * (1.0 + views[keep]) ** cfg.merge_view_weight
        return merge_vertices(xyz[keep], weight, cfg.merge_distance)

    def vertices(self, ctx: SceneContext, cands: Candidates, rng: np.random.Generator,
                 vertex_threshold: float | None = None) -> np.ndarray:
        """Stage 2 end to end: the wireframe's vertices from the candidates (what Stage 3 pairs up)."""
        xyz, prob, views = self.refine(ctx, cands, rng)
        thr = self.cfg.vertex_threshold if vertex_threshold is None else vertex_threshold
        return self.merged(xyz, prob, cands, self.kept(prob, thr, views), views)

    # ------------------------------------------------------------------ ThresholdPipeline protocol

    def score(self, scene: Scene) -> "ScoredScene":
        """Everything that does not depend on the thresholds: candidates and their VertexNet outputs."""
        t0 = time.perf_counter()
        scene = stage_scene(scene, self.cfg.stage1.fusion)  # the fused cloud, where the route fuses
        ctx = SceneContext(scene)
        cands = find_candidates(scene, self.cfg.stage1)
        mv = self.cfg.multiview
        if mv is not None and mv.candidates and self.cfg.use_vertex_classifier:
            cands = concat_candidates(cands, dot_candidates(scene, cands.centers, mv))
        t1 = time.perf_counter()
        xyz, prob, views = self.refine(ctx, cands, np.random.default_rng(self.cfg.seed))
        t2 = time.perf_counter()
        return ScoredScene(ctx, cands, xyz, prob, {"t_candidates": t1 - t0, "t_vertices": t2 - t1}, views=views)

    def assemble(self, scored: "ScoredScene", vertex_threshold: float, edge_threshold: float) -> Wireframe:
        """The wireframe of ``scored`` at the two thresholds (equal to ``predict`` with them configured)."""
        cfg = self.cfg
        keep = self.kept(scored.prob, vertex_threshold, scored.views)
        key = keep.tobytes()
        if key not in scored.by_vertex_set:
            t0 = time.perf_counter()
            vertices = self.merged(scored.xyz, scored.prob, scored.cands, keep, scored.views)
            props = propose_pairs(scored.ctx, vertices, cfg.pairs)
            t1 = time.perf_counter()
            eprob = self.edge_probabilities(scored.ctx, vertices, props, np.random.default_rng(cfg.seed + 1))
            t2 = time.perf_counter()
            scored.by_vertex_set[key] = (vertices, props, eprob, {"t_pairs": t1 - t0, "t_edges": t2 - t1})
        vertices, props, eprob, times = scored.by_vertex_set[key]
        threshold = edge_threshold if cfg.use_edge_classifier else cfg.noclass_min_score
        sel = eprob >= threshold
        edges, classes = props.pairs[sel], props.edge_class[sel]
        if cfg.suppress_collinear and len(edges) > 2:
            red = collinear_redundant(vertices, edges, cfg.collinear_dist)
            edges, classes = edges[~red], classes[~red]
        if cfg.drop_isolated and len(edges):
            used = unique_sorted(edges)
            remap = np.full(len(vertices), -1, dtype=np.int64)
            remap[used] = np.arange(len(used))
            vertices, edges = vertices[used], remap[edges]
        self.last_metrics = {
            **scored.times, **times, "n_candidates": float(len(scored.cands)), "n_vertices": float(len(vertices)),
            "n_proposals": float(len(props)), "n_all_pairs": float(props.n_all), "n_edges": float(len(edges)),
        }
        if cfg.fallback is not None and len(edges) < cfg.fallback_min_edges:
            self.last_metrics["fallback"] = 1.0
            return self.fallback_wireframe(scored)
        if len(vertices) < 2:
            return Wireframe.empty()
        return Wireframe(vertices, edges, classes)

    def fallback_wireframe(self, scored: "ScoredScene") -> Wireframe:
        """The ``fallback`` method's wireframe of the scored scene (computed once per scene)."""
        if scored.fallback is None:
            if self._fallback is None:
                from ..methods import get_method

                self._fallback = get_method(self.cfg.fallback)
            scored.fallback = self._fallback.predict(unfused(scored.ctx.scene))
        return scored.fallback

    def predict(self, scene: Scene) -> Wireframe:
        """The roof wireframe of one scene."""
        return self.assemble(self.score(scene), self.cfg.vertex_threshold, self.cfg.edge_threshold)


@dataclass
class ScoredScene:
    """``PointNetPipeline.score`` output: per candidate refined xyz and probability, plus a per-vertex-set cache."""

    ctx: SceneContext
    cands: Candidates
    xyz: np.ndarray  # (K, 3) refined positions of all candidates
    prob: np.ndarray  # (K,) is-vertex probabilities (1 without the vertex classifier)
    times: dict[str, float]
    by_vertex_set: dict[bytes, tuple] = field(default_factory=dict)
    fallback: Wireframe | None = None  # the fallback method's wireframe, once asked for
    views: np.ndarray | None = None  # (K,) views each candidate was triangulated from (None: unknown, as 0)


def pipeline(name: str, **overrides) -> PointNetPipeline:
    """A pipeline with ``PipelineConfig`` fields overridden."""
    return PointNetPipeline(replace(PipelineConfig(), **overrides), name=name)
