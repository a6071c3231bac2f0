"""The marker tracker over the depth range the config's bounds allow: the marker is found and tracked at every
depth where it is large enough to measure, LOST (never an exception) where it is not, on any frame content."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from hw_emulators.devices.camera import sensor_model
from hw_emulators.scene.renderer import MarkerPose, SceneRenderer, SensorModel, pose_matrix
from rt_pipeline.core.vision import tracker as tracker_module
from rt_pipeline.core.vision.tracker import MarkerTracker, TrackerConfig, TrackQuality, trackable_depth_m
from rt_pipeline.experiment.config import CONFIG_DIR, ExperimentConfig, load_config
from rt_pipeline.experiment.tracking import check_tracker, tracker_config

DOWN = np.diag([1.0, -1.0, -1.0])
PERIOD_NS = 33_333_333


@pytest.fixture(scope="module")
def cfg() -> ExperimentConfig:
    return load_config("exp2_set1")


def at_height(cfg: ExperimentConfig, height_m: float) -> ExperimentConfig:
    return dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, camera_height_m=height_m))


@pytest.fixture(scope="module")
def renderers(cfg: ExperimentConfig) -> dict[str, SceneRenderer]:
    """The renderer's own sensor (ideal lens) and the config's (lens blur 1.2 px, dim scene, noise)."""
    config_sensor = sensor_model(dataclasses.asdict(cfg.camera), seed=3)
    return {"ideal": SceneRenderer(cfg.camera.K_c_true, sensor=SensorModel()),
            "config": SceneRenderer(cfg.camera.K_c_true, sensor=config_sensor)}


def track(tracker: MarkerTracker, renderer: SceneRenderer, depth_m: float, n: int) -> list[tuple]:
    """n frames of the marker drifting and turning below a camera at depth_m: (result, true pixel) each."""
    T = pose_matrix(DOWN, (0.0, 0.0, depth_m))
    out = []
    for k in range(n):
        m = MarkerPose((0.03 * depth_m * math.sin(0.3 * k), 0.02 * depth_m * math.cos(0.25 * k), 0.0), 0.15 * k)
        t_ns = k * PERIOD_NS
        out.append((tracker.update(renderer.render(t_ns, T, m, seq=k).image, t_ns), renderer.marker_pixel(T, m)))
    return out


# -- the depth range reaches the tracker ------------------------------------------------------------------
def test_tracker_config_takes_the_depth_bounds_and_the_camera_height(tmp_path: Path) -> None:
    path = tmp_path / "bounds.toml"
    path.write_text(f'base = "{CONFIG_DIR / "exp2_set1.toml"}"\n[scene]\ncamera_height_m = 0.9\n'
                    "[bounds]\ndepth_m = [0.4, 1.6]\n")
    tc = tracker_config(load_config(path))
    assert tc.depth_range_m == (0.4, 1.6) and tc.nominal_depth_m == 0.9
    tracker = MarkerTracker(tc, load_config(path).camera.K_c)
    # template scales nominal / Z: from 0.9 / 1.6 to 0.9 / 0.4, geometric, through the nominal scale 1
    s = np.array(tracker.scales)
    assert s[0] == pytest.approx(0.9 / 1.6, rel=0.1) and s[-1] == pytest.approx(0.9 / 0.4, rel=0.1)
    assert np.all(s[1:] / s[:-1] <= tc.scale_step + 1e-9) and np.any(np.isclose(s, 1.0))
    # a camera height outside the bounds widens the range instead of failing
    wide = tracker_config(at_height(load_config(path), 1.9))
    assert wide.depth_range_m == (0.4, 1.9) and wide.nominal_depth_m == 1.9


def test_template_sizes_follow_kc_and_depth(cfg: ExperimentConfig) -> None:
    """The marker's quiet zone images to fu R / Z by fv R / Z px; the tracker's templates have that size."""
    for z in (0.35, 1.8):
        tracker = MarkerTracker(tracker_config(at_height(cfg, z)), cfg.camera.K_c)
        expected = np.array([cfg.camera.K_c[0][0], cfg.camera.K_c[1][1]]) * tracker.config.marker.ring_radius_m / z
        template = tracker._fine(1.0)
        assert np.allclose(template.half, np.ceil(0.95 * expected), atol=1)


# -- tracking across the bounds ---------------------------------------------------------------------------
@pytest.mark.parametrize("depth_m", [0.3, 0.45, 0.8, 1.3, 2.0])
def test_tracks_the_marker_at_any_depth_within_the_bounds(cfg: ExperimentConfig, renderers: dict[str, SceneRenderer],
                                                          depth_m: float) -> None:
    for name, renderer in renderers.items():
        tracker = MarkerTracker(tracker_config(at_height(cfg, depth_m)), cfg.camera.K_c)
        runs = track(tracker, renderer, depth_m, 6)
        assert runs[0][0].quality == TrackQuality.ACQUIRED, (name, runs[0][0].reason)
        assert all(res.quality == TrackQuality.TRACKED for res, _ in runs[1:]), (name, [r.reason for r, _ in runs])
        errors = [math.dist(res.pixel, truth) for res, truth in runs]
        assert max(errors) < 0.5, (name, errors)


def test_finds_a_marker_far_from_the_nominal_depth(cfg: ExperimentConfig, renderers: dict[str, SceneRenderer]) -> None:
    """Camera height 0.8 m, marker 1.8 m away (inside the bounds): the sweep over the scales reaches it."""
    tracker = MarkerTracker(tracker_config(cfg), cfg.camera.K_c)
    runs = track(tracker, renderers["config"], 1.8, 10)
    first = next(k for k, (res, _) in enumerate(runs) if res.ok)
    assert first <= 6 and all(res.ok for res, _ in runs[first:])
    assert max(math.dist(res.pixel, truth) for res, truth in runs[first:]) < 0.5


def test_no_lock_on_the_table_at_any_depth(cfg: ExperimentConfig, renderers: dict[str, SceneRenderer]) -> None:
    renderer = renderers["config"]
    rng = np.random.default_rng(4)
    for depth_m in (0.3, 0.8, 1.4, 2.0):
        tracker = MarkerTracker(tracker_config(at_height(cfg, depth_m)), cfg.camera.K_c)
        for k in range(3):
            T = pose_matrix(DOWN, (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), depth_m))
            res = tracker.update(renderer.render(k * PERIOD_NS, T, None, seq=k).image, k * PERIOD_NS)
            assert res.quality == TrackQuality.LOST, (depth_m, k, res)


def test_acquisition_cost_per_frame_is_bounded(cfg: ExperimentConfig, renderers: dict[str, SceneRenderer],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the marker a frame searches at most search_budget_px of image beyond its first two scales,
    whatever the depth range; the sweep over the shipped bounds reaches every scale within 10 frames."""
    searched: list[int] = []
    templates: set[int] = set()
    match = cv2.matchTemplate

    def counting(image: np.ndarray, templ: np.ndarray, method: int) -> np.ndarray:
        searched[-1] += image.shape[0] * image.shape[1]
        templates.add(id(templ))
        return match(image, templ, method)

    monkeypatch.setattr(tracker_module.cv2, "matchTemplate", counting)
    frame = renderers["config"].render(0, pose_matrix(DOWN, (0.0, 0.0, 0.8)), None).image
    for depth_range, frames in (((0.3, 2.0), 10), ((0.05, 100.0), 5)):
        tc = TrackerConfig(depth_range_m=depth_range, refinement="corner")
        tracker = MarkerTracker(tc, cfg.camera.K_c)
        templates.clear()
        for _ in range(frames):
            searched.append(0)
            assert tracker.update(frame, 0).quality == TrackQuality.LOST
            assert searched[-1] <= tc.search_budget_px + 2 * tc.width_px * tc.height_px
        if depth_range == (0.3, 2.0):
            assert templates == {id(t.image) for _, t in tracker._coarse}


# -- where the marker cannot be measured ------------------------------------------------------------------
def test_untrackable_depths_give_lost_not_an_exception(cfg: ExperimentConfig,
                                                      renderers: dict[str, SceneRenderer]) -> None:
    K = cfg.camera.K_c
    frame = renderers["config"].render(0, pose_matrix(DOWN, (0.0, 0.0, 8.0)), MarkerPose((0.0, 0.0, 0.0))).image
    far = MarkerTracker(TrackerConfig(nominal_depth_m=8.0, depth_range_m=(5.0, 10.0)), K)  # quiet zone ~1 px
    assert far.scales == () and trackable_depth_m(far.config, K) is None
    res = far.update(frame, 0)
    assert res.quality == TrackQuality.LOST and "not trackable" in res.reason
    near = MarkerTracker(TrackerConfig(nominal_depth_m=0.03, depth_range_m=(0.02, 0.04)), K)  # larger than the frame
    assert near.update(frame, 0).quality == TrackQuality.LOST
    # a range that is trackable only in part is clipped to that part
    lo, hi = trackable_depth_m(TrackerConfig(depth_range_m=(0.01, 100.0)), K)
    assert 0.05 < lo < 0.1 and 2.0 < hi < 3.0


def test_check_tracker_names_the_key_that_makes_the_marker_unmeasurable(cfg: ExperimentConfig) -> None:
    assert check_tracker(cfg) is None
    for h in (0.3, 1.3, 2.0):
        assert check_tracker(at_height(cfg, h)) is None
    for h in (0.05, 3.0, 10.0):
        reason = check_tracker(at_height(cfg, h))
        assert reason is not None and reason.startswith("scene.camera_height_m") and "\n" not in reason
    far_bounds = dataclasses.replace(cfg, bounds=dataclasses.replace(cfg.bounds, depth_m=(3.0, 100.0)))
    assert check_tracker(far_bounds).startswith("bounds.depth_m")


@pytest.mark.parametrize("depth_m", [0.1, 2.0])
def test_no_frame_content_makes_the_tracker_raise(cfg: ExperimentConfig, renderers: dict[str, SceneRenderer],
                                                  depth_m: float) -> None:
    """Each odd frame comes right after a frame of the marker, so it meets the tracking path, then the search."""
    tracker = MarkerTracker(tracker_config(at_height(cfg, depth_m)), cfg.camera.K_c)
    rng = np.random.default_rng(0)
    H, W = cfg.camera.height_px, cfg.camera.width_px
    marker = renderers["config"].render(0, pose_matrix(DOWN, (0.0, 0.0, depth_m)), MarkerPose((0.0, 0.0, 0.0))).image
    checker = ((np.indices((H, W)) // 7).sum(axis=0) % 2 * 255).astype(np.uint8)
    odd = [
        np.zeros((H, W), np.uint8), np.full((H, W), 255, np.uint8), rng.integers(0, 256, (H, W), dtype=np.uint8),
        checker, np.asfortranarray(marker), marker[::-1], np.roll(marker, (H // 2, W // 2 - 5), axis=(0, 1)),
        np.where(np.arange(W) < W // 2, marker, 0).astype(np.uint8), np.zeros((0, 0), np.uint8),
        np.zeros((1, 1), np.uint8), np.zeros((H, W, 2), np.uint8), rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        rng.integers(0, 256, (H, W, 4), dtype=np.uint8), marker[:, :, None], marker.astype(np.float32),
        marker.astype(np.uint16), np.full((H, W), np.nan), marker > 100, [[1, 2], [3, 4]], "frame", None,
    ]
    for k, frame in enumerate(x for f in odd for x in (marker, f)):
        res = tracker.update(frame, k * PERIOD_NS)
        assert isinstance(res.quality, TrackQuality)
        assert res.ok == bool(np.all(np.isfinite(res.pixel)))
        if k % 2 == 0:
            assert res.ok, (depth_m, k // 2, res.reason)
    c = tracker.counters
    assert sum(v for key, v in c.items() if key != "frames") == c["frames"] == 2 * len(odd)
