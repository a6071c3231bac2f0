"""Marker tracker: pyramidal Lucas-Kanade (KLT, Jang 2012 Section 2.4) re-anchored on the fiducial's centre.

The thesis tracks one point on a fiducial marker with OpenCV's KLT tracker (Section 5.1, Figs. 5-3/5-4). KLT
alone drifts (each frame's sub-pixel error is integrated) and can slide onto another feature; this tracker uses
KLT for what it is good at, the frame-to-frame prediction, and anchors every frame to the marker itself:

1. Acquisition: normalised cross-correlation (cv2.matchTemplate, TM_CCOEFF_NORMED) of a rotation-invariant
   template of the marker (white quiet-zone disc with a black disc, X-corner region "don't care") over a small
   range of scales (from the expected depth range) on a 2x down-sampled frame; the best few peaks are verified
   at full resolution (step 3), the first that passes is the marker.
2. Tracking: KLT (cv2.calcOpticalFlowPyrLK, translation model of Eqs. 2-19/2-20) on a crop around the last
   position, started from a constant-velocity prediction, forward and backward; the forward-backward error
   |p - KLT_back(KLT_fwd(p))| must stay below ``fb_threshold_px``.
3. Re-anchoring and appearance check, every frame: cv2.cornerSubPix on the marker's central X-corner (its saddle
   point is a projective invariant), then a Gauss-Newton fit of the marker's centre of point symmetry
   (``refinement = "symmetry"``, this class's default: it uses every edge of the marker and samples mirrored
   sub-pixel phases, so it has neither pixel-locking bias nor drift, and is several times finer than
   cornerSubPix alone, ``refinement = "corner"``, which the experiment configs use as the thesis's OpenCV
   pipeline did; ``benchmarks/bench_vision.py`` measures both). Then the masked NCC of the template at that point
   (``appearance``), the marker's contrast (quiet zone minus black disc, in DN) and the X-corner score (the
   second circular harmonic of the intensity on a small ellipse around the centre, about 1 for the X, about 0
   for a plain disc or blob). A plain corner, a disc without the X, a bare checker corner or a texture blob fails
   at least one of them, so the tracker does not jump to another feature: it reports LOST and searches again.
4. Loss: a failed KLT or forward-backward check, a refinement that moves too far from the KLT prediction, a
   failed appearance check, or the marker's quiet zone touching the image border. When the marker is lost it is
   searched for (step 1) in every following frame.

The marker's geometry is what the workstation knows about its fiducial (`MarkerAppearance`, metres); its image
size follows from the configured Kc and the nominal depth. Normalised coordinates of the tracked pixel are
computed through Kc and the distortion with cv2.undistortPoints (Eq. 2-13 inverted). Pure: numpy + cv2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import IntEnum

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray


class TrackQuality(IntEnum):
    """Quality of one ``update``; values >= 0 mean a pixel was measured."""

    TRACKED = 0
    ACQUIRED = 1
    LOST = -1
    NO_FRAME = -2
    BAD_FRAME = -3


@dataclass(frozen=True)
class MarkerAppearance:
    """The fiducial as the workstation knows it (metres): X-corner, black disc and quiet-zone radii."""

    x_corner_radius_m: float = 0.007
    disc_radius_m: float = 0.0125
    ring_radius_m: float = 0.018

    def __post_init__(self) -> None:
        if not 0.0 < self.x_corner_radius_m < self.disc_radius_m < self.ring_radius_m:
            raise ValueError("marker radii must satisfy 0 < x_corner_radius_m < disc_radius_m < ring_radius_m")


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings (pixels unless named otherwise).

    Search: ``depth_range_m`` sets the template scales nominal_depth / depth, spaced by ``scale_step``;
    ``detect_downsample`` is the resolution reduction of the global search; ``detect_candidates`` peaks are
    verified. Checks: ``fb_threshold_px`` (KLT forward-backward error), ``match_threshold`` (template NCC),
    ``x_corner_threshold`` (X-corner score), ``min_marker_contrast_dn`` (quiet zone minus black disc),
    ``max_anchor_shift_px`` (refined pixel vs KLT prediction), ``border_margin_px`` (beyond the quiet zone),
    ``min_frame_contrast_dn`` (a frame with less spread is blank: black, saturated or covered).
    """

    width_px: int = 640
    height_px: int = 480
    marker: MarkerAppearance = field(default_factory=MarkerAppearance)
    nominal_depth_m: float = 0.8
    depth_range_m: tuple[float, float] = (0.5, 1.2)
    scale_step: float = 1.18
    window_px: int = 21
    pyramid_levels: int = 1
    klt_iterations: int = 30
    klt_epsilon_px: float = 0.01
    fb_threshold_px: float = 1.0
    match_threshold: float = 0.8
    x_corner_threshold: float = 0.45
    min_marker_contrast_dn: float = 30.0
    max_anchor_shift_px: float = 3.0
    border_margin_px: float = 2.0
    detect_downsample: int = 2
    detect_candidates: int = 4
    refinement: str = "symmetry"
    subpix_window_fraction: float = 0.6
    symmetry_window_fraction: float = 0.85
    symmetry_iterations: int = 6
    subpix_iterations: int = 40
    subpix_epsilon_px: float = 1e-3
    min_frame_contrast_dn: float = 12.0

    def __post_init__(self) -> None:
        if self.width_px < 32 or self.height_px < 32:
            raise ValueError("width_px and height_px must be at least 32")
        lo, hi = self.depth_range_m
        if not 0.0 < lo <= self.nominal_depth_m <= hi:
            raise ValueError("depth_range_m must bracket nominal_depth_m and be positive")
        if self.scale_step <= 1.0:
            raise ValueError("scale_step must be > 1")
        if self.window_px < 5 or self.window_px % 2 == 0:
            raise ValueError("window_px must be odd and >= 5")
        if not 0 <= self.pyramid_levels <= 5:
            raise ValueError("pyramid_levels must be in [0, 5]")
        if self.refinement not in ("symmetry", "corner"):
            raise ValueError("refinement must be 'symmetry' (cornerSubPix, then the symmetry fit) or 'corner'")
        if self.detect_downsample not in (1, 2, 4):
            raise ValueError("detect_downsample must be 1, 2 or 4")
        if not (self.fb_threshold_px > 0 and self.max_anchor_shift_px > 0 and -1.0 < self.match_threshold < 1.0):
            raise ValueError("fb_threshold_px and max_anchor_shift_px must be positive, match_threshold in (-1, 1)")


@dataclass(frozen=True, slots=True)
class TrackResult:
    """One frame's measurement. ``pixel`` and ``normalised`` are NaN unless ``quality >= 0``."""

    t_ns: int
    quality: TrackQuality
    pixel: tuple[float, float]
    normalised: tuple[float, float]
    fb_error_px: float
    appearance: float
    x_corner_score: float
    scale: float
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.quality >= 0


_NAN2 = (math.nan, math.nan)


@dataclass
class _Template:
    scale: float
    image: NDArray[np.float32]  # don't-care pixels hold the template mean (zero weight in TM_CCOEFF)
    half: tuple[int, int]  # (half width, half height)
    weight: NDArray[np.float64]  # care weight of each pixel (0..1)
    centred: NDArray[np.float64]  # weight * (value - weighted mean), for the masked NCC
    norm: float  # sqrt(sum(weight * (value - mean)^2))


def _marker_template(ru: float, rv: float, geom: MarkerAppearance, ss: int = 4) -> _Template:
    """Rotation-invariant marker template with elliptical radii (ru, rv) px for the quiet zone."""
    hw, hh = math.ceil(0.95 * ru), math.ceil(0.95 * rv)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    xs = (np.arange(-hw, hw + 1)[:, None] + offs[None, :]).ravel()
    ys = (np.arange(-hh, hh + 1)[:, None] + offs[None, :]).ravel()
    X, Y = np.meshgrid(xs / ru, ys / rv)  # in units of the quiet-zone radius
    r = np.hypot(X, Y)
    kx = geom.x_corner_radius_m / geom.ring_radius_m
    kd = geom.disc_radius_m / geom.ring_radius_m
    value = np.where(r <= kd, 0.0, 1.0)
    care = ((r <= 0.92) & (r >= 1.15 * kx)).astype(float)
    h, w = 2 * hh + 1, 2 * hw + 1
    value = (value * care).reshape(h, ss, w, ss).sum(axis=(1, 3))
    care = care.reshape(h, ss, w, ss).sum(axis=(1, 3))
    with np.errstate(invalid="ignore"):
        mean_val = np.where(care > 0, value / np.maximum(care, 1e-12), 0.0)
    weight = care / (ss * ss)
    mu = float((mean_val * weight).sum() / weight.sum())
    img = mu + (mean_val - mu) * weight  # partial care shrinks towards the mean
    centred = weight * (mean_val - mu)
    norm = float(np.sqrt((weight * (mean_val - mu) ** 2).sum()))
    return _Template(1.0, img.astype(np.float32), (hw, hh), weight, centred, norm)


class MarkerTracker:
    """Tracks the fiducial marker frame to frame; ``update(image, t_ns) -> TrackResult``.

    Counters: ``frames`` (updates), ``tracked``, ``acquired``, ``lost``, ``bad_frames``, ``missing``.
    """

    def __init__(self, config: TrackerConfig | None = None, K_c: ArrayLike | None = None,
                 dist: ArrayLike | None = None) -> None:
        self.config = cfg = config or TrackerConfig()
        if K_c is None:
            raise ValueError("MarkerTracker needs the camera matrix K_c (3x3) used for normalised coordinates")
        K = np.array(K_c, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K_c must be a finite 3x3 camera matrix with positive focal lengths, got {K_c!r}")
        self.K_c = K
        d = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).ravel()
        if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            raise ValueError(f"dist must have 4, 5, 8, 12 or 14 finite coefficients, got {dist!r}")
        self.dist = d
        g = cfg.marker
        fu, fv = K[0, 0] / cfg.nominal_depth_m, K[1, 1] / cfg.nominal_depth_m  # px per metre at nominal depth
        self._ring = (g.ring_radius_m * fu, g.ring_radius_m * fv)
        self._xr = (g.x_corner_radius_m * fu, g.x_corner_radius_m * fv)
        self._disc = (g.disc_radius_m * fu, g.disc_radius_m * fv)
        lo, hi = cfg.depth_range_m
        s_max, s_min = cfg.nominal_depth_m / lo, cfg.nominal_depth_m / hi
        n = max(1, math.ceil(math.log(s_max / s_min) / math.log(cfg.scale_step)) + 1)
        self.scales = tuple(float(s) for s in np.geomspace(s_min, s_max, n))
        ds = cfg.detect_downsample
        self._coarse = [self._template(s / ds, s) for s in self.scales]
        self._fine_cache: dict[float, _Template] = {}
        self._sym_cache: dict[float, tuple[tuple[int, int], NDArray[np.float64]]] = {}  # scale -> window
        # ellipse sampling for the X-corner score and the contrast check (unit circle, 32 angles)
        ang = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
        self._cos, self._sin = np.cos(ang), np.sin(ang)
        self._e2 = np.exp(-2j * ang)
        self._klt_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.klt_iterations,
                              cfg.klt_epsilon_px)
        self._sub_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.subpix_iterations,
                              cfg.subpix_epsilon_px)
        self._undist_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
        self._crop_half = int(max(48, (cfg.window_px // 2 + 2) * 2 ** cfg.pyramid_levels + 8))
        self._prev = np.zeros((cfg.height_px, cfg.width_px), np.uint8)
        self._grey = np.zeros((cfg.height_px, cfg.width_px), np.uint8)
        self.frames = self.tracked = self.acquired = self.lost = self.bad_frames = self.missing = 0
        self.reset()

    def reset(self) -> None:
        """Forget the track (the next frame starts with a search); counters are kept."""
        self._tracking = False
        self._have_prev = False
        self._pos = np.zeros(2)
        self._scale = 1.0
        self._vel = np.zeros(2)  # image velocity of the marker, px/s (constant-velocity prediction for KLT)
        self._t_pos_ns: int | None = None

    # templates ----------------------------------------------------------------------------------------
    def _template(self, pixel_scale: float, scale: float) -> _Template:
        ru, rv = self._ring[0] * pixel_scale, self._ring[1] * pixel_scale
        t = _marker_template(ru, rv, self.config.marker)
        t.scale = scale
        return t

    def _fine(self, scale: float) -> _Template:
        key = round(scale, 3)
        t = self._fine_cache.get(key)
        if t is None:
            if len(self._fine_cache) > 256:
                self._fine_cache.clear()
            t = self._template(key, key)
            self._fine_cache[key] = t
        return t

    # public API ---------------------------------------------------------------------------------------
    def update(self, frame_image: NDArray | None, t_ns: int) -> TrackResult:
        """Track the marker in one frame (grey uint8 H x W; a BGR frame of the right size is converted)."""
        self.frames += 1
        t_ns = int(t_ns)
        if frame_image is None:
            self.missing += 1
            return self._result(t_ns, TrackQuality.NO_FRAME, reason="missing frame")
        img = self._as_grey(frame_image)
        if img is None:
            self.bad_frames += 1
            shape = getattr(frame_image, "shape", None)
            dtype = getattr(frame_image, "dtype", type(frame_image).__name__)
            return self._result(t_ns, TrackQuality.BAD_FRAME, reason=f"bad frame: shape {shape}, dtype {dtype}")
        small = img[::8, ::8]
        lo, hi, _, _ = cv2.minMaxLoc(small)
        if hi - lo < self.config.min_frame_contrast_dn:
            self.reset()
            self.lost += 1
            return self._result(t_ns, TrackQuality.LOST, reason="blank frame (no contrast)")
        result = None
        reason = ""
        try:
            if self._tracking and self._have_prev:
                result, reason = self._track(img, t_ns)
            if result is None:
                self._tracking = False
                result, why = self._acquire(img, t_ns)
                reason = f"{reason}; {why}" if reason else why
        except (cv2.error, ValueError, FloatingPointError) as exc:  # never let one odd frame stop the pipeline
            self.reset()
            self.bad_frames += 1
            return self._result(t_ns, TrackQuality.BAD_FRAME, reason=f"bad frame: {type(exc).__name__}: {exc}")
        np.copyto(self._prev, img)
        self._have_prev = True
        if result is None:
            self._tracking = False
            self.lost += 1
            return self._result(t_ns, TrackQuality.LOST, reason=reason)
        self._tracking = True
        if reason and not result.reason:
            result = replace(result, reason=reason)
        if result.quality == TrackQuality.TRACKED:
            self.tracked += 1
        else:
            self.acquired += 1
        return result

    @property
    def counters(self) -> dict[str, int]:
        return {"frames": self.frames, "tracked": self.tracked, "acquired": self.acquired, "lost": self.lost,
                "bad_frames": self.bad_frames, "missing": self.missing}

    def normalise(self, u: float, v: float) -> tuple[float, float]:
        """Normalised coordinates (x, y) of a pixel through Kc and the distortion (cv2.undistortPoints)."""
        pts = np.array([[[u, v]]], dtype=np.float64)
        m = cv2.undistortPoints(pts, self.K_c, self.dist, criteria=self._undist_criteria).reshape(2)
        return float(m[0]), float(m[1])

    # internals ----------------------------------------------------------------------------------------
    def _as_grey(self, image: NDArray) -> NDArray[np.uint8] | None:
        cfg = self.config
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            return None
        if image.ndim == 3 and image.shape[2] in (3, 4) and image.shape[:2] == (cfg.height_px, cfg.width_px):
            code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            cv2.cvtColor(image, code, dst=self._grey)
            return self._grey
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim != 2 or image.shape != (cfg.height_px, cfg.width_px):
            return None
        return image

    def _result(self, t_ns: int, quality: TrackQuality, pixel: tuple[float, float] = _NAN2,
                fb: float = math.nan, appearance: float = math.nan, xscore: float = math.nan,
                reason: str = "") -> TrackResult:
        normalised = self.normalise(*pixel) if quality >= 0 else _NAN2
        return TrackResult(t_ns, quality, pixel, normalised, fb, appearance, xscore, self._scale, reason)

    def _inside(self, p: NDArray, scale: float) -> bool:
        m = self.config.border_margin_px
        ru, rv = self._ring[0] * scale + m, self._ring[1] * scale + m
        return bool(ru <= p[0] <= self.config.width_px - 1 - ru and rv <= p[1] <= self.config.height_px - 1 - rv)

    def _track(self, img: NDArray[np.uint8], t_ns: int) -> tuple[TrackResult | None, str]:
        cfg = self.config
        h = self._crop_half
        W, H = cfg.width_px, cfg.height_px
        dt = (t_ns - self._t_pos_ns) * 1e-9 if self._t_pos_ns is not None else 0.0
        shift = self._vel * dt if 0.0 < dt < 0.5 else np.zeros(2)
        centre = self._pos + 0.5 * shift
        x0 = int(min(max(round(centre[0]) - h, 0), max(W - 2 * h - 1, 0)))
        y0 = int(min(max(round(centre[1]) - h, 0), max(H - 2 * h - 1, 0)))
        x1, y1 = min(W, x0 + 2 * h + 1), min(H, y0 + 2 * h + 1)
        prev_c, cur_c = self._prev[y0:y1, x0:x1], img[y0:y1, x0:x1]
        p0 = np.array([[[self._pos[0] - x0, self._pos[1] - y0]]], np.float32)
        guess = (p0 + shift.astype(np.float32)).astype(np.float32)
        win = (cfg.window_px, cfg.window_px)
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev_c, cur_c, p0, guess, winSize=win, maxLevel=cfg.pyramid_levels,
                                             criteria=self._klt_criteria, flags=flags)
        if p1 is None or not st[0, 0]:
            return None, "KLT failed"
        back_guess = (p1 - shift.astype(np.float32)).astype(np.float32)
        pb, st_b, _ = cv2.calcOpticalFlowPyrLK(cur_c, prev_c, p1, back_guess, winSize=win,
                                               maxLevel=cfg.pyramid_levels, criteria=self._klt_criteria, flags=flags)
        if pb is None or not st_b[0, 0]:
            return None, "KLT backward failed"
        fb = float(np.hypot(*(pb[0, 0] - p0[0, 0])))
        if not fb <= cfg.fb_threshold_px:
            return None, f"forward-backward error {fb:.2f} px"
        pred = p1[0, 0].astype(float) + np.array([x0, y0], dtype=float)
        if not self._inside(pred, self._scale):
            return None, "marker at the image border"
        refined = self._refine(img, pred, self._scale)
        if refined is None:
            return None, "refinement failed"
        if float(np.hypot(*(refined - pred))) > cfg.max_anchor_shift_px:
            return None, "refinement moved too far from the KLT prediction"
        if not self._inside(refined, self._scale):
            return None, "marker at the image border"
        ok, ncc, xscore, scale, why = self._verify(img, refined, self._scale, search_scales=True)
        if not ok:
            return None, why
        if 0.0 < dt < 0.5:
            self._vel = (refined - self._pos) / dt
        self._pos, self._scale, self._t_pos_ns = refined, scale, t_ns
        pixel = (float(refined[0]), float(refined[1]))
        return self._result(t_ns, TrackQuality.TRACKED, pixel, fb, ncc, xscore), ""

    def _refine(self, img: NDArray[np.uint8], p: NDArray, scale: float) -> NDArray | None:
        """cv2.cornerSubPix on the X-corner, then (``refinement = "symmetry"``) the point-symmetry fit."""
        q = self._corner(img, p, scale)
        if q is None or self.config.refinement == "corner":
            return q
        return self._symmetry_centre(img, q, scale)

    def _corner(self, img: NDArray[np.uint8], p: NDArray, scale: float) -> NDArray | None:
        f = self.config.subpix_window_fraction
        wu = max(2, round(f * self._xr[0] * scale))
        wv = max(2, round(f * self._xr[1] * scale))
        if not (wu + 2 <= p[0] <= img.shape[1] - wu - 3 and wv + 2 <= p[1] <= img.shape[0] - wv - 3):
            return None
        corner = np.array([[[p[0], p[1]]]], np.float32)
        try:
            out = cv2.cornerSubPix(img, corner, (wu, wv), (-1, -1), self._sub_criteria)
        except cv2.error:
            return None
        q = out.reshape(2).astype(float)
        return q if np.all(np.isfinite(q)) else None

    def _symmetry_window(self, scale: float) -> tuple[tuple[int, int], NDArray[np.float64]]:
        key = round(scale, 3)
        hit = self._sym_cache.get(key)
        if hit is None:
            ru, rv = self._ring[0] * key, self._ring[1] * key
            r_out = self.config.symmetry_window_fraction
            hu, hv = math.ceil(r_out * ru), math.ceil(r_out * rv)
            dx, dy = np.meshgrid(np.arange(-hu, hu + 1) / ru, np.arange(-hv, hv + 1) / rv)
            rho = np.hypot(dx, dy)
            w = np.clip((r_out - rho) / 0.12, 0.0, 1.0).ravel()
            if len(self._sym_cache) > 256:
                self._sym_cache.clear()
            hit = self._sym_cache[key] = ((hu, hv), w)
        return hit

    def _symmetry_centre(self, img: NDArray[np.uint8], p: NDArray, scale: float) -> NDArray | None:
        """Centre of point symmetry of the marker (all of its pattern is symmetric under a 180 deg turn).

        Gauss-Newton on r(c) = I(c + d) - I(c - d) over a window inside the quiet zone: the Jacobian is
        grad I(c + d) - grad I(c - d). Sampling both halves at mirrored sub-pixel phases cancels the bilinear
        interpolation error, so the fit has no pixel-locking bias; it uses every edge of the marker, so its
        noise is a small fraction of cv2.cornerSubPix's on the small X-corner alone.
        """
        (hu, hv), w = self._symmetry_window(scale)
        c = np.array(p, dtype=float)
        H, W = img.shape
        for _ in range(self.config.symmetry_iterations):
            if not (hu + 2 <= c[0] <= W - hu - 3 and hv + 2 <= c[1] <= H - hv - 3):
                return None
            patch = cv2.getRectSubPix(img, (2 * hu + 3, 2 * hv + 3), (float(c[0]), float(c[1])),
                                      patchType=cv2.CV_32F).astype(np.float64)
            inner = patch[1:-1, 1:-1]
            gx = 0.5 * (patch[1:-1, 2:] - patch[1:-1, :-2])
            gy = 0.5 * (patch[2:, 1:-1] - patch[:-2, 1:-1])
            r = (inner - inner[::-1, ::-1]).ravel()
            J = np.stack([(gx - gx[::-1, ::-1]).ravel(), (gy - gy[::-1, ::-1]).ravel()])
            wJ = J * w
            A = wJ @ J.T
            b = -(wJ @ r)
            det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
            if not det > 1e-9 * max(A[0, 0] * A[1, 1], 1e-30):
                return None
            step = np.array([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det
            norm = math.hypot(step[0], step[1])
            if not norm <= 2.0:
                return None
            c += step
            if norm < 2e-4:
                break
        return c

    def _sample(self, img: NDArray[np.uint8], p: NDArray, radii: list[tuple[float, float]]) -> NDArray:
        mx = np.array([p[0] + ru * self._cos for ru, _ in radii], np.float32)
        my = np.array([p[1] + rv * self._sin for _, rv in radii], np.float32)
        return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(float)

    def _verify(self, img: NDArray[np.uint8], p: NDArray, scale: float,
                search_scales: bool) -> tuple[bool, float, float, float, str]:
        """Template NCC, marker contrast and X-corner score at p; returns (ok, ncc, xscore, scale, reason)."""
        cfg = self.config
        candidates = (scale / 1.05, scale, scale * 1.05) if search_scales else (scale,)
        best_ncc, best_scale = -2.0, scale
        for s in candidates:
            ncc = self._ncc_at(img, p, self._fine(s))
            if ncc > best_ncc:
                best_ncc, best_scale = ncc, s
        xr, dr, rr = self._xr, self._disc, self._ring
        k = best_scale
        prof = self._sample(img, p, [(0.55 * xr[0] * k, 0.55 * xr[1] * k),
                                     (0.5 * (xr[0] + dr[0]) * k, 0.5 * (xr[1] + dr[1]) * k),
                                     (0.5 * (dr[0] + rr[0]) * k, 0.5 * (dr[1] + rr[1]) * k)])
        x_prof, disc, ring = prof[0], float(np.median(prof[1])), float(np.median(prof[2]))
        contrast = ring - disc
        if contrast >= cfg.min_marker_contrast_dn:
            c2 = abs(np.dot(x_prof - x_prof.mean(), self._e2)) * 2.0 / x_prof.size
            xscore = float(c2 / (2.0 / math.pi * contrast))
        else:
            xscore = 0.0
        if not best_ncc >= cfg.match_threshold:
            return False, best_ncc, xscore, best_scale, f"appearance NCC {best_ncc:.2f} below {cfg.match_threshold}"
        if not contrast >= cfg.min_marker_contrast_dn:
            return False, best_ncc, xscore, best_scale, f"marker contrast {contrast:.0f} DN too low"
        if not xscore >= cfg.x_corner_threshold:
            return False, best_ncc, xscore, best_scale, f"no X-corner (score {xscore:.2f})"
        mid = 0.5 * (ring + disc)
        if abs(float(x_prof.mean()) - mid) > 0.25 * contrast:
            return False, best_ncc, xscore, best_scale, "X-corner not balanced"
        return True, best_ncc, xscore, best_scale, ""

    def _ncc_at(self, img: NDArray[np.uint8], p: NDArray, t: _Template) -> float:
        """Masked NCC of the template centred exactly (sub-pixel) on p: only the template's care region counts."""
        hw, hh = t.half
        if not (hw + 1 <= p[0] <= img.shape[1] - hw - 2 and hh + 1 <= p[1] <= img.shape[0] - hh - 2):
            return -1.0
        patch = cv2.getRectSubPix(img, (2 * hw + 1, 2 * hh + 1), (float(p[0]), float(p[1])),
                                  patchType=cv2.CV_32F).astype(np.float64)
        w = t.weight
        sw = w.sum()
        mean = (w * patch).sum() / sw
        dev = patch - mean
        var = (w * dev * dev).sum()
        if not var > 1e-9:
            return -1.0
        return float((t.centred * dev).sum() / (t.norm * math.sqrt(var)))

    def _acquire(self, img: NDArray[np.uint8], t_ns: int) -> tuple[TrackResult | None, str]:
        """Search the whole frame (coarse, all scales), verify the best peaks at full resolution."""
        cfg = self.config
        ds = cfg.detect_downsample
        work = img
        for _ in range({1: 0, 2: 1, 4: 2}[ds]):
            work = cv2.pyrDown(work)
        work_f = work.astype(np.float32)
        cands: list[tuple[float, float, float, float]] = []
        for t in self._coarse:
            hw, hh = t.half
            if work.shape[0] <= 2 * hh + 1 or work.shape[1] <= 2 * hw + 1:
                continue
            res = cv2.matchTemplate(work_f, t.image, cv2.TM_CCOEFF_NORMED)
            np.nan_to_num(res, copy=False, nan=-1.0, posinf=-1.0, neginf=-1.0)
            for _ in range(cfg.detect_candidates):
                _, val, _, loc = cv2.minMaxLoc(res)
                if val < 0.5 * cfg.match_threshold:
                    break
                cands.append((val, float((loc[0] + hw) * ds), float((loc[1] + hh) * ds), t.scale))  # pyrDown: i -> 2i
                sx, sy = max(1, hw), max(1, hh)
                res[max(0, loc[1] - sy):loc[1] + sy + 1, max(0, loc[0] - sx):loc[0] + sx + 1] = -1.0
        if not cands:
            return None, "marker not found"
        cands.sort(key=lambda c: -c[0])
        tried: list[tuple[float, float]] = []
        why = "marker not found"
        for _, u, v, s in cands:
            if any(abs(u - a) < 3 and abs(v - b) < 3 for a, b in tried):
                continue
            tried.append((u, v))
            if len(tried) > 2 * cfg.detect_candidates:
                break
            p = np.array([u, v])
            if not self._inside(p, s):
                continue
            # the coarse peak is within a pixel or two; refine twice (the X-corner window is small)
            q = self._refine(img, p, s)
            if q is None:
                continue
            q2 = self._refine(img, q, s)
            q = q2 if q2 is not None else q
            if float(np.hypot(*(q - p))) > 2.0 * ds + 2.0 or not self._inside(q, s):
                continue
            ok, ncc, xscore, scale, why = self._verify(img, q, s, search_scales=True)
            if not ok:
                continue
            # velocity from the last measurement if it is recent and close (re-acquisition after a short loss)
            dt = (t_ns - self._t_pos_ns) * 1e-9 if self._t_pos_ns is not None else 0.0
            step = q - self._pos
            self._vel = step / dt if 0.0 < dt < 0.25 and float(np.hypot(*step)) < 60.0 else np.zeros(2)
            self._pos, self._scale, self._t_pos_ns = q, scale, t_ns
            return self._result(t_ns, TrackQuality.ACQUIRED, (float(q[0]), float(q[1])), math.nan, ncc, xscore), ""
        return None, f"marker not found ({why})" if why else "marker not found"
