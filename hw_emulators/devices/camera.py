"""The camera (a mvBlueFox-120a on the PUMA's tool, 640x480 at 30 Hz) as a device.

It listens to the robots' truth streams (``rtp/puma/truth``: the real camera pose; ``rtp/two_link/truth``: the
marker), keeps the last few hundred milliseconds of them, and renders frame k, exposed around t_k = k / 30 s,
once the poses over its exposure have arrived: the renderer (``hw_emulators.scene.renderer``) interpolates the
camera and the marker across the exposure for motion blur, then applies the sensor model. Each frame goes out on
``rtp/camera/frame`` as a ``FrameHeader`` (exposure mid-time, sequence number) followed by the raw 8-bit grey
pixels. Frames are rendered with the TRUE intrinsics (camera.K_c_true) and the real camera mount.

    python -m hw_emulators.devices.camera --config RESOLVED.json --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

import atexit
import bisect
import math
import threading
import time
from collections import deque
from collections.abc import Mapping

import cv2
import numpy as np

from hw_emulators.devices.common import (
    HostOptions,
    device_arguments,
    fifo_priority,
    join_bus,
    read_config,
    run_realtime,
)
from hw_emulators.lab import LabSetup
from hw_emulators.models import two_link
from hw_emulators.scene.renderer import (
    MarkerPose,
    SceneModel,
    SceneRenderer,
    SensorModel,
    table_texture,
    unit_noise,
)
from rt_pipeline.errors import WireError
from rt_pipeline.rt import cache as disk_cache
from rt_pipeline.rt.stats import Histogram
from rt_pipeline.wire import keys
from rt_pipeline.wire.fault_schedule import SCENE_KINDS, parse_fault_schedule
from rt_pipeline.wire.messages import (
    DEFAULT_SAMPLE_WINDOW_S,
    FrameHeader,
    RobotState,
    decode,
    sample_time,
    split_robot_states,
)

FRAME_RATE_HZ = 30.0
#: real time: the loop's ticks per frame period (30 Hz: 3 x 11 111 111 ns is the frame period exactly)
TICKS_PER_FRAME = 3
#: the backlog a camera behind its frames works off (100 ms at 30 Hz); older unrendered frames are dropped
MAX_BACKLOG_FRAMES = 3


def _quaternion_to_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class _History:
    """Time-ordered RobotState samples of one stream (bounded), kept as their wire bytes: only the two samples
    around an interpolation time are decoded (a frame needs a few of the ~70 poses that arrive per frame)."""

    def __init__(self, capacity: int = 400) -> None:
        self.t: deque[int] = deque(maxlen=capacity)
        self.raw: deque[bytes] = deque(maxlen=capacity)

    def add(self, sample_time_ns: int, data: bytes) -> None:
        """A validated RobotState message (``split_robot_states``) with its sample time; older ones are dropped."""
        if not self.t or sample_time_ns > self.t[-1]:
            self.t.append(sample_time_ns)
            self.raw.append(data)

    @property
    def newest_ns(self) -> int | None:
        return self.t[-1] if self.t else None

    def _msg(self, i: int) -> RobotState:
        return decode(self.raw[i])  # type: ignore[return-value]  # validated on arrival

    def around(self, t_ns: float) -> tuple[RobotState, RobotState, float]:
        ts = self.t
        if t_ns <= ts[0]:
            first = self._msg(0)
            return first, first, 0.0
        if t_ns >= ts[-1]:
            last = self._msg(-1)
            return last, last, 0.0
        i = bisect.bisect_right(ts, t_ns)
        a = (t_ns - ts[i - 1]) / (ts[i] - ts[i - 1])
        return self._msg(i - 1), self._msg(i), a


def _lerp(a: tuple[float, ...], b: tuple[float, ...], s: float) -> tuple[float, ...]:
    return tuple(x + s * (y - x) for x, y in zip(a, b, strict=True))


class UnitNoise:
    """The standard-normal field of frame ``seq`` (float32, reproducible per (seed, seq)), made one frame ahead.

    The field depends on nothing but (seed, seq) (``renderer.unit_noise``), so after frame k a worker thread
    draws frame k + 1's while the caller goes on (``cv2.randn`` releases the GIL): the draw leaves the caller's
    thread, and the numbers are the renderer's own. The returned array stays valid until the next
    ``get``.
    """

    def __init__(self, shape: tuple[int, int], seed: int) -> None:
        self.seed = int(seed)
        self._buffers = (np.zeros(shape, np.float32), np.zeros(shape, np.float32))
        self._cv = threading.Condition()
        self._request: int | None = None  # seq the worker is asked to draw
        self._ready: int | None = None  # seq whose field is in _buffers[seq % 2]
        self._worker: threading.Thread | None = None
        self._closed = False
        atexit.register(self.close)  # a worker inside cv2 at interpreter exit would abort the process

    def get(self, seq: int) -> np.ndarray:
        seq = int(seq)
        with self._cv:
            if self._worker is None:
                self._worker = threading.Thread(target=self._run, name="sensor-noise", daemon=True)
                self._worker.start()
            if self._ready != seq and self._request != seq:
                self._wait_idle()
                self._request = seq
                self._cv.notify_all()
            while self._ready != seq:
                self._cv.wait()
            self._request = seq + 1  # draw the next frame's while this one is used
            self._cv.notify_all()
            return self._buffers[seq % 2]

    def _wait_idle(self) -> None:
        while self._request is not None and self._ready != self._request:
            self._cv.wait()

    def close(self) -> None:
        """Stop the worker (waits for a draw under way)."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=2.0)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (self._request is None or self._request == self._ready):
                    self._cv.wait()
                if self._closed:
                    return
                seq = self._request
            unit_noise(self._buffers[seq % 2], self.seed, seq)
            with self._cv:
                self._ready = seq
                self._cv.notify_all()


def _kept_texture(scene: SceneModel) -> np.ndarray:
    """The scene's table texture, from the disk cache (``rt.cache``) or made and kept there."""
    return disk_cache.kept("texture", disk_cache.key("table texture", repr(scene)), lambda: table_texture(scene),
                           np.ndarray)


def sensor_model(cam: Mapping, seed: int = 0) -> SensorModel:
    """The sensor model of the config's camera section."""
    return SensorModel(exposure_s=float(cam["exposure_s"]), full_well_e=float(cam["full_well_e"]),
                       illumination_e_per_s=float(cam["illumination_e_per_s"]),
                       read_noise_e=float(cam["read_noise_e"]), gain_dn_per_e=float(cam["gain_dn_per_e"]),
                       noise=bool(cam["sensor_noise"]), motion_blur=bool(cam["motion_blur"]),
                       optical_blur_sigma_px=float(cam["optical_blur_sigma_px"]), seed=seed)


class CameraDevice:
    """Renders a frame for each exposure whose poses have arrived; ``step(t_ns)`` at any rate >= 30 Hz.

    A step renders at most one frame: the oldest unrendered one among the newest ``MAX_BACKLOG_FRAMES`` whose
    exposure has ended and whose poses are in, so a short delay (a slow first render, poses that arrive in a
    bunch) is worked off over the next ticks with nothing lost. A camera that falls further behind (a stalled
    loop, renders slower than the frame rate) drops the older frames still unrendered and counts them
    (``dropped``): frame numbers skip, and what goes out stays fresh instead of a backlog worked off late in one
    long tick. A frame whose poses are late
    waits two frame periods for them, then goes out with the poses there are (``late_poses``)."""

    name = "camera"

    def __init__(self, config: Mapping, bus, seed: int = 0, period_ns: int = 1_000_000,
                 sensor: SensorModel | None = None, cache: dict | None = None) -> None:
        setup = LabSetup.from_config(config, cache)
        scenario, layout = setup.scenario, setup.layout
        cam = config["camera"]
        self.frame_period_ns = round(1e9 / float(cam.get("frame_rate_hz", FRAME_RATE_HZ)))
        self.sensor = sensor or sensor_model(cam, seed)
        scene = SceneModel(table_height_m=layout.marker_plane_z)
        self.renderer = SceneRenderer(np.array(cam["K_c_true"]), None, scene, self.sensor, int(cam["width_px"]),
                                      int(cam["height_px"]), table_texture=_kept_texture(scene))
        self.renderer.unit_noise = UnitNoise((self.renderer.height, self.renderer.width), self.sensor.seed)
        self.period_ns = int(period_ns)
        self.start_time_ns = 0
        self.end_time_ns = round(scenario.duration_s * 1e9) + self.frame_period_ns
        self.duration_ns = round(scenario.duration_s * 1e9)
        self.moving = scenario.object_kind != "static"
        self.static_marker = MarkerPose(layout.target_start)
        self._start_pose = np.asarray(layout.camera_start, dtype=float)
        self.arm_params = setup.two_link
        schedule = parse_fault_schedule(config.get("faults", {}).get("schedule", ""))
        self._out_of_view = [(f.start_s, f.end_s) for f in schedule if f.kind in SCENE_KINDS]
        self.camera_truth = bus.subscribe_fifo(keys.PUMA_TRUTH, 4096)
        self.target_truth = bus.subscribe_fifo(keys.TWO_LINK_TRUTH, 4096)
        self.frame_pub = bus.publisher(keys.CAMERA_FRAME)
        self._camera = _History()
        self._target = _History()
        self.next_frame = 0
        self.last_frame = self.duration_ns // self.frame_period_ns  # the last exposure of the run
        self.rendered = 0
        self.dropped = 0  # frames never rendered: a newer one was ready first (the camera fell behind)
        self.bad_messages = 0
        self.off_clock = 0  # poses stamped further than bus.sample_window_s from the camera's clock: dropped
        self.window_ns = round(float(config.get("bus", {}).get("sample_window_s", DEFAULT_SAMPLE_WINDOW_S)) * 1e9)
        self.late_poses = 0  # frames rendered before the poses over their whole exposure had arrived
        self.last_render_ns = 0
        self.pose_wait_s = 0.0  # real time: how long a due frame waits for its last pose (lockstep: never)
        self.render_us = Histogram()  # poses in to frame published (render, sensor model, encode, put)
        self.epoch_ns = 0  # the sender's clock at the experiment's t = 0 (set by the runtime)
        self.clock_offset_ns = 0  # the run's clock less this host's (set by the runtime on another host)

    # -- inputs -----------------------------------------------------------------------------------
    def _drain(self, now_ns: int | None = None) -> None:
        """Take in the poses that have arrived; one stamped more than ``window_ns`` from ``now_ns`` (the
        camera's clock on the run's time base, default CLOCK_MONOTONIC + ``clock_offset_ns``) is counted in
        ``off_clock`` and dropped: a pose from the future would hold every later one out of the history, one from
        the distant past is of no frame."""
        now_ns = time.monotonic_ns() + self.clock_offset_ns if now_ns is None else now_ns
        for sub, history in ((self.camera_truth, self._camera), (self.target_truth, self._target)):
            while (sample := sub.try_recv()) is not None:
                try:
                    for data in split_robot_states(sample.payload.to_bytes()):  # a batch of samples (WIRE.md)
                        t = sample_time(data)  # checked by the split
                        if abs(t - now_ns) > self.window_ns:
                            self.off_clock += 1
                        else:
                            history.add(t, data)
                except WireError:
                    self.bad_messages += 1

    def _camera_pose(self, t_s: float) -> np.ndarray:
        a, b, s = self._camera.around(t_s * 1e9)
        T = np.eye(4)
        T[:3, :3] = _quaternion_to_matrix(_lerp(a.orientation, b.orientation, s))  # nlerp: tiny steps here
        T[:3, 3] = _lerp(a.position, b.position, s)
        return T

    def _marker(self, t_s: float) -> MarkerPose | None:
        if self._out_of_view and any(a <= t_s - self.epoch_ns / 1e9 < b for a, b in self._out_of_view):
            return None  # a fault window: the marker is not in the scene
        if not self.moving or not self._target.t:
            return self.static_marker
        a, b, s = self._target.around(t_s * 1e9)
        return MarkerPose(_lerp(a.position, b.position, s))

    def _arm(self, t_s: float) -> np.ndarray | None:
        if self.arm_params is None or not self._target.t:
            return None
        a, b, s = self._target.around(t_s * 1e9)
        q = _lerp(a.q, b.q, s)
        p = self.arm_params
        base = np.array(p.base_position_m)
        a1 = q[0] + p.base_yaw_rad
        l1, _ = p.link_lengths_m
        elbow = base + l1 * np.array([math.cos(a1), math.sin(a1), 0.0])
        return np.vstack([base, elbow, np.array(two_link.end_effector_position(q, p))])

    # -- the loop ---------------------------------------------------------------------------------
    def warm_up(self) -> None:
        """Render one frame of the start pose without sending it (set-up, before the run): the loop's first tick
        then pays for no one-time cost (buffers, OpenCV's threads, the noise worker)."""
        self.renderer.render(0, self._start_pose, self.static_marker, None, seq=0)

    def idle(self) -> None:
        """Take in the poses that have arrived (while the loop has not started): the first tick finds a short
        queue instead of the whole pre-roll's."""
        self._drain()

    def step(self, t_ns: int) -> None:
        """Render the newest frame whose exposure has ended by experiment time t_ns and whose poses are in (or
        have been waited for two frame periods); drop and count the older ones not rendered (class docstring)."""
        fp = self.frame_period_ns
        half = round(self.sensor.exposure_s * 1e9 / 2)
        if t_ns < self.next_frame * fp + half or self.next_frame > self.last_frame:
            return  # nothing due: the truth samples wait in their queues (a frame period holds ~70 of them)
        self._drain(self.epoch_ns + t_ns)
        if self._camera.newest_ns is None:
            return
        due = min((t_ns - half) // fp, self.last_frame)  # the newest exposure that has ended
        if self.pose_wait_s > 0.0 and self._posed_frame(half) < due:
            self._wait_for_poses(self.epoch_ns + due * fp + half)
        k = min(due, self._posed_frame(half))
        if k < self.next_frame:  # no due frame has its poses: wait, up to two frame periods
            k = min(due, (t_ns - half - 2 * fp) // fp)
            if k < self.next_frame:
                return
            self.late_poses += 1
        oldest = max(self.next_frame, k - (MAX_BACKLOG_FRAMES - 1))  # a short backlog is worked off, frame by frame
        self.dropped += oldest - self.next_frame
        self.next_frame = oldest
        self._render(self.epoch_ns + oldest * fp)

    def _posed_ns(self) -> int | None:
        """The time up to which the poses a frame needs have arrived: the camera's, and the marker's when the
        target moves (its two-link arm's batches may come a little after the PUMA's); None before any."""
        newest = self._camera.newest_ns
        if newest is not None and self.moving:
            target = self._target.newest_ns
            newest = None if target is None else min(newest, target)
        return newest

    def _posed_frame(self, half_ns: int) -> int:
        """The newest frame whose poses over its whole exposure have arrived (-1 for none yet)."""
        newest = self._posed_ns()
        return -1 if newest is None else (newest - self.epoch_ns - half_ns) // self.frame_period_ns

    def finish(self) -> None:
        """The loop has ended: render the run's last frames not out yet, at most ``MAX_BACKLOG_FRAMES`` (poses
        permitting, as in ``step``); older ones still unrendered are dropped and counted, not worked off."""
        while self.next_frame <= self.last_frame:
            before = self.next_frame
            self.step(self.duration_ns + 3 * self.frame_period_ns)
            if self.next_frame == before:
                break

    def _wait_for_poses(self, needed_ns: int) -> None:
        """Real time: poll the truth queue (every 0.2 ms, up to ``pose_wait_s``) until the pose at the end of
        the exposure is in, so a frame goes out as soon as it can be rendered."""
        deadline = time.monotonic() + self.pose_wait_s
        while (self._posed_ns() or 0) < needed_ns and time.monotonic() < deadline:
            time.sleep(0.0002)
            self._drain()

    def _render(self, mid_ns: int) -> None:
        """Render the frame exposed around ``mid_ns`` (the sender's clock, like the truth samples)."""
        start = time.perf_counter_ns()
        frame = self.renderer.render(mid_ns, self._camera_pose, self._marker, self._arm if self.moving else None,
                                     seq=self.next_frame)
        image = np.ascontiguousarray(frame.image)
        h, w = image.shape
        header = FrameHeader(self.next_frame, mid_ns, w, h, w, FrameHeader.GREY8,
                             round(self.sensor.exposure_s * 1e9))
        self.frame_pub.put(header.encode() + image.tobytes())
        self.last_render_ns = time.perf_counter_ns() - start
        self.render_us.add(self.last_render_ns / 1e3)
        self.next_frame += 1
        self.rendered += 1

    def stats(self) -> dict:
        return {"render_us": self.render_us.percentiles(), "rendered": self.rendered, "dropped": self.dropped,
                "late_poses": self.late_poses, "off_clock": self.off_clock, "bad_messages": self.bad_messages}


def lockstep_component(config: Mapping, bus, serial_link=None, seed: int = 0, cache: dict | None = None
                       ) -> CameraDevice:
    return CameraDevice(config, bus, seed=seed, cache=cache)


def main(argv: list[str] | None = None) -> int:
    args = device_arguments("python -m hw_emulators.devices.camera").parse_args(argv)
    config = read_config(args.config)
    session = join_bus(args, "python -m hw_emulators.devices.camera")
    try:
        # in real time the loop wakes three times a frame, one of them just after each exposure has ended: a frame
        # that falls due during a slow one is rendered a third of a frame later, not dropped with its period
        threads = int(config.get("realtime", {}).get("opencv_threads", 1))
        if threads:
            cv2.setNumThreads(threads)  # realtime.opencv_threads: one renders as fast on two cores, at half the CPU
        device = CameraDevice(config, session, seed=args.seed)
        device.period_ns = device.frame_period_ns // TICKS_PER_FRAME
        # wake just after the exposure ends, then wait (briefly) for the pose at its end to arrive
        device.start_time_ns = round(device.sensor.exposure_s * 1e9 / 2) + 300_000
        device.pose_wait_s = 0.010
        device.warm_up()
        return run_realtime(device, session, fifo_priority(args, config, "camera_fifo_priority"),
                            trim_memory_every_s=1.0,  # RSS = what is in use
                            host=HostOptions.from_config(config, robot=False),
                            control_key_file=args.control_key, clock_offset_ns=args.clock_offset_ns)
    finally:
        session.close()


if __name__ == "__main__":
    raise SystemExit(main())
