"""The PUMA workstation (the thesis's QNX PC with Qmotor): 1 kHz PID on the emulated PUMA 560.

Publishes for every tick ``rtp/puma/state`` (measured joints, the camera pose as the lab computed it: encoders and
the nominal mount) and ``rtp/puma/truth`` (the plant's joints and the real camera pose, mount error included:
what the camera renders from), in batches of ``bus.state_batch`` ticks sent at once when a camera exposure
ends (``state_batch``). At 30 Hz it sends the camera twist (v_c, omega in the camera frame, from the
measured joints: exactly what the lab sent) over the serial link and on ``rtp/puma/velocity``, and the true
twist of the real camera on ``rtp/puma/true_velocity`` (ground truth for the velocity error of a run). Periods
the loop missed are run late, at the next tick, with the times they were due (``realtime.late_ticks =
"replay"``, ``LateTicks``), their 30 Hz samples included; where they are not (``hold``, or a stall of 50 ms or
more), the 30 Hz samples go on from the next one due: the ones whose time passed are skipped and counted
(``velocity_skipped``), never sent as a burst.

    python -m hw_emulators.devices.puma --config RESOLVED.json --connect tcp/127.0.0.1:PORT --serial URL
"""

from __future__ import annotations

from collections.abc import Mapping

from hw_emulators.control.camera_motion import CameraMotionPlan, plan_camera_motion
from hw_emulators.control.puma_station import PumaStation, PumaStationConfig
from hw_emulators.devices.common import (
    HostOptions,
    LateTicks,
    ReplayingTicks,
    device_arguments,
    fifo_priority,
    join_bus,
    read_config,
    run_realtime,
)
from hw_emulators.devices.serial_sender import SerialSender
from hw_emulators.devices.state_batch import StateBatcher
from hw_emulators.lab import LabSetup
from hw_emulators.models import puma560
from rt_pipeline.rt import cache as disk_cache
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import CameraVelocity, encode_robot_state
from rt_pipeline.wire.velocity_frame import encode

VELOCITY_RATE_HZ = 30.0


class SerialFrames:
    """Adapts a byte link (``write(bytes)``, e.g. the lockstep runtime's serial line) to ``send(sample)``."""

    def __init__(self, link) -> None:
        self.link = link
        self.sent = 0

    def send(self, sample: CameraVelocity) -> None:
        self.link.write(encode(sample))
        self.sent += 1


class PumaDevice(ReplayingTicks):
    """The PUMA's 1 kHz loop as a device component (see ``hw_emulators.devices.common``)."""

    name = "puma"

    def __init__(self, config: Mapping, bus, serial, plan_cache: dict | None = None) -> None:
        setup = LabSetup.from_config(config, plan_cache)
        scenario, options, layout = setup.scenario, setup.options, setup.layout
        self.period_ns = round(options.dt * 1e9)
        key = (repr(scenario), repr(options))
        plan = plan_cache.get(key) if plan_cache is not None else None
        if plan is None:
            plan = _kept_plan(scenario, options, layout)
            if plan_cache is not None:
                plan_cache[key] = plan
        self.station = PumaStation(PumaStationConfig(dt=options.dt, tool_true=options.tool_true,
                                                     tool_nominal=options.tool_nominal), plan)
        self.start_time_ns = round(float(plan.t[0]) * 1e9)
        self.end_time_ns = round(float(plan.t[-1]) * 1e9)
        self.measured_run_ns = round(scenario.duration_s * 1e9)
        self.serial = serial
        # state and truth go out in batches (bus.state_batch), each flushed at once when a camera exposure ends
        self.states = StateBatcher.from_config((bus.publisher(keys.PUMA_STATE), bus.publisher(keys.PUMA_TRUTH)),
                                               config)
        self.velocity_pub = bus.publisher(keys.PUMA_VELOCITY)
        self.true_velocity_pub = bus.publisher(keys.PUMA_TRUE_VELOCITY)
        self._velocity_period_ns = round(1e9 / VELOCITY_RATE_HZ)
        # 30 Hz on the experiment clock: samples at k * period, the first at or after the start
        self._next_velocity_ns = -(-self.start_time_ns // self._velocity_period_ns) * self._velocity_period_ns
        self.late_ticks = LateTicks.from_config(config, self.period_ns)
        self.seq = 0
        self.velocity_seq = 0
        self.velocity_skipped = 0  # 30 Hz samples whose time passed during missed periods
        self.epoch_ns = 0  # the sender's clock at the experiment's t = 0 (set by the runtime)
        # link.emulated_clock_offset_s: the serial frames are stamped on a robot PC's own clock, this far off
        self.serial_clock_offset_ns = round(float(config.get("link", {}).get("emulated_clock_offset_s", 0.0)) * 1e9)

    def begin_controlled_stop(self, t_ns: int) -> None:
        """The supervisor is gone: the arm decelerates to rest and holds (``StationBook.begin_stop``)."""
        if self.station is not None:
            self.station.begin_controlled_stop(t_ns / 1e9)

    def _tick(self, t_ns: int) -> None:
        """One control tick at experiment time t_ns; messages carry the sender's clock, epoch_ns + t_ns."""
        station = self.station
        station.update(t_ns / 1e9)
        stamp = self.epoch_ns + t_ns
        plant = station.plant
        self.states.add(t_ns, encode_robot_state(self.seq, stamp, station.q_measured, station.qd_measured,
                                                 *station.lab_pose_quaternion),
                        encode_robot_state(self.seq, stamp, plant.q, plant.qd, *station.true_pose_quaternion))
        self.seq += 1
        if t_ns >= self._next_velocity_ns:
            v_c, w_c = station.sent_twist()
            self.serial.send(CameraVelocity(self.velocity_seq, stamp + self.serial_clock_offset_ns, v_c, w_c))
            self.velocity_pub.put(CameraVelocity(self.velocity_seq, stamp, v_c, w_c).encode())
            _, _, v_true, w_true = station.true_state()  # ground truth for the velocity error of the run
            self.true_velocity_pub.put(CameraVelocity(self.velocity_seq, stamp, v_true, w_true).encode())
            self.velocity_seq += 1
            behind = (t_ns - self._next_velocity_ns) // self._velocity_period_ns  # whole periods past this one
            self.velocity_skipped += behind
            self._next_velocity_ns += (behind + 1) * self._velocity_period_ns

    def flush(self) -> None:
        """The loop has ended: send the state and truth samples still held in a batch."""
        self.states.flush()

    def stats(self) -> dict:
        """For the final statistics line: velocity samples skipped, missed periods run late, frames the paced
        serial sender dropped (its queue full) and its write errors."""
        return {"velocity_skipped": self.velocity_skipped, "replayed_ticks": self.late_ticks.replayed,
                "serial_dropped": getattr(self.serial, "dropped", 0),
                "serial_write_errors": getattr(self.serial, "write_errors", 0)}


def _kept_plan(scenario, options, layout) -> CameraMotionPlan:
    """The camera's motion plan for this scenario and lab, from the disk cache (``rt.cache``) or planned and kept
    there (planning takes about 0.15 s)."""
    name = disk_cache.key("camera plan", repr(scenario), repr(options), repr(layout.camera_start.tolist()))
    return disk_cache.kept("plan", name, lambda: plan_camera_motion(
        scenario.twist, scenario.duration_s, layout.camera_start, puma560.DOWNWARD_START_Q, options.tool_nominal,
        dt=options.dt), CameraMotionPlan)


def warm_up() -> None:
    """Load the compiled dynamics and kinematics kernels (``puma560.load_kernels``) before a run starts."""
    puma560.load_kernels()


def lockstep_component(config: Mapping, bus, serial_link, seed: int = 0, cache: dict | None = None) -> PumaDevice:
    """The device for the lockstep runtime: ``serial_link`` is a byte line (``write(bytes)``)."""
    return PumaDevice(config, bus, SerialFrames(serial_link), plan_cache=cache)


def main(argv: list[str] | None = None) -> int:
    args = device_arguments("python -m hw_emulators.devices.puma", serial=True).parse_args(argv)
    config = read_config(args.config)
    session = join_bus(args, "python -m hw_emulators.devices.puma")
    sender = SerialSender(args.serial, baudrate=int(config.get("link", {}).get("baudrate", 115200)),
                          paced=bool(config.get("link", {}).get("paced", True))).start()
    try:
        device = PumaDevice(config, session, sender)
        return run_realtime(device, session, fifo_priority(args, config),
                            peer_stale_s=float(config.get("realtime", {}).get("peer_stale_s", 0.5)),
                            host=HostOptions.from_config(config, robot=True),
                            control_key_file=args.control_key, clock_offset_ns=args.clock_offset_ns)
    finally:
        sender.stop()
        session.close()


if __name__ == "__main__":
    raise SystemExit(main())

