"""The depth-unit rule: which unit a sample's depth maps are in, and 16-bit millimetres from them.

The canonical depth of a HoHo row is 16-bit millimetres (``docs/hoho_format.md`` §1), but
foreign layouts store centimetres (the 2024 template's ``depthcm``) or metres (float TIFF or
``.npy``). The unit is ``S23DR_DEPTH_UNIT``'s when set, else the one a member's name gave, else
guessed from the values (``guess_depth_unit``). One rule for the data layer, which decodes
most rows, and for ``Scene.from_row``, which decodes the depth files of encoded rows in the
worker processes: this module is below both.
"""
from __future__ import annotations

import os

import numpy as np

#: environment variable that fixes the depth unit ("mm", "cm" or "m") instead of guessing it
DEPTH_UNIT_ENV = "S23DR_DEPTH_UNIT"
DEPTH_SCALE_TO_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def guess_depth_unit(median: float, is_float: bool) -> str:
    """The unit of depth values whose valid median is ``median``.

    A house seen from the 10-40 m of the HoHo cameras has a median depth of about 8-40 m:
    8 000-40 000 in millimetres, 800-4 000 in centimetres, 8-40 in metres. 16-bit PNGs are
    documented as millimetres and are only called centimetres below 2 000 (2 m in mm);
    float images are metres below 500.
    """
    if is_float:
        return "m" if median < 500 else "cm" if median < 5500 else "mm"
    return "m" if median < 200 else "cm" if median < 2000 else "mm"


def depth_unit(arrays: list[np.ndarray], named: str | None = None) -> tuple[str, str, float]:
    """``(unit, basis, median of the valid raw values)`` of one sample's depth arrays (2-D). The
    unit is ``S23DR_DEPTH_UNIT``'s when set (basis "env"), else the one the member's name gave
    (``named``, basis "name": ``depthcm``), else ``guess_depth_unit`` on every 7th pixel of every
    view (basis "guess")."""
    is_float = any(a.dtype.kind == "f" for a in arrays)
    sample = np.concatenate([a[::7, ::7].ravel() for a in arrays]).astype(np.float64)
    valid = sample[np.isfinite(sample) & (sample > 0)]
    median = float(np.median(valid)) if valid.size else 0.0
    fixed = os.environ.get(DEPTH_UNIT_ENV, "").strip().lower()
    if fixed and fixed not in DEPTH_SCALE_TO_MM:
        raise ValueError(f"{DEPTH_UNIT_ENV}={fixed!r}: expected one of {sorted(DEPTH_SCALE_TO_MM)}")
    if fixed:
        return fixed, "env", median
    if named is not None:
        return named, "name", median
    return (guess_depth_unit(median, is_float) if valid.size else "mm"), "guess", median


def to_mm(a: np.ndarray, unit: str) -> np.ndarray:
    """A depth array in ``unit`` -> 16-bit millimetres (non-finite -> 0, clipped to 65 535)."""
    mm = np.nan_to_num(a.astype(np.float64) * DEPTH_SCALE_TO_MM[unit], nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(mm), 0, 65535).astype(np.uint16)


def depth_mm(arrays: list[np.ndarray], named: str | None = None) -> list[np.ndarray]:
    """One sample's decoded depth arrays, in any unit -> 16-bit millimetre arrays (``depth_unit``'s
    unit); unchanged when they already are. The data layer (``data.members.normalise_depth``) and
    ``Scene.from_row`` (the depth files of an encoded row, with the unit its layout named) apply it."""
    arrays = [a[..., 0] if a.ndim == 3 else a for a in arrays]
    unit = depth_unit(arrays, named)[0]
    if unit == "mm" and all(a.dtype == np.uint16 for a in arrays):
        return arrays
    return [to_mm(a, unit) for a in arrays]
