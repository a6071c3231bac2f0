"""The serial velocity link over real pseudo-terminals and loop://: nothing lost, and it survives a vanished port."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import serial

from hw_emulators.devices.serial_sender import SerialSender
from rt_pipeline.io.serial_link import PtyPair, SerialReader, open_port
from rt_pipeline.wire.messages import CameraVelocity
from rt_pipeline.wire.velocity_frame import Decoder, encode, wire_time_ns

pytestmark = pytest.mark.realtime  # wall-clock timing: `make test` runs it alone


def collect(reader: SerialReader, n: int, timeout_s: float) -> list:
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        item = reader.channel.get(timeout=0.1)
        if item is not None:
            out.append(item)
    return out


def sample(seq: int) -> CameraVelocity:
    return CameraVelocity(seq, time.monotonic_ns(), (0.01, 0.05, 0.0), (0.0, 0.0, -0.05))


def test_two_processes_exchange_300_frames_at_30hz_over_a_pty_pair_with_none_lost() -> None:
    with PtyPair() as pair:
        reader = SerialReader(pair.url_b).start()
        proc = subprocess.Popen([sys.executable, "-m", "hw_emulators.devices.serial_sender", pair.url_a,
                                 "--rate", "30", "--count", "300"])
        try:
            got = collect(reader, 300, timeout_s=20.0)
            assert proc.wait(timeout=20) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            reader.stop()
    assert [s.seq for s, _ in got] == list(range(300))
    d = reader.decoder
    assert (d.frames_ok, d.crc_errors, d.framing_errors, d.sequence_gaps) == (300, 0, 0, 0)
    latencies_us = sorted((received - s.sample_time_ns) / 1e3 for s, received in got)
    assert latencies_us[len(latencies_us) // 2] < 10_000  # a generous bound; the benchmark measures it


def test_loop_url_in_process() -> None:
    port = open_port("loop://", timeout=0.05)
    reader = SerialReader("loop://", port_factory=lambda: port).start()
    sender = SerialSender("loop://", port_factory=lambda: port).start()
    try:
        for seq in range(100):
            sender.send(sample(seq))
        got = collect(reader, 100, timeout_s=10.0)
    finally:
        sender.stop()
        reader.stop()
    assert [s.seq for s, _ in got] == list(range(100))


def test_paced_link_takes_the_wire_time_of_the_baud_rate() -> None:
    with PtyPair() as pair:
        reader = SerialReader(pair.url_b).start()
        sender = SerialSender(pair.url_a, baudrate=9600, paced=True).start()
        try:
            start = time.monotonic_ns()
            for seq in range(10):
                sender.send(sample(seq))
            got = collect(reader, 10, timeout_s=10.0)
            elapsed = time.monotonic_ns() - start
        finally:
            sender.stop()
            reader.stop()
    assert len(got) == 10
    assert elapsed >= 10 * wire_time_ns(len(encode(sample(0))), 9600)  # 10 frames of 67 bytes: 0.7 s at 9600


def test_reader_survives_its_port_vanishing_and_coming_back(tmp_path) -> None:
    link_a, link_b = tmp_path / "puma", tmp_path / "laptop"
    pair = PtyPair(link_a, link_b)
    reader = SerialReader(str(link_b), backoff_s=(0.01, 0.1)).start()
    try:
        assert reader.opened.wait(5.0)  # pyserial's open flushes input: write only once the reader is open
        writer = open_port(str(link_a))
        for seq in range(5):
            writer.write(encode(sample(seq)))
        assert [s.seq for s, _ in collect(reader, 5, 5.0)] == list(range(5))
        writer.close()
        pair.close()  # the cable is pulled: both ptys vanish
        deadline = time.monotonic() + 5.0
        while reader.counters.port_errors == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert reader.counters.port_errors >= 1 and reader.alive
        time.sleep(0.2)
        pair = PtyPair(link_a, link_b)  # ... and plugged back in (new ptys behind the same names)
        writer = open_port(str(link_a))
        deadline = time.monotonic() + 5.0
        got = []
        seq = 5
        while len(got) < 5 and time.monotonic() < deadline:
            writer.write(encode(sample(seq)))
            seq += 1
            item = reader.channel.get(timeout=0.05)
            if item is not None:
                got.append(item)
        writer.close()
        assert len(got) >= 5 and reader.alive
        assert reader.counters.reopens >= 1
    finally:
        reader.stop()
        pair.close()


def test_opening_a_missing_port_names_it() -> None:
    with pytest.raises(serial.SerialException, match="/dev/does-not-exist"):
        open_port("/dev/does-not-exist")


def test_pty_pair_command_serves_two_tty_paths_until_terminated(tmp_path) -> None:
    import json
    import os

    proc = subprocess.Popen([sys.executable, "-m", "rt_pipeline.io.serial_link", "pty-pair",
                             "--link-a", str(tmp_path / "a"), "--link-b", str(tmp_path / "b")],
                            stdout=subprocess.PIPE, text=True)
    try:
        ends = json.loads(proc.stdout.readline())
        assert os.path.islink(ends["a"]) and os.isatty(os.open(ends["b"], os.O_RDWR | os.O_NOCTTY))
        a, b = open_port(ends["a"]), open_port(ends["b"], timeout=1.0)
        frame = encode(sample(1))
        a.write(frame)
        assert b.read(len(frame)) == frame
        a.close()
        b.close()
    finally:
        proc.terminate()
        assert proc.wait(timeout=5) == 0
    assert not (tmp_path / "a").exists()


def test_the_link_names_the_fault_injector_to_pyserial_only_for_a_faulty_url() -> None:
    """Production code does not import the fault injector: pyserial loads it by package name when a faulty://
    URL is opened (a fresh interpreter, so that nothing else has imported it)."""
    code = ("import sys\n"
            "from rt_pipeline.io.serial_link import open_port\n"
            "port = open_port('loop://')\n"
            "assert 'rt_pipeline.faults.serial' not in sys.modules, 'imported without a faulty URL'\n"
            "port = open_port('faulty://loop://?seed=1&drop=0.5')\n"
            "assert type(port).__module__ == 'rt_pipeline.faults.serial', type(port)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_an_end_that_never_reads_cannot_stop_the_other_direction() -> None:
    """200 kB written into end B while nobody reads end A (the PUMA never reads its end): the relay keeps its
    64 kB for A, drops and counts the rest, and frames from A still reach B."""
    with PtyPair() as pair:
        flood = os.open(pair.path_b, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        a = open_port(pair.path_a, timeout=0.05)
        b = open_port(pair.path_b, timeout=0.5)
        try:
            written, deadline = 0, time.monotonic() + 10.0
            while written < 200_000 and time.monotonic() < deadline:
                try:
                    written += os.write(flood, bytes(4096))
                except BlockingIOError:
                    time.sleep(0.001)
            time.sleep(0.2)
            assert written >= 200_000 and pair.dropped["a"] > 0 and pair.dropped["b"] == 0
            b.reset_input_buffer()  # what the flood itself sent back through its own end
            a.write(b"".join(encode(sample(k)) for k in range(5)))
            decoder = Decoder()
            got: list = []
            while len(got) < 5 and time.monotonic() < deadline:
                got += decoder.feed(b.read(4096))
            assert [s.seq for s in got] == list(range(5))
        finally:
            os.close(flood)
            a.close()
            b.close()
