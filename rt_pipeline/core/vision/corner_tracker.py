"""Corner tracker: one image corner, found near a seed pixel and followed by pyramidal KLT (footage without the marker).

Datasheet
---------
Purpose
    The workstation's tracker for a target that is not the project's fiducial (``tracker.mode = "corner"``): a
    corner of the user's own target (a checkerboard corner, the corner of a box or a printed square). It gives the
    same ``TrackResult`` as `MarkerTracker.update`, so the workstation, replay and the estimators need nothing else.

Interface
    ``CornerTracker(config, K_c, dist=None)`` is built once; ``update(image, t_ns) -> TrackResult`` once per frame
    (grey uint8 H x W, or BGR/BGRA of that size), in the order of the frames. ``normalise(u, v)``: normalised
    coordinates through Kc and the distortion (cv2.undistortPoints, Eq. 2-13 inverted). ``reset()``: forget the
    track and the target's appearance (the next frame searches around the seed again). Counters: ``frames``,
    ``tracked``, ``acquired``, ``lost``, ``bad_frames``, ``missing`` (``counters``); ``strength_dn_px``, the
    corner strength of the last measured pixel.

Acquisition (from the first frame, and after a reset, until a corner is found)
    In the square of side ``seed_window_px`` centred on ``seed_px`` (clipped so that the KLT window fits in the
    image), cv2.goodFeaturesToTrack (Shi-Tomasi) proposes up to ``detect_candidates`` corners, strongest first.
    A corner's strength is s = sqrt(lambda_min / 4) in DN/px, lambda_min the smaller eigenvalue of the
    structure tensor sum over a ``block_px`` x ``block_px`` block of (Ix, Iy)^T (Ix, Iy) with 3x3 Sobel
    derivatives (cv2.cornerMinEigenVal): the root-mean-square grey-level slope across the weaker direction
    (a uniform slope g DN/px in both u and v gives s = g; an ideal step corner of contrast C blurred by 1 px
    gives about 0.15 C). The candidates with s >= ``min_strength_dn_px`` are tried strongest first, except that
    those within ``TIE_SHARE`` (80 %) of the strongest's s count as as strong and are tried nearest the
    window's centre first (the seed: a target with several like corners is taken at the one the seed points
    at). A candidate is refined by cv2.cornerSubPix, which must converge within its window and inside the
    image. It is tried with the half windows h = ``subpix_half_px``, ``subpix_half_px`` // 2 + 1 and 2, largest
    first (window 2 h + 1), and the first that converges is kept for the track (cornerSubPix gives its start
    point back, exactly, when its iteration leaves the window: that counts as not converged, and a candidate on
    which none converges is passed over). The first candidate that passes is the target, quality ACQUIRED
    (``appearance`` NaN: nothing to match yet). No such corner: LOST, and the next frame searches the seed's
    window again.

Tracking (every following frame)
    1. Prediction: the last pixel plus the image velocity times the frame interval (constant velocity, with the
       velocity from the last two measured frames less than 0.5 s apart).
    2. KLT: cv2.calcOpticalFlowPyrLK (translation model of Eqs. 2-19/2-20, ``window_px`` square window,
       ``pyramid_levels`` levels, ``klt_iterations`` / ``klt_epsilon_px``) from the previous frame to this one,
       on a crop around the prediction, started from it; then backwards from this frame to the previous one.
       The forward-backward error |p - KLT_back(KLT_fwd(p))| must be at most ``fb_threshold_px``.
    3. Re-anchoring (``refine``): cv2.cornerSubPix at the KLT pixel, with the window kept at the acquisition,
       which must converge and move it by at most ``max_anchor_shift_px``. On a true corner (a saddle or an L)
       this pins the track to the corner itself, so the error does not accumulate from frame to frame; KLT
       alone (``refine = False``) follows any texture but its error is a random walk.
    4. Checks: the pixel inside the image by half the KLT window plus ``border_margin_px``; strength s at least
       ``min_strength_dn_px``; the normalised cross-correlation (NCC) of the ``window_px`` square patch around
       the pixel with the patch around the last measured pixel of the previous measured frame (both sampled
       sub-pixel by cv2.getRectSubPix) at least ``match_threshold``. Quality TRACKED; ``appearance`` is that
       NCC and ``fb_error_px`` the forward-backward error.

Loss and re-detection
    A failed step of the tracking (KLT status, forward-backward error, re-anchoring, border, strength or NCC)
    ends the track, and the same frame is searched again: the square of side ``seed_window_px`` around the
    prediction (the last pixel plus the last velocity times the time since, that time cut to
    ``redetect_horizon_s``) is searched as in the acquisition, and a candidate is taken only if its patch
    matches the last tracked patch (NCC >= ``match_threshold``, given as ``appearance``), so that another corner
    of the scene is not taken for the target. Found: ACQUIRED (with the failed step in ``reason``); not found:
    LOST, and every following frame searches the same way until the target is back. A target that reappears
    outside that window, or changed in appearance while it was hidden, is not taken again (``reset()`` starts
    from the seed).

Frames
    Never raises on frame content: no frame gives NO_FRAME, one of the wrong size or type (or one an OpenCV call
    rejects) BAD_FRAME, a blank frame (grey-level spread below ``min_frame_contrast_dn``) LOST. ``pixel`` and
    ``normalised`` are NaN unless ``quality >= 0``; ``x_corner_score`` is NaN and ``scale`` 1 (the corner has
    no model size).

Accuracy and cost (``tests/core/vision/test_corner_tracker.py``)
    A checkerboard corner of 150 DN contrast on a textured card over a textured table, blurred by 1 px, moved and
    turned along a sub-pixel path at up to about 3.5 px and 0.5 deg a frame, with 2 DN of Gaussian noise
    (640 x 480): 0.045 px RMS and 0.12 px at most over six seeds of 300 frames, mean error below 0.005 px,
    where the marker tracker reports LOST on every frame of the same footage. With ``refine = False`` the RMS
    is 0.02 to 0.08 px and the mean error wanders by up to 0.07 px. The re-anchoring's noise falls as its window
    grows (``subpix_half_px`` 3, 5, 8: 0.067, 0.045, 0.035 px RMS); a corner with other structure inside that
    window is refined on a smaller one. The emulated camera's marker at 0.8 m, seeded a pixel off its centre:
    its X-corner (radius 5 x 7 px, refined on the 7 px window) followed at 0.05 px RMS; in a lockstep run of
    exp2_set2 the workstation's tracking error is 0.23 px RMS in corner mode, 0.015 px with the marker tracker.
    About 1 ms a frame tracked or searched, on one core. Memory: two frame-sized buffers and two patches,
    allocated at construction; a frame allocates only its crops and small arrays.

Pure: numpy + cv2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt_pipeline.core.vision.tracker import FrameTracker, TrackQuality, TrackResult

_NAN2 = (math.nan, math.nan)
#: candidates at least this share of the strongest one's strength count as as strong (nearest the centre first)
TIE_SHARE = 0.8


@dataclass(frozen=True)
class CornerTrackerConfig:
    """Corner tracker settings (pixels unless named otherwise; see the module's datasheet for each step)."""

    width_px: int = 640
    height_px: int = 480
    seed_px: tuple[float, float] = (320.0, 240.0)
    seed_window_px: int = 41
    window_px: int = 21
    pyramid_levels: int = 1
    klt_iterations: int = 30
    klt_epsilon_px: float = 0.01
    fb_threshold_px: float = 1.0
    block_px: int = 5
    min_strength_dn_px: float = 4.0
    detect_candidates: int = 8
    subpix_half_px: int = 5
    subpix_iterations: int = 40
    subpix_epsilon_px: float = 1e-3
    refine: bool = True
    max_anchor_shift_px: float = 2.0
    match_threshold: float = 0.8
    border_margin_px: float = 2.0
    min_frame_contrast_dn: float = 12.0
    redetect_horizon_s: float = 0.25

    def __post_init__(self) -> None:
        if self.width_px < 32 or self.height_px < 32:
            raise ValueError("width_px and height_px must be at least 32")
        if len(self.seed_px) != 2 or not all(math.isfinite(x) for x in self.seed_px):
            raise ValueError(f"seed_px must be two finite numbers (u, v), got {self.seed_px!r}")
        if not (0.0 <= self.seed_px[0] <= self.width_px - 1 and 0.0 <= self.seed_px[1] <= self.height_px - 1):
            raise ValueError(f"seed_px {tuple(self.seed_px)} is outside the {self.width_px} x {self.height_px} image")
        if self.window_px < 5 or self.window_px % 2 == 0 or self.window_px >= min(self.width_px, self.height_px):
            raise ValueError("window_px must be odd, >= 5 and smaller than the image")
        if self.seed_window_px < 5:
            raise ValueError("seed_window_px must be at least 5")
        if not 0 <= self.pyramid_levels <= 5:
            raise ValueError("pyramid_levels must be in [0, 5]")
        if self.block_px < 3 or self.block_px % 2 == 0:
            raise ValueError("block_px must be odd and >= 3")
        if not (self.subpix_half_px >= 2 and self.detect_candidates >= 1):
            raise ValueError("subpix_half_px must be >= 2 and detect_candidates >= 1")
        if not (self.fb_threshold_px > 0 and self.max_anchor_shift_px > 0 and self.min_strength_dn_px > 0):
            raise ValueError("fb_threshold_px, max_anchor_shift_px and min_strength_dn_px must be positive")
        if not -1.0 <= self.match_threshold < 1.0:
            raise ValueError("match_threshold must be in [-1, 1)")


class CornerTracker(FrameTracker):
    """Tracks one corner frame to frame; ``update(image, t_ns) -> TrackResult`` (see the module's datasheet)."""

    def __init__(self, config: CornerTrackerConfig | None = None, K_c: ArrayLike | None = None,
                 dist: ArrayLike | None = None) -> None:
        self.config = cfg = config or CornerTrackerConfig()
        super().__init__(K_c, dist)
        self._klt_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.klt_iterations,
                              cfg.klt_epsilon_px)
        self._sub_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.subpix_iterations,
                              cfg.subpix_epsilon_px)
        self._win = (cfg.window_px, cfg.window_px)
        self._margin = cfg.window_px // 2 + cfg.border_margin_px  # a pixel's KLT window stays in the image
        # cornerSubPix half windows tried on a new corner, largest first; the one that converged re-anchors the track
        self._halves = tuple(sorted({cfg.subpix_half_px, cfg.subpix_half_px // 2 + 1, 2}, reverse=True))
        self._half = cfg.subpix_half_px
        self._crop_half = int(max(48, (cfg.window_px // 2 + 2) * 2**cfg.pyramid_levels + 8))
        self._template = np.zeros(self._win, np.float32)  # patch around the last measured pixel
        self._patch = np.zeros(self._win, np.float32)
        self._patch_at: tuple[float, float] | None = None  # where _patch was last sampled
        self.strength_dn_px = math.nan
        self.reset()

    def reset(self) -> None:
        """Forget the track and the target's appearance: the next frame searches around ``seed_px``."""
        self._tracking = False
        self._have_prev = False
        self._have_template = False
        self._pos = np.array(self.config.seed_px, dtype=float)
        self._vel = np.zeros(2)
        self._t_pos_ns: int | None = None

    def _drop_track(self) -> None:
        """A bad or blank frame ends the track but keeps the target's appearance (a reset would forget it)."""
        self._tracking = self._have_prev = False

    # internals ----------------------------------------------------------------------------------------
    def _measure(self, img: NDArray[np.uint8], t_ns: int) -> tuple[TrackResult | None, str]:
        """Track from the last pixel if there is a track, else (or if that fails) search around it or the seed."""
        reason = ""
        if self._tracking and self._have_prev:
            result, reason = self._track(img, t_ns)
            if result is not None:
                return result, ""
            self._tracking = False
        result, why = self._detect(img, t_ns)
        if result is not None:
            return result, reason  # FrameTracker.update puts why the track was lost on the re-detected result
        return result, f"{reason}; {why}" if reason else why

    def _result(self, t_ns: int, quality: TrackQuality, pixel: tuple[float, float] = _NAN2,
                fb: float = math.nan, appearance: float = math.nan, reason: str = "") -> TrackResult:
        normalised = self.normalise(*pixel) if quality >= 0 else _NAN2
        return TrackResult(t_ns, quality, pixel, normalised, fb, appearance, math.nan, 1.0, reason)

    def _inside(self, p: NDArray) -> bool:
        m = self._margin
        return bool(m <= p[0] <= self.config.width_px - 1 - m and m <= p[1] <= self.config.height_px - 1 - m)

    def _dt_s(self, t_ns: int) -> float:
        return (t_ns - self._t_pos_ns) * 1e-9 if self._t_pos_ns is not None else 0.0

    def _track(self, img: NDArray[np.uint8], t_ns: int) -> tuple[TrackResult | None, str]:
        cfg = self.config
        h, W, H = self._crop_half, cfg.width_px, cfg.height_px
        dt = self._dt_s(t_ns)
        shift = self._vel * dt if 0.0 < dt < 0.5 else np.zeros(2)
        centre = self._pos + 0.5 * shift
        x0 = int(min(max(round(centre[0]) - h, 0), max(W - 2 * h - 1, 0)))
        y0 = int(min(max(round(centre[1]) - h, 0), max(H - 2 * h - 1, 0)))
        x1, y1 = min(W, x0 + 2 * h + 1), min(H, y0 + 2 * h + 1)
        prev_c, cur_c = self._prev[y0:y1, x0:x1], img[y0:y1, x0:x1]
        p0 = np.array([[[self._pos[0] - x0, self._pos[1] - y0]]], np.float32)
        shift32 = shift.astype(np.float32)
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev_c, cur_c, p0, p0 + shift32, winSize=self._win,
                                             maxLevel=cfg.pyramid_levels, criteria=self._klt_criteria, flags=flags)
        if p1 is None or not st[0, 0]:
            return None, "KLT failed"
        pb, st_b, _ = cv2.calcOpticalFlowPyrLK(cur_c, prev_c, p1, p1 - shift32, winSize=self._win,
                                               maxLevel=cfg.pyramid_levels, criteria=self._klt_criteria, flags=flags)
        if pb is None or not st_b[0, 0]:
            return None, "KLT backward failed"
        fb = float(np.hypot(*(pb[0, 0] - p0[0, 0])))
        if not fb <= cfg.fb_threshold_px:
            return None, f"forward-backward error {fb:.2f} px"
        q = p1[0, 0].astype(float) + np.array([x0, y0], dtype=float)
        if not self._inside(q):
            return None, "corner at the image border"
        if cfg.refine:
            r = self._subpix(img, q, self._half)
            if r is None:
                return None, "refinement failed"
            if float(np.hypot(*(r - q))) > cfg.max_anchor_shift_px:
                return None, "refinement moved too far from the KLT pixel"
            q = r
            if not self._inside(q):
                return None, "corner at the image border"
        strength = self._strength(img, q)
        if not strength >= cfg.min_strength_dn_px:
            return None, f"corner too weak ({strength:.1f} DN/px)"
        ncc = self._match(img, q)
        if not ncc >= cfg.match_threshold:
            return None, f"appearance changed (NCC {ncc:.2f} below {cfg.match_threshold})"
        if 0.0 < dt < 0.5:
            self._vel = (q - self._pos) / dt
        self._accept(img, q, strength, t_ns)
        return self._result(t_ns, TrackQuality.TRACKED, (float(q[0]), float(q[1])), fb, ncc), ""

    def _detect(self, img: NDArray[np.uint8], t_ns: int) -> tuple[TrackResult | None, str]:
        """Search the square of side ``seed_window_px`` around the seed (no target yet) or the predicted pixel."""
        cfg = self.config
        W, H = cfg.width_px, cfg.height_px
        centre = self._pos
        dt = self._dt_s(t_ns)
        if self._t_pos_ns is not None and dt > 0.0:
            centre = self._pos + self._vel * min(dt, cfg.redetect_horizon_s)
        near = f"near ({centre[0]:.0f}, {centre[1]:.0f})"
        half = cfg.seed_window_px // 2
        lo_u, hi_u = math.ceil(self._margin), math.floor(W - 1 - self._margin)
        lo_v, hi_v = math.ceil(self._margin), math.floor(H - 1 - self._margin)
        u0, u1 = max(round(centre[0]) - half, lo_u), min(round(centre[0]) + half, hi_u)
        v0, v1 = max(round(centre[1]) - half, lo_v), min(round(centre[1]) + half, hi_v)
        if u1 - u0 < 2 or v1 - v0 < 2:
            return None, f"no corner {near}: the search window is outside the image"
        # the structure tensor is computed with a pad of image around the window: no corner from its border
        pad = cfg.block_px // 2 + 2
        x0, y0 = max(u0 - pad, 0), max(v0 - pad, 0)
        x1, y1 = min(u1 + pad + 1, W), min(v1 + pad + 1, H)
        roi = img[y0:y1, x0:x1]
        mask = np.zeros(roi.shape, np.uint8)
        mask[v0 - y0:v1 - y0 + 1, u0 - x0:u1 - x0 + 1] = 255
        pts = cv2.goodFeaturesToTrack(roi, maxCorners=cfg.detect_candidates, qualityLevel=0.01, minDistance=3,
                                      mask=mask, blockSize=cfg.block_px)
        if pts is None:
            return None, f"no corner {near}"
        eig = cv2.cornerMinEigenVal(roi, cfg.block_px, 3)
        offset = np.array([x0, y0], dtype=float)
        found = [(_strength_of(float(eig[int(round(c[1])), int(round(c[0]))])), c.astype(float) + offset)
                 for c in pts.reshape(-1, 2)]
        found = [(s, p) for s, p in found if s >= cfg.min_strength_dn_px]
        if not found:
            return None, f"no corner {near} as strong as {cfg.min_strength_dn_px:g} DN/px"
        # the strongest first; corners within TIE_SHARE of the strongest count as as strong, nearest the centre first
        top = max(s for s, _ in found)
        found.sort(key=lambda sp: (0, float(np.hypot(*(sp[1] - centre)))) if sp[0] >= TIE_SHARE * top
                   else (1, -sp[0]))
        why, best_ncc = "", -1.0
        for strength, p in found:
            for h in self._halves:
                q = self._subpix(img, p, h)
                if q is not None and float(np.hypot(*(q - p))) <= h and self._inside(q):
                    break
            else:
                why = why or f"no corner {near} on which cornerSubPix converges"
                continue
            ncc = math.nan
            if self._have_template:
                ncc = self._match(img, q)
                if not ncc >= cfg.match_threshold:
                    best_ncc = max(best_ncc, ncc)
                    why = f"no corner {near} that looks like the target (best NCC {best_ncc:.2f})"
                    continue
            step = q - self._pos
            recent = self._t_pos_ns is not None and 0.0 < dt < cfg.redetect_horizon_s
            self._vel = step / dt if recent and float(np.hypot(*step)) < cfg.seed_window_px else np.zeros(2)
            self._half = h
            self._accept(img, q, strength, t_ns)
            return self._result(t_ns, TrackQuality.ACQUIRED, (float(q[0]), float(q[1])), appearance=ncc), ""
        return None, why

    def _accept(self, img: NDArray[np.uint8], q: NDArray, strength: float, t_ns: int) -> None:
        """q is the target in this frame: the next frame tracks from it, and its patch is the appearance to match."""
        self._pos, self._t_pos_ns, self.strength_dn_px = q, t_ns, strength
        if self._patch_at == (float(q[0]), float(q[1])):  # _match has just sampled this patch
            self._template, self._patch = self._patch, self._template
        else:
            self._sample(img, q, self._template)
        self._patch_at = None
        self._have_template = True

    def _subpix(self, img: NDArray[np.uint8], p: NDArray, w: int) -> NDArray | None:
        """cv2.cornerSubPix from p with the window 2 w + 1, or None: near the border, or not converged (it gives
        the start point back, exactly, when its iteration leaves the window)."""
        if not (w + 2 <= p[0] <= img.shape[1] - w - 3 and w + 2 <= p[1] <= img.shape[0] - w - 3):
            return None
        corner = np.array([[[p[0], p[1]]]], np.float32)
        out = cv2.cornerSubPix(img, corner, (w, w), (-1, -1), self._sub_criteria)
        q = out.reshape(2).astype(float)
        start = np.float32(p[0]), np.float32(p[1])  # cornerSubPix refines ``corner`` in place
        if not np.all(np.isfinite(q)) or (q[0] == start[0] and q[1] == start[1]):
            return None
        return q

    def _strength(self, img: NDArray[np.uint8], p: NDArray) -> float:
        """Corner strength s (DN/px) at the pixel nearest p (cv2.cornerMinEigenVal on a small crop)."""
        b = self.config.block_px
        r = b // 2 + 2
        i, j = int(round(p[0])), int(round(p[1]))
        crop = img[max(j - r, 0):j + r + 1, max(i - r, 0):i + r + 1]
        eig = cv2.cornerMinEigenVal(crop, b, 3)
        return _strength_of(float(eig[j - max(j - r, 0), i - max(i - r, 0)]))

    def _sample(self, img: NDArray[np.uint8], p: NDArray, out: NDArray[np.float32]) -> None:
        cv2.getRectSubPix(img, self._win, (float(p[0]), float(p[1])), patch=out, patchType=cv2.CV_32F)

    def _match(self, img: NDArray[np.uint8], p: NDArray) -> float:
        """NCC of the patch around p in img (left in ``_patch``) with the last measured patch (``_template``)."""
        self._sample(img, p, self._patch)
        self._patch_at = (float(p[0]), float(p[1]))
        a = self._template - self._template.mean()
        b = self._patch - self._patch.mean()
        den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
        return float((a * b).sum()) / den if den > 1e-9 else -1.0


def _strength_of(min_eigenvalue: float) -> float:
    """Corner strength sqrt(lambda_min / 4) in DN/px from cv2.cornerMinEigenVal of a uint8 image, which scales the
    3x3 Sobel derivatives by 1 / 255 (so lambda_min = 4 g^2 / 255^2 for a slope g DN/px in both directions)."""
    return 127.5 * math.sqrt(max(min_eigenvalue, 0.0))
