"""The checks every layer makes on a value it is given: one place, one wording (numbers, addresses).

``check_*`` return the value as a ``float`` or raise ``ValueError`` naming it (``"<name> must be a finite
number, got nan"``, ``"<name> must be > 0, got -1.0"``); :func:`is_finite` is ``math.isfinite`` that also
answers (False) for an integer beyond the float range, which TOML and JSON can carry.  Booleans are not
numbers here, whatever Python says.
"""

from __future__ import annotations

import math

import numpy as np


def is_finite(value) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def check_finite(name: str, value) -> float:
    if type(value) is float and math.isfinite(value):     # the common case first: the world checks 1000/s
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not is_finite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def check_positive(name: str, value) -> float:
    value = check_finite(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value}")
    return value


def check_nonnegative(name: str, value) -> float:
    value = check_finite(name, value)
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
    return value


def check_ipv4(name: str, value) -> str:
    """``value`` if it is an IPv4 address: the robot's KLI network, the Sunrise application and the
    bench's UDP sockets (``AF_INET``) speak IPv4 only, so an IPv6 address is refused here, once, for
    every flag and file that names one."""
    import ipaddress

    try:
        ipaddress.IPv4Address(value)
    except (ValueError, TypeError):
        raise ValueError(f"{name}: expected an IPv4 address, got {value!r}") from None
    return value
