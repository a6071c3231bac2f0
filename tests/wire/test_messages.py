"""Every message type round-trips through its binary encoding; bad bytes raise WireError, nothing else."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_pipeline.errors import WireError
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import (
    CameraVelocity,
    Estimate,
    FrameHeader,
    Health,
    ProcessState,
    RobotState,
    WorkstationStatus,
    decode,
    decode_frame,
    encode_robot_state,
    peek_header,
    robot_state_time,
    robot_state_values,
    robot_states_in,
    robot_states_values,
    split_robot_states,
)

f64 = st.floats(allow_nan=False, width=64)
f32 = st.floats(allow_nan=False, allow_infinity=False, width=32)
vec3 = st.tuples(f64, f64, f64)
seq = st.integers(0, 2**32 - 1)
t_ns = st.integers(-(2**63), 2**63 - 1)
u64 = st.integers(0, 2**64 - 1)
u32 = st.integers(0, 2**32 - 1)


@st.composite
def robot_states(draw):
    n = draw(st.integers(0, 16))
    q = tuple(draw(st.lists(f64, min_size=n, max_size=n)))
    qd = tuple(draw(st.lists(f64, min_size=n, max_size=n)))
    return RobotState(draw(seq), draw(t_ns), q, qd, draw(vec3), draw(st.tuples(f64, f64, f64, f64)))


messages = st.one_of(
    robot_states(),
    st.builds(CameraVelocity, seq, t_ns, vec3, vec3),
    st.builds(FrameHeader, seq, t_ns, st.integers(0, 65535), st.integers(0, 65535), st.integers(0, 2**32 - 1),
              st.integers(0, 255), st.integers(0, 2**32 - 1)),
    st.builds(Estimate, seq, t_ns, vec3, vec3, st.tuples(f64, f64), st.integers(-128, 127), st.integers(0, 65535),
              st.integers(0, 2**32 - 1), t_ns, t_ns, t_ns),
    st.builds(Health, seq=seq, sample_time_ns=t_ns, state=st.sampled_from(ProcessState), ticks=u64, missed=u64,
              overruns=u64, lateness_p50_us=f32, lateness_p99_us=f32, lateness_max_us=f32, compute_p50_us=f32,
              compute_p99_us=f32, compute_max_us=f32),
    st.builds(WorkstationStatus, seq=seq, sample_time_ns=t_ns, frames=u32, tracked=u32, lost=u32, estimates=u32,
              velocities=u32, stale_frames=u32, held_frames=u32, restarts=u32, observer_errors=u32),
)


@given(messages)
def test_every_message_round_trips(message) -> None:
    data = message.encode()
    assert isinstance(data, bytes)
    assert decode(data) == message
    assert peek_header(data)[1:] == (message.seq, message.sample_time_ns)


@given(st.binary(max_size=300))
def test_arbitrary_bytes_decode_or_raise_wire_error(data: bytes) -> None:
    with contextlib.suppress(WireError):
        decode(data)


@given(messages, st.data())
def test_truncated_messages_raise(message, data) -> None:
    raw = message.encode()
    if isinstance(message, FrameHeader):
        return  # pixels follow a frame header: its size is checked by the reader against width x height
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(WireError):
        decode(raw[:cut])


def test_frame_pixels_follow_the_header() -> None:
    header = FrameHeader(7, 123, 640, 480, 640, FrameHeader.GREY8, 8_000_000)
    payload = header.encode() + bytes(640 * 480)
    assert len(header.encode()) == FrameHeader.SIZE
    assert decode(payload) == header
    assert len(payload) - FrameHeader.SIZE == 640 * 480


def test_a_frame_is_its_header_and_exactly_its_pixels() -> None:
    header = FrameHeader(7, 123, 4, 3, 5, FrameHeader.GREY8, 8_000_000)
    assert decode_frame(header.encode() + bytes(15)) == header
    for bad in (header.encode() + bytes(14), header.encode() + bytes(16),
                CameraVelocity(1, 5, (0.0,) * 3, (0.0,) * 3).encode()):
        with pytest.raises(WireError):
            decode_frame(bad)


def test_keys() -> None:
    assert keys.PUMA_STATE == "rtp/puma/state"
    assert keys.health("camera") == "rtp/camera/health"
    for bad in ("", "a/b", "*", "a b"):
        with pytest.raises(ValueError):
            keys.key(bad, "state")


@given(robot_states())
def test_robot_states_encode_without_the_object_and_peek_their_time(message: RobotState) -> None:
    data = encode_robot_state(message.seq, message.sample_time_ns, message.q, message.qd, message.position,
                              message.orientation)
    assert data == message.encode()
    assert robot_state_time(data) == message.sample_time_ns


def test_robot_state_time_rejects_other_messages_and_wrong_lengths() -> None:
    state = RobotState(1, 5, (0.1,) * 6, (0.0,) * 6, (0.0, 0.0, 0.8), (1.0, 0.0, 0.0, 0.0)).encode()
    with pytest.raises(WireError, match="expected a RobotState"):
        robot_state_time(CameraVelocity(1, 5, (0.0,) * 3, (0.0,) * 3).encode())
    for bad in (state[:-1], state + b"\0", state[:14], state[:14] + bytes([17]) + state[15:]):
        with pytest.raises(WireError):
            robot_state_time(bad)
    with pytest.raises(WireError, match="q and qd"):
        encode_robot_state(1, 5, (0.0,) * 2, (0.0,) * 3, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0))


def test_health_takes_keywords_and_names_its_state() -> None:
    h = Health(seq=3, sample_time_ns=7, state=ProcessState.HELD)
    assert (h.ticks, h.missed, h.lateness_p99_us) == (0, 0, 0.0)
    back = decode(h.encode())
    assert back.state is ProcessState.HELD and back == h
    with pytest.raises(TypeError):
        Health(3, 7, ProcessState.READY)  # keyword construction only
    raw = bytearray(h.encode())
    raw[14] = 9  # no such state
    with pytest.raises(WireError, match="unknown state 9"):
        decode(bytes(raw))


def test_sequence_numbers_wrap_at_2_to_the_32() -> None:
    """A 1 kHz stream passes 2^32 after 49.7 days: the u32 on the wire wraps instead of failing to pack."""
    from rt_pipeline.wire.messages import decode, encode_robot_state

    state = decode(encode_robot_state(2**32 + 5, 1, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    velocity = decode(CameraVelocity(2**32 + 7, 1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)).encode())
    assert (state.seq, velocity.seq) == (5, 7)


@given(st.lists(robot_states(), min_size=1, max_size=12))
def test_a_batch_of_robot_states_splits_into_its_messages_in_order(states):
    encoded = [s.encode() for s in states]
    payload = b"".join(encoded)
    assert split_robot_states(payload) == encoded
    assert robot_states_in(payload) == len(states)
    assert [decode(m) for m in split_robot_states(payload)] == states
    one_count = len({len(s.q) for s in states}) == 1  # the batch decoder's case; others go message by message
    assert robot_states_values(payload) == ([robot_state_values(m) for m in encoded] if one_count else None)


def test_a_batch_with_a_bad_message_or_trailing_bytes_is_refused():
    good = RobotState(1, 2, (0.1,) * 6, (0.2,) * 6, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0)).encode()
    health = Health(seq=1, sample_time_ns=2, state=ProcessState.RUNNING).encode()
    for bad in (good + b"\x01", good + good[:-1], good + health, b"", good[:10]):
        with pytest.raises(WireError):
            split_robot_states(bad)
        assert robot_states_in(bad) == 0
        assert robot_states_values(bad) is None
    other = bytearray(good + good)
    other[len(good)] = Health.TYPE  # the second message's type byte, with a RobotState's length
    assert robot_states_values(bytes(other)) is None
