"""Kernel receive timestamps for UDP sockets (Linux SO_TIMESTAMPNS), on the host's monotonic clock.

A user-space ``time.monotonic_ns()`` after ``recvfrom`` also measures how late the reader got round to
the socket (a 1 ms emulator tick, a 4 ms control loop); the kernel's stamp is when the datagram
arrived, which is what one-way latency and inter-arrival jitter are about.  The kernel stamps with
CLOCK_REALTIME; :func:`realtime_to_monotonic_ns` maps it onto CLOCK_MONOTONIC (the clock every rcbench
process stamps with) using an offset sampled at the call.
"""

from __future__ import annotations

import socket
import struct
import sys
import time

SO_TIMESTAMPNS = 35                 # Linux <asm-generic/socket.h>; SCM_TIMESTAMPNS has the same value
_TIMESPEC = struct.Struct("@qq")    # struct timespec {time_t tv_sec; long tv_nsec;} on 64-bit Linux
_CMSG_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def enable_kernel_timestamps(sock: socket.socket) -> bool:
    """Ask the kernel to stamp every received datagram; False where the platform cannot."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        return True
    except OSError:
        return False


def realtime_offset_ns(samples: int = 3) -> int:
    """CLOCK_REALTIME - CLOCK_MONOTONIC now (sample it once per drain of a socket or bus): the realtime
    read against the midpoint of the two monotonic reads around it, the tightest of ``samples`` -- a
    preemption between two reads (a millisecond on a loaded machine) would otherwise shift every stamp
    mapped with it by as much, and two datagrams that arrived microseconds apart could swap their order."""
    best_width = best_offset = None
    for _ in range(samples):
        before = time.monotonic_ns()
        real = time.time_ns()
        after = time.monotonic_ns()
        if best_width is None or after - before < best_width:
            best_width, best_offset = after - before, real - (before + after) // 2
    return best_offset


def realtime_to_monotonic_ns(realtime_ns: int, now_monotonic_ns: int | None = None, offset_ns: int | None = None,
                             fallback_ns: int | None = None) -> int:
    """A CLOCK_REALTIME stamp (a kernel's, a CAN driver's) as CLOCK_MONOTONIC, with ``offset_ns`` from
    :func:`realtime_offset_ns` (sampled now if not given).  A result not within the second before
    ``now_monotonic_ns`` (a clock step, a bus that stamps nothing) is ``fallback_ns`` (default: now)."""
    now_mono = time.monotonic_ns() if now_monotonic_ns is None else now_monotonic_ns
    stamp = realtime_ns - (realtime_offset_ns() if offset_ns is None else offset_ns)
    if not 0 <= now_mono - stamp < 1_000_000_000:
        return now_mono if fallback_ns is None else fallback_ns
    return stamp


def recvfrom_stamped(sock: socket.socket, bufsize: int = 2048) -> tuple[bytes, tuple[str, int], int]:
    """``recvfrom`` plus the arrival time (monotonic ns): the kernel's stamp if enabled, else now.

    Raises what ``recvfrom`` raises (``BlockingIOError`` on an empty non-blocking socket).
    """
    data, ancdata, _flags, source = sock.recvmsg(bufsize, _CMSG_SPACE)
    now = time.monotonic_ns()
    for level, kind, payload in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(payload)
            return data, source, realtime_to_monotonic_ns(sec * 1_000_000_000 + nsec, now)
    return data, source, now
