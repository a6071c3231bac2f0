"""The robots' 1 kHz streams in batches: every sample kept, in order; a batch goes out when it is full, at once
when a camera exposure ends, and on flush; the camera renders the same frames as with one message a sample."""

from __future__ import annotations

import dataclasses

import pytest

from hw_emulators.devices.state_batch import StateBatcher
from rt_pipeline.experiment.config import load_config
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.wire.messages import encode_robot_state, robot_state_time, split_robot_states


class Sink:
    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.payloads.append(data)


def _msg(k: int, t_ns: int) -> bytes:
    return encode_robot_state(k, t_ns, (0.1, 0.2), (0.0, 0.0), (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))


FRAME_NS = 33_333_333
END_NS = 4_000_000  # e / 2 for an 8 ms exposure


@pytest.mark.parametrize("samples", [1, 3, 10, 37])
def test_every_sample_arrives_once_in_order_and_exposure_ends_flush_at_once(samples):
    state, truth = Sink(), Sink()
    batcher = StateBatcher((state, truth), samples, FRAME_NS, END_NS)
    ticks = range(-500, 2000)  # a pre-roll before t = 0, then 2 s at 1 kHz
    for k, ms in enumerate(ticks):
        t = ms * 1_000_000
        batcher.add(t, _msg(k, t), _msg(k, t + 1))
        if t >= END_NS and (t - END_NS) % FRAME_NS < 1_000_000:  # the first tick at or after an exposure end
            assert batcher.held == 0, f"the sample at {t} ns ends an exposure: it must be out at once"
    batcher.flush()
    for sink, offset in ((state, 0), (truth, 1)):
        got = [m for p in sink.payloads for m in split_robot_states(p)]
        assert [robot_state_time(m) - offset for m in got] == [ms * 1_000_000 for ms in ticks]
        assert max(len(split_robot_states(p)) for p in sink.payloads) <= samples
    assert len(state.payloads) == batcher.sent


def test_a_batch_of_one_is_a_plain_stream_and_no_batch_is_empty():
    sink = Sink()
    batcher = StateBatcher((sink,), 1)
    for k in range(5):
        batcher.add(k * 1_000_000, _msg(k, k))
    batcher.flush()
    batcher.flush()
    assert sink.payloads == [_msg(k, k) for k in range(5)]
    with pytest.raises(ValueError):
        StateBatcher((sink,), 0)


def test_lockstep_estimates_do_not_depend_on_the_batch_size():
    cfg = load_config("exp2_set1")
    cfg = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=1.5))
    runs = [run_lockstep(dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, state_batch=n)), seed=2,
                         notices=False) for n in (1, 10, 100)]
    first = [r[:4] for r in runs[0].workstation.results]
    assert len(first) == 46
    for other in runs[1:]:
        assert [r[:4] for r in other.workstation.results] == first
