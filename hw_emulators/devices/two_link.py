"""The two-link workstation (the second QNX PC): 1 kHz RISE on the emulated two-link arm carrying the target.

Publishes for every tick ``rtp/two_link/state`` (measured joints, the target's position as the lab computed it
from the encoders) and ``rtp/two_link/truth`` (the plant's joints and the target's true position), in batches of
``bus.state_batch`` ticks sent at once when a camera exposure ends (``state_batch``). In a static-target
experiment the marker is fixed to the table and the arm stands still beside it; the streams then carry the
marker's fixed position.

    python -m hw_emulators.devices.two_link --config RESOLVED.json --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

from collections.abc import Mapping

from hw_emulators.control.two_link_station import TwoLinkStation, TwoLinkStationConfig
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
from hw_emulators.devices.state_batch import StateBatcher
from hw_emulators.lab import LabSetup
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import encode_robot_state

IDENTITY = (1.0, 0.0, 0.0, 0.0)


class TwoLinkDevice(ReplayingTicks):
    """The two-link's 1 kHz loop as a device component (see ``hw_emulators.devices.common``)."""

    name = "two_link"

    def __init__(self, config: Mapping, bus, cache: dict | None = None) -> None:
        setup = LabSetup.from_config(config, cache)
        scenario, options = setup.scenario, setup.options
        self.period_ns = round(options.dt * 1e9)
        self.layout = setup.layout
        self.station: TwoLinkStation | None = None
        if setup.two_link is not None:
            self.station = TwoLinkStation(TwoLinkStationConfig(dt=options.dt, ramp_time_s=options.ramp_time_s),
                                          setup.two_link, self.layout.target_path)
        self.start_time_ns = round(-options.ramp_time_s * 1e9)
        self.end_time_ns = round((scenario.duration_s + 1.0) * 1e9)
        # in batches (bus.state_batch), each flushed at once when a camera exposure ends
        self.states = StateBatcher.from_config(
            (bus.publisher(keys.TWO_LINK_STATE), bus.publisher(keys.TWO_LINK_TRUTH)), config)
        self.late_ticks = LateTicks.from_config(config, self.period_ns)
        self.seq = 0
        self.epoch_ns = 0  # the sender's clock at the experiment's t = 0 (set by the runtime)

    def begin_controlled_stop(self, t_ns: int) -> None:
        """The supervisor is gone: the arm decelerates to rest and holds (``StationBook.begin_stop``)."""
        if self.station is not None:
            self.station.begin_controlled_stop(t_ns / 1e9)

    def _tick(self, t_ns: int) -> None:
        stamp = self.epoch_ns + t_ns
        st = self.station
        if st is None:
            p = self.layout.target_start
            msg = encode_robot_state(self.seq, stamp, (0.0, 0.0), (0.0, 0.0), p, IDENTITY)
            self.states.add(t_ns, msg, msg)
        else:
            st.update(t_ns / 1e9)
            self.states.add(t_ns, encode_robot_state(self.seq, stamp, st.q_measured, st.controller.qd_estimate,
                                                     st.tip_measured, IDENTITY),
                            encode_robot_state(self.seq, stamp, st.plant.q, st.plant.qd, st.tip_true, IDENTITY))
        self.seq += 1

    def flush(self) -> None:
        """The loop has ended: send the state and truth samples still held in a batch."""
        self.states.flush()

    def stats(self) -> dict:
        """For the final statistics line: the missed periods run late (``LateTicks``)."""
        return {"replayed_ticks": self.late_ticks.replayed}


def lockstep_component(config: Mapping, bus, serial_link=None, seed: int = 0, cache: dict | None = None
                       ) -> TwoLinkDevice:
    return TwoLinkDevice(config, bus, cache)


def main(argv: list[str] | None = None) -> int:
    args = device_arguments("python -m hw_emulators.devices.two_link").parse_args(argv)
    config = read_config(args.config)
    session = join_bus(args, "python -m hw_emulators.devices.two_link")
    try:
        return run_realtime(TwoLinkDevice(config, session), session, fifo_priority(args, config),
                            peer_stale_s=float(config.get("realtime", {}).get("peer_stale_s", 0.5)),
                            host=HostOptions.from_config(config, robot=True),
                            control_key_file=args.control_key, clock_offset_ns=args.clock_offset_ns)
    finally:
        session.close()


if __name__ == "__main__":
    raise SystemExit(main())
