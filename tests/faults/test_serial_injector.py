"""The fault injector's ledger, fuzzed in process: for any plan, seed and chunking it reconciles exactly."""

from __future__ import annotations

import itertools
import time

import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from rt_pipeline.faults import serial as faulty
from rt_pipeline.faults.serial import FAULT_KINDS, FaultInjector, FaultPlan
from rt_pipeline.io.serial_link import PtyPair, SerialReader, open_port
from rt_pipeline.wire.messages import CameraVelocity
from rt_pipeline.wire.velocity_frame import Decoder, encode


def sample(seq: int) -> CameraVelocity:
    return CameraVelocity(seq % 2**32, seq * 33_333_333, (0.01, 0.05, 0.0), (0.0, 0.0, -0.05))


def chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    bounds = [0, *sorted(c % (len(data) + 1) for c in cuts), len(data)]
    return [data[a:b] for a, b in itertools.pairwise(bounds)]


@st.composite
def plans(draw) -> FaultPlan:
    weights = draw(st.lists(st.floats(0.0, 1.0), min_size=len(FAULT_KINDS), max_size=len(FAULT_KINDS)))
    total = draw(st.floats(0.0, 1.0))  # the share of frames that get a fault
    scale = total / sum(weights) if sum(weights) > 0 else 0.0
    rates = {kind: min(w * scale, 1.0) * 0.999999 for kind, w in zip(FAULT_KINDS, weights, strict=True)}
    noise = draw(st.sampled_from(["none", "frames", "bytes"]))
    extra = {}
    if noise == "frames":
        extra["noise_after"] = draw(st.integers(0, 60))
    elif noise == "bytes":
        extra["noise_after_bytes"] = draw(st.integers(0, 4000))
    if noise != "none":
        extra["noise_zero"] = draw(st.sampled_from([0.0, 0.01, 0.3]))
    return FaultPlan(seed=draw(st.integers(0, 2**31)), bits=draw(st.integers(1, 8)),
                     garbage_max=draw(st.integers(1, 200)), **rates, **extra)


@settings(max_examples=120, deadline=None)
@given(plans(), st.integers(1, 80), st.lists(st.integers(0, 10**6), max_size=40),
       st.lists(st.integers(0, 10**6), max_size=40), st.booleans())
def test_any_plan_any_chunking_reconciles_exactly(plan, frames, write_cuts, read_cuts, close) -> None:
    injector = FaultInjector(plan)
    sent = b"".join(encode(sample(seq)) for seq in range(frames))
    wire = b"".join(injector.process(part) for part in chunks(sent, write_cuts))  # the sender's writes, any size
    if close:
        wire += injector.close()
    ledger = injector.ledger
    decoder = Decoder(max_abs=10.0)
    received = [s for part in chunks(wire, read_cuts) for s in decoder.feed(part)]
    assert ledger.bytes_in == len(sent) and ledger.bytes_out == len(wire)
    assert [s.seq for s in received] == ledger.passed
    assert decoder.counters() == ledger.expected_counters()
    assert ledger.frames_in == frames and ledger.accounted() == frames
    assert decoder.buffered <= decoder.max_frame
    if close:
        assert ledger.held is None


@settings(max_examples=40, deadline=None)
@given(plans(), st.lists(st.integers(0, 10**6), max_size=40))
def test_frame_faults_do_not_depend_on_how_the_sender_chunks_its_writes(plan, cuts) -> None:
    sent = b"".join(encode(sample(seq)) for seq in range(60))
    one, many = FaultInjector(plan), FaultInjector(plan)
    wire_one = one.process(sent) + one.close()
    wire_many = b"".join(many.process(p) for p in chunks(sent, cuts)) + many.close()
    assert one.ledger.events == many.ledger.events and one.ledger.passed == many.ledger.passed
    assert wire_one == wire_many  # noise too: it is drawn in fixed blocks


def test_foreign_units_pass_unchanged_and_are_predicted() -> None:
    injector = FaultInjector(FaultPlan(seed=1, bitflip=0.5))
    junk = b"\x05abc\x00\x00hello\x00"  # not velocity frames: passed as they are, their errors predicted
    wire = injector.process(junk + encode(sample(1)) + junk)
    decoder = Decoder()
    decoder.feed(wire)
    assert wire.startswith(junk) and wire.endswith(junk)
    assert injector.ledger.foreign == 4 and decoder.counters() == injector.ledger.expected_counters()


def test_noise_after_seconds_uses_the_clock() -> None:
    now = [0.0]
    injector = FaultInjector(FaultPlan(noise_after_s=1.0), clock=lambda: now[0])
    first = injector.process(encode(sample(0)))
    now[0] = 1.5
    second = injector.process(encode(sample(1)))
    assert first == encode(sample(0)) and second != encode(sample(1)) and 0 not in second
    assert injector.ledger.passed == [0] and injector.ledger.lost["noise"] == [1]


def test_faults_on_both_sides_never_break_the_reader() -> None:
    """Two injectors in series (sender and reader): each ledger is exact about itself; the reader survives."""
    rates = "&".join(f"{kind}=0.03" for kind in FAULT_KINDS)
    pair = PtyPair()
    try:
        reader_url = f"faulty://{pair.url_b}?on=read&seed=31&{rates}"
        reader = SerialReader(reader_url, port_factory=lambda: open_port(reader_url))
        reader.decoder = Decoder(max_abs=10.0)
        reader.start()
        deadline = time.monotonic() + 5.0
        while faulty.last_opened(reader_url) is None and time.monotonic() < deadline:
            time.sleep(0.005)
        writer = open_port(f"faulty://{pair.url_a}?seed=32&{rates}")
        for seq in range(300):
            writer.write(encode(sample(seq)))
        writer.close()
        rx = faulty.last_opened(reader_url)
        while reader.decoder.bytes_in < rx.ledger.bytes_out or rx.ledger.bytes_in < writer.ledger.bytes_out:
            assert time.monotonic() < deadline + 5.0
            time.sleep(0.005)
        assert reader.alive
        reader.stop()
    finally:
        pair.close()
    received = [s.seq for s, _ in reader.channel.drain()]
    # in series one injector can undo the other's reordering (e.g. by losing the frame a late one followed),
    # so a late frame may be accepted: the frames received are among those both sent intact
    assert received == sorted(set(received))
    for ledger in (writer.ledger, rx.ledger):
        assert set(received) <= set(ledger.passed) | set(ledger.lost["reorder"])
    assert len(received) > 150 and sum(rx.ledger.counts.values()) > 30
    assert isinstance(rx, serial.SerialBase)


def test_a_frame_completed_by_the_first_noise_byte_lands_and_is_passed() -> None:
    """Found by the fuzzer: the byte trigger hit just before frame 4's delimiter, and the noise began with 0x00."""
    injector = FaultInjector(FaultPlan(noise_after_bytes=4 * 68 + 67, noise_zero=1.0))
    wire = b"".join(injector.process(encode(sample(seq))) for seq in range(6))
    decoder = Decoder()
    assert [s.seq for s in decoder.feed(wire)] == injector.ledger.passed == [0, 1, 2, 3, 4]
    assert injector.ledger.lost["noise"] == [5] and decoder.counters() == injector.ledger.expected_counters()
