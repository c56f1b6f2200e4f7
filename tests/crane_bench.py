"""The crane PLC emulator on a synthetic clock, in process: a fake bus, fake publishers and 1 ms ticks.

Shared by the emulator's own tests (tests/emulators/test_crane_emulator.py) and the harness's side of the
PLC state machine (tests/live/test_crane_handshake.py).
"""

from __future__ import annotations

import struct
import time
from collections import deque
from dataclasses import replace

import can

from crane_reference import ref_crc8

from rcbench.emulators.crane import AxisDrive, CraneConfig, CraneEmulator
from rcbench.protocols import crane as proto
from rcbench.protocols.backplane import WIRE_EVENT, BackplaneConfig
from rcbench.protocols.crane import CraneState


def command_bytes(trolley: int = 0, bridge: int = 0, hoist: int = 0, enable: bool = True, counter: int = 0,
                  corrupt_crc: bool = False, run: bool | None = None, reset: bool = False) -> bytes:
    """A CraneCommand payload built from the DBC layout by hand (not through the codec).  ``run``
    defaults to ``enable`` (a controller in control holds both)."""
    run = enable if run is None else run
    body = struct.pack("<hhh", bridge, trolley, hoist) + bytes([(counter & 0xF) << 4 | int(reset) << 2
                                                               | int(run) << 1 | int(enable)])
    crc = ref_crc8(body) ^ (0x01 if corrupt_crc else 0)
    return body + bytes([crc])



class FakeBus:
    def __init__(self) -> None:
        self.inbox: deque = deque()
        self.sent: list[can.Message] = []

    def recv(self, timeout=None):
        return self.inbox.popleft() if self.inbox else None

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def shutdown(self):
        pass


class Recorder:
    def __init__(self) -> None:
        self.samples: list[bytes] = []

    def put(self, payload) -> None:
        self.samples.append(bytes(payload))

    def add(self, _now_ns: int, payload) -> None:       # the SampleBatch interface, unbatched
        self.samples.append(bytes(payload))

    def undeclare(self) -> None:
        pass


class Bench:
    """An emulator with fake bus and publishers, ticked on a synthetic clock (1 ms ticks).

    The clock starts an hour ahead of CLOCK_MONOTONIC so the emulator's max(tick time, now) is the tick
    time; frames carry timestamp 0, so the emulator stamps them with the tick time."""

    def __init__(self, **config_changes) -> None:
        config = replace(CraneConfig(channel="virtual:crane-test-unit"), **config_changes)
        self.bus = FakeBus()
        self.emu = CraneEmulator(BackplaneConfig(bench="crane-test-unit", base_port=17190), config, bus=self.bus,
                                 local_drives=True)
        self.rx, self.tx, self.truth, self.position = Recorder(), Recorder(), Recorder(), Recorder()
        self.emu._pub_rx, self.emu._pub_tx, self.emu._pub_truth, self.emu._pub_position = \
            self.rx, self.tx, self.truth, self.position
        self.now_ns = time.monotonic_ns() + 3600 * 10**9
        self.counter = 0

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.emu.tick(self.now_ns)
            self.now_ns += 1_000_000

    def frame(self, data: bytes, can_id: int = proto.COMMAND_ID, **kw) -> None:
        self.bus.inbox.append(can.Message(arbitration_id=can_id, data=data, timestamp=0.0,
                                          is_extended_id=kw.pop("is_extended_id", False), **kw))

    def command(self, trolley: int = 0, enable: bool = True, **kw) -> None:
        self.frame(command_bytes(trolley=trolley, enable=enable, counter=self.counter, **kw))
        self.counter = (self.counter + 1) % 16

    def run(self, seconds: float, trolley: int = 0, enable: bool = True, **kw) -> None:
        """Command every 10 ms for ``seconds`` (``run``, ``reset``, ``hoist``, ... as command_bytes)."""
        for _ in range(round(seconds / 0.01)):
            self.command(trolley, enable, **kw)
            self.tick(10)

    def start(self) -> None:
        """The start-up handshake: Enable with zero reference, then Run with zero reference."""
        self.run(0.02, enable=False)
        self.run(0.02, run=False)
        assert self.emu.state == CraneState.ENABLED
        self.run(0.02)
        assert self.emu.state == CraneState.REMOTE_ACTIVE

    def fault_reset(self) -> None:
        """A FaultReset pulse with Enable high, Run low and zero reference."""
        self.run(0.02, run=False, reset=True)
        self.run(0.02, run=False)

    def statuses(self) -> list[proto.CraneStatus]:
        return [proto.decode_status(bytes(m.data)) for m in self.bus.sent if m.arbitration_id == proto.STATUS_ID]

    @property
    def trolley(self) -> AxisDrive:
        return self.emu.drives["trolley"]

    def verdicts(self) -> list[int]:
        return [WIRE_EVENT.unpack(s)[4] for s in self.rx.samples]


def booted(**config_changes) -> Bench:
    bench = Bench(**config_changes)
    bench.tick(201)
    assert bench.emu.state == CraneState.READY
    return bench


def running(**config_changes) -> Bench:
    bench = booted(**config_changes)
    bench.start()
    return bench
