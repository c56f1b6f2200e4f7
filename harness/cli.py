"""The ``rcbench`` command line.

Each sub-command lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
this file only wires them together, importing a module when its sub-command is used (so ``rcbench
design`` does not load Zenoh, and a broken optional part cannot break the others).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

#: sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "design": ("rcbench.harness.design_cmd", "admittance design maths: the paper's examples or any parameter set"),
    "simulate": ("rcbench.harness.simulate", "offline simulation of the paper (section IV-A) and the experiment"),
    "emulate": ("rcbench.emulators.launcher", "start the iiwa, crane PLC and plant emulators"),
    "fault": ("rcbench.emulators.fault_cmd", "set fault injection on a running emulator over Zenoh"),
    "trials": ("rcbench.harness.trials", "run the acceptance trial suite (emulators or real hardware)"),
    "analyze": ("rcbench.harness.analyze_cmd", "metrics, figures and verdicts from MCAP recordings"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rcbench", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module_name)
        # Only the module of the sub-command being run is imported (argparse needs its arguments).
        if name in argv:
            importlib.import_module(module_name).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:
        # Configuration and argument errors (a bad value, a missing file, an output path that is a
        # file, a port in use): one clear line, no traceback.
        print(f"rcbench {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
