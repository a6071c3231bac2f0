"""Serial fault injection over real pseudo-terminals: every fault is counted exactly, every good frame is used.

Each test makes its own PtyPair, writes frames through ``faulty://<pty>?...`` (or reads through it), reads them
with a ``SerialReader`` and reconciles the reader's decoder with the injector's ledger: the samples received are
exactly ``ledger.passed`` (in order), every counter equals ``ledger.expected_counters()`` and the fault-specific
relation holds (e.g. crc_errors + framing_errors == bit flips). The ledger's rule is in ``rt_pipeline.faults.serial``.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time

import pytest
import serial

from hw_emulators.devices.serial_sender import SerialSender
from rt_pipeline.faults import serial as faulty
from rt_pipeline.io.serial_link import PtyPair, SerialReader, open_port
from rt_pipeline.wire.messages import CameraVelocity
from rt_pipeline.wire.velocity_frame import FRAME_SIZE, Decoder, encode

MAX_ABS = 10.0  # m/s and rad/s: the receiver's plausibility limit (range faults write 1e6)
FRAMES = 300


def sample(seq: int) -> CameraVelocity:
    return CameraVelocity(seq, 1_000_000 + seq * 33_333_333, (0.01 * math.sin(seq), 0.05, 0.0),
                          (0.0, 0.001 * seq, -0.05))


class Link:
    """One pty pair, a SerialReader on end B and a sender port on end A; faults on write (A) or read (B)."""

    def __init__(self, query: str, on: str = "write") -> None:
        self.pair = PtyPair()
        self.on = on
        self.opened = threading.Event()
        self.reader_ports: list[serial.SerialBase] = []
        reader_url = self.pair.url_b if on == "write" else f"faulty://{self.pair.url_b}?on=read&{query}"

        def factory() -> serial.SerialBase:
            port = open_port(reader_url)
            self.reader_ports.append(port)
            self.opened.set()
            return port

        self.reader = SerialReader(reader_url, port_factory=factory)
        self.reader.decoder = Decoder(max_abs=MAX_ABS)
        self.reader.start()
        assert self.opened.wait(5.0), "the reader did not open its port"  # opening flushes the tty's input
        sender_url = f"faulty://{self.pair.url_a}?{query}" if on == "write" else self.pair.url_a
        self.port = open_port(sender_url)
        self.sender = SerialSender(sender_url, port_factory=lambda: self.port)
        self.bytes_sent = 0
        self.closed = False

    @property
    def ledger(self) -> faulty.FaultLedger:
        return self.port.ledger if self.on == "write" else self.reader_ports[-1].ledger

    def send(self, seqs) -> None:
        for seq in seqs:
            self.sender.send(sample(seq))
            self.bytes_sent += len(encode(sample(seq)))
        assert self.sender.write_errors == 0, self.sender.last_error

    def finish(self, timeout_s: float = 10.0) -> list[int]:
        """Close the sender (a held-back frame goes out), wait until the reader has decoded every byte."""
        if self.on == "write":
            self.port.close()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ledger = self.ledger
            if ledger.bytes_in == self.bytes_sent and self.reader.decoder.bytes_in == ledger.bytes_out:
                break
            time.sleep(0.005)
        time.sleep(0.02)  # nothing more may arrive: a late byte would show as a mismatch below
        alive = self.reader.alive
        self.close()
        assert alive, "the reader thread died"
        assert self.reader.counters.port_errors == 0, self.reader.last_error
        return [s.seq for s, _ in self.reader.channel.drain()]

    def close(self) -> None:
        """Idempotent tear-down (also after a failure); PtyPair.close must run once (its fds are then reused)."""
        self.reader.stop()
        with contextlib.suppress(Exception):
            self.port.close()
        if not self.closed:
            self.closed = True
            self.pair.close()


def run(query: str, frames: int = FRAMES, on: str = "write") -> tuple[list[int], Decoder, faulty.FaultLedger]:
    link = Link(query, on)
    try:
        link.send(range(frames))
        received = link.finish()
    finally:
        link.close()
    return received, link.reader.decoder, link.ledger


def reconcile(received: list[int], decoder: Decoder, ledger: faulty.FaultLedger, frames: int) -> dict[str, int]:
    """The checks every fault test makes; returns the decoder's counters."""
    counters = decoder.counters()
    assert received == ledger.passed  # every good frame arrives, in order, and is handed on
    assert counters == ledger.expected_counters()
    assert ledger.frames_in == frames and ledger.accounted() == frames  # every frame is passed, lost or held
    assert decoder.buffered <= decoder.max_frame
    return counters


def lost(ledger: faulty.FaultLedger, kind: str) -> list[int]:
    return ledger.lost[kind]


def test_clean_link_passes_everything_untouched() -> None:
    received, d, ledger = run("seed=0")
    c = reconcile(received, d, ledger, FRAMES)
    assert received == list(range(FRAMES)) and c["frames_ok"] == FRAMES
    assert sum(ledger.counts.values()) == 0 and c["crc_errors"] == c["framing_errors"] == 0


def test_bit_flips_are_crc_or_framing_errors_one_per_flipped_frame() -> None:
    received, d, ledger = run("seed=1&bitflip=0.2")
    c = reconcile(received, d, ledger, FRAMES)
    n = ledger.counts["bitflip"]
    assert n > 30
    assert c["crc_errors"] + c["framing_errors"] == n
    assert c["crc_errors"] > 0  # most flips hit a data byte: the CRC catches them
    assert sorted(set(range(FRAMES)) - set(received)) == lost(ledger, "bitflip")


def test_multi_bit_flips_are_caught_too() -> None:
    received, d, ledger = run("seed=2&bitflip=0.2&bits=5")
    c = reconcile(received, d, ledger, FRAMES)
    assert c["crc_errors"] + c["framing_errors"] == ledger.counts["bitflip"] > 30


def test_truncated_frames_are_framing_errors() -> None:
    received, d, ledger = run("seed=3&truncate=0.2")
    c = reconcile(received, d, ledger, FRAMES)
    assert c["framing_errors"] == ledger.counts["truncate"] > 30 and c["crc_errors"] == 0
    assert len(received) == FRAMES - ledger.counts["truncate"]


def test_a_stray_delimiter_splits_a_frame_into_two_framing_errors() -> None:
    received, d, ledger = run("seed=4&stray=0.2")
    c = reconcile(received, d, ledger, FRAMES)
    assert c["crc_errors"] + c["framing_errors"] == 2 * ledger.counts["stray"] > 60
    assert len(received) == FRAMES - ledger.counts["stray"]


def test_garbage_bursts_before_frames_lose_nothing() -> None:
    """A burst ends at the leading delimiter of the frame after it: its pieces are counted errors, the frame lands."""
    received, d, ledger = run("seed=5&garbage=0.2&garbage_max=120")  # longer than a frame: over-long runs too
    c = reconcile(received, d, ledger, FRAMES)
    n = ledger.counts["garbage"]
    assert n > 30 and lost(ledger, "garbage") == []
    assert len(received) == FRAMES
    assert c["crc_errors"] + c["framing_errors"] > 0  # the bursts themselves are counted (a zero splits one)


def test_dropped_frames_show_as_sequence_gaps() -> None:
    received, d, ledger = run("seed=6&drop=0.2")
    c = reconcile(received, d, ledger, FRAMES)
    drops = lost(ledger, "drop")
    assert len(drops) > 30
    assert c["sequence_gaps"] == sum(1 for s in drops if s < received[-1])  # a trailing drop shows no gap yet
    assert c["crc_errors"] == c["framing_errors"] == 0


def test_duplicates_are_counted_and_used_once() -> None:
    received, d, ledger = run("seed=7&duplicate=0.2")
    c = reconcile(received, d, ledger, FRAMES)
    assert c["duplicates"] == ledger.counts["duplicate"] > 30
    assert received == list(range(FRAMES)) and c["sequence_gaps"] == 0


def test_reordered_frames_are_counted_and_the_late_one_dropped() -> None:
    received, d, ledger = run("seed=8&reorder=0.2")
    c = reconcile(received, d, ledger, FRAMES)
    late = lost(ledger, "reorder")
    assert c["reordered"] == ledger.counts["reorder"] == len(late) > 30
    assert c["sequence_gaps"] == len([s for s in late if s < received[-1]])
    assert sorted(received + late) == list(range(FRAMES))


def test_nan_and_inf_inside_a_valid_frame_are_non_finite() -> None:
    received, d, ledger = run("seed=9&nan=0.2")
    c = reconcile(received, d, ledger, FRAMES)
    assert c["non_finite"] == ledger.counts["nan"] > 30 and c["crc_errors"] == c["framing_errors"] == 0


def test_out_of_range_values_inside_a_valid_frame_are_out_of_range() -> None:
    received, d, ledger = run("seed=10&range=0.2")
    c = reconcile(received, d, ledger, FRAMES)
    assert c["out_of_range"] == ledger.counts["range"] > 30 and c["non_finite"] == 0


@pytest.mark.parametrize("query, runs", [("noise_after=100", 1), ("noise_after_bytes=6800", 1),
                                         ("noise_after=100&noise_zero=0.02", None)])
def test_endless_noise_keeps_the_reader_alive_and_bounded(query: str, runs: int | None) -> None:
    received, d, ledger = run(f"seed=11&{query}")
    c = reconcile(received, d, ledger, FRAMES)
    assert ledger.noise_started
    assert received == list(range(len(received))) and len(received) in (100, 101)  # 6800 B cut frame 101
    assert len(lost(ledger, "noise")) == FRAMES - len(received)
    if runs is not None:  # no delimiter ever again: one over-long run, counted once
        assert c["framing_errors"] == runs and c["crc_errors"] == 0
    else:
        assert c["framing_errors"] > 50


def test_endless_noise_after_a_time_over_a_pty() -> None:
    link = Link("seed=14&noise_after_s=0.1")
    try:
        for seq in range(300):
            link.send([seq])
            time.sleep(0.001)  # about 0.35 s of frames: noise starts about a third of the way in
        received = link.finish()
    finally:
        link.close()
    ledger = link.ledger
    reconcile(received, link.reader.decoder, ledger, 300)
    assert ledger.noise_started and 0 < len(received) < 300
    assert received == list(range(len(received))) and len(ledger.lost["noise"]) == 300 - len(received)


def test_read_side_injection_through_the_url_the_reader_opens() -> None:
    query = "seed=12&bitflip=0.05&truncate=0.05&stray=0.05&drop=0.05&duplicate=0.05&reorder=0.05&nan=0.05"
    received, d, ledger = run(query, on="read")
    reconcile(received, d, ledger, FRAMES)  # a frame held back at the end is in ledger.held
    assert sum(ledger.counts.values()) > 50


def test_a_seeded_random_mix_of_every_fault() -> None:
    rates = "&".join(f"{kind}=0.04" for kind in faulty.FAULT_KINDS)
    received, d, ledger = run(f"seed=13&{rates}&garbage_max=80&bits=2", frames=600)
    c = reconcile(received, d, ledger, 600)
    k = ledger.counts
    assert all(k[kind] > 5 for kind in faulty.FAULT_KINDS), k
    assert c["duplicates"] == k["duplicate"] and c["reordered"] == k["reorder"]
    assert c["non_finite"] == k["nan"] and c["out_of_range"] == k["range"]
    corrupted = k["bitflip"] + k["truncate"] + 2 * k["stray"] + len(lost(ledger, "garbage"))
    assert c["crc_errors"] + c["framing_errors"] >= corrupted  # garbage pieces may add more, as predicted
    assert c["crc_errors"] + c["framing_errors"] == ledger.predicted["crc_errors"] + ledger.predicted[
        "framing_errors"]


def test_the_same_seed_gives_the_same_faults() -> None:
    rates = "&".join(f"{kind}=0.05" for kind in faulty.FAULT_KINDS)
    def one_run(seed: int) -> tuple:
        port = serial.serial_for_url(f"faulty://loop://?seed={seed}&{rates}", timeout=0, write_timeout=1.0)
        wire = bytearray()
        for seq in range(200):
            port.write(encode(sample(seq)))
            wire += port.read(4096)  # loop:// holds 4 kB: keep it drained
        port.close()
        return bytes(wire), port.ledger.events, port.ledger.passed, port.ledger.expected_counters()

    assert one_run(21) == one_run(21)
    assert one_run(21)[1] != one_run(22)[1]


def test_faulty_wraps_loop_in_process_and_reconciles() -> None:
    rates = "&".join(f"{kind}=0.05" for kind in faulty.FAULT_KINDS)
    port = open_port(f"faulty://loop://?seed=23&{rates}", timeout=0)
    decoder = Decoder(max_abs=MAX_ABS)
    got = []
    for seq in range(500):
        port.write(encode(sample(seq)))
        got += decoder.feed(port.read(4096))
    port.close()
    assert [s.seq for s in got] == port.ledger.passed
    assert decoder.counters() == port.ledger.expected_counters()


def test_url_options_are_validated_with_a_message_naming_the_problem() -> None:
    with pytest.raises(serial.SerialException, match="unknown option 'bitfilp'"):
        open_port("faulty://loop://?bitfilp=0.1")
    with pytest.raises(serial.SerialException, match=r"sum to 1\.2"):
        open_port("faulty://loop://?drop=0.6&duplicate=0.6")
    with pytest.raises(serial.SerialException, match="on='sideways'"):
        open_port("faulty://loop://?on=sideways")
    with pytest.raises(serial.SerialException, match="not an integer"):
        open_port("faulty://loop://?seed=abc")
    with pytest.raises(serial.SerialException, match="no inner port"):
        open_port("faulty://?seed=1")
    with pytest.raises(serial.SerialException, match="/dev/does-not-exist"):
        open_port("faulty:///dev/does-not-exist?seed=1")


def test_inner_url_options_go_before_the_fault_options() -> None:
    port = serial.serial_for_url("faulty://loop://?logging=error?seed=1", timeout=0)
    assert port.inner_url == "loop://?logging=error" and port.plan.seed == 1
    port.write(encode(sample(1)))
    assert port.read(FRAME_SIZE) == encode(sample(1))
    assert faulty.last_opened("faulty://loop://?logging=error?seed=1") is port
    port.close()
