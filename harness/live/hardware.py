"""Real hardware: the bench file, what it must say, and ``rcbench trials --dry-run``.

The bench file (``harness/benches/example_real.toml``) names everything the harness must not assume
about a real bench::

    [robot]  ip, port, model, flange | flange_offset_mm, tool
    [pc]     ip, port
    [crane]  channel, bitrate, rated_speed_mps = {bridge, trolley, hoist}, robot_x_axis, robot_x_sign
    [crane.bus_options]   any further python-can keyword for the interface (optional)

Addresses, ports and the channel are required and checked when the file is read (a malformed value
is a :class:`~rcbench.harness.verdict.suite.SuiteError` naming the key).  The robot model, the flange, the
rated speeds and the axis mapping are required *for commanding hardware*: :func:`resolve` lists the
absent ones (flags may give the robot model and flange) and ``rcbench trials`` refuses to run while
any is absent; the dry-run reports them in its checklist.  The emulated bench needs none of them:
its robot and PLC are known (iiwa 14 R820, no media flange; trolley = robot +x; the PLC's stock rated
speeds).

The dry-run connects, reads robot states and PLC status for a moment (it sends nothing on either
wire), runs the connect-time kinematics check, the PLC handshake checks (interface version, Remote,
DriveReady, no fault) and the bench file's completeness, prints every check as a checklist (not only
the first failure) and what it would command.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rcbench.controllers import kinematics as kin
from rcbench.harness.live.crane_client import EMULATOR_AXIS_MAPPING, AxisMapping, interface_problems
from rcbench.harness.verdict.suite import SuiteError
from rcbench.tomlfile import integer, loads_toml, no_unknown, number, read_text, string, table
from rcbench.validate import check_ipv4
from rcbench.protocols import crane as crane_proto
from rcbench.protocols.canbus import check_bus_options, parse_channel_spec

#: how long the dry-run listens before judging (the stock state period is 36 ms, the PLC status 20 ms)
DRY_RUN_LISTEN_S = 1.5
#: at least this many states / status frames make a working handshake
DRY_RUN_MIN_FRAMES = 5


@dataclass(frozen=True)
class BenchConfig:
    """A bench file, read and checked.  ``None`` / empty: the key is absent (see :func:`resolve`)."""

    robot_ip: str
    robot_port: int
    pc_ip: str
    pc_port: int
    crane_channel: str                       # python-can channel spec, e.g. "socketcan:can0"
    rated_speed_mps: dict[str, float]        # per crane axis: bridge, trolley, hoist ({} if absent)
    robot_model: str | None = None
    flange: str | None = None
    flange_offset_mm: float | None = None
    tool: Any = None                         # "none" or a table, see kinematics.make_tool
    crane_bitrate: int | None = None
    crane_bus_options: dict[str, Any] = field(default_factory=dict)
    robot_x_axis: str | None = None
    robot_x_sign: int | None = None
    source: str = ""


def _ip(t: dict, path: str) -> str:
    value = string(t, "ip", path)
    try:
        return check_ipv4(f"{path}.ip", value)
    except ValueError as exc:
        raise SuiteError(str(exc)) from None


def _port(t: dict, path: str) -> int:
    value = integer(t, "port", path, minimum=1)
    if value > 65535:
        raise SuiteError(f"{path}.port: expected 1..65535, got {value}")
    return value


def _robot_keys(robot: dict) -> dict[str, Any]:
    out: dict[str, Any] = {"robot_model": string(robot, "model", "robot", default=None),
                           "flange": string(robot, "flange", "robot", default=None),
                           "flange_offset_mm": number(robot, "flange_offset_mm", "robot", default=None,
                                                       nonnegative=True),
                           "tool": robot.get("tool")}
    try:
        kin.make_kinematics(out["robot_model"], out["flange"], out["flange_offset_mm"], out["tool"])
    except ValueError as exc:
        raise SuiteError(f"robot: {exc}") from None
    return out


def _crane_keys(crane: dict) -> dict[str, Any]:
    channel = string(crane, "channel", "crane")
    try:
        spec = parse_channel_spec(channel)
    except ValueError as exc:
        raise SuiteError(f"crane.channel: {exc}") from None
    speeds: dict[str, float] = {}
    if "rated_speed_mps" in crane:
        speeds_t = table(crane["rated_speed_mps"], "crane.rated_speed_mps")
        no_unknown(speeds_t, set(crane_proto.AXES), "crane.rated_speed_mps")
        speeds = {k: number(speeds_t, k, "crane.rated_speed_mps", positive=True) for k in crane_proto.AXES}
    bitrate = integer(crane, "bitrate", "crane", minimum=1) if "bitrate" in crane else None
    options = dict(table(crane.get("bus_options", {}), "crane.bus_options"))
    try:
        check_bus_options(spec, bitrate, options)
    except ValueError as exc:
        raise SuiteError(f"crane: {exc}") from None
    axis = string(crane, "robot_x_axis", "crane", default=None)
    sign = crane.get("robot_x_sign")
    if sign is not None and (isinstance(sign, bool) or sign not in (1, -1)):
        raise SuiteError(f"crane.robot_x_sign: expected +1 or -1, got {sign!r}")
    if axis is not None and axis not in crane_proto.AXES:
        raise SuiteError(f"crane.robot_x_axis: expected one of {', '.join(crane_proto.AXES)}, got {axis!r}")
    return {"crane_channel": channel, "rated_speed_mps": speeds, "crane_bitrate": bitrate,
            "crane_bus_options": options, "robot_x_axis": axis, "robot_x_sign": sign}


def load_bench(path: str | Path) -> BenchConfig:
    """Read and check a bench file; :class:`SuiteError` naming the key for any malformed value."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"bench file {'is not a file' if p.exists() else 'not found'}: {p}")
    data = loads_toml(read_text(p), str(p))
    no_unknown(data, {"robot", "pc", "crane"}, "")
    robot = table(data.get("robot", {}), "robot")
    pc = table(data.get("pc", {}), "pc")
    crane = table(data.get("crane", {}), "crane")
    no_unknown(robot, {"ip", "port", "model", "flange", "flange_offset_mm", "tool"}, "robot")
    no_unknown(pc, {"ip", "port"}, "pc")
    no_unknown(crane, {"channel", "bitrate", "bus_options", "rated_speed_mps", "robot_x_axis", "robot_x_sign"},
                "crane")
    return BenchConfig(_ip(robot, "robot"), _port(robot, "robot"), _ip(pc, "pc"), _port(pc, "pc"),
                       **_crane_keys(crane), **_robot_keys(robot), source=str(p))


# --- what the run uses ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class HardwareSetup:
    """The robot's kinematics and the crane's parameters for one run, and what the bench file lacks."""

    kinematics: kin.Kinematics
    rated_speeds: crane_proto.RatedSpeeds
    robot_x: AxisMapping
    crane_bitrate: int | None = None
    crane_bus_options: dict[str, Any] = field(default_factory=dict)
    missing: tuple[str, ...] = ()            # required for hardware, absent: "key: why"

    def describe(self) -> list[str]:
        speeds = ", ".join(f"{a} {v:g}" for a, v in self.rated_speeds._asdict().items())
        bus = f"bitrate {self.crane_bitrate}" if self.crane_bitrate else "bitrate from python-can's configuration"
        if self.crane_bus_options:
            bus += ", options " + ", ".join(f"{k}={v!r}" for k, v in self.crane_bus_options.items())
        return [f"robot: {self.kinematics.describe()}",
                f"crane: rated speeds {speeds} m/s; {self.robot_x}; {bus}"]


def resolve(emulated: bool, bench: BenchConfig | None, robot_model: str | None = None, flange: str | None = None,
            flange_offset_mm: float | None = None) -> HardwareSetup:
    """Flags over the bench file over (emulated bench only) the known emulator.  ``ValueError`` for a
    bad name; for hardware every absent required key is listed in ``missing``."""
    b = bench
    model = robot_model or (b.robot_model if b else None)
    flag_flange = flange is not None or flange_offset_mm is not None
    if flag_flange:
        flange_name, offset = flange, flange_offset_mm
    else:
        flange_name, offset = (b.flange, b.flange_offset_mm) if b else (None, None)
    kinematics = kin.make_kinematics(model, flange_name, offset, b.tool if b else None)
    speeds = b.rated_speed_mps if b else {}
    axis, sign = (b.robot_x_axis, b.robot_x_sign) if b else (None, None)
    missing: list[str] = []
    if not emulated:
        if model is None:
            missing.append('robot.model: which robot (iiwa14_r820, iiwa7_r800) or --robot-model')
        if flange_name is None and offset is None:
            missing.append('robot.flange: the media flange ("none", media_flange_electric, ...) or '
                           'robot.flange_offset_mm / --flange-offset-mm')
        if not speeds:
            missing.append("crane.rated_speed_mps: the PLC's rated (100 %) speed of bridge, trolley, hoist "
                           "(the speed reference is a percentage of it)")
        if axis is None:
            missing.append("crane.robot_x_axis: the crane axis that moves along the robot's x "
                           "(bridge, trolley, hoist)")
        if sign is None:
            missing.append("crane.robot_x_sign: +1 if that axis's + is the robot's +x, else -1")
    rated = crane_proto.RatedSpeeds(**speeds) if speeds else crane_proto.DEFAULT_RATED_SPEEDS
    mapping = AxisMapping(axis or EMULATOR_AXIS_MAPPING.axis, sign or EMULATOR_AXIS_MAPPING.sign)
    return HardwareSetup(kinematics, rated, mapping, b.crane_bitrate if b else None,
                         dict(b.crane_bus_options) if b else {}, tuple(missing))


# --- the dry-run -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str


def robot_checks(iiwa, listen_s: float) -> list[Check]:
    received = iiwa.received
    checks = [Check("robot state stream", received >= DRY_RUN_MIN_FRAMES,
                    f"{received} state datagrams from {iiwa.robot[0]} in {listen_s:g} s "
                    f"(on {iiwa.bind_address[0]}:{iiwa.bind_address[1]}); "
                    f"{iiwa.rejected_wrong_source} from other sources, {iiwa.rejected_malformed} malformed"
                    + ("" if received else ": is the application running and its PC address this one?"))]
    if iiwa.latest is None:
        checks.append(Check("kinematics: held pose", False, "no robot state: nothing to check"))
        return checks
    check = iiwa.held_pose_check()
    checks.append(Check("kinematics: held pose", check.ok, check.message))
    return checks


def plc_checks(crane, listen_s: float) -> list[Check]:
    c = crane.counters
    status = crane.latest_status
    checks = [Check("PLC status", c["rx_status"] >= DRY_RUN_MIN_FRAMES,
                    f"{c['rx_status']} status frames in {listen_s:g} s on {crane.channel}"),
              Check("PLC alive counter", status is not None and c["rx_stale"] == 0,
                    f"{c['rx_stale']} frames with a stale counter"),
              Check("PLC CRC", status is not None and c["rx_crc"] == 0 and c["rx_length"] == 0,
                    f"{c['rx_crc']} frames with a bad CRC, {c['rx_length']} of a wrong length"
                    + (" (do the DBC and the PLC agree?)" if c["rx_crc"] or c["rx_length"] else "")),
              Check("PLC position feedback", crane.latest_position is not None,
                    "all axes reported" if crane.latest_position is not None else "no complete position feedback")]
    if status is None:
        for name in ("PLC interface version", "PLC in Remote", "PLC DriveReady", "PLC ready"):
            checks.append(Check(name, False, "no status"))
        return checks
    version_ok = status.interface_version == crane_proto.INTERFACE_VERSION
    checks.append(Check("PLC interface version", version_ok,
                        f"version {status.interface_version} ({crane_proto.load_dbc().version})" if version_ok
                        else next(p for p in interface_problems(status) if "interface version" in p)))
    if not version_ok:              # another version's bits say something else: not judged
        for name in ("PLC in Remote", "PLC DriveReady"):
            checks.append(Check(name, False, "not reported by this interface version"))
    else:
        checks.append(Check("PLC in Remote", status.remote, "Remote" if status.remote else
                            "the PLC is in Local mode (Remote = 0): switch it to Remote at the panel"))
        checks.append(Check("PLC DriveReady", status.drive_ready, "drives powered and healthy"
                            if status.drive_ready else "DriveReady = 0: the drives are off, booting or faulted"))
    state = crane_proto.CraneState(status.state)
    faults = status.faults
    ready = state in (crane_proto.CraneState.READY, crane_proto.CraneState.ENABLED,
                      crane_proto.CraneState.REMOTE_ACTIVE) and not faults
    detail = f"state {state.name}, faults {faults.name if faults else 'none'}"
    if faults & (crane_proto.FaultBits.WATCHDOG | crane_proto.FaultBits.ESTOP):
        detail += " (latched: clear the cause, then a FaultReset pulse with Enable high and zero speed)"
    detail += f", brake {'released' if status.brake_released else 'closed'}"
    checks.append(Check("PLC ready", ready, detail))
    return checks


def bench_checks(setup: HardwareSetup) -> list[Check]:
    if not setup.missing:
        return [Check("bench file complete", True, "robot model, flange, rated speeds and axis mapping given")]
    return [Check("bench file complete", False, f"missing {m}") for m in setup.missing]


def print_checklist(console, checks: list[Check]) -> bool:
    """Print every check; True if all passed."""
    from rich.markup import escape

    console.print("[bold]Dry run: checklist (nothing was sent)[/bold]")
    for c in checks:
        mark = "[green]PASS[/green]" if c.ok else "[red]FAIL[/red]"
        console.print(f"  {mark} {escape(c.name)}: {escape(c.detail)}", highlight=False)
    failed = [c for c in checks if not c.ok]
    if failed:
        console.print(f"[red]{len(failed)} of {len(checks)} checks failed: nothing would be commanded[/red]")
    else:
        console.print(f"[green]all {len(checks)} checks passed[/green]")
    return not failed


def dry_run(console, robot: tuple[str, int], pc: tuple[str, int], channel: str, setup: HardwareSetup,
            listen_s: float = DRY_RUN_LISTEN_S) -> bool:
    """``rcbench trials --dry-run``: open both wires, listen, print the checklist; True if all passed.

    Nothing is sent: not a robot datagram, not a CAN frame.  A wire that cannot be opened (the PC
    address is not on this host, the CAN driver is absent) is a failed check, and the others still run.
    """
    from rcbench.harness.live.crane_client import CraneClient
    from rcbench.harness.live.iiwa_client import IiwaClient

    checks = bench_checks(setup)
    iiwa = crane = None
    try:
        try:
            iiwa = IiwaClient(robot, pc, kinematics=setup.kinematics)
        except OSError as exc:
            checks.append(Check("robot UDP socket", False, f"{exc}: is {pc[0]} an address of this PC?"))
        try:
            crane = CraneClient(channel, setup.rated_speeds, bitrate=setup.crane_bitrate,
                                bus_options=setup.crane_bus_options, robot_x=setup.robot_x)
        except (OSError, ValueError) as exc:
            checks.append(Check("CAN interface", False, str(exc)))
        deadline = time.monotonic() + listen_s
        while time.monotonic() < deadline:
            if iiwa is not None:
                iiwa.poll()
            if crane is not None:
                crane.poll()
            time.sleep(0.005)
        if iiwa is not None:
            checks += robot_checks(iiwa, listen_s)
        if crane is not None:
            checks += plc_checks(crane, listen_s)
    finally:
        for client in (iiwa, crane):
            if client is not None:
                client.close()
    return print_checklist(console, checks)
