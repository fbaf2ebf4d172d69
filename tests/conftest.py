"""Shared test fixtures: synthetic rows are generated once per test session."""
from __future__ import annotations

import functools

import pytest


@functools.lru_cache(maxsize=None)
def _row(seed: int, variant: str, size: tuple[int, int]) -> dict:
    from s23dr.synth import make_row

    return make_row(seed, variant=variant, image_size=size)


@pytest.fixture(scope="session")
def synth_row():
    """``synth_row(seed, variant="2025", size=(256, 192))`` -> a cached canonical row (do not mutate)."""

    def get(seed: int, variant: str = "2025", size: tuple[int, int] = (256, 192)) -> dict:
        return _row(seed, variant, tuple(size))

    return get
