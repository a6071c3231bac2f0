"""The corner tracker (``tracker.mode = "corner"``) on synthetic footage without the marker: a card with a
checkerboard corner, moved and turned along a known sub-pixel path over a textured table (cv2.warpAffine, lens
blur, Gaussian noise, seeded). Corner mode follows it to a few hundredths of a pixel where the marker tracker
reports LOST on every frame; it loses the corner while it is hidden, takes it again when it is back and does not
take another corner in its place; bad frames never raise; the config's corner mode is checked and built."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from hw_emulators.scene.renderer import MarkerPose, SceneRenderer, pose_matrix
from rt_pipeline.core.vision.corner_tracker import CornerTracker, CornerTrackerConfig
from rt_pipeline.core.vision.tracker import MarkerTracker, TrackQuality
from rt_pipeline.errors import ConfigError
from rt_pipeline.experiment.config import CONFIG_DIR, load_config
from rt_pipeline.experiment.tracking import check_tracker, corner_tracker_config, make_tracker, tracker_config

W, H = 640, 480
PERIOD_NS = 33_333_333
CARD = 120  # px, the moving card
CORNER = (CARD - 1) / 2.0  # the checker's corner in card pixels (between pixels 59 and 60)
K_C = [[560.98, 0.0, 303.91], [0.0, 749.54, 346.0], [0.0, 0.0, 1.0]]
NOISE_DN = 2.0


def texture(shape: tuple[int, int], rng: np.random.Generator, mean: float, std: float, sigma: float) -> np.ndarray:
    n = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma)
    return mean + std * n / n.std()


def card(rng: np.random.Generator, turned: bool = False) -> np.ndarray:
    """A textured card with a 2x2 checker of 80 px (20 / 170 DN) in its middle, lens-blurred by 1 px;
    ``turned``: the checker turned by 45 degrees (another corner with the same contrast)."""
    y, x = np.mgrid[0:CARD, 0:CARD].astype(np.float32) - CORNER
    c = texture((CARD, CARD), rng, 120.0, 8.0, 2.0)
    inner = (np.abs(x) < 40) & (np.abs(y) < 40)
    pattern = np.where(((x - y) * (x + y) if turned else x * y) > 0, 170.0, 20.0)
    c[inner] = pattern[inner]
    return cv2.GaussianBlur(c, (0, 0), 1.0)


def path(k: int) -> tuple[float, float, float]:
    """Frame k's corner pixel (u, v) and the card's turn (rad): up to about 3.5 px and 0.5 deg a frame."""
    u = 320.0 + 70.0 * math.sin(2 * math.pi * k / 150.0) + 0.37 * math.sin(0.9 * k)
    v = 240.0 + 50.0 * math.sin(2 * math.pi * k / 110.0 + 0.5) + 0.29 * math.cos(0.7 * k)
    return u, v, 0.3 * math.sin(2 * math.pi * k / 200.0)


class Footage:
    """Seeded frames of the card over a static textured table; ``frame(k)`` -> (image, true corner pixel)."""

    def __init__(self, seed: int = 1) -> None:
        rng = np.random.default_rng(seed)
        self.table = texture((H, W), rng, 100.0, 20.0, 1.5)
        self.card = card(rng)
        self.other = card(np.random.default_rng(seed + 100), turned=True)
        self.noise = np.random.default_rng(seed + 1)

    def frame(self, k: int, hidden: bool = False, swapped: bool = False) -> tuple[np.ndarray, tuple[float, float]]:
        u, v, th = path(k)
        c, s = math.cos(th), math.sin(th)
        R = np.array([[c, -s], [s, c]])
        A = np.hstack([R, (np.array([u, v]) - R @ np.array([CORNER, CORNER]))[:, None]])
        warped = cv2.warpAffine(self.other if swapped else self.card, A, (W, H), flags=cv2.INTER_CUBIC)
        alpha = cv2.warpAffine(np.ones((CARD, CARD), np.float32), A, (W, H), flags=cv2.INTER_LINEAR)
        img = self.table * (1.0 - alpha) + warped * alpha
        if hidden:  # a flat grey occluder of 100 x 100 px over the corner
            img[int(v) - 50:int(v) + 50, int(u) - 50:int(u) + 50] = 110.0
        img += NOISE_DN * self.noise.standard_normal(img.shape, dtype=np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8), (u, v)


def seeded(offset: tuple[float, float] = (4.0, -3.0), **options) -> CornerTracker:
    """A corner tracker seeded a few pixels off the corner of frame 0."""
    u, v, _ = path(0)
    return CornerTracker(CornerTrackerConfig(seed_px=(u + offset[0], v + offset[1]), **options), K_C)


def errors_px(results: list[tuple]) -> np.ndarray:
    return np.array([np.hypot(*np.subtract(r.pixel, true)) for r, true in results if r.ok])


# -- accuracy ----------------------------------------------------------------------------------------------
def test_corner_mode_tracks_footage_without_the_marker_within_a_tenth_of_a_pixel() -> None:
    footage, tracker = Footage(), seeded()
    results = []
    for k in range(300):
        image, true = footage.frame(k)
        results.append((tracker.update(image, k * PERIOD_NS), true))
    quality = [r.quality for r, _ in results]
    assert quality[0] == TrackQuality.ACQUIRED and set(quality[1:]) == {TrackQuality.TRACKED}
    e = errors_px(results)
    rms = float(np.sqrt(np.mean(e**2)))
    assert rms < 0.08 and e.max() < 0.25, (rms, e.max())  # measured: 0.045 px RMS, 0.11 px at most
    bias = np.mean([np.subtract(r.pixel, true) for r, true in results], axis=0)
    assert np.all(np.abs(bias) < 0.03), bias  # no drift: re-anchored on the corner every frame
    r = results[-1][0]
    assert r.normalised == pytest.approx(tracker.normalise(*r.pixel))
    assert r.appearance > 0.95 and r.fb_error_px < 0.2 and math.isnan(r.x_corner_score) and r.scale == 1.0
    assert tracker.counters == {"frames": 300, "tracked": 299, "acquired": 1, "lost": 0, "bad_frames": 0,
                                "missing": 0}
    assert tracker.strength_dn_px > 10.0


def test_the_marker_tracker_reports_lost_on_the_same_footage() -> None:
    cfg = load_config("exp1_set1")
    marker = MarkerTracker(tracker_config(cfg), np.array(cfg.camera.K_c))
    footage = Footage()
    for k in range(8):
        result = marker.update(footage.frame(k)[0], k * PERIOD_NS)
        assert result.quality == TrackQuality.LOST and "marker not found" in result.reason
        assert math.isnan(result.pixel[0])
    assert marker.lost == 8


def test_klt_alone_follows_the_corner_too() -> None:
    """``refine = False`` (no cornerSubPix re-anchoring): KLT's error accumulates, still within 0.3 px here."""
    footage, tracker = Footage(), seeded(refine=False)
    results = []
    for k in range(100):
        image, true = footage.frame(k)
        results.append((tracker.update(image, k * PERIOD_NS), true))
    e = errors_px(results)
    assert len(e) == 100 and e.max() < 0.3, e.max()


def test_corner_mode_follows_the_emulated_cameras_marker_by_its_x_corner() -> None:
    """The emulated camera's frames (lens blur, sensor noise, textured table) of the marker moving and turning at
    0.8 m, seeded a pixel off its centre: corner mode takes the X-corner, whose radius is only 5 x 7 px there
    (cornerSubPix converges on its smaller window), and follows it within 0.5 px of the true centre."""
    cfg = load_config("exp2_set1")
    renderer = SceneRenderer(cfg.camera.K_c_true)
    T = pose_matrix(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.8))

    def marker(k: int) -> MarkerPose:
        return MarkerPose((0.02 * math.sin(0.05 * k), 0.015 * math.cos(0.04 * k), 0.0), 0.01 * k)

    u0, v0 = renderer.marker_pixel(T, marker(0))
    tracker = CornerTracker(CornerTrackerConfig(seed_px=(u0 + 1.0, v0 - 1.0)), cfg.camera.K_c)
    results = [(tracker.update(renderer.render(k * PERIOD_NS, T, marker(k), seq=k).image, k * PERIOD_NS),
                renderer.marker_pixel(T, marker(k))) for k in range(60)]
    assert [r.quality for r, _ in results] == [TrackQuality.ACQUIRED] + [TrackQuality.TRACKED] * 59
    e = errors_px(results)
    assert float(np.sqrt(np.mean(e**2))) < 0.5 and e.max() < 1.0, (np.sqrt(np.mean(e**2)), e.max())


# -- loss and re-detection ---------------------------------------------------------------------------------
HIDDEN = range(60, 71)


@pytest.mark.parametrize("how", ["hidden", "swapped"])
def test_a_hidden_corner_is_lost_and_taken_again_when_it_is_back(how: str) -> None:
    """Hidden under a flat occluder, or replaced by another corner (the checker turned by 45 deg) while the card
    goes on moving: LOST on every frame of it (the other corner is not taken for the target: its patch does not
    match), ACQUIRED on the first frame after, within the same accuracy, then TRACKED."""
    footage, tracker = Footage(), seeded()
    results = []
    for k in range(100):
        image, true = footage.frame(k, hidden=how == "hidden" and k in HIDDEN, swapped=how == "swapped" and k in HIDDEN)
        results.append((tracker.update(image, k * PERIOD_NS), true))
    quality = [r.quality for r, _ in results]
    assert all(quality[k] == TrackQuality.LOST for k in HIDDEN)
    assert all(quality[k] == TrackQuality.TRACKED for k in range(1, HIDDEN[0]))
    back = HIDDEN[-1] + 1
    assert quality[back] == TrackQuality.ACQUIRED and set(quality[back + 1:]) == {TrackQuality.TRACKED}
    assert errors_px(results).max() < 0.25
    first_lost = results[HIDDEN[0]][0].reason
    assert ("forward-backward" in first_lost or "KLT" in first_lost) if how == "hidden" else "NCC" in first_lost
    assert tracker.lost == len(HIDDEN) and tracker.acquired == 2


def test_a_seed_without_a_corner_near_it_is_lost_until_one_is() -> None:
    """A seed on the plain table: LOST (nothing as strong as min_strength_dn_px) in every frame, searched again
    around the seed each time; the seed moved onto the corner finds it."""
    footage = Footage()
    tracker = CornerTracker(CornerTrackerConfig(seed_px=(40.0, 440.0), min_strength_dn_px=30.0), K_C)
    for k in range(3):
        result = tracker.update(footage.frame(k)[0], k * PERIOD_NS)
        assert result.quality == TrackQuality.LOST and "no corner near (40, 440)" in result.reason
    assert tracker.lost == 3


# -- frames ------------------------------------------------------------------------------------------------
def test_a_bad_frame_never_raises() -> None:
    footage, tracker = Footage(), seeded()
    image, _ = footage.frame(0)
    assert tracker.update(None, 0).quality == TrackQuality.NO_FRAME
    assert tracker.update(image[:100], 1).quality == TrackQuality.BAD_FRAME
    assert tracker.update(image.astype(np.float32), 2).quality == TrackQuality.BAD_FRAME
    blank = tracker.update(np.full((H, W), 128, np.uint8), 3)
    assert blank.quality == TrackQuality.LOST and "blank" in blank.reason
    bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    assert tracker.update(bgr, 4).quality == TrackQuality.ACQUIRED  # colour frames are converted
    assert tracker.counters == {"frames": 5, "tracked": 0, "acquired": 1, "lost": 1, "bad_frames": 2, "missing": 1}


def test_settings_out_of_range_are_refused() -> None:
    for bad in ({"seed_px": (700.0, 10.0)}, {"seed_px": (math.nan, 10.0)}, {"seed_px": (1.0,)},
                {"window_px": 20}, {"window_px": 481}, {"block_px": 4}, {"fb_threshold_px": 0.0},
                {"match_threshold": 1.0}):
        with pytest.raises(ValueError):
            CornerTrackerConfig(**bad)
    with pytest.raises(ValueError, match="K_c"):
        CornerTracker(CornerTrackerConfig(), None)


# -- the config --------------------------------------------------------------------------------------------
def corner_child(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "corner.toml"
    path.write_text(f'base = "{CONFIG_DIR / "exp2_set1.toml"}"\n\n[tracker]\nmode = "corner"\n{body}\n')
    return path


@pytest.mark.parametrize(("body", "words"), [
    ("", ["is not set", "[u, v]"]),
    ("seed_px = [640.0, 100.0]", ["[640.0, 100.0]", "640 x 480"]),
    ("seed_px = [100.0, -1.0]", ["[100.0, -1.0]"]),
], ids=["no seed", "right of the image", "above the image"])
def test_corner_mode_needs_a_seed_inside_the_image(tmp_path: Path, body: str, words: list[str]) -> None:
    path = corner_child(tmp_path, body)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert info.value.key == "tracker.seed_px" and str(path) in text and "\n" not in text
    for word in words:
        assert word in text, (word, text)


def test_corner_mode_is_built_from_the_config(tmp_path: Path) -> None:
    cfg = load_config(corner_child(tmp_path, "seed_px = [300.5, 200.0]\nseed_window_px = 61\nfb_threshold_px = 0.5"))
    tracker = make_tracker(cfg)
    assert isinstance(tracker, CornerTracker)
    c = tracker.config
    assert c == corner_tracker_config(cfg)
    assert (c.seed_px, c.seed_window_px, c.fb_threshold_px) == ((300.5, 200.0), 61, 0.5)
    assert (c.width_px, c.height_px, c.window_px, c.pyramid_levels) == (640, 480, cfg.tracker.window_px,
                                                                        cfg.tracker.pyramid_levels)
    assert np.array_equal(tracker.K_c, np.array(cfg.camera.K_c))
    assert check_tracker(cfg) is None  # no marker size to check
    far = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, camera_height_m=1.99),
                              bounds=dataclasses.replace(cfg.bounds, depth_m=(1.9, 2.0)))
    assert check_tracker(far) is None
    marker_cfg = load_config("exp2_set1")
    assert isinstance(make_tracker(marker_cfg), MarkerTracker)
