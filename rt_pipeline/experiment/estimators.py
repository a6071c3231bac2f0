"""The estimator factory: every estimator the workstation can run, built from the config alone.

Names (``observer.estimator``, and ``--estimator`` / ``--estimators`` of every ``rtp`` command):

* ``thesis``: the UIO of Eq. 3-5 with the set's printed K and Y (Section 5.2, ``[thesis]``);
* ``lmi``: the UIO with K and Y from the LMI of Eq. 3-23 (``observer.a_matrix``, ``observer.beta``, ``uub``);
* ``scheduled``: the UIO with gains scheduled on the measured velocities over the set's motion box, one common
  Lyapunov matrix for every vertex (``core.design.polytopic``; quadratic stability under any variation of the
  velocities inside the box);
* ``riccati`` (the default): the UIO with its gain K(t) from the Riccati equation of its decoupled error system
  (``core.observers.riccati``): A(t) from the measured velocities and the estimate, the noise from the sensor
  model; the unknown input stays decoupled (M D = 0), so it is not told whether the target moves; in the UUB case
  it decouples the image axis the camera moves slower along (``decoupled_D``);
* ``ekf``: an extended Kalman filter on the same state (``core.observers.ekf``) whose noise comes from the sensor
  model: pixel noise ``camera.pixel_noise_px``, velocity noise ``VELOCITY_NOISE``, and for a moving target a
  random-walk target velocity along the direction the riccati UIO decouples (it is not told how the target moves).

Each is an ``Estimator`` (``core.observers.interface``). A set for which one cannot be built raises
``DesignError`` (the LMI, a rank condition) or ``EstimatorUnavailableError`` (saying why).
"""

from __future__ import annotations

from collections.abc import Callable

from rt_pipeline.core.design.polytopic import PolytopeOptions, VelocityBox, design_polytopic
from rt_pipeline.core.design.uio_matrices import ObserverMatrices
from rt_pipeline.core.observers.ekf import EKFOptions, ExtendedKalmanFilter, target_axes_from_D
from rt_pipeline.core.observers.interface import Estimator, GainPolicy
from rt_pipeline.core.observers.riccati import RiccatiGains, RiccatiOptions
from rt_pipeline.core.observers.scheduled import ScheduledGains
from rt_pipeline.core.observers.uio import UnknownInputObserver
from rt_pipeline.errors import EstimatorUnavailableError, PolytopeInfeasibleError
from rt_pipeline.experiment.config import ESTIMATORS, ExperimentConfig
from rt_pipeline.experiment.gains import make_gains

#: the error of the velocities sent over serial (encoder differences through the Jacobian), m/s and rad/s RMS
VELOCITY_NOISE = (0.004, 0.004)
#: the initial depth uncertainty (1/m, one sigma of x3 = 1/Z) of the EKF and the Riccati UIO
INITIAL_X3_SIGMA = 0.5


def make_estimator(cfg: ExperimentConfig, name: str | None = None) -> Estimator:
    """The estimator ``name`` (default: ``observer.estimator``) for the config (module docstring)."""
    name = name or cfg.observer.estimator
    build = _BUILDERS.get(name)
    if build is None:
        raise ValueError(f"unknown estimator {name!r}; one of {ESTIMATORS}")
    return build(cfg)


def gains_description(cfg: ExperimentConfig, name: str | None = None) -> str:
    """One line: where the estimator ``name``'s (default: ``observer.estimator``) gains come from, with the
    config's options that shape them."""
    name = name or cfg.observer.estimator
    o = cfg.observer
    beta = o.beta if isinstance(o.beta, str) else f"{o.beta:g}"
    axis = "xy"[0 if decoupled_D(cfg)[0][0] else 1]
    return {
        "thesis": "the set's printed K and Y of Section 5.2",
        "lmi": f"K and Y from the LMI of Eq. 3-23, A {o.a_matrix}, beta {beta}{', UUB' if o.uub else ''}",
        "scheduled": f"gains scheduled on the measured velocities over the motion's box, beta {beta}",
        "riccati": f"K(t) from the Riccati equation of the decoupled error system, {cfg.camera.pixel_noise_px:g} px "
                   f"noise, unknown input along image {axis}",
        "ekf": f"no gains: the EKF's own covariance, {cfg.camera.pixel_noise_px:g} px noise",
    }[name]


def _uio(cfg: ExperimentConfig, gains: ObserverMatrices | GainPolicy) -> UnknownInputObserver:
    o = cfg.observer
    return UnknownInputObserver(gains, substep_s=o.substep_s, hold=o.measurement_hold,
                                x3_limits=cfg.bounds.x3 if o.clamp_depth else None)


def _thesis(cfg: ExperimentConfig) -> UnknownInputObserver:
    return _uio(cfg, make_gains(cfg, "thesis", find_max_beta=False).matrices)


def _lmi(cfg: ExperimentConfig) -> UnknownInputObserver:
    return _uio(cfg, make_gains(cfg, "design", find_max_beta=False).matrices)


def _scheduled(cfg: ExperimentConfig) -> UnknownInputObserver:
    cm = cfg.camera_motion
    box = VelocityBox.around(cm.linear_mps, cm.angular_radps, cm.linear_amplitude_mps, cm.angular_amplitude_radps)
    try:
        design = design_polytopic(box, cfg.observer.D, PolytopeOptions(beta=float(cfg.observer.beta),
                                                                       uub=cfg.observer.uub))
    except PolytopeInfeasibleError as exc:
        raise EstimatorUnavailableError(f"scheduled: no common Lyapunov matrix: {exc}") from None
    return _uio(cfg, ScheduledGains(design))


def decoupled_D(cfg: ExperimentConfig) -> tuple[tuple[float], ...]:
    """The unknown input's direction as the riccati UIO decouples it and the EKF random-walks it: the config's D,
    but in the UUB case (``observer.uub``: the target moves along both image axes, Theorem 3.2; only one can be
    decoupled) with ``observer.uub_decoupling = "slower_axis"``, the image axis along which the camera's nominal
    speed is smaller. The other axis then carries the depth: its error rate grows with that axis's parallax
    velocity |v_c,i| while the target's motion along it (the same speed bound on either axis) is the bounded
    disturbance, so the bound on the error, disturbance over rate, is the smaller one. The thesis made this
    choice for Set 4 of Experiment I (D = e2 with v_cy about 0)."""
    D = cfg.observer.D
    if not (cfg.observer.uub and cfg.observer.uub_decoupling == "slower_axis"):
        return D
    vx, vy = (abs(v) for v in cfg.camera_motion.linear_mps[:2])
    return ((1.0,), (0.0,), (0.0,)) if vx <= vy else ((0.0,), (1.0,), (0.0,))


def _riccati(cfg: ExperimentConfig) -> UnknownInputObserver:
    options = RiccatiOptions(pixel_noise_px=cfg.camera.pixel_noise_px, K_c=cfg.camera.K_c,
                             frame_interval_s=1.0 / cfg.camera.frame_rate_hz, velocity_noise_mps=VELOCITY_NOISE[0],
                             angular_velocity_noise_radps=VELOCITY_NOISE[1], initial_x3_sigma=INITIAL_X3_SIGMA)
    try:
        gains = RiccatiGains(decoupled_D(cfg), options, substep_s=cfg.observer.substep_s)
    except ValueError as exc:
        raise EstimatorUnavailableError(f"riccati: {exc}") from None
    return _uio(cfg, gains)


def _ekf(cfg: ExperimentConfig) -> ExtendedKalmanFilter:
    extra = {}
    if cfg.experiment.object == "moving":  # the target's speed bound over a few seconds sets the random walk
        v_max = max(cfg.bounds.object_speed_max_mps, 0.05)
        q, sigma0 = target_axes_from_D(decoupled_D(cfg), (v_max / 3.0) ** 2, v_max)
        extra = {"target_model": "random_walk", "q_target": q, "initial_target_velocity_sigma_mps": sigma0}
    options = EKFOptions(pixel_noise_px=cfg.camera.pixel_noise_px, K_c=cfg.camera.K_c,
                         velocity_noise_mps=VELOCITY_NOISE[0], angular_velocity_noise_radps=VELOCITY_NOISE[1],
                         initial_x3_sigma=INITIAL_X3_SIGMA,
                         x3_limits=cfg.bounds.x3 if cfg.observer.clamp_depth else None, **extra)
    return ExtendedKalmanFilter(options, 1.0 / cfg.camera.frame_rate_hz)


_BUILDERS: dict[str, Callable[[ExperimentConfig], Estimator]] = {
    "thesis": _thesis, "lmi": _lmi, "scheduled": _scheduled, "riccati": _riccati, "ekf": _ekf}
assert set(_BUILDERS) == set(ESTIMATORS), "every estimator name has a builder"
