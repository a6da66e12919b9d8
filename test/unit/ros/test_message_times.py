"""
When a message was written (``flmpc_ros.ros.messages.produced_monotonic``), with fake clocks.

The system clock reads SYSTEM_NS and the monotonic clock MONOTONIC at the call; a message
written d seconds ago on the system clock was written at MONOTONIC - d. The writer's
source timestamp counts unless it is later than the receipt (a writer's clock ahead of
ours) or missing; with no message info at all the message counts as written now.
"""

from flmpc_ros.ros import messages
import pytest

SYSTEM_NS = 1_800_000_000_000_000_000  # the system clock at the call
MONOTONIC = 5000.0  # s, the monotonic clock at the call
MS = 1_000_000  # ns


@pytest.fixture(autouse=True)
def fake_clocks(monkeypatch):
    monkeypatch.setattr(messages.time, 'time_ns', lambda: SYSTEM_NS)
    monkeypatch.setattr(messages.time, 'monotonic', lambda: MONOTONIC)


def info(source_ms_ago, received_ms_ago):
    """Message info as rclpy gives it; None leaves a timestamp out (0, as rmw reports)."""
    def stamp(ms_ago):
        return 0 if ms_ago is None else SYSTEM_NS - int(ms_ago * MS)
    return {'source_timestamp': stamp(source_ms_ago),
            'received_timestamp': stamp(received_ms_ago)}


@pytest.mark.parametrize('source_ms_ago, received_ms_ago, written_s_ago', [
    (800.0, 2.0, 0.8),     # held back after its writing: aged from the writing
    (3.0, 2.0, 0.003),     # ordinary delivery
    (2.0, 2.0, 0.002),
    (-50.0, 2.0, 0.002),   # writer's clock 52 ms ahead: never younger than its receipt
    (None, 7.0, 0.007),    # no source timestamp: the receipt
    (None, None, 0.0),     # neither: now
    (-10.0, -5.0, 0.0),    # both in our future: now
])
def test_a_message_is_as_old_as_its_writing_bounded_by_its_receipt(
        source_ms_ago, received_ms_ago, written_s_ago):
    written = messages.produced_monotonic(info(source_ms_ago, received_ms_ago))
    assert written == pytest.approx(MONOTONIC - written_s_ago, abs=1e-9)


def test_no_message_info_counts_as_written_now():
    assert messages.produced_monotonic(None) == MONOTONIC
    assert messages.produced_monotonic({}) == MONOTONIC
