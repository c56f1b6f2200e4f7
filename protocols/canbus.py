"""Open a python-can bus from a channel spec string (design.md §2.3, "Transport").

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
    virtual bus (``scripts/setup_vcan.sh``).
``virtual:NAME``
    python-can's in-process virtual bus (unit tests; only buses of one process see each other).
``INTERFACE:CHANNEL``
    Any other interface python-can knows (``can.VALID_INTERFACES``: pcan, kvaser, vector, ixxat,
    slcan, gs_usb, ...) with its own channel name, e.g. ``pcan:PCAN_USBBUS1``, ``kvaser:0``,
    ``slcan:/dev/ttyACM0``.  A purely numeric channel is passed as an integer (kvaser, vector, ixxat
    number their channels).

Bus options (:func:`open_bus` ``bitrate`` and ``options``; the bench file's ``[crane] bitrate`` and
``[crane.bus_options]``) go to ``can.Bus`` as keyword arguments; keys not given there come from
python-can's own configuration (``~/.canrc``, ``can.ini``, ``CAN_BITRATE``; ``options.context``
picks a section).  A driver that is absent or an interface that cannot be opened raises
:class:`CanInterfaceUnavailable` (an ``OSError``) naming the interface, the driver it needs and
python-can's own message.

All buses are classic CAN (no FD).
"""

from __future__ import annotations

import ipaddress
import math
import re
from dataclasses import dataclass
from typing import Any, Mapping

DEFAULT_MULTICAST_GROUP = "239.74.163.2"
DEFAULT_MULTICAST_PORT = 43120
#: IP TTL of every udp_multicast frame: 0 keeps them on this host.  Not configurable on purpose.
MULTICAST_HOP_LIMIT = 0
DEFAULT_CHANNEL_SPEC = "udp_multicast"

_IFACE_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,15}$")
_VIRTUAL_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_CHANNEL_NAME = re.compile(r"^[!-~]{1,128}$")            # printable ASCII, no spaces
_OPTION_NAME = re.compile(r"^[a-z_][a-z0-9_]{0,63}$")

SPEC_HELP = ("udp_multicast | udp_multicast:239.x.y.z:PORT | socketcan:can0 | socketcan:vcan0 | "
             "virtual:NAME | INTERFACE:CHANNEL for any python-can interface, e.g. pcan:PCAN_USBBUS1, kvaser:0")

#: options the bench cannot set: the spec gives interface and channel, every bus is classic CAN, and the
#: multicast hop limit stays 0
RESERVED_OPTIONS = frozenset({"interface", "bustype", "channel", "fd", "hop_limit", "receive_own_messages"})

#: what each interface needs installed, for the error when it cannot be opened
DRIVER_HINTS = {
    "socketcan": "Linux SocketCAN: the kernel's CAN support and the interface up "
                 "(ip link set can0 up type can bitrate 500000; vcan: scripts/setup_vcan.sh)",
    "pcan": "PEAK's PCAN-Basic library (libpcanbasic on Linux, PCANBasic.dll on Windows)",
    "kvaser": "Kvaser CANlib (linuxcan on Linux)",
    "vector": "the Vector XL Driver Library (Windows only)",
    "ixxat": "the IXXAT VCI driver",
    "slcan": "pyserial (pip install pyserial) and the adapter's serial device",
    "gs_usb": "pyusb (pip install pyusb) and libusb",
    "neovi": "python-ics (pip install python-ics)",
    "nixnet": "NI-XNET (Windows)",
    "nican": "NI-CAN (Windows)",
    "systec": "SYS TEC's USB-CANmodul driver (Windows)",
    "usb2can": "the 8devices USB2CAN driver (Windows)",
    "etas": "the ETAS BOA library",
    "cantact": "the cantact package (pip install cantact)",
    "canalystii": "the canalystii package (pip install canalystii)",
    "serial": "pyserial (pip install pyserial)",
    "robotell": "pyserial (pip install pyserial)",
    "seeedstudio": "pyserial (pip install pyserial)",
}


class CanInterfaceUnavailable(OSError):
    """The CAN interface of a valid spec cannot be opened: its driver is absent or the device is not there."""


def python_can_interfaces() -> frozenset[str]:
    """Every interface name python-can accepts (``can.VALID_INTERFACES``)."""
    import can

    return frozenset(can.VALID_INTERFACES)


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

    @property
    def is_virtual(self) -> bool:
        """No physical bus: no bitrate, and the bench's hardware checks do not apply."""
        return self.interface in ("udp_multicast", "virtual")

    @property
    def python_can_channel(self) -> str | int:
        """The ``channel`` argument for ``can.Bus``: numeric channels of hardware interfaces as int."""
        if not self.is_virtual and self.interface != "socketcan" and self.channel.isdigit():
            return int(self.channel)
        return self.channel


def _parse_multicast(spec: str, rest: str) -> ChannelSpec:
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


def parse_channel_spec(spec: str) -> ChannelSpec:
    """Parse ``spec``; ``ValueError`` naming the problem and the accepted forms."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"CAN channel spec must be a non-empty string ({SPEC_HELP}), got {spec!r}")
    kind, sep, rest = spec.strip().partition(":")
    if kind == "udp_multicast":
        return _parse_multicast(spec, rest)
    if kind == "socketcan":
        if not _IFACE_NAME.match(rest):
            raise ValueError(f"CAN channel spec {spec!r}: expected socketcan:IFACE, e.g. socketcan:can0")
        return ChannelSpec("socketcan", rest)
    if kind == "virtual":
        if not _VIRTUAL_NAME.match(rest):
            raise ValueError(f"CAN channel spec {spec!r}: expected virtual:NAME")
        return ChannelSpec("virtual", rest)
    if kind in python_can_interfaces():
        if not sep or not _CHANNEL_NAME.match(rest):
            raise ValueError(f"CAN channel spec {spec!r}: expected {kind}:CHANNEL (the interface's channel "
                             f"name, no spaces), e.g. pcan:PCAN_USBBUS1 or kvaser:0")
        return ChannelSpec(kind, rest)
    raise ValueError(f"unknown CAN channel spec {spec!r}; expected {SPEC_HELP}")


def check_bus_options(spec: ChannelSpec, bitrate: int | None = None,
                      options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The keyword arguments for ``can.Bus`` beyond interface and channel; ``ValueError`` naming the key."""
    kwargs: dict[str, Any] = {}
    if bitrate is not None:
        if isinstance(bitrate, bool) or not isinstance(bitrate, int) or not 10_000 <= bitrate <= 1_000_000:
            raise ValueError(f"CAN bitrate: expected an integer 10000..1000000 bit/s, got {bitrate!r}")
        if spec.is_virtual:
            raise ValueError(f"CAN bitrate: {spec.interface} is not a physical bus and has no bitrate")
        kwargs["bitrate"] = bitrate
    for key, value in dict(options or {}).items():
        if not isinstance(key, str) or not _OPTION_NAME.match(key):
            raise ValueError(f"CAN bus option {key!r}: expected a python-can keyword (lower_case)")
        if key in RESERVED_OPTIONS:
            raise ValueError(f"CAN bus option {key!r} cannot be set (the channel spec, classic CAN and "
                             f"the multicast hop limit 0 fix it)")
        if key == "bitrate":
            raise ValueError("CAN bus option 'bitrate': give it as crane.bitrate")
        if spec.is_virtual and key != "context":
            raise ValueError(f"CAN bus option {key!r}: {spec.interface} buses take no options")
        if not isinstance(value, (str, int, float, bool)) or (isinstance(value, float) and not math.isfinite(value)):
            raise ValueError(f"CAN bus option {key!r}: expected a string, number or boolean, got {value!r}")
        kwargs[key] = value
    return kwargs


def _unavailable(spec: ChannelSpec, exc: BaseException) -> CanInterfaceUnavailable:
    needs = DRIVER_HINTS.get(spec.interface, f"the {spec.interface} driver (see python-can's interface docs)")
    return CanInterfaceUnavailable(f"CAN interface {spec} cannot be opened: it needs {needs} "
                                   f"(python-can: {type(exc).__name__}: {exc})")


def open_bus(channel_spec: str = DEFAULT_CHANNEL_SPEC, *, receive_own_messages: bool = False,
             bitrate: int | None = None, options: Mapping[str, Any] | None = None):
    """Open the python-can bus of ``channel_spec`` (classic CAN).

    ``receive_own_messages`` is passed to socketcan and virtual buses; a udp_multicast bus echoes
    its own frames regardless (python-can cannot turn that off), so filter by arbitration id.
    ``bitrate`` and ``options`` (hardware interfaces) go to ``can.Bus``.  Raises ``ValueError`` for a
    bad spec or option; :class:`CanInterfaceUnavailable` (an ``OSError``) when the interface's driver
    or device is absent.
    """
    import can

    spec = parse_channel_spec(channel_spec)
    kwargs = check_bus_options(spec, bitrate, options)
    if spec.interface == "udp_multicast":
        kwargs.update(port=spec.port, hop_limit=MULTICAST_HOP_LIMIT, fd=False)
    elif spec.interface in ("socketcan", "virtual"):
        kwargs.update(receive_own_messages=receive_own_messages)
        if spec.interface == "socketcan":
            kwargs["fd"] = False
    try:
        return can.Bus(interface=spec.interface, channel=spec.python_can_channel, **kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"CAN interface {spec}: python-can refused the bus options "
                         f"{sorted(kwargs)}: {exc}") from exc
    except Exception as exc:          # CanInterfaceNotImplementedError, CanInitializationError, OSError, NameError
        raise _unavailable(spec, exc) from exc
