"""The plant emulator: the payload between robot and crane (SPEC 5), as its own process.

Every tick (1 kHz by default) it takes the latest end-effector position (from the iiwa emulator) and
trolley position (from the crane emulator) off the backplane, integrates
:class:`rcbench.controllers.plant.DynamicPendulum` up to now, and publishes the true contact force
(``Keys.contact_force``, :data:`CONTACT_FORCE`: the force the robot applies to the payload, +x when
it pushes +x) and the payload truth (``Keys.plant_truth``, :data:`PLANT_TRUTH`).

* Inputs are read through ``RingChannel(1)`` handlers polled with ``try_recv()`` in the tick — no
  Python callback per sample.  Between samples each input is extrapolated with the velocity of its
  last two samples (their publishers' ``t_ns``) for up to 1.5 sample intervals and at most
  ``max_extrapolation_s``, then held, so inputs that arrive at 250 Hz do not make the contact force
  jump every 4 ms, and an input that stops does not run away.
* Until both inputs have arrived it publishes only its status.  On the first pair it *aligns*
  (payload at rest under the trolley, its contact surface exactly at the end-effector: zero force);
  it aligns again whenever ``{"align": true}`` arrives on ``Keys.control("plant")`` — the operator
  bringing the payload into contact between trials.
* A late tick is integrated in RK4 sub-steps (``max_substep_s``); a gap longer than
  ``max_catchup_s`` (a stopped process) is integrated as ``max_catchup_s``: the plant pauses.
* Only x is simulated (one pendulum axis); y and z of the inputs are used for the truth's payload
  height only (payload z = trolley z − R cos θ).
* Faults: ``freeze`` (base class: alive, token kept, no integration, no publication; on release the
  physics resumes where it stopped, without replaying the frozen time).  The wire faults (loss,
  delay, jitter, duplication), the force-sensor faults and ``estop`` do not apply — the plant has no
  wire and publishes the *true* force (sensor faults belong to the iiwa's force estimate).  They are
  accepted, reported in the status as ``ignored_faults`` and otherwise ignored.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from rcbench.controllers.plant import CONTACT_MODES, DynamicPendulum, PendulumParams
from rcbench.emulators.base import Emulator, clip, decode_json_object
from rcbench.emulators.faults import FaultSettings, add_fault_arguments, faults_from_args
from rcbench.protocols.backplane import (
    CONTACT_FORCE, DEFAULT_BASE_PORT, DEFAULT_BENCH, EE_POSITION, PLANT_TRUTH, TROLLEY_POSITION,
    BackplaneConfig,
)

DEFAULT_CONFIG_PATH = Path(__file__).with_name("plant.toml")

#: fault settings that have no meaning for the plant (it has no wire and no sensor)
_NOT_APPLICABLE_FAULTS = ("loss_pct", "delay_s", "jitter_s", "duplicate_pct", "force_noise_N",
                          "force_bias_N", "force_spike_N", "force_spike_rate_hz", "estop")


# --- configuration -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantEmulatorSettings:
    """The ``[emulator]`` table of plant.toml."""

    tick_s: float = 0.001
    max_extrapolation_s: float = 0.05
    max_catchup_s: float = 0.1

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        if not (0.0 < self.tick_s <= 0.001):
            raise ValueError(f"tick_s must be in (0, 0.001] s (the plant runs at >= 1 kHz), got {self.tick_s}")
        if self.max_extrapolation_s < 0.0:
            raise ValueError(f"max_extrapolation_s must be >= 0, got {self.max_extrapolation_s}")
        if self.max_catchup_s < self.tick_s:
            raise ValueError(f"max_catchup_s must be >= tick_s, got {self.max_catchup_s}")


@dataclass(frozen=True)
class PlantConfig:
    pendulum: PendulumParams = PendulumParams()
    emulator: PlantEmulatorSettings = PlantEmulatorSettings()

    @classmethod
    def from_toml(cls, path: str | Path = DEFAULT_CONFIG_PATH) -> "PlantConfig":
        """Load plant.toml; an unknown table or key, or a bad value, is a ValueError naming it."""
        path = Path(path)
        with path.open("rb") as fh:           # FileNotFoundError names the path
            try:
                doc = tomllib.load(fh)
            except tomllib.TOMLDecodeError as exc:
                raise ValueError(f"{path}: {exc}") from None
        tables = {"pendulum": PendulumParams, "emulator": PlantEmulatorSettings}
        unknown = sorted(set(doc) - set(tables))
        if unknown:
            raise ValueError(f"{path}: unknown table(s) {unknown}; known: {sorted(tables)}")
        built: dict[str, Any] = {}
        for table, kind in tables.items():
            values = doc.get(table, {})
            if not isinstance(values, dict):
                raise ValueError(f"{path}: [{table}] must be a table")
            known = {f.name for f in fields(kind)}
            bad = sorted(set(values) - known)
            if bad:
                raise ValueError(f"{path}: [{table}] unknown key(s) {bad}; known: {sorted(known)}")
            try:
                built[table] = kind(**values)
            except (ValueError, TypeError) as exc:
                raise ValueError(f"{path}: [{table}] {exc}") from None
        return cls(**built)


# --- input tracking ----------------------------------------------------------------------------------

#: A plant step shorter than this fraction of the tick is deferred to the next tick.
MIN_STEP_FRACTION = 0.5


class _InputTrack:
    """The latest samples of one position input and its extrapolation to now."""

    def __init__(self, max_extrapolation_s: float) -> None:
        self._max_extrapolation_ns = int(max_extrapolation_s * 1e9)
        self.t_ns: int | None = None
        self.x_m = 0.0
        self.y_m = 0.0
        self.z_m = 0.0
        self.v_mps = 0.0
        self._horizon_ns = 0
        self.samples = 0

    @property
    def present(self) -> bool:
        return self.t_ns is not None

    def update(self, t_ns: int, x_m: float, y_m: float, z_m: float) -> None:
        interval_ns = 0 if self.t_ns is None else t_ns - self.t_ns
        if 0 < interval_ns <= 200_000_000:
            self.v_mps = (x_m - self.x_m) / (interval_ns / 1e9)
            # Extrapolate over about one sample interval: far enough to bridge to the next sample,
            # not so far that a publisher that stopped leaves the position run away.
            self._horizon_ns = min(self._max_extrapolation_ns, (3 * interval_ns) // 2)
        else:
            self.v_mps = 0.0   # first sample, a gap, or a clock step: no reliable velocity
            self._horizon_ns = 0
        self.t_ns, self.x_m, self.y_m, self.z_m = t_ns, x_m, y_m, z_m
        self.samples += 1

    def x_at(self, now_ns: int) -> float:
        ahead_ns = min(max(now_ns - self.t_ns, 0), self._horizon_ns)
        return self.x_m + self.v_mps * ahead_ns / 1e9


# --- the emulator ------------------------------------------------------------------------------------

class PlantEmulator(Emulator):
    name = "plant"

    def __init__(self, backplane: BackplaneConfig, config: PlantConfig | None = None,
                 faults: FaultSettings | None = None, seed: int = 0) -> None:
        self.config = config or PlantConfig()
        super().__init__(backplane, faults, tick_s=self.config.emulator.tick_s, seed=seed)
        self.pendulum = DynamicPendulum(self.config.pendulum)
        self._ee = _InputTrack(self.config.emulator.max_extrapolation_s)
        self._trolley = _InputTrack(self.config.emulator.max_extrapolation_s)
        self._last_step_ns: int | None = None
        self._aligned = False
        self._align_requested = False
        self._subs: dict[str, Any] = {}
        self._force_pub = None
        self._truth_pub = None
        # counters
        self.aligns = 0
        self.steps = 0
        self.bad_samples = 0
        self.rejected_controls = 0
        self.catchup_gaps = 0
        self.divergences = 0
        self.max_step_s = 0.0

    # --- Emulator interface -------------------------------------------------------------------
    def setup(self) -> None:
        import zenoh

        ring = zenoh.handlers.RingChannel
        self._subs["ee"] = self.session.declare_subscriber(self.keys.ee_position, ring(1))
        self._subs["trolley"] = self.session.declare_subscriber(self.keys.trolley_position, ring(1))
        self._subs["control"] = self.session.declare_subscriber(self.keys.control(self.name),
                                                                zenoh.handlers.FifoChannel(16))
        self._force_pub = self.session.declare_publisher(self.keys.contact_force, express=True)
        self._truth_pub = self.session.declare_publisher(self.keys.plant_truth)
        self._warn_ignored_faults(self.faults)

    def teardown(self) -> None:
        for sub in self._subs.values():
            sub.undeclare()
        self._subs.clear()
        for pub in (self._force_pub, self._truth_pub):
            if pub is not None:
                pub.undeclare()
        self._force_pub = self._truth_pub = None

    def on_faults_changed(self, old: FaultSettings, new: FaultSettings) -> None:
        if old.freeze and not new.freeze:
            self._last_step_ns = None   # resume where we stopped; do not replay the frozen time
        self._warn_ignored_faults(new)

    def tick(self, now_ns: int) -> None:
        self._poll_input(self._subs["ee"], EE_POSITION, self._ee)
        self._poll_input(self._subs["trolley"], TROLLEY_POSITION, self._trolley)
        self._poll_control()
        if not (self._ee.present and self._trolley.present):
            return
        ee_x = self._ee.x_at(now_ns)
        trolley_x = self._trolley.x_at(now_ns)
        if not self._aligned or self._align_requested:
            self._align(ee_x, trolley_x, now_ns, "first inputs" if not self._aligned else "requested")
        else:
            self._integrate(now_ns, ee_x, trolley_x)
        self._publish(now_ns)

    def status(self) -> dict[str, Any]:
        p = self.pendulum
        return {
            "contact_mode": p.params.contact, "mass_kg": p.params.mass_kg, "rope_m": p.params.rope_m,
            "aligned": self._aligned, "aligns": self.aligns, "steps": self.steps,
            "force_N": round(p.force_N, 6), "sway_rad": round(p.theta_rad, 6), "in_contact": p.in_contact,
            "ee_samples": self._ee.samples, "trolley_samples": self._trolley.samples,
            "bad_samples": self.bad_samples, "rejected_controls": self.rejected_controls,
            "catchup_gaps": self.catchup_gaps, "divergences": self.divergences,
            "max_step_s": round(self.max_step_s, 6),
            "ignored_faults": sorted(k for k in self.faults.active if k in _NOT_APPLICABLE_FAULTS),
        }

    # --- internals ----------------------------------------------------------------------------
    def _poll_input(self, sub, layout, track: _InputTrack) -> None:
        sample = sub.try_recv()
        if sample is None:
            return
        try:
            t_ns, x_m, y_m, z_m = layout.unpack(sample.payload.to_bytes())
        except ValueError:
            self.bad_samples += 1
            return
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(z_m)):
            self.bad_samples += 1
            return
        track.update(t_ns, x_m, y_m, z_m)

    def _poll_control(self) -> None:
        while True:
            sample = self._subs["control"].try_recv()
            if sample is None:
                return
            try:
                command = decode_json_object(bytes(sample.payload.to_bytes()), "control command")
                if set(command) - {"align"} or not isinstance(command.get("align", False), bool):
                    raise ValueError('expected {"align": true}')
            except ValueError as exc:
                self.rejected_controls += 1
                self.event("warning", f"rejected control command: {clip(str(exc))}")
                continue
            if command.get("align"):
                self._align_requested = True

    def _align(self, ee_x: float, trolley_x: float, now_ns: int, reason: str) -> None:
        self.pendulum.align(ee_x, trolley_x)
        self._aligned = True
        self._align_requested = False
        self._last_step_ns = now_ns
        self.aligns += 1
        self.event("info", f"plant aligned ({reason})", ee_x_m=ee_x, trolley_x_m=trolley_x)

    def _integrate(self, now_ns: int, ee_x: float, trolley_x: float) -> None:
        if self._last_step_ns is None:
            dt_s = self.tick_s
        else:
            dt_s = (now_ns - self._last_step_ns) / 1e9
            if dt_s < MIN_STEP_FRACTION * self.tick_s:
                return      # a tick right after a late one: let time accumulate, no tiny steps
        if dt_s > self.config.emulator.max_catchup_s:
            self.catchup_gaps += 1
            dt_s = self.config.emulator.max_catchup_s
        self.max_step_s = max(self.max_step_s, dt_s)
        try:
            # velocities from the time-stamped samples, not from differencing over this (jittery) step
            self.pendulum.step(dt_s, ee_x, trolley_x, ee_v_mps=self._ee.v_mps, trolley_v_mps=self._trolley.v_mps)
        except ValueError as exc:
            # An input jump the contact cannot absorb (e.g. a teleported end-effector): start again.
            self.divergences += 1
            self.event("warning", f"plant diverged ({exc}); re-aligning")
            self._align(ee_x, trolley_x, now_ns, "after divergence")
            return
        self._last_step_ns = now_ns
        self.steps += 1

    def _publish(self, now_ns: int) -> None:
        p = self.pendulum
        self._force_pub.put(CONTACT_FORCE.pack(now_ns, p.force_N, 0.0, 0.0))
        if self.truth_due(now_ns):
            self._truth_pub.put(PLANT_TRUTH.pack(
                now_ns, p.payload_x_m, self._trolley.z_m - p.payload_drop_m, p.theta_rad, p.omega_radps,
                p.trolley_x_m, p.ee_x_m, 1 if p.in_contact else 0))

    def _warn_ignored_faults(self, faults: FaultSettings) -> None:
        ignored = sorted(k for k in faults.active if k in _NOT_APPLICABLE_FAULTS)
        if ignored:
            self.event("warning", f"faults {ignored} do not apply to the plant (no wire, true force); ignored")


# --- command line ------------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG_PATH,
                        help="plant TOML (default: the packaged plant.toml)")
    parser.add_argument("--bench", default=DEFAULT_BENCH, help="bench name (Zenoh key prefix)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, help="backplane base port")
    parser.add_argument("--router", default=None, help="zenohd endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--mass-kg", type=float, default=None, help="payload mass (kg)")
    parser.add_argument("--rope-m", type=float, default=None, help="rope length (m)")
    parser.add_argument("--contact", choices=CONTACT_MODES, default=None, help="contact mode")
    parser.add_argument("--contact-stiffness", type=float, default=None, metavar="N_PER_M",
                        help="penalty contact stiffness (N/m)")
    parser.add_argument("--contact-damping", type=float, default=None, metavar="NS_PER_M",
                        help="penalty contact damping (N s/m)")
    parser.add_argument("--tick-s", type=float, default=None, help="integration/publication tick (s), <= 0.001")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--duration-s", type=float, default=None, help="exit after this long (tests)")
    add_fault_arguments(parser)


def config_from_args(args: argparse.Namespace) -> PlantConfig:
    config = PlantConfig.from_toml(args.config)
    overrides = {"mass_kg": args.mass_kg, "rope_m": args.rope_m, "contact": args.contact,
                 "contact_stiffness_N_per_m": args.contact_stiffness,
                 "contact_damping_Ns_per_m": args.contact_damping}
    pendulum = replace(config.pendulum, **{k: v for k, v in overrides.items() if v is not None})
    emulator = config.emulator if args.tick_s is None else replace(config.emulator, tick_s=args.tick_s)
    return PlantConfig(pendulum, emulator)


def build_from_args(args: argparse.Namespace) -> PlantEmulator:
    backplane = BackplaneConfig(bench=args.bench, base_port=args.base_port, router=args.router)
    return PlantEmulator(backplane, config_from_args(args), faults_from_args(args), seed=args.seed)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rcbench.emulators.plant", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    try:
        emulator = build_from_args(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"plant: error: {exc}", file=sys.stderr)
        return 2
    emulator.install_signal_handlers()
    return emulator.run(duration_s=args.duration_s)


if __name__ == "__main__":
    raise SystemExit(main())
