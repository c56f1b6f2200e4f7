"""``rcbench fault EMULATOR key=value ...``: change fault injection on a running emulator, live.

Examples: ``rcbench fault iiwa loss_pct=5 delay_s=0.01``, ``rcbench fault crane estop=true``,
``rcbench fault plant freeze=true``, ``rcbench fault iiwa --clear``.

The settings are validated here (``FaultSettings().updated``: unknown keys and bad values are a clear
error, nothing is sent), then put as one JSON object on ``rcbench/<bench>/<emulator>/fault``.  The
command first checks that the emulator's liveliness token is there, reads its status JSON, and afterwards
waits for a status whose active faults are the old ones with the change applied (or a "rejected fault
update" event, or the status's rejection count going up), so a zero exit status means the emulator has
applied the change.  The update is partial: settings not named keep their value.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import fields
from typing import Any

from rcbench.emulators.base import process_main
from rcbench.emulators.faults import FaultSettings
from rcbench.protocols.backplane import (
    DEFAULT_BASE_PORT, DEFAULT_BENCH, EMULATOR_ALIASES as ALIASES, EMULATOR_NAMES, BackplaneConfig, open_session,
)

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


def parse_assignments(assignments: list[str]) -> dict[str, Any]:
    """``["loss_pct=5", "estop=true"]`` -> ``{"loss_pct": 5.0, "estop": True}``, validated.

    Raises ValueError naming the offending item (syntax, unknown key, bad value).
    """
    types = {f.name: f.type for f in fields(FaultSettings)}
    changes: dict[str, Any] = {}
    for item in assignments:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key or not text:
            raise ValueError(f"expected key=value, got {item!r}")
        if key not in types:
            raise ValueError(f"unknown fault setting {key!r}; known: {sorted(types)}")
        if types[key] in ("bool", bool):
            if text.lower() in _TRUE:
                changes[key] = True
            elif text.lower() in _FALSE:
                changes[key] = False
            else:
                raise ValueError(f"fault {key}: expected true/false, got {text!r}")
        else:
            try:
                changes[key] = float(text)
            except ValueError:
                raise ValueError(f"fault {key}: expected a number, got {text!r}") from None
    FaultSettings().updated(changes)    # range checks (e.g. loss_pct <= 100), naming the setting
    return changes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("emulator", choices=[*EMULATOR_NAMES, *ALIASES], metavar="EMULATOR",
                        help=f"which emulator: {', '.join(EMULATOR_NAMES)} (or "
                             + ", ".join(f"{a} = {n}" for a, n in ALIASES.items()) + ")")
    parser.add_argument("settings", nargs="*", metavar="KEY=VALUE",
                        help=f"fault settings: {', '.join(f.name for f in fields(FaultSettings))}")
    parser.add_argument("--clear", action="store_true", help="reset every fault setting to its default first")
    parser.add_argument("--bench", default=DEFAULT_BENCH, help="bench name (Zenoh key prefix)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, help="backplane base port")
    parser.add_argument("--router", default=None, help="zenohd endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--timeout-s", type=float, default=3.0,
                        help="how long to wait for the emulator and its confirmation")


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        raise ValueError(f"--timeout-s: a finite number > 0 s, got {args.timeout_s}")
    args.emulator = ALIASES.get(args.emulator, args.emulator)
    changes = FaultSettings().as_dict() if args.clear else {}
    changes.update(parse_assignments(args.settings))
    if not changes:
        raise ValueError("nothing to set: give KEY=VALUE settings or --clear")
    backplane = BackplaneConfig(bench=args.bench, base_port=args.base_port, router=args.router)
    keys = backplane.keys
    import zenoh

    session = open_session(backplane, None)
    try:
        if not _is_alive(session, keys.alive(args.emulator), args.timeout_s):
            print(f"rcbench fault: error: emulator {args.emulator!r} is not alive on bench "
                  f"{backplane.bench!r} (base port {backplane.base_port})", file=sys.stderr)
            return 1
        events = session.declare_subscriber(keys.events(args.emulator), zenoh.handlers.FifoChannel(256))
        statuses = session.declare_subscriber(keys.status(args.emulator), zenoh.handlers.FifoChannel(64))
        # the emulator's status before the change: what its faults will be once it applied ours, and
        # its count of rejected updates (its status repeats, so it confirms even where the one-off event
        # was missed by a subscription that had not yet reached the emulator)
        before = _next_status(statuses, time.monotonic() + args.timeout_s)
        if before is None:
            print(f"rcbench fault: error: emulator {args.emulator!r} published no status within "
                  f"{args.timeout_s:g} s", file=sys.stderr)
            return 1
        expected = FaultSettings().updated(before.get("faults", {})).updated(changes).active
        session.put(keys.fault(args.emulator), json.dumps(changes))
        deadline = time.monotonic() + args.timeout_s
        while time.monotonic() < deadline:
            while (sample := events.try_recv()) is not None:
                message = str(_json(sample).get("message", ""))
                if message.startswith("rejected fault update"):
                    print(f"rcbench fault: error: {args.emulator} {message}", file=sys.stderr)
                    return 1
            status = _next_status(statuses, min(deadline, time.monotonic() + 0.02))
            if status is None:
                continue
            if status.get("rejected_fault_updates", 0) > before.get("rejected_fault_updates", 0):
                print(f"rcbench fault: error: {args.emulator} rejected the fault update", file=sys.stderr)
                return 1
            if status.get("faults") == expected:
                print(f"{args.emulator}: active faults {json.dumps(expected)}")
                return 0
        print(f"rcbench fault: error: sent, but {args.emulator} did not confirm within {args.timeout_s:g} s",
              file=sys.stderr)
        return 1
    finally:
        session.close()


def _json(sample) -> dict:
    try:
        body = json.loads(bytes(sample.payload.to_bytes()))
    except ValueError:
        return {}
    return body if isinstance(body, dict) else {}


def _next_status(subscriber, deadline: float) -> dict | None:
    """The next status JSON the emulator publishes before ``deadline`` (monotonic s), or None."""
    while True:
        sample = subscriber.try_recv()
        if sample is not None:
            return _json(sample)
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.01)


def _is_alive(session, key: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while True:
        for reply in session.liveliness().get(key, timeout=min(1.0, timeout_s)):
            if reply.ok is not None:
                return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rcbench fault", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return process_main(argv, parser, run, "rcbench fault", errors=(ValueError,), logs=False)


if __name__ == "__main__":
    raise SystemExit(main())
