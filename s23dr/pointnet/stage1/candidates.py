"""The Stage-1 output: ``Candidates``, coarse 3D vertex candidates with their member points, and how
the candidates of several sources are put together."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...colors import VERTEX_CLASSES


@dataclass(frozen=True)
class Candidates:
    """``K`` coarse vertex candidates; candidate ``k`` holds the points ``members[offsets[k]:offsets[k+1]]``."""

    centers: np.ndarray  # (K, 3) world metres: mean of the member points
    members: np.ndarray  # (sum sizes,) point indices into scene.points
    offsets: np.ndarray  # (K + 1,)
    class_votes: np.ndarray  # (K, n_classes) blobs of each class merged in (the vertex classes, then a source's own)
    n_views: np.ndarray  # (K,) distinct views contributing a cluster
    from_depth: np.ndarray | None = None  # (K,) True for depth-fallback candidates (no member points)

    def __post_init__(self) -> None:
        if self.from_depth is None:
            object.__setattr__(self, "from_depth", np.zeros(len(self.centers), dtype=bool))

    def __len__(self) -> int:
        return len(self.centers)

    def get(self, k: int) -> np.ndarray:
        """Point indices of candidate ``k``."""
        return self.members[self.offsets[k] : self.offsets[k + 1]]

    def sizes(self) -> np.ndarray:
        """Member points per candidate (K,)."""
        return np.diff(self.offsets)

    @classmethod
    def empty(cls, n_classes: int = len(VERTEX_CLASSES)) -> "Candidates":
        """No candidates."""
        z = np.zeros(0, dtype=np.int64)
        return cls(np.zeros((0, 3)), z, np.zeros(1, np.int64), np.zeros((0, n_classes), np.int64), z)


def member_candidates(centres: np.ndarray, members: list[np.ndarray], votes: np.ndarray, views: np.ndarray,
                       n_classes: int) -> Candidates:
    """``Candidates`` (not from depth) of centres with their member point indices, class votes and view counts."""
    k = len(centres)
    if k == 0:
        return Candidates.empty(n_classes)
    sizes = np.array([len(m) for m in members], np.int64)
    return Candidates(centres, np.concatenate(members).astype(np.int64),
                      np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64), votes,
                      np.asarray(views, np.int64), np.zeros(k, dtype=bool))


def concat_candidates(a: Candidates, b: Candidates) -> Candidates:
    """Candidates of ``a`` then ``b``; class votes of fewer columns (e.g. no ``line_end``) are padded with zeros."""
    width = max(a.class_votes.shape[1], b.class_votes.shape[1])
    votes = [np.pad(v, ((0, 0), (0, width - v.shape[1]))) for v in (a.class_votes, b.class_votes)]
    return Candidates(
        np.concatenate([a.centers, b.centers]), np.concatenate([a.members, b.members]),
        np.concatenate([a.offsets, a.offsets[-1] + b.offsets[1:]]), np.concatenate(votes),
        np.concatenate([a.n_views, b.n_views]), np.concatenate([a.from_depth, b.from_depth]),
    )
