"""The plant emulator of earlier versions is now the world (:mod:`rcbench.emulators.world`): the payload,
the arm's motion and the crane's drives in one loop.  This module keeps ``python -m
rcbench.emulators.plant`` and ``rcbench emulate plant`` working, and the names importers used."""

from __future__ import annotations

from rcbench.emulators.world import (  # noqa: F401  (re-exported)
    DEFAULT_CONFIG_PATH, PlantConfig, PlantEmulator, PlantEmulatorSettings, WorldEmulator, add_arguments,
    build_from_args, config_from_args,
)
from rcbench.emulators.world import main as _world_main


def main(argv: list[str] | None = None) -> int:
    return _world_main(argv, prog="python -m rcbench.emulators.plant")


if __name__ == "__main__":
    raise SystemExit(main())
