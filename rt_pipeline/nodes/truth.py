"""Ground truth as the lab computed it (Section 5.1), from the robots' state streams.

r_obj/cam = R^T (r_obj - r_cam): the camera pose from ``rtp/puma/state`` (the PUMA's forward kinematics from its
encoders, nominal camera mount) and the target from ``rtp/two_link/state`` (the two-link's forward kinematics),
both logged at 1 kHz; ``at(t_ns)`` interpolates them to any time (a frame's exposure mid-time). The workstation
side only listens: this is what the recorder and the report need, not an input of the observer.
"""

from __future__ import annotations

import numpy as np

from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import VERSION, RobotState, robot_states_in


def _message_size(payload: bytes) -> int:
    """The size of each RobotState in a payload of them back to back, all of one joint count (a stream's), 0 when
    the payload is not a whole number of them (``messages.robot_states_in``)."""
    count = robot_states_in(payload)
    return len(payload) // count if count and len(payload) % count == 0 else 0


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) from (n, 4) quaternions (w, x, y, z)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


class TruthLog:
    """Collects the two state streams; ``relative(t_ns)`` gives the target in the camera frame at those times.

    The 1 kHz messages are kept as bytes while the run goes on and decoded all at once, with numpy, when the
    truth is asked for (a few ms for a whole run instead of a Python decode per message)."""

    name = "truth"

    def __init__(self, bus, period_ns: int = 10_000_000) -> None:
        self.period_ns = period_ns  # the queues hold 65 s of a 1 kHz stream: draining every 10 ms is plenty
        self.start_time_ns = -10**12
        self.end_time_ns = 10**12
        self._camera = bus.subscribe_fifo(keys.PUMA_STATE, 1 << 16)
        self._target = bus.subscribe_fifo(keys.TWO_LINK_STATE, 1 << 16)
        self._raw: tuple[list[bytes], list[bytes]] = ([], [])
        self._decoded: tuple[int, int] = (-1, -1)
        self._camera_rows = (np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))
        self._target_rows = (np.zeros(0), np.zeros((0, 3)))
        self.bad = 0

    def step(self, t_ns: int = 0) -> None:
        for sub, sink in zip((self._camera, self._target), self._raw, strict=True):
            while (sample := sub.try_recv()) is not None:
                sink.append(sample.payload.to_bytes())

    def _rows(self):
        self.step()
        sizes = (len(self._raw[0]), len(self._raw[1]))
        if sizes != self._decoded:
            self.bad = 0
            self._camera_rows = self._decode(self._raw[0])
            self._target_rows = self._decode(self._raw[1])[:2]
            self._decoded = sizes
        return self._camera_rows, self._target_rows

    def _decode(self, raw: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_ns, position (n, 3), orientation (n, 4)) of the RobotState messages in ``raw``, by time."""
        ts, ps, qs = [], [], []
        sizes = [_message_size(b) for b in raw]  # a payload holds one RobotState or a batch of them (WIRE.md)
        for size in sorted(set(sizes)):
            group = [b for b, n in zip(raw, sizes, strict=True) if n == size]
            if size == 0:
                self.bad += len(group)
                continue
            a = np.frombuffer(b"".join(group), np.uint8).reshape(-1, size)
            doubles = (size - 15) // 8  # header (14), joint count n (1), then 2 n + 7 doubles
            good = (a[:, 0] == RobotState.TYPE) & (a[:, 1] == VERSION) & (2 * a[:, 14].astype(int) + 7 == doubles)
            self.bad += int(np.count_nonzero(~good))
            a = a[good]
            if not len(a):
                continue
            joints = int(a[0, 14])
            values = np.ascontiguousarray(a[:, 15:]).view("<f8")
            ts.append(np.ascontiguousarray(a[:, 6:14]).view("<i8")[:, 0])
            ps.append(values[:, 2 * joints:2 * joints + 3])
            qs.append(values[:, 2 * joints + 3:2 * joints + 7])
        if not ts:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4))
        t, p, q = np.concatenate(ts), np.concatenate(ps), np.concatenate(qs)
        order = np.argsort(t, kind="stable")
        return t[order], p[order], q[order]

    def relative(self, t_ns: np.ndarray) -> np.ndarray:
        """(n, 3) target positions in the camera frame at the given times (linear interpolation)."""
        (tc, pc, qc), (tt, pt) = self._rows()
        if not tc.size or not tt.size:
            return np.full((len(t_ns), 3), np.nan)
        t_ns = np.asarray(t_ns, dtype=float)
        tc, tt = tc.astype(float), tt.astype(float)
        cam = np.column_stack([np.interp(t_ns, tc, pc[:, i]) for i in range(3)])
        quat = np.column_stack([np.interp(t_ns, tc, qc[:, i]) for i in range(4)])
        obj = np.column_stack([np.interp(t_ns, tt, pt[:, i]) for i in range(3)])
        R = quaternion_matrix(quat)
        return np.einsum("nji,nj->ni", R, obj - cam)
