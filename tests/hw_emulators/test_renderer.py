"""The downward camera's renderer: hw_emulators.scene.renderer (projection, marker accuracy, sensor, blur)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from hw_emulators.scene.renderer import (
    Distractor,
    Frame,
    MarkerPose,
    SceneModel,
    SceneRenderer,
    SensorModel,
    camera_coordinates,
    plane_homography,
    pose_matrix,
    project_points,
)

K_TRUE = np.array([[551.9794, 0.0, 304.0282], [0.0, 737.5125, 331.5052], [0.0, 0.0, 1.0]])  # thesis, optimised
DOWN = np.diag([1.0, -1.0, -1.0])  # camera looking straight down (x_c = x, y_c = -y, z_c = -z)
IDEAL = SensorModel(noise=False, motion_blur=False)


def rot(w: np.ndarray) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(w, dtype=float).reshape(3, 1))
    return R


def random_pose(rng: np.random.Generator, tilt_rad: float = 0.3) -> np.ndarray:
    R = DOWN @ rot(rng.normal(size=3) * [tilt_rad, tilt_rad, 2.0])
    c = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.4, 1.5)])
    return pose_matrix(R, c)


def points_in_front(rng: np.random.Generator, T: np.ndarray, n: int) -> np.ndarray:
    """World points 0.3-2 m in front of the camera, within about +-35 deg of its axis."""
    depth = rng.uniform(0.3, 2.0, n)[:, None]
    r = np.column_stack([rng.uniform(-0.7, 0.7, n), rng.uniform(-0.5, 0.5, n), np.ones(n)]) * depth
    return r @ T[:3, :3].T + T[:3, 3]


@pytest.fixture(scope="module")
def ideal_renderer() -> SceneRenderer:
    return SceneRenderer(K_TRUE, sensor=IDEAL)


# -- projection -------------------------------------------------------------------------------------------
def test_projection_is_the_pinhole_model_to_1e9_px():
    rng = np.random.default_rng(0)
    for _ in range(50):
        T = random_pose(rng, tilt_rad=1.0)
        K = np.array([[rng.uniform(300, 900), 0.0, rng.uniform(250, 350)],
                      [0.0, rng.uniform(300, 900), rng.uniform(200, 300)], [0.0, 0.0, 1.0]])
        p = points_in_front(rng, T, 20)
        uv = project_points(K, None, T, p)
        R, c = T[:3, :3], T[:3, 3]
        for pw, (u, v) in zip(p, uv, strict=True):
            X, Y, Z = R.T @ (pw - c)  # Section 5.1: r = R^T (p - c)
            assert Z > 0
            assert abs(u - (K[0, 0] * X / Z + K[0, 2])) < 1e-9
            assert abs(v - (K[1, 1] * Y / Z + K[1, 2])) < 1e-9  # alpha f Y/Z + cy (Eq. 2-13)


def test_projection_with_distortion_matches_cv2_project_points():
    rng = np.random.default_rng(1)
    for _ in range(30):
        T = random_pose(rng, tilt_rad=1.0)
        dist = np.array([rng.uniform(-0.3, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-2e-3, 2e-3),
                         rng.uniform(-2e-3, 2e-3), rng.uniform(-0.05, 0.05)])
        p = points_in_front(rng, T, 40)
        ours = project_points(K_TRUE, dist, T, p)
        R_cw = T[:3, :3].T
        rvec, _ = cv2.Rodrigues(R_cw)
        tvec = -R_cw @ T[:3, 3]
        theirs, _ = cv2.projectPoints(p.reshape(-1, 1, 3), rvec, tvec, K_TRUE, dist)
        assert np.max(np.abs(ours - theirs.reshape(-1, 2))) < 1e-9


def test_points_behind_the_camera_are_nan():
    T = pose_matrix(DOWN, (0, 0, 0.8))
    uv = project_points(K_TRUE, None, T, [[0, 0, 0], [0, 0, 1.0]])
    assert np.all(np.isfinite(uv[0])) and np.all(np.isnan(uv[1]))


def test_plane_homography_agrees_with_point_projection():
    rng = np.random.default_rng(2)
    T = random_pose(rng)
    origin, e1 = np.array([0.1, -0.05, 0.02]), np.array([math.cos(0.4), math.sin(0.4), 0])
    e2 = np.array([-e1[1], e1[0], 0.0])
    H = plane_homography(K_TRUE, T, origin, e1, e2)
    ab = rng.uniform(-0.1, 0.1, (10, 2))
    h = np.column_stack([ab, np.ones(10)]) @ H.T
    world = origin + ab[:, :1] * e1 + ab[:, 1:] * e2
    assert np.allclose(h[:, :2] / h[:, 2:], project_points(K_TRUE, None, T, world), atol=1e-9)
    assert np.allclose(camera_coordinates(T, world)[:, 2], h[:, 2], atol=1e-12)  # K's last row is (0, 0, 1)


# -- the marker as rendered ----------------------------------------------------------------------------
def measured_centre(img: np.ndarray, guess: np.ndarray, renderer: SceneRenderer, depth: float) -> np.ndarray:
    """Centroid of 'darkness' (white - I) over an elliptical window that holds the black disc and lies inside
    the white quiet zone: the marker pattern is point-symmetric, so this is the rendered centre."""
    g = renderer.scene.marker
    s = renderer.sensor
    white = g.white_albedo * s.white_signal_e * s.gain_dn_per_e + s.black_level_dn
    ru = 0.5 * (g.disc_radius_m + g.ring_radius_m) * K_TRUE[0, 0] / depth
    rv = 0.5 * (g.disc_radius_m + g.ring_radius_m) * K_TRUE[1, 1] / depth
    x0, y0 = round(guess[0]), round(guess[1])
    h = math.ceil(max(ru, rv)) + 2
    ys, xs = np.mgrid[y0 - h:y0 + h + 1, x0 - h:x0 + h + 1]
    inside = ((xs - guess[0]) / ru) ** 2 + ((ys - guess[1]) / rv) ** 2 <= 1.0
    wgt = np.clip(white - img[y0 - h:y0 + h + 1, x0 - h:x0 + h + 1].astype(float), 0, None) * inside
    return np.array([(wgt * xs).sum() / wgt.sum(), (wgt * ys).sum() / wgt.sum()])


@pytest.mark.parametrize("seed", range(6))
def test_rendered_marker_centre_matches_the_projection(ideal_renderer, seed):
    rng = np.random.default_rng(10 + seed)
    R = DOWN @ rot([rng.normal(0, 0.004), rng.normal(0, 0.004), rng.uniform(-3, 3)])  # near-downward
    c = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.55, 1.0)])
    T = pose_matrix(R, c)
    marker = MarkerPose((c[0] + rng.uniform(-0.15, 0.15), c[1] + rng.uniform(-0.1, 0.1), 0.0), rng.uniform(0, 6.3))
    truth = ideal_renderer.marker_pixel(T, marker)
    frame = ideal_renderer.render(0, T, marker)
    assert frame.image.dtype == np.uint8 and frame.image.shape == (480, 640)
    err = measured_centre(frame.image, truth, ideal_renderer, c[2]) - truth
    assert np.hypot(*err) < 0.05, err


def test_rendered_marker_centre_with_distortion():
    dist = np.array([-0.08, 0.02, 2e-4, -3e-4, 0.0])
    r = SceneRenderer(K_TRUE, dist, sensor=IDEAL)
    T = pose_matrix(DOWN @ rot([0, 0, 0.3]), (0.0, 0.0, 0.8))
    for xy in [(0.0, 0.0), (0.15, 0.1), (-0.15, 0.05), (0.1, -0.08)]:
        marker = MarkerPose((*xy, 0.0), 0.5)
        truth = r.marker_pixel(T, marker)
        assert np.allclose(truth, project_points(K_TRUE, dist, T, [marker.position_m])[0])
        err = measured_centre(r.render(0, T, marker).image, truth, r, 0.8) - truth
        assert np.hypot(*err) < 0.05, (xy, err)


def test_the_marker_is_a_high_contrast_x_corner(ideal_renderer):
    """Its centre is a saddle: opposite quadrants alike, neighbouring ones differ by most of the contrast."""
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    img = ideal_renderer.irradiance(T, MarkerPose((0.0, 0.0, 0.0), 0.0))
    u, v = ideal_renderer.marker_pixel(T, MarkerPose((0.0, 0.0, 0.0)))
    g = ideal_renderer.scene.marker
    d = 0.5 * g.x_corner_radius_m * K_TRUE[0, 0] / 0.8 / math.sqrt(2)
    q = [img[round(v + sy * d), round(u + sx * d)] for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    assert abs(q[0] - q[2]) < 0.05 and abs(q[1] - q[3]) < 0.05
    assert abs(q[0] - q[1]) > 0.7 * (g.white_albedo - g.black_albedo)
    # quiet zone white, black disc black
    ring = 0.5 * (g.disc_radius_m + g.ring_radius_m) * K_TRUE[0, 0] / 0.8
    disc = 0.5 * (g.x_corner_radius_m + g.disc_radius_m) * K_TRUE[0, 0] / 0.8
    assert img[round(v), round(u + ring)] == pytest.approx(g.white_albedo, abs=0.02)
    assert img[round(v), round(u + disc)] == pytest.approx(g.black_albedo, abs=0.02)


def test_texture_is_band_limited_and_textured(ideal_renderer):
    T = pose_matrix(DOWN, (0.05, -0.02, 0.8))
    img = ideal_renderer.irradiance(T)
    assert 0.06 < float(img.std()) < 0.2  # texture for KLT
    spec = np.abs(np.fft.rfft2(img - img.mean())) ** 2
    fy = np.abs(np.fft.fftfreq(img.shape[0]))[:, None]
    fx = np.fft.rfftfreq(img.shape[1])[None, :]
    high = (np.maximum(fx, fy) > 0.35).astype(float)  # close to Nyquist (0.5 cycles/px)
    assert (spec * high).sum() / spec.sum() < 1e-3  # nothing to alias


def test_arm_links_are_drawn_as_dark_bars(ideal_renderer):
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    joints = np.array([[-0.25, -0.1, 0.0], [-0.05, -0.1, 0.0], [0.05, 0.05, 0.0]])
    with_arm = ideal_renderer.irradiance(T, None, joints)
    without = ideal_renderer.irradiance(T)
    mid = ideal_renderer.project(T, [0.5 * (joints[0] + joints[1])])[0]
    assert with_arm[round(mid[1]), round(mid[0])] == pytest.approx(ideal_renderer.scene.arm_albedo, abs=0.03)
    far = ideal_renderer.project(T, [[0.2, 0.15, 0.0]])[0]
    assert with_arm[round(far[1]), round(far[0])] == without[round(far[1]), round(far[0])]
    # the marker on the end effector is drawn over the arm
    m = MarkerPose(tuple(joints[2]))
    img = ideal_renderer.irradiance(T, m, joints)
    assert img[tuple(np.rint(ideal_renderer.marker_pixel(T, m)[::-1]).astype(int))] > 0.3  # X-corner centre


def test_distractors_are_printed_on_the_table():
    scene = SceneModel(distractors=(Distractor("disc", (0.1, 0.0)), Distractor("square", (-0.1, 0.0), 0.03)))
    r = SceneRenderer(K_TRUE, scene=scene, sensor=IDEAL)
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    img = r.irradiance(T)
    for x in (0.1, -0.1):
        u, v = r.project(T, [[x, 0.0, 0.0]])[0]
        assert img[round(v), round(u)] < 0.06
    with pytest.raises(ValueError, match="kind"):
        Distractor("star", (0, 0))


# -- sensor ---------------------------------------------------------------------------------------------
def test_noise_follows_shot_and_read_noise_and_is_seeded():
    sensor = SensorModel(motion_blur=False, seed=3)
    r = SceneRenderer(K_TRUE, sensor=sensor)
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    a = r.render(0, T, seq=1).image.astype(float)
    b = r.render(0, T, seq=2).image.astype(float)
    again = r.render(0, T, seq=1).image
    assert np.array_equal(again, a.astype(np.uint8))  # deterministic for (seed, seq)
    assert not np.array_equal(a, b)
    clean = SceneRenderer(K_TRUE, sensor=IDEAL).irradiance(T)
    electrons = clean * sensor.white_signal_e
    predicted = (sensor.gain_dn_per_e ** 2 * (electrons + sensor.read_noise_e ** 2)).mean() + 1.0 / 12.0
    measured = float(np.var(a - b) / 2.0)
    assert measured == pytest.approx(predicted, rel=0.08)
    mean_dn = sensor.gain_dn_per_e * electrons.mean() + sensor.black_level_dn
    assert a.mean() == pytest.approx(mean_dn, abs=0.3)


def test_poisson_shot_noise_has_the_same_variance():
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    g = SceneRenderer(K_TRUE, sensor=SensorModel(motion_blur=False, shot_noise="gaussian"))
    p = SceneRenderer(K_TRUE, sensor=SensorModel(motion_blur=False, shot_noise="poisson"))
    vg = np.var(g.render(0, T, seq=1).image.astype(float) - g.render(0, T, seq=2).image)
    vp = np.var(p.render(0, T, seq=1).image.astype(float) - p.render(0, T, seq=2).image)
    assert vp == pytest.approx(vg, rel=0.05)


def test_quantisation_saturation_and_black_level():
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    bright = SceneRenderer(K_TRUE, sensor=SensorModel(noise=False, motion_blur=False, illumination_e_per_s=2e7))
    img = bright.render(0, T).image
    assert img.max() == 255 and np.mean(img == 255) > 0.5  # clipped at the full well, saturated
    dark = SceneRenderer(K_TRUE, sensor=SensorModel(noise=False, motion_blur=False, illumination_e_per_s=0.0))
    assert np.all(dark.render(0, T).image == round(dark.sensor.black_level_dn))


def test_frame_carries_mid_exposure_time_and_sequence_number(ideal_renderer):
    f = ideal_renderer.render(123_456_789, pose_matrix(DOWN, (0, 0, 0.8)), seq=42)
    assert isinstance(f, Frame) and f.t_exposure_mid_ns == 123_456_789 and f.seq == 42


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="K must be"):
        SceneRenderer(np.eye(2))
    with pytest.raises(ValueError, match="distortion"):
        SceneRenderer(K_TRUE, dist=[1, 2, 3])
    with pytest.raises(ValueError, match="exposure_s"):
        SensorModel(exposure_s=0.0)
    r = SceneRenderer(K_TRUE, sensor=IDEAL)
    with pytest.raises(ValueError, match="4x4"):
        r.render(0, np.eye(3))


# -- motion blur ----------------------------------------------------------------------------------------
def test_motion_blur_smears_along_the_motion_and_keeps_the_mid_exposure_centre():
    v = 0.5  # m/s of the marker on the table: about 3.5 px during the 10 ms exposure
    sensor = SensorModel(noise=False, exposure_s=0.01)
    r = SceneRenderer(K_TRUE, sensor=sensor)
    T = pose_matrix(DOWN, (0.0, 0.0, 0.8))
    t_mid = 0.5

    def marker(t: float) -> MarkerPose:
        return MarkerPose((0.02 + v * (t - t_mid), 0.01, 0.0))

    blurred = r.render(int(t_mid * 1e9), lambda t: T, marker).image
    sharp = SceneRenderer(K_TRUE, sensor=SensorModel(noise=False, motion_blur=False, exposure_s=0.01)).render(
        int(t_mid * 1e9), T, marker(t_mid)).image
    truth = r.marker_pixel(T, marker(t_mid))
    err = measured_centre(blurred, truth, r, 0.8) - truth
    assert np.hypot(*err) < 0.05
    row = round(truth[1])

    def edge(img: np.ndarray) -> float:
        return float(np.abs(np.diff(img[row, round(truth[0]) - 25:round(truth[0]) + 25].astype(float))).max())

    assert edge(blurred) < 0.6 * edge(sharp)  # smeared along u
    col = round(truth[0]) + 2
    assert np.abs(blurred[row - 40:row - 20, col].astype(int) - sharp[row - 40:row - 20, col]).max() <= 1
    # explicit sub-exposure poses give the same frame as the callable with the same slices
    n = 8
    times = [t_mid + sensor.exposure_s * ((k + 0.5) / n - 0.5) for k in range(n)]
    listed = r.render(int(t_mid * 1e9), np.stack([T] * n), [marker(t) for t in times]).image
    from_fn = SceneRenderer(K_TRUE, sensor=SensorModel(noise=False, exposure_s=0.01, max_blur_step_px=1e-3,
                                                       max_sub_exposures=n)).render(int(t_mid * 1e9),
                                                                                    lambda t: T, marker).image
    assert np.abs(listed.astype(int) - from_fn).max() <= 1


def test_camera_motion_blurs_the_table():
    sensor = SensorModel(noise=False, exposure_s=0.01)
    r = SceneRenderer(K_TRUE, sensor=sensor)
    moving = r.render(0, lambda t: pose_matrix(DOWN, (1.0 * t, 0.0, 0.8)), None).image.astype(float)  # 7 px
    still = r.render(0, pose_matrix(DOWN, (0.0, 0.0, 0.8))).image.astype(float)
    ratio_u = np.abs(np.diff(moving, axis=1)).mean() / np.abs(np.diff(still, axis=1)).mean()
    ratio_v = np.abs(np.diff(moving, axis=0)).mean() / np.abs(np.diff(still, axis=0)).mean()
    assert ratio_u < 0.8 and ratio_v > ratio_u + 0.1  # smeared along the motion (u), much less across it


def test_sensor_noise_field_depends_only_on_seed_and_frame_whatever_the_prefetch():
    from hw_emulators.devices.camera import UnitNoise
    from hw_emulators.scene.renderer import unit_noise

    def fresh(seq: int) -> np.ndarray:  # drawn on this thread, without a prefetch
        return unit_noise(np.zeros((48, 64), np.float32), 7, seq)

    source = UnitNoise((48, 64), seed=7)
    for seq in (3, 4, 5, 9, 9, 2, 3):  # in order (prefetched), skipped, repeated, backwards
        got = source.get(seq)
        assert np.array_equal(got, fresh(seq)), seq
    field = fresh(4)
    assert abs(float(field.mean())) < 0.05 and abs(float(field.std()) - 1.0) < 0.05
    assert not np.array_equal(fresh(4), UnitNoise((48, 64), seed=8).get(4))
