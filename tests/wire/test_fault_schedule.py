"""The fault schedule of a config, parsed in one place: its text round-trips, each bad entry is named."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_pipeline.wire.fault_schedule import FAULT_KINDS, Fault, active_kind, parse_fault_schedule, schedule_text

times = st.floats(-100.0, 100.0, allow_nan=False)


@given(st.lists(st.tuples(st.sampled_from(FAULT_KINDS), times, st.floats(1e-6, 50.0)), max_size=6))
def test_the_text_form_round_trips(entries) -> None:
    plan = tuple(Fault(kind, start, start + length) for kind, start, length in entries)
    assert parse_fault_schedule(schedule_text(plan)) == plan


def test_kinds_are_looked_up_in_their_window() -> None:
    plan = parse_fault_schedule(" black_frame 4.0 4.3 ;velocity_dropout 6 6.5; ")
    assert active_kind(plan, 4.0, ("black_frame",)) == "black_frame"
    assert active_kind(plan, 4.3, ("black_frame",)) is None  # [start, end)
    assert active_kind(plan, 6.2, ("frame_drop", "black_frame")) is None
    assert active_kind(plan, 6.2, ("velocity_dropout",)) == "velocity_dropout"
    assert parse_fault_schedule("") == ()


@pytest.mark.parametrize(("text", "words"), [
    ("teleport 1 2", ["'teleport 1 2'", "kind one of"]),
    ("black_frame 1", ["'black_frame 1'", "kind start_s end_s"]),
    ("black_frame a 2", ["numbers"]),
    ("black_frame 2 1", ["end must be after the start"]),
    ("black_frame 1 inf", ["end must be after the start"]),
])
def test_a_bad_entry_is_named(text: str, words: list[str]) -> None:
    with pytest.raises(ValueError) as info:
        parse_fault_schedule(f"frame_drop 0 1; {text}")
    assert all(w in str(info.value) for w in words), str(info.value)
