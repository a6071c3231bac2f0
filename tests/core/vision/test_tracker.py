"""The marker tracker (KLT + re-anchoring, Section 2.4) on frames rendered by the emulated camera."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from hw_emulators.scene.renderer import Distractor, MarkerPose, SceneModel, SceneRenderer, SensorModel, pose_matrix
from rt_pipeline.core.vision.tracker import MarkerTracker, TrackerConfig, TrackQuality
from rt_pipeline.experiment.config import load_config
from rt_pipeline.launch.closed_form import make_camera, make_point

DOWN = np.diag([1.0, -1.0, -1.0])
FRAME_RATE_HZ = 30.0
T0_S = 0.01  # first frame time: keeps every sub-exposure at t >= 0 (the sampled trajectories start at 0)
IDEAL = SensorModel(noise=False, motion_blur=False)


def run_set(name: str, sensor: SensorModel, n_frames: int = 270) -> dict:
    """Render a thesis set through the emulated camera (true Kc) and track it (workstation Kc)."""
    cfg = load_config(name)
    camera = make_camera(cfg)
    point = make_point(cfg, camera)
    renderer = SceneRenderer(cfg.camera.K_c_true, sensor=sensor)
    tracker = MarkerTracker(TrackerConfig(), K_c=cfg.camera.K_c)

    def camera_pose(t: float) -> np.ndarray:
        R, c = camera.pose(t)
        return pose_matrix(R, c)

    def marker(t: float) -> MarkerPose:
        return MarkerPose(tuple(point.position(t, camera)), 0.0)

    errors, quality = [], []
    for k in range(n_frames):
        t = T0_S + k / FRAME_RATE_HZ
        frame = renderer.render(round(t * 1e9), camera_pose, marker, seq=k)
        result = tracker.update(frame.image, frame.t_exposure_mid_ns)
        quality.append(result.quality)
        if result.ok:
            errors.append(np.subtract(result.pixel, renderer.marker_pixel(camera_pose(t), marker(t))))
    e = np.array(errors)
    return {"rms": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))), "max": float(np.max(np.hypot(*e.T))),
            "quality": quality, "tracker": tracker, "errors": e}


# The suite runs three sets (one static target, two moving ones); all seven run with -m slow and in
# benchmarks/bench_vision.py --accuracy.
FAST_SETS = ["exp1_set1", "exp2_set2", "exp2_set3"]
SLOW_SETS = ["exp1_set2", "exp1_set3", "exp1_set4", "exp2_set1"]
ALL_SETS = [pytest.param(s, id=s) for s in FAST_SETS] + [pytest.param(s, id=s, marks=pytest.mark.slow)
                                                         for s in SLOW_SETS]


@pytest.mark.parametrize("name", ALL_SETS)
def test_tracks_every_frame_of_a_thesis_set(name):
    default = run_set(name, SensorModel())
    ideal = run_set(name, IDEAL)
    for run in (default, ideal):
        q = run["quality"]
        assert q[0] == TrackQuality.ACQUIRED
        assert all(x == TrackQuality.TRACKED for x in q[1:]), [x.name for x in q if x != TrackQuality.TRACKED]
        assert run["tracker"].tracked == len(q) - 1 and run["tracker"].lost == 0
    # noise and blur off: the renderer-tracker floor; no drift over the 270 frames (9 s)
    assert ideal["rms"] < 0.1 and ideal["max"] < 0.1
    # the renderer's own default sensor (bright scene, ideal lens) with the symmetry refinement: sub-pixel
    assert default["rms"] < 0.1
    late, early = default["errors"][-60:], default["errors"][:60]
    assert np.hypot(*(late.mean(axis=0) - early.mean(axis=0))) < 0.02  # no drift


def test_noise_changes_the_measurement():
    default = run_set("exp1_set1", SensorModel(), n_frames=30)
    ideal = run_set("exp1_set1", IDEAL, n_frames=30)
    assert not np.allclose(default["errors"], ideal["errors"], atol=1e-4)


@pytest.mark.parametrize("refinement", ["corner", "symmetry"])
def test_refinement_modes_are_sub_pixel(refinement):
    cfg = load_config("exp1_set1")
    r = SceneRenderer(cfg.camera.K_c_true)
    tracker = MarkerTracker(TrackerConfig(refinement=refinement), K_c=cfg.camera.K_c)
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    errs = []
    for k in range(20):
        m = MarkerPose((0.004 * k - 0.04, 0.003 * k - 0.03, 0.0), 0.1 * k)
        res = tracker.update(r.render(k * 33_333_333, T, m, seq=k).image, k * 33_333_333)
        assert res.ok
        errs.append(np.hypot(*np.subtract(res.pixel, r.marker_pixel(T, m))))
    assert max(errs) < (0.25 if refinement == "corner" else 0.05)


# -- loss and re-acquisition -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def k_true() -> np.ndarray:
    return np.array(load_config("exp1_set1").camera.K_c_true)


@pytest.fixture(scope="module")
def k_workstation() -> np.ndarray:
    return np.array(load_config("exp1_set1").camera.K_c)


def test_marker_leaving_the_image_and_coming_back(k_true, k_workstation):
    r = SceneRenderer(k_true)
    tracker = MarkerTracker(TrackerConfig(), K_c=k_workstation)
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    # the marker slides right at about 8 px per frame, leaves the image, turns and comes back
    xs = list(np.arange(0.30, 0.62, 0.012)) + list(np.arange(0.62, 0.30, -0.012))
    visible, outside, results = [], [], []
    for k, x in enumerate(xs):
        m = MarkerPose((float(x), 0.05, 0.0), 0.2)
        res = tracker.update(r.render(k * 33_333_333, T, m, seq=k).image, k * 33_333_333)
        visible.append(r.marker_fully_visible(T, m))
        outside.append(r.marker_fully_outside(T, m))
        results.append(res)
        if res.ok:
            assert np.hypot(*np.subtract(res.pixel, r.marker_pixel(T, m))) < 0.1  # never a wrong lock
    first_gone = visible.index(False)
    assert results[first_gone].quality == TrackQuality.LOST  # loss reported on the first frame it is not whole
    assert all(res.quality == TrackQuality.LOST for res, out in zip(results, outside, strict=True) if out)
    assert any(outside)
    back = next(k for k in range(first_gone, len(xs)) if visible[k] and not visible[k - 1])
    assert any(res.ok for res in results[back:back + 3]), [res.quality.name for res in results[back:back + 4]]
    assert all(res.ok for res in results[back + 3:])
    assert tracker.lost >= sum(outside)
    assert tracker.frames == len(xs) == tracker.tracked + tracker.acquired + tracker.lost


def test_does_not_lock_onto_similar_features(k_true, k_workstation):
    """Distractors in view: a disc with quiet zone but no X-corner (same size as the marker), a bare checker
    X-corner and a black square's plain corners. While the marker is gone every frame is LOST."""
    g = SceneModel().marker
    scene = SceneModel(distractors=(Distractor("disc", (0.13, 0.02), 2 * g.disc_radius_m),
                                    Distractor("checker", (0.12, 0.1), 0.02),
                                    Distractor("square", (0.13, -0.07), 0.03),
                                    Distractor("disc", (-0.1, -0.05), 2 * g.disc_radius_m, 0.7)))
    r = SceneRenderer(k_true, scene=scene)
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    tracker = MarkerTracker(TrackerConfig(), K_c=k_workstation)
    here = MarkerPose((0.06, 0.03, 0.0), 0.3)
    truth = r.marker_pixel(T, here)
    for k in range(45):
        present = k < 10 or k >= 30
        res = tracker.update(r.render(k * 33_333_333, T, here if present else None, seq=k).image, k * 33_333_333)
        if not present:
            assert res.quality == TrackQuality.LOST, (k, res)
        elif k in (0, 30):
            assert res.quality == TrackQuality.ACQUIRED
        else:
            assert res.quality == TrackQuality.TRACKED
        if res.ok:
            assert np.hypot(*np.subtract(res.pixel, truth)) < 0.1
    # a fresh tracker that has never seen the marker does not take a distractor for it either
    fresh = MarkerTracker(TrackerConfig(), K_c=k_workstation)
    for k in range(5):
        assert fresh.update(r.render(k, T, None, seq=k).image, k).quality == TrackQuality.LOST
    # the marker jumps out of view between two frames: the track is not kept on the texture left behind
    assert tracker.update(r.render(0, T, here, seq=100).image, 10**9).ok
    gone = MarkerPose((-0.8, 0.6, 0.0))
    assert r.marker_fully_outside(T, gone)
    assert tracker.update(r.render(0, T, gone, seq=101).image, 10**9 + 33_333_333).quality == TrackQuality.LOST


def test_bad_black_and_missing_frames_are_counted_and_survived(k_true, k_workstation):
    r = SceneRenderer(k_true)
    tracker = MarkerTracker(TrackerConfig(), K_c=k_workstation)
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))

    def frame(k: int) -> np.ndarray:
        return r.render(k * 33_333_333, T, MarkerPose((0.002 * k, 0.0, 0.0)), seq=k).image

    assert tracker.update(frame(0), 0).quality == TrackQuality.ACQUIRED
    assert tracker.update(frame(1), 1).quality == TrackQuality.TRACKED
    res = tracker.update(None, 2)
    assert res.quality == TrackQuality.NO_FRAME and tracker.missing == 1 and math.isnan(res.pixel[0])
    assert tracker.update(frame(3), 3).quality == TrackQuality.TRACKED  # the track survives a missing frame
    assert tracker.update(np.zeros((240, 320), np.uint8), 4).quality == TrackQuality.BAD_FRAME
    assert tracker.update(frame(5).astype(np.float32), 5).quality == TrackQuality.BAD_FRAME
    assert tracker.update(np.zeros((480, 640, 2), np.uint8), 6).quality == TrackQuality.BAD_FRAME
    assert tracker.update("not an image", 7).quality == TrackQuality.BAD_FRAME  # type: ignore[arg-type]
    assert tracker.bad_frames == 4
    assert tracker.update(frame(8), 8).quality == TrackQuality.TRACKED  # and bad frames
    black = tracker.update(np.zeros((480, 640), np.uint8), 9)
    assert black.quality == TrackQuality.LOST and tracker.lost == 1
    saturated = tracker.update(np.full((480, 640), 255, np.uint8), 10)
    assert saturated.quality == TrackQuality.LOST and tracker.lost == 2
    colour = cv2.cvtColor(frame(11), cv2.COLOR_GRAY2BGR)
    assert tracker.update(colour, 11).quality == TrackQuality.ACQUIRED  # BGR of the right size is accepted
    assert tracker.update(frame(12), 12).quality == TrackQuality.TRACKED
    c = tracker.counters
    assert c == {"frames": 13, "tracked": 4, "acquired": 2, "lost": 2, "bad_frames": 4, "missing": 1}
    assert sum(v for key, v in c.items() if key != "frames") == c["frames"]


def test_normalised_coordinates_use_kc_and_distortion(k_true, k_workstation):
    r = SceneRenderer(k_true)
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    img = r.render(0, T, MarkerPose((0.2, -0.1, 0.0))).image
    res = MarkerTracker(TrackerConfig(), K_c=k_workstation).update(img, 0)
    expected = np.linalg.solve(k_workstation, [res.pixel[0], res.pixel[1], 1.0])[:2]  # Kc^-1 [u, v, 1]
    assert np.allclose(res.normalised, expected, atol=1e-12)
    dist = np.array([-0.1, 0.01, 0.0, 0.0, 0.0])
    res_d = MarkerTracker(TrackerConfig(), K_c=k_workstation, dist=dist).update(img, 0)
    ref = cv2.undistortPoints(np.array([[res_d.pixel]], np.float64), k_workstation, dist,
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)).reshape(2)
    assert np.allclose(res_d.normalised, ref, atol=1e-9)
    assert not np.allclose(res_d.normalised, res.normalised, atol=1e-3)


def test_result_fields_and_config_validation(k_workstation):
    tracker = MarkerTracker(TrackerConfig(), K_c=k_workstation)
    res = tracker.update(None, 5)
    assert res.t_ns == 5 and not res.ok and res.reason
    with pytest.raises(ValueError, match="K_c"):
        MarkerTracker(TrackerConfig())
    with pytest.raises(ValueError, match="window_px"):
        TrackerConfig(window_px=20)
    with pytest.raises(ValueError, match="refinement"):
        TrackerConfig(refinement="magic")
    with pytest.raises(ValueError, match="depth_range_m"):
        TrackerConfig(depth_range_m=(1.0, 2.0))
