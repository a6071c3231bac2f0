"""What the downward-looking mvBlueFox-120a on the PUMA tool sees: a rendered 640x480 grey frame.

Pure (numpy + cv2): no I/O, no clock, no threads. The caller gives the true camera pose, the true intrinsics and
the marker's (and optionally the two-link arm's) pose; the renderer returns the 8-bit frame the camera would
deliver, with motion blur over the exposure and CCD noise.

Geometry (Jang 2012, Section 2.2). A world point p seen from a camera at pose ``T_world_camera`` = [R c; 0 1]
(world <- camera; camera z = optical axis, x along image u, y along image v) has camera coordinates
r = [X, Y, Z] = R^T (p - c) and, with zero distortion, pixel coordinates (Eq. 2-13)

    u = f X/Z + cx,   v = alpha f Y/Z + cy          (K = [[f, s, cx], [0, alpha f, cy], [0, 0, 1]], s = 0 in the thesis)

With a distortion vector (OpenCV order k1, k2, p1, p2, k3) the normalised point (x, y) = (X/Z, Y/Z) is first
distorted by the Brown-Conrady model cv2.projectPoints uses. Pixel centres are at integer coordinates (OpenCV's
convention, shared by cv2.cornerSubPix and cv2.calcOpticalFlowPyrLK).

Rendering. Every scene element is planar: a plane with origin O and in-plane unit axes e1, e2 maps its
coordinates (a, b) to pixels by the homography H = K R^T [e1 e2 (O - c)], so each plane is drawn with one
cv2.warpPerspective. With distortion the scene is first rendered into an ideal (pinhole) canvas that covers the
undistorted footprint of the sensor, then resampled once with cv2.remap through a precomputed map.

- Table: the plane z = ``table_height_m`` with a seeded, band-limited random texture (a sum of Gaussian-filtered
  noise octaves with standard deviations of 4, 10 and 25 mm). Its finest octave is 4 mm (about 2.8 px at 0.8 m),
  so bilinear point sampling at the sensor's pixel pitch (1.45 mm on the table at 0.8 m) does not alias, and KLT
  still finds texture everywhere.
- Marker (the thesis's fiducial, Figs. 5-3/5-4), planar, normal along world +z, yawed by ``yaw_rad`` about z:
  a white disc of radius 18 mm (the quiet zone that separates it from the table texture), on it a black disc of
  radius 12.5 mm, and in that a central X-corner of radius 7 mm: the two quadrants with a * b > 0 are white, the
  other two black (a, b are the marker's own axes, metres). The marker centre is the X-corner's saddle point (a
  projective invariant, found by cv2.cornerSubPix) and the centre of point symmetry of the whole pattern (found
  to about 0.01 px by a symmetry fit). White albedo 0.85, black 0.04. At 0.8 m and the thesis's Kc the three
  radii are about 4.8/6.5, 8.6/11.5 and 12.4/16.6 px (u/v; the calibrated Kc has alpha = 1.34). The size is
  chosen so that the whole marker stays in the image over all seven thesis paths (Experiment I set 1 brings the
  target to v = 22 px) and fits the two-link arm's end effector.
  The marker is drawn by 4x4 supersampling (a warpPerspective into a 4x ROI, then an exact 4x4 box average by
  cv2.resize INTER_AREA) from an analytically anti-aliased texture with 0.2 mm texels and premultiplied alpha;
  its rendered centre matches the pinhole projection of its 3-D centre to about 0.01 px.
- Two-link arm (optional): its links are dark bars (albedo 0.08, 40 mm wide) between consecutive joint
  positions, in the horizontal plane of the joints, drawn with anti-aliased sub-pixel polygons; the marker is
  drawn on top of them (it is mounted on the end effector).
- Distractors (optional, baked into the table texture): "disc" (the marker without its X-corner), "checker"
  (a bare 2x2 checkerboard X-corner without disc or ring) and "square" (a black square: four plain corners),
  to check that a tracker does not lock onto a similar-looking feature.

Sensor (`SensorModel`). The irradiance is averaged over sub-exposure poses spread evenly over the exposure
(motion blur from the camera's and the target's motion; with callables the number of slices follows the image
motion: 0.25 px steps for the marker, 1 px for the table), converted to photo-electrons (an albedo-1 surface
collects ``illumination_e_per_s * exposure_s`` electrons), clipped at the full well, given shot noise (Poisson;
by default its Gaussian approximation of equal variance, indistinguishable at the 640-13600 electrons of this
scene and far faster than numpy's Poisson sampler: cv2.randn, reseeded per frame from (seed, seq) so a frame is
reproducible) and Gaussian read noise, amplified by the gain, offset by the black level and quantised to 8 bits
with rounding and saturation.

Defaults are plausible for an mvBlueFox-120a (Sony ICX424 interline CCD, 7.4 um pixels, 640x480, global
shutter) in a lab: an 8 ms exposure (motion blur at the thesis's speeds is 0.1-0.7 px), a 20000 e- full well,
12 e- read noise, a gain of 255 DN per full well (0.01275 DN/e-), a black level of 2 DN, and a scene lit so that
an albedo-1 surface collects 16000 e- in the exposure (80 % of the full well). The marker's white is then about
175 DN (shot noise 1.5 DN), its black 10 DN (0.4 DN), the table's mid grey about 94 DN (1.1 DN), and the lens is
ideal. The experiment configs (camera section of configs/defaults.toml) set the pipeline's own, less kind,
sensor model: a dimmer scene with more gain and a lens PSF.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

PoseInput = ArrayLike | Sequence[ArrayLike] | Callable[[float], ArrayLike]


# -- geometry ---------------------------------------------------------------------------------------------
def pose_matrix(R: ArrayLike, c: ArrayLike) -> Array:
    """The 4x4 pose [R c; 0 1] (world <- camera) from a rotation and the camera centre in the world."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(c, dtype=float)
    return T


def _check_pose(T_world_camera: ArrayLike) -> Array:
    T = np.asarray(T_world_camera, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"camera pose must be a 4x4 matrix (world <- camera), got shape {T.shape}")
    return T


def _check_dist(dist: ArrayLike | None) -> Array:
    if dist is None:
        return np.zeros(5)
    d = np.asarray(dist, dtype=float).ravel()
    if d.size == 4:
        d = np.append(d, 0.0)
    if d.size != 5 or not np.all(np.isfinite(d)):
        raise ValueError(f"distortion must be 4 or 5 finite numbers (k1, k2, p1, p2[, k3]), got {dist!r}")
    return d


def camera_coordinates(T_world_camera: ArrayLike, points_world: ArrayLike) -> Array:
    """r = R^T (p - c) for world points p (n, 3) (Section 5.1's r_obj/cam)."""
    T = _check_pose(T_world_camera)
    p = np.atleast_2d(np.asarray(points_world, dtype=float))
    return (p - T[:3, 3]) @ T[:3, :3]


def distort_normalised(xy: ArrayLike, dist: ArrayLike | None) -> Array:
    """Brown-Conrady distortion of normalised coordinates (n, 2), OpenCV's order (k1, k2, p1, p2, k3)."""
    k1, k2, p1, p2, k3 = _check_dist(dist)
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([xd, yd])


def project_points(K: ArrayLike, dist: ArrayLike | None, T_world_camera: ArrayLike, points_world: ArrayLike) -> Array:
    """Pixels (n, 2) of world points through the pose, K and distortion (Eq. 2-13 plus distortion).

    With zero distortion this is exactly u = f X/Z + s Y/Z + cx, v = alpha f Y/Z + cy. Points at or behind the
    camera (Z <= 0) give NaN.
    """
    K = np.asarray(K, dtype=float)
    r = camera_coordinates(T_world_camera, points_world)
    z = r[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.where((z > 0.0)[:, None], r[:, :2] / z[:, None], np.nan)
    d = _check_dist(dist)
    if np.any(d):
        xy = distort_normalised(xy, d)
    u = K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2]
    v = K[1, 1] * xy[:, 1] + K[1, 2]
    return np.column_stack([u, v])


def plane_homography(K: ArrayLike, T_world_camera: ArrayLike, origin: ArrayLike, e1: ArrayLike,
                     e2: ArrayLike) -> Array:
    """H (3x3) with pixel ~ H [a, b, 1] for the plane point origin + a e1 + b e2 (pinhole, no distortion)."""
    T = _check_pose(T_world_camera)
    Rt = T[:3, :3].T
    M = np.column_stack([np.asarray(e1, float), np.asarray(e2, float), np.asarray(origin, float) - T[:3, 3]])
    return np.asarray(K, dtype=float) @ Rt @ M


# -- scene description -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class MarkerGeometry:
    """The fiducial marker (metres): white quiet-zone disc, black disc, central X-corner (see module doc)."""

    x_corner_radius_m: float = 0.007
    disc_radius_m: float = 0.0125
    ring_radius_m: float = 0.018
    white_albedo: float = 0.85
    black_albedo: float = 0.04

    def __post_init__(self) -> None:
        if not 0.0 < self.x_corner_radius_m < self.disc_radius_m < self.ring_radius_m:
            raise ValueError("marker radii must satisfy 0 < x_corner_radius_m < disc_radius_m < ring_radius_m")
        if not 0.0 <= self.black_albedo < self.white_albedo <= 1.0:
            raise ValueError("marker albedos must satisfy 0 <= black < white <= 1")


@dataclass(frozen=True)
class MarkerPose:
    """Marker centre in the world (m) and its yaw about world +z (rad); the marker plane is horizontal."""

    position_m: tuple[float, float, float]
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class Distractor:
    """A static feature printed on the table: "disc" (marker without X), "checker" (bare X-corner), "square"."""

    kind: str
    position_m: tuple[float, float]
    size_m: float = 0.025  # disc: black-disc diameter (the marker's by default); checker, square: side
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("disc", "checker", "square"):
            raise ValueError(f"distractor kind must be 'disc', 'checker' or 'square', got {self.kind!r}")
        if not self.size_m > 0.0:
            raise ValueError("distractor size_m must be positive")


@dataclass(frozen=True)
class SceneModel:
    """The work table, marker, arm and distractors (metres, albedo in [0, 1])."""

    table_height_m: float = 0.0
    table_half_extent_m: tuple[float, float] = (1.5, 1.5)
    table_texel_m: float = 0.0015
    texture_seed: int = 7
    texture_scales_m: tuple[float, ...] = (0.004, 0.010, 0.025)
    texture_weights: tuple[float, ...] = (0.45, 0.35, 0.20)
    texture_mean_albedo: float = 0.45
    texture_std_albedo: float = 0.12
    floor_albedo: float = 0.25
    marker: MarkerGeometry = field(default_factory=MarkerGeometry)
    marker_texel_m: float = 0.0002
    marker_supersample: int = 4
    arm_link_width_m: float = 0.04
    arm_albedo: float = 0.08
    distractors: tuple[Distractor, ...] = ()

    def __post_init__(self) -> None:
        if len(self.texture_scales_m) != len(self.texture_weights) or not self.texture_scales_m:
            raise ValueError("texture_scales_m and texture_weights must be non-empty and of equal length")
        if self.marker_supersample < 1:
            raise ValueError("marker_supersample must be >= 1")
        if not (self.table_texel_m > 0.0 and self.marker_texel_m > 0.0):
            raise ValueError("texel sizes must be positive")


@dataclass(frozen=True)
class SensorModel:
    """CCD exposure and noise (see the module docstring for the choice of defaults).

    ``illumination_e_per_s``: photo-electrons per second collected by an albedo-1 surface (scene brightness).
    ``shot_noise``: "gaussian" (variance = signal, fast) or "poisson" (exact, several times slower).
    ``max_blur_step_px``: sub-exposures of the marker are added until its image moves less than this between
    two of them (when poses are given as callables), up to ``max_sub_exposures``;
    ``max_background_blur_step_px`` is the same for the table (its finest texture detail is about 3 px wide, so
    a coarser step renders the same smear).
    ``optical_blur_sigma_px``: an optional Gaussian lens PSF (0 = ideal lens).
    """

    exposure_s: float = 0.008
    full_well_e: float = 20000.0
    illumination_e_per_s: float = 2.0e6
    read_noise_e: float = 12.0
    gain_dn_per_e: float = 255.0 / 20000.0
    black_level_dn: float = 2.0
    noise: bool = True
    shot_noise: str = "gaussian"
    motion_blur: bool = True
    max_blur_step_px: float = 0.25
    max_background_blur_step_px: float = 1.0
    max_sub_exposures: int = 8
    optical_blur_sigma_px: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.exposure_s > 0.0:
            raise ValueError("exposure_s must be positive")
        if not (self.full_well_e > 0.0 and self.illumination_e_per_s >= 0.0 and self.read_noise_e >= 0.0):
            raise ValueError("full_well_e must be positive, illumination and read noise non-negative")
        if not self.gain_dn_per_e > 0.0:
            raise ValueError("gain_dn_per_e must be positive")
        if self.shot_noise not in ("gaussian", "poisson"):
            raise ValueError(f"shot_noise must be 'gaussian' or 'poisson', got {self.shot_noise!r}")
        if self.max_sub_exposures < 1 or not (self.max_blur_step_px > 0.0 and self.max_background_blur_step_px > 0.0):
            raise ValueError("max_sub_exposures must be >= 1 and the blur steps positive")
        if self.optical_blur_sigma_px < 0.0:
            raise ValueError("optical_blur_sigma_px must be >= 0")

    @property
    def white_signal_e(self) -> float:
        """Electrons an albedo-1 surface collects in one exposure."""
        return self.illumination_e_per_s * self.exposure_s


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame: 8-bit grey image (H x W), exposure mid-time (ns) and sequence number."""

    image: NDArray[np.uint8]
    t_exposure_mid_ns: int
    seq: int


# -- textures (built once) -----------------------------------------------------------------------------
def _marker_albedo(a: Array, b: Array, g: MarkerGeometry) -> tuple[Array, Array]:
    """Albedo and coverage (alpha) of the marker at marker-plane points (a, b)."""
    r2 = a * a + b * b
    alpha = (r2 <= g.ring_radius_m**2).astype(np.float64)
    albedo = np.full_like(a, g.white_albedo)
    albedo[r2 <= g.disc_radius_m**2] = g.black_albedo
    x_white = (r2 <= g.x_corner_radius_m**2) & (a * b > 0.0)
    albedo[x_white] = g.white_albedo
    return albedo, alpha


def _supersampled_texture(n: int, texel: float, fn: Callable[[Array, Array], tuple[Array, Array]],
                          ss: int = 4) -> tuple[Array, Array]:
    """Texel averages of fn over an n x n grid centred on (0, 0), ss x ss samples per texel."""
    centre = (n - 1) / 2.0
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    idx = np.arange(n) - centre
    coords = ((idx[:, None] + offs[None, :]) * texel).ravel()  # n*ss sample coordinates, in texel order
    B, A = np.meshgrid(coords, coords, indexing="ij")  # rows -> b, columns -> a
    albedo, alpha = fn(A, B)
    prem = (albedo * alpha).reshape(n, ss, n, ss).mean(axis=(1, 3))
    cov = alpha.reshape(n, ss, n, ss).mean(axis=(1, 3))
    return prem, cov


def _band_limited_noise(shape: tuple[int, int], texel: float, scales: Sequence[float], weights: Sequence[float],
                        rng: np.random.Generator) -> Array:
    """Zero-mean, unit-variance sum of Gaussian-filtered white-noise octaves."""
    total = np.zeros(shape, dtype=np.float32)
    for scale, weight in zip(scales, weights, strict=True):
        sigma = scale / texel
        # coarse octaves are drawn on a coarser grid and upsampled (same statistics, far cheaper)
        step = max(1, int(sigma // 3))
        small = (math.ceil(shape[0] / step) + 2, math.ceil(shape[1] / step) + 2)
        noise = rng.standard_normal(small).astype(np.float32)
        noise = cv2.GaussianBlur(noise, (0, 0), sigma / step, borderType=cv2.BORDER_REFLECT)
        if step > 1:
            noise = cv2.resize(noise, (small[1] * step, small[0] * step), interpolation=cv2.INTER_CUBIC)
        noise = noise[: shape[0], : shape[1]]
        noise = (noise - noise.mean()) / max(float(noise.std()), 1e-12)
        total += np.float32(weight) * noise
    return (total - total.mean()) / max(float(total.std()), 1e-12)


def _distractor_fn(d: Distractor, g: MarkerGeometry) -> Callable[[Array, Array], tuple[Array, Array]]:
    def fn(a: Array, b: Array) -> tuple[Array, Array]:
        c, s = math.cos(d.yaw_rad), math.sin(d.yaw_rad)
        x = c * a + s * b
        y = -s * a + c * b
        half = d.size_m / 2.0
        if d.kind == "disc":  # black disc in a white ring, no X-corner
            r2 = x * x + y * y
            alpha = (r2 <= (half * g.ring_radius_m / g.disc_radius_m) ** 2).astype(float)
            albedo = np.where(r2 <= half * half, g.black_albedo, g.white_albedo)
        elif d.kind == "checker":  # a bare X-corner: 2x2 board of side size_m
            alpha = ((np.abs(x) <= half) & (np.abs(y) <= half)).astype(float)
            albedo = np.where(x * y > 0.0, g.white_albedo, g.black_albedo)
        else:  # black square: four plain corners
            alpha = ((np.abs(x) <= half) & (np.abs(y) <= half)).astype(float)
            albedo = np.full_like(a, g.black_albedo)
        return albedo, alpha

    return fn


def _table_texture_shape(sc: SceneModel) -> tuple[int, int]:
    hx, hy = sc.table_half_extent_m
    t = sc.table_texel_m
    return math.ceil(2 * hy / t) + 1, math.ceil(2 * hx / t) + 1


def table_texture(sc: SceneModel) -> NDArray[np.uint8]:
    """The table's albedo texture (uint8, albedo * 255, rows along y) with its distractors, for ``SceneRenderer``
    (built in about 0.3 s, then kept for the process)."""
    return _table_texture(sc)


@functools.lru_cache(maxsize=4)
def _table_texture(sc: SceneModel) -> NDArray[np.uint8]:
    hx, hy = sc.table_half_extent_m
    t = sc.table_texel_m
    ny, nx = _table_texture_shape(sc)
    rng = np.random.default_rng(sc.texture_seed)
    noise = _band_limited_noise((ny, nx), t, sc.texture_scales_m, sc.texture_weights, rng)
    albedo = np.clip(sc.texture_mean_albedo + sc.texture_std_albedo * noise, 0.05, 0.9).astype(np.float64)
    g = sc.marker
    for d in sc.distractors:  # composite each distractor (anti-aliased, 4x4 samples per texel)
        extent = d.size_m * (g.ring_radius_m / g.disc_radius_m if d.kind == "disc" else 0.75) + 2 * t
        n = math.ceil(2 * extent / t) | 1
        ci, cj = (d.position_m[0] + hx) / t, (d.position_m[1] + hy) / t
        i0, j0 = round(ci) - n // 2, round(cj) - n // 2
        if i0 < 0 or j0 < 0 or i0 + n > albedo.shape[1] or j0 + n > albedo.shape[0]:
            raise ValueError(f"distractor at {d.position_m} is not on the table")
        dx, dy = (i0 + n // 2 - ci) * t, (j0 + n // 2 - cj) * t  # patch centre minus distractor centre
        fn = _distractor_fn(d, g)
        prem, cov = _supersampled_texture(n, t, lambda a, b, fn=fn, dx=dx, dy=dy: fn(a + dx, b + dy))
        patch = albedo[j0:j0 + n, i0:i0 + n]
        patch[...] = prem + (1.0 - cov) * patch
    tex = np.clip(np.rint(albedo * 255.0), 0, 255).astype(np.uint8)
    tex.flags.writeable = False
    return tex


# -- renderer --------------------------------------------------------------------------------------------
def unit_noise(out: NDArray[np.float32], seed: int, seq: int) -> NDArray[np.float32]:
    """The standard-normal field of frame ``seq`` into ``out`` (float32), reproducible per (seed, seq): OpenCV's
    RNG of the calling thread, seeded for the frame (it is thread-local, so any thread draws the same field)."""
    cv2.setRNGSeed((int(seed) * 1_000_003 + int(seq)) & 0x7FFFFFFF)
    cv2.randn(out, 0.0, 1.0)
    return out


class _SyncNoise:
    """``unit_noise`` drawn when asked (the default; ``hw_emulators.devices.camera`` draws it a frame ahead)."""

    def __init__(self, shape: tuple[int, int], seed: int) -> None:
        self.seed = int(seed)
        self._buffer = np.zeros(shape, np.float32)

    def get(self, seq: int) -> NDArray[np.float32]:
        return unit_noise(self._buffer, self.seed, seq)


class SceneRenderer:
    """Renders frames of the downward camera; built once per camera (true K, distortion, scene, sensor)."""

    def __init__(self, K: ArrayLike, dist: ArrayLike | None = None, scene: SceneModel | None = None,
                 sensor: SensorModel | None = None, width_px: int = 640, height_px: int = 480,
                 table_texture: NDArray[np.uint8] | None = None) -> None:
        """``table_texture``: the scene's table texture made earlier (``table_texture(scene)``, e.g. kept on disk
        by the caller), else made here (about 0.3 s)."""
        K = np.array(K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K must be a finite 3x3 intrinsic matrix with positive focal lengths, got {K!r}")
        self.K = K
        self.dist = _check_dist(dist)
        self.scene = scene or SceneModel()
        self.sensor = sensor or SensorModel()
        self.width = int(width_px)
        self.height = int(height_px)
        if self.width < 16 or self.height < 16:
            raise ValueError("image must be at least 16 x 16 pixels")
        self._distorted = bool(np.any(self.dist))
        if self._distorted and K[0, 1] != 0.0:
            raise ValueError("a skewed K (K[0, 1] != 0) is supported only without distortion")
        self._build_canvas()
        self._build_table(table_texture)
        self._build_marker()
        self._acc = np.zeros((self._canvas_h, self._canvas_w), np.float32)
        self._tmp = np.zeros((self._canvas_h, self._canvas_w), np.uint8)
        self._noise = np.zeros((self.height, self.width), np.float32)
        self.unit_noise = _SyncNoise((self.height, self.width), self.sensor.seed)  # any object with get(seq)
        self._ref_px = np.array([[0, 0], [self.width - 1, 0], [0, self.height - 1], [self.width - 1, self.height - 1],
                                 [self.width / 2, self.height / 2]], dtype=float)
        self._ref_rays = np.column_stack([self._ref_px, np.ones(5)]) @ np.linalg.inv(self.K).T
        sensor = self.sensor
        electrons = np.minimum(np.arange(256) * (sensor.white_signal_e / 255.0), sensor.full_well_e)
        self._sigma_lut = (sensor.gain_dn_per_e * np.sqrt(electrons + sensor.read_noise_e**2)).astype(np.float32)

    # construction ----------------------------------------------------------------------------------
    def _build_canvas(self) -> None:
        """The ideal pinhole canvas (equal to the sensor without distortion) and the remap for distortion."""
        if not self._distorted:
            self._canvas_origin = (0, 0)
            self._canvas_w, self._canvas_h = self.width, self.height
            self._map1 = self._map2 = None
            self.K_canvas = self.K.copy()
            return
        us, vs = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        pts = np.column_stack([us.ravel(), vs.ravel()]).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        ideal = cv2.undistortPoints(pts, self.K, self.dist, P=self.K, criteria=criteria).reshape(-1, 2)
        if not np.all(np.isfinite(ideal)):
            raise ValueError("the distortion is not invertible over the image")
        ox = math.floor(ideal[:, 0].min()) - 2
        oy = math.floor(ideal[:, 1].min()) - 2
        self._canvas_origin = (ox, oy)
        self._canvas_w = math.ceil(ideal[:, 0].max()) + 3 - ox
        self._canvas_h = math.ceil(ideal[:, 1].max()) + 3 - oy
        if self._canvas_w > 4 * self.width or self._canvas_h > 4 * self.height:
            raise ValueError("the distortion is too strong: the ideal canvas would exceed 4x the sensor size")
        mx = (ideal[:, 0] - ox).reshape(self.height, self.width).astype(np.float32)
        my = (ideal[:, 1] - oy).reshape(self.height, self.width).astype(np.float32)
        self._map1, self._map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        self.K_canvas = self.K.copy()
        self.K_canvas[0, 2] -= ox
        self.K_canvas[1, 2] -= oy

    def _build_table(self, texture: NDArray[np.uint8] | None) -> None:
        sc = self.scene
        hx, hy = sc.table_half_extent_m
        # texture pixel (i, j) <-> table point (-hx + i texel, -hy + j texel)
        if texture is None:
            texture = _table_texture(sc)
        elif texture.dtype != np.uint8 or texture.shape != _table_texture_shape(sc):
            raise ValueError(f"table_texture must be uint8 of shape {_table_texture_shape(sc)}, got "
                             f"{texture.dtype} {texture.shape}")
        self._table_tex = texture
        t = sc.table_texel_m
        self._table_tex_to_plane = np.array([[t, 0.0, -hx], [0.0, t, -hy], [0.0, 0.0, 1.0]])

    def _build_marker(self) -> None:
        g = self.scene.marker
        t = self.scene.marker_texel_m
        n = math.ceil(2 * (g.ring_radius_m + 3 * t) / t) | 1
        prem, cov = _supersampled_texture(n, t, lambda a, b: _marker_albedo(a, b, g))
        # two single-channel textures: cv2.warpPerspective is much faster on one channel than on two
        self._marker_prem = np.ascontiguousarray(prem * 255.0, dtype=np.float32)
        self._marker_alpha = np.ascontiguousarray(cov, dtype=np.float32)
        c = (n - 1) / 2.0
        self._marker_tex_to_plane = np.array([[t, 0.0, -c * t], [0.0, t, -c * t], [0.0, 0.0, 1.0]])
        r = g.ring_radius_m
        self._marker_outline = np.array([[r, r], [-r, r], [-r, -r], [r, -r]], dtype=float)

    # projection ------------------------------------------------------------------------------------
    def project(self, T_world_camera: ArrayLike, points_world: ArrayLike) -> Array:
        """Pixels of world points in this camera (true K and distortion)."""
        return project_points(self.K, self.dist, T_world_camera, points_world)

    def marker_pixel(self, T_world_camera: ArrayLike, marker: MarkerPose) -> Array:
        """The true image of the marker centre, (u, v)."""
        return self.project(T_world_camera, [marker.position_m])[0]

    def marker_fully_visible(self, T_world_camera: ArrayLike, marker: MarkerPose, margin_px: float = 0.0) -> bool:
        """True if the whole marker (its white quiet zone) is inside the image (by margin_px)."""
        pts = self._marker_ring_points(marker)
        uv = self.project(T_world_camera, pts)
        if not np.all(np.isfinite(uv)):
            return False
        return bool(np.all(uv[:, 0] >= margin_px) and np.all(uv[:, 0] <= self.width - 1 - margin_px)
                    and np.all(uv[:, 1] >= margin_px) and np.all(uv[:, 1] <= self.height - 1 - margin_px))

    def marker_fully_outside(self, T_world_camera: ArrayLike, marker: MarkerPose) -> bool:
        """True if no part of the marker is inside the image."""
        uv = self.project(T_world_camera, self._marker_ring_points(marker))
        if not np.all(np.isfinite(uv)):
            return True
        return bool(uv[:, 0].max() < -0.5 or uv[:, 0].min() > self.width - 0.5
                    or uv[:, 1].max() < -0.5 or uv[:, 1].min() > self.height - 0.5)

    def _marker_ring_points(self, marker: MarkerPose) -> Array:
        ang = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
        r = self.scene.marker.ring_radius_m
        p = np.asarray(marker.position_m, dtype=float)
        return np.column_stack([p[0] + r * np.cos(ang), p[1] + r * np.sin(ang), np.full(ang.size, p[2])])

    # rendering -------------------------------------------------------------------------------------
    def irradiance(self, T_world_camera: ArrayLike, marker: MarkerPose | None = None,
                   arm_joints_m: ArrayLike | None = None) -> NDArray[np.float32]:
        """Noise-free albedo image (H x W, float32 in [0, 1]) at one instant (no blur, no sensor)."""
        img = self._expose([_check_pose(T_world_camera)], [marker], [arm_joints_m], [_check_pose(T_world_camera)],
                           [marker])
        return (img / np.float32(255.0)).astype(np.float32)

    def render(self, t_exposure_mid_ns: int, camera: PoseInput, marker: Any = None, arm_joints_m: Any = None,
               seq: int = 0) -> Frame:
        """The frame exposed around ``t_exposure_mid_ns``.

        ``camera``: a 4x4 pose (still), a sequence of 4x4 poses at sub-exposure times spread evenly over the
        exposure (slice centres), or a callable pose(t_s) -> 4x4 evaluated at t_s = t_ns * 1e-9.
        ``marker``: None (not in the scene), a MarkerPose, a sequence (same length as the camera sequence) or a
        callable t_s -> MarkerPose | None (also with a still camera). ``arm_joints_m``: None, a (k, 3) array of
        joint positions (base, elbow, end effector), a sequence of them, or a callable.
        """
        t_mid = int(t_exposure_mid_ns)
        bg_poses, bg_markers, bg_arms, mk_poses, mk_markers = self._sub_exposures(t_mid, camera, marker,
                                                                                  arm_joints_m)
        img = self._expose(bg_poses, bg_markers, bg_arms, mk_poses, mk_markers)
        return Frame(self._sensor_readout(img, int(seq)), t_mid, int(seq))

    def _sub_exposures(self, t_mid: int, camera: Any, marker: Any, arm: Any) -> tuple[list, list, list, list, list]:
        sensor = self.sensor
        if not callable(camera) and (callable(marker) or callable(arm)) and np.shape(camera) == (4, 4):
            fixed = _check_pose(camera)  # a still camera watching a moving target

            def camera(_t: float) -> Array:
                return fixed

        if not callable(camera):
            cam_arr = np.asarray(camera, dtype=float)
            if cam_arr.shape == (4, 4):
                poses = [cam_arr]
            elif cam_arr.ndim == 3 and cam_arr.shape[1:] == (4, 4) and cam_arr.shape[0] >= 1:
                poses = list(cam_arr)
            else:
                raise ValueError(f"camera must be a 4x4 pose, a sequence of them or a callable, got {cam_arr.shape}")
            n = len(poses) if sensor.motion_blur else 1
            if n != len(poses):  # blur off: the middle pose only
                poses = [poses[len(poses) // 2]]
            markers = self._per_slice(marker, n, len(cam_arr) if cam_arr.ndim == 3 else 1, "marker")
            arms = self._per_slice(arm, n, len(cam_arr) if cam_arr.ndim == 3 else 1, "arm_joints_m")
            return poses, markers, arms, poses, markers

        cache: dict[float, tuple[Array, Any, Any]] = {}

        def at(t_s: float) -> tuple[Array, Any, Any]:
            """Camera pose, marker and arm at t_s (each callable evaluated once per distinct time)."""
            hit = cache.get(t_s)
            if hit is None:
                hit = cache[t_s] = (_check_pose(camera(t_s)), marker(t_s) if callable(marker) else marker,
                                    arm(t_s) if callable(arm) else arm)
            return hit

        t_mid_s = t_mid * 1e-9
        if not sensor.motion_blur:
            T, m, a = at(t_mid_s)
            return [T], [m], [a], [T], [m]
        half = 0.5 * sensor.exposure_s
        (T0, m0, _), (T1, m1, _) = at(t_mid_s - half), at(t_mid_s + half)
        bg_disp = self._background_motion_px(T0, T1)
        mk_disp = bg_disp
        if m0 is not None and m1 is not None:
            uv = np.vstack([self.marker_pixel(T0, m0), self.marker_pixel(T1, m1)])
            if np.all(np.isfinite(uv)):
                mk_disp = float(np.hypot(*(uv[1] - uv[0])))
        n_max = sensor.max_sub_exposures
        n_bg = min(n_max, max(1, math.ceil(min(bg_disp, 1e6) / sensor.max_background_blur_step_px)))
        n_mk = min(n_max, max(1, math.ceil(min(mk_disp, 1e6) / sensor.max_blur_step_px)))

        def times(n: int) -> list[float]:
            return [t_mid_s + sensor.exposure_s * ((k + 0.5) / n - 0.5) for k in range(n)]

        bg = [at(t) for t in times(n_bg)]
        mk = [at(t) for t in times(n_mk)] if (m0 is not None or m1 is not None) else bg
        return [b[0] for b in bg], [b[1] for b in bg], [b[2] for b in bg], [x[0] for x in mk], [x[1] for x in mk]

    @staticmethod
    def _per_slice(value: Any, n: int, n_given: int, name: str) -> list:
        if value is None or isinstance(value, MarkerPose):
            return [value] * n
        if callable(value):
            raise ValueError(f"{name}: give a callable together with a callable camera pose")
        if name == "arm_joints_m":
            arr = np.asarray(value, dtype=float)
            if arr.ndim == 2:
                return [arr] * n
            seq = list(arr)
        else:
            seq = list(value)
        if len(seq) != n_given:
            raise ValueError(f"{name}: {len(seq)} sub-exposure values for {n_given} camera poses")
        return seq if n == len(seq) else [seq[len(seq) // 2]]

    def _background_motion_px(self, T0: Array, T1: Array) -> float:
        """Largest image motion, between two poses, of the table points seen at the image corners and centre."""
        rays = self._ref_rays @ T0[:3, :3].T  # viewing rays of the reference pixels, world frame (pose T0)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (self.scene.table_height_m - T0[2, 3]) / rays[:, 2]
        ok = np.isfinite(s) & (s > 0)
        if not np.any(ok):
            return 0.0
        r1 = (T0[:3, 3] + s[ok, None] * rays[ok] - T1[:3, 3]) @ T1[:3, :3]
        if np.any(r1[:, 2] <= 0):
            return math.inf
        uv1 = r1[:, :2] / r1[:, 2:3] @ self.K[:2, :2].T + self.K[:2, 2]
        return float(np.max(np.hypot(*(uv1 - self._ref_px[ok]).T)))

    def _expose(self, bg_poses: list, bg_markers: list, bg_arms: list, mk_poses: list,
                mk_markers: list) -> NDArray[np.float32]:
        """Irradiance (albedo * 255, float32, sensor size) averaged over the sub-exposures."""
        acc, tmp = self._acc, self._tmp
        n_bg = len(bg_poses)
        floor = float(np.clip(self.scene.floor_albedo * 255.0, 0, 255))
        table_origin = (0.0, 0.0, self.scene.table_height_m)
        for k, T in enumerate(bg_poses):
            H = plane_homography(self.K_canvas, T, table_origin, (1, 0, 0), (0, 1, 0)) @ self._table_tex_to_plane
            cv2.warpPerspective(self._table_tex, np.linalg.inv(H), (self._canvas_w, self._canvas_h), dst=tmp,
                                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=floor)
            if bg_arms[k] is not None:
                self._draw_arm(tmp, T, np.asarray(bg_arms[k], dtype=float))
            if k == 0:
                acc[...] = tmp
            else:
                cv2.accumulate(tmp, acc)
        if n_bg > 1:
            acc *= np.float32(1.0 / n_bg)
        if any(m is not None for m in mk_markers):
            self._composite_marker(acc, mk_poses, mk_markers)
        img = acc
        if self._distorted:
            img = cv2.remap(acc, self._map1, self._map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self.sensor.optical_blur_sigma_px > 0.0:
            img = cv2.GaussianBlur(img, (0, 0), self.sensor.optical_blur_sigma_px)
        return img

    def _draw_arm(self, img: NDArray[np.uint8], T: Array, joints: Array) -> None:
        if joints.ndim != 2 or joints.shape[1] != 3 or joints.shape[0] < 2:
            raise ValueError(f"arm joints must be a (k >= 2, 3) array of world positions, got {joints.shape}")
        half_w = 0.5 * self.scene.arm_link_width_m
        colour = float(np.clip(self.scene.arm_albedo * 255.0, 0, 255))
        for p, q in itertools.pairwise(joints):
            d = q[:2] - p[:2]
            length = float(np.hypot(*d))
            if length < 1e-9:
                continue
            d = d / length
            nrm = np.array([-d[1], d[0]])
            a = np.append(p[:2] - d * half_w, p[2])
            b = np.append(q[:2] + d * half_w, q[2])
            off = np.append(nrm * half_w, 0.0)
            corners = np.array([a + off, b + off, b - off, a - off])
            r = camera_coordinates(T, corners)
            if np.any(r[:, 2] <= 1e-3):
                continue
            uv = project_points(self.K_canvas, None, T, corners)
            if np.any(np.abs(uv) > 1e5):
                continue
            cv2.fillConvexPoly(img, np.rint(uv * 16.0).astype(np.int32), colour, lineType=cv2.LINE_AA, shift=4)

    def _composite_marker(self, acc: NDArray[np.float32], poses: list, markers: list) -> None:
        ss = self.scene.marker_supersample
        homs: list[Array | None] = []
        boxes = []
        for T, m in zip(poses, markers, strict=True):
            if m is None:
                homs.append(None)
                continue
            c, s = math.cos(m.yaw_rad), math.sin(m.yaw_rad)
            H = plane_homography(self.K_canvas, T, m.position_m, (c, s, 0.0), (-s, c, 0.0))
            if np.any(camera_coordinates(T, [m.position_m])[:, 2] <= 1e-3):
                homs.append(None)
                continue
            homs.append(H)
            corners = np.column_stack([self._marker_outline, np.ones(4)]) @ H.T
            uv = corners[:, :2] / corners[:, 2:3]
            boxes.append((uv.min(axis=0), uv.max(axis=0)))
        if not boxes:
            return
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        x0, y0 = max(0, math.floor(lo[0]) - 2), max(0, math.floor(lo[1]) - 2)
        x1, y1 = min(self._canvas_w, math.ceil(hi[0]) + 3), min(self._canvas_h, math.ceil(hi[1]) + 3)
        if x1 <= x0 or y1 <= y0:
            return
        w, h = x1 - x0, y1 - y0
        bg = acc[y0:y1, x0:x1].copy()
        out = np.zeros((h, w), np.float32)
        # canvas pixel u -> supersampled ROI pixel ss (u - x0 + 0.5) - 0.5
        S = np.array([[ss, 0.0, ss * (0.5 - x0) - 0.5], [0.0, ss, ss * (0.5 - y0) - 0.5], [0.0, 0.0, 1.0]])
        for H in homs:
            if H is None:
                out += bg
                continue
            Hinv = np.linalg.inv(S @ H @ self._marker_tex_to_plane)
            prem, alpha = (
                cv2.warpPerspective(tex, Hinv, (w * ss, h * ss), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
                for tex in (self._marker_prem, self._marker_alpha))
            if ss > 1:
                prem = cv2.resize(prem, (w, h), interpolation=cv2.INTER_AREA)
                alpha = cv2.resize(alpha, (w, h), interpolation=cv2.INTER_AREA)
            out += prem + (1.0 - alpha) * bg
        acc[y0:y1, x0:x1] = out * np.float32(1.0 / len(homs))

    def _sensor_readout(self, irradiance_dn: NDArray[np.float32], seq: int) -> NDArray[np.uint8]:
        """Electrons, shot and read noise, gain, black level, 8-bit quantisation (rounding, saturation).

        ``irradiance_dn`` is albedo * 255 (float32). Signal in DN = k * irradiance with k = gain * white_e / 255.
        The noise standard deviation gain * sqrt(signal_e + read_e^2) is looked up per pixel from the irradiance
        rounded to 1/255 (cv2.LUT; the error of sigma this makes is below 0.5 %), the signal itself is not rounded.
        """
        s = self.sensor
        k = s.gain_dn_per_e * s.white_signal_e / 255.0
        irr = irradiance_dn
        if s.white_signal_e > s.full_well_e:  # the brightest surfaces saturate the pixel wells
            irr = cv2.min(irr, s.full_well_e * 255.0 / s.white_signal_e)
        if not s.noise:
            return cv2.addWeighted(irr, k, irr, 0.0, s.black_level_dn, dtype=cv2.CV_8U)
        if s.shot_noise == "poisson":
            rng = np.random.default_rng((s.seed, seq))
            e = rng.poisson(irr.astype(np.float64) * (s.white_signal_e / 255.0)).astype(np.float32)
            noise = rng.standard_normal(e.shape, dtype=np.float32)
            noise *= np.float32(s.read_noise_e)
            return cv2.addWeighted(e, s.gain_dn_per_e, noise, s.gain_dn_per_e, s.black_level_dn, dtype=cv2.CV_8U)
        level = cv2.convertScaleAbs(irr)  # irradiance rounded to 0..255, the index of the sigma table
        sigma = cv2.LUT(level, self._sigma_lut)
        cv2.multiply(self.unit_noise.get(seq), sigma, dst=self._noise)
        return cv2.addWeighted(irr, k, self._noise, 1.0, s.black_level_dn, dtype=cv2.CV_8U)
