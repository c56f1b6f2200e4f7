"""Every topic of an rcbench MCAP recording: name, schema, encodings, in one table (design.md §7).

Encodings are ones Foxglove understands:

* fixed-layout binary samples use ROS 1 (``message_encoding="ros1"``, schema encoding ``"ros1msg"``):
  a ROS 1 message of only fixed-size fields serialises to exactly a packed little-endian struct, so
  the same bytes are a :class:`~rcbench.protocols.backplane.SampleLayout` sample.  Readers decode a
  whole topic in one ``np.frombuffer(b"".join(payloads), layout.numpy_dtype())``, and the emulators'
  Zenoh telemetry is stored verbatim;
* variable payloads (raw UDP datagrams, CAN frames) are ROS 1 too: a fixed prefix (``WIRE_PREFIX``)
  followed by ``uint8[] data`` (uint32 length, then the bytes);
* log lines are ``foxglove.Log`` (JSON); trial boundaries and status are JSON with a JSON schema.

Every timestamp *in a payload* is ``time.monotonic_ns()`` of the host (shared by every process on it;
the analysis uses these).  A message's MCAP ``log_time`` (and ``publish_time``) is wall-clock UTC
nanoseconds: its ``t_ns`` (the harness's stamp, or the recorder's receive time for Zenoh telemetry, whose
payload carries the publisher's own stamp) plus the file's one ``monotonic_to_utc_offset_ns``, recorded
with its drift checks in the ``clock`` metadata (see :class:`rcbench.harness.recording.recorder.WallClock`).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass

from rcbench.protocols.crane import CRANE_TRUTH, CraneState, FaultBits
from rcbench.protocols.iiwa import IIWA_TRUTH, N_JOINTS
from rcbench.protocols.backplane import (
    CONTACT_FORCE, EE_POSITION, EMULATOR_NAMES, PLANT_TRUTH, TROLLEY_POSITION, WIRE_EVENT, SampleLayout,
)

#: Bumped when a topic's layout changes incompatibly (stored in the file's ``recording`` metadata).
RECORDING_FORMAT_VERSION = "1"
#: Attachment names: the suite TOML the verdicts come from, and the crane DBC.
SUITE_ATTACHMENT = "suite.toml"
DBC_ATTACHMENT = "crane.dbc"

# --- harness-side layouts ----------------------------------------------------------------------------

#: One control cycle: every decoded signal (SI units).  ``t_ns``: the cycle's wake time (monotonic);
#: measured values: ``x_r_m`` (forward kinematics of the measured joints), ``v_xr_mps``, ``force_N``
#: (the scheme's F: +x when the robot pushes along +x), ``x_c_m``/``v_c_mps`` (crane feedback);
#: ``v_ac_sent_mps``: the crane command actually sent (after limits; the last one between CAN frames);
#: ``crane_state``: one of :data:`CRANE_STATES`; ``crane_faults``: :data:`CRANE_FAULT_BITS`;
#: ``supervisor``: 0 = running, anything else = the supervisor's stop code.
CONTROL_CYCLE = SampleLayout("control_cycle", (
    ("t_ns", "q"), ("cycle", "q"), ("trial_time_s", "d"), ("v_xd_mps", "d"), ("v_ar_mps", "d"),
    ("v_cmd_mps", "d"), ("x_cmd_m", "d"), ("x_r_m", "d"), ("v_xr_mps", "d"), ("force_N", "d"),
    ("force_filtered_N", "d"), ("v_ac_mps", "d"), ("v_ac_sent_mps", "d"), ("x_c_m", "d"), ("v_c_mps", "d"),
    ("state_age_s", "d"), ("crane_state", "B"), ("crane_faults", "B"), ("supervisor", "B"),
), finite=False)   # NaN = not known yet (no state / crane feedback received)
#: Loop timing of one cycle: ``scheduled_ns`` the deadline, ``wake_ns`` the actual wake-up,
#: ``compute_ns`` wake -> work done (wall), ``cpu_ns`` the control thread's CPU time in that interval (a
#: large ``compute_ns`` with a small ``cpu_ns`` is a stall from outside), ``overrun``: bit flags, :data:`OVERRUN_COMPUTE` (the cycle's own work
#: took longer than the period) and :data:`OVERRUN_LATE_WAKE` (the process was woken more than half a
#: period late and the scheduler skipped deadlines: the platform stalled it, not the controller's work).
CONTROL_TIMING = SampleLayout("control_timing", (
    ("cycle", "q"), ("scheduled_ns", "q"), ("wake_ns", "q"), ("compute_ns", "q"), ("cpu_ns", "q"), ("overrun", "B"),
))
OVERRUN_COMPUTE = 0x01       # the cycle took longer than the period AND used that CPU time itself
OVERRUN_LATE_WAKE = 0x02     # woken late enough that deadlines were skipped
OVERRUN_PREEMPTED = 0x04     # the cycle took longer than the period but the thread was not running
#: Fixed prefix of a harness wire record; ``ident``: UDP port (the peer's) or CAN arbitration id;
#: ``digest``: :func:`rcbench.protocols.backplane.payload_digest` of ``data`` (UDP payload / CAN data
#: bytes), the key that matches the emulator's receive stamp.  Followed by ``uint8[] data``.
WIRE_PREFIX = SampleLayout("wire_record", (("t_ns", "q"), ("ident", "I"), ("digest", "Q")))

#: crane_state values in CONTROL_CYCLE: the PLC's state as the DBC defines it.
CRANE_STATES = tuple(state.name for state in sorted(CraneState))   # the DBC's state value table
#: crane_faults bits in CONTROL_CYCLE: the PLC's status fault bits as the DBC defines them.
CRANE_FAULT_BITS = {bit.name.lower(): int(bit) for bit in FaultBits if bit}   # the DBC's status bits

# --- JSON schemas ------------------------------------------------------------------------------------

FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log", "description": "A log message", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "properties": {
            "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
        "level": {"title": "foxglove.LogLevel", "type": "integer",
                  "oneOf": [{"title": t, "const": i} for i, t in
                            enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
        "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0},
    },
}
#: foxglove.LogLevel by name (as used by ``Recorder.event`` and the emulators' JSON events)
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "fatal": 5}

TRIAL_SCHEMA = {
    "title": "rcbench.Trial", "type": "object",
    "description": "Trial boundary: kind 'start' carries the trial spec, kind 'end' its outcome",
    "properties": {"kind": {"type": "string", "enum": ["start", "end"]}, "t_ns": {"type": "integer"},
                   "trial": {"type": "string"}, "spec": {"type": "object"}, "outcome": {"type": "object"}},
}
WITNESS_SCHEMA = {
    "title": "rcbench.Witness", "type": "object",
    "description": "Bench-health witness sample (harness/live/witness.py): cumulative per-CPU steal ticks, per-process "
                   "and per-thread run-queue wait (ns), and the canaries' late wake-ups {cpu, deadline_ns, wake_ns} since the last sample",
    "properties": {"t_ns": {"type": "integer"}, "tick_ns": {"type": "integer"},
                   "steal_ticks": {"type": "array", "items": {"type": "integer"}},
                   "runq_ns": {"type": "object", "additionalProperties": {"type": "integer"}},
                   "runq_thread_ns": {"type": "object", "description": "per process in the loop: 'tid name' -> "
                                      "cumulative run-queue wait (ns) of each live thread",
                                      "additionalProperties": {"type": "object",
                                                               "additionalProperties": {"type": "integer"}}},
                   # objects, not [cpu, s, e] triples: Foxglove's JSON-schema reader takes no arrays of arrays
                   "late": {"type": "array", "items": {"type": "object", "properties": {
                       "cpu": {"type": "integer"}, "deadline_ns": {"type": "integer"}, "wake_ns": {"type": "integer"}}}},
                   "canaries": {"type": "object"}},
}
STATUS_SCHEMA = {"title": "rcbench.Status", "type": "object",
                 "description": "An emulator's JSON status/fault record, stored as received"}


# --- the topic table ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Topic:
    """One MCAP channel.  ``layout``: the whole message is this fixed layout (bulk-decodable);
    ``prefix``: the message starts with this fixed layout followed by ``uint8[] data``; ``raw_layout``:
    a raw topic's data is one sample of this layout (its publisher batches them, see
    :attr:`sample_layout`)."""

    name: str
    schema_name: str
    schema_encoding: str          # "ros1msg" | "jsonschema" | "protobuf"
    message_encoding: str         # "ros1" | "json" | "protobuf"
    schema_text: str              # "" for protobuf: the schema comes from the Foxglove SDK (foxglove.messages)
    layout: SampleLayout | None = None
    prefix: SampleLayout | None = None
    rate: str = ""                # for the README's topic table
    purpose: str = ""
    raw_layout: SampleLayout | None = None

    @property
    def sample_layout(self) -> SampleLayout | None:
        """The layout of one sample of what is published on this topic's key: a Zenoh payload that is
        several of them back to back is a batch (``backplane.SampleBatch``), recorded one message each."""
        return self.layout or self.raw_layout

    @property
    def schema_bytes(self) -> bytes:
        if self.schema_encoding == "protobuf":
            import foxglove.messages

            return getattr(foxglove.messages, self.schema_name.split(".", 1)[1]).get_schema().data
        return self.schema_text.encode()


def _ros1(name: str, schema_name: str, layout: SampleLayout) -> Topic:
    return Topic(name, schema_name, "ros1msg", "ros1", layout.ros1msg_schema(), layout=layout)


def _ros1_doc(name: str, schema_name: str, layout: SampleLayout, doc: str, field_docs: dict[str, str],
              rate: str = "", purpose: str = "") -> Topic:
    """A fixed-layout topic whose ROS 1 definition carries its description and each field's unit/meaning as
    comments (Foxglove shows the fields; the comments change nothing on the wire)."""
    lines = [f"# {line}" for line in doc.splitlines()]
    lines += [f"{line}  # {field_docs[n]}" if n in field_docs else line
              for line, (n, _) in zip(layout.ros1msg_schema().splitlines(), layout.fields)]
    return Topic(name, schema_name, "ros1msg", "ros1", "\n".join(lines) + "\n", layout=layout, rate=rate,
                 purpose=purpose)


def _protobuf(name: str, schema_name: str, rate: str, purpose: str) -> Topic:
    return Topic(name, schema_name, "protobuf", "protobuf", "", rate=rate, purpose=purpose)


def _wire(name: str) -> Topic:
    return Topic(name, "rcbench/WireRecord", "ros1msg", "ros1", WIRE_PREFIX.ros1msg_schema() + "uint8[] data\n",
                 prefix=WIRE_PREFIX)


def _json(name: str, schema: dict) -> Topic:
    return Topic(name, schema["title"], "jsonschema", "json", json.dumps(schema))


RAW_TELEMETRY_SCHEMA = "string key\nuint8[] data\n"


def _raw(name: str, layout: SampleLayout | None = None) -> Topic:
    """A Zenoh sample kept as it came (its key expression and the payload bytes), decoded elsewhere with
    ``layout`` if it has one."""
    return Topic(name, "rcbench/RawSample", "ros1msg", "ros1", RAW_TELEMETRY_SCHEMA, raw_layout=layout)


def _emulator_topics(emulator: str) -> list[Topic]:
    """An emulator's topics; only a device (iiwa, crane) has a wire, and its truth as a raw blob (the
    world's truth is ``/plant/truth``)."""
    base = f"/emulator/{emulator}"
    device = [
        _ros1(f"{base}/wire_rx", "rcbench/WireEvent", WIRE_EVENT),
        _ros1(f"{base}/wire_tx", "rcbench/WireEvent", WIRE_EVENT),
        _raw(f"{base}/truth", IIWA_TRUTH if emulator == "iiwa" else CRANE_TRUTH),
    ] if emulator != "plant" else []
    return [
        *device,
        _json(f"{base}/status", STATUS_SCHEMA),
        _json(f"{base}/fault", STATUS_SCHEMA),
        _json(f"{base}/control", STATUS_SCHEMA),
        _json(f"{base}/events", FOXGLOVE_LOG_SCHEMA),
    ]


# --- decoded channels (the recorder's writer process decodes the raw records above; see decode.py) --

_JOINTS = tuple(range(1, N_JOINTS + 1))
_WRENCH = ("Fx_N", "Fy_N", "Fz_N", "Tx_Nm", "Ty_Nm", "Tz_Nm")
#: The iiwa command datagram (PC -> robot) in SI units: flange position (m, converted from the wire's mm)
#: and KUKA ZYX Euler angles A, B, C (rad).
IIWA_COMMAND = SampleLayout("iiwa_command", (("t_ns", "q"), ("x_m", "d"), ("y_m", "d"), ("z_m", "d"),
                                             ("A_rad", "d"), ("B_rad", "d"), ("C_rad", "d")), finite=False)
#: The iiwa state datagram (robot -> PC): joints a1..a7, the wrench as the robot reports it (the load ON the
#: robot, world frame) and in the scheme's sign (``scheme_*``: + when the robot pushes along +axis).
IIWA_STATE = SampleLayout("iiwa_state", (
    ("t_ns", "q"), *((f"a{j}_pos_rad", "d") for j in _JOINTS), *((f"a{j}_torque_Nm", "d") for j in _JOINTS),
    *((f"a{j}_ext_torque_Nm", "d") for j in _JOINTS), *((w, "d") for w in _WRENCH),
    *((f"scheme_{w}", "d") for w in _WRENCH)), finite=False)
IIWA_STATE_SIZE = 8 * (3 * N_JOINTS + 6)     # the wire datagram (27 float64)
IIWA_COMMAND_SIZE = 8 * 6

_UNIT_SUFFIX = {"%": "pct", "mm": "mm", "m": "m", "m/s": "mps", "s": "s", "ms": "ms", "N": "N", "deg": "deg"}


def can_field_name(signal) -> str:
    """A DBC signal's field name: the signal name with its DBC unit (``TrolleyPosition_mm``)."""
    unit = (signal.unit or "").strip()
    return f"{signal.name}_{_UNIT_SUFFIX.get(unit, unit.replace('/', 'p'))}" if unit else signal.name


def _can_topics() -> tuple[dict[int, tuple[str, object]], list[Topic]]:
    """One topic per DBC message: ``t_ns``, every signal (physical value, float64, unit in the name) and
    ``crc_ok`` (1 if the frame's CRC matches)."""
    from rcbench.protocols.crane import load_dbc

    by_id, topics = {}, []
    for msg in load_dbc().messages:
        layout = SampleLayout(f"can_{msg.name}", (("t_ns", "q"), *((can_field_name(sig), "d") for sig in msg.signals),
                                                  ("crc_ok", "B")), finite=False)
        docs = {can_field_name(sig): f"[{sig.unit or '-'}] {(sig.comment or '').splitlines()[0][:160]}"
                for sig in msg.signals}
        docs["t_ns"] = "monotonic ns of the harness's send / receive stamp"
        name = f"/crane/can/{msg.name}"
        topics.append(_ros1_doc(name, f"rcbench/can/{msg.name}", layout,
                                f"CAN 0x{msg.frame_id:03X} {msg.name} decoded with crane.dbc", docs,
                                rate="crane period" if msg.name == "CraneCommand" else "PLC feedback period",
                                purpose=f"{msg.name} signals in DBC units"))
        by_id[msg.frame_id] = (name, msg, layout)
    return by_id, topics


CAN_DECODED, _CAN_TOPICS = _can_topics()
IIWA_TRUTH_TOPIC, CRANE_TRUTH_TOPIC = "/iiwa/truth", "/crane/truth"
#: Foxglove log with wall-clock (UTC) timestamps: every /events and emulator event, for the Log panel.
LOG_TOPIC = "/log"
SCENE_TRANSFORMS, SCENE_UPDATE = "/scene/transforms", "/scene/entities"
SCENE_PERIOD_NS = 33_000_000        # ~30 Hz

DECODED_TOPICS: tuple[Topic, ...] = (
    _ros1_doc("/iiwa/command", "rcbench/IiwaCommand", IIWA_COMMAND,
              "iiwa command datagram (PC -> robot), decoded: flange pose in m and rad (KUKA ZYX Euler)",
              {"t_ns": "monotonic ns of the harness's send", "x_m": "m (wire: mm)", "y_m": "m (wire: mm)",
               "z_m": "m (wire: mm)"}, "robot command period", "pose the harness commands"),
    _ros1_doc("/iiwa/state", "rcbench/IiwaState", IIWA_STATE,
              "iiwa state datagram (robot -> PC), decoded. Fx_N..Tz_Nm: the wrench as the robot reports it\n"
              "(load ON the robot, world frame); scheme_*: the same in the scheme's sign (+ = robot pushes +axis)",
              {"t_ns": "monotonic ns of the harness's receive"}, "state period (4 or 36 ms)",
              "joints, torques, external wrench (both signs)"),
    _ros1_doc(IIWA_TRUTH_TOPIC, "rcbench/IiwaTruth", IIWA_TRUTH,
              "the iiwa emulator's truth (decoded /emulator/iiwa/truth): commanded and actual flange position,\n"
              "velocity, true and reported contact force", {"t_ns": "monotonic ns, the emulator's tick"},
              "4 ms", "what the emulated robot did"),
    _ros1_doc(CRANE_TRUTH_TOPIC, "rcbench/CraneTruth", CRANE_TRUTH,
              "the crane emulator's truth (decoded /emulator/crane/truth): per axis commanded and actual speed\n"
              "and position (world frame: trolley x, bridge y, hoist z); state = CraneState, faults = FaultBits",
              {"t_ns": "monotonic ns, the emulator's tick"}, "4 ms", "what the emulated crane did"),
    *_CAN_TOPICS,
    Topic(LOG_TOPIC, "foxglove.Log", "jsonschema", "json", json.dumps(FOXGLOVE_LOG_SCHEMA), rate="events",
          purpose="every event with a UTC timestamp (Log panel)"),
    _protobuf(SCENE_TRANSFORMS, "foxglove.FrameTransforms", "30 Hz", "world, trolley, rope, payload, flange frames"),
    _protobuf(SCENE_UPDATE, "foxglove.SceneUpdate", "30 Hz", "3D scene: rail, trolley, rope, payload, flange, force"),
)

TOPICS: tuple[Topic, ...] = tuple([
    _ros1("/control/cycle", "rcbench/ControlCycle", CONTROL_CYCLE),
    _ros1("/control/timing", "rcbench/ControlTiming", CONTROL_TIMING),
    _wire("/wire/udp/tx"), _wire("/wire/udp/rx"), _wire("/wire/can/tx"), _wire("/wire/can/rx"),
    _json("/trial", TRIAL_SCHEMA),
    _json("/events", FOXGLOVE_LOG_SCHEMA),
    _ros1("/plant/truth", "rcbench/PlantTruth", PLANT_TRUTH),
    _ros1("/plant/contact_force", "rcbench/ContactForce", CONTACT_FORCE),
    _ros1("/emulator/iiwa/ee_position", "rcbench/EePosition", EE_POSITION),
    _ros1("/emulator/crane/trolley_position", "rcbench/TrolleyPosition", TROLLEY_POSITION),
    *[t for name in EMULATOR_NAMES for t in _emulator_topics(name)],
    _raw("/zenoh/other"),
    _json("/bench/witness", WITNESS_SCHEMA),
    *DECODED_TOPICS,
])
TOPIC_BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}
#: Small integer id of each topic on the recorder's pipe (index in TOPICS).
TOPIC_ID: dict[str, int] = {t.name: i for i, t in enumerate(TOPICS)}
#: Topics recorded from the harness itself (registered in the file before any message).
HARNESS_TOPICS = ("/control/cycle", "/control/timing", "/wire/udp/tx", "/wire/udp/rx", "/wire/can/tx",
                  "/wire/can/rx", "/trial", "/events")


def topic_for_key(bench: str, key: str) -> str:
    """The recording topic of a Zenoh sample on ``key`` (under ``rcbench/<bench>/``)."""
    prefix = f"rcbench/{bench}/"
    rest = key[len(prefix):] if key.startswith(prefix) else None
    special = {"plant/truth": "/plant/truth", "plant/contact_force": "/plant/contact_force",
               "iiwa/ee_position": "/emulator/iiwa/ee_position",
               "crane/trolley_position": "/emulator/crane/trolley_position"}
    if rest is None:
        return "/zenoh/other"
    if rest in special:
        return special[rest]
    parts = rest.split("/")
    if len(parts) >= 2 and parts[0] in EMULATOR_NAMES:
        suffix = "_".join(parts[1:])           # wire/rx -> wire_rx
        name = f"/emulator/{parts[0]}/{suffix}"
        if name in TOPIC_BY_NAME:
            return name
    return "/zenoh/other"


# --- encoders (used by the recorder, and by tests/benchmarks that build recordings) -------------------

_U32 = struct.Struct("<I")


def encode_wire(t_ns: int, ident: int, digest: int, data: bytes) -> bytes:
    """A ``rcbench/WireRecord`` message."""
    return WIRE_PREFIX.pack(t_ns, ident, digest) + _U32.pack(len(data)) + data


def encode_raw(key: str, data: bytes) -> bytes:
    """A ``rcbench/RawSample`` message (ROS 1 string = uint32 length + bytes)."""
    k = key.encode()
    return _U32.pack(len(k)) + k + _U32.pack(len(data)) + data


def foxglove_log(t_ns: int, level: int | str, message: str, name: str, file: str = "", line: int = 0) -> bytes:
    """A ``foxglove.Log`` JSON message; ``t_ns`` becomes {sec, nsec}."""
    if isinstance(level, str):
        level = LOG_LEVELS.get(level.lower(), 0)
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return json.dumps({"timestamp": {"sec": sec, "nsec": nsec}, "level": int(level), "message": message,
                       "name": name, "file": file, "line": int(line)}, default=str).encode()


def emulator_event_to_log(payload: bytes, emulator: str, receive_ns: int) -> bytes:
    """Turn an emulator's JSON event (``{"t_ns", "level", "emulator", "message", ...}``, see
    ``emulators/base.py``) into a ``foxglove.Log``; extra fields go into the message as JSON."""
    try:
        body = json.loads(payload)
        if not isinstance(body, dict):
            raise ValueError("not an object")
    except ValueError:
        return foxglove_log(receive_ns, "warning", f"undecodable event: {payload[:200]!r}", emulator)
    t_ns = body.pop("t_ns", receive_ns)
    level = body.pop("level", "info")
    name = str(body.pop("emulator", emulator))
    message = str(body.pop("message", ""))
    if body:
        message = f"{message} {json.dumps(body, default=str, sort_keys=True)}"
    return foxglove_log(t_ns if isinstance(t_ns, int) else receive_ns, level, message, name)
