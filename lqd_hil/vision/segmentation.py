"""Pylon segmentation: HSV colour mask, morphology, shape checks, bearing, rough range, confidence.

Pipeline per frame (see docs/vision.md):

1. colour mask in HSV at 1/downscale resolution (``cv2.resize`` INTER_AREA, ``cv2.inRange``),
   opening (specks) and a vertical closing (thin gaps such as a reflective band);
2. connected components; the ``max_candidates`` largest above ``min_area_px`` are refined on the
   full-resolution region of interest (the colour mask again, restricted to the component);
3. shape checks on the refined blob: bounding-box aspect (height / width), fill ratio (area /
   box area) and taper (wider low than high, as a cone), within the configured limits; a blob
   cut by the left or right image border on most rows (``edges_clipped``) must reach the bottom
   border too (a pylon wider than the view is closer than its base), and a side of it inside
   the image on 8 rows or more must be a cone's side (a line of the expected slope), else it is
   not the pylon (a wall at the image border);
4. outline check (``outline_check``): a straight line is fitted to each side of the blob's
   outline, row by row (deterministic RANSAC over pairs of rows, then least squares on the rows
   within tolerance). A cone's sides are a mirror-image pair of lines: the outward slopes agree,
   and with the taper check on they lie near base radius / height. Rows off either line (a
   same-colour object joined to one side, a post hiding one edge) are left out of the bearing;
   when fewer than 60 % of the rows are on both lines, or the slopes are not a mirror pair, the
   blob is reported unreliable (``Detection.unreliable``) and gives no bearing, unless the cone
   can be rebuilt from one side: a blob (failing 3 or this check) of which one side is a
   straight line of the cone's slope from the rim of its flat top down to its base, and whose
   other side lies on or outside that line's mirror image about the axis (a same-colour object
   in front of or beside the cone only adds pixels), gives the bearing of the rebuilt cone's
   axis (:func:`_cone_from_side`);
5. a component that yields no plausible blob (a pylon joined to a wall, floor or object of a
   similar colour: the joined region fails the shape checks, or its outline the check above) is
   split along the colour edges inside it (``cv2.Canny``, upper threshold ``edge_split``, on the
   smoothed BGR region of interest and on its saturation), the parts labelled with
   4-connectivity (an 8-connected edge line separates them) after one erosion (a strip of mixed
   pixels along another edge must not join them), each part grown back by two pixels within the
   colour mask; parts reaching the left, right or top border (what is left of the wall or floor)
   are dropped, the others checked as in 3-4 (the taper always) alone, in adjacent pairs and as
   clusters of three or more adjacent parts (a shading edge can cut the pylon into strips);
6. of the plausible blobs the largest wins. Its bearing is the median over image rows of the
   angular centre between the blob's left and right edge (each edge pixel undistorted through the
   camera model): for a cone standing upright in front of a level camera, the left and right
   outline are mirror images about the axis in angle, so this is the axis bearing, unbiased also
   off-centre where the pixel centroid is not; the median keeps it when part of the pylon is
   hidden. Range from the apparent height (:mod:`lqd_hil.vision.pylon_geometry`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from lqd_hil.vision.camera_model import CameraModel
from lqd_hil.vision.config import VisionConfig
from lqd_hil.vision.images import validate_frame
from lqd_hil.vision.pylon_geometry import range_from_height_px, side_slope

__all__ = ["BlobShape", "Detection", "PylonDetector", "blob_shape"]


@dataclass(frozen=True, slots=True)
class Detection:
    """Result of one frame. Floats are NaN when ``detected`` is False.

    Attributes:
        detected: a plausible pylon was found.
        bearing_rad: bearing of the pylon axis, positive LEFT of the optical axis.
        u_px, v_px: pixel centroid of the blob (distorted image coordinates).
        height_px: apparent height (rows from tip to base).
        range_m: rough range from the apparent height (horizontal, to the axis).
        confidence: 0..1 (size, shape match, border).
        touches_border: the blob reaches the image border (bearing and range less reliable).
        edges_clipped: the pylon's left or right edge is cut by the image border on most rows, so
            the bearing (the centre between the edges) is biased towards the image centre; the
            runtime then does not use it (a close pylon wider than the view).
        unreliable: (with ``detected`` False) a region of the pylon's colour and shape was seen
            but its outline is not a cone's (a same-colour object joined to or in front of part of
            it): its bearing would be biased, so none is given.
    """

    detected: bool
    bearing_rad: float = math.nan
    u_px: float = math.nan
    v_px: float = math.nan
    height_px: float = math.nan
    range_m: float = math.nan
    confidence: float = 0.0
    touches_border: bool = False
    edges_clipped: bool = False
    unreliable: bool = False

    def to_dict(self) -> dict[str, bool | float | None]:
        """JSON-ready dict; NaN becomes None."""
        out: dict[str, bool | float | None] = {}
        for key in ("detected", "bearing_rad", "u_px", "v_px", "height_px", "range_m",
                    "confidence", "touches_border", "edges_clipped", "unreliable"):
            val = getattr(self, key)
            out[key] = None if isinstance(val, float) and math.isnan(val) else val
        return out


NO_DETECTION = Detection(detected=False)
UNRELIABLE = Detection(detected=False, unreliable=True)


@dataclass(frozen=True, slots=True)
class _Blob:
    mask: NDArray[np.bool_]  # full-resolution ROI mask
    x0: int
    y0: int
    area: int
    touches: bool
    part: bool = False
    """A part split off a larger region (step 5): the taper is checked even at the border."""


@dataclass(frozen=True, slots=True)
class BlobShape:
    """Shape figures of a blob mask (rows top to bottom): ``aspect`` = box height / width,
    ``fill`` = area / box area, ``taper`` = mean width of the lower third / upper third; per
    row of the box (``row_has``: the row has blob pixels) the leftmost and rightmost column."""

    top_row: int
    height_px: int
    aspect: float
    fill: float
    taper: float
    row_has: NDArray[np.bool_]
    left: NDArray[np.intp]
    right: NDArray[np.intp]


def blob_shape(m: NDArray[np.bool_]) -> BlobShape:
    """:class:`BlobShape` of a non-empty boolean mask (the detector's shape checks, calibration)."""
    row_has: NDArray[np.bool_] = np.asarray(m.any(axis=1), np.bool_)
    rows = np.flatnonzero(row_has)
    r0, r1 = int(rows[0]), int(rows[-1])
    sub = m[r0: r1 + 1]
    has = row_has[r0: r1 + 1]
    left = np.argmax(sub, axis=1)
    right = sub.shape[1] - 1 - np.argmax(sub[:, ::-1], axis=1)
    widths = np.where(has, right - left + 1, 0)
    height = r1 - r0 + 1
    cols = np.flatnonzero(m.any(axis=0))
    box_w = int(cols[-1] - cols[0] + 1)
    third = max(height // 3, 1)
    upper = float(np.mean(widths[:third]))
    lower = float(np.mean(widths[-third:]))
    return BlobShape(r0, height, height / box_w, int(np.count_nonzero(sub)) / (height * box_w),
                     lower / max(upper, 0.5), has, left, right)


class PylonDetector:
    """Finds the pylon in BGR frames of the size of ``camera``. Stateless between frames."""

    def __init__(self, config: VisionConfig | None = None, camera: CameraModel | None = None):
        self.config = config if config is not None else VisionConfig()
        self.camera = camera if camera is not None else CameraModel.default()
        c = self.config
        if c.hue_wraps:
            self._ranges = [((0, c.sat_min, c.val_min), (c.hue_max, c.sat_max, c.val_max)),
                            ((c.hue_min, c.sat_min, c.val_min), (179, c.sat_max, c.val_max))]
        else:
            self._ranges = [((c.hue_min, c.sat_min, c.val_min), (c.hue_max, c.sat_max, c.val_max))]
        self._lo = [np.array(lo, np.uint8) for lo, _ in self._ranges]
        self._hi = [np.array(hi, np.uint8) for _, hi in self._ranges]
        k_open = c.morph_open_px
        self._k_open = (cv2.getStructuringElement(cv2.MORPH_RECT, (k_open, k_open))
                        if k_open > 1 else None)
        self._k_close = (np.ones((c.morph_close_px | 1, 1), np.uint8)
                         if c.morph_close_px > 1 else None)
        # Grows a component before it selects full-resolution pixels: two mask pixels up and down
        # give back the cone's thin tip that the opening removed.
        self._k_grow = np.ones((5, 3), np.uint8)

    def colour_mask(self, bgr: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """0/255 mask of the pylon colour (no morphology)."""
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, self._lo[0], self._hi[0])
        if len(self._lo) > 1:
            mask = cv2.bitwise_or(mask, cv2.inRange(hsv, self._lo[1], self._hi[1]))
        return np.asarray(mask, np.uint8)

    def detect(self, frame: object) -> Detection:
        """Detection of the pylon in one frame. Raises InvalidFrameError for a bad frame."""
        return self.detect_with_mask(frame)[0]

    def detect_with_mask(self, frame: object) -> tuple[Detection, NDArray[np.bool_] | None]:
        """:meth:`detect`, and the full-frame mask of the pixels the detection was measured on
        (None without a detection): for calibration and overlays."""
        cam, cfg = self.camera, self.config
        img = validate_frame(frame, (cam.width, cam.height))
        d = cfg.downscale
        small = img if d == 1 else cv2.resize(img, (cam.width // d, cam.height // d),
                                              interpolation=cv2.INTER_AREA)
        mask = self.colour_mask(np.asarray(small, np.uint8))
        if self._k_open is not None:
            mask = np.asarray(cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._k_open), np.uint8)
        if self._k_close is not None:
            mask = np.asarray(cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._k_close), np.uint8)
        n, labels_, stats_, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        labels = np.asarray(labels_, np.int32)
        stats = np.asarray(stats_, np.int32)
        if n <= 1:
            return NO_DETECTION, None
        areas = stats[1:, cv2.CC_STAT_AREA].astype(np.int64) * d * d
        order = np.argsort(-areas)
        best: tuple[int, Detection, _Blob] | None = None
        unreliable = False
        for idx in order[: cfg.max_candidates]:
            if areas[idx] < cfg.min_area_px:
                break
            if best is not None and areas[idx] < 0.7 * best[0]:
                break  # the largest plausible blob wins: this and the smaller ones cannot
            k = int(idx) + 1
            group = _stacked_group(stats, order[:64] + 1, k)
            # A cone split by a reflective band is one blob; if the group is implausible (an
            # unrelated orange object above or below), the component alone may still be.
            whole: _Blob | None = None
            found = False
            for ks in ([k], group) if len(group) > 1 else ([k],):
                blob = self._refine(img, labels, stats, ks, d)
                if blob is None:
                    continue
                whole = whole if whole is not None else blob
                for det, b in self._judge([blob]):
                    unreliable |= det.unreliable
                    if det.detected:
                        found = True
                        if best is None or b.area > best[0]:
                            best = (b.area, det, b)
            if not found and whole is not None and cfg.edge_split > 0:
                for det, b in self._judge(self._split(img, whole)):
                    unreliable |= det.unreliable
                    if det.detected and (best is None or b.area > best[0]):
                        best = (b.area, det, b)
        if best is None:
            return (UNRELIABLE if unreliable else NO_DETECTION), None
        blob = best[2]
        full = np.zeros((cam.height, cam.width), np.bool_)
        bh, bw = blob.mask.shape
        full[blob.y0: blob.y0 + bh, blob.x0: blob.x0 + bw] = blob.mask
        return best[1], full

    def _judge(self, blobs: list[_Blob]) -> list[tuple[Detection, _Blob]]:
        """The plausible (or unreliable) detections among ``blobs``, with their blobs."""
        out = []
        for blob in blobs:
            det = self._measure(blob)
            if det is not None:
                out.append((det, blob))
        return out

    def _split(self, img: NDArray[np.uint8], blob: _Blob) -> list[_Blob]:
        """Parts of ``blob`` separated by colour edges (module doc, step 5), largest first; only
        parts whose box already passes the aspect and fill limits are returned."""
        cfg = self.config
        h, w = blob.mask.shape
        roi = np.ascontiguousarray(img[blob.y0: blob.y0 + h, blob.x0: blob.x0 + w])
        # Smoothed first: a soft edge (blur, JPEG) stays, sensor noise would break the outline.
        smooth = cv2.GaussianBlur(roi, (5, 5), 1.0)
        lo, hi = cfg.edge_split / 2, cfg.edge_split
        # The saturation too: a pylon against a duller wall of its own hue differs mostly there.
        sat = np.ascontiguousarray(cv2.cvtColor(smooth, cv2.COLOR_BGR2HSV)[:, :, 1])
        edges = cv2.bitwise_or(cv2.Canny(smooth, lo, hi, L2gradient=True),
                               cv2.Canny(sat, lo, hi, L2gradient=True))
        # Eroded once more: a strip of mixed pixels along another edge (a wall's foot, the
        # horizon) must not join the parts; each part is grown back by two pixels below.
        inner = cv2.erode(cv2.bitwise_and(blob.mask.view(np.uint8), cv2.bitwise_not(edges)),
                          _CROSS)
        _, labels_, stats_, _ = cv2.connectedComponentsWithStats(inner, connectivity=4)
        labels = np.asarray(labels_, np.int32)
        stats = np.asarray(stats_, np.int32)
        full_h, full_w = img.shape[:2]
        order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1
        # Candidates: the largest parts, none at the left, right or top border (what is left of
        # the region around the pylon: a wall, the floor, not a pylon).
        cands = []
        for k in order[: 4 * cfg.max_candidates]:
            x, y, bw, bh, area = (int(v) for v in stats[k])
            if area < cfg.min_area_px:
                break
            if not (blob.x0 + x <= 0 or blob.y0 + y <= 0 or blob.x0 + x + bw >= full_w):
                cands.append(int(k))
        # Single parts, then pairs of adjacent parts (a shading edge down the middle of the
        # pylon splits it in two halves: neither half is a cone, the two together are).
        groups: list[tuple[int, ...]] = [(k,) for k in cands]
        adjacent: dict[int, set[int]] = {}
        for a, k in enumerate(cands):
            x, y, bw, bh, _ = (int(v) for v in stats[k])
            ys0, xs0 = max(y - 3, 0), max(x - 3, 0)
            near = cv2.dilate((labels[ys0: y + bh + 3, xs0: x + bw + 3] == k).astype(np.uint8),
                              _CROSS, iterations=3) > 0
            touching = set(np.unique(labels[ys0: y + bh + 3, xs0: x + bw + 3][near]).tolist())
            adjacent[k] = touching & set(cands) - {k}
            groups += [(k, j) for j in cands[a + 1:] if j in touching]
        # ... and every cluster of three or more adjacent parts (two shading edges: three strips).
        seen: set[int] = set()
        for k in cands:
            if k in seen:
                continue
            cluster, todo = {k}, [k]
            while todo:
                for j in adjacent[todo.pop()] - cluster:
                    cluster.add(j)
                    todo.append(j)
            seen |= cluster
            if len(cluster) > 2:
                groups.append(tuple(sorted(cluster)))
        parts: list[_Blob] = []
        for ks in groups:
            x = min(int(stats[k, 0]) for k in ks)
            y = min(int(stats[k, 1]) for k in ks)
            bw = max(int(stats[k, 0] + stats[k, 2]) for k in ks) - x
            bh = max(int(stats[k, 1] + stats[k, 3]) for k in ks) - y
            area = sum(int(stats[k, cv2.CC_STAT_AREA]) for k in ks)
            # The grown part may gain a pixel on every side: the limits with that margin.
            if not (cfg.aspect_min * 0.8 <= bh / bw <= cfg.aspect_max * 1.25
                    and area / (bw * bh) >= cfg.fill_min * 0.8):
                continue
            x0, y0 = max(x - 2, 0), max(y - 2, 0)
            x1, y1 = min(x + bw + 2, w), min(y + bh + 2, h)
            part = np.isin(labels[y0:y1, x0:x1], ks).astype(np.uint8)
            # Grown by two: back to the edge line (the erosion and the edge took two); two
            # halves then meet across the edge between them, and a closing fills the rest.
            grown = cv2.dilate(part, _CROSS, iterations=2) > 0
            if len(ks) > 1:
                grown = cv2.morphologyEx(grown.astype(np.uint8), cv2.MORPH_CLOSE, _CROSS,
                                         iterations=2) > 0
            sel: NDArray[np.bool_] = grown & blob.mask[y0:y1, x0:x1]
            parts.append(dataclasses.replace(
                _blob_of(sel, blob.x0 + x0, blob.y0 + y0, full_w, full_h), part=True))
        return parts

    def _refine(self, img: NDArray[np.uint8], labels: NDArray[np.int32],
                stats: NDArray[np.int32], ks: list[int], d: int) -> _Blob | None:
        """Full-resolution mask of components ``ks`` inside their (slightly grown) bounding box."""
        h, w = img.shape[:2]
        sx = min(int(stats[k, 0]) for k in ks)
        sy = min(int(stats[k, 1]) for k in ks)
        ex = max(int(stats[k, 0] + stats[k, 2]) for k in ks)
        ey = max(int(stats[k, 1] + stats[k, 3]) for k in ks)
        x0, y0 = max((sx - 1) * d, 0), max((sy - 2) * d, 0)
        x1, y1 = min((ex + 1) * d, w), min((ey + 2) * d, h)
        full = self.colour_mask(np.ascontiguousarray(img[y0:y1, x0:x1]))
        if d > 1:
            sub = labels[max(sy - 2, 0): (y1 + d - 1) // d, max(sx - 1, 0): (x1 + d - 1) // d]
            comp = np.isin(sub, ks).astype(np.uint8)
            comp = np.asarray(cv2.dilate(comp, self._k_grow), np.uint8)
            region = np.repeat(np.repeat(comp, d, axis=0), d, axis=1)[: y1 - y0, : x1 - x0] > 0
        else:
            region = np.isin(labels[y0:y1, x0:x1], ks)
        sel: NDArray[np.bool_] = (full > 0) & region
        if self._k_close is not None:  # the same gap bridging at full resolution
            kc = np.ones((self.config.morph_close_px * d | 1, 1), np.uint8)  # odd: no shift
            # Pad with empty rows first: at the ROI's edge OpenCV's default border would let the
            # closing grow the blob up to the edge, a constant 0 border would erode it.
            pad = kc.shape[0] // 2 + 1
            padded = cv2.copyMakeBorder(sel.astype(np.uint8), pad, pad, 0, 0,
                                        cv2.BORDER_CONSTANT, value=0)
            closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kc)[pad:-pad]
            sel = (closed > 0) & region
        if np.count_nonzero(sel) < self.config.min_area_px:
            return None
        return _blob_of(sel, x0, y0, w, h)

    def _measure(self, blob: _Blob) -> Detection | None:
        cfg, cam = self.config, self.camera
        shape = blob_shape(blob.mask)
        r0, height, has = shape.top_row, shape.height_px, shape.row_has
        left, right = shape.left, shape.right
        aspect, fill, taper = shape.aspect, shape.fill, shape.taper
        # Bearing: median angular centre of the row edges (outer pixel boundaries), rows whose
        # edges are both inside the image when there are enough of them.
        v_rows = (blob.y0 + r0 + np.arange(height))[has].astype(np.float64)
        ul = (blob.x0 + left[has]).astype(np.float64) - 0.5
        ur = (blob.x0 + right[has]).astype(np.float64) + 0.5
        # A cone joined to a same-colour object in front of or beside one side: rebuilt from
        # its other side (module doc, step 4) when the blob as a whole is not a cone's shape.
        rebuild = cfg.outline_check and cfg.taper_min > 0 and not blob.touches
        if not (cfg.aspect_min <= aspect <= cfg.aspect_max
                and cfg.fill_min <= fill <= cfg.fill_max
                and not (cfg.taper_min > 0 and (blob.part or not blob.touches)
                         and taper < cfg.taper_min)):
            return self._one_sided(blob, v_rows, ul, ur) if rebuild else None
        inside = (ul > 0.0) & (ur < cam.width - 1.0)
        clipped = np.count_nonzero(inside) < max(3, len(ul) // 4)
        if clipped:
            if blob.y0 + blob.mask.shape[0] < cam.height:
                return None  # a pylon wider than the view is closer than its base: cut at the bottom
            k_exp = 0.5 * cfg.pylon_base_diameter_m / cfg.pylon_height_m
            for x_edge, side_in, outward in ((ul, ul > 0.0, -1.0), (ur, ur < cam.width - 1.0, 1.0)):
                if cfg.outline_check and np.count_nonzero(side_in) >= 8 and not _cone_side(
                        v_rows[side_in], x_edge[side_in], outward,
                        k_exp if cfg.taper_min > 0 else None):
                    return None  # the edge inside the image is not a cone's (a wall's)
        if not clipped:
            v_rows, ul, ur = v_rows[inside], ul[inside], ur[inside]
            if cfg.outline_check:
                k_exp = 0.5 * cfg.pylon_base_diameter_m / cfg.pylon_height_m
                on_lines = _outline_rows(v_rows, ul, ur, k_exp if cfg.taper_min > 0 else None)
                if on_lines is None:
                    one_sided = self._one_sided(blob, v_rows, ul, ur) if rebuild else None
                    return one_sided if one_sided is not None else UNRELIABLE
                v_rows, ul, ur = v_rows[on_lines], ul[on_lines], ur[on_lines]
        pts = np.concatenate([np.column_stack([ul, v_rows]), np.column_stack([ur, v_rows])])
        b = cam.bearings(pts)
        n = len(v_rows)
        bearing = float(np.median(0.5 * (b[:n] + b[n:])))

        ys, xs = np.nonzero(blob.mask)
        u_c = float(xs.mean()) + blob.x0
        v_c = float(ys.mean()) + blob.y0
        range_m = range_from_height_px(height, bearing, cam.fy, cfg.pylon_height_m,
                                       0.5 * cfg.pylon_base_diameter_m, cfg.camera_height_m)

        # Confidence: geometric mean of size, shape and taper scores, lowered at the border.
        size_s = min(max((height - 6.0) / 24.0, 0.0), 1.0)
        fill_s = math.exp(-(((fill - 0.6) / 0.2) ** 2))
        aspect_s = math.exp(-((math.log(aspect / cfg.expected_aspect) / 0.6) ** 2))
        taper_s = 1.0 if blob.touches else min(max((taper - 1.0) / 1.0, 0.0), 1.0)
        conf = (size_s * fill_s * aspect_s * taper_s) ** 0.25 * (0.6 if blob.touches else 1.0)
        return Detection(True, bearing, u_c, v_c, float(height), float(range_m),
                         float(min(max(conf, 0.0), 1.0)), blob.touches, bool(clipped))


    def _one_sided(self, blob: _Blob, v: NDArray[np.float64], ul: NDArray[np.float64],
                   ur: NDArray[np.float64]) -> Detection | None:
        """Detection of a cone rebuilt from one side of ``blob``'s outline (:func:`_cone_from_side`),
        or None."""
        cfg, cam = self.config, self.camera
        top = cfg.pylon_top_diameter_m / cfg.pylon_base_diameter_m
        k_side = side_slope(cfg.pylon_height_m, cfg.pylon_base_diameter_m,
                            cfg.pylon_top_diameter_m)
        cone = _cone_from_side(blob.mask, blob.x0, blob.y0, v, ul, ur, k_side * cam.fx / cam.fy,
                               top)
        if cone is None:
            return None
        if np.count_nonzero(cone.both) >= 6:  # rows of the two sides near the tip: as step 7
            pts = np.concatenate([np.column_stack([ul[cone.both], v[cone.both]]),
                                  np.column_stack([ur[cone.both], v[cone.both]])])
            b = cam.bearings(pts)
            n = len(pts) // 2
            bearing = float(np.median(0.5 * (b[:n] + b[n:])))
        else:
            bearing = cam.bearing(cone.u_apex, cone.v_apex)
        height = cone.v_base - cone.v_apex + 1.0
        range_m = range_from_height_px(height, bearing, cam.fy, cfg.pylon_height_m,
                                       0.5 * cfg.pylon_base_diameter_m, cfg.camera_height_m)
        size_s = min(max((height - 6.0) / 24.0, 0.0), 1.0)
        conf = 0.8 * size_s ** 0.25 * cone.agreement
        return Detection(True, bearing, cone.u_apex, cone.v_apex + 2.0 * height / 3.0, height,
                         float(range_m), float(min(max(conf, 0.0), 1.0)), False, False)


@dataclass(frozen=True, slots=True)
class _Cone:
    """A cone rebuilt from one side of an outline: apex (frame px), base row, the share of its
    rows whose open side is on the fitted line, and the rows (of the outline) whose other side
    is on the mirrored line too."""

    u_apex: float
    v_apex: float
    v_base: float
    agreement: float
    both: NDArray[np.bool_]


def _cone_from_side(mask: NDArray[np.bool_], x0: int, y0: int, v: NDArray[np.float64],
                    ul: NDArray[np.float64], ur: NDArray[np.float64],
                    k_px: float, top: float) -> _Cone | None:
    """The upright (truncated) cone whose one side is a straight side of the outline, when the
    rest of the blob is consistent with a same-colour object in front of or beside its other side.

    ``v`` (frame rows), ``ul``/``ur`` (outer edges, frame px) per outline row of ``mask`` (placed
    at ``x0``, ``y0``); ``k_px`` the expected outward slope of a side, px of half-width per row,
    ``(R - r) / H * fx / fy`` for base radius R, top radius r, height H; ``top`` = r / R.

    For each side: the line ``x = a + b v`` (:func:`_side_line`, outward slope within [0.7, 1.4]
    ``k_px``); its longest run of rows (gaps of up to 3 rows, and longer gaps where the edge is
    outside the line: an object joined to that side) goes from the top row ``v_t`` (the rim of
    the flat top) to the base row ``v_b``. The rim's radius there is ``b (v_b - v_t) r / (R - r)``
    px, so the apex (on the axis) is ``u_a = a + b v_t -/+ that``, and the other side of the
    silhouette is the mirror line ``2 u_a - (a + b v)``. Accepted when the run is at least 24
    rows and 45 % of the blob's height, at least half its rows on the line and at most 15 %
    inside it; no more than max(12, 30 %) rows above it on the line (else the side goes on
    above: the run's top is not the rim); on 95 % of the rows ``v_t..v_b`` the blob's other
    edge on or outside the mirror line (an object in front only adds pixels; one of another
    colour removes them and is refused); the blob filling 90 % of the rebuilt silhouette, which
    is at least 20 % of the blob; nothing beyond the line's top on the open side in the 3 rows
    above it; and below the base, the open side's edge not outside the line (the run ended at
    the base, not at a joined object). Of the two sides, the one with the longer run wins.
    ``both`` marks the rows from the apex down on which the other side is on the mirror line
    too (the cone's two sides seen above the object in front)."""
    n = len(v)
    if n < 24:
        return None
    tol = 1.0 + 0.03 * float(v[-1] - v[0])
    area = float(np.count_nonzero(mask))
    rows = (v - y0).astype(np.intp)
    best: _Cone | None = None
    best_len = 0
    for x, other, out in ((ul, ur, -1.0), (ur, ul, 1.0)):
        fit = _side_line(v, x, out, k_px)
        if fit is None:
            continue
        a, b, on = fit
        line = a + b * v
        # A same-colour object joined to this side adds pixels outside the line: bridged.
        i_t, i_b = _longest_run(on, 3, out * (x - line) > 0)
        length = i_b - i_t + 1
        tall = float(v[i_b] - v[i_t] + 1)
        inside = ~on[i_t: i_b + 1] & (out * (x - line) <= 0)[i_t: i_b + 1]
        if (tall < 24 or tall < 0.45 * float(v[-1] - v[0] + 1)
                or np.count_nonzero(on[i_t: i_b + 1]) < 0.5 * length
                or np.count_nonzero(inside) > 0.15 * length):
            continue
        if length <= best_len:
            continue
        if np.count_nonzero(on[:i_t]) > max(12.0, 0.3 * length):
            continue  # the side goes on above the run: its top is not the apex
        # The side line's top is the rim of the flat top (``top`` = top / base diameter): the
        # axis lies that rim's radius inside it, top / (1 - top) of the side's run in height.
        r_top = out * b * float(v[i_b] - v[i_t]) * top / (1.0 - top)
        u_a = a + b * float(v[i_t]) - out * r_top
        mirror = 2.0 * u_a - line
        span = slice(i_t, i_b + 1)
        if np.count_nonzero(out * (other[span] - mirror[span]) <= tol) < 0.95 * length:
            continue
        lo = np.clip(np.minimum(line, mirror)[span] + 0.5 - x0, 0, mask.shape[1]).astype(np.intp)
        hi = np.clip(np.maximum(line, mirror)[span] + 0.5 - x0, 0, mask.shape[1]).astype(np.intp)
        r = rows[span]
        csum = np.zeros((len(r), mask.shape[1] + 1), np.int32)
        np.cumsum(mask[r], axis=1, dtype=np.int32, out=csum[:, 1:])
        at = np.arange(len(r))
        filled = float(np.sum(csum[at, hi] - csum[at, lo])) / max(float(np.sum(hi - lo)), 1.0)
        if filled < 0.9 or float(np.sum(hi - lo)) < 0.2 * area:
            continue
        r_t = int(rows[i_t])
        above = mask[max(r_t - 3, 0): r_t]
        cut = int(np.clip(line[i_t] + out * 1.5 + 0.5 - x0, 0, mask.shape[1]))
        if np.any(above[:, cut:] if out > 0 else above[:, :cut]):
            continue  # the run's top is not the apex: the blob goes on beyond it
        below = slice(i_b + 1, n)
        if np.any(out * (x[below] - line[below]) > tol):
            continue  # the run's bottom is not the base: something joins the open side there
        both = np.zeros(n, np.bool_)
        near = (np.abs(other[span] - mirror[span]) <= tol) & on[span]
        k = int(np.argmin(near)) if not near.all() else len(near)
        both[i_t: i_t + k] = True  # the rows from the apex down where both sides are the cone's
        best_len = length
        best = _Cone(float(u_a), float(v[i_t]), float(v[i_b]),
                     float(np.count_nonzero(on[span])) / length, both)
    return best


def _side_line(v: NDArray[np.float64], x: NDArray[np.float64], out: float,
               k_px: float) -> tuple[float, float, NDArray[np.bool_]] | None:
    """The straight cone side ``x = a + b v`` among the edge points ``x`` (px) per row ``v``:
    of the lines through two of up to 24 evenly spaced rows whose outward slope ``out b`` is in
    [0.7, 1.4] ``k_px``, the one with most rows within 1.5 px, refitted twice by least squares
    on those rows. Returns (a, b, rows on it), or None when no line has 8 rows."""
    idx = np.unique(np.linspace(0, len(v) - 1, min(len(v), 24)).round().astype(np.intp))
    i, j = np.triu_indices(len(idx), 1)
    vi, vj, xi, xj = v[idx[i]], v[idx[j]], x[idx[i]], x[idx[j]]
    b = (xj - xi) / (vj - vi)
    ok = (out * b >= 0.7 * k_px) & (out * b <= 1.4 * k_px)
    if not ok.any():
        return None
    b, a = b[ok], xi[ok] - b[ok] * vi[ok]
    counts = (np.abs(x[None, :] - (a[:, None] + b[:, None] * v[None, :])) <= 1.5).sum(axis=1)
    best = int(np.argmax(counts))
    a_f, b_f = float(a[best]), float(b[best])
    on = np.abs(x - (a_f + b_f * v)) <= 1.5
    for _ in range(2):
        if np.count_nonzero(on) < 8:
            return None
        b_f, a_f = (float(c) for c in np.polyfit(v[on], x[on], 1))
        on = np.abs(x - (a_f + b_f * v)) <= 1.5
    if not 0.7 * k_px <= out * b_f <= 1.4 * k_px:
        return None
    return a_f, b_f, on


def _longest_run(on: NDArray[np.bool_], gap: int,
                 bridge: NDArray[np.bool_]) -> tuple[int, int]:
    """First and last index of the longest run of True in ``on`` that bridges gaps of up to
    ``gap`` entries, and longer gaps made of ``bridge`` entries only ((0, -1) when there is no
    True)."""
    idx = np.flatnonzero(on)
    if len(idx) == 0:
        return 0, -1
    # entries between two consecutive True that are not bridge entries
    blocked = np.concatenate([[0], np.cumsum(~bridge & ~on)])
    cut = (np.diff(idx) > gap + 1) & (blocked[idx[1:]] - blocked[idx[:-1] + 1] > 0)
    breaks = np.flatnonzero(cut)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [len(idx) - 1]])
    j = int(np.argmax(idx[ends] - idx[starts]))
    return int(idx[starts[j]]), int(idx[ends[j]])


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def _blob_of(sel: NDArray[np.bool_], x0: int, y0: int, w: int, h: int) -> _Blob:
    """The blob of mask ``sel`` placed at (x0, y0) in a ``w`` x ``h`` frame."""
    rows = np.flatnonzero(sel.any(axis=1))
    cols = np.flatnonzero(sel.any(axis=0))
    touches = (x0 + cols[0] == 0 or x0 + cols[-1] == w - 1 or y0 + rows[0] == 0
               or y0 + rows[-1] == h - 1)
    return _Blob(sel, x0, y0, int(np.count_nonzero(sel)), bool(touches))


def _line_fit(v: NDArray[np.float64], x: NDArray[np.float64],
              tol: float) -> tuple[float, float, NDArray[np.bool_]]:
    """Robust straight line x = a + b v through the points: the line through two of up to 12
    evenly spaced rows with the most points within ``tol`` (px), refitted by least squares on
    those points. Returns (a, b, inliers)."""
    idx = np.unique(np.linspace(0, len(v) - 1, min(len(v), 12)).round().astype(np.intp))
    i, j = np.triu_indices(len(idx), 1)
    vi, vj, xi, xj = v[idx[i]], v[idx[j]], x[idx[i]], x[idx[j]]
    ok = vj != vi
    b = (xj[ok] - xi[ok]) / (vj[ok] - vi[ok])
    a = xi[ok] - b * vi[ok]
    counts = (np.abs(x[None, :] - (a[:, None] + b[:, None] * v[None, :])) <= tol).sum(axis=1)
    best = int(np.argmax(counts))
    inl = np.abs(x - (a[best] + b[best] * v)) <= tol
    if np.count_nonzero(inl) >= 2:
        b_ls, a_ls = np.polyfit(v[inl], x[inl], 1)
        inl2 = np.abs(x - (a_ls + b_ls * v)) <= tol
        if np.count_nonzero(inl2) >= np.count_nonzero(inl):
            return float(a_ls), float(b_ls), inl2
    return float(a[best]), float(b[best]), inl


def _cone_side(v: NDArray[np.float64], x: NDArray[np.float64], outward: float,
               k_exp: float | None) -> bool:
    """One side of an outline (``outward`` -1 left, +1 right) is a cone's: at least 60 % of its
    rows on one straight line whose outward slope is, with ``k_exp``, in [0.35, 2.5] k_exp
    (else merely not leaning inwards by more than 0.06)."""
    _, b, inl = _line_fit(v, x, 1.0 + 0.05 * float(np.ptp(x)))
    slope = outward * b
    if np.count_nonzero(inl) < 0.6 * len(v):
        return False
    return (0.35 * k_exp <= slope <= 2.5 * k_exp) if k_exp is not None else slope >= -0.06


def _outline_rows(v: NDArray[np.float64], ul: NDArray[np.float64], ur: NDArray[np.float64],
                  k_exp: float | None) -> NDArray[np.bool_] | None:
    """Rows whose left edge ``ul`` and right edge ``ur`` (px) both lie on the straight line
    fitted to their side, or None when the outline is not a cone's: fewer than 60 % of the rows
    on both lines, outward slopes (px of half-width per row) that differ by more than 25 %
    (+0.06), or, with ``k_exp`` (the expected slope, base radius / height), a mean slope outside
    [0.35, 2.5] k_exp. Blobs of fewer than 8 rows are not judged (all rows returned)."""
    n = len(v)
    if n < 8:
        return np.ones(n, np.bool_)
    tol = 1.0 + 0.05 * float(np.max(ur - ul))
    _, b_left, in_left = _line_fit(v, ul, tol)
    _, b_right, in_right = _line_fit(v, ur, tol)
    on = in_left & in_right
    s_left, s_right = -b_left, b_right
    if np.count_nonzero(on) < 0.6 * n:
        return None
    if abs(s_left - s_right) > 0.25 * max(abs(s_left), abs(s_right)) + 0.06:
        return None
    if k_exp is not None and not 0.35 * k_exp <= 0.5 * (s_left + s_right) <= 2.5 * k_exp:
        return None
    return on


def _stacked_group(stats: NDArray[np.int32], candidates: NDArray[np.intp], k: int) -> list[int]:
    """Component k plus the components stacked on it (a cone cut by white bands): horizontally
    inside its column range (20 % margin), separated vertically by less than 0.6 of its height."""
    group = [k]
    x0, y0, w0, h0 = (int(v) for v in stats[k, :4])
    gx0, gx1, gy0, gy1 = x0, x0 + w0, y0, y0 + h0
    changed = True
    while changed:
        changed = False
        margin = 0.2 * (gx1 - gx0) + 1
        gap_max = 0.6 * (gy1 - gy0) + 1
        for c in candidates:
            c = int(c)
            if c in group:
                continue
            x, y, w, h = (int(v) for v in stats[c, :4])
            inside = x >= gx0 - margin and x + w <= gx1 + margin
            gap = max(y - gy1, gy0 - (y + h))
            if inside and 0 <= gap <= gap_max:
                group.append(c)
                gx0, gx1 = min(gx0, x), max(gx1, x + w)
                gy0, gy1 = min(gy0, y), max(gy1, y + h)
                changed = True
    return group
