"""The support surface and its frame (ours; the paper plans in the camera image).

The support is the table or a bin's floor. With no transform it is found in two steps:

1. :func:`find_support`: a RANSAC plane on an evenly spaced sample of the middle of the
   view, refined by least squares on its inliers (:mod:`.plane`); where it bridges two
   parallel surfaces, the best level of their own normal; where walls stand around its
   patch, or around a second plane above it, a bin's floor (:mod:`.bin_floor`).
2. :func:`settle_support`, on the height map's grid: under everything the camera sees
   lies a smooth surface, the grey opening of the heights over a window wider than any
   object. Where it strays from the plane (a sagging bin, cloth, Cornell's table) the
   plane does not explain the support, and the smooth surface, under the plane's normal,
   is the support (``model="smooth"``). After this step the support is final.

With ``cam_to_base`` and ``PlanConfig.table_z_m`` the support is the base frame's plane
at that height, taken as given. The support frame: z along the normal, away from the
surface; x the camera's x projected onto it; the origin the foot of the camera centre,
so the camera stands at ``(0, 0, camera_height_m)``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..config import PlanConfig, SupportConfig
from ..core.camera import Intrinsics
from ..core.columns import column_max, column_min
from ..core.errors import InputError
from ..core.transforms import invert_transform
from .bin_floor import _bin_floor, _walls_around
from .plane import (
    _BRIDGE_RAD,
    _best_level,
    _frame_from_plane,
    _settled_refit,
    _surface_normal,
    _valid_samples,
    ransac_plane,
)

if TYPE_CHECKING:
    from .grid import Grid

__all__ = ["SUPPORT_MODELS", "Support", "find_support", "settle_support"]


SUPPORT_MODELS = ("plane", "smooth", "given")


@dataclass(frozen=True, eq=False)
class Support:
    """The support surface and its frame.

    Attributes
    ----------
    model : {"plane", "smooth", "given"}
        Which support model was used: the fitted plane, a smooth surface under the
        plane's normal (the plane explained too little), or the base frame at
        ``table_z_m``.
    cam_to_support : (4, 4) float64
        Camera pose in the support frame (z along the normal, away from the surface).
    normal_cam : (3,) float64
        Unit normal in the camera frame; the plane is ``normal_cam . p + offset_m = 0``.
    offset_m : float
    inlier_fraction : float
        Share of the sampled valid points within ``SupportConfig.inlier_m`` of the plane.
    deviation_m : float
        How far the smooth surface under the scene strays from the plane: the median
        over the height map's cells that lie on that surface within
        ``PlanConfig.extent_band_m`` of the plane.
    sample_points : int
        How many points the plane was fitted on.
    extent_m : (2, 2) float64
        Support-frame ``[[xmin, ymin], [xmax, ymax]]`` of the sampled points on the
        support (of those in the workspace mask, when one is given): where the grid goes.
    walled : bool
        The support is a bin's floor: walls stand around it (:func:`find_support`).
    kept : bool
        The support is an earlier frame's, which this frame still agrees with
        (:func:`find_support` with ``previous``), not fitted anew.
    """

    model: str
    cam_to_support: np.ndarray
    normal_cam: np.ndarray
    offset_m: float
    inlier_fraction: float
    deviation_m: float
    sample_points: int
    extent_m: np.ndarray
    walled: bool = False
    kept: bool = False

    @property
    def support_to_cam(self) -> np.ndarray:
        return invert_transform(self.cam_to_support)

    @property
    def camera_support_m(self) -> np.ndarray:
        """The camera centre in the support frame."""
        return self.cam_to_support[:3, 3].copy()

    def to_dict(self) -> dict[str, object]:
        return {
            "model": self.model,
            "normal_cam": np.round(self.normal_cam, 6).tolist(),
            "offset_m": round(float(self.offset_m), 6),
            "inlier_fraction": round(float(self.inlier_fraction), 4),
            "deviation_m": round(float(self.deviation_m), 4),
            "sample_points": int(self.sample_points),
            "walled": bool(self.walled),
            "kept": bool(self.kept),
            "cam_to_support": np.round(self.cam_to_support, 6).tolist(),
        }


def find_support(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    support: SupportConfig,
    plan: PlanConfig,
    cam_to_base: np.ndarray | None = None,
    workspace_mask_px: np.ndarray | None = None,
    previous: Support | None = None,
) -> Support:
    """The support plane and frame seen in a z-depth image (metres, 0 = invalid).

    The smooth model is decided later, on the height map (:func:`build_heightmap`);
    this returns ``model="plane"`` or ``"given"``. With ``previous`` (an earlier frame's
    support of the same view, as :class:`Detection.support` holds it), that support is
    kept while this frame agrees with it (:func:`_kept`), and fitted anew otherwise.

    Raises
    ------
    InputError
        When no plane holds ``plan.min_plane_fraction`` of the sampled points, or the
        workspace mask holds no valid point.
    """
    # The middle of the view for the fit; the whole view, where a bin's walls may
    # stand; the middle part the grid spans.
    (sample, sample_px), (view, view_px), (seen, _) = _valid_samples(
        depth, intrinsics, support.sample_points, (plan.fit_region, 1.0, plan.view_region)
    )
    if previous is not None:
        kept = _kept(previous, sample, (view, view_px, seen), support, plan, workspace_mask_px)
        if kept is not None:
            return kept
    if cam_to_base is not None and plan.table_z_m is not None:
        base_to_support = np.eye(4)
        base_to_support[2, 3] = -plan.table_z_m
        cam_to_support = base_to_support @ cam_to_base
        # The plane z_support = 0 in the camera frame: normal = 3rd row of the rotation.
        normal = cam_to_support[2, :3].copy()
        offset = float(cam_to_support[2, 3])
        on_plane = np.abs(sample @ normal + offset) <= support.inlier_m
        model, fraction, walled = "given", float(np.mean(on_plane)), False
    else:
        fit = ransac_plane(sample, support)
        fraction = 0.0 if fit is None else float(np.mean(fit[2]))
        if fit is None or fraction < plan.min_plane_fraction:
            raise InputError(
                f"no support plane found: {fraction:.0%} of {len(sample)} fitted points lie "
                f"on the best plane (at least {plan.min_plane_fraction:.0%} needed); give "
                "--cam-to-base with --table-z-m, or plan in the camera image "
                "(--plan-in camera)"
            )
        normal, offset, on_plane = fit
        # Walls around the plane: it is a bin's floor, seen from inside the bin, and
        # its own patch fits it best (the table's noise tails may tilt the plane of
        # all the inliers). Otherwise a bin may stand on it (the table), floor above.
        patch, walled = _walled_patch(sample, view, (normal, offset, on_plane), support)
        if not walled:
            surface = _surface_normal(depth, intrinsics, sample_px[on_plane], normal)
            if float(surface @ normal) < np.cos(_BRIDGE_RAD):
                # The plane bridges two parallel surfaces (a table and a bin's floor a
                # centimetre above it): the best level of their own normal instead. A
                # walled plane is a floor already: a stereo camera's depth steps tilt
                # the local normals of a floor seen obliquely by a few degrees.
                level = _best_level(sample, surface, support)
                bridged = _settled_refit(sample, surface, level, support)[:3]
                patch, walled = _walled_patch(sample, view, bridged, support)
                normal, offset, on_plane = bridged
        if walled:
            normal, offset, on_plane = patch
        # A bin stands on the table: its floor is the support. Or the walled plane is a
        # flat box's top, and the floor around it lies lower, inside the same walls.
        floor = _bin_floor(sample, view, normal, offset, support, plan, below=walled)
        if floor is not None:
            normal, offset, on_plane = floor
            walled = True
        fraction = float(np.mean(on_plane))
        model, cam_to_support = "plane", _frame_from_plane(normal, offset)
    extent = _extent(seen, view, view_px, normal, offset, cam_to_support, plan,
                     workspace_mask_px)  # fmt: skip
    return Support(
        model, cam_to_support, normal, offset, fraction, 0.0, len(sample), extent, walled
    )


def _walled_patch(
    sample: np.ndarray,
    view: np.ndarray,
    plane: tuple[np.ndarray, float, np.ndarray],
    support: SupportConfig,
) -> tuple[tuple[np.ndarray, float, np.ndarray], bool]:
    """The plane ``(normal, offset, inliers of sample)`` refitted on its own patch until
    it settles (:func:`.plane._settled_refit`), and whether walls stand around that
    patch (:func:`.bin_floor._walls_around`)."""
    normal, offset, on = plane
    n, d, inliers, own = _settled_refit(sample, normal, (offset, on), support)
    return (n, d, inliers), _walls_around(view, n, d, support.inlier_m, sample[own])


def _extent(
    seen: np.ndarray,
    view: np.ndarray,
    view_px: np.ndarray,
    normal: np.ndarray,
    offset: float,
    cam_to_support: np.ndarray,
    plan: PlanConfig,
    workspace_mask_px: np.ndarray | None,
) -> np.ndarray:
    """Where the grid goes: the support seen in the middle of the view (the view pose
    looks at the workspace; the table's far edges and the room beyond are not in it),
    or the workspace mask's points anywhere in the view; ``[[xmin, ymin], [xmax,
    ymax]]`` in the support frame."""
    if workspace_mask_px is None:
        pts = seen[np.abs(seen @ normal + offset) <= plan.extent_band_m]
    else:
        pts = view[workspace_mask_px.reshape(-1)[view_px]]
        if len(pts) == 0:
            raise InputError("the workspace mask holds no valid depth pixel")
    if len(pts) == 0:
        pts = view  # nothing near the plane: every point
    xy = pts @ cam_to_support[:2, :3].T + cam_to_support[:2, 3]
    return np.stack([column_min(xy), column_max(xy)])


def _kept(
    previous: Support,
    sample: np.ndarray,
    view_samples: tuple[np.ndarray, np.ndarray, np.ndarray],
    support: SupportConfig,
    plan: PlanConfig,
    workspace_mask_px: np.ndarray | None,
) -> Support | None:
    """The earlier frame's support ``previous``, if this frame still agrees with it, else
    None.

    It agrees when the frame's fit ``sample`` lies on its plane, to ``support.inlier_m``,
    in at least :data:`_KEPT_SHARE` of the share that the plane held when it was fitted
    (and ``plan.min_plane_fraction``): a camera or a table that moves by more than the
    inlier band, or a pile that covers the support, refits it. The plane, its frame and
    so the grid's cells stay those of the earlier frame; the extent is this frame's (from
    ``view_samples``, :func:`find_support`'s whole-view and grid samples); the smooth
    model is decided again on this frame's grid."""
    if len(sample) == 0:
        return None
    normal, offset = previous.normal_cam, previous.offset_m
    fraction = float(np.mean(np.abs(sample @ normal + offset) <= support.inlier_m))
    if fraction < max(plan.min_plane_fraction, _KEPT_SHARE * previous.inlier_fraction):
        return None
    view, view_px, seen = view_samples
    extent = _extent(seen, view, view_px, normal, offset, previous.cam_to_support, plan,
                     workspace_mask_px)  # fmt: skip
    model = "given" if previous.model == "given" else "plane"
    return Support(model, previous.cam_to_support, normal, offset, fraction, 0.0, len(sample),
                   extent, previous.walled, kept=True)  # fmt: skip


# An earlier support is kept while the frame's sample lies on it in this share of the
# inlier share it was fitted with: sensor noise moves the share by a few points, a
# camera moved past the inlier band drops it to near 0.
_KEPT_SHARE = 0.8


def _smooth_support(height: np.ndarray, known: np.ndarray, plan: PlanConfig) -> np.ndarray:
    """A smooth support under everything: the grey opening of the height map over
    ``smooth_window_m`` (min filter, then max filter), on a 4x subsampled grid, without
    the pieces of surface that lie below the support beside them
    (:func:`_below_the_support`)."""
    step = 4
    big = np.float32(1e3)
    # What lies far below the plane (the floor beyond a table's edge) is not support.
    filled = np.where(known & (height >= -plan.extent_band_m), height, big).astype(np.float32)
    coarse = cv2.resize(filled, None, fx=1 / step, fy=1 / step, interpolation=cv2.INTER_NEAREST)
    size = max(3, int(round(plan.smooth_window_m / plan.cell_m / step))) | 1
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (size, size))
    coarse = np.where(_below_the_support(coarse, big, kernel), big, coarse).astype(np.float32)
    low = cv2.erode(coarse, kernel)
    low = np.where(low >= big, 0, low).astype(np.float32)  # nothing seen in the window
    surface = cv2.dilate(low, kernel)
    return cv2.resize(
        surface, (height.shape[1], height.shape[0]), interpolation=cv2.INTER_LINEAR
    ).astype(np.float32)


_SURFACE_STEP_M = 0.01  # neighbouring coarse cells this far apart lie on different surfaces


def _below_the_support(coarse: np.ndarray, big: np.float32, kernel: np.ndarray) -> np.ndarray:
    """Cells of the coarse height map (``big`` = nothing seen) on pieces of surface that
    lie below the support beside them: the floor, or a table's edge face, seen beyond
    the edge of a curved table (within ``extent_band_m`` of its plane). The grey opening
    takes the lowest point in its window, so such a piece would pull the smooth support
    down along the edge, and the table's own rise there would stand above it as an
    object.

    A cell more than ``_SURFACE_STEP_M`` above a neighbour is a piece's rim; the other
    seen cells form 4-connected pieces, and the largest is the support. A piece lies
    below it when most of its cells are more than that step below the highest support
    cell within ``kernel`` (the opening's window); a rim cell is tested on its own.
    """
    seen = coarse < big
    step = np.float32(_SURFACE_STEP_M)
    rim = np.zeros(coarse.shape, dtype=bool)
    for a, b in (
        (np.s_[1:, :], np.s_[:-1, :]), (np.s_[:-1, :], np.s_[1:, :]),
        (np.s_[:, 1:], np.s_[:, :-1]), (np.s_[:, :-1], np.s_[:, 1:]),
    ):  # fmt: skip
        rim[a] |= seen[b] & (coarse[a] - coarse[b] > step)
    n, labels = cv2.connectedComponents((seen & ~rim).astype(np.uint8), connectivity=4)
    if n == 1:  # no piece, only rims
        return np.zeros(coarse.shape, dtype=bool)
    count = np.bincount(labels.ravel(), minlength=n)
    count[0] = 0  # rims and unseen cells
    main = labels == int(np.argmax(count))
    near = cv2.dilate(np.where(main, coarse, -big).astype(np.float32), kernel)
    lower = seen & ~main & (coarse < near - step)
    share = np.bincount(labels[lower], minlength=n) / np.maximum(count, 1)
    below = share[labels] > 0.5
    below[rim] = lower[rim]
    return below


def settle_support(
    support: Support, grid: Grid, plan: PlanConfig, support_config: SupportConfig
) -> tuple[Support, Grid, np.ndarray, np.ndarray | None]:
    """The support's last word, on the frame's grid: ``(support, grid, background,
    taken)``.

    The smooth surface under the scene (:func:`_smooth_support`) is each cell's local
    background. Where a fitted plane (not a bin's floor: its walls prove it, and the
    table around the bin would pull the surface down near them) lies more than
    ``plan.max_deviation_m`` from that surface, by the median over the cells on it, the
    support is the surface (``model="smooth"``): the heights are taken from it, the
    background becomes 0, and ``taken`` is that surface (None on the plane).
    """
    height, known = grid.height_m, grid.known
    surface = _smooth_support(height, known, plan)
    if support.model == "plane" and not support.walled:
        # The cells that lie on the smooth surface near the plane: the seen support.
        on = known & (np.abs(height - surface) <= support_config.inlier_m)
        on &= np.abs(height) <= plan.extent_band_m

        deviation = float(np.median(np.abs(surface[on]))) if on.any() else 0.0
        model = "smooth" if deviation > plan.max_deviation_m else "plane"
        support = replace(support, model=model, deviation_m=deviation)
        if model == "smooth":
            height = np.where(known, height - surface, 0).astype(np.float32)
            return support, grid._replace(height_m=height), np.zeros_like(surface), surface
    return support, grid, surface, None
