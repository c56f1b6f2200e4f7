"""Decoded channels, made in the recorder's **writer process** (never on the control thread) beside the raw
records they come from (which stay byte-exact):

* ``/iiwa/command``, ``/iiwa/state``: the iiwa datagrams as fields in SI units (the wrench in the robot's
  sign and in the scheme's);
* ``/crane/can/<Message>``: every CAN frame decoded with ``crane.dbc`` (physical values, DBC units in the
  field names, ``crc_ok``);
* ``/iiwa/truth``, ``/crane/truth``: the emulators' truth blobs with their layouts;
* ``/log``: every event as ``foxglove.Log`` with a wall-clock (UTC) timestamp, for Foxglove's Log panel
  (``/events`` keeps the monotonic one);
* ``/scene/transforms``, ``/scene/entities``: ``foxglove.FrameTransforms`` / ``foxglove.SceneUpdate`` at
  ~30 Hz from ``/control/cycle`` (and ``/plant/truth`` where recorded): world, trolley, rope, payload, flange
  and the contact-force arrow.  Encoded by the Foxglove SDK (protobuf); left out if it is not installed.
"""

from __future__ import annotations

import json
import logging
import math
import struct
from typing import Iterator

from rcbench.harness.recording import schema as rs
from rcbench.protocols.backplane import PLANT_TRUTH
from rcbench.protocols.crane import CRANE_TRUTH, crc8
from rcbench.protocols.iiwa import IIWA_TRUTH

log = logging.getLogger("rcbench.harness.recording.decode")

_COMMAND = struct.Struct("<6d")
_STATE = struct.Struct("<27d")
Decoded = Iterator[tuple[str, int, bytes]]       # (topic, t_ns monotonic, payload)
#: Scene geometry (m): the rail's height above the floor is the rope length plus this.
RAIL_CLEARANCE_M = 0.6
PAYLOAD_DIAMETER_M = 0.1
FORCE_ARROW_M_PER_N = 0.005


def decode_iiwa_command(t_ns: int, data: bytes) -> bytes | None:
    if len(data) != rs.IIWA_COMMAND_SIZE:
        return None
    x, y, z, a, b, c = _COMMAND.unpack(data)
    return rs.IIWA_COMMAND.pack(t_ns, x / 1000.0, y / 1000.0, z / 1000.0, a, b, c)


def decode_iiwa_state(t_ns: int, data: bytes) -> bytes | None:
    if len(data) != rs.IIWA_STATE_SIZE:
        return None
    v = _STATE.unpack(data)
    return rs.IIWA_STATE.pack(t_ns, *v, *(-w for w in v[21:27]))   # scheme sign: -wrench (protocols.iiwa)


def decode_can(t_ns: int, can_id: int, data: bytes) -> tuple[str, bytes] | None:
    entry = rs.CAN_DECODED.get(can_id)
    if entry is None:
        return None
    topic, msg, layout = entry
    if len(data) != msg.length:
        return None
    try:
        signals = msg.decode(data, decode_choices=False, scaling=True)
    except Exception:               # a frame the DBC cannot decode stays raw only
        return None
    crc_ok = int(crc8(data[:7]) == data[7])
    return topic, layout.pack(t_ns, *(float(signals[sig.name]) for sig in msg.signals), crc_ok)


def log_with_utc(payload: bytes, offset_ns: int) -> bytes | None:
    """A ``foxglove.Log`` JSON payload whose monotonic timestamp is moved to UTC."""
    try:
        body = json.loads(payload)
        ts = body["timestamp"]
        sec, nsec = divmod(int(ts["sec"]) * 1_000_000_000 + int(ts["nsec"]) + offset_ns, 1_000_000_000)
    except (ValueError, KeyError, TypeError):
        return None
    body["timestamp"] = {"sec": sec, "nsec": nsec}
    return json.dumps(body).encode()


class Scene:
    """The 3D scene from the latest cycle (and plant truth): frames and entities, protobuf by the SDK."""

    def __init__(self, rope_m: float) -> None:
        import foxglove.messages as fm

        self.fm = fm
        self.rope_m = rope_m
        self.rail_z_m = rope_m + RAIL_CLEARANCE_M
        self.truth: tuple | None = None
        self.next_ns = 0

    def plant_truth(self, payload: bytes) -> None:
        if len(payload) == PLANT_TRUTH.size:
            self.truth = PLANT_TRUTH._struct.unpack(payload)

    def due(self, t_ns: int) -> bool:
        if t_ns < self.next_ns:
            return False
        self.next_ns = max(self.next_ns + rs.SCENE_PERIOD_NS, t_ns)
        return True

    def messages(self, t_ns: int, utc_ns: int, cycle: tuple) -> list[tuple[str, bytes]]:
        fm = self.fm
        names = rs.CONTROL_CYCLE.names
        c = dict(zip(names, cycle))
        x_r, x_c, force = c["x_r_m"], c["x_c_m"], c["force_N"]
        force = force if math.isfinite(force) else 0.0
        sway = 0.0                        # real hardware (no plant truth): the payload hangs below the trolley
        if self.truth is not None:        # (t_ns, payload_x, payload_z, sway, rate, trolley_x, ee_x, contact)
            sway, x_c, x_r = self.truth[3], self.truth[5], self.truth[6]
        dx, dz = self.rope_m * math.sin(sway), -self.rope_m * math.cos(sway)
        if not all(math.isfinite(v) for v in (x_r, x_c, dx, dz)):
            return []
        stamp = fm.Timestamp(sec=utc_ns // 1_000_000_000, nsec=utc_ns % 1_000_000_000)
        ident = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

        def tf(parent, child, x, y, z, q=ident):
            return fm.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                                     translation=fm.Vector3(x=x, y=y, z=z), rotation=q)

        payload_z = self.rail_z_m + dz
        transforms = fm.FrameTransforms(transforms=[
            tf("world", "trolley", x_c, 0.0, self.rail_z_m),
            tf("trolley", "payload", dx, 0.0, dz),
            tf("world", "flange", x_r, 0.0, payload_z),
        ])
        color = lambda r, g, b, a=1.0: fm.Color(r=r, g=g, b=b, a=a)  # noqa: E731

        def pose(x=0.0, y=0.0, z=0.0, q=ident):
            return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=q)

        def entity(eid, frame, **prims):
            return fm.SceneEntity(timestamp=stamp, frame_id=frame, id=eid, frame_locked=True, **prims)

        along_x = fm.Quaternion(x=0.0, y=math.sqrt(0.5), z=0.0, w=math.sqrt(0.5))   # cylinder axis z -> x
        arrow_q = ident if force >= 0 else fm.Quaternion(x=0.0, y=0.0, z=1.0, w=0.0)
        length = max(abs(force) * FORCE_ARROW_M_PER_N, 1e-3)
        rail_len = 6.0
        update = fm.SceneUpdate(entities=[
            entity("rail", "world", cubes=[fm.CubePrimitive(pose=pose(x_c, 0.0, self.rail_z_m + 0.08),
                                                            size=fm.Vector3(x=rail_len, y=0.06, z=0.06),
                                                            color=color(0.6, 0.6, 0.6))]),
            entity("trolley", "trolley", cubes=[fm.CubePrimitive(pose=pose(0.0, 0.0, 0.03),
                                                                 size=fm.Vector3(x=0.25, y=0.25, z=0.08),
                                                                 color=color(1.0, 0.6, 0.1))]),
            entity("rope", "trolley", lines=[fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip, pose=pose(), thickness=0.01, scale_invariant=False,
                points=[fm.Point3(x=0.0, y=0.0, z=0.0), fm.Point3(x=dx, y=0.0, z=dz)],
                color=color(0.1, 0.1, 0.1))]),
            entity("payload", "payload", spheres=[fm.SpherePrimitive(
                pose=pose(), size=fm.Vector3(x=PAYLOAD_DIAMETER_M, y=PAYLOAD_DIAMETER_M, z=PAYLOAD_DIAMETER_M),
                color=color(0.2, 0.4, 0.9))]),
            entity("flange", "flange", cylinders=[fm.CylinderPrimitive(
                pose=pose(q=along_x), size=fm.Vector3(x=0.08, y=0.08, z=0.06), bottom_scale=1.0, top_scale=1.0,
                color=color(0.3, 0.3, 0.3))]),
            entity("force", "flange", arrows=[fm.ArrowPrimitive(
                pose=pose(0.0, 0.0, 0.06, arrow_q), shaft_length=length, shaft_diameter=0.015,
                head_length=0.04, head_diameter=0.035, color=color(0.9, 0.1, 0.1))]),
        ])
        return [(rs.SCENE_TRANSFORMS, transforms.encode()), (rs.SCENE_UPDATE, update.encode())]


class Decoder:
    """Everything the writer process derives from what it records (see the module docstring)."""

    def __init__(self, rope_m: float = 0.5) -> None:
        try:
            self.scene: Scene | None = Scene(rope_m)
        except ImportError:
            log.info("foxglove-sdk not installed: no 3D scene topics")
            self.scene = None

    def wire(self, topic: str, t_ns: int, ident: int, data: bytes) -> Decoded:
        if topic == "/wire/udp/tx":
            out = decode_iiwa_command(t_ns, data)
            if out is not None:
                yield "/iiwa/command", t_ns, out
        elif topic == "/wire/udp/rx":
            out = decode_iiwa_state(t_ns, data)
            if out is not None:
                yield "/iiwa/state", t_ns, out
        else:
            can = decode_can(t_ns, ident, data)
            if can is not None:
                yield can[0], t_ns, can[1]

    def telemetry(self, topic: str, t_ns: int, payload: bytes) -> Decoded:
        """Emulator telemetry (Zenoh, or logged by the harness); ``payload`` as received (before the raw
        topics' key wrapping)."""
        if topic == "/emulator/iiwa/truth" and len(payload) == IIWA_TRUTH.size:
            yield rs.IIWA_TRUTH_TOPIC, t_ns, payload
        elif topic == "/emulator/crane/truth" and len(payload) == CRANE_TRUTH.size:
            yield rs.CRANE_TRUTH_TOPIC, t_ns, payload
        elif topic == "/plant/truth" and self.scene is not None:
            self.scene.plant_truth(payload)

    def cycle(self, t_ns: int, utc_ns: int, payload: bytes) -> Decoded:
        if self.scene is None or not self.scene.due(t_ns) or len(payload) != rs.CONTROL_CYCLE.size:
            return
        for topic, body in self.scene.messages(t_ns, utc_ns, rs.CONTROL_CYCLE._struct.unpack(payload)):
            yield topic, t_ns, body
