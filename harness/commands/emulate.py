"""``rcbench emulate``: the emulators' launcher (:mod:`rcbench.emulators.launcher`), plus what only the
harness has -- its recorder, to keep what the emulators say in an MCAP file (``--record FILE``) and to
serve it to the Foxglove app while they run (``--live [PORT]``): the same channels, schemas, decoded
topics and 3D scene as ``rcbench trials --live``, from the recorder's writer process.

With neither flag it is the launcher alone (the emulators never import the harness).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from pathlib import Path
from typing import Iterator

from rcbench.emulators import launcher
from rcbench.protocols.backplane import BackplaneConfig

DEFAULT_LIVE_PORT = 8765


def add_arguments(parser: argparse.ArgumentParser) -> None:
    launcher.add_arguments(parser)
    parser.add_argument("--live", type=int, nargs="?", const=DEFAULT_LIVE_PORT, default=None, metavar="PORT",
                        help="serve every emulator channel (and the 3D scene) to the Foxglove app on "
                             f"ws://127.0.0.1:PORT ({DEFAULT_LIVE_PORT}) while they run; give it after the "
                             "emulators' names (`emulate all --live`), or with its port")
    parser.add_argument("--record", type=Path, default=None, metavar="FILE",
                        help="record every emulator channel into this MCAP file (with --live and no --record: "
                             "a new temporary folder's emulate.mcap)")


def run(args: argparse.Namespace) -> int:
    if args.live is None and args.record is None:
        return launcher.run(args)
    if args.live is not None and not 0 <= args.live <= 65535:
        raise ValueError(f"--live: a TCP port 0..65535, got {args.live}")
    path = args.record or Path(tempfile.mkdtemp(prefix="rcbench-emulate-")) / "emulate.mcap"
    from rcbench.harness.commands.export import check_output_file

    check_output_file("--record", path)

    @contextlib.contextmanager
    def recording(backplane: BackplaneConfig) -> Iterator[None]:
        from rcbench.harness.recording.recorder import Recorder, default_attachments, default_metadata

        recorder = Recorder(path, backplane, default_metadata({"bench": {"target": "emulators",
                                                                           "bench": backplane.bench}}),
                            default_attachments(None), live_port=args.live)
        recorder.start()
        print(f"recording {path}" + (f"; live: open {recorder.live_url} in the Foxglove app "
                                     "(Open connection -> Foxglove WebSocket)" if recorder.live_url else ""),
              flush=True)
        try:
            yield
        finally:
            stats = recorder.close()
            print(f"recorded {path}: {stats.messages_written} messages", flush=True)

    return launcher.run(args, recording)
