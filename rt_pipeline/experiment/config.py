"""Experiment configuration: one TOML file per experiment, loaded once into frozen dataclasses.

A file may name a ``base`` file (relative to itself) whose tables it extends; keys in the file win. Every
key is checked once, here: an unknown key, a wrong shape, a non-finite number or a value out of range raises
``ConfigError`` naming the file, the dotted key and what is allowed. Nothing downstream re-validates.

Units are SI and named in the keys (``_m``, ``_s``, ``_mps``, ``_radps``, ``_px``, ``_hz``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import stat
import tomllib
import types
import typing
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from rt_pipeline.errors import ConfigError
from rt_pipeline.io.files import NotRegularFileError, file_kind, open_regular
from rt_pipeline.wire.fault_schedule import parse_fault_schedule
from rt_pipeline.wire.messages import DEFAULT_SAMPLE_WINDOW_S
from rt_pipeline.wire.profiles import sinusoid_twist
from rt_pipeline.wire.velocity_frame import PLAUSIBLE_RATE_RADPS, PLAUSIBLE_SPEED_MPS

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
DEFAULT_EXPERIMENT = "exp2_set1"
#: the estimators the workstation can run (``observer.estimator``; built by ``rt_pipeline.experiment.estimators``)
ESTIMATORS = ("thesis", "lmi", "scheduled", "riccati", "ekf")
#: keys this loader no longer takes, and what to write instead
#: the most RK4 substeps an observer may take per frame (observer.substep_s against camera.frame_rate_hz)
MAX_SUBSTEPS_PER_FRAME = 1000
#: the largest config file read, in bytes (a config is a few kB)
MAX_CONFIG_BYTES = 1 << 20
#: the deepest nesting of tables and arrays in a config file: [section] key = [[matrix rows]]
MAX_NESTING = 4
#: the largest magnitude of a number whose field names no range
MAX_MAGNITUDE = 1e12
REPLACED_KEYS = {"observer.gains": "the estimator names the gains: observer.estimator = \"lmi\" (designed by "
                                   "Eq. 3-23) or \"thesis\" (the set's printed K and Y)"}


# -- field helpers --------------------------------------------------------------------------------------
def _f(default: Any = MISSING, *, shape: tuple[int, ...] | None = None, lo: float | None = None,
       hi: float | None = None, lo_open: bool = False, choices: tuple[str, ...] | None = None,
       doc: str = "") -> Any:
    meta = {"shape": shape, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "doc": doc}
    if default is MISSING:
        return field(metadata=meta)
    if isinstance(default, list | tuple) and not isinstance(default, str):
        frozen = _freeze(default)
        return field(default_factory=lambda: frozen, metadata=meta)
    return field(default=default, metadata=meta)


def _freeze(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Matrix = tuple[tuple[float, ...], ...]


@dataclass(frozen=True, kw_only=True)
class ExperimentInfo:
    id: str = _f(doc="set name, e.g. exp1_set1: letters, digits, '_', '-' and '.' (it names the run's files)")
    title: str = _f("")
    thesis_section: str = _f("")
    object: str = _f("static", choices=("static", "moving"))
    duration_s: float = _f(9.0, lo=0.1, hi=3600.0)
    settle_s: float = _f(3.0, lo=0.0, hi=3600.0,
                         doc="the error's RMS is over t >= settle_s: in a file, below duration_s")


@dataclass(frozen=True, kw_only=True)
class ThesisPreset:
    """Numbers printed in the thesis for this set (Chapter 5)."""

    A: Matrix = _f(shape=(3, 3), lo=-1e3, hi=1e3)
    K: Matrix = _f(shape=(3, 2), lo=-1e3, hi=1e3)
    Y: Matrix = _f(shape=(3, 2), lo=-1e3, hi=1e3)
    rms_m: Vec3 = _f(shape=(3,), lo=0.0, hi=10.0)
    figures: str = _f("")
    rms_without_Kc_optimization_m: tuple[float, ...] = _f((), shape=(-3,), lo=0.0, hi=10.0)
    rms_with_Kc_optimization_m: tuple[float, ...] = _f((), shape=(-3,), lo=0.0, hi=10.0)


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    width_px: int = _f(640, lo=32, hi=8192, doc="at least the tracker's 32 px; at most 8192 (a frame is one message)")
    height_px: int = _f(480, lo=32, hi=8192)
    frame_rate_hz: float = _f(30.0, lo=1.0, hi=1000.0)
    K_c: Matrix = _f(shape=(3, 3), lo=-1e5, hi=1e5,
                     doc="intrinsics from the camera's calibration: [[f, s, cx], [0, alpha f, cy], [0, 0, 1]] (the "
                         "workstation's with K_c_source = configured)")
    K_c_source: str = _f("reestimated", choices=("reestimated", "configured"),
                         doc="the workstation's Kc: reestimated, by Eq. 2-15 from a calibration run of this camera "
                             "(exp1_set1, cached; the emulated camera only); configured, K_c as written")
    K_c_true: Matrix = _f(shape=(3, 3), lo=-1e5, hi=1e5,
                          doc="intrinsics the emulated camera renders with (optimised), of the same form")
    source_url: str = _f("zenoh:rtp/camera/frame", doc="where the workstation grabs frames: zenoh:KEY (the "
                         "emulated camera), opencv:INDEX|FILE|STREAM (a real camera), folder:DIR")
    source_pacing: str = _f("rate", choices=("rate", "timestamps"),
                            doc="a file or folder source: rate, one frame per 1 / frame_rate_hz from the run's "
                                "start; timestamps, at the spacing of its own time stamps")
    source_resize: bool = _f(False, doc="a source of another size than width_px x height_px: resize its frames "
                                        "(with a warning) instead of refusing it")
    pixel_noise_px: float = _f(0.3, lo=1e-3, hi=100.0,
                               doc="the pixel noise riccati and the EKF assume (their R > 0), and the noise that "
                                   "closed-form runs (rtp simulate) add")
    # the emulated camera's sensor model (hw_emulators.scene.renderer.SensorModel)
    exposure_s: float = _f(0.008, lo=1e-6, hi=1.0, doc="shorter than a frame period, 1 / frame_rate_hz")
    illumination_e_per_s: float = _f(0.6e6, lo=0.0, hi=1e9, doc="electrons/s an albedo-1 surface collects")
    full_well_e: float = _f(20000.0, lo=1.0, hi=1e7)
    read_noise_e: float = _f(12.0, lo=0.0, hi=1e4)
    gain_dn_per_e: float = _f(0.0425, lo=1e-4, hi=100.0)
    optical_blur_sigma_px: float = _f(1.2, lo=0.0, hi=10.0, doc="lens PSF, Gaussian sigma")
    sensor_noise: bool = _f(True)
    motion_blur: bool = _f(True)


@dataclass(frozen=True, kw_only=True)
class CameraMotion:
    """Camera twist in the camera frame: u(t) = nominal + amplitude * sin(2 pi t / period_s + phase)."""

    linear_mps: Vec3 = _f(shape=(3,), lo=-5.0, hi=5.0)
    angular_radps: Vec3 = _f(shape=(3,), lo=-5.0, hi=5.0)
    linear_amplitude_mps: Vec3 = _f((0.0, 0.0, 0.0), shape=(3,), lo=0.0, hi=5.0)
    angular_amplitude_radps: Vec3 = _f((0.0, 0.0, 0.0), shape=(3,), lo=0.0, hi=5.0)
    linear_phase_rad: Vec3 = _f((0.0, 0.0, 0.0), shape=(3,), lo=-10.0, hi=10.0)
    angular_phase_rad: Vec3 = _f((0.0, 0.0, 0.0), shape=(3,), lo=-10.0, hi=10.0)
    period_s: float = _f(9.0, lo=0.1, hi=3600.0)
    figure_linear_range_mps: tuple[float, ...] = _f((), shape=(-2,), lo=-5.0, hi=5.0)
    figure_angular_range_radps: tuple[float, ...] = _f((), shape=(-2,), lo=-5.0, hi=5.0)

    def twist(self, t: float) -> tuple[float, float, float, float, float, float]:
        """u(t) = [v_c, omega] (m/s, rad/s) in the camera frame."""
        return sinusoid_twist(t, self.linear_mps, self.angular_radps, self.linear_amplitude_mps,
                              self.angular_amplitude_radps, self.linear_phase_rad, self.angular_phase_rad,
                              self.period_s)

    @property
    def is_constant(self) -> bool:
        return not any(self.linear_amplitude_mps) and not any(self.angular_amplitude_radps)


@dataclass(frozen=True, kw_only=True)
class ObjectMotion:
    """The target's motion in the table plane.

    static; line: back and forth along a fixed world direction; camera_axis: back and forth along the camera's
    x axis, which turns with the camera (an arc in the world, Section 3.5: d = v_px x3 exactly); circle; spiral
    (a circle of linearly changing radius, the UUB scenario).
    """

    kind: str = _f("static", choices=("static", "line", "camera_axis", "circle", "spiral"))
    direction: Vec2 = _f((1.0, 0.0), shape=(2,), lo=-1.0, hi=1.0,
                         doc="line: unit direction in the table plane, in the camera's x, y axes at t = 0")
    amplitude_m: float = _f(0.0, lo=0.0, hi=2.0, doc="line, camera_axis: back-and-forth amplitude")
    period_s: float = _f(6.0, lo=0.1, hi=3600.0, doc="line, camera_axis: period")
    radius_m: float = _f(0.0, lo=0.0, hi=2.0, doc="circle, spiral: radius at t = 0")
    radius_rate_mps: float = _f(0.0, lo=-1.0, hi=1.0, doc="spiral: d(radius)/dt")
    angular_rate_radps: float = _f(0.0, lo=-20.0, hi=20.0, doc="circle, spiral: rate of the polar angle")


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    camera_height_m: float = _f(0.8, lo=0.05, hi=10.0, doc="camera above the table at t = 0, looking down")
    target_start_in_camera_m: Vec2 = _f((0.0, 0.0), shape=(2,), lo=-5.0, hi=5.0,
                                        doc="target's X, Y in the camera frame at t = 0")


@dataclass(frozen=True, kw_only=True)
class LabConfig:
    """The emulated lab's geometry (world frame F = the PUMA's base frame, Section 4.1); read by the emulators.

    The camera's projection centre is tool_s6_m along joint 6's axis and tool_a67_m along its x axis (Fig. 4-1);
    the mount error (roll, pitch, yaw and offset of the real camera against that nominal frame) is unknown to
    the lab, which is why the thesis optimises Kc (Section 2.3)."""

    camera_path_centre_m: Vec3 = _f((0.5, 0.15, 0.2), shape=(3,), lo=-2.0, hi=2.0,
                                    doc="world point the middle of the camera's path is placed at")
    two_link_base_offset_m: Vec2 = _f((0.0, 0.45), shape=(2,), lo=-2.0, hi=2.0,
                                      doc="two-link base from the target's start, camera axes at t = 0")
    tool_s6_m: float = _f(0.15, lo=0.0, hi=1.0)
    tool_a67_m: float = _f(0.05, lo=-0.5, hi=0.5)
    mount_error_rpy_rad: Vec3 = _f((0.0, 0.0, 0.0), shape=(3,), lo=-0.2, hi=0.2)
    mount_error_offset_m: Vec3 = _f((0.0, 0.0, 0.0), shape=(3,), lo=-0.05, hi=0.05)


@dataclass(frozen=True, kw_only=True)
class TrackerSection:
    """The workstation's marker tracker (rt_pipeline.core.vision.tracker.TrackerConfig)."""

    refinement: str = _f("corner", choices=("corner", "symmetry"),
                         doc="corner: cornerSubPix after KLT, as the thesis's OpenCV pipeline; symmetry: a finer fit")
    window_px: int = _f(21, lo=5, hi=101)
    pyramid_levels: int = _f(1, lo=0, hi=5)
    fb_threshold_px: float = _f(1.0, lo=0.01, hi=20.0, doc="KLT forward-backward error a track may have")
    mode: str = _f("marker", choices=("marker", "corner"),
                   doc="marker: the project's printed fiducial (docs/marker.svg); corner: the strongest corner "
                       "near seed_px, then KLT (footage of a target of your own)")
    seed_px: tuple[float, ...] = _f((), shape=(-2,), lo=-1e5, hi=1e5,
                                    doc="corner mode: (u, v) px where the target is in the first frame")
    seed_window_px: int = _f(41, lo=5, hi=2001, doc="corner mode: side of the square searched around seed_px")


@dataclass(frozen=True, kw_only=True)
class RealtimeConfig:
    """Real-time runs: SCHED_FIFO priority for the robots' 1 kHz loops (0: normal scheduling). Where the OS does
    not permit it the loops say so in one line and run normally."""

    fifo_priority: int = _f(50, lo=0, hi=99)
    camera_fifo_priority: int = _f(0, lo=0, hi=99, doc="SCHED_FIFO for the camera loop (0: off)")
    hang_timeout_s: float = _f(0.35, lo=0.05, hi=60.0,
                               doc="a running process whose health (10 Hz) is older than this is hung (SIGSTOP)")
    peer_stale_s: float = _f(0.5, lo=0.05, hi=60.0,
                             doc="a robot that hears no launcher heartbeat (10 Hz) this long stops its arm")
    on_process_fault: str = _f("stop", choices=("stop", "continue"),
                               doc="a process died or hung: stop the run (default) or go on without it")
    nice: int = _f(-10, lo=-20, hi=0, doc="nice value of the launcher and every process it starts, for the run "
                   "(0: unchanged): their share of the cores over other load on the host")
    cpu_latency_us: int = _f(0, lo=-1, hi=10_000_000, doc="PM QoS CPU wake-up latency requested for the run "
                             "(/dev/cpu_dma_latency, as cyclictest does; 0: the shallowest idle state; -1: none)")
    lock_memory: bool = _f(True, doc="mlockall in the robots' processes: no page fault inside a 1 kHz loop")
    late_ticks: str = _f("replay", choices=("replay", "hold"),
                         doc="control periods a robot's loop missed: replay runs them late, at the next tick, at "
                             "the times they were due (the simulated arm then depends on the experiment time "
                             "alone: runs of one seed agree); hold keeps the last torque through them, as a "
                             "drive does (the arm's path then depends on the host's timing); a stall of 50 ms "
                             "or more is held either way")
    opencv_threads: int = _f(1, lo=0, hi=64, doc="OpenCV's worker threads in the camera and workstation processes "
                             "(0: OpenCV's default, one per core; its idle workers spin, and on two cores a second "
                             "one costs more CPU than it saves time)")


@dataclass(frozen=True, kw_only=True)
class DevicesConfig:
    """Which program plays each lab device: a Python module run as a process (``python -m MODULE``) that also
    offers ``lockstep_component(...)``, or "external" for real hardware publishing on the bus itself."""

    puma: str = _f("hw_emulators.devices.puma")
    two_link: str = _f("hw_emulators.devices.two_link")
    camera: str = _f("hw_emulators.devices.camera")
    wait_for: tuple[str, ...] = _f((), choices=("puma", "two_link", "camera"),
                                   doc="external devices that join the bus themselves: the launcher waits for each "
                                       "to report ready on rtp/<device>/health before it starts the run")
    remote: tuple[str, ...] = _f((), choices=("puma", "two_link", "camera"),
                                 doc="devices of wait_for on other hosts (rtp node), each recording its own streams "
                                     "on its host: the run's recording takes of them only what crosses anyway "
                                     "(velocities, truth, health), not their 1 kHz state (rtp run --remote sets it)")


@dataclass(frozen=True, kw_only=True)
class BusSection:
    """The run's zenoh hub: the launcher's session listens here and every process connects to it."""

    hub: str = _f("tcp/127.0.0.1:0", doc="tcp/HOST:PORT; port 0 picks a free port (printed at start, stored in "
                                         "the run's config and recording)")
    state_batch: int = _f(50, lo=1, hi=100, doc="ticks of the robots' 1 kHz state and truth streams sent in one "
                          "message at most (every sample kept; a batch goes out at once when a camera exposure "
                          "ends, so at 30 Hz one goes out per frame; 1: every sample alone)")
    security: str = _f("run", doc="'run': the launcher is the bus's router and admits only the run's processes, "
                                  "each with a role's user name and password made fresh for the run and an "
                                  "access-control list (RUN_DIR/security/, files 0600); 'off': an open peer bus "
                                  "that any local process can join; or a folder written by `python -m "
                                  "rt_pipeline.io.security write DIR` (router.json5 and a <role>.json5 per role)")
    sample_window_s: float = _f(DEFAULT_SAMPLE_WINDOW_S, lo=0.01, hi=86400.0,
                                doc="a device's message (a pose, a frame) stamped further than this from its "
                                    "receiver's clock is dropped and counted, never used")


@dataclass(frozen=True, kw_only=True)
class LinkConfig:
    """The serial velocity link. url "pty": a pseudo-terminal pair made by the launcher (both ends real ttys);
    otherwise the workstation's end, e.g. /dev/ttyUSB0 or socket://host:port."""

    url: str = _f("pty", doc="the workstation's end: 'pty' (a pair the launcher makes), /dev/ttyUSB0, socket://...")
    puma_url: str = _f("", doc="the emulated PUMA's end when url is not 'pty' (the other end of the cable); "
                               "empty with devices.puma = 'external'")
    sample_clock: str = _f("arrival", choices=("arrival", "sender"),
                           doc="arrival: place each sample on the workstation's clock from its arrival (no clock "
                               "sync needed); sender: trust sample_time_ns as the workstation's clock")
    sender_clock_window_s: float = _f(1.0, lo=1e-3, hi=1e6, doc="sample_clock 'sender': a sample stamped further "
                                      "than this from its arrival on the workstation's clock is counted "
                                      "(velocities_off_clock) and dropped, never stored")
    baudrate: int = _f(115200, lo=300, hi=4_000_000)
    paced: bool = _f(True, doc="the line takes each frame's wire time at the baud rate: the emulated PUMA holds "
                               "each frame for it (a real cable's latency); with an external sender, true for a "
                               "UART, false for socket:// or USB CDC-ACM (the arrival clock counts it)")
    max_speed_mps: float = _f(PLAUSIBLE_SPEED_MPS, lo=0.0, hi=100.0, lo_open=True,
                              doc="a velocity frame with |v_c| beyond this is implausible: counted, not used")
    max_rate_radps: float = _f(PLAUSIBLE_RATE_RADPS, lo=0.0, hi=100.0, lo_open=True,
                               doc="the same for |omega|")
    inject: str = _f("", doc="fault injection on the sending end: a faulty:// query, e.g. 'seed=1&bitflip=0.01'")
    emulated_clock_offset_s: float = _f(0.0, lo=-1e7, hi=1e7,
                                        doc="the emulated PUMA stamps its serial frames on a clock this far from "
                                            "the workstation's, as a robot PC without clock sync would")


@dataclass(frozen=True, kw_only=True)
class BoundsConfig:
    """Assumptions 2.1 (velocities), 2.2 (image coordinates) and 2.3 (depth)."""

    x1: Vec2 = _f(shape=(2,), lo=-10.0, hi=10.0)
    x2: Vec2 = _f(shape=(2,), lo=-10.0, hi=10.0)
    depth_m: Vec2 = _f(shape=(2,), lo=0.01, hi=100.0)
    camera_linear_max_mps: Vec3 = _f(shape=(3,), lo=0.0, hi=10.0)
    camera_angular_max_radps: Vec3 = _f(shape=(3,), lo=0.0, hi=10.0)
    object_speed_max_mps: float = _f(0.0, lo=0.0, hi=10.0)

    @property
    def x3(self) -> Vec2:
        return (1.0 / self.depth_m[1], 1.0 / self.depth_m[0])


@dataclass(frozen=True, kw_only=True)
class ObserverOptions:
    estimator: str = _f("riccati", choices=ESTIMATORS, doc="what the workstation runs (rt_pipeline.experiment."
                        "estimators): thesis, the UIO with the set's K and Y; lmi, with K and Y from Eq. 3-23; "
                        "scheduled; riccati; ekf")
    a_matrix: str = _f("nominal", choices=("nominal", "thesis"))
    D: Matrix = _f(shape=(3, 1), lo=-1e3, hi=1e3)
    beta: float | str = _f(0.02, lo=0.0, hi=1e3, doc="a number, or 'derived' for sqrt(gamma1^2 + ||A||^2)")
    uub: bool = _f(False)
    uub_decoupling: str = _f("slower_axis", choices=("slower_axis", "D"),
                             doc="with uub (the target may move along both image axes): the axis the riccati UIO "
                                 "decouples and the EKF random-walks; slower_axis: the one the camera moves slower "
                                 "along, so the depth rides on the faster parallax; D: as D says")
    decay_rate_per_s: float = _f(0.0, lo=0.0, hi=100.0)
    lmi_margin: float = _f(1e-6, lo=1e-12, hi=1.0)
    substep_s: float = _f(1.0 / 300.0, lo=1e-5, hi=1.0,
                          doc=f"RK4 substep: at most a frame period, at least 1 / {MAX_SUBSTEPS_PER_FRAME} of one")
    measurement_hold: str = _f("linear", choices=("linear", "zoh"))
    initial_depth_m: float = _f(1.4, lo=0.0, hi=100.0, lo_open=True)
    clamp_depth: bool = _f(True, doc="project x3_hat onto bounds.depth_m (Assumption 2.3) after each update")
    velocity_stale_s: float = _f(0.15, lo=1e-3, hi=60.0,
                                 doc="no valid velocity frame for this long: the velocity source is stale")
    on_stale_velocity: str = _f("hold", choices=("hold", "predict"),
                                doc="hold: freeze the estimate; predict: integrate with the last velocity")
    max_measurement_gap_s: float = _f(0.25, lo=1e-3, hi=60.0,
                                      doc="longer without a tracked frame: restart from the held depth estimate "
                                          "(longer than a frame period)")
    velocity_wait_s: float = _f(0.06, lo=0.0, hi=1.0,
                                doc="a frame waits at most this long for a velocity sample at or after its "
                                    "exposure time (to interpolate, not hold); 0: never waits")


@dataclass(frozen=True, kw_only=True)
class FaultsConfig:
    """Faults injected on a schedule (``rt_pipeline.wire.fault_schedule``; ``rtp soak`` writes one). Each entry
    is "kind start_s end_s" in experiment time, entries separated by ";"; kinds: velocity_dropout, frame_drop,
    black_frame, resolution, marker_out_of_view."""

    schedule: str = _f("", doc='e.g. "black_frame 4.0 4.3; velocity_dropout 6 6.5"')


@dataclass(frozen=True, kw_only=True)
class VerdictConfig:
    """When a run counts as done (``ok``), degraded or failed (``rt_pipeline.study.verdict``). Shares are of the
    frames the workstation received; a run with no velocity or no tracked frame has failed whatever these say."""

    min_tracked_share: float = _f(0.95, lo=0.0, hi=1.0, doc="fewer frames tracked: degraded")
    max_stale_share: float = _f(0.05, lo=0.0, hi=1.0, doc="more frames whose velocity was stale: degraded")
    max_held_frames: int = _f(0, lo=0, hi=10**9, doc="more frames whose estimate was held: degraded")
    max_restarts: int = _f(0, lo=0, hi=10**9, doc="more restarts of the estimator (after a hold or a gap): degraded")
    max_missed_per_1000: float = _f(10.0, lo=0.0, hi=1000.0,
                                    doc="a real-time loop missing more of its periods (per 1000): degraded")
    max_frame_latency_periods: float = _f(6.0, lo=0.0, hi=1e6, lo_open=True,
                                          doc="p99 of exposure-to-received above this many frame periods: degraded")
    max_tracking_rms_px: float = _f(2.0, lo=0.0, hi=1e6, lo_open=True,
                                    doc="tracking error against the true projection (emulated runs): degraded")


@dataclass(frozen=True, kw_only=True)
class ExperimentConfig:
    source: str
    experiment: ExperimentInfo
    camera: CameraConfig
    camera_motion: CameraMotion
    object_motion: ObjectMotion
    scene: SceneConfig
    bounds: BoundsConfig
    observer: ObserverOptions
    lab: LabConfig
    tracker: TrackerSection
    devices: DevicesConfig
    link: LinkConfig
    realtime: RealtimeConfig
    bus: BusSection = dataclasses.field(default_factory=BusSection)
    faults: FaultsConfig = dataclasses.field(default_factory=FaultsConfig)
    verdict: VerdictConfig = dataclasses.field(default_factory=VerdictConfig)
    thesis: ThesisPreset | None = None

    def to_dict(self) -> dict[str, Any]:
        """Every section as plain data (what the launcher hands the device processes)."""
        return dataclasses.asdict(self)

    def array(self, value: Any) -> np.ndarray:
        return np.array(value, dtype=float)


SECTIONS: dict[str, type] = {
    "experiment": ExperimentInfo,
    "thesis": ThesisPreset,
    "camera": CameraConfig,
    "camera_motion": CameraMotion,
    "object_motion": ObjectMotion,
    "scene": SceneConfig,
    "bounds": BoundsConfig,
    "observer": ObserverOptions,
    "lab": LabConfig,
    "tracker": TrackerSection,
    "devices": DevicesConfig,
    "link": LinkConfig,
    "realtime": RealtimeConfig,
    "bus": BusSection,
    "faults": FaultsConfig,
    "verdict": VerdictConfig,
}
OPTIONAL_SECTIONS = {"thesis"}


# -- conversion -----------------------------------------------------------------------------------------
def _shape_text(shape: tuple[int, ...]) -> str:
    return " x ".join(str(abs(s)) for s in shape)


def _number(file: str, key: str, value: Any, meta: dict, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(file, key, f"expected a number, got {type(value).__name__} {value!r}")
    if integer and not isinstance(value, int):
        raise ConfigError(file, key, f"expected an integer, got {value!r}")
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an integer too large for a float (TOML integers are unbounded in tomllib)
        raise ConfigError(file, key, "integer too large") from None
    if not finite:
        raise ConfigError(file, key, f"must be finite, got {value!r}")
    if abs(value) > MAX_MAGNITUDE and meta.get("lo") is None and meta.get("hi") is None:
        raise ConfigError(file, key, f"{value!r} is out of range (allowed: magnitude at most {MAX_MAGNITUDE:g})")
    lo, hi = meta.get("lo"), meta.get("hi")
    too_low = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
    if too_low or (hi is not None and value > hi):
        left = "(" if meta.get("lo_open") else "["
        raise ConfigError(file, key, f"{value!r} is out of range (allowed: {left}{lo}, {hi}])")
    return int(value) if integer else float(value)


def _array(file: str, key: str, value: Any, meta: dict) -> tuple:
    shape = meta["shape"]
    optional = shape[0] < 0
    if optional and value in ((), []):
        return ()
    if not isinstance(value, list):
        raise ConfigError(file, key, f"expected an array of shape {_shape_text(shape)}, got {value!r}")
    a = np.array(value, dtype=object)
    want = tuple(abs(s) for s in shape)
    if a.shape != want:
        raise ConfigError(file, key, f"wrong shape {a.shape}, allowed: {_shape_text(shape)}")
    for idx in np.ndindex(a.shape):
        _number(file, f"{key}{list(idx)}", a[idx], meta)
    return _freeze(np.array(value, dtype=float).tolist())


def _convert(file: str, key: str, value: Any, annotation: Any, meta: dict) -> Any:
    if meta.get("shape") is not None:
        return _array(file, key, value, meta)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, key, f"expected true or false, got {value!r}")
        return value
    if annotation is int:
        return _number(file, key, value, meta, integer=True)
    if annotation is float:
        return _number(file, key, value, meta)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(file, key, f"expected a string, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ConfigError(file, key, f"{value!r} is not allowed (allowed: {', '.join(choices)})")
        return value
    origin = typing.get_origin(annotation)
    if origin is tuple and typing.get_args(annotation) == (str, Ellipsis):  # a list of names
        if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
            raise ConfigError(file, key, f"expected a list of strings, got {value!r}")
        choices = meta.get("choices")
        for v in value:
            if choices and v not in choices:
                raise ConfigError(file, key, f"{v!r} is not allowed (allowed: {', '.join(choices)})")
        return tuple(value)
    if origin in (typing.Union, types.UnionType):  # float | str: beta = 0.02 or "derived"
        if isinstance(value, str):
            if value != "derived":
                raise ConfigError(file, key, f"{value!r} is not allowed (allowed: a number or 'derived')")
            return value
        return _number(file, key, value, meta)
    raise TypeError(f"no converter for {annotation}")  # a bug in this module, not in the file


def _build(file: str, section: str, cls: type, table: Any) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(file, section, f"expected a table [{section}], got {table!r}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    for key in table:
        if f"{section}.{key}" in REPLACED_KEYS:
            raise ConfigError(file, f"{section}.{key}", f"no longer a key: {REPLACED_KEYS[f'{section}.{key}']}")
        if key not in known:
            raise ConfigError(file, f"{section}.{key}", f"unknown key (allowed: {', '.join(known)})")
    kwargs = {}
    for name, f in known.items():
        dotted = f"{section}.{name}"
        if name in table:
            kwargs[name] = _convert(file, dotted, table[name], hints[name], dict(f.metadata))
        elif f.default is MISSING and f.default_factory is MISSING:
            raise ConfigError(file, dotted, "missing required key")
    return cls(**kwargs)


def _read_toml(path: Path, origin: str) -> dict:
    """The TOML tables of ``path``. ``ConfigError`` (against ``origin`` when the file cannot be had, else against
    the file) unless it is a regular file of at most ``MAX_CONFIG_BYTES`` bytes of UTF-8 TOML: a FIFO, a device
    or a folder is refused (``io.files.open_regular``) before a read could wait for a writer or never end; nesting
    deeper than the parser can follow is refused too."""
    try:
        with open_regular(path) as fh:
            raw = fh.read(MAX_CONFIG_BYTES + 1)
    except NotRegularFileError as exc:
        raise ConfigError(origin, "", f"is {exc.kind}, not a TOML file: {path}") from None
    except FileNotFoundError:
        raise ConfigError(origin, "", f"file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(origin, "", f"cannot read {path}: {exc.strerror or exc}") from None
    except ValueError as exc:  # a NUL byte in the name
        raise ConfigError(origin, "", f"not a usable file name: {exc}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(path, "", f"larger than {MAX_CONFIG_BYTES} bytes: not an experiment config")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(path, "", "not valid TOML: the file is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(path, "", f"arrays or tables nested too deeply to parse (a config nests at most "
                                    f"{MAX_NESTING} levels: [section] key = [[row], ...])") from None


def _too_deep(value: Any, depth: int) -> str | None:
    """The dotted key (with [index]) of the first value nested deeper than ``MAX_NESTING``, None if none is."""
    if not isinstance(value, dict | list):
        return None
    if depth > MAX_NESTING:
        return ""
    items = value.items() if isinstance(value, dict) else ((f"[{i}]", v) for i, v in enumerate(value))
    for name, child in items:
        below = _too_deep(child, depth + 1)
        if below is not None:
            name = str(name)
            join = "" if not below or below.startswith("[") else "."
            return name + join + below
    return None


def _merged_tables(path: Path, depth: int = 0) -> tuple[dict, dict[str, str]]:
    """Tables of the file over those of its base chain, and which file each section key came from."""
    if depth > 8:
        raise ConfigError(path, "base", "more than 8 nested base files (is there a cycle?)")
    data = _read_toml(path, str(path))
    deep = _too_deep(data, 1)
    if deep is not None:
        raise ConfigError(path, deep, f"nested more than {MAX_NESTING} levels deep (the deepest value of a config "
                                      "is a matrix: [section] key = [[row], ...])")
    origin: dict[str, str] = {}
    merged: dict = {}
    base = data.pop("base", None)
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(path, "base", f"expected a file name, got {base!r}")
        try:
            base_path = (path.parent / base).resolve()
            mode = base_path.stat().st_mode
        except FileNotFoundError:
            raise ConfigError(path, "base", f"base file not found: {base_path}") from None
        except (OSError, ValueError, RuntimeError) as exc:
            raise ConfigError(path, "base", f"not a usable file name: {exc}") from None
        if not stat.S_ISREG(mode):
            raise ConfigError(path, "base", f"the base file is {file_kind(mode)}, not a TOML file: {base_path}")
        merged, origin = _merged_tables(base_path, depth + 1)
    for section, table in data.items():
        if section not in SECTIONS:
            raise ConfigError(path, section, f"unknown section (allowed: base, {', '.join(SECTIONS)})")
        if not isinstance(table, dict):
            raise ConfigError(path, section, f"expected a table [{section}], got {table!r}")
        merged.setdefault(section, {}).update(table)
        for key in table:
            origin[f"{section}.{key}"] = str(path)
    return merged, origin


def resolve_config_path(name_or_path: str | Path | None) -> Path:
    """A path as given, or a bare set name (``exp1_set1``) looked up in the project's configs/ folder."""
    if name_or_path is None:
        return CONFIG_DIR / f"{DEFAULT_EXPERIMENT}.toml"
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists() and (CONFIG_DIR / f"{p.name}.toml").is_file():
        return CONFIG_DIR / f"{p.name}.toml"
    return p


def config_from_dict(data: dict, source: str) -> ExperimentConfig:
    """Validate resolved config data (``ExperimentConfig.to_dict()``, e.g. from a recording) like a file."""
    tables = {k: dict(v) for k, v in data.items() if k in SECTIONS and v is not None}
    return _build_config(source, tables, {})


def load_config(name_or_path: str | Path | None = None) -> ExperimentConfig:
    """Load and validate an experiment config (see the module docstring)."""
    path = resolve_config_path(name_or_path)
    tables, origin = _merged_tables(path)
    return _build_config(str(path), tables, origin)


def _build_config(path: str, tables: dict, origin: dict[str, str]) -> ExperimentConfig:

    def build(section: str) -> Any:
        cls = SECTIONS[section]
        table = {k: list(v) if isinstance(v, tuple) else v for k, v in tables.get(section, {}).items()}
        table = {k: _listify(v) for k, v in table.items()}
        # report a problem against the file that set the key
        try:
            return _build(str(path), section, cls, table)
        except ConfigError as err:
            src = origin.get(err.key, origin.get(err.key.split("[")[0], str(path)))
            raise ConfigError(src, err.key, err.message) from None

    built = {s: build(s) for s in SECTIONS if s not in OPTIONAL_SECTIONS}
    thesis = build("thesis") if "thesis" in tables else None
    cfg = ExperimentConfig(source=str(path), thesis=thesis, **built)
    _cross_check(cfg, origin)
    return cfg


def _listify(value: Any) -> Any:
    return [_listify(v) for v in value] if isinstance(value, list | tuple) else value


def _cross_check(cfg: ExperimentConfig, origin: dict[str, str]) -> None:
    def fail(key: str, message: str) -> None:
        raise ConfigError(origin.get(key, cfg.source), key, message)

    try:
        parse_fault_schedule(cfg.faults.schedule)
    except ValueError as exc:
        fail("faults.schedule", str(exc))
    e, cam, o = cfg.experiment, cfg.camera, cfg.observer
    if not _FILE_NAME.fullmatch(e.id) or set(e.id) == {"."}:
        fail("experiment.id", f"{e.id!r} names the run's files (RECORDING = OUT/<id>_<mode>_seed<N>.mcap): at most 64 "
                              "letters, digits, '_', '-' or '.', starting with a letter or digit")
    # a file's rule: a config made by code (origin empty: config_from_dict) may be a run shortened on purpose
    # (--duration, a test) that ends before it settles; its RMS is then n/a
    if origin and not e.settle_s < e.duration_s:
        fail("experiment.settle_s", f"{e.settle_s:g} s is not below experiment.duration_s {e.duration_s:g} s "
                                    "(the error's RMS is taken over t >= settle_s)")
    period = 1.0 / cam.frame_rate_hz
    at_rate = f"the frame period at camera.frame_rate_hz {cam.frame_rate_hz:g} is {period:.4g} s"
    if not cam.exposure_s < period:
        fail("camera.exposure_s", f"{cam.exposure_s:g} s is not shorter than a frame period ({at_rate})")
    if o.substep_s > period * (1.0 + 1e-9):
        fail("observer.substep_s", f"{o.substep_s:g} s is longer than a frame period ({at_rate})")
    if period / o.substep_s > MAX_SUBSTEPS_PER_FRAME * (1.0 + 1e-9):
        fail("observer.substep_s", f"{o.substep_s:g} s makes {period / o.substep_s:.0f} RK4 substeps a frame "
                                   f"({at_rate}); at most {MAX_SUBSTEPS_PER_FRAME}: at least "
                                   f"{period / MAX_SUBSTEPS_PER_FRAME:.3g} s")
    if not o.max_measurement_gap_s > period:
        fail("observer.max_measurement_gap_s", f"{o.max_measurement_gap_s:g} s is not longer than a frame period "
                                               f"({at_rate}): every frame would restart the estimator")
    for name in ("K_c", "K_c_true"):
        problem = _intrinsics_problem(getattr(cam, name))
        if problem:
            fail(f"camera.{name}", problem)
    if cfg.tracker.window_px % 2 == 0:
        fail("tracker.window_px", f"{cfg.tracker.window_px} px must be odd (a KLT window has a centre pixel)")
    if cfg.tracker.window_px >= min(cam.width_px, cam.height_px):
        fail("tracker.window_px", f"{cfg.tracker.window_px} px is not smaller than the image "
                                  f"({cam.width_px} x {cam.height_px} px)")
    seed = cfg.tracker.seed_px
    if cfg.tracker.mode == "corner" and not (len(seed) == 2 and 0.0 <= seed[0] <= cam.width_px - 1
                                             and 0.0 <= seed[1] <= cam.height_px - 1):
        where = f"{list(seed)} is not" if seed else "is not set: it must be"
        fail("tracker.seed_px", f"{where} a pixel [u, v] inside the {cam.width_px} x {cam.height_px} image "
                                "(tracker.mode = 'corner' starts at the strongest corner around it in the first frame)")
    for device in ("puma", "two_link", "camera"):
        module = getattr(cfg.devices, device)
        if module != "external" and not _MODULE_NAME.fullmatch(module):
            fail(f"devices.{device}", f"{module!r} is neither 'external' nor a Python module name (a.b.c)")
    _check_link(cfg, fail)
    _check_bus(cfg, fail)
    b = cfg.bounds
    for key, (lo, hi) in (("bounds.x1", b.x1), ("bounds.x2", b.x2), ("bounds.depth_m", b.depth_m)):
        if not lo < hi:
            fail(key, f"lower bound {lo} must be below upper bound {hi}")
    D = np.array(cfg.observer.D)
    if not np.any(D):
        fail("observer.D", "D must be non-zero (full column rank)")
    if cfg.observer.estimator == "thesis" and cfg.thesis is None:
        fail("observer.estimator", "'thesis' needs a [thesis] section with A, K and Y")
    if cfg.observer.a_matrix == "thesis" and cfg.thesis is None:
        fail("observer.a_matrix", "'thesis' needs a [thesis] section with A, K and Y")
    if not b.depth_m[0] <= cfg.scene.camera_height_m <= b.depth_m[1]:
        fail("scene.camera_height_m",
             f"{cfg.scene.camera_height_m} m is outside bounds.depth_m {list(b.depth_m)}: the target's depth at "
             "t = 0 (Assumption 2.3)")
    if not b.depth_m[0] <= cfg.observer.initial_depth_m <= b.depth_m[1]:
        fail("observer.initial_depth_m",
             f"{cfg.observer.initial_depth_m} is outside bounds.depth_m {list(b.depth_m)} (Assumption 2.3)")
    cm = cfg.camera_motion
    peak_lin = np.abs(cm.linear_mps) + np.array(cm.linear_amplitude_mps)
    peak_ang = np.abs(cm.angular_radps) + np.array(cm.angular_amplitude_radps)
    if np.any(peak_lin > np.array(b.camera_linear_max_mps) + 1e-12):
        fail("camera_motion.linear_mps",
             f"peak |v_c| {peak_lin.round(4).tolist()} exceeds bounds.camera_linear_max_mps "
             f"{list(b.camera_linear_max_mps)} (Assumption 2.1)")
    if np.any(peak_ang > np.array(b.camera_angular_max_radps) + 1e-12):
        fail("camera_motion.angular_radps",
             f"peak |omega| {peak_ang.round(4).tolist()} exceeds bounds.camera_angular_max_radps "
             f"{list(b.camera_angular_max_radps)} (Assumption 2.1)")
    for key, rng, nominal, amp in (
        ("camera_motion.figure_linear_range_mps", cm.figure_linear_range_mps, cm.linear_mps, cm.linear_amplitude_mps),
        ("camera_motion.figure_angular_range_radps", cm.figure_angular_range_radps, cm.angular_radps,
         cm.angular_amplitude_radps),
    ):
        if rng:
            lo, hi = rng
            if not lo < hi:
                fail(key, f"lower end {lo} must be below upper end {hi}")
            low = np.array(nominal) - np.array(amp)
            high = np.array(nominal) + np.array(amp)
            if np.any(low < lo - 1e-12) or np.any(high > hi + 1e-12):
                fail(key, f"the profile spans [{low.min():.4g}, {high.max():.4g}], outside the thesis figure's "
                          f"axis range [{lo}, {hi}]")
    om = cfg.object_motion
    if cfg.experiment.object == "static" and om.kind != "static":
        fail("object_motion.kind", f"experiment.object is 'static' but the object moves ({om.kind!r})")
    if om.kind == "line" and not math.isclose(math.hypot(*om.direction), 1.0, rel_tol=1e-6):
        fail("object_motion.direction", f"must be a unit vector, got {list(om.direction)}")
    speed = object_peak_speed(om, cfg.experiment.duration_s)
    if speed > b.object_speed_max_mps + 1e-12:
        fail("object_motion.kind", f"peak object speed {speed:.4g} m/s exceeds bounds.object_speed_max_mps "
                                   f"{b.object_speed_max_mps} (Assumption 2.1)")
    if om.kind == "spiral" and om.radius_m + om.radius_rate_mps * cfg.experiment.duration_s < 0:
        fail("object_motion.radius_rate_mps", "the spiral's radius becomes negative before the end of the run")


def _inner_port(url: str) -> str:
    """The port a URL opens: faulty://INNER?OPTIONS and spy://INNER?OPTIONS unwrapped, a path resolved through
    its symlinks."""
    while url.startswith(("faulty://", "spy://")):
        inner = url.partition("://")[2]
        url = inner.rpartition("?")[0] or inner
    if "://" in url:
        return url
    try:
        return str(Path(url).resolve())
    except (OSError, RuntimeError):
        return url


def _check_link(cfg: ExperimentConfig, fail: typing.Callable[[str, str], None]) -> None:
    """Each end of the serial link its own port: 'pty' makes a pair; otherwise the workstation's url and the
    emulated PUMA's puma_url are the two ends of a cable, and loop:// (one object inside one process) cannot
    join two processes."""
    link, emulated_puma = cfg.link, cfg.devices.puma != "external"
    for key in ("url", "puma_url"):
        if _inner_port(getattr(link, key)).startswith("loop://"):
            fail(f"link.{key}", "loop:// is a loopback inside one process; the PUMA and the workstation are two "
                                "processes: use 'pty' (a pseudo-terminal pair) or the two ends of a cable")
    if link.puma_url == "pty":
        fail("link.puma_url", "'pty' is for link.url (the launcher then makes both ends); puma_url names a port")
    if link.inject and not emulated_puma:
        fail("link.inject", "injects faults on the emulated PUMA's end, but devices.puma = 'external' starts none")
    if link.url == "pty":
        if link.puma_url:
            fail("link.puma_url", f"{link.puma_url!r} is set but link.url = 'pty' makes both ends (a pseudo-terminal "
                                  "pair); leave puma_url empty, or set link.url to the workstation's port")
        return
    if emulated_puma and not link.puma_url:
        fail("link.puma_url", f"link.url = {link.url!r} is the workstation's end of a cable; the emulated PUMA "
                              "(devices.puma) needs the other end: set link.puma_url, or devices.puma = 'external'")
    if not emulated_puma and link.puma_url:
        fail("link.puma_url", f"{link.puma_url!r} is set but devices.puma = 'external' starts no emulated PUMA to "
                              "open it; leave it empty")
    if link.puma_url and _inner_port(link.puma_url) == _inner_port(link.url):
        fail("link.puma_url", f"{link.puma_url!r} is the same port as link.url {link.url!r}: the PUMA would write "
                              "into the port the workstation reads; give the two ends of the cable")


_HUB = re.compile(r"tcp/(?P<host>[^:/\s]+|\[[0-9A-Fa-f:]+\]):(?P<port>\d{1,5})")


def _check_bus(cfg: ExperimentConfig, fail: typing.Callable[[str, str], None]) -> None:
    m = _HUB.fullmatch(cfg.bus.hub)
    if m is None or int(m["port"]) > 65535:
        fail("bus.hub", f"{cfg.bus.hub!r} is not a zenoh TCP endpoint tcp/HOST:PORT (e.g. tcp/127.0.0.1:7447; "
                        "port 0 picks a free one)")
    if cfg.bus.security not in ("off", "run"):
        from rt_pipeline.io.security import security_dir_problem  # zenoh's import, only for a folder to check

        problem = security_dir_problem(cfg.bus.security)
        if problem:
            fail("bus.security", f"{cfg.bus.security!r} is neither 'off', 'run' nor a usable security folder: "
                                 f"{problem}")
    for device in cfg.devices.wait_for:
        if getattr(cfg.devices, device) != "external":
            fail("devices.wait_for", f"{device!r} is not 'external' (devices.{device} = "
                                     f"{getattr(cfg.devices, device)!r}): the launcher starts it itself")
    for device in cfg.devices.remote:
        if device not in cfg.devices.wait_for:
            fail("devices.remote", f"{device!r} is not in devices.wait_for: a remote device joins from its host and "
                                   "the launcher waits for it")


_FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_MODULE_NAME = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def _intrinsics_problem(K: Matrix) -> str:
    """What keeps ``K`` from being a camera matrix [[f, s, cx], [0, alpha f, cy], [0, 0, 1]] with focal lengths
    of at least 1 px ("" when nothing does)."""
    (f, _s, _cx), (below, af, _cy), last = K
    if below != 0.0 or tuple(last) != (0.0, 0.0, 1.0):
        return f"must be [[f, s, cx], [0, alpha f, cy], [0, 0, 1]], got {[list(row) for row in K]}"
    if not (f >= 1.0 and af >= 1.0):
        return f"focal lengths f = {f:g} px and alpha f = {af:g} px must be at least 1 px"
    return ""


def object_peak_speed(om: ObjectMotion, duration_s: float) -> float:
    """Largest speed of the object motion over [0, duration_s] (m/s)."""
    if om.kind == "static":
        return 0.0
    if om.kind in ("line", "camera_axis"):
        return 2.0 * math.pi * om.amplitude_m / om.period_s
    radius = max(om.radius_m, om.radius_m + om.radius_rate_mps * duration_s)
    return math.hypot(om.radius_rate_mps, radius * om.angular_rate_radps)


def list_experiments() -> list[str]:
    """Names of the experiment configs shipped in configs/ (the thesis's seven sets)."""
    return sorted(p.stem for p in CONFIG_DIR.glob("exp*_set*.toml"))
