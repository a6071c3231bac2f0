"""The zenoh bus on loopback: explicit endpoints, no multicast, and 1 kHz state with none lost."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port
from rt_pipeline.wire.messages import RobotState, decode
from rt_pipeline.wire.qos import STREAMS

pytestmark = pytest.mark.realtime  # wall-clock timing: `make test` runs it alone


def test_default_config_stays_on_loopback_without_multicast() -> None:
    config = BusConfig()
    assert config.multicast_scouting is False
    assert all("127.0.0.1" in e for e in config.listen)
    assert config.warnings() == []
    assert BusConfig(listen=("tcp/0.0.0.0:7447",)).warnings()
    with pytest.raises(ValueError):
        BusConfig(mode="everything")


def test_streams_have_distinct_priorities_for_velocity_state_and_frames() -> None:
    prios = {STREAMS[s].priority for s in ("velocity", "state", "frame")}
    assert len(prios) == 3


def test_two_processes_exchange_state_at_1khz_for_10s_with_none_lost() -> None:
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    count = 10_000
    with Bus(BusConfig(listen=(hub,))) as bus:
        sub = bus.subscribe_fifo("rtp/test/state", capacity=count + 100)
        proc = subprocess.Popen([sys.executable, "-m", "rt_pipeline.io.bus", "publish", hub, "--count", str(count)])
        seqs, latencies = [], []
        try:
            deadline = time.monotonic() + 40.0
            while len(seqs) < count and time.monotonic() < deadline:
                sample = sub.try_recv()
                if sample is None:
                    if proc.poll() not in (None, 0):
                        break
                    time.sleep(0.001)
                    continue
                now = time.monotonic_ns()
                msg = decode(sample.payload.to_bytes())
                assert isinstance(msg, RobotState)
                seqs.append(msg.seq)
                latencies.append(now - msg.sample_time_ns)
            assert proc.wait(timeout=20) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert seqs == list(range(count))
    latencies.sort()
    assert latencies[len(latencies) // 2] < 10_000_000  # generous; `benchmarks/` measures the real figure


def test_warnings_catch_every_all_interfaces_form_and_multicast() -> None:
    import zenoh

    from rt_pipeline.io.bus import listens_on_all_interfaces, zenoh_config_warnings

    for endpoint in ("tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/:7447", "udp/0.0.0.0:7447", "tls/[::]:7447",
                     "tcp/[::]:0#iface=eth0", "quic/0.0.0.0:7447?x=y"):
        assert listens_on_all_interfaces(endpoint), endpoint
        assert BusConfig(listen=(endpoint,)).warnings(), endpoint
    for endpoint in ("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447", "tcp/192.168.1.5:7447",
                     "unixsock-stream//tmp/zenoh.sock"):
        assert not listens_on_all_interfaces(endpoint), endpoint
    both = BusConfig(listen=("tcp/127.0.0.1:0", "tcp/:7447"), multicast_scouting=True).warnings()
    assert len(both) == 2 and "tcp/:7447" in both[0] and "multicast" in both[1]
    assert len(zenoh_config_warnings(zenoh.Config())) == 2  # zenoh's own default: every interface, multicast on
