"""
The controller's watchdog: how old a state is, and when it is too old to control on.

Pure functions of integer nanoseconds on the node's clock (ROS time: the system clock,
or /clock under use_sim_time) and the ``state_timeout_s`` parameter, so their boundaries
can be tested with a fake clock. The node (``controller_node``) calls them; when
``state_is_stale`` says so it publishes zero torque instead of a command.

- A stamp of 0 is "unstamped", and a clock reading of 0 is sim time before the first
  /clock: neither is judged by its stamp.
- The age of a state is the older of its receive age (now - received) and, if stamped,
  its stamp's age (now - stamp): a late delivery and an old measurement both count.
- A negative age means the clock jumped back (a simulation reset): the times are void,
  so the state is stale until a new one arrives. An age of exactly the timeout is fresh.
"""

import math
from typing import Optional

from flmpc_ros.ros.messages import NS_PER_S


def stamp_age_s(stamp_ns: int, now_ns: int) -> float:
    """Return how old a header stamp is (s) on the node's clock."""
    return (now_ns - stamp_ns) / NS_PER_S


def stamp_is_stale(stamp_ns: int, now_ns: int, timeout_s: float) -> bool:
    """Say whether an incoming message's stamp is older than ``timeout_s`` (then rejected)."""
    if stamp_ns == 0 or now_ns == 0:  # unstamped, or sim time before the first /clock
        return False
    return stamp_age_s(stamp_ns, now_ns) > timeout_s


def state_age_s(stamp_ns: int, received_ns: Optional[int], now_ns: int) -> float:
    """Return the age (s) of the state received at ``received_ns`` (inf if none yet)."""
    if received_ns is None:
        return math.inf
    age = (now_ns - received_ns) / NS_PER_S
    if stamp_ns and age >= 0.0:  # a negative age (clock jumped back) is stale anyway
        age = max(age, stamp_age_s(stamp_ns, now_ns))
    return age


def state_is_stale(age_s: float, timeout_s: float) -> bool:
    """Say whether a state of this age must not be controlled on (negative: clock jump)."""
    return not 0.0 <= age_s <= timeout_s
