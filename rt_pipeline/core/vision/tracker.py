"""Marker tracker: pyramidal Lucas-Kanade (KLT, Jang 2012 Section 2.4) re-anchored on the fiducial's centre.

The thesis tracks one point on a fiducial marker with OpenCV's KLT tracker (Section 5.1, Figs. 5-3/5-4). KLT
alone drifts (each frame's sub-pixel error is integrated) and can slide onto another feature; this tracker uses
KLT for what it is good at, the frame-to-frame prediction, and anchors every frame to the marker itself:

1. Acquisition: normalised cross-correlation (cv2.matchTemplate, TM_CCOEFF_NORMED) of a rotation-invariant
   template of the marker (white quiet-zone disc with a black disc, X-corner region "don't care") at the scales
   of the depth range, spaced geometrically by ``scale_step`` about the nominal scale 1; each scale is searched
   on the level of the frame's Gaussian pyramid where its quiet zone spans a few pixels. Every frame searches
   the scale nearest the last measured one, then goes on with a sweep over the others, nearest first, as far as
   ``search_budget_px`` allows: a frame's cost is bounded whatever the range, and a sweep over the shipped
   bounds takes a few frames. The best few peaks of a scale are pulled onto the marker's centre by the symmetry
   fit of step 3 and checked at full resolution (with ``acquire_match_threshold``); the first that passes is
   the marker.
2. Tracking: KLT (cv2.calcOpticalFlowPyrLK, translation model of Eqs. 2-19/2-20) on a crop around the last
   position, started from a constant-velocity prediction, forward and backward; the forward-backward error
   |p - KLT_back(KLT_fwd(p))| must stay below ``fb_threshold_px``.
3. Re-anchoring and appearance check, every frame: cv2.cornerSubPix on the marker's central X-corner (its saddle
   point is a projective invariant), then a Gauss-Newton fit of the marker's centre of point symmetry
   (``refinement = "symmetry"``, this class's default: it uses every edge of the marker and samples mirrored
   sub-pixel phases, so it has neither pixel-locking bias nor drift, and is several times finer than
   cornerSubPix alone, ``refinement = "corner"``, which the experiment configs use as the thesis's OpenCV
   pipeline did; ``benchmarks/bench_vision.py`` measures both). An X-corner smaller than ``corner_min_radius_px``
   is too blurred for cornerSubPix: there both modes use the symmetry fit alone. Then the masked NCC of the
   template at that point (``appearance``), the marker's contrast and black level (quiet zone and black disc,
   in DN, through the model marker's values) and the X-corner score (the second circular harmonic of the
   intensity on a small ellipse around the centre, over the model's: about 1 for the X, about 0 for a plain
   disc or blob). A plain corner, a disc without the X, a bare checker corner or a texture blob fails at least
   one of them, so the tracker does not jump to another feature: it reports LOST and searches again.
4. Loss: a failed KLT or forward-backward check, a refinement that moves too far from the KLT prediction, a
   failed appearance check, or the marker's quiet zone touching the image border. When the marker is lost it is
   searched for (step 1) in every following frame.

The marker's geometry is what the workstation knows about its fiducial (`MarkerAppearance`, metres); its image
size follows from the configured Kc: a radius R at depth Z images to (fu R / Z, fv R / Z) px (Eq. 2-13), so
scale s = nominal_depth / Z multiplies the radii at the nominal depth. Templates and the expected values of the
checks of step 3 are computed from a model of the marker's image: the pattern box-averaged over each pixel and
blurred by a Gaussian PSF of ``psf_sigma_px``, which matters once the marker is only a few pixels across.
Depths at which the marker cannot be measured (`trackable_depth_m`: quiet zone narrower than ``min_ring_px``,
or too large to fit in the frame) are not searched; a depth range with none left gives LOST on every frame.
Normalised coordinates of the tracked pixel are computed through Kc and the distortion with
cv2.undistortPoints (Eq. 2-13 inverted). Pure: numpy + cv2.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import Any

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

    Search: ``depth_range_m`` sets the template scales nominal_depth / depth, spaced geometrically by
    ``scale_step``; each scale is searched down-sampled by ``detect_downsample``, or on a coarser pyramid level
    (up to 8x) where the quiet-zone radius there is still at least ``coarse_ring_px``, or on a finer one where
    it would be below ``min_search_ring_px``; up to ``detect_candidates`` peaks per scale whose NCC reaches
    ``detect_threshold`` are verified. Besides the scale nearest the last measured one and the sweep's next
    scale, a frame searches and checks only as much as ``search_budget_px`` pixels of matching cost (see
    `MarkerTracker._search_cost`); the sweep goes on in the next frames. Size limits: a quiet-zone radius below
    ``min_ring_px`` is not trackable.
    Image model: ``psf_sigma_px``, the Gaussian blur of lens and sensor the templates assume. Refinement:
    ``refinement`` (see `MarkerTracker._refine`), ``corner_min_radius_px``. Checks:
    ``fb_threshold_px`` (KLT forward-backward error), ``match_threshold`` (template NCC; to acquire,
    ``acquire_match_threshold``: a new lock needs a closer match than a track that is kept), ``x_corner_threshold``
    (X-corner score), ``min_marker_contrast_dn`` (the marker's white minus black, estimated through the model),
    ``max_black_to_white`` (its black over its white: black ink on white paper, not a grey blob of texture),
    ``max_anchor_shift_px`` (refined pixel vs KLT prediction), ``border_margin_px`` (beyond the quiet zone),
    ``min_frame_contrast_dn`` (a frame with less spread is blank: black, saturated or covered).
    """

    width_px: int = 640
    height_px: int = 480
    marker: MarkerAppearance = field(default_factory=MarkerAppearance)
    nominal_depth_m: float = 0.8
    depth_range_m: tuple[float, float] = (0.5, 1.2)
    scale_step: float = 1.18
    min_ring_px: float = 4.0
    coarse_ring_px: float = 5.0
    min_search_ring_px: float = 3.0
    detect_threshold: float = 0.3
    search_budget_px: int = 2 * 640 * 480
    psf_sigma_px: float = 1.0
    corner_min_radius_px: float = 4.75
    window_px: int = 21
    pyramid_levels: int = 1
    klt_iterations: int = 30
    klt_epsilon_px: float = 0.01
    fb_threshold_px: float = 1.0
    match_threshold: float = 0.8
    acquire_match_threshold: float = 0.9
    x_corner_threshold: float = 0.45
    min_marker_contrast_dn: float = 30.0
    max_black_to_white: float = 0.3
    max_anchor_shift_px: float = 3.0
    border_margin_px: float = 2.0
    detect_downsample: int = 2
    detect_candidates: int = 4
    refinement: str = "symmetry"
    subpix_window_fraction: float = 0.6
    symmetry_window_fraction: float = 0.85
    symmetry_iterations: int = 10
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
        if not (self.min_ring_px >= 2.0 and self.coarse_ring_px >= self.min_search_ring_px >= 1.0):
            raise ValueError("need min_ring_px >= 2 and coarse_ring_px >= min_search_ring_px >= 1")
        if not (0.0 <= self.psf_sigma_px <= 5.0 and -1.0 < self.detect_threshold < 1.0 and self.search_budget_px > 0):
            raise ValueError("psf_sigma_px must be in [0, 5], detect_threshold in (-1, 1), search_budget_px > 0")
        if not (self.fb_threshold_px > 0 and self.max_anchor_shift_px > 0 and -1.0 < self.match_threshold < 1.0):
            raise ValueError("fb_threshold_px and max_anchor_shift_px must be positive, match_threshold in (-1, 1)")
        if not self.match_threshold <= self.acquire_match_threshold < 1.0:
            raise ValueError("acquire_match_threshold must be in [match_threshold, 1)")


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
_TRACK_SPREAD = (1 / 1.05, 1.0, 1.05)  # scales tried while tracking: the marker's size changes slowly


def marker_ring_px(K_c: ArrayLike, marker: MarkerAppearance, depth_m: float) -> tuple[float, float]:
    """Quiet-zone radii (u, v) in pixels of the marker facing the camera at depth_m: (fu R / Z, fv R / Z)."""
    K = np.asarray(K_c, dtype=float)
    return K[0, 0] * marker.ring_radius_m / depth_m, K[1, 1] * marker.ring_radius_m / depth_m


def trackable_depth_m(config: TrackerConfig, K_c: ArrayLike) -> tuple[float, float] | None:
    """The part of ``config.depth_range_m`` at which the tracker can measure the marker, or None if none is.

    Far limit: the smaller quiet-zone radius min(fu, fv) R / Z reaches ``min_ring_px``. Near limit: the quiet
    zone plus ``border_margin_px`` (and one pixel for interpolation) still fits in the frame, fu R / Z + margin
    <= (W - 1) / 2 - 1 and the same in v.
    """
    K = np.asarray(K_c, dtype=float)
    fu, fv, R = K[0, 0], K[1, 1], config.marker.ring_radius_m
    far = min(fu, fv) * R / config.min_ring_px
    room_u = (config.width_px - 1) / 2.0 - 1.0 - config.border_margin_px
    room_v = (config.height_px - 1) / 2.0 - 1.0 - config.border_margin_px
    if room_u <= config.min_ring_px or room_v <= config.min_ring_px:
        return None
    near = max(fu * R / room_u, fv * R / room_v)
    lo, hi = max(near, config.depth_range_m[0]), min(far, config.depth_range_m[1])
    return (lo, hi) if lo <= hi else None


@dataclass
class _Template:
    scale: float
    image: NDArray[np.float32]  # don't-care pixels hold the template mean (zero weight in TM_CCOEFF)
    half: tuple[int, int]  # (half width, half height)
    weight: NDArray[np.float64]  # care weight of each pixel (0..1)
    centred: NDArray[np.float64]  # weight * (value - weighted mean), for the masked NCC
    norm: float  # sqrt(sum(weight * (value - mean)^2))


@dataclass(frozen=True)
class _Probe:
    """Where the checks sample the marker at one scale, and what a model marker of unit contrast gives there."""

    radii: tuple[tuple[float, float], ...]  # ellipse radii (u, v) px: X-corner, black disc, quiet zone
    disc: float  # median over the disc ellipse (black 0, white 1)
    ring: float  # median over the quiet-zone ellipse
    x_mean: float  # mean over the X-corner ellipse
    x_harmonic: float  # amplitude of the second circular harmonic over the X-corner ellipse


@functools.lru_cache(maxsize=256)
def _render_marker(ru: float, rv: float, geom: MarkerAppearance, sigma_px: float, half: tuple[int, int],
                   x_corner: bool) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Model image of the marker with elliptical quiet-zone radii (ru, rv) px on a (2 hh + 1) x (2 hw + 1) grid.

    Returns (value, unknown, care), read-only and shared between calls with the same arguments: the pattern
    (white 1, black 0; the table and, without ``x_corner``, the X-corner region 0.5) box-averaged over each pixel
    (4x4 supersampling below a 12 px radius, 2x2 below 48 px) and blurred by a Gaussian of ``sigma_px``;
    ``unknown``, the blurred share of each pixel that comes from those 0.5 regions; ``care``, the unblurred share
    inside the template's annulus 1.15 r_x <= r <= 0.92 R.
    """
    hw, hh = half
    ss = 4 if min(ru, rv) < 12 else 2 if min(ru, rv) < 48 else 1
    pad = math.ceil(3.0 * sigma_px) + 1
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    xs = (np.arange(-hw - pad, hw + pad + 1)[:, None] + offs[None, :]).ravel()
    ys = (np.arange(-hh - pad, hh + pad + 1)[:, None] + offs[None, :]).ravel()
    X, Y = np.meshgrid(xs / ru, ys / rv)  # in units of the quiet-zone radius
    r = np.hypot(X, Y)
    kx = geom.x_corner_radius_m / geom.ring_radius_m
    kd = geom.disc_radius_m / geom.ring_radius_m
    outside, inner = r > 1.0, r <= kx
    value = np.where(r <= kd, 0.0, 1.0)
    value[inner] = (X * Y > 0.0)[inner] if x_corner else 0.5
    value[outside] = 0.5
    unknown = (outside | (inner & (not x_corner))).astype(float)
    care = ((r <= 0.92) & (r >= 1.15 * kx)).astype(float)
    if sigma_px > 0.0:
        value = cv2.GaussianBlur(value, (0, 0), sigma_px * ss, borderType=cv2.BORDER_REPLICATE)
        unknown = cv2.GaussianBlur(unknown, (0, 0), sigma_px * ss, borderType=cv2.BORDER_REPLICATE)
    h, w = value.shape[0] // ss, value.shape[1] // ss
    crop = (slice(pad, h - pad), slice(pad, w - pad))
    out = tuple(np.ascontiguousarray(a.reshape(h, ss, w, ss).mean(axis=(1, 3))[crop]) for a in (value, unknown, care))
    for a in out:
        a.flags.writeable = False
    return out


def _marker_template(ru: float, rv: float, geom: MarkerAppearance, sigma_px: float) -> _Template:
    """Rotation-invariant template of the marker's model image; pixels whose model value depends on the unknown
    table or X-corner by a share u get the weight care * (1 - u)."""
    hw, hh = math.ceil(0.95 * ru), math.ceil(0.95 * rv)
    value, unknown, care = _render_marker(ru, rv, geom, sigma_px, (hw, hh), x_corner=False)
    weight = care * np.clip(1.0 - unknown, 0.0, 1.0)
    mu = float((value * weight).sum() / max(weight.sum(), 1e-12))
    img = mu + (value - mu) * weight  # partial care shrinks towards the mean
    centred = weight * (value - mu)
    norm = float(np.sqrt((weight * (value - mu) ** 2).sum()))
    return _Template(1.0, img.astype(np.float32), (hw, hh), weight, centred, norm)


def _pyramid_sigma(sigma_px: float, level: int) -> float:
    """Blur, in pixels of pyramid ``level``, of a frame blurred by sigma_px: each cv2.pyrDown adds its 5-tap
    kernel (sigma 1 px at its input), sigma_L^2 = (sigma^2 + (4^L - 1) / 3) / 4^L."""
    return math.sqrt(sigma_px**2 + (4**level - 1) / 3.0) / 2**level


def _camera_model(K_c: ArrayLike | None, dist: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Validated camera matrix Kc (finite 3x3, positive focal lengths) and distortion vector (4-14 finite)."""
    if K_c is None:
        raise ValueError("MarkerTracker needs the camera matrix K_c (3x3) used for normalised coordinates")
    K = np.array(K_c, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K_c must be a finite 3x3 camera matrix with positive focal lengths, got {K_c!r}")
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).ravel()
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise ValueError(f"dist must have 4, 5, 8, 12 or 14 finite coefficients, got {dist!r}")
    return K, d


class FrameTracker:
    """What every tracker of the workstation does with a frame, around its own ``_measure``.

    ``update(image, t_ns) -> TrackResult`` never raises on frame content: a missing frame gives NO_FRAME, one of
    the wrong size or type (or one an OpenCV call rejects) BAD_FRAME, a blank frame (or one ``_untrackable``
    names a reason for) LOST; otherwise ``_measure`` tracks it. Counters: ``frames`` (updates), ``tracked``,
    ``acquired``, ``lost``, ``bad_frames``, ``missing``. A subclass sets ``config`` (with ``width_px``,
    ``height_px``, ``min_frame_contrast_dn``) before calling ``__init__`` here, and implements ``_measure``,
    ``_result`` and ``reset``; ``_drop_track`` (what a bad or blank frame does to the track) defaults to reset.
    """

    config: Any  # TrackerConfig, CornerTrackerConfig, ...: width_px, height_px, min_frame_contrast_dn

    def __init__(self, K_c: ArrayLike | None, dist: ArrayLike | None) -> None:
        cfg = self.config
        self.K_c, self.dist = _camera_model(K_c, dist)
        self._undist_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
        self._prev = np.zeros((cfg.height_px, cfg.width_px), np.uint8)
        self._grey = np.zeros((cfg.height_px, cfg.width_px), np.uint8)
        self._tracking = False
        self._have_prev = False
        self.frames = self.tracked = self.acquired = self.lost = self.bad_frames = self.missing = 0

    def update(self, frame_image: NDArray | None, t_ns: int) -> TrackResult:
        """Track the target in one frame (grey uint8 H x W; a BGR frame of the right size is converted)."""
        self.frames += 1
        t_ns = int(t_ns)
        img, refused = self._admit(frame_image, t_ns)
        if refused is not None:
            return refused
        try:
            result, reason = self._measure(img, t_ns)
        except (cv2.error, ArithmeticError, ValueError, IndexError) as exc:  # one odd frame must not stop the run
            self._drop_track()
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

    def reset(self) -> None:
        raise NotImplementedError

    def _measure(self, img: NDArray[np.uint8], t_ns: int) -> tuple[TrackResult | None, str]:
        raise NotImplementedError

    def _result(self, t_ns: int, quality: TrackQuality, pixel: tuple[float, float] = _NAN2,
                reason: str = "") -> TrackResult:
        raise NotImplementedError

    def _drop_track(self) -> None:
        self.reset()

    def _untrackable(self) -> str:
        """Why no frame can be tracked as configured ("" when one can)."""
        return ""

    def _admit(self, frame_image: NDArray | None, t_ns: int) -> tuple[NDArray[np.uint8], TrackResult | None]:
        """The frame as grey uint8, or the result that refuses it: missing, bad, blank or untrackable."""
        if frame_image is None:
            self.missing += 1
            return self._grey, self._result(t_ns, TrackQuality.NO_FRAME, reason="missing frame")
        img = self._as_grey(frame_image)
        if img is None:
            self.bad_frames += 1
            shape = getattr(frame_image, "shape", None)
            dtype = getattr(frame_image, "dtype", type(frame_image).__name__)
            return self._grey, self._result(t_ns, TrackQuality.BAD_FRAME,
                                            reason=f"bad frame: shape {shape}, dtype {dtype}")
        lo, hi, _, _ = cv2.minMaxLoc(img[::8, ::8])
        why = "blank frame (no contrast)" if hi - lo < self.config.min_frame_contrast_dn else self._untrackable()
        if why:
            self._drop_track()
            self.lost += 1
            return img, self._result(t_ns, TrackQuality.LOST, reason=why)
        return img, None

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


class MarkerTracker(FrameTracker):
    """Tracks the fiducial marker frame to frame; ``update(image, t_ns) -> TrackResult`` (``FrameTracker``).
    """

    def __init__(self, config: TrackerConfig | None = None, K_c: ArrayLike | None = None,
                 dist: ArrayLike | None = None) -> None:
        self.config = cfg = config or TrackerConfig()
        super().__init__(K_c, dist)
        g = cfg.marker
        fu, fv = self.K_c[0, 0] / cfg.nominal_depth_m, self.K_c[1, 1] / cfg.nominal_depth_m  # px/m at nominal
        self._ring = (g.ring_radius_m * fu, g.ring_radius_m * fv)
        self._xr = (g.x_corner_radius_m * fu, g.x_corner_radius_m * fv)
        self._disc = (g.disc_radius_m * fu, g.disc_radius_m * fv)
        self.trackable_depth_m = trackable_depth_m(cfg, self.K_c)
        self._scale_limits = self._measurable_scales()
        self.scales = self._scale_ladder()
        # acquisition tries half a ladder step either side of a scale: the ladder's gaps are covered
        self._acquire_spread = tuple(cfg.scale_step**e for e in (-0.5, -0.25, 0.0, 0.25, 0.5))
        self._coarse = [self._coarse_template(s) for s in self.scales]
        self._fine_cache: dict[float, _Template] = {}
        self._probe_cache: dict[float, _Probe] = {}
        self._sym_cache: dict[float, tuple[tuple[int, int], NDArray[np.float64]]] = {}  # scale -> window
        # ellipse sampling for the X-corner score and the contrast check (unit circle, 32 angles)
        ang = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
        self._cos, self._sin = np.cos(ang), np.sin(ang)
        self._e2 = np.exp(-2j * ang)
        self._klt_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.klt_iterations,
                              cfg.klt_epsilon_px)
        self._sub_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.subpix_iterations,
                              cfg.subpix_epsilon_px)
        self._crop_half = int(max(48, (cfg.window_px // 2 + 2) * 2 ** cfg.pyramid_levels + 8))
        self._last_scale = 1.0  # where the next sweep starts (kept over losses)
        self._sweep: list[tuple[int, _Template]] = []  # scales the current search has yet to visit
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
    def _scale_ladder(self) -> tuple[float, ...]:
        """Scales nominal_depth / Z over the trackable depths [lo, hi], geometric about the nominal scale 1:
        step^k for the integers k with s_min <= step^k <= s_max, plus s_min and s_max themselves (s_min =
        nominal / hi, s_max = nominal / lo), dropping an end that lies within half a step of its neighbour
        (acquisition checks each scale and half a step either side, which also takes in the apparent size's
        error from Kc and the lens blur)."""
        if self.trackable_depth_m is None:
            return ()
        lo, hi = self.trackable_depth_m
        s_min, s_max = self.config.nominal_depth_m / hi, self.config.nominal_depth_m / lo
        step = math.log(self.config.scale_step)
        k = np.arange(math.ceil(math.log(s_min) / step - 1e-9), math.floor(math.log(s_max) / step + 1e-9) + 1)
        inner = [float(x) for x in np.exp(k * step)]
        ladder = [s_min] if not inner or math.log(inner[0] / s_min) > 0.5 * step else []
        ladder += inner
        if math.log(s_max / ladder[-1]) > 0.5 * step:
            ladder.append(s_max)
        return tuple(ladder)

    def _measurable_scales(self) -> tuple[float, float]:
        """The scales nominal / Z at which the marker can be measured at all, whatever ``depth_range_m``: a tracked
        scale is kept within them."""
        everywhere = replace(self.config, depth_range_m=(1e-6, 1e6), nominal_depth_m=1.0)
        depths = trackable_depth_m(everywhere, self.K_c)
        if depths is None:
            return 1.0, 1.0
        return self.config.nominal_depth_m / depths[1], self.config.nominal_depth_m / depths[0]

    def _coarse_level(self, scale: float) -> int:
        """Pyramid level L of the search at ``scale`` (r: the smaller quiet-zone radius, px): that of
        ``detect_downsample``, coarser (up to 3, where a quiet zone that just fits in the frame still fits in the
        level) while r / 2^L >= coarse_ring_px, finer while r / 2^L < min_search_ring_px."""
        cfg = self.config
        r = min(self._ring) * scale
        level = int(math.log2(cfg.detect_downsample))
        while level < 3 and r / 2 ** (level + 1) >= cfg.coarse_ring_px:
            level += 1
        while level > 0 and r / 2**level < cfg.min_search_ring_px:
            level -= 1
        return level

    def _coarse_template(self, scale: float) -> tuple[int, _Template]:
        level = self._coarse_level(scale)
        k = scale / 2**level
        t = _marker_template(self._ring[0] * k, self._ring[1] * k, self.config.marker,
                             _pyramid_sigma(self.config.psf_sigma_px, level))
        t.scale = scale
        return level, t

    def _fine(self, scale: float) -> _Template:
        key = round(scale, 3)
        t = self._fine_cache.get(key)
        if t is None:
            if len(self._fine_cache) > 256:
                self._fine_cache.clear()
            t = _marker_template(self._ring[0] * key, self._ring[1] * key, self.config.marker,
                                 self.config.psf_sigma_px)
            t.scale = key
            self._fine_cache[key] = t
        return t

    def _probe(self, scale: float) -> _Probe:
        key = round(scale, 3)
        probe = self._probe_cache.get(key)
        if probe is None:
            if len(self._probe_cache) > 256:
                self._probe_cache.clear()
            probe = self._probe_cache[key] = self._make_probe(key)
        return probe

    def _make_probe(self, scale: float) -> _Probe:
        """Sampling ellipses at ``scale`` and the model marker's values on them; the X-corner ellipse is the one
        (0.55, 0.7 or 0.85 of the X-corner radius) on which the blurred model's X is strongest."""
        ru, rv = self._ring[0] * scale, self._ring[1] * scale
        half = (math.ceil(ru) + 2, math.ceil(rv) + 2)
        model, _, _ = _render_marker(ru, rv, self.config.marker, self.config.psf_sigma_px, half, x_corner=True)
        model = model.astype(np.float32)
        xr, dr, rr = (tuple(a * scale for a in r) for r in (self._xr, self._disc, self._ring))
        bands = [(0.5 * (xr[0] + dr[0]), 0.5 * (xr[1] + dr[1])), (0.5 * (dr[0] + rr[0]), 0.5 * (dr[1] + rr[1]))]
        centre = np.array(half, dtype=float)
        best: tuple[float, float, tuple[float, float]] | None = None
        for f in (0.55, 0.7, 0.85):
            x_prof = self._sample(model, centre, [(f * xr[0], f * xr[1])])[0]
            c2 = self._harmonic(x_prof)
            if best is None or c2 > best[0]:
                best = (c2, float(x_prof.mean()), (f * xr[0], f * xr[1]))
        disc, ring = (float(np.median(p)) for p in self._sample(model, centre, bands))
        return _Probe((best[2], *bands), disc, ring, best[1], best[0])

    def _harmonic(self, profile: NDArray) -> float:
        """Amplitude of the second circular harmonic of a profile sampled at the 32 angles."""
        return float(abs(np.dot(profile - profile.mean(), self._e2)) * 2.0 / profile.size)

    # public API ---------------------------------------------------------------------------------------
    def untrackable_reason(self) -> str:
        """Why no depth of ``depth_range_m`` can be tracked ("" if some can): the marker's quiet-zone radius
        (fu R / Z, fv R / Z) is below ``min_ring_px`` at the far end or does not fit in the frame at the near end."""
        if self.scales:
            return ""
        cfg = self.config
        lo, hi = cfg.depth_range_m
        (u_lo, v_lo), (u_hi, v_hi) = (marker_ring_px(self.K_c, cfg.marker, z) for z in (lo, hi))
        return (f"marker not trackable at depths {lo:g}-{hi:g} m: its quiet zone would be {u_hi:.1f}x{v_hi:.1f} "
                f"to {u_lo:.1f}x{v_lo:.1f} px in radius (needs >= {cfg.min_ring_px:g} px and to fit in the "
                f"{cfg.width_px}x{cfg.height_px} frame)")

    # internals ----------------------------------------------------------------------------------------
    def _untrackable(self) -> str:
        return "" if self.scales else self.untrackable_reason()

    def _measure(self, img: NDArray[np.uint8], t_ns: int) -> tuple[TrackResult | None, str]:
        """Track from the last position if there is one, else (or if that fails) search the frame."""
        result, reason = None, ""
        if self._tracking and self._have_prev:
            result, reason = self._track(img, t_ns)
        if result is None:
            self._tracking = False
            result, why = self._acquire(img, t_ns)
            reason = f"{reason}; {why}" if reason else why
        return result, reason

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
        win = self._klt_window(self._scale)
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
        ok, ncc, xscore, scale, why = self._verify(img, refined, self._scale, _TRACK_SPREAD)
        if not ok:
            return None, why
        if 0.0 < dt < 0.5:
            self._vel = (refined - self._pos) / dt
        self._set_position(refined, scale, t_ns)
        pixel = (float(refined[0]), float(refined[1]))
        return self._result(t_ns, TrackQuality.TRACKED, pixel, fb, ncc, xscore), ""

    def _klt_window(self, scale: float) -> tuple[int, int]:
        """KLT window: ``window_px``, or less, so that it stays inside the quiet zone (side <= 1.8 R, odd, >= 5):
        a window reaching the table would follow the table when the marker moves over it."""
        inside = 2 * math.floor(0.9 * min(self._ring) * scale) + 1
        w = max(5, min(self.config.window_px, inside))
        return w, w

    def _refine(self, img: NDArray[np.uint8], p: NDArray, scale: float) -> NDArray | None:
        """cv2.cornerSubPix on the X-corner, then (``refinement = "symmetry"``) the point-symmetry fit. Where the
        X-corner's radius is below ``corner_min_radius_px`` cornerSubPix's window takes in the blurred ends of the
        X and can walk off by pixels: there both modes use the symmetry fit alone."""
        if min(self._xr) * scale < self.config.corner_min_radius_px:
            return self._symmetry_centre(img, p, scale)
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
        noise is a small fraction of cv2.cornerSubPix's on the small X-corner alone. Each step is cut to at most
        1 px (the first one overshoots from a start a few pixels off); a fit that ends more than half the
        quiet-zone radius from p has left the marker (None).
        """
        (hu, hv), w = self._symmetry_window(scale)
        c = np.array(p, dtype=float)
        reach = 0.5 * min(self._ring) * scale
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
            if not math.isfinite(norm):
                return None
            c += step if norm <= 1.0 else step / norm
            if norm < 2e-4:
                break
        return c if math.hypot(c[0] - p[0], c[1] - p[1]) <= reach else None

    def _sample(self, img: NDArray[np.uint8], p: NDArray, radii: list[tuple[float, float]]) -> NDArray:
        mx = np.array([p[0] + ru * self._cos for ru, _ in radii], np.float32)
        my = np.array([p[1] + rv * self._sin for _, rv in radii], np.float32)
        return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(float)

    def _verify(self, img: NDArray[np.uint8], p: NDArray, scale: float, spread: tuple[float, ...],
                threshold: float | None = None) -> tuple[bool, float, float, float, str]:
        """Template NCC (at least ``threshold``, default ``match_threshold``; at the best of the scales
        scale * spread), marker contrast and X-corner score at p; returns (ok, ncc, xscore, scale, reason).

        With the model marker's values on the probe's ellipses (black 0, white 1), the frame is modelled as
        I = b + C * model: C = (ring - disc) / (ring_m - disc_m) is the marker's contrast in DN, the X-corner
        score is the measured harmonic over C * x_harmonic_m (about 1 for the marker, 0 for a plain disc), the
        black level b must be at most ``max_black_to_white`` of the white level b + C, and the X-corner's mean
        must lie within 0.25 C of b + C * x_mean_m.
        """
        cfg = self.config
        best_ncc, best_scale = self._best_match(img, p, scale, spread)
        probe = self._probe(best_scale)
        prof = self._sample(img, p, list(probe.radii))
        x_prof, disc, ring = prof[0], float(np.median(prof[1])), float(np.median(prof[2]))
        contrast = (ring - disc) / max(probe.ring - probe.disc, 1e-6)
        ok_contrast = contrast >= cfg.min_marker_contrast_dn
        xscore = self._harmonic(x_prof) / (contrast * probe.x_harmonic) if ok_contrast else 0.0
        threshold = cfg.match_threshold if threshold is None else threshold
        if not best_ncc >= threshold:
            return False, best_ncc, xscore, best_scale, f"appearance NCC {best_ncc:.2f} below {threshold}"
        if not ok_contrast:
            return False, best_ncc, xscore, best_scale, f"marker contrast {contrast:.0f} DN too low"
        if not xscore >= cfg.x_corner_threshold:
            return False, best_ncc, xscore, best_scale, f"no X-corner (score {xscore:.2f})"
        black = disc - contrast * probe.disc
        if not black <= cfg.max_black_to_white * (black + contrast):
            why = f"black {black:.0f} DN too light for white {black + contrast:.0f}"
            return False, best_ncc, xscore, best_scale, why
        expected_mean = black + contrast * probe.x_mean
        if abs(float(x_prof.mean()) - expected_mean) > 0.25 * contrast:
            return False, best_ncc, xscore, best_scale, "X-corner not balanced"
        return True, best_ncc, xscore, best_scale, ""

    def _best_match(self, img: NDArray[np.uint8], p: NDArray, scale: float,
                    spread: tuple[float, ...]) -> tuple[float, float]:
        """(NCC, scale) of the best fine template at p among the scales scale * f, f in spread, kept within the
        measurable scales."""
        lo, hi = self._scale_limits
        best_ncc, best_scale = -2.0, scale
        for s in (scale * f for f in spread):
            s = min(max(s, lo), hi)
            ncc = self._ncc_at(img, p, self._fine(s))
            if ncc > best_ncc:
                best_ncc, best_scale = ncc, s
        return best_ncc, best_scale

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
        """Search the frame scale by scale: the scale nearest the last measured one (the nominal one before any
        measurement), then the next scales of the sweep over all the others, nearest first; the first peak that
        passes the full-resolution checks is the marker. Beyond those two scales and their best peaks a frame
        spends at most ``search_budget_px`` (`_search_cost`); the scales it does not reach stay first in the
        sweep for the next frame."""
        if not self._coarse:
            return None, "marker not found"
        nearest = sorted(self._coarse, key=lambda lt: abs(math.log(lt[1].scale / self._last_scale)))
        if not self._sweep:
            self._sweep = nearest[1:]
        levels = [img.astype(np.float32)]  # the Gaussian pyramid, built as far as a scale needs
        tried: list[tuple[float, float]] = []
        spent, why = 0.0, ""
        queue = [nearest[0], *self._sweep[:1]]  # searched whatever they cost
        del self._sweep[:1]
        while queue or self._sweep:
            level, t = queue[0] if queue else self._sweep[0]
            cost = self._search_cost(level, t.scale)
            if not queue and spent + cost > self.config.search_budget_px:
                break
            (queue if queue else self._sweep).pop(0)
            spent += cost
            check = self._search_cost(None, t.scale)
            for i, (u, v) in enumerate(self._peaks(levels, level, t)):
                if any(abs(u - a) < 3 and abs(v - b) < 3 for a, b in tried):
                    continue
                if i > 0 and spent + check > self.config.search_budget_px:
                    break
                tried.append((u, v))
                spent += check
                result, why = self._try_peak(img, np.array([u, v]), t.scale, 2**level, t_ns)
                if result is not None:
                    return result, ""
        return None, f"marker not found ({why})" if why else "marker not found"

    def _search_cost(self, level: int | None, scale: float) -> float:
        """Cost in pixels matched by cv2.matchTemplate (about 45 ns each): searching pyramid ``level``,
        W H / 4^L + 8192; with level None, checking one peak, 24576 + 8 per pixel of the symmetry fit's window
        (its fits and checks take about 1 ms plus 0.4 us per window pixel)."""
        cfg = self.config
        if level is not None:
            return cfg.width_px * cfg.height_px / 4**level + 8192.0
        (hu, hv), _ = self._symmetry_window(scale)
        return 24576.0 + 8.0 * (2 * hu + 3) * (2 * hv + 3)

    def _peaks(self, levels: list[NDArray[np.float32]], level: int, t: _Template) -> list[tuple[float, float]]:
        """Up to ``detect_candidates`` peaks (u, v) of the template's NCC on pyramid ``level``, in frame pixels,
        best first, each at least ``detect_threshold``. Level L (cv2.pyrDown L times) maps i to 2^L i."""
        cfg = self.config
        while len(levels) <= level:
            levels.append(cv2.pyrDown(levels[-1]))
        work, ds = levels[level], 2**level
        hw, hh = t.half
        if work.shape[0] <= 2 * hh + 1 or work.shape[1] <= 2 * hw + 1:
            return []
        res = cv2.matchTemplate(work, t.image, cv2.TM_CCOEFF_NORMED)
        np.nan_to_num(res, copy=False, nan=-1.0, posinf=-1.0, neginf=-1.0)
        peaks = []
        for _ in range(cfg.detect_candidates):
            _, val, _, loc = cv2.minMaxLoc(res)
            if val < cfg.detect_threshold:
                break
            peaks.append((float((loc[0] + hw) * ds), float((loc[1] + hh) * ds)))
            sx, sy = max(1, hw), max(1, hh)
            res[max(0, loc[1] - sy):loc[1] + sy + 1, max(0, loc[0] - sx):loc[0] + sx + 1] = -1.0
        return peaks

    def _try_peak(self, img: NDArray[np.uint8], p: NDArray, s: float, ds: int,
                  t_ns: int) -> tuple[TrackResult | None, str]:
        """Refine a coarse peak (found down-sampled by ds) and check it; the ACQUIRED result if it is the marker."""
        if not self._inside(p, s):
            return None, ""
        # the coarse peak is within a pixel or two of its level: the symmetry fit (which uses the whole marker)
        # pulls it in, then the configured refinement (the X-corner window is small)
        q = self._symmetry_centre(img, p, s)
        q = self._refine(img, q if q is not None else p, s)
        if q is None:
            return None, ""
        if float(np.hypot(*(q - p))) > 2.0 * ds + 2.0 or not self._inside(q, s):
            return None, ""
        ok, ncc, xscore, scale, why = self._verify(img, q, s, self._acquire_spread, self.config.acquire_match_threshold)
        if not ok:
            return None, why
        # velocity from the last measurement if it is recent and close (re-acquisition after a short loss)
        dt = (t_ns - self._t_pos_ns) * 1e-9 if self._t_pos_ns is not None else 0.0
        step = q - self._pos
        self._vel = step / dt if 0.0 < dt < 0.25 and float(np.hypot(*step)) < 60.0 else np.zeros(2)
        self._set_position(q, scale, t_ns)
        return self._result(t_ns, TrackQuality.ACQUIRED, (float(q[0]), float(q[1])), math.nan, ncc, xscore), ""

    def _set_position(self, q: NDArray, scale: float, t_ns: int) -> None:
        self._pos, self._scale, self._t_pos_ns = q, scale, t_ns
        self._last_scale = scale
        self._sweep = []  # the next search starts a new sweep from this scale
