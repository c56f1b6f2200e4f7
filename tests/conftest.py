"""The tests follow the package's rooms: ``controllers/``, ``protocols/``, ``emulators/``, ``live/``,
``recording/`` and ``verdict/`` hold the tests of those folders (``live``, ``recording`` and ``verdict``
are the harness's rooms); the whole-bench tests stay here (the trials end to end, the fault suite, the
command line as a new user meets it, the benchmark tools).  ``data/`` holds their shared inputs.

Fixtures every test module may use: processes started for a test and the things it opens are stopped and
closed when it ends, also when it fails.

- ``spawn(*argv)``: ``python -m argv...`` as a subprocess (stdout discarded, stderr kept); every one is
  stopped at the end (:func:`rcbench.emulators.launcher.stop_processes`: SIGTERM, one deadline, SIGKILL).
- ``closing(thing)``: registers a socket, a session, a bus or any object with ``close()`` (a python-can
  bus is shut down), closed in reverse order at the end; returns ``thing``.

The helper modules beside this file (``samples``, ``attempts``, ``crane_reference``, ``crane_bench``, ``foxglove_ws``) are
imported by name: pytest puts this folder on ``sys.path``.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from rcbench.emulators.launcher import stop_processes


@pytest.fixture
def spawn():
    procs: list[subprocess.Popen] = []

    def start(*argv: str) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-m", *argv], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)
        procs.append(proc)
        return proc

    yield start
    stop_processes(procs)


@pytest.fixture
def closing():
    import can

    things: list = []

    def register(thing):
        things.append(thing)
        return thing

    yield register
    errors = []
    for thing in reversed(things):
        try:
            thing.shutdown() if isinstance(thing, can.BusABC) else thing.close()
        except Exception as exc:            # the rest are closed all the same
            errors.append(exc)
    if errors:
        raise errors[0]
