"""Fault injection shared by the emulators (design.md §2.6).

Faults are set at start (command-line flags / TOML) and live over Zenoh (a JSON object with any
subset of the fields of :class:`FaultSettings` put on ``rcbench/<bench>/<emulator>/fault``).

* Wire faults (``loss_pct``, ``delay_s``, ``jitter_s``, ``duplicate_pct``) act on every datagram or
  frame the emulator sends *and* on every one it receives, each direction drawn independently, the way
  a lossy link would.  :class:`WireFaults` turns one packet into zero, one or two deliveries at
  future instants; the emulator's loop releases them when due.
* Sensor faults (``force_noise_N``, ``force_bias_N``, ``force_spike_N`` at ``force_spike_rate_hz``)
  corrupt the measured force (the iiwa's wrench estimate).
* ``estop``: the crane PLC reports an e-stop and ramps to zero (a status bit, not a safety function).
* ``local``: the crane PLC's Remote/Local switch turned to Local: it ignores the CAN commands (judged
  and counted only), reports Remote = 0 and stops a moving crane; back to Remote needs a new Enable edge.
* ``freeze``: the process stays alive (liveliness token kept) but stops sending and integrating,
  like a hung controller.
"""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass, fields, replace
from typing import Any, Generic, Iterator, TypeVar

from rcbench.validate import is_finite

T = TypeVar("T")


@dataclass(frozen=True)
class FaultSettings:
    loss_pct: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate_pct: float = 0.0
    force_noise_N: float = 0.0
    force_bias_N: float = 0.0
    force_spike_N: float = 0.0
    force_spike_rate_hz: float = 0.0
    estop: bool = False
    local: bool = False
    freeze: bool = False

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(value, bool):
                    raise ValueError(f"fault {f.name}: expected true/false, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not is_finite(value):
                raise ValueError(f"fault {f.name}: expected a finite number, got {value!r}")
            if value < 0 and f.name != "force_bias_N":
                raise ValueError(f"fault {f.name}: must be >= 0, got {value}")
        for name in ("loss_pct", "duplicate_pct"):
            if getattr(self, name) > 100:
                raise ValueError(f"fault {name}: a percentage <= 100, got {getattr(self, name)}")

    def updated(self, changes: dict[str, Any]) -> "FaultSettings":
        """A copy with ``changes`` applied; unknown keys are an error naming the key."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ValueError(f"unknown fault setting(s) {unknown}; known: {sorted(known)}")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def active(self) -> dict[str, Any]:
        default = FaultSettings()
        return {k: v for k, v in self.as_dict().items() if v != getattr(default, k)}


class WireFaults(Generic[T]):
    """Loss, delay, jitter and duplication for one direction of one wire.

    ``submit(now_ns, item)`` queues the item's deliveries; ``due(now_ns)`` yields what is due, in
    order.  Delay and jitter keep per-packet order only statistically, as a real network does -- unless
    ``in_order``: a CAN bus serialises its frames, so a delayed frame holds back the ones sent after it
    (no frame is ever delivered before one sent earlier).
    """

    def __init__(self, rng: random.Random, in_order: bool = False) -> None:
        self._rng = rng
        self._in_order = in_order
        self._last_due_ns = 0
        self._queue: list[tuple[int, int, T]] = []
        self._seq = 0
        self.dropped = 0
        self.duplicated = 0

    def submit(self, now_ns: int, item: T, faults: FaultSettings) -> None:
        if faults.loss_pct and self._rng.random() * 100.0 < faults.loss_pct:
            self.dropped += 1
            return
        copies = 1
        if faults.duplicate_pct and self._rng.random() * 100.0 < faults.duplicate_pct:
            copies = 2
            self.duplicated += 1
        for _ in range(copies):
            delay_s = faults.delay_s
            if faults.jitter_s:
                delay_s += self._rng.uniform(0.0, faults.jitter_s)
            due_ns = now_ns + int(delay_s * 1e9)
            if self._in_order:
                due_ns = self._last_due_ns = max(due_ns, self._last_due_ns)
            self._seq += 1
            heapq.heappush(self._queue, (due_ns, self._seq, item))

    def due(self, now_ns: int) -> Iterator[T]:
        for _, item in self.due_with_time(now_ns):
            yield item

    def due_with_time(self, now_ns: int) -> Iterator[tuple[int, T]]:
        """(delivery time, item) of what is due: the submit time plus any injected delay."""
        while self._queue and self._queue[0][0] <= now_ns:
            due_ns, _, item = heapq.heappop(self._queue)
            yield due_ns, item

    def next_due_ns(self) -> int | None:
        """When the earliest queued item is due (None: nothing queued): a deadline for event loops."""
        return self._queue[0][0] if self._queue else None

    def clear(self) -> None:
        self._queue.clear()

    def __len__(self) -> int:
        return len(self._queue)


class ForceFaults:
    """Noise, bias and spikes on a measured force (N)."""

    def __init__(self, rng: random.Random) -> None:
        self._rng = rng
        self.spikes = 0

    def corrupt(self, force_N: float, dt_s: float, faults: FaultSettings) -> float:
        out = force_N + faults.force_bias_N
        if faults.force_noise_N:
            out += self._rng.gauss(0.0, faults.force_noise_N)
        if faults.force_spike_N and faults.force_spike_rate_hz:
            if self._rng.random() < faults.force_spike_rate_hz * dt_s:
                self.spikes += 1
                out += faults.force_spike_N * self._rng.choice((-1.0, 1.0))
        return out


# --- command-line flags shared by every emulator ---------------------------------------------------

#: flag -> FaultSettings field (flags use lower-case unit suffixes, the dataclass the SI spelling)
_FAULT_FLAGS: dict[str, str] = {
    "--loss-pct": "loss_pct",
    "--delay-s": "delay_s",
    "--jitter-s": "jitter_s",
    "--duplicate-pct": "duplicate_pct",
    "--force-noise-n": "force_noise_N",
    "--force-bias-n": "force_bias_N",
    "--force-spike-n": "force_spike_N",
    "--force-spike-rate-hz": "force_spike_rate_hz",
}


def add_fault_arguments(parser) -> None:
    """Add the fault-injection flags (an argparse group "fault injection") to ``parser``.

    Every flag defaults to ``None`` ("not given"), so :func:`faults_from_args` can layer the flags
    over settings from a TOML file without resetting what the file set.
    """
    group = parser.add_argument_group("fault injection (also settable live with `rcbench fault`)")
    helps = {
        "loss_pct": "drop this %% of datagrams/frames, each direction",
        "delay_s": "delay every datagram/frame by this many seconds",
        "jitter_s": "add a uniform random delay in [0, JITTER] s",
        "duplicate_pct": "duplicate this %% of datagrams/frames",
        "force_noise_N": "Gaussian noise std (N) on the measured force",
        "force_bias_N": "constant bias (N) on the measured force",
        "force_spike_N": "amplitude (N) of random force spikes",
        "force_spike_rate_hz": "mean rate (1/s) of force spikes",
    }
    for flag, name in _FAULT_FLAGS.items():
        group.add_argument(flag, dest=f"fault_{name}", type=float, default=None, metavar="X", help=helps[name])
    group.add_argument("--estop", dest="fault_estop", action="store_const", const=True, default=None,
                       help="start with the e-stop status bit set (crane)")
    group.add_argument("--local", dest="fault_local", action="store_const", const=True, default=None,
                       help="start with the PLC's Remote/Local switch in Local: CAN commands ignored (crane)")
    group.add_argument("--freeze", dest="fault_freeze", action="store_const", const=True, default=None,
                       help="start frozen: alive but neither sending nor integrating")


def faults_from_args(args, base: FaultSettings | None = None) -> FaultSettings:
    """``base`` (default: no faults) with every fault flag that was given on the command line applied.

    Raises ``ValueError`` naming the setting when a value is invalid (e.g. ``--loss-pct 120``).
    """
    changes: dict[str, Any] = {}
    for name in [*_FAULT_FLAGS.values(), "estop", "local", "freeze"]:
        value = getattr(args, f"fault_{name}", None)
        if value is not None:
            changes[name] = value
    return (base or FaultSettings()).updated(changes)
