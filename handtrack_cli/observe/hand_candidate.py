"""Depth-first hand isolation: depth-aware blobs, the hand candidate, the wrist cut (issue 15).

Skin blobs connected in 2D only merge a hand with a face it touches in the
image, and a depth-only recording has no skin at all. This module finds the
hand from depth:

1. :func:`depth_components`: connected components of the valid depth inside
   the configured range whose neighbours are joined only when their depths
   differ by less than ``jump_m`` (a hand in front of a face, a body or a
   table is its own blob even where they touch in the image). Vectorised:
   every pixel that lies more than ``jump_m`` behind one of its 8 neighbours
   is taken out, ``cv2.connectedComponents`` labels the rest, and each pixel
   taken out joins a neighbouring blob whose depth is within ``jump_m``.
2. :func:`hand_candidate`: for the nearest few blobs, the part within
   ``depth_extent_m`` of the blob's near end (the hand leads; the arm goes
   back towards the body), cut at the wrist (:func:`wrist_cut`: the width
   profile along the blob's principal axis, in metres at its depth), then
   kept when it is hand-sized at its depth (area and length in metres, and
   no disc inside it wider than a palm: ``max_palm_radius_m``). A piece too
   large for a hand (a hand touching a face at its own depth, where no depth
   jump separates them) is split where it narrows (:func:`split_at_necks`)
   and each part is judged on its own. The nearest hand-sized piece that
   does not touch the image border wins (else the nearest of the others);
   when tracking, the one nearest the previous hand centre, within
   ``track_gate_m`` (and, when no hand-sized one is there, the too large
   piece at the previous hand rather than another blob). When the caller
   allows it (``join``: the tracker, for a hand whose previous pose was
   open, ``merge_max_curl``), a part of a split that wins joins the parts
   of the split it touches that are no wider than ``merge_width_ratio``
   times it, while the union stays hand-sized (the rest of a hand the
   split cut off where it narrows: across the palm of a hand pressed to a
   face; the face is wider; a fist, whose joined palm brings a stub of
   forearm, is not joined). Parts of the same
   hand that depth jumps split off (curled fingers in front of the palm)
   rejoin it (``regrow_*``), and pixels without depth inside its silhouette
   are filled in (``fill_holes_px``).
3. The observation's working range is the candidate's depth span plus a
   margin, clipped to the configured range (so an egocentric 0.25-0.45 m or
   a desk-top 0.4-0.9 m range are both just bounds).

Arrays: depth (H, W) in millimetres (0 = no measurement), masks (H, W) bool.
The only Python loops run over a handful of blobs and over the 8 neighbour
offsets, never over pixels.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from .._reductions import column_medians, percentile

#: Holes of at most this many pixels inside a blob are sensor speckle (pixels without depth), pixels.
SPECKLE_PX = 6

#: When tracking, a piece at the previous hand too large for a hand is still followed up to this many
#: times ``max_area_m2`` (the hand overlapping a face at its own depth).
HELD_AREA = 2.0

#: Half of the 8 neighbour offsets (dy, dx); each pair of neighbours is visited once, both ways.
_FORWARD = ((0, 1), (1, -1), (1, 0), (1, 1))


def _pairs(shape: tuple[int, int], dy: int, dx: int) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
    """Slices ``(p, q)`` such that ``a[q]`` is the neighbour at (dy, dx) of each pixel of ``a[p]``."""
    h, w = shape
    p = (slice(0, h - dy), slice(max(0, -dx), w - max(0, dx)))
    q = (slice(dy, h), slice(max(0, dx), w - max(0, -dx)))
    return p, q


def depth_components(depth_mm: np.ndarray, valid: np.ndarray, jump_mm: float) -> tuple[int, np.ndarray]:
    """Depth-aware 8-connected components of ``valid`` pixels of ``depth_mm``.

    Two neighbouring pixels belong to the same component only through chains
    of neighbours whose depths differ by less than ``jump_mm``. ``depth_mm``
    (H, W) any numeric dtype, mm; ``valid`` (H, W) bool. Returns ``(n, labels
    (H, W) int32)``, label 0 = not valid, components 1 .. n - 1.
    """
    d = np.asarray(depth_mm, dtype=np.float32)
    valid = np.asarray(valid, dtype=bool)
    far = np.zeros(valid.shape, dtype=bool)  # behind a valid neighbour by more than the jump
    for dy, dx in _FORWARD:
        p, q = _pairs(d.shape, dy, dx)
        diff = d[p] - d[q]
        far[p] |= valid[q] & (diff > jump_mm)
        far[q] |= valid[p] & (diff < -jump_mm)
    core = valid & ~far
    n, labels = cv2.connectedComponents(core.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    # The pixels taken out join a neighbouring component on their own side of the jump.
    rest = valid & far
    if rest.any():
        best = np.full(d.shape, np.inf, dtype=np.float32)
        joined = np.zeros_like(labels)
        for dy, dx in _FORWARD:
            p, q = _pairs(d.shape, dy, dx)
            diff = np.abs(d[p] - d[q])
            for a, b in ((p, q), (q, p)):  # a pixel of a taken out, its neighbour in b labelled
                take = rest[a] & (labels[b] > 0) & (diff < jump_mm) & (diff < best[a])
                joined[a][take] = labels[b][take]
                best[a][take] = diff[take]
        labels = np.where(rest, joined, labels)
    return n, labels


# --------------------------------------------------------------------------------------------
# The wrist from the width profile
# --------------------------------------------------------------------------------------------

@dataclass
class WristCut:
    """Where a blob was cut: ``point_m`` (2,) in-plane camera (x, y) of the cut's centre, metres;
    ``direction`` (2,) unit vector from the cut towards the hand; ``length_m`` the blob's
    length along its axis before the cut; ``cut`` whether anything was removed."""

    point_m: np.ndarray
    direction: np.ndarray
    length_m: float
    cut: bool


def wrist_cut(xy_m: np.ndarray, z_m: np.ndarray, *, bin_m: float, max_hand_length_m: float,
              min_hand_length_m: float, wrist_ratio: float, at_border: np.ndarray | None = None
              ) -> tuple[np.ndarray, WristCut | None]:
    """Which points of a blob are the hand: the arm cut at the wrist from the width profile.

    ``xy_m`` (n, 2) in-plane camera coordinates (x, y) of the blob's points in
    metres, ``z_m`` (n,) their depths. The principal axis of ``xy_m`` orders
    the points; the width profile is the blob's width (metres) in ``bin_m``
    slices along it. The hand end is the end that does not leave the image
    (``at_border`` (n,) bool marks points on the image border: the arm leaves
    the picture, the hand seldom does) or, when both or neither do, the end
    nearer the camera (the arm goes back towards the elbow and the body); from it, the palm is the widest
    slice within ``max_hand_length_m``, and the wrist the narrowest slice
    between the palm and ``max_hand_length_m`` that is at least
    ``min_hand_length_m`` from the end and narrower than ``wrist_ratio``
    times the palm (else the cut is at ``max_hand_length_m``). A blob no
    longer than ``max_hand_length_m`` is kept whole. Returns ``(keep (n,)
    bool, WristCut or None when n < 10)``.
    """
    n = len(xy_m)
    keep = np.ones(n, dtype=bool)
    if n < 10:
        return keep, None
    x, y = np.ascontiguousarray(xy_m[:, 0]), np.ascontiguousarray(xy_m[:, 1])  # columns: fast reductions
    mean = np.array([x.mean(), y.mean()])
    x, y = x - mean[0], y - mean[1]
    centred = np.column_stack([x, y])
    sxy = float(x @ y)
    evals, evecs = np.linalg.eigh(np.array([[x @ x, sxy], [sxy, y @ y]]) / (n - 1))
    axis = evecs[:, -1]
    t = centred @ axis
    t0, t1 = float(t.min()), float(t.max())
    length = t1 - t0
    # The hand end: the end that stays inside the image, else the one whose last centimetres are nearer.
    tail = min(0.04, 0.25 * length)
    end1, end0 = t >= t1 - tail, t <= t0 + tail
    border1 = bool(at_border[end1].any()) if at_border is not None else False
    border0 = bool(at_border[end0].any()) if at_border is not None else False
    if border1 != border0:
        flip = border1
    else:
        flip = np.median(z_m[end1]) > np.median(z_m[end0])
    if flip:
        axis, t, t0, t1 = -axis, -t, -t1, -t0
    # now the hand is at t1; distance from the hand end:
    s = t1 - t
    if length <= max_hand_length_m:
        return keep, WristCut(mean + axis * (t1 - length), axis, length, False)
    nbins = int(np.ceil(min(length, 1.5 * max_hand_length_m) / bin_m)) + 1
    b = np.minimum((s / bin_m).astype(np.int64), nbins - 1)
    inside = s < nbins * bin_m
    # width of a slice = its extent across the axis (max - min of the perpendicular coordinate)
    perp = centred @ np.array([-axis[1], axis[0]])
    lo = np.full(nbins, np.inf)
    hi = np.full(nbins, -np.inf)
    np.minimum.at(lo, b[inside], perp[inside])
    np.maximum.at(hi, b[inside], perp[inside])
    width = np.where(np.isfinite(lo), hi - lo, 0.0)
    width = np.convolve(width, np.ones(3) / 3.0, mode="same")  # 3-slice smoothing against ragged edges
    centres = (np.arange(nbins) + 0.5) * bin_m
    in_hand = centres <= max_hand_length_m
    palm = int(np.argmax(np.where(in_hand, width, -1.0)))
    window = np.flatnonzero(in_hand & (np.arange(nbins) > palm) & (centres >= min_hand_length_m))
    cut_s = max_hand_length_m
    if len(window):
        k = window[np.argmin(width[window])]
        if width[k] < wrist_ratio * width[palm]:
            cut_s = float(centres[k])
    keep = s <= cut_s
    return keep, WristCut(mean + axis * (t1 - cut_s), axis, length, True)


# --------------------------------------------------------------------------------------------
# The candidate
# --------------------------------------------------------------------------------------------

@dataclass
class HandCandidate:
    """The depth-first hand candidate of one frame.

    ``mask`` (H, W) bool the hand's pixels (arm cut off), or all False;
    ``found``; ``centre_m`` (3,) per-coordinate median of its points (camera
    frame, metres) or None; ``range_m`` (near, far) the working range derived
    from it (inside the configured range); ``blob`` (H, W) bool the whole
    depth blob it came from (before the depth extent and wrist cut);
    ``wrist`` the :class:`WristCut` or None; ``area_m2``, ``length_m`` of the
    kept hand; ``blobs`` how many depth blobs were large enough to look at;
    ``reason`` why none was found ("" when one was); ``details`` one dict per
    examined piece (``label``, ``area`` m^2, ``length`` m, ``ok``, ``near`` m, ``edge``: it touches the
    image border),
    for diagnosis.
    """

    mask: np.ndarray
    found: bool
    centre_m: np.ndarray | None = None
    range_m: tuple[float, float] | None = None
    blob: np.ndarray | None = None
    wrist: WristCut | None = None
    area_m2: float = 0.0
    length_m: float = 0.0
    blobs: int = 0
    reason: str = ""
    details: list = field(default_factory=list)


def _pixel_area_m2(z_m: np.ndarray, intrinsics) -> np.ndarray:
    """Area (m^2) a pixel covers on a fronto-parallel surface at depth ``z_m``."""
    return z_m * z_m / (intrinsics.fx * intrinsics.fy)


def _groups(label: np.ndarray, n: int, ys: np.ndarray, xs: np.ndarray, z: np.ndarray, intrinsics, cfg):
    """For each label 1 .. n - 1 of points (``label`` (p,) int, pixels ``ys``, ``xs``, depths ``z`` metres)
    with enough pixels and area to be a hand: ``(selection (p,) bool, ys, xs, z of the group)``."""
    for j in range(1, n):
        sel = label == j
        if int(sel.sum()) >= 20 and float(_pixel_area_m2(z[sel], intrinsics).sum()) >= cfg.min_area_m2:
            yield sel, ys[sel], xs[sel], z[sel]


def _radius_m(ys: np.ndarray, xs: np.ndarray, z: np.ndarray, intrinsics) -> float:
    """The radius (metres, at the median depth of ``z`` metres) of the largest disc inside pixels ``ys``, ``xs``."""
    piece = np.zeros((ys.max() - ys.min() + 1, xs.max() - xs.min() + 1), dtype=bool)
    piece[ys - ys.min(), xs - xs.min()] = True
    return inscribed_radius_px(piece) * float(np.median(z)) / intrinsics.fx


def _hand_sized(ys, xs, z, pts, intrinsics, cfg) -> tuple[bool, float, float]:
    """Whether pixels ``ys``, ``xs`` at depths ``z`` (m), points ``pts`` (n, 3) m, are hand-sized: area
    and diagonal (metres) within the bounds, and no disc inside them wider than a palm (a face, a torso
    is). Returns ``(ok, area m^2, diagonal m)``."""
    a = float(_pixel_area_m2(z, intrinsics).sum())
    span = np.array([np.ptp(pts[:, 0]), np.ptp(pts[:, 1])]) if len(pts) else np.zeros(2)
    length = float(np.hypot(*span))
    ok = bool(len(z) >= 20 and cfg.min_area_m2 <= a <= cfg.max_area_m2 and length <= cfg.max_extent_m)
    if ok and cfg.max_palm_radius_m > 0:
        ok = _radius_m(ys, xs, z, intrinsics) <= cfg.max_palm_radius_m
    return ok, a, length


def _assess(ys, xs, z, label, intrinsics, cfg, shape, offset) -> dict:
    """One piece of a depth blob (pixels ``ys``, ``xs`` of the crop at ``offset`` (y0, x0) of an image of
    ``shape``, at depths ``z`` metres): cut at the wrist, measured."""
    h, w = shape
    near = percentile(z, 2.0)
    pts = intrinsics.backproject(xs, ys, z)
    ya, xa = ys + offset[0], xs + offset[1]
    border = (xa <= 1) | (ya <= 1) | (xa >= w - 2) | (ya >= h - 2)
    keep, cut = wrist_cut(pts[:, :2], z, bin_m=cfg.profile_bin_m, max_hand_length_m=cfg.max_hand_length_m,
                          min_hand_length_m=cfg.min_hand_length_m, wrist_ratio=cfg.wrist_ratio, at_border=border)
    ys, xs, z, pts = ys[keep], xs[keep], z[keep], pts[keep]
    ok, a, length = _hand_sized(ys, xs, z, pts, intrinsics, cfg)
    centre = column_medians(pts) if len(pts) else None
    edge = bool(border[keep].any())
    return dict(label=label, ys=ys, xs=xs, z=z, centre=centre, area=a, length=length, ok=ok, near=near, cut=cut,
                edge=edge)


def fill_speckle(mask: np.ndarray) -> np.ndarray:
    """``mask`` (h, w) bool with its holes of at most :data:`SPECKLE_PX` pixels filled (sensor speckle:
    pixels without depth inside a surface; a shadow line along a depth jump is longer and stays open)."""
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    n, holes, stats, _ = cv2.connectedComponentsWithStats(1 - m, connectivity=4, ltype=cv2.CV_32S)
    speck = stats[:, cv2.CC_STAT_AREA] <= SPECKLE_PX
    speck[0] = False  # (label 0 of the complement: the mask itself)
    return m.view(bool) | speck[holes]


def inscribed_radius_px(mask: np.ndarray) -> float:
    """The radius (pixels) of the largest disc inside ``mask`` (h, w) bool, speckle filled first."""
    m = fill_speckle(np.pad(mask, 1)).view(np.uint8)
    return float(cv2.distanceTransform(m, cv2.DIST_L2, 5).max())


def split_at_necks(mask: np.ndarray, radius_px: float) -> tuple[int, np.ndarray]:
    """Split a blob where it narrows: a hand and a face it touches at its own depth.

    ``mask`` (h, w) bool one blob (speckle filled first, :func:`fill_speckle`);
    ``radius_px`` pixels. A part is a maximum of the distance to the blob's
    edge that is wider than ``radius_px`` and stands out by ``radius_px``
    over the saddle that leads to a higher one (h-maxima): a palm, a face, a
    fist are parts; a palm's curled fingers, a forearm narrowing into the
    wrist are not (their saddle is nearly as wide as they are); a finger or
    the thumb touching a cheek is the neck between two parts. Every pixel
    joins the part it is reached from first when the distance transform is
    flooded (a watershed of the negated distance: the cut runs through the
    neck). Returns ``(n, labels (h, w) int32)``, labels 1 .. n - 1 inside
    ``mask``, 0 outside; n = 2 when the blob has no neck.
    """
    from skimage.morphology import h_maxima
    from skimage.segmentation import watershed

    m = fill_speckle(mask).view(np.uint8)
    dist = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    # one seed per part: the maxima of the distance that stand out by radius_px over the saddle to a higher one
    # (a palm and its curled fingers, a palm and its forearm stay one part; a palm and a face do not)
    peaks = h_maxima(dist, radius_px).astype(bool) & (dist > radius_px)
    n, seeds = cv2.connectedComponents(peaks.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    if n < 3:
        return 2, np.asarray(mask, dtype=np.int32)
    labels = watershed(-dist, seeds, mask=m.view(bool)) * np.asarray(mask, dtype=bool)
    return n, labels.astype(np.int32)


def _regrow(mask: np.ndarray, chosen: dict, d: np.ndarray, valid: np.ndarray, intrinsics, cfg) -> np.ndarray:
    """The chosen piece plus the parts of the same hand that depth jumps split off it.

    Curled fingers in front of the palm, or a finger across a row of missing
    depth, form pieces of their own too small to be a hand. Pixels join when
    their depth is within [near - ``regrow_margin_m``, far + ``regrow_margin_m``]
    of the piece, they lie on the hand's side of the wrist cut and within
    ``regrow_radius_m`` (in the image plane) of the piece's centre, and they
    connect to the piece across gaps of at most ``regrow_gap_px`` pixels. The
    parts a split at a neck took away from the piece (a face at the hand's
    depth) are not regrown into, but for their pixels within
    ``regrow_split_m`` of it.
    """
    z = chosen["z"]
    lo = 1000.0 * (percentile(z, 1.0) - cfg.regrow_margin_m)
    hi = 1000.0 * (percentile(z, 99.0) + cfg.regrow_margin_m)
    centre = chosen["centre"]
    h, w = mask.shape
    zc = float(centre[2])
    r_px = cfg.regrow_radius_m * intrinsics.fx / zc
    uc, vc = intrinsics.project(centre)
    x0, x1 = max(0, int(uc - r_px)), min(w, int(uc + r_px) + 2)
    y0, y1 = max(0, int(vc - r_px)), min(h, int(vc + r_px) + 2)
    if x0 >= x1 or y0 >= y1:
        return mask
    box = (slice(y0, y1), slice(x0, x1))
    db = d[box]
    zz = db * 0.001
    # in-plane camera coordinates of the box's pixels, metres (separable: a column and a row factor)
    px = (np.arange(x0, x1) - intrinsics.cx)[None, :] / intrinsics.fx * zz
    py = (np.arange(y0, y1) - intrinsics.cy)[:, None] / intrinsics.fy * zz
    near = valid[box] & (db >= lo) & (db <= hi) & (np.hypot(px - centre[0], py - centre[1]) <= cfg.regrow_radius_m)
    cut = chosen["cut"]
    if cut is not None and cut.cut:
        near &= ((px - cut.point_m[0]) * cut.direction[0] + (py - cut.point_m[1]) * cut.direction[1]) >= 0
    seed = mask[box]
    if "others" in chosen:
        # the parts a split took away (a face at the hand's depth) stay away, but for their pixels next to
        # the piece (curled fingers the split gave to the face they touch)
        others = np.zeros_like(mask)
        others[chosen["others"]] = True
        g = 2 * int(round(cfg.regrow_split_m * intrinsics.fx / zc)) + 1
        next_to = cv2.dilate(seed.view(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (g, g))).view(bool)
        near &= ~others[box] | next_to
    near |= seed
    g = 2 * cfg.regrow_gap_px + 1
    bridged = cv2.dilate(near.view(np.uint8), np.ones((g, g), np.uint8)) if cfg.regrow_gap_px > 0 else near.view(np.uint8)
    n, lab = cv2.connectedComponents(bridged, connectivity=8, ltype=cv2.CV_32S)
    keep = np.zeros(n, dtype=bool)
    keep[lab[seed]] = True
    keep[0] = False
    out = mask.copy()
    out[box] = keep[lab] & near
    return out


def _join_split_parts(chosen: dict, intrinsics, cfg, shape, offset) -> dict:
    """The chosen part of a split at the necks joined with the other parts of that split that touch it and
    are no wider than ``merge_width_ratio`` times it (the radius of the largest disc inside), each in turn,
    when the union, cut at the wrist again, is still hand-sized: the rest of the hand a neck cut off (a
    hand pressed to a face, split across its palm); a face is wider than any part of a hand. The caller
    asks for it only for an open hand (``hand_candidate``'s ``join``)."""
    split = chosen["split"]
    qy, qx, qz = split["pixels"]
    widest = cfg.merge_width_ratio * _radius_m(qy, qx, qz, intrinsics)
    for part in split["parts"]:
        if part is chosen:
            continue
        sy, sx, sz = part["split"]["pixels"]
        if _radius_m(sy, sx, sz, intrinsics) > widest:
            continue
        # touching: a pixel of the part within 2 pixels of the chosen one
        y0, x0 = min(qy.min(), sy.min()) - 3, min(qx.min(), sx.min()) - 3
        near = np.zeros((max(qy.max(), sy.max()) - y0 + 4, max(qx.max(), sx.max()) - x0 + 4), np.uint8)
        near[qy - y0, qx - x0] = 1
        near = cv2.dilate(near, np.ones((5, 5), np.uint8))
        if not near[sy - y0, sx - x0].any():
            continue
        ys, xs, z = np.concatenate([qy, sy]), np.concatenate([qx, sx]), np.concatenate([qz, sz])
        joined = _assess(ys, xs, z, chosen["label"], intrinsics, cfg, shape, offset)
        if not joined["ok"]:
            continue
        wy, wx = split["whole"]
        inside = np.zeros((wy.max() + 1, wx.max() + 1), bool)
        inside[ys, xs] = True
        rest = ~inside[wy, wx]
        joined["others"] = (wy[rest], wx[rest])  # what the split took away from it now (see _regrow)
        joined["split"] = dict(split, pixels=(ys, xs, z))
        chosen, qy, qx, qz = joined, ys, xs, z
    return chosen


def hand_candidate(depth_mm: np.ndarray, intrinsics, cfg, range_m: tuple[float, float],
                   previous_centre_m: np.ndarray | None = None, join: bool = False) -> HandCandidate:
    """The hand in ``depth_mm`` (H, W) mm from depth alone (see the module doc).

    ``cfg`` a :class:`~handtrack_cli.config.CandidateConfig`; ``range_m``
    (near, far) the configured working range, metres (the bound);
    ``previous_centre_m`` (3,) the previous hand centre (camera frame, metres)
    or None; ``join``: a split's chosen part may join the parts it touches
    (``merge_width_ratio``; the caller says when: an open hand tracked).
    """
    h, w = depth_mm.shape
    lo_mm, hi_mm = 1000.0 * range_m[0], 1000.0 * range_m[1]
    valid = (depth_mm >= lo_mm) & (depth_mm <= hi_mm)
    if not valid.any():
        return HandCandidate(np.zeros((h, w), dtype=bool), False, reason="no depth in the working range")
    # Everything below runs on the box of the depth in range (often a small part of the frame).
    rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
    y0, y1 = max(0, int(rows[0]) - 1), min(h, int(rows[-1]) + 2)
    x0, x1 = max(0, int(cols[0]) - 1), min(w, int(cols[-1]) + 2)
    box = (slice(y0, y1), slice(x0, x1))
    crop_k = dataclasses.replace(intrinsics, cx=intrinsics.cx - x0, cy=intrinsics.cy - y0)
    cand = _candidate(depth_mm[box].astype(np.float32), valid[box], crop_k, cfg, range_m, previous_centre_m,
                      (h, w), (y0, x0), join)
    for name in ("mask", "blob"):
        part = getattr(cand, name)
        full = np.zeros((h, w), dtype=bool)
        if part is not None:
            full[box] = part
        setattr(cand, name, full if part is not None or name == "mask" else None)
    return cand


def _candidate(d: np.ndarray, valid: np.ndarray, intrinsics, cfg, range_m, previous_centre_m, shape, offset,
               join: bool = False) -> HandCandidate:
    """:func:`hand_candidate` on a crop ``d`` (h, w) float32 mm of an image of ``shape`` at ``offset`` (y0, x0);
    ``intrinsics`` are the crop's."""
    h, w = d.shape
    none = np.zeros((h, w), dtype=bool)
    n, labels = depth_components(d, valid, 1000.0 * cfg.jump_m)
    counts = np.bincount(labels.ravel(), minlength=n)
    counts[0] = 0
    # Physical area of every blob, and its near depth (a low percentile, robust to flying pixels).
    z_all = d * 0.001
    area = np.bincount(labels.ravel(), weights=_pixel_area_m2(z_all, intrinsics).ravel(), minlength=n)
    area[0] = 0
    big = np.flatnonzero((area >= cfg.min_area_m2) & (counts >= 20))
    if len(big) == 0:
        return HandCandidate(none, False, reason="no depth blob of a hand's size in the working range")
    mean_z = np.bincount(labels.ravel(), weights=z_all.ravel(), minlength=n)[big] / counts[big]
    big = big[np.argsort(mean_z)][: cfg.max_blobs]
    prev = None if previous_centre_m is None else np.asarray(previous_centre_m, dtype=np.float64).reshape(3)

    found = []
    for k in big:  # a handful of blobs, not pixels
        ys, xs = np.nonzero(labels == k)
        z = z_all[ys, xs]
        near = percentile(z, 2.0)
        sel = z <= near + cfg.depth_extent_m
        # The part near the blob's front may fall apart (a hand touching the chest): each piece on its own.
        y0, x0 = ys.min(), xs.min()
        crop = np.zeros((ys.max() - y0 + 1, xs.max() - x0 + 1), dtype=np.float32)
        crop[ys[sel] - y0, xs[sel] - x0] = d[ys[sel], xs[sel]]
        m, pieces = depth_components(crop, crop > 0, 1000.0 * cfg.jump_m)
        piece = pieces[ys - y0, xs - x0]
        for _, py, px, pz in _groups(piece, m, ys, xs, z, intrinsics, cfg):
            assessed = _assess(py, px, pz, int(k), intrinsics, cfg, shape, offset)
            if assessed["ok"] or cfg.neck_radius_m <= 0:
                found.append(assessed)
                continue
            # Too large for a hand: a hand touching a face (or anything at its depth) is split at the neck.
            sub = np.zeros_like(crop, dtype=bool)
            sub[py - y0, px - x0] = True
            n_parts, parts = split_at_necks(sub, cfg.neck_radius_m * intrinsics.fx / float(np.median(pz)))
            if n_parts <= 2:
                found.append(assessed)
                continue
            split_parts = []  # (see _join_split_parts)
            for sel_q, qy, qx, qz in _groups(parts[py - y0, px - x0], n_parts, py, px, pz, intrinsics, cfg):
                part_q = _assess(qy, qx, qz, int(k), intrinsics, cfg, shape, offset)
                part_q["others"] = (py[~sel_q], px[~sel_q])  # what it was split from (see _regrow)
                part_q["split"] = dict(whole=(py, px), pixels=(qy, qx, qz), parts=split_parts)
                split_parts.append(part_q)
                found.append(part_q)
    details = [{k: v for k, v in f.items() if k in ("label", "area", "length", "ok", "near", "edge")} for f in found]
    good = [f for f in found if f["ok"]]
    good.sort(key=lambda f: (f["edge"], f["near"]))
    chosen = None
    if prev is not None:
        def dist(f):
            return float(np.linalg.norm(f["centre"] - prev))

        gated = [f for f in good if dist(f) <= cfg.track_gate_m]
        # else the piece at the previous hand even when it is too large (the hand merged with a face it
        # overlaps): followed rather than a jump to another hand-sized blob (the person's other hand)
        held = [f for f in found if dist(f) <= cfg.track_gate_m and f["area"] <= HELD_AREA * cfg.max_area_m2]
        if gated or held:
            chosen = min(gated or held, key=dist)
    if chosen is None:
        if not good:
            return HandCandidate(none, False, blobs=len(big), details=details,
                                 reason="no hand-sized depth blob (area or length out of bounds)")
        chosen = good[0]  # the nearest of those inside the image (a hand seldom leaves the picture; an arm does)
    if join and "split" in chosen and cfg.merge_width_ratio > 0:
        chosen = _join_split_parts(chosen, intrinsics, cfg, shape, offset)
    mask = none.copy()
    mask[chosen["ys"], chosen["xs"]] = True
    grown = _regrow(mask, chosen, d, valid, intrinsics, cfg)
    vs, us = np.nonzero(grown)
    z_grown = z_all[vs, us]
    pts = intrinsics.backproject(us, vs, z_grown)
    sized, area, _ = _hand_sized(vs, us, z_grown, pts, intrinsics, cfg)
    if sized:  # (a regrowth no longer hand-sized ran into something else, a face: then the piece stays alone)
        mask = grown
        chosen.update(z=z_grown, area=area, centre=column_medians(pts))
    if cfg.fill_holes_px > 0:
        # pixels with no depth (edge dropouts, shadows) inside the silhouette are the hand's too
        k = 2 * cfg.fill_holes_px + 1
        closed = cv2.morphologyEx(mask.view(np.uint8), cv2.MORPH_CLOSE,
                                  cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).view(bool)
        filled = mask | (closed & (d == 0))
    else:
        filled = mask
    z = chosen["z"]
    near = max(range_m[0], percentile(z, 1.0) - cfg.range_margin_m)
    far = min(range_m[1], percentile(z, 99.0) + cfg.range_margin_m)
    return HandCandidate(filled, True, chosen["centre"], (near, far), labels == chosen["label"], chosen["cut"],
                         chosen["area"], chosen["length"], len(big), details=details)
