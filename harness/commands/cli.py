"""The ``rcbench`` command line.

Each sub-command lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
this file only wires them together, importing a module when its sub-command is used (so ``rcbench
design`` does not load Zenoh, and a broken optional part cannot break the others).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from rcbench.harness.recording.provenance import VersionAction

#: sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "design": ("rcbench.harness.commands.design", "admittance design maths: the paper's examples or any parameter set"),
    "simulate": ("rcbench.harness.commands.simulate", "offline simulation of the paper (section IV-A) and the experiment"),
    "emulate": ("rcbench.harness.commands.emulate", "start the iiwa, crane PLC and world emulators (--live: to Foxglove)"),
    "fault": ("rcbench.emulators.fault_cmd", "set fault injection on a running emulator over Zenoh"),
    "trials": ("rcbench.harness.commands.trials", "run the acceptance trial suite (emulators or real hardware)"),
    "analyze": ("rcbench.harness.commands.analyze", "metrics, figures and verdicts from MCAP recordings"),
    "export": ("rcbench.harness.commands.export", "a recording to CSV, Parquet or a CAN log (candump .log, .asc, .blf)"),
}


def _common_options(default) -> argparse.ArgumentParser:
    """The options every sub-command takes too, before or after its name (``rcbench -v design`` and
    ``rcbench design -v``).  A sub-command's copy defaults to SUPPRESS, so that leaving the option out
    after the sub-command does not overwrite what was given before it."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=default, help="log debug output")
    return common


DESCRIPTION = ("rcbench: the robot-crane collaboration bench (KUKA iiwa + crane PLC). Design and simulate the "
               "paper's admittance scheme, run its acceptance trials against emulators or real hardware, and "
               "judge the recordings.")
EPILOG = ("Start with `rcbench trials` (the acceptance suite against the emulators, results in runs/<time>/); "
          "`rcbench COMMAND --help` for each command; the README's usage table for more.")


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rcbench", description=DESCRIPTION, epilog=EPILOG,
                                     parents=[_common_options(False)])
    parser.add_argument("--version", action=VersionAction, help="print 'rcbench X.Y.Z (git <rev>)' and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           parents=[_common_options(argparse.SUPPRESS)])
        p.set_defaults(_module=module_name)
        # Only the module of the sub-command being run is imported (argparse needs its arguments).
        if name in argv:
            importlib.import_module(module_name).add_arguments(p)
    return parser


def parse(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """``parser.parse_args(argv)``, but a sub-command's options may stand between its positional
    arguments (``rcbench fault crane --timeout-s 5 estop=true``, ``rcbench analyze A.mcap --no-report
    B.mcap``): what the first pass leaves is parsed again by the sub-command's parser, intermixed."""
    args, extras = parser.parse_known_args(argv)
    command = getattr(args, "command", None)
    if not extras or command is None:
        return parser.parse_args(argv)          # no leftovers, or no sub-command: argparse's own errors
    at = argv.index(command)
    if any(x in argv[:at] for x in extras):     # unknown before the sub-command: argparse's own error
        return parser.parse_args(argv)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    # what was given before the sub-command (-v); the sub-command's own values are parsed afresh
    top = argparse.Namespace(**{a.dest: getattr(args, a.dest) for a in parser._actions
                                if a is not sub and hasattr(args, a.dest)}, command=command)
    try:
        return sub.choices[command].parse_intermixed_args(argv[at + 1:], namespace=top)
    except TypeError:                           # a parser that cannot be intermixed: argparse's error
        return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parse(parser, argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    for chatty in ("matplotlib", "PIL", "asyncio"):     # -v is for rcbench's own debug output
        logging.getLogger(chatty).setLevel(logging.WARNING)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    module = importlib.import_module(args._module)
    try:
        code = int(module.run(args) or 0)
        sys.stdout.flush()          # a closed pipe shows here, not in the interpreter's exit
        return code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`rcbench design --json | head`): not an error of ours; stop quietly, and
        # keep Python from complaining again when it flushes stdout at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141          # 128 + SIGPIPE, what a shell reports for a command killed by it
    except (ValueError, OSError) as exc:
        # Configuration and argument errors (a bad value, a missing file, an output path that is a
        # file, a port in use): one clear line, no traceback.
        print(f"rcbench {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
