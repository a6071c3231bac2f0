"""Serial fault injection: the pyserial URL ``faulty://<inner URL>?<options>``.

``serial.serial_for_url("faulty:///dev/pts/3?seed=1&bitflip=0.01&truncate=0.01")`` opens the inner port (a tty
path, ``loop://``, ``socket://host:port``, even another ``faulty://``) and injects faults into the velocity
frames written to it (``on=write``, the default: the PUMA side's line is bad), read from it (``on=read``) or
both. Wherever the project accepts a port URL, a fault plan is one URL edit away: the serial link and the
emulated PUMA's sender name this package to pyserial when they open a ``faulty://`` URL, and importing this
module registers it too (``register_url_handler``).

URL syntax. Everything after ``faulty://`` up to the *last* ``?`` is the inner URL, so an inner URL keeps its own
options by putting them first: ``faulty://socket://host:7000?logging=debug?seed=3&drop=0.1``. Options (all
optional; rates are per frame, each in [0, 1], their sum at most 1):

=====================  ===========================================================================================
``seed=N``             seed of the injector's random generator (default 0); same seed, same frames, same faults
``on=write|read|both`` where to inject (default write); each direction has its own injector and ledger
``drop=P``             the frame is not sent
``duplicate=P``        the frame is sent twice in a row
``reorder=P``          the frame is held back and sent right after the next frame (that one passes untouched)
``bitflip=P``          ``bits`` bits of the frame (never of its delimiter) are flipped; no flip makes a byte 0x00
``bits=N``             bits flipped per bit-flip fault (default 1)
``truncate=P``         the frame's tail is lost: 1 to len-1 bytes are kept, then the delimiter
``stray=P``            a 0x00 is inserted inside the frame, splitting it in two non-empty pieces
``garbage=P``          a burst of 1..``garbage_max`` random bytes (zeros included) is sent just before the frame
``garbage_max=N``      longest garbage burst in bytes (default 32)
``nan=P``              one of the six values is replaced by NaN, +Inf or -Inf and the frame re-encoded (valid CRC)
``range=P``            one of the six values is replaced by +-``range_value`` and the frame re-encoded (valid CRC)
``range_value=X``      magnitude written by ``range`` (default 1e6; the receiver's ``Decoder(max_abs=...)`` must
                       be below it for the frame to count as out_of_range)
``noise_after=N``      endless noise: after N frames only noise flows (one noise byte for each byte sent)
``noise_after_bytes=N``  ... after N bytes (the frame under way is cut there)
``noise_after_s=T``    ... T seconds after the port was opened
``noise_zero=P``       probability that a noise byte is 0x00 (default 0: no delimiter ever again)
=====================  ===========================================================================================

A frame gets at most one fault (one uniform draw against the cumulative rates, in the order of the table); the
frame after a held-back one is not drawn for (it passes untouched). Faults are drawn per frame, so they do not
depend on how the writer chunks its bytes; a partial frame waits in the injector until its delimiter arrives.

The ledger, and why its expectations are exact. The injector splits the stream at 0x00 into *units* (one frame
with its leading and trailing delimiters; a run of 0x00 joins the unit that follows it). Faults act on a unit's
block between its delimiters, and garbage goes before its leading delimiter, as line noise between frames would.
A unit that is not one valid, finite velocity frame (``Decoder().feed(unit)`` yields no single sample) is
*foreign* and passes unchanged. For every velocity frame the injector emits bytes that again
end with 0x00, so a receiving ``Decoder`` starts each unit with an empty buffer and no over-long run: what it
counts for a unit depends on the unit's bytes and on the last accepted sequence number only. The injector
therefore runs a fresh reference ``Decoder`` on every unit it corrupts (bitflip, truncate, stray, garbage, and
foreign units) in isolation and adds the counters it shows to the ledger (``crc_errors``, ``framing_errors``,
...). A corruption the reference decoder would accept (a CRC collision) is drawn again, so an injected
corruption is always detected. Sequence effects follow from the order of emission: ``passed`` lists, in
emission order, the sequence numbers of the frames sent byte-for-byte untouched (including the first copy of a
duplicate and a frame that survived the garbage before it); the receiver accepts exactly these, the second copy
of a duplicate counts one ``duplicates`` and a held-back frame one ``reordered`` (the frame after it is forced
to pass, so the held one is always older than the last accepted), and the gaps are those between consecutive
``passed`` numbers. Endless noise has no unit boundary after it starts; the ledger feeds everything emitted from
then on to its own reference decoder and adds its counters (and, should the first noise byte complete the frame
that was under way, that frame to ``passed``). ``FaultLedger.expected_counters()`` gives the
counters a receiving ``Decoder(max_abs < range_value)`` must show once it has read ``bytes_out`` bytes. This
holds for one injector on a path; two (``on=both``, or nested URLs) are each exact about what they themselves
did, not about the sum.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import random
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import serial

from rt_pipeline.wire.messages import CameraVelocity
from rt_pipeline.wire.velocity_frame import COUNTER_NAMES, SEQ_MODULUS, Decoder, encode

SCHEME = "faulty"
FAULT_KINDS = ("drop", "duplicate", "reorder", "bitflip", "truncate", "stray", "garbage", "nan", "range")
LOSS_KINDS = (*FAULT_KINDS, "noise")
_PREDICTED = ("crc_errors", "framing_errors", "non_finite", "out_of_range")  # counted per unit by the reference
_MAX_REDRAWS = 100


def register_url_handler() -> None:
    """Make ``faulty://`` known to ``serial.serial_for_url`` (idempotent)."""
    package = __name__.rpartition(".")[0]  # rt_pipeline.faults, which holds protocol_faulty
    if package not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(package)


@dataclass(frozen=True)
class FaultPlan:
    """What to inject; parsed once from a URL's query (``FaultPlan.from_query``)."""

    seed: int = 0
    on: str = "write"
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    bitflip: float = 0.0
    truncate: float = 0.0
    stray: float = 0.0
    garbage: float = 0.0
    nan: float = 0.0
    range: float = 0.0
    bits: int = 1
    garbage_max: int = 32
    range_value: float = 1e6
    noise_after: int | None = None
    noise_after_bytes: int | None = None
    noise_after_s: float | None = None
    noise_zero: float = 0.0

    def __post_init__(self) -> None:
        problems = []
        if self.on not in ("write", "read", "both"):
            problems.append(f"on={self.on!r} (allowed: write, read, both)")
        for kind in (*FAULT_KINDS, "noise_zero"):
            rate = getattr(self, kind)
            if not 0.0 <= rate <= 1.0:
                problems.append(f"{kind}={rate} (a probability in [0, 1])")
        total = sum(getattr(self, kind) for kind in FAULT_KINDS)
        if total > 1.0 + 1e-12:
            problems.append(f"per-frame rates sum to {total:g} (at most 1: a frame gets at most one fault)")
        if self.bits < 1:
            problems.append(f"bits={self.bits} (at least 1)")
        if self.garbage_max < 1:
            problems.append(f"garbage_max={self.garbage_max} (at least 1)")
        if not (math.isfinite(self.range_value) and self.range_value > 0):
            problems.append(f"range_value={self.range_value} (a finite positive number)")
        for name in ("noise_after", "noise_after_bytes", "noise_after_s"):
            value = getattr(self, name)
            if value is not None and not value >= 0:
                problems.append(f"{name}={value} (at least 0)")
        if problems:
            raise ValueError("; ".join(problems))

    @classmethod
    def from_query(cls, query: str) -> FaultPlan:
        """``seed=1&bitflip=0.01&...`` -> plan; ValueError naming the bad option and what is allowed."""
        types = {f.name: f.type for f in fields(cls)}
        values: dict[str, object] = {}
        for item in filter(None, query.split("&")):
            name, _, text = item.partition("=")
            if name not in types:
                raise ValueError(f"unknown option {name!r} (allowed: {', '.join(types)})")
            integer = "int" in types[name]
            try:
                values[name] = text if name == "on" else int(text) if integer else float(text)
            except ValueError:
                raise ValueError(f"option {name}={text!r} is not {'an integer' if integer else 'a number'}") from None
        return cls(**values)

    @property
    def injects_write(self) -> bool:
        return self.on in ("write", "both")

    @property
    def injects_read(self) -> bool:
        return self.on in ("read", "both")


def split_url(url: str) -> tuple[str, FaultPlan]:
    """``faulty://<inner>?<options>`` -> (inner URL, plan). The options follow the last ``?``."""
    prefix = f"{SCHEME}://"
    if not url.lower().startswith(prefix):
        raise ValueError(f"expected {prefix}<inner url>?<options>, got {url!r}")
    rest = url[len(prefix):]
    inner, _, query = rest.rpartition("?") if "?" in rest else (rest, "", "")
    if not inner:
        raise ValueError(f"{url!r} names no inner port (e.g. faulty:///dev/pts/3?seed=1 or faulty://loop://)")
    return inner, FaultPlan.from_query(query)


@dataclass
class FaultLedger:
    """What one injector did, frame by frame; see the module docstring for the rule that makes it exact.

    ``events`` is the decision drawn for each frame (``pass`` or a fault kind); ``passed`` and ``lost`` are the
    outcomes (a held-back frame flushed at close ends up in ``passed``; one overtaken by noise in ``lost``).
    ``counts[kind] == len(lost[kind])`` for every kind but ``duplicate`` (nothing lost) and ``garbage`` (counts
    bursts; a frame after a burst that ended in 0x00 lands untouched and is in ``passed``).
    """

    frames_in: int = 0  # valid velocity frames seen (foreign units not included)
    foreign: int = 0  # units that were not one valid, finite frame; passed unchanged
    bytes_in: int = 0
    bytes_out: int = 0
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LOSS_KINDS, 0))
    passed: list[int] = field(default_factory=list)  # seqs of frames emitted untouched, in emission order
    lost: dict[str, list[int]] = field(default_factory=lambda: {k: [] for k in LOSS_KINDS})
    events: list[tuple[int, str]] = field(default_factory=list)  # (seq, what happened), per frame in order
    held: int | None = None  # seq of a frame held back for reordering, not yet emitted
    noise_started: bool = False
    predicted: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_PREDICTED, 0))
    noise_decoder: Decoder | None = None

    def expected_counters(self) -> dict[str, int]:
        """The counters a receiving ``Decoder`` shows after reading all ``bytes_out`` bytes (one injector)."""
        expected = dict.fromkeys(COUNTER_NAMES, 0)
        expected.update(self.predicted)
        if self.noise_decoder is not None:
            for name in _PREDICTED:
                expected[name] += getattr(self.noise_decoder, name)
        expected["frames_ok"] = len(self.passed)
        expected["duplicates"] = self.counts["duplicate"]
        expected["reordered"] = self.counts["reorder"]
        expected["sequence_gaps"] = sum((b - a) % SEQ_MODULUS - 1 for a, b in itertools.pairwise(self.passed))
        expected["bytes_in"] = self.bytes_out
        return expected

    def accounted(self) -> int:
        """Frames in = passed + lost (by kind) + held; a test asserts this equals ``frames_in``."""
        return len(self.passed) + sum(len(v) for v in self.lost.values()) + (self.held is not None)


class FaultInjector:
    """Frame-aware byte transformer: ``process(bytes) -> bytes`` and ``close() -> bytes``; keeps a ledger.

    Pure apart from ``clock`` (read only for ``noise_after_s``); one instance per direction, not thread-safe
    (``FaultySerial`` locks around it).
    """

    def __init__(self, plan: FaultPlan, stream: str = "write", clock: Callable[[], float] = time.monotonic) -> None:
        self.plan = plan
        self.ledger = FaultLedger()
        self._rng = random.Random(f"{plan.seed}:{stream}")
        self._noise_rng = random.Random(f"{plan.seed}:{stream}:noise")
        self._noise_pool = bytearray()
        self._landed: set[int] = set()
        self._clock = clock
        self._t0 = clock()
        self._unit = bytearray()  # input bytes of the unit under way (not emitted yet, except in noise)
        self._held: bytes | None = None
        self._force_pass = False
        self._noise = False
        self._cumulative = []
        total = 0.0
        for kind in FAULT_KINDS:
            total += getattr(plan, kind)
            self._cumulative.append((total, kind))

    # -- stream handling -------------------------------------------------------------------------------------
    def process(self, data: bytes) -> bytes:
        out = bytearray()
        plan, ledger = self.plan, self.ledger
        if not self._noise and plan.noise_after_s is not None and self._clock() - self._t0 >= plan.noise_after_s:
            self._start_noise(out)
        if not self._noise and plan.noise_after is not None and ledger.frames_in >= plan.noise_after:
            self._start_noise(out)  # noise_after=0: noise from the first byte
        if not self._noise and plan.noise_after_bytes is not None:
            room = plan.noise_after_bytes - ledger.bytes_in
            if room < len(data):
                head = data[:max(room, 0)]
                ledger.bytes_in += len(head)
                self._split(head, out)
                if not self._noise:
                    self._start_noise(out)
                data = data[len(head):]
        ledger.bytes_in += len(data)
        self._split(data, out)
        ledger.bytes_out += len(out)
        return bytes(out)

    def close(self) -> bytes:
        """End of stream: a held-back frame goes out (in order now, so it is ``passed``), a partial unit raw."""
        out = bytearray()
        if self._held is not None and not self._noise:
            out += self._held
            self.ledger.passed.append(self.ledger.held)  # sent in order after all: it will be accepted
            self._held = None
            self.ledger.held = None
        if self._unit and not self._noise:
            out += self._unit
            self._unit.clear()
        self.ledger.bytes_out += len(out)
        return bytes(out)

    def _split(self, data: bytes, out: bytearray) -> None:
        start, n = 0, len(data)
        while start < n:
            end = data.find(0, start)
            stop = n if end < 0 else end + 1
            piece = data[start:stop]
            if self._noise:
                out += self._noise_bytes(len(piece))
            self._unit += piece
            start = stop
            if end < 0:
                return
            if not self._unit.strip(b"\x00"):
                continue  # only delimiters so far: a frame's leading 0x00 belongs to its unit
            unit = bytes(self._unit)
            self._unit.clear()
            if self._noise:
                self._swallowed(unit)
            else:
                self._one_unit(unit, out)

    def _noise_bytes(self, n: int) -> bytes:
        """n bytes of noise (they replace n bytes of the stream), fed to the ledger's reference decoder too.

        Drawn in fixed blocks from a generator of their own, so the noise does not depend on how the stream
        was chunked."""
        while len(self._noise_pool) < n:
            block = bytearray(self._noise_rng.randbytes(256).replace(b"\x00", b"\x01"))
            if self.plan.noise_zero > 0:
                for i in range(len(block)):
                    if self._noise_rng.random() < self.plan.noise_zero:
                        block[i] = 0
            self._noise_pool += block
        noise = bytes(self._noise_pool[:n])
        del self._noise_pool[:n]
        for landed in self.ledger.noise_decoder.feed(noise):
            # the frame under way when a byte or time trigger hit was complete but for its delimiter, and the
            # first noise byte was 0x00: that frame lands untouched
            self.ledger.passed.append(landed.seq)
            self._landed.add(landed.seq)
        return noise

    def _start_noise(self, out: bytearray) -> None:
        """From now on only noise flows; the partial unit already on the line goes out as it was."""
        self._noise = True
        ledger = self.ledger
        ledger.noise_started = True
        ledger.noise_decoder = Decoder()
        if self._held is not None:
            ledger.lost["noise"].append(ledger.held)
            ledger.counts["noise"] += 1
            self._held = None
            ledger.held = None
        if self._unit:
            out += self._unit
            ledger.noise_decoder.feed(bytes(self._unit))
            # the unit stays in self._unit: the rest of it arrives as noise, and the ledger counts it then

    def _swallowed(self, unit: bytes) -> None:
        sample = _good_frame(unit)
        ledger = self.ledger
        if sample is None:
            ledger.foreign += 1
            return
        ledger.frames_in += 1
        if sample.seq in self._landed:
            ledger.events.append((sample.seq, "pass"))
            return
        ledger.counts["noise"] += 1
        ledger.lost["noise"].append(sample.seq)
        ledger.events.append((sample.seq, "noise"))

    # -- one unit --------------------------------------------------------------------------------------------
    def _one_unit(self, unit: bytes, out: bytearray) -> None:
        ledger = self.ledger
        sample = _good_frame(unit)
        if sample is None:
            ledger.foreign += 1
            self._predict(unit)
            out += unit
            return
        ledger.frames_in += 1
        seq = sample.seq
        if self._force_pass:  # the frame after a held-back one: untouched, then the held one (now reordered)
            self._force_pass = False
            out += unit
            ledger.passed.append(seq)
            ledger.events.append((seq, "pass"))
            out += self._held
            ledger.counts["reorder"] += 1
            ledger.lost["reorder"].append(ledger.held)
            self._held = None
            ledger.held = None
        else:
            kind = self._draw()
            getattr(self, f"_do_{kind}")(unit, sample, out)
            ledger.events.append((seq, kind))
        if self.plan.noise_after is not None and ledger.frames_in >= self.plan.noise_after:
            self._start_noise(out)

    def _draw(self) -> str:
        u = self._rng.random()
        for bound, kind in self._cumulative:
            if u < bound:
                return kind
        return "pass"

    def _predict(self, emitted: bytes) -> list[CameraVelocity]:
        """Run a fresh reference decoder on an emitted unit in isolation; add its counters to the ledger."""
        reference = Decoder()
        samples = reference.feed(emitted)
        for name in _PREDICTED:
            self.ledger.predicted[name] += getattr(reference, name)
        return samples

    def _lose(self, kind: str, seq: int) -> None:
        self.ledger.counts[kind] += 1
        self.ledger.lost[kind].append(seq)

    def _do_pass(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        out += unit
        self.ledger.passed.append(sample.seq)

    def _do_drop(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        self._lose("drop", sample.seq)

    def _do_duplicate(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        out += unit + unit
        self.ledger.passed.append(sample.seq)
        self.ledger.counts["duplicate"] += 1

    def _do_reorder(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        self._held = unit
        self.ledger.held = sample.seq
        self._force_pass = True

    def _corrupt(self, kind: str, sample: CameraVelocity, make: Callable[[], bytes], out: bytearray) -> None:
        """Emit ``make()``, redrawn until the reference decoder rejects it; count what it will see."""
        for _ in range(_MAX_REDRAWS):
            emitted = make()
            if not Decoder().feed(emitted):
                break
        else:  # pragma: no cover - would need a CRC-32 collision a hundred times over
            raise RuntimeError(f"{kind}: could not make a corrupted frame the decoder rejects")
        self._predict(emitted)
        out += emitted
        self._lose(kind, sample.seq)

    def _do_bitflip(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        rng, (lead, body) = self._rng, _lead_and_body(unit)

        def make() -> bytes:
            bad = bytearray(body)
            while bad == body:  # an even number of flips of one bit would give the frame back
                for _ in range(self.plan.bits):
                    i = rng.randrange(len(bad))
                    bit = rng.choice([b for b in range(8) if bad[i] ^ (1 << b)])  # never make a 0x00
                    bad[i] ^= 1 << bit
            return lead + bytes(bad) + b"\x00"

        self._corrupt("bitflip", sample, make, out)

    def _do_truncate(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        lead, body = _lead_and_body(unit)
        self._corrupt("truncate", sample, lambda: lead + body[:self._rng.randint(1, len(body) - 1)] + b"\x00", out)

    def _do_stray(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        lead, body = _lead_and_body(unit)

        def make() -> bytes:
            cut = self._rng.randint(1, len(body) - 1)
            return lead + body[:cut] + b"\x00" + body[cut:] + b"\x00"

        self._corrupt("stray", sample, make, out)

    def _do_garbage(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        rng = self._rng
        for _ in range(_MAX_REDRAWS):
            emitted = rng.randbytes(rng.randint(1, self.plan.garbage_max)) + unit
            samples = Decoder().feed(emitted)
            if samples in ([], [sample]):  # anything else would need a CRC collision inside the garbage
                break
        else:  # pragma: no cover
            raise RuntimeError("garbage: could not make a burst without a valid frame in it")
        self._predict(emitted)
        out += emitted
        self.ledger.counts["garbage"] += 1
        if samples:
            self.ledger.passed.append(sample.seq)  # the garbage ended with 0x00: the frame is untouched and lands
        else:
            self.ledger.lost["garbage"].append(sample.seq)

    def _replace_value(self, kind: str, sample: CameraVelocity, value: float, out: bytearray) -> None:
        values = [*sample.v_c, *sample.omega]
        values[self._rng.randrange(6)] = value
        emitted = encode(CameraVelocity(sample.seq, sample.sample_time_ns, tuple(values[:3]), tuple(values[3:])))
        if kind == "nan":
            self._predict(emitted)  # non_finite 1
        else:
            self.ledger.predicted["out_of_range"] += 1  # for a receiver whose max_abs is below range_value
        out += emitted
        self._lose(kind, sample.seq)

    def _do_nan(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        self._replace_value("nan", sample, self._rng.choice((math.nan, math.inf, -math.inf)), out)

    def _do_range(self, unit: bytes, sample: CameraVelocity, out: bytearray) -> None:
        self._replace_value("range", sample, self._rng.choice((1.0, -1.0)) * self.plan.range_value, out)


def _lead_and_body(unit: bytes) -> tuple[bytes, bytes]:
    """A unit's leading delimiters and its block (without the trailing delimiter)."""
    block = unit[:-1].lstrip(b"\x00")
    return unit[: len(unit) - 1 - len(block)], block


def _good_frame(unit: bytes) -> CameraVelocity | None:
    """The sample if ``unit`` is exactly one valid, finite velocity frame, else None."""
    samples = Decoder().feed(unit)
    return samples[0] if len(samples) == 1 else None


_open_ports: weakref.WeakValueDictionary[str, FaultySerial] = weakref.WeakValueDictionary()


def last_opened(url: str) -> FaultySerial | None:
    """The most recently opened ``FaultySerial`` for this exact URL (e.g. to read the ledger of a port that a
    ``SerialReader`` opened itself), or None."""
    return _open_ports.get(url)


class FaultySerial(serial.SerialBase):
    """A pyserial port that wraps the port of an inner URL and injects faults (``faulty://``).

    ``tx`` and ``rx`` are the write- and read-side injectors (None where the plan injects nothing);
    ``ledger`` is the write side's ledger, or the read side's when only reads are faulted.
    """

    def __init__(self, *args, **kwargs) -> None:
        self._inner: serial.SerialBase | None = None
        self.plan: FaultPlan | None = None
        self.inner_url = ""
        self.tx: FaultInjector | None = None
        self.rx: FaultInjector | None = None
        self._rx_ready = bytearray()
        self._tx_lock = threading.Lock()
        self._rx_lock = threading.Lock()
        super().__init__(*args, **kwargs)

    @property
    def ledger(self) -> FaultLedger:
        injector = self.tx or self.rx
        if injector is None:
            raise serial.SerialException("port is not open")
        return injector.ledger

    def open(self) -> None:
        if self._port is None:
            raise serial.SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise serial.SerialException("Port is already open.")
        try:
            self.inner_url, self.plan = split_url(self._port)
        except ValueError as exc:
            raise serial.SerialException(f"{self._port!r}: {exc}") from None
        self._inner = serial.serial_for_url(self.inner_url, **self.get_settings())
        self.tx = FaultInjector(self.plan, "write") if self.plan.injects_write else None
        self.rx = FaultInjector(self.plan, "read") if self.plan.injects_read else None
        self._rx_ready.clear()
        self.is_open = True
        _open_ports[self._port] = self

    def close(self) -> None:
        if not self.is_open:
            return
        self.is_open = False
        inner, self._inner = self._inner, None
        with self._tx_lock:
            tail = self.tx.close() if self.tx is not None else b""
        with contextlib.suppress(Exception):
            if tail:
                inner.write(tail)
        with contextlib.suppress(Exception):
            inner.close()

    def _reconfigure_port(self, force_update: bool = False) -> None:
        if self._inner is not None:
            self._inner.apply_settings(self.get_settings())

    def _port_or_raise(self) -> serial.SerialBase:
        if not self.is_open or self._inner is None:
            raise serial.PortNotOpenError()
        return self._inner

    # -- data ------------------------------------------------------------------------------------------------
    def write(self, data) -> int:
        inner = self._port_or_raise()
        data = serial.to_bytes(data)
        if self.tx is None:
            return inner.write(data)
        with self._tx_lock:
            out = self.tx.process(data)
        if out:
            inner.write(out)
        return len(data)

    def _pump(self, chunk: bytes) -> None:
        if chunk:
            with self._rx_lock:
                self._rx_ready += self.rx.process(chunk)

    @property
    def in_waiting(self) -> int:
        inner = self._port_or_raise()
        if self.rx is None:
            return inner.in_waiting
        waiting = inner.in_waiting
        if waiting:
            self._pump(inner.read(waiting))
        return len(self._rx_ready)

    def read(self, size: int = 1) -> bytes:
        inner = self._port_or_raise()
        if self.rx is None:
            return inner.read(size)
        timeout = serial.Timeout(self._timeout)
        while len(self._rx_ready) < size:
            waiting = inner.in_waiting
            self._pump(inner.read(waiting if waiting else 1))  # blocks for at most the inner port's timeout
            if timeout.expired():
                break
        with self._rx_lock:
            data = bytes(self._rx_ready[:size])
            del self._rx_ready[:size]
        return data

    def flush(self) -> None:
        self._port_or_raise().flush()

    def reset_input_buffer(self) -> None:
        self._port_or_raise().reset_input_buffer()
        with self._rx_lock:
            self._rx_ready.clear()

    def reset_output_buffer(self) -> None:
        self._port_or_raise().reset_output_buffer()

    @property
    def out_waiting(self) -> int:
        return self._port_or_raise().out_waiting

    def cancel_read(self) -> None:
        with contextlib.suppress(AttributeError):
            self._port_or_raise().cancel_read()

    def cancel_write(self) -> None:
        with contextlib.suppress(AttributeError):
            self._port_or_raise().cancel_write()

    # -- modem lines: passed through ---------------------------------------------------------------------------
    def _update_break_state(self) -> None:
        self._port_or_raise().break_condition = self._break_state

    def _update_rts_state(self) -> None:
        if self._inner is not None:
            self._inner.rts = self._rts_state

    def _update_dtr_state(self) -> None:
        if self._inner is not None:
            self._inner.dtr = self._dtr_state

    @property
    def cts(self) -> bool:
        return self._port_or_raise().cts

    @property
    def dsr(self) -> bool:
        return self._port_or_raise().dsr

    @property
    def ri(self) -> bool:
        return self._port_or_raise().ri

    @property
    def cd(self) -> bool:
        return self._port_or_raise().cd


register_url_handler()
