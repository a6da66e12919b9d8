"""
The controller's watchdog (``flmpc_ros.ros.watchdog``) on a fake clock.

Times are integer nanoseconds as the node's clock gives them; the timeout and the ages
are binary fractions of a second, so "exactly the timeout" is exact.
"""

import math

from flmpc_ros.ros import watchdog
import pytest

NS = 1_000_000_000
TIMEOUT_S = 0.25
T_NS = 50 * NS  # the fake "now"
QUARTER_NS = NS // 4


# ----- the stamp check on arrival ------------------------------------------------------------

def test_a_stamp_exactly_timeout_old_is_accepted_one_ns_more_is_not():
    assert watchdog.stamp_age_s(T_NS - QUARTER_NS, T_NS) == TIMEOUT_S
    assert not watchdog.stamp_is_stale(T_NS - QUARTER_NS, T_NS, TIMEOUT_S)
    assert watchdog.stamp_is_stale(T_NS - QUARTER_NS - 1, T_NS, TIMEOUT_S)


def test_a_fresh_or_future_stamp_is_accepted():
    assert not watchdog.stamp_is_stale(T_NS, T_NS, TIMEOUT_S)
    # a stamp ahead of the node's clock (another host's clock) is judged when it is old
    assert not watchdog.stamp_is_stale(T_NS + NS, T_NS, TIMEOUT_S)
    assert watchdog.stamp_age_s(T_NS + NS, T_NS) == -1.0


def test_unstamped_messages_and_an_unstarted_sim_clock_are_not_judged():
    assert not watchdog.stamp_is_stale(0, T_NS, TIMEOUT_S)
    assert not watchdog.stamp_is_stale(T_NS, 0, TIMEOUT_S)
    assert not watchdog.stamp_is_stale(0, 0, TIMEOUT_S)


# ----- the state age -------------------------------------------------------------------------

def test_no_state_yet_is_infinitely_old_and_stale():
    age = watchdog.state_age_s(0, None, T_NS)
    assert age == math.inf
    assert watchdog.state_is_stale(age, TIMEOUT_S)


def test_an_unstamped_state_ages_from_its_receipt():
    received = T_NS - QUARTER_NS // 2
    assert watchdog.state_age_s(0, received, T_NS) == TIMEOUT_S / 2


@pytest.mark.parametrize('stamp_behind_receipt_ns, expected_s', [
    (0, 0.125),                  # stamped when received: the receive age
    (QUARTER_NS // 2, 0.25),     # an old measurement delivered late: its stamp's age
    (-QUARTER_NS // 4, 0.125),   # a stamp ahead of the receipt: the receive age still counts
])
def test_a_stamped_state_is_as_old_as_the_older_of_receipt_and_stamp(
        stamp_behind_receipt_ns, expected_s):
    received = T_NS - QUARTER_NS // 2
    stamp = received - stamp_behind_receipt_ns
    assert watchdog.state_age_s(stamp, received, T_NS) == expected_s


def test_the_staleness_boundary_is_exactly_the_timeout():
    at_timeout = watchdog.state_age_s(0, T_NS - QUARTER_NS, T_NS)
    assert at_timeout == TIMEOUT_S
    assert not watchdog.state_is_stale(at_timeout, TIMEOUT_S)
    one_ns_more = watchdog.state_age_s(0, T_NS - QUARTER_NS - 1, T_NS)
    assert watchdog.state_is_stale(one_ns_more, TIMEOUT_S)
    # the same with a stamp: the stamp's age decides
    stamped = watchdog.state_age_s(T_NS - QUARTER_NS, T_NS - 1000, T_NS)
    assert stamped == TIMEOUT_S and not watchdog.state_is_stale(stamped, TIMEOUT_S)
    assert watchdog.state_is_stale(
        watchdog.state_age_s(T_NS - QUARTER_NS - 1, T_NS - 1000, T_NS), TIMEOUT_S)


def test_a_state_received_now_is_fresh():
    assert watchdog.state_age_s(T_NS, T_NS, T_NS) == 0.0
    assert not watchdog.state_is_stale(0.0, TIMEOUT_S)


def test_a_clock_jump_back_makes_the_state_stale():
    # a simulation reset: /clock restarts below the time the state was received
    received = T_NS
    after_reset = 2 * NS
    age = watchdog.state_age_s(received - QUARTER_NS // 2, received, after_reset)
    assert age == (after_reset - received) / NS < 0.0  # the stamp does not hide the jump
    assert watchdog.state_is_stale(age, TIMEOUT_S)
    # one nanosecond back is a jump too
    assert watchdog.state_is_stale(watchdog.state_age_s(0, received, received - 1), TIMEOUT_S)


def test_the_timeout_scales_the_decision():
    age = watchdog.state_age_s(0, T_NS - QUARTER_NS, T_NS)
    assert watchdog.state_is_stale(age, TIMEOUT_S / 2)
    assert not watchdog.state_is_stale(age, TIMEOUT_S * 2)


def test_a_state_received_now_with_an_old_stamp_is_as_old_as_its_stamp():
    # receive age exactly 0: the stamp still counts (a late delivery of an old measurement)
    assert watchdog.state_age_s(T_NS - QUARTER_NS, T_NS, T_NS) == TIMEOUT_S
    age = watchdog.state_age_s(T_NS - QUARTER_NS - 1, T_NS, T_NS)
    assert watchdog.state_is_stale(age, TIMEOUT_S)


def test_a_small_clock_jump_back_is_not_hidden_by_the_stamp():
    # /clock 1 ms below the receipt, the stamp 0.125 s before it: still a jump, still stale
    received = T_NS
    now = received - NS // 1000
    age = watchdog.state_age_s(received - QUARTER_NS // 2, received, now)
    assert age == -0.001
    assert watchdog.state_is_stale(age, TIMEOUT_S)


def test_a_stamp_before_the_epoch_is_judged_not_taken_for_unstamped():
    # builtin_interfaces/Time has a signed sec: a negative stamp is very old, not "no stamp"
    assert watchdog.stamp_is_stale(-NS, T_NS, TIMEOUT_S)
    assert watchdog.state_is_stale(watchdog.state_age_s(-NS, T_NS, T_NS), TIMEOUT_S)
