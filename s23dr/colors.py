"""Colour tables of the Gestalt and ADE20K segmentations and the HoHo edge classes.

Values follow ``docs/hoho_format.md`` §3 (the colours the real data uses).
"""
from __future__ import annotations

GESTALT: dict[str, tuple[int, int, int]] = {
    "unclassified": (215, 62, 138),
    "apex": (235, 88, 48),
    "eave_end_point": (248, 130, 228),
    "flashing_end_point": (71, 11, 161),
    "ridge": (214, 251, 248),
    "rake": (13, 94, 47),
    "eave": (54, 243, 63),
    "post": (187, 123, 236),
    "ground_line": (136, 206, 14),
    "flashing": (162, 162, 32),
    "step_flashing": (169, 255, 219),
    "hip": (8, 89, 52),
    "valley": (85, 27, 65),
    "roof": (215, 232, 179),
    "door": (110, 52, 23),
    "garage": (50, 233, 171),
    "window": (230, 249, 40),
    "shutter": (122, 4, 233),
    "fascia": (95, 230, 240),
    "soffit": (2, 102, 197),
    "horizontal_siding": (131, 88, 59),
    "vertical_siding": (110, 187, 198),
    "brick": (171, 252, 7),
    "concrete": (32, 47, 246),
    "other_wall": (112, 61, 240),
    "trim": (151, 206, 58),
    "unknown": (127, 127, 127),
    "transition_line": (0, 0, 0),
}

ADE: dict[str, tuple[int, int, int]] = {
    "wall": (120, 120, 120),
    "building;edifice": (180, 120, 120),
    "sky": (6, 230, 230),
    "tree": (4, 200, 3),
    "road;route": (140, 140, 140),
    "windowpane;window": (230, 230, 230),
    "grass": (4, 250, 7),
    "sidewalk;pavement": (235, 255, 7),
    "person;individual;someone;somebody;mortal;soul": (150, 5, 61),
    "earth;ground": (120, 120, 70),
    "door;double;door": (8, 255, 51),
    "plant;flora;plant;life": (204, 255, 4),
    "car;auto;automobile;machine;motorcar": (0, 102, 200),
    "house": (255, 9, 224),
    "fence;fencing": (255, 184, 6),
}

#: ADE classes the official baseline treats as "house" (its depth-scale mask).
ADE_HOUSE_CLASSES: tuple[str, ...] = (
    "wall", "house", "building;edifice", "door;double;door", "windowpane;window",
)

#: HoHo ``wf_classifications`` ids.
EDGE_CLASSES: dict[str, int] = {
    "cornice_return": 0, "cornice_strip": 1, "eave": 2, "flashing": 3, "hip": 4,
    "rake": 5, "ridge": 6, "step_flashing": 7, "transition_line": 8, "valley": 9,
}
EDGE_CLASS_NAMES: tuple[str, ...] = tuple(sorted(EDGE_CLASSES, key=EDGE_CLASSES.get))

VERTEX_CLASSES: tuple[str, ...] = ("apex", "eave_end_point", "flashing_end_point")
GESTALT_EDGE_CLASSES: tuple[str, ...] = (
    "ridge", "rake", "eave", "hip", "valley", "flashing", "step_flashing",
)

