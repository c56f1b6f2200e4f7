"""Where a run or a report comes from: the rcbench version and the git revision of its source tree.

Imports nothing heavy (``rcbench --version`` and the recorder's metadata both use it)."""

from __future__ import annotations

import argparse
import hashlib
import subprocess
from pathlib import Path

#: The repository root of this source tree (this file is harness/recording/provenance.py).
SOURCE_ROOT = Path(__file__).resolve().parents[2]
UNKNOWN = "unknown"


def rcbench_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("rcbench")
    except metadata.PackageNotFoundError:
        from rcbench import __version__

        return __version__


def _git(root: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_revision(root: Path = SOURCE_ROOT) -> tuple[str, str]:
    """(full revision, dirty "true"/"false") of ``root`` — ("unknown", "unknown") unless ``root`` is the top
    of a git work tree (an installed copy inside some other repository is not that repository's code)."""
    top = _git(root, "rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != root.resolve():
        return UNKNOWN, UNKNOWN
    rev = _git(root, "rev-parse", "HEAD") or UNKNOWN
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return rev, UNKNOWN if status is None else ("true" if status else "false")


def version_string(root: Path = SOURCE_ROOT) -> str:
    """``rcbench X.Y.Z (git <rev>)``: 12 hex digits, ``-dirty`` for uncommitted changes, or ``unknown``."""
    rev, dirty = git_revision(root)
    short = rev[:12] if rev != UNKNOWN else rev
    return f"rcbench {rcbench_version()} (git {short}{'-dirty' if dirty == 'true' else ''})"


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class VersionAction(argparse.Action):
    """``--version``: print :func:`version_string` and exit (git is asked only when the option is given)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_string())
        parser.exit()
