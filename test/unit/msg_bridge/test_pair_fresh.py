"""
px4_encode.pair_fresh: an Imu pairs an attitude and a rate sample only when close in time.

The bridges build one Imu per PX4 rate sample from the latest attitude, but only when the
two samples lie within ``attitude_pairing_s`` of each other (their PX4 timestamp_sample, in
microseconds); an older attitude must not pair, whichever of the two is the newer and
however old it is. The cases are written out in microseconds here.
"""

from msg_bridge.px4_encode import pair_fresh
import pytest

SKEW_S = 0.02  # the shipped attitude_pairing_s (config/px4_dds_bridge.yaml)
RATES_US = 5_000_000_000  # a rate sample 5000 s after PX4's boot


@pytest.mark.parametrize('attitude_us', [
    RATES_US, RATES_US - 1, RATES_US - 19_999, RATES_US - 20_000, RATES_US + 20_000])
def test_samples_within_the_skew_pair(attitude_us):
    assert pair_fresh(RATES_US, attitude_us, SKEW_S)
    assert pair_fresh(attitude_us, RATES_US, SKEW_S)


@pytest.mark.parametrize('attitude_us', [
    RATES_US - 20_001, RATES_US + 20_001, RATES_US - 1_000_000, RATES_US - 3_600_000_000, 0])
def test_an_attitude_further_off_does_not_pair(attitude_us):
    """Just over the skew, a second, an hour, or the first sample after boot."""
    assert not pair_fresh(RATES_US, attitude_us, SKEW_S)
    assert not pair_fresh(attitude_us, RATES_US, SKEW_S)


def test_the_skew_scales_the_window():
    """The same 30 ms apart pair within 50 ms and not within 20 ms."""
    assert pair_fresh(RATES_US, RATES_US - 30_000, 0.05)
    assert not pair_fresh(RATES_US, RATES_US - 30_000, 0.02)
