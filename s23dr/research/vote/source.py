"""The vote candidates as a Stage-1 source (``pointnet.stage1``): ``candidates(scene, existing, n_classes)``."""
from __future__ import annotations

import numpy as np

from ...pointnet.stage1.candidates import Candidates, member_candidates
from ...sample import Scene
from .config import VoteConfig
from .infer import vote_candidates

#: the vote candidates come from no Gestalt blob: no class votes, no columns of their own
EXTRA_CLASSES = 0
DEFAULT = VoteConfig()


def candidates(scene: Scene, existing: Candidates, n_classes: int, cfg: VoteConfig = DEFAULT) -> Candidates:
    """``infer.vote_candidates`` away from ``existing``: member points within ``member_radius``, no class votes."""
    centres, members, _score = vote_candidates(scene, existing.centers, cfg)
    k = len(centres)
    return member_candidates(centres, members, np.zeros((k, n_classes), np.int64), np.zeros(k, np.int64), n_classes)
