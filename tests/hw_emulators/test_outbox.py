"""The devices' outbox: a loop's put never waits on the network, order is kept, overflow is counted. The
publisher here stands for zenoh's under BLOCK congestion control with its link down (its put waits until the
link is back); the real cut is tests/launch/test_across_hosts.py."""

from __future__ import annotations

import threading
import time

from hw_emulators.devices.transport import Outbox


class _LinkDown:
    """A publisher whose put waits while the link is down."""

    def __init__(self) -> None:
        self.up = threading.Event()
        self.sent: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.up.wait()
        self.sent.append(payload)


def test_puts_return_at_once_while_the_link_is_down_and_all_go_out_in_order_after() -> None:
    link = _LinkDown()
    outbox = Outbox(capacity=100)
    start = time.perf_counter()
    for k in range(50):
        outbox.put(link, bytes([k]))
    assert time.perf_counter() - start < 0.5  # 50 puts: far under a tick each (a generous bound)
    assert link.sent == [] and outbox.dropped == 0
    link.up.set()
    assert outbox.close(timeout_s=5.0) == 0
    assert link.sent == [bytes([k]) for k in range(50)]


def test_a_full_outbox_drops_and_counts_and_close_says_what_is_left() -> None:
    link = _LinkDown()
    outbox = Outbox(capacity=10)
    outbox.put(link, b"first")
    time.sleep(0.1)  # the thread has taken it and waits in put
    for k in range(24):
        outbox.put(link, bytes([k]))
    assert outbox.dropped == 14  # 10 queued behind the first, the rest dropped and counted
    assert outbox.close(timeout_s=0.2) == 10  # the link never came back: 10 left unsent
    link.up.set()
