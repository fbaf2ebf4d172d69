"""Every range the synthetic scene generator draws from, in one frozen dataclass, and the
corruptions it may apply (``Corruption``, applied by ``corrupt.py``).

Distances are metres, angles degrees, pixel sizes are given at a 1024-px-wide image and
scaled to the rendered width. A ``(lo, hi)`` pair is a uniform range unless noted.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace


Range = tuple[float, float]


@dataclass(frozen=True)
class Corruption:
    """Severity of each corruption; 0 = off (the default: a clean scene)."""

    dot_drop: float = 0.0  # share of the Gestalt vertex-dot blobs painted over (their neighbours' colour)
    false_dots: float = 0.0  # mean number of false vertex dots per view, on the house's faces
    occluded_dots: float = 0.0  # probability that a vertex hidden by the house itself still gets a dot
    gestalt_shift_px: float = 0.0  # Gestalt shifted by 0.4-1x this, in a random direction per view
    gestalt_warp_px: float = 0.0  # amplitude of a smooth random boundary warp of the Gestalt
    ade_mistakes: float = 0.0  # share of the ADE house pixels relabelled tree, in smooth patches (and as many
    #                            non-house pixels relabelled house)
    cloud_thin: float = 0.0  # share of the COLMAP points removed
    outliers: float = 0.0  # outliers added, as a share of the points: uniform in the cloud's box grown 20 %
    sky_points: float = 0.0  # far background points added, as a share of the points: 40-90 m away, above
    #                          the horizon of the cameras, seen by every view they project into
    pose_rot_deg: float = 0.0  # COLMAP camera error: rotation about a random axis, this many degrees
    pose_pos_m: float = 0.0  # ... and centre moved this far, in a random direction
    camera_rot_deg: float = 0.0  # the row's cameras (K, R, t) rotated this much away from COLMAP's
    camera_pos_m: float = 0.0  # ... and moved this far
    max_views: int = 0  # keep only the first this many views (row order); 0 = all
    depth_piecewise: float = 0.0  # each depth map split by a random line; one side scaled by 1 + this
    depth_far_flatten: float = 0.0  # depth beyond the map's median house depth compressed by this share

    def is_clean(self) -> bool:
        """Whether every corruption is off."""
        return self == Corruption()

    def scaled(self, severity: float) -> "Corruption":
        """Every non-zero setting times ``severity`` (``max_views`` is kept)."""
        return replace(self, **{f.name: getattr(self, f.name) * severity for f in fields(self)
                                if f.name != "max_views"})


@dataclass(frozen=True)
class SynthConfig:
    """Ranges and probabilities of one synthetic HoHo scene (defaults: see the module doc)."""

    # ------------------------------------------------------------------ images
    #: rendered size when ``make_row(image_size=None)``: half the real resolution, for speed
    default_image_size: tuple[int, int] = (512, 384)
    #: real 2025 images are 1024x765 with f ~ 1016 px; 2026 images 768x576 with f ~ 630 px
    native_size_2025: tuple[int, int] = (1024, 765)
    native_size_2026: tuple[int, int] = (768, 576)
    focal_over_width_2025: Range = (0.94, 1.04)  # 1016 / 1024 = 0.99
    focal_over_width_2026: Range = (0.78, 0.86)  # 630 / 768 = 0.82

    # ------------------------------------------------------------------ world frame
    world_offset_xy: Range = (-8.0, 8.0)  # horizontal offset of the house in the world
    world_offset_up: Range = (-3.0, 3.0)  # ground height in the world frame

    # ------------------------------------------------------------------ cameras
    n_views: tuple[int, int] = (4, 12)  # inclusive
    cam_distance: Range = (8.0, 30.0)  # camera centre to house centre, horizontal
    cam_margin: float = 4.0  # minimum horizontal clearance from the house footprint
    cam_height: Range = (1.2, 2.5)  # above ground
    cam_arc_deg: Range = (180.0, 360.0)  # the views spread over this arc around the house
    cam_fill: Range = (0.8, 1.7)  # distance / the distance at which the house fills the view
    look_jitter: float = 0.25  # look-at target jitter, fraction of the house half-extent
    crop_prob: float = 0.25  # a view aims at a part of the house (it crops the rest)
    roll_deg: float = 2.0  # std of camera roll

    # ------------------------------------------------------------------ COLMAP estimate
    colmap_pos_sigma: float = 0.04  # camera centre error, per axis
    colmap_rot_sigma_deg: float = 0.25  # per axis, clipped at colmap_rot_max_deg
    colmap_rot_max_deg: float = 0.45
    colmap_focal_sigma: float = 0.01  # relative

    # ------------------------------------------------------------------ BPO cameras
    bpo_aligned_prob: float = 0.4  # the BPO camera equals COLMAP's (real 2025 sample: 3 of 8)
    bpo_offset_m: Range = (0.1, 0.8)
    bpo_rot_deg: Range = (1.0, 3.0)
    pose_only_prob: Range = (0.0, 0.7)  # 2026: per-scene probability that a view is pose-only

    # ------------------------------------------------------------------ environment
    n_trees: tuple[int, int] = (0, 7)
    occluder_tree_prob: float = 0.35  # a tree is placed between a camera and the house
    tree_height: Range = (4.0, 14.0)
    tree_crown_radius: Range = (1.2, 3.5)
    n_backdrop_trees: tuple[int, int] = (20, 60)  # distant trees behind everything
    backdrop_distance: Range = (25.0, 60.0)  # beyond the house footprint radius
    n_cars: tuple[int, int] = (0, 2)
    driveway_prob: float = 0.7
    forest_prob: float = 0.25  # earth ground and many trees (2026-like scene)

    # ------------------------------------------------------------------ gestalt
    #: edge stroke width and vertex dot radius at 1024 px. The reference scenes
    #: (docs/reference/real_modalities_2025.png) show strokes of ~6-8 px and dots of ~8-10 px.
    stroke_px: Range = (4.0, 8.0)
    dot_radius_px: Range = (6.0, 10.0)
    foundation_prob: float = 0.5  # a concrete band at the foot of the walls (as in the reference)
    foundation_m: Range = (0.15, 0.4)
    vis_tol_m: float = 0.25  # feature visible if its depth <= house z-buffer + tol (+ 3 % of depth)
    miss_dot_prob: float = 0.12
    miss_stroke_prob: float = 0.08
    occluded_miss_prob: float = 0.4  # a dot / stroke piece hidden by a tree or car is missed
    occluded_jitter_px: float = 6.0  # position error of a dot drawn behind an occluder (1024 px)
    spurious_blob_rate: float = 1.5  # mean number of spurious small blobs per view
    gestalt_jitter_px: Range = (0.5, 2.0)  # boundary warp amplitude at 1024 px
    gestalt_erode_prob: float = 0.3
    dot_jitter_px: float = 2.0  # std of a dot centre around the projected vertex (1024 px)
    stroke_jitter_px: float = 1.0  # std of stroke end points (1024 px)

    # ------------------------------------------------------------------ ADE20K
    ade_jitter_px: Range = (2.0, 6.0)
    ade_building_prob: float = 0.4  # per view: "building;edifice" instead of "house"
    ade_wall_prob: float = 0.05  # per view: "wall" instead of "house"
    ade_window_prob: float = 0.3  # per scene: windows are labelled "windowpane;window"
    ade_door_prob: float = 0.3

    # ------------------------------------------------------------------ depth
    depth_scale_err: Range = (0.05, 0.15)  # |global scale error|, random sign
    depth_lowfreq: float = 0.03  # relative amplitude of the smooth noise field
    depth_pixel_noise: float = 0.005  # relative
    depth_max_m: float = 65.0  # uint16 millimetres saturate at 65.535 m
    #: value written for sky pixels (metres). 0 = invalid, as in the reference visualisations,
    #: where sky has the lowest colour of the colormap
    sky_depth_m: float = 0.0

    # ------------------------------------------------------------------ point cloud
    house_density: Range = (60.0, 160.0)  # candidate points per m^2 of house surface
    density_scale_2026: float = 1.6  # 2026 clouds are denser (real samples: 15.8k vs 40.3k points)
    ground_density: Range = (0.5, 2.0)
    ground_radius: float = 14.0  # ground points within this distance of the house centre
    tree_density: Range = (2.0, 8.0)
    tree_points_radius: float = 20.0  # farther trees get points with density ~ (radius / distance)^2
    plane_drop_prob: float = 0.25  # a whole facade / roof plane gets no points
    region_drops: tuple[int, int] = (1, 4)  # spherical holes in the cloud
    region_drop_radius: Range = (1.5, 4.0)
    plane_density_sigma: float = 0.7  # log-normal density multiplier per plane
    point_noise: Range = (0.02, 0.06)  # std, metres
    outlier_frac: Range = (0.01, 0.05)
    obs_drop_prob: float = 0.25  # an observation of a visible point is missing
    #: (no match, full rate): viewing angles to the surface normal; in between the
    #: observation probability falls linearly in cos(angle)
    grazing_deg: Range = (88.0, 45.0)
    pixel_noise: float = 0.7  # px std of the 2D observations
    max_points: int = 60000

    # ------------------------------------------------------------------ corruptions
    #: what a real row gets wrong beyond the ranges above (``corrupt.py``; all off by default)
    corrupt: Corruption = field(default_factory=Corruption)
