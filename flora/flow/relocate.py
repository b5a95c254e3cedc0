"""RoI relocation: find the reference boxes of a :class:`RoiSpec` in the first frame of an episode.

Each RoI is relocated on its own — objects move independently between episodes, so one global
image transform cannot carry every box. The default back end, :class:`SiftRelocator`, tries in
order, per RoI:

1. **The RoI it moves with.** An RoI attached at t = 0 to another one (``moves_with`` in the spec,
   e.g. a thin handle on a textured box) is carried by that one's transform: the larger surface
   gives the surer transform.
2. **SIFT + RANSAC.** Reference features inside the RoI's box (on the object only, when the spec
   has a reference depth) are matched to features of the new frame that lie above the table
   (Lowe's ratio test); a homography (or, with few matches, a similarity) is fitted by RANSAC and
   carries the box's corners. Small images are upscaled first, so 224x224 frames still give
   features on centimetre-sized objects. A fit below ``sift_verify_below`` (0.8) confidence must
   also agree with step 3 run independently: the template search's best match over the whole
   frame must be distinctive and put the box centre within ``verify_px`` (0.8 % of the image
   diagonal, 2.5 px at 224x224) of the fit's; otherwise the fit is dropped and the RoI goes on
   to step 3, which accepts only on its own thresholds, so an RoI on which the two methods
   disagree and the template is weak fails loudly.
3. **Masked template matching.** For objects with too little texture or too repetitive a texture
   for features, normalised cross-correlation of the (lightly blurred) reference patch, object
   pixels only, over the new frame's above-table pixels, at a few scales and turns; the best match
   must also beat the best match elsewhere by a margin (``template_min_score`` 0.8 and
   ``template_min_margin`` 0.05), or, weaker, stand out: at least ``template_distinct_score`` (0.65)
   and a margin of ``template_distinct_margin`` (0.3) over every other placement. The correlation is colour-aware: both
   images are centred on the object's mean reference colour (not on each window's own mean), so a
   window of another colour scores low even where its shading pattern is alike, and pixels off the
   table count as missing rather than as black. Turns are tried in the image plane and as turns
   on a foreshortened table (an object's yaw seen from an oblique camera).

Where the verification rule comes from (peg_insert seeds 0-19, 200-219, 100000-100019 and
box_open 100000-100019 at 224x224, against segmentation boxes): every wrong SIFT box (centre more
than 2 cm off; 12 of 174 fits, on the fixture, the box and the handle) had confidence 0.25-0.65,
while the template's best match landed within 1.5 cm of the truth on every one of those RoIs,
even where its score was too low to accept. On the 64 fits within 1 cm of the truth on those
RoIs and the peg, the two methods' box centres agree to 1.0 px at the median and 2.6 px at the
95th percentile (4.5 px at most, on the 83 px box); the wrong fits disagree by 3.2-12 px. The
radius sits at that 95th percentile: wider lets the nearest wrong fits through (3.2-3.7 px),
narrower drops more good fits (which then need the template's own score). The gate,
0.8, leaves a margin above the highest wrong fit (0.65); below it a fit may have many outliers or
too few inliers to trust the count alone. A fit the template contradicts is not overruled by the
template's say alone: the template result still needs its own score and margin.

Where the "stands out" rule comes from (peg_insert seeds 0-39 default and 0-14 of position1,
position2, object1 and object2 at 224x224, box_open and bulb_unscrew seeds 0-39 default, against
segmentation boxes): a 2D template cannot follow an object's 3D look as it yaws, so the right
match on the peg_insert fixture plateaus at 0.66-0.79 (a finer grid of turns, scales and squashes
gains at most 0.03) and 9 of 40 default episodes failed to start on it. Every template match
scoring 0.65-0.8 lay within 1.6 cm of the truth and beat the next placement by 0.30-0.52; every
match more than 2 cm off (a different peg in object2, 9-20 cm off) scored at most 0.60 with a
margin of at most 0.23.

When the spec has reference labels (per-object pixels), the RoI's labelled pixels are carried by
the same transform into the new frame (``RoiLocation.mask``), so seeding can use the object's own
pixels rather than the whole box.

Every result carries a confidence in [0, 1] and the method that produced it. When every method
falls below its threshold — or the transform is implausible, or the new box holds nothing above
the table — relocation raises :class:`RelocationError` naming the RoI and its best score rather
than return a box that may be wrong: a wrong box poisons a whole episode's flow, a loud failure
costs one episode.

The DINOv2 back end (:class:`flora.flow.dino.DinoRelocator`) shares :func:`fit_box`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from flora.flow.roi import Box, RoiSpec


class RelocationError(RuntimeError):
    """An RoI could not be relocated with enough confidence; ``roi`` and ``score`` say which and how badly."""

    def __init__(self, roi: str, score: float, reason: str, threshold: float | None = None) -> None:
        self.roi = roi
        self.score = float(score)
        self.reason = reason
        need = f" (threshold {threshold:.2f})" if threshold is not None else ""
        super().__init__(f"relocation of RoI {roi!r} failed: score {self.score:.2f}{need}: {reason}")


@dataclass(frozen=True)
class RelocationConfig:
    """Acceptance rules and matching parameters of the relocation back ends."""

    min_confidence: float = 0.25  # feature relocation below this confidence does not count
    min_inliers: int = 6  # fewest RANSAC-consistent matches that count as found
    ratio: float = 0.8  # Lowe's ratio test: best match at most this fraction of the second best
    ransac_px: float = 0.015  # RANSAC reprojection threshold, as a fraction of the image diagonal
    max_scale_change: float = 2.0  # a box may grow or shrink at most this much (per side)
    max_aspect_change: float = 1.6  # ... and its aspect ratio change at most this much
    homography_min_matches: int = 10  # below this many matches fit a similarity (4 DoF) instead
    saturation_inliers: int = 20  # inliers needed for full confidence from the count alone
    sift_min_side: int = 448  # upscale frames whose short side is below this before SIFT
    sift_contrast_threshold: float = 0.02  # OpenCV's 0.04 drops features on small, dim objects
    template_fallback: bool = True  # try masked template matching when features fail
    template_min_score: float = 0.8  # normalised cross-correlation a template match needs
    template_min_margin: float = 0.05  # ... and by how much it must beat the best match elsewhere
    # A weaker match still counts when it stands out: at least this score and this margin over every
    # other placement (the module docstring says where both come from).
    template_distinct_score: float = 0.65
    template_distinct_margin: float = 0.3
    template_scales: tuple[float, ...] = (0.8, 0.9, 1.0, 1.12, 1.25)
    # In-plane turns tried, degrees: every 7.5 degrees up to a quarter turn either way (an object's
    # yaw differs between episodes; a coarser grid leaves the correlation well below its peak).
    template_angles: tuple[float, ...] = tuple(7.5 * k for k in range(-6, 7))
    # Foreshortening of the table seen obliquely, as the ratio of its image height to its width:
    # each turn is also tried as D R D^-1 with D = diag(1, squash), i.e. a yaw on the table rather
    # than in the image. 1.0 alone: image-plane turns only.
    template_turn_squash: tuple[float, ...] = (1.0, 0.8)
    # Blur (sigma, pixels) before template matching: texture that turns with the object (a peg's
    # yaw) matters less than its shape and colour.
    template_blur: float = 1.0
    min_foreground_pixels: int = 8  # a relocated box must hold this many above-table pixels
    # A SIFT fit below this confidence is accepted only when the template search, run on its own
    # over the whole frame, puts its best match's box centre within ``verify_px`` of the fit's;
    # else the RoI falls through to the template path. 0 disables the check. See the module
    # docstring for where 0.8 and 0.008 come from.
    sift_verify_below: float = 0.8
    verify_px: float = 0.008  # the agreement radius, as a fraction of the image diagonal (2.5 px at 224x224)


@dataclass(frozen=True)
class RoiLocation:
    """One relocated RoI: its box in the new frame and how sure the back end is."""

    name: str
    box: Box
    confidence: float
    method: str  # "sift", "moves_with:<roi>", "template", "dinov2"
    transform: np.ndarray | None  # 3x3, reference pixels -> new-frame pixels (None: not known)
    inliers: int = 0
    matches: int = 0
    # (H, W) bool: the object's pixels in the new frame, when the back end knows them (the spec's
    # reference labels carried by ``transform``); keypoints are seeded on them.
    mask: np.ndarray | None = None


@runtime_checkable
class Relocator(Protocol):
    """Finds every RoI of a spec in a new colour frame."""

    def relocate(self, spec: RoiSpec, rgb: np.ndarray, valid: np.ndarray | None = None) -> dict[str, RoiLocation]:
        """Boxes of every RoI in ``rgb`` (H, W, 3 uint8), in spec order; raises RelocationError.

        ``valid`` (H, W bool), when given, marks the pixels an RoI can be on in the new frame
        (above the table, with depth): features elsewhere are ignored.
        """
        ...


def confidence(inliers: int, matches: int, config: RelocationConfig) -> float:
    """Feature confidence in [0, 1]: the RANSAC inlier fraction, scaled down while the inlier count
    is small (a handful of matches fits almost any transform by chance)."""
    if matches <= 0:
        return 0.0
    return float(inliers / matches * min(1.0, inliers / config.saturation_inliers))


def fit_box(
    name: str,
    box: Box,
    src: np.ndarray,
    dst: np.ndarray,
    image_size: tuple[int, int],
    config: RelocationConfig,
    method: str = "sift",
) -> RoiLocation:
    """Fit the reference→new transform to matched points ``src``/``dst`` (N, 2) and carry ``box``;
    raises RelocationError when the fit is not good enough."""
    n = len(src)
    if n < config.min_inliers:
        raise RelocationError(name, 0.0, f"{n} feature matches (need {config.min_inliers})", config.min_confidence)
    threshold = config.ransac_px * float(np.hypot(*image_size))
    src32, dst32 = src.astype(np.float32), dst.astype(np.float32)
    if n >= config.homography_min_matches:
        transform, mask = cv2.findHomography(src32, dst32, cv2.RANSAC, threshold, maxIters=2000, confidence=0.995)
    else:
        affine, mask = cv2.estimateAffinePartial2D(src32, dst32, method=cv2.RANSAC, ransacReprojThreshold=threshold)
        transform = None if affine is None else np.vstack([affine, [0.0, 0.0, 1.0]])
    if transform is None or mask is None:
        raise RelocationError(name, 0.0, f"no consistent transform among {n} matches", config.min_confidence)
    inliers = int(mask.sum())
    score = confidence(inliers, n, config)
    if inliers < config.min_inliers or score < config.min_confidence:
        raise RelocationError(
            name, score, f"{inliers} consistent matches of {n} (need {config.min_inliers})", config.min_confidence
        )
    new = carry_box(name, box, transform, image_size, config, score)
    return RoiLocation(name, new, score, method, transform, inliers, n)


def carry_box(
    name: str, box: Box, transform: np.ndarray, image_size: tuple[int, int], config: RelocationConfig, score: float
) -> Box:
    """The bounding box of ``box``'s corners carried by ``transform``, or RelocationError when the
    transform folds the box, changes its size implausibly or moves it out of the image."""
    corners = cv2.perspectiveTransform(box.corners()[None].astype(np.float64), transform)[0]
    if not np.isfinite(corners).all() or not _convex(corners):
        raise RelocationError(name, score, "the fitted transform folds the box (degenerate)", config.min_confidence)
    new = Box.from_points(corners)
    aspect = (new.w / new.h) / (box.w / box.h)
    if not (1.0 / config.max_aspect_change <= aspect <= config.max_aspect_change):
        raise RelocationError(
            name, score, f"the box's aspect ratio would change by {aspect:.2f}x", config.min_confidence
        )
    for side, old_side in ((new.w, box.w), (new.h, box.h)):
        ratio = side / old_side
        if not (1.0 / config.max_scale_change <= ratio <= config.max_scale_change):
            raise RelocationError(
                name,
                score,
                f"the box would change size by {ratio:.2f}x "
                f"(allowed 1/{config.max_scale_change:g}..{config.max_scale_change:g})",
                config.min_confidence,
            )
    clipped = new.clipped(*image_size)
    if clipped is None:
        raise RelocationError(
            name, score, f"the relocated box {new.as_list()} lies outside the image", config.min_confidence
        )
    return clipped


def _convex(corners: np.ndarray) -> bool:
    """Whether four corners in order form a convex, consistently oriented quadrilateral."""
    edges = np.roll(corners, -1, axis=0) - corners
    nxt = np.roll(edges, -1, axis=0)
    cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
    return bool(np.all(cross > 0) or np.all(cross < 0))


def with_masks(spec: RoiSpec, found: dict[str, RoiLocation], image_size: tuple[int, int]) -> dict[str, RoiLocation]:
    """Attach to each location the spec's reference pixels of its RoI carried into the new frame."""
    if spec.reference_labels is None:
        return found
    out = {}
    for name, loc in found.items():
        ref = spec.reference_mask(name)
        if loc.transform is None or ref is None or not ref.any():
            out[name] = loc
            continue
        warped = cv2.warpPerspective(ref.astype(np.uint8), loc.transform, image_size, flags=cv2.INTER_NEAREST)
        out[name] = dataclasses.replace(loc, mask=warped.astype(bool))
    return out


def check_foreground(name: str, box: Box, valid: np.ndarray | None, config: RelocationConfig, score: float) -> None:
    """Raise when a relocated box holds (almost) no above-table pixels: the object is not there."""
    if valid is None:
        return
    h, w = valid.shape
    b = box.clipped(w, h)
    count = 0 if b is None else int(valid[int(b.y) : math.ceil(b.y + b.h), int(b.x) : math.ceil(b.x + b.w)].sum())
    if count < config.min_foreground_pixels:
        raise RelocationError(
            name,
            score,
            f"the relocated box {box.as_list()} holds {count} pixels above the table "
            f"(need {config.min_foreground_pixels})",
            config.min_confidence,
        )


class SiftRelocator:
    """The default relocation back end: SIFT + RANSAC, then ``moves_with``, then template matching.

    Reference features are computed once per spec and cached, so relocating many episodes of one
    task costs one SIFT pass over each new frame.
    """

    def __init__(self, config: RelocationConfig | None = None) -> None:
        self.config = config or RelocationConfig()
        self._sift = cv2.SIFT_create(contrastThreshold=self.config.sift_contrast_threshold)
        self._matcher = cv2.BFMatcher(cv2.NORM_L2)
        self._cache: tuple[RoiSpec, dict[str, tuple[np.ndarray, np.ndarray]], np.ndarray | None] | None = None

    # --- features --------------------------------------------------------------------------------
    def _upscale(self, shape: tuple[int, ...]) -> int:
        return max(1, math.ceil(self.config.sift_min_side / min(shape[:2])))

    def _features(self, rgb: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        m = None if mask is None else mask.astype(np.uint8) * 255
        f = self._upscale(gray.shape)
        if f > 1:
            gray = cv2.resize(gray, None, fx=f, fy=f, interpolation=cv2.INTER_CUBIC)
            if m is not None:
                m = cv2.resize(m, None, fx=f, fy=f, interpolation=cv2.INTER_NEAREST)
        keypoints, desc = self._sift.detectAndCompute(gray, m)
        if desc is None or not keypoints:
            return np.zeros((0, 2)), np.zeros((0, 128), dtype=np.float32)
        # Back to original pixel coordinates (pixel centres at integers in both).
        uv = (np.array([k.pt for k in keypoints], dtype=np.float64) + 0.5) / f - 0.5
        return uv, desc

    def _reference(self, spec: RoiSpec) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], np.ndarray | None]:
        if self._cache is not None and self._cache[0] is spec:
            return self._cache[1], self._cache[2]
        foreground = spec.reference_foreground()
        mask = None
        if foreground is not None:
            # Grow the object mask a little: features on an object's outline are the useful ones.
            mask = cv2.dilate(foreground.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        uv, desc = self._features(spec.reference_image, mask)
        per_roi = {}
        for name in spec.names:
            # Every feature inside the box, including those a smaller box inside it owns: at t=0
            # the whole box moves as one, and more features make RANSAC surer.
            inside = spec.boxes[name].contains(uv) if len(uv) else np.zeros(0, dtype=bool)
            per_roi[name] = (uv[inside], desc[inside])
        self._cache = (spec, per_roi, foreground)
        return per_roi, foreground

    def _by_features(
        self,
        name: str,
        spec: RoiSpec,
        ref: tuple[np.ndarray, np.ndarray],
        uv: np.ndarray,
        desc: np.ndarray,
        size: tuple[int, int],
    ) -> RoiLocation:
        ref_uv, ref_desc = ref
        if len(ref_desc) < 2 or len(desc) < 2:
            raise RelocationError(
                name, 0.0, f"{len(ref_desc)} reference and {len(desc)} frame features", self.config.min_confidence
            )
        pairs = self._matcher.knnMatch(ref_desc, desc, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < self.config.ratio * p[1].distance]
        src = np.array([ref_uv[m.queryIdx] for m in good]).reshape(-1, 2)
        dst = np.array([uv[m.trainIdx] for m in good]).reshape(-1, 2)
        return fit_box(name, spec.boxes[name], src, dst, size, self.config)

    # --- templates -------------------------------------------------------------------------------
    def _template_match(
        self, name: str, spec: RoiSpec, foreground: np.ndarray | None, rgb: np.ndarray, valid: np.ndarray | None
    ) -> tuple[float, float, np.ndarray | None]:
        """The best placement of the RoI's masked template over the frame, whatever its score:
        (score, margin over the best match elsewhere, reference -> frame transform or None)."""
        cfg = self.config
        w, h = spec.image_size
        box = spec.boxes[name].clipped(w, h)
        x0, y0 = int(box.x), int(box.y)
        x1, y1 = math.ceil(box.x + box.w), math.ceil(box.y + box.h)
        blur = self.config.template_blur
        ref_image = spec.reference_image.astype(np.float32)
        if blur > 0:
            ref_image = cv2.GaussianBlur(ref_image, (0, 0), blur)
        patch = ref_image[y0:y1, x0:x1]
        pmask = np.ones(patch.shape[:2], dtype=np.float32)
        if foreground is not None and foreground[y0:y1, x0:x1].sum() >= cfg.min_foreground_pixels:
            pmask = foreground[y0:y1, x0:x1].astype(np.float32)
        # Colour-aware correlation: centre both images on the object's mean reference colour and
        # correlate without re-centring each window (TM_CCORR_NORMED). Per-window centring
        # (TM_CCOEFF_NORMED) discards colour, leaving only the shading and texture of a low-texture
        # object, which its yaw changes; here a window of another colour is penalised by its
        # offset from the object's colour, and one of the right colour by its difference in
        # shading, while a uniform window of the object's colour is no better than a mismatch.
        mean_colour = (patch * pmask[..., None]).sum(axis=(0, 1)) / max(float(pmask.sum()), 1.0)
        patch = patch - mean_colour
        frame = rgb.astype(np.float32)
        if blur > 0:
            frame = cv2.GaussianBlur(frame, (0, 0), blur)
        frame = frame - mean_colour
        if valid is not None:
            # The table is blanked out: the match is on objects only, wherever they now stand. A
            # blanked pixel (zero after centring) adds nothing to either side of the correlation:
            # it counts as missing, and a window mostly off the objects cannot score high.
            frame = frame * valid[..., None]
        best = (-1.0, 0.0, None, None)  # score, margin, (u, v), patch -> template affine
        ph, pw = patch.shape[:2]
        centre = np.array([(pw - 1) / 2.0, (ph - 1) / 2.0])
        corners = np.array([[0, 0, 1], [pw - 1, 0, 1], [pw - 1, ph - 1, 1], [0, ph - 1, 1]], float)
        for s in cfg.template_scales:
            for squash in cfg.template_turn_squash:
                for angle in cfg.template_angles:
                    if squash != 1.0 and angle == 0.0:
                        continue  # the same template as the image-plane turn by 0
                    # Patch -> template canvas: turn (on the foreshortened table: D R D^-1) and
                    # scale about the patch centre, then shift so the warped patch's bounding box
                    # starts at (0, 0).
                    d = np.diag([1.0, squash])
                    linear = d @ cv2.getRotationMatrix2D((0.0, 0.0), angle, s)[:, :2] @ np.linalg.inv(d)
                    affine = np.hstack([linear, (centre - linear @ centre)[:, None]])
                    mapped = corners @ affine.T
                    affine[:, 2] -= mapped.min(axis=0)
                    tw, th = (np.ceil(mapped.max(axis=0) - mapped.min(axis=0)).astype(int) + 1).tolist()
                    if tw >= frame.shape[1] or th >= frame.shape[0] or min(tw, th) < 2:
                        continue
                    t = cv2.warpAffine(patch, affine, (tw, th), flags=cv2.INTER_LINEAR)
                    tm = cv2.warpAffine(pmask, affine, (tw, th), flags=cv2.INTER_NEAREST)
                    if tm.sum() < cfg.min_foreground_pixels:
                        continue
                    score_map = cv2.matchTemplate(
                        frame, t, cv2.TM_CCORR_NORMED, mask=np.repeat(tm[..., None], 3, axis=2)
                    )
                    score_map[~np.isfinite(score_map)] = -1.0
                    _, peak, _, loc = cv2.minMaxLoc(score_map)
                    if peak <= best[0]:
                        continue
                    # Distinctiveness: the best score more than a template size away from the peak
                    # (nearer is the flank of the same peak).
                    rest = score_map.copy()
                    rest[max(0, loc[1] - th) : loc[1] + th + 1, max(0, loc[0] - tw) : loc[0] + tw + 1] = -1.0
                    margin = peak - float(rest.max()) if rest.size else peak
                    best = (float(peak), float(margin), loc, affine)
        score, margin, loc, affine = best
        if loc is None:
            return score, margin, None
        # Reference pixels -> frame: into the patch, through the template affine, to the match.
        transform = (
            np.array([[1.0, 0.0, loc[0]], [0.0, 1.0, loc[1]], [0.0, 0.0, 1.0]])
            @ np.vstack([affine, [0.0, 0.0, 1.0]])
            @ np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        )
        return score, margin, transform

    def _accept_template(
        self, name: str, spec: RoiSpec, rgb: np.ndarray, match: tuple[float, float, np.ndarray | None]
    ) -> RoiLocation:
        """The template match as a location, or RelocationError when it is too weak or not distinctive."""
        cfg = self.config
        score, margin, transform = match
        if transform is None:
            raise RelocationError(name, 0.0, "template matching found nothing", cfg.template_min_score)
        strong = score >= cfg.template_min_score and margin >= cfg.template_min_margin
        distinct = score >= cfg.template_distinct_score and margin >= cfg.template_distinct_margin
        if not (strong or distinct):
            raise RelocationError(
                name,
                max(score, 0.0),
                f"best template match {score:.2f} beats the next by {margin:.2f} (need "
                f"{cfg.template_min_score:.2f} and {cfg.template_min_margin:.2f}, or "
                f"{cfg.template_distinct_score:.2f} and {cfg.template_distinct_margin:.2f})",
                cfg.template_min_score,
            )
        new = carry_box(name, spec.boxes[name], transform, (rgb.shape[1], rgb.shape[0]), cfg, score)
        return RoiLocation(name, new, float(np.clip(score, 0.0, 1.0)), "template", transform)

    def _verify(
        self, loc: RoiLocation, spec: RoiSpec, match: tuple[float, float, np.ndarray | None], size: tuple[int, int]
    ) -> None:
        """Raise unless the template search's best match (found independently of ``loc``) agrees
        with the SIFT fit ``loc``: distinctive, and its box centre within ``verify_px`` of the fit's."""
        cfg = self.config
        radius = cfg.verify_px * float(np.hypot(*size))
        need = f"a SIFT fit below confidence {cfg.sift_verify_below:.2f} must agree with the template match"
        score, margin, transform = match
        if transform is None or margin < cfg.template_min_margin:
            raise RelocationError(
                loc.name,
                loc.confidence,
                f"{need}, but that found no distinctive match (margin {margin:.2f})",
                cfg.sift_verify_below,
            )
        centre = cv2.perspectiveTransform(spec.boxes[loc.name].center()[None, None].astype(np.float64), transform)
        dist = float(np.linalg.norm(centre[0, 0] - loc.box.center()))
        if not dist <= radius:
            raise RelocationError(
                loc.name,
                loc.confidence,
                f"{need}, but its best match ({score:.2f}) is {dist:.1f} px away (allowed {radius:.1f})",
                cfg.sift_verify_below,
            )

    # --- the cascade -----------------------------------------------------------------------------
    def relocate(self, spec: RoiSpec, rgb: np.ndarray, valid: np.ndarray | None = None) -> dict[str, RoiLocation]:
        rgb = check_rgb(rgb)
        if valid is not None and valid.shape != rgb.shape[:2]:
            raise ValueError(f"valid mask is {valid.shape} but the frame is {rgb.shape[:2]}")
        cfg = self.config
        size = (rgb.shape[1], rgb.shape[0])
        reference, foreground = self._reference(spec)
        uv, desc = self._features(rgb, valid)
        found: dict[str, RoiLocation] = {}
        failures: dict[str, RelocationError] = {}
        # Parents first: an attached RoI is carried by its parent's transform when it can be — the
        # parent is the larger, better-featured surface, so its transform is the surer one. Each
        # RoI runs the whole cascade before the next, so a parent found by its template carries
        # its children too.
        order = sorted(spec.names, key=lambda n: n in spec.moves_with)
        for name in order:
            attempts: list[RelocationError] = []
            match: tuple[float, float, np.ndarray | None] | None = None  # the template search, run at most once

            parent = spec.moves_with.get(name)
            if parent in found:
                try:
                    p = found[parent]
                    box = carry_box(name, spec.boxes[name], p.transform, size, cfg, p.confidence)
                    check_foreground(name, box, valid, cfg, p.confidence)
                    found[name] = RoiLocation(name, box, p.confidence, f"moves_with:{parent}", p.transform)
                    continue
                except RelocationError as exc:
                    attempts.append(exc)
            try:
                loc = self._by_features(name, spec, reference[name], uv, desc, size)
                check_foreground(name, loc.box, valid, cfg, loc.confidence)
                if loc.confidence < cfg.sift_verify_below:
                    match = self._template_match(name, spec, foreground, rgb, valid)
                    self._verify(loc, spec, match, size)
                found[name] = loc
                continue
            except RelocationError as exc:
                attempts.append(exc)
            if cfg.template_fallback:
                try:
                    if match is None:
                        match = self._template_match(name, spec, foreground, rgb, valid)
                    loc = self._accept_template(name, spec, rgb, match)
                    check_foreground(name, loc.box, valid, cfg, loc.confidence)
                    found[name] = loc
                    continue
                except RelocationError as exc:
                    attempts.append(exc)
            # Report the strongest attempt (the latest among equals): it says how close this RoI came.
            failures[name] = max(reversed(attempts), key=lambda e: e.score)
        if failures:
            worst = min(failures.values(), key=lambda e: e.score)
            if len(failures) > 1:
                others = ", ".join(f"{n} ({e.score:.2f})" for n, e in failures.items() if e is not worst)
                raise RelocationError(worst.roi, worst.score, f"{worst.reason}; also failed: {others}")
            raise worst
        return with_masks(spec, {name: found[name] for name in spec.names}, size)


def check_rgb(rgb: np.ndarray) -> np.ndarray:
    """The frame as a contiguous (H, W, 3) uint8 array, or ValueError saying what is wrong."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"colour frame must be (H, W, 3); got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"colour frame must be uint8; got {rgb.dtype}")
    return np.ascontiguousarray(rgb)
