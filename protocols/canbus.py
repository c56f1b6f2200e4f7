"""Open a python-can bus from a channel spec string (SPEC 4.2, "Transport").

Channel specs:

``udp_multicast``
    python-can's UDP multicast "virtual CAN" on IPv4 group 239.74.163.2, port 43120.  The default
    where no CAN kernel support exists.  **hop_limit is always 0** (IP TTL 0): frames never leave
    this host; there is deliberately no way to change that.  The interface echoes a sender's own
    frames back to it whatever ``receive_own_messages`` says, and may drop or reorder frames:
    receivers filter by arbitration id and rely on the alive counter and watchdog, as on a real bus.
``udp_multicast:GROUP:PORT``
    The same on another group (must be in 239.0.0.0/8, administratively scoped) and port.
``socketcan:IFACE``
    A Linux SocketCAN interface, e.g. ``socketcan:can0`` on a bench, ``socketcan:vcan0`` for a local
    virtual bus.
``virtual:NAME``
    python-can's in-process virtual bus (unit tests; only buses of one process see each other).

All buses are classic CAN (no FD).
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

DEFAULT_MULTICAST_GROUP = "239.74.163.2"
DEFAULT_MULTICAST_PORT = 43120
#: IP TTL of every udp_multicast frame: 0 keeps them on this host.  Not configurable on purpose.
MULTICAST_HOP_LIMIT = 0
DEFAULT_CHANNEL_SPEC = "udp_multicast"

_IFACE_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,15}$")
_VIRTUAL_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")

SPEC_HELP = ("udp_multicast | udp_multicast:239.x.y.z:PORT | socketcan:can0 | socketcan:vcan0 | "
             "virtual:NAME")


@dataclass(frozen=True)
class ChannelSpec:
    """A parsed channel spec: python-can ``interface`` and ``channel`` (and the UDP port)."""

    interface: str
    channel: str
    port: int | None = None

    def __str__(self) -> str:
        if self.interface == "udp_multicast":
            return f"udp_multicast:{self.channel}:{self.port}"
        return f"{self.interface}:{self.channel}"


def parse_channel_spec(spec: str) -> ChannelSpec:
    """Parse ``spec``; ``ValueError`` naming the problem and the accepted forms."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"CAN channel spec must be a non-empty string ({SPEC_HELP}), got {spec!r}")
    kind, _, rest = spec.strip().partition(":")
    if kind == "udp_multicast":
        if not rest:
            return ChannelSpec("udp_multicast", DEFAULT_MULTICAST_GROUP, DEFAULT_MULTICAST_PORT)
        group, sep, port_text = rest.partition(":")
        if not sep or ":" in port_text:
            raise ValueError(f"CAN channel spec {spec!r}: expected udp_multicast:GROUP:PORT")
        try:
            address = ipaddress.IPv4Address(group)
        except ValueError:
            raise ValueError(f"CAN channel spec {spec!r}: {group!r} is not an IPv4 address") from None
        if address not in ipaddress.IPv4Network("239.0.0.0/8"):
            raise ValueError(f"CAN channel spec {spec!r}: group must be in 239.0.0.0/8 "
                             f"(administratively scoped multicast), got {group}")
        try:
            port = int(port_text)
        except ValueError:
            raise ValueError(f"CAN channel spec {spec!r}: port {port_text!r} is not an integer") from None
        if not (1024 <= port <= 65535):
            raise ValueError(f"CAN channel spec {spec!r}: port must be in 1024..65535, got {port}")
        return ChannelSpec("udp_multicast", str(address), port)
    if kind == "socketcan":
        if not _IFACE_NAME.match(rest):
            raise ValueError(f"CAN channel spec {spec!r}: expected socketcan:IFACE, e.g. socketcan:can0")
        return ChannelSpec("socketcan", rest)
    if kind == "virtual":
        if not _VIRTUAL_NAME.match(rest):
            raise ValueError(f"CAN channel spec {spec!r}: expected virtual:NAME")
        return ChannelSpec("virtual", rest)
    raise ValueError(f"unknown CAN channel spec {spec!r}; expected {SPEC_HELP}")


def open_bus(channel_spec: str = DEFAULT_CHANNEL_SPEC, *, receive_own_messages: bool = False):
    """Open the python-can bus of ``channel_spec`` (classic CAN).

    ``receive_own_messages`` is passed to socketcan and virtual buses; a udp_multicast bus echoes
    its own frames regardless (python-can cannot turn that off), so filter by arbitration id.
    Raises ``ValueError`` for a bad spec; python-can's ``CanInitializationError`` (an ``OSError``
    for socketcan) when the interface is absent.
    """
    import can

    spec = parse_channel_spec(channel_spec)
    if spec.interface == "udp_multicast":
        return can.Bus(interface="udp_multicast", channel=spec.channel, port=spec.port,
                       hop_limit=MULTICAST_HOP_LIMIT, fd=False)
    if spec.interface == "socketcan":
        return can.Bus(interface="socketcan", channel=spec.channel, fd=False,
                       receive_own_messages=receive_own_messages)
    return can.Bus(interface="virtual", channel=spec.channel, receive_own_messages=receive_own_messages)
