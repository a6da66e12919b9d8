"""
The bridge's stale-setpoint rule (``msg_bridge.setpoints.SetpointCache``), with fake times.

A setpoint is fresh while 0 <= now - received <= setpoint_timeout. The stream needs the
attitude setpoint unless mask_mode is 'rates', the rate setpoint unless it is
'attitude', and the thrust only when thrust_source is 'topic'; any needed one missing
or stale stops it (``stale_reason`` says which), and ``age`` is the age of the oldest
needed one (inf while one never came). The times are binary fractions, so the boundary
now - received == setpoint_timeout is exact.
"""

import math

from msg_bridge.bridge import MavlinkSetpoints
from msg_bridge.setpoints import Stamped
import pytest

TIMEOUT = 0.25  # s
T0 = 100.0  # s, the fake monotonic time of the first setpoint
MASK_MODES = ('attitude', 'rates', 'attitude_rates')
THRUST_SOURCES = ('parameter', 'topic')
REASONS = {'attitude': 'attitude setpoint stale', 'rates': 'rate setpoint stale',
           'thrust': 'thrust stale'}


def make_cache(mask_mode, thrust_source='parameter', timeout=TIMEOUT):
    return MavlinkSetpoints({'mask_mode': mask_mode, 'setpoint_timeout': timeout,
                             'thrust_source': thrust_source, 'hover_thrust': 0.5,
                             'thrust_scaling': 1.0})


def needed(mask_mode, thrust_source):
    """Return the setpoints the stream needs, in the order stale_reason checks them."""
    return ([name for name, used in (('attitude', mask_mode != 'rates'),
                                     ('rates', mask_mode != 'attitude')) if used]
            + (['thrust'] if thrust_source == 'topic' else []))


def fill(cache, received):
    """Give the cache all three setpoints, each with its own arrival time."""
    cache.attitude = Stamped((0.0, 0.0, 0.0, 1.0), received['attitude'])
    cache.rates = Stamped((0.0, 0.0, 0.0), received['rates'])
    cache.thrust = Stamped(0.6, received['thrust'])


MODES = [(mask, source) for mask in MASK_MODES for source in THRUST_SOURCES]


@pytest.mark.parametrize('mask_mode, thrust_source', MODES)
def test_nothing_received_is_stale_with_infinite_age(mask_mode, thrust_source):
    cache = make_cache(mask_mode, thrust_source)
    assert cache.age(T0) == math.inf
    assert cache.stale_reason(T0) == REASONS[needed(mask_mode, thrust_source)[0]]


@pytest.mark.parametrize('mask_mode, thrust_source', MODES)
def test_age_is_that_of_the_oldest_needed_setpoint(mask_mode, thrust_source):
    cache = make_cache(mask_mode, thrust_source)
    received = {'attitude': T0 + 0.125, 'rates': T0 + 0.0625, 'thrust': T0}
    fill(cache, received)
    now = T0 + 0.1875
    expected = max(now - received[name] for name in needed(mask_mode, thrust_source))
    assert cache.age(now) == expected
    assert cache.stale_reason(now) == ''


@pytest.mark.parametrize('mask_mode, thrust_source', MODES)
@pytest.mark.parametrize('missing', ['attitude', 'rates', 'thrust'])
def test_a_missing_setpoint_stops_the_stream_only_if_needed(mask_mode, thrust_source,
                                                            missing):
    cache = make_cache(mask_mode, thrust_source)
    fill(cache, dict.fromkeys(REASONS, T0))
    setattr(cache, missing, None)
    if missing in needed(mask_mode, thrust_source):
        assert cache.age(T0) == math.inf
        assert cache.stale_reason(T0) == REASONS[missing]
    else:
        assert cache.age(T0) == 0.0
        assert cache.stale_reason(T0) == ''


@pytest.mark.parametrize('mask_mode, thrust_source', MODES)
@pytest.mark.parametrize('old', ['attitude', 'rates', 'thrust'])
def test_the_boundary_is_exactly_setpoint_timeout(mask_mode, thrust_source, old):
    cache = make_cache(mask_mode, thrust_source)
    received = dict.fromkeys(REASONS, T0 + 0.125)
    received[old] = T0
    fill(cache, received)
    at_timeout = T0 + TIMEOUT
    just_after = math.nextafter(at_timeout, math.inf)
    is_needed = old in needed(mask_mode, thrust_source)
    assert at_timeout - T0 == TIMEOUT  # exact in binary
    assert cache.stale_reason(at_timeout) == ''  # age == timeout is still fresh
    assert cache.age(at_timeout) == (TIMEOUT if is_needed else TIMEOUT - 0.125)
    assert cache.stale_reason(just_after) == (REASONS[old] if is_needed else '')
    assert cache.age(just_after) > TIMEOUT or not is_needed


@pytest.mark.parametrize('mask_mode, thrust_source', MODES)
def test_a_setpoint_from_the_future_is_stale(mask_mode, thrust_source):
    # received after now: the monotonic clock does not go back, so this is a bad stamp
    cache = make_cache(mask_mode, thrust_source)
    fill(cache, dict.fromkeys(REASONS, T0))
    assert cache.stale_reason(math.nextafter(T0, -math.inf)) \
        == REASONS[needed(mask_mode, thrust_source)[0]]
    assert cache.stale_reason(T0) == ''


def test_the_first_stale_needed_setpoint_is_the_reason():
    cache = make_cache('attitude_rates', 'topic')
    fill(cache, {'attitude': T0, 'rates': T0, 'thrust': T0})
    late = T0 + 1.0
    assert cache.stale_reason(late) == REASONS['attitude']
    cache.attitude = Stamped((0.0, 0.0, 0.0, 1.0), late)
    assert cache.stale_reason(late) == REASONS['rates']
    cache.rates = Stamped((0.0, 0.0, 0.0), late)
    assert cache.stale_reason(late) == REASONS['thrust']
    cache.thrust = Stamped(0.6, late)
    assert cache.stale_reason(late) == ''


def test_a_longer_timeout_keeps_the_same_setpoints_fresh():
    short, long_ = make_cache('attitude', timeout=0.125), make_cache('attitude', timeout=0.5)
    for cache in (short, long_):
        fill(cache, dict.fromkeys(REASONS, T0))
    assert short.stale_reason(T0 + 0.25) == REASONS['attitude']
    assert long_.stale_reason(T0 + 0.25) == ''


@pytest.mark.parametrize('thrust_source, expected', [('parameter', 0.5), ('topic', 0.6)])
def test_thrust_comes_from_its_source(thrust_source, expected):
    cache = make_cache('attitude', thrust_source)
    fill(cache, dict.fromkeys(REASONS, T0))
    assert cache.thrust_command() == (expected, False)


def test_arrival_ages_a_setpoint_from_its_writing_and_counts_those_stale_on_arrival(
        monkeypatch):
    # the system and monotonic clocks stand still at the arrival; a setpoint written
    # 0.5 s before it is 0.5 s old then, whenever the callback ran
    system_ns, monotonic = 2_000_000_000_000, T0
    monkeypatch.setattr('flmpc_ros.ros.messages.time.time_ns', lambda: system_ns)
    monkeypatch.setattr('flmpc_ros.ros.messages.time.monotonic', lambda: monotonic)
    monkeypatch.setattr('msg_bridge.bridge.time.monotonic', lambda: monotonic)
    cache = make_cache('attitude')

    def written(seconds_ago):
        stamp = system_ns - int(seconds_ago * 1e9)
        return {'source_timestamp': stamp, 'received_timestamp': system_ns}

    cache.attitude = cache.arrival((0.0, 0.0, 0.0, 1.0), written(0.125))
    assert cache.attitude.received == T0 - 0.125
    assert cache.stale_reason(T0) == '' and cache.stale_on_arrival == 0
    cache.attitude = cache.arrival((0.0, 0.0, 0.0, 1.0), written(0.5))
    assert cache.age(T0) == 0.5
    assert cache.stale_reason(T0) == REASONS['attitude']
    assert cache.stale_on_arrival == 1
    # the hop statistics: receipt - source of each, in ms
    assert cache.hop_summary() == {'setpoint_hop_ms_p50': '312.500',
                                   'setpoint_hop_ms_p99': '496.250'}


def test_hop_summary_before_any_setpoint_and_after_one():
    cache = make_cache('attitude')
    assert cache.hop_summary() == {'setpoint_hop_ms_p50': 'none',
                                   'setpoint_hop_ms_p99': 'none'}
    cache.arrival(0.5, {'source_timestamp': 10_000_000, 'received_timestamp': 12_500_000})
    cache.arrival(0.5, None)  # no info: no hop
    assert cache.hop_summary() == {'setpoint_hop_ms_p50': '2.500',
                                   'setpoint_hop_ms_p99': '2.500'}
