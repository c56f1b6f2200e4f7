"""Bad input, in-process (issue 5): every decoder of rcbench fuzzed with arbitrary and mutated input.

The contract (design.md §5) checked here for each decoder: it returns a valid value -- every float finite,
every field in its range -- or raises its typed error, a ``ValueError`` subclass.  Never anything
else, and never a value with a non-finite field.

* Hypothesis feeds arbitrary bytes/text (``derandomize``: the same examples on every run).
* A byte-level mutation fuzzer (:class:`Mutator`, seeded, a few thousand cases per codec) starts
  from valid encodings: bit flips, truncation, extension, splices of two encodings, random bytes,
  and NaN/inf bit patterns at every float offset -- the cases a random byte string almost never hits.
* A line-level mutation fuzzer does the same for the suite and bench TOML files.
* Encoders refuse non-finite or out-of-range input.

No sockets, no processes: this file runs in a few seconds.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import random
import re
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rcbench.emulators.base import decode_json_object
from rcbench.emulators.faults import FaultSettings
from rcbench.emulators.plant import PlantEmulator
from rcbench.harness.recording import schema
from rcbench.harness.commands.simulate import SIM_SAMPLE
from rcbench.harness.verdict.suite import Suite, SuiteError, load_bench, parse_suite
from rcbench.protocols import backplane, crane, iiwa
from rcbench.protocols.backplane import BackplaneConfig, SampleLayout
from rcbench.protocols.crane import CraneFrameError, CraneState, FaultBits, LimitBits
from rcbench.protocols.iiwa import CartesianPose, IiwaDecodeError, IiwaState

FUZZ = settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
MUTATIONS_PER_CODEC = 3000

#: IEEE-754 binary64 bit patterns that are not finite: quiet/signalling/negative NaNs with various
#: payloads, and both infinities.
NON_FINITE_PATTERNS = tuple(struct.pack("<Q", bits) for bits in (
    0x7FF8000000000000, 0xFFF8000000000000, 0x7FF0000000000001, 0x7FF4000000000000,
    0x7FFFFFFFFFFFFFFF, 0xFFFFFFFFFFFFFFFF, 0x7FF0000000000000, 0xFFF0000000000000))


def contract(decode, data, error_type, check):
    """``decode(data)``: a value that passes ``check``, or ``error_type`` (a ValueError); returns either."""
    try:
        value = decode(data)
    except error_type as exc:
        assert isinstance(exc, ValueError)
        return exc
    check(value)
    return value


def all_finite(values) -> bool:
    return all(math.isfinite(v) for v in values if isinstance(v, float))


# --- checks of decoded values ------------------------------------------------------------------------

def check_pose(pose: CartesianPose) -> None:
    assert isinstance(pose, CartesianPose) and pose.is_finite()


def check_state(state: IiwaState) -> None:
    assert isinstance(state, IiwaState) and len(state.as_tuple()) == 27 and all_finite(state.as_tuple())


def check_crane_command(cmd: crane.CraneCommand) -> None:
    assert all(isinstance(r, int) and crane.REF_RAW_MIN <= r <= crane.REF_RAW_MAX for r in cmd.refs)
    assert isinstance(cmd.enable, bool) and 0 <= cmd.counter < crane.COUNTER_MODULO
    assert isinstance(cmd.run, bool) and isinstance(cmd.fault_reset, bool)


def check_crane_status(status: crane.CraneStatus) -> None:
    assert isinstance(status.state, CraneState) and isinstance(status.faults, FaultBits)
    assert isinstance(status.limits, LimitBits)
    assert 0 <= status.crc_errors <= 255 and 0 <= status.stale_errors <= 255
    assert isinstance(status.enable_active, bool) and 0 <= status.counter < crane.COUNTER_MODULO
    assert all(isinstance(getattr(status, attr), bool) for attr in crane.STATUS_FLAG_SIGNALS)
    assert 0 <= status.interface_version <= crane.INTERFACE_VERSION_MAX


def check_feedback(frame: crane.FeedbackFrame) -> None:
    assert frame.can_id in crane.FEEDBACK_IDS and 0 <= frame.counter < crane.COUNTER_MODULO
    axes = frame.axes_mm()
    assert set(axes) == ({"bridge", "trolley"} if frame.can_id == crane.POSITION_BT_ID else {"hoist"})
    limit_mm = crane.POSITION_LIMIT_M * 1000.0 + 1e-6
    assert all(math.isfinite(v) and abs(v) <= limit_mm for v in axes.values())


def check_layout(layout: SampleLayout):
    def check(values: tuple) -> None:
        assert len(values) == len(layout.fields)
        if layout.finite:
            assert all_finite(values)
    return check


# --- 1. hypothesis: arbitrary bytes ------------------------------------------------------------------

@FUZZ
@given(st.one_of(st.binary(max_size=400), st.binary(min_size=48, max_size=48), st.binary(min_size=216, max_size=216)))
def test_iiwa_decoders_on_arbitrary_bytes(data):
    contract(iiwa.decode_command, data, IiwaDecodeError, check_pose)
    contract(iiwa.decode_state, data, IiwaDecodeError, check_state)


def crc_sealed(body7: bytes) -> bytes:
    return body7 + bytes([crane.crc8(body7)])


#: raw frames: arbitrary length, or DLC 8 with a correct CRC (so the signal decoding is reached too)
crane_frames = st.one_of(st.binary(max_size=16), st.binary(min_size=7, max_size=7).map(crc_sealed))


@FUZZ
@given(crane_frames, st.integers(0, 0x1FFFFFFF))
def test_crane_decoders_on_arbitrary_frames(data, can_id):
    contract(crane.decode_command, data, CraneFrameError, check_crane_command)
    contract(crane.decode_status, data, CraneFrameError, check_crane_status)
    for frame_id in (can_id, *sorted(crane.FEEDBACK_IDS)):
        contract(functools.partial(crane.decode_feedback, frame_id), data, CraneFrameError, check_feedback)


#: every fixed layout that crosses a process boundary: the backplane's physics samples, the
#: emulators' truth and wire telemetry, the harness recording's own layouts, the simulation sample
LAYOUTS = [backplane.EE_POSITION, backplane.TROLLEY_POSITION, backplane.CONTACT_FORCE, backplane.PLANT_TRUTH,
           backplane.WIRE_EVENT, iiwa.IIWA_TRUTH, crane.CRANE_TRUTH, schema.CONTROL_CYCLE,
           schema.CONTROL_TIMING, schema.WIRE_PREFIX, SIM_SAMPLE]


@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda layout: layout.name)
@FUZZ
@given(data=st.data())
def test_every_sample_layout_unpack_on_arbitrary_bytes(layout, data):
    size = data.draw(st.sampled_from([layout.size, layout.size - 1, layout.size + 1, 0]) | st.integers(0, 300))
    payload = data.draw(st.binary(min_size=max(size, 0), max_size=max(size, 0)))
    contract(layout.unpack, payload, ValueError, check_layout(layout))


def test_only_the_harness_cycle_layout_carries_nan_on_purpose():
    # NaN = "not known yet" in a control cycle (before the first state / crane feedback); every
    # backplane sample must be finite.
    assert [layout.name for layout in LAYOUTS if not layout.finite] == ["control_cycle"]


# --- JSON on the fault and control keys ----------------------------------------------------------------

FAULT_FIELDS = [f.name for f in dataclasses.fields(FaultSettings)]
json_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.integers(-10**400, 10**400),
                         st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
json_values = st.recursive(json_scalars, lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=8)


def check_fault_settings(faults: FaultSettings) -> None:
    for f in dataclasses.fields(faults):
        value = getattr(faults, f.name)
        if f.type in ("bool", bool):
            assert isinstance(value, bool)
        else:
            assert not isinstance(value, bool) and math.isfinite(value)
            assert value >= 0 or f.name == "force_bias_N"
    assert faults.loss_pct <= 100 and faults.duplicate_pct <= 100


@FUZZ
@given(st.dictionaries(st.sampled_from(FAULT_FIELDS) | st.text(max_size=10), json_values, max_size=4))
def test_fault_settings_updated_with_arbitrary_json_values(changes):
    contract(FaultSettings().updated, changes, ValueError, check_fault_settings)


#: JSON texts: arbitrary bytes, arbitrary JSON documents, fault objects, and nesting deeper than the parser's stack
json_payloads = st.one_of(
    st.binary(max_size=64),
    json_values.map(lambda v: json.dumps(v).encode()),
    st.dictionaries(st.sampled_from(FAULT_FIELDS), json_values, max_size=3).map(lambda v: json.dumps(v).encode()),
    st.integers(1, 200_000).map(lambda n: b"[" * n + b"]" * n),
    st.integers(1, 200_000).map(lambda n: b'{"loss_pct": ' + b"[" * n + b"]" * n + b"}"),
    st.just(b'{"loss_pct": 1' + b"0" * 400 + b"}"),
)


class FakeSubscriber:
    """Stands in for a Zenoh FIFO subscriber: ``try_recv()`` hands out the queued payloads as samples."""

    class _Payload:
        def __init__(self, data: bytes) -> None:
            self._data = data

        def to_bytes(self) -> bytes:
            return self._data

    class _Sample:
        def __init__(self, data: bytes) -> None:
            self.payload = FakeSubscriber._Payload(data)

    def __init__(self, payloads) -> None:
        self.queue = [self._Sample(p) for p in payloads]

    def try_recv(self):
        return self.queue.pop(0) if self.queue else None


def offline_plant() -> PlantEmulator:
    """An emulator object without a backplane session (event() then only logs)."""
    return PlantEmulator(BackplaneConfig(bench="fuzz-offline", base_port=17990))


@FUZZ
@given(st.lists(json_payloads, min_size=1, max_size=4))
def test_fault_and_control_keys_take_arbitrary_payloads(payloads):
    """The emulator base's fault-key handler and the plant's control-key handler, on the same payloads:
    a valid update is applied, anything else rejected and counted; never an exception."""
    emulator = offline_plant()
    for payload in payloads:
        try:
            expected = FaultSettings().updated(decode_json_object(payload, "fault update"))
        except ValueError:
            expected = None
        before = emulator.faults
        emulator._fault_sub = FakeSubscriber([payload])
        emulator._poll_faults()
        check_fault_settings(emulator.faults)
        if expected is None:
            assert emulator.faults == before
        else:
            assert emulator.faults == dataclasses.replace(before, **{k: getattr(expected, k) for k in
                                                                     json.loads(payload)})
    emulator._subs["control"] = FakeSubscriber(payloads)
    emulator._poll_control()
    valid = [p for p in payloads if _is_align_command(p)]
    assert emulator.rejected_controls == len(payloads) - len(valid)
    assert emulator._align_requested == any(json.loads(p).get("align") for p in valid)


def _is_align_command(payload: bytes) -> bool:
    try:
        value = json.loads(payload)
    except (ValueError, RecursionError):
        return False
    return isinstance(value, dict) and set(value) <= {"align"} and isinstance(value.get("align", False), bool)


def test_json_nested_deeper_than_the_parser_is_a_value_error():
    for payload in (b"[" * 100_000, b'{"align": ' + b"[" * 100_000):
        with pytest.raises(ValueError, match="nested too deeply"):
            decode_json_object(payload, "fault update")
    with pytest.raises(ValueError, match="loss_pct"):      # an int beyond the float range
        FaultSettings().updated({"loss_pct": 10**400})


# --- 2. byte-level mutation fuzzer ---------------------------------------------------------------------

class Mutator:
    """Seeded mutations of valid encodings.  ``float_offsets``: where float64 fields start."""

    def __init__(self, seed: int, valid: list[bytes], float_offsets: list[int]) -> None:
        self.rng = random.Random(seed)
        self.valid = valid
        self.float_offsets = float_offsets

    def cases(self, n: int):
        """``n`` (kind, bytes) pairs; kind names the mutation, for the stronger per-kind assertions."""
        ops = [self.bit_flips, self.truncate, self.extend, self.splice, self.overwrite, self.non_finite]
        for _ in range(n):
            op = self.rng.choice(ops)
            yield op.__name__, op(bytearray(self.rng.choice(self.valid)))

    def bit_flips(self, data: bytearray) -> bytes:
        for bit in self.rng.sample(range(len(data) * 8), self.rng.randint(1, 3)):
            data[bit // 8] ^= 1 << (bit % 8)
        return bytes(data)

    def truncate(self, data: bytearray) -> bytes:
        return bytes(data[:self.rng.randrange(len(data))])

    def extend(self, data: bytearray) -> bytes:
        return bytes(data) + self.rng.randbytes(self.rng.randint(1, 64))

    def splice(self, data: bytearray) -> bytes:
        other = self.rng.choice(self.valid)
        return bytes(data[:self.rng.randint(0, len(data))]) + other[self.rng.randint(0, len(other)):]

    def overwrite(self, data: bytearray) -> bytes:
        for _ in range(self.rng.randint(1, 4)):
            data[self.rng.randrange(len(data))] = self.rng.randrange(256)
        return bytes(data)

    def non_finite(self, data: bytearray) -> bytes:
        if not self.float_offsets:
            return self.overwrite(data)
        offset = self.rng.choice(self.float_offsets)
        data[offset:offset + 8] = self.rng.choice(NON_FINITE_PATTERNS)
        return bytes(data)


def finite_floats(rng: random.Random, n: int, scale: float = 1e3) -> list[float]:
    return [rng.uniform(-scale, scale) for _ in range(n)]


def iiwa_seeds(rng: random.Random) -> tuple[list[bytes], list[bytes]]:
    commands = [iiwa.encode_command(iiwa.HOME_POSE)] + [
        iiwa.encode_command(CartesianPose(*finite_floats(rng, 6))) for _ in range(8)]
    states = [iiwa.encode_state(IiwaState(*(finite_floats(rng, n) for n in (7, 7, 7, 6)))) for _ in range(8)]
    return commands, states


def test_iiwa_mutations_of_valid_datagrams():
    commands, states = iiwa_seeds(random.Random(5))
    for decode, seeds, size, fields, check in ((iiwa.decode_command, commands, 48, iiwa.COMMAND_FIELDS, check_pose),
                                                (iiwa.decode_state, states, 216, iiwa.STATE_FIELDS, check_state)):
        outcomes = {"valid": 0, "length": 0, "non_finite": 0}
        for kind, data in Mutator(11, seeds, list(range(0, size, 8))).cases(MUTATIONS_PER_CODEC):
            result = contract(decode, data, IiwaDecodeError, check)
            if len(data) != size:
                assert isinstance(result, IiwaDecodeError) and result.reason == "length"
            if kind == "non_finite":
                assert isinstance(result, IiwaDecodeError) and result.reason == "non_finite"
                assert result.field in fields and result.field in str(result)
            outcomes[result.reason if isinstance(result, IiwaDecodeError) else "valid"] += 1
        assert all(outcomes.values()), outcomes     # every outcome was exercised
        # and exhaustively: every non-finite pattern at every float offset of every seed
        for seed in seeds:
            for offset in range(0, size, 8):
                for pattern in NON_FINITE_PATTERNS:
                    data = seed[:offset] + pattern + seed[offset + 8:]
                    with pytest.raises(IiwaDecodeError) as err:
                        decode(data)
                    assert err.value.reason == "non_finite" and err.value.field == fields[offset // 8]


CRANE_DECODERS = {
    "command": (crane.decode_command, check_crane_command),
    "status": (crane.decode_status, check_crane_status),
    "bt": (lambda d: crane.decode_feedback(crane.POSITION_BT_ID, d), check_feedback),
    "h": (lambda d: crane.decode_feedback(crane.POSITION_H_ID, d), check_feedback),
}


def crane_seeds(which: str, rng: random.Random) -> list[bytes]:
    if which == "command":
        return [crane.encode_command(rng.randint(-32768, 32767), rng.randint(-32768, 32767),
                                     rng.randint(-32768, 32767), rng.random() < 0.5, rng.randrange(16))
                for _ in range(8)]
    if which == "status":
        return [crane.encode_status(crane.CraneStatus(rng.choice(list(CraneState)), FaultBits(rng.randrange(64)),
                                                      LimitBits(rng.randrange(64)), rng.randrange(256),
                                                      rng.randrange(256), rng.random() < 0.5, rng.randrange(16)))
                for _ in range(8)]
    index = 0 if which == "bt" else 1
    return [crane.encode_feedback(crane.CranePosition(*finite_floats(rng, 3, 9e4), rng.randrange(16)))[index][1]
            for _ in range(8)]


@pytest.mark.parametrize("which", CRANE_DECODERS)
def test_crane_mutations_of_valid_frames(which):
    decode, check = CRANE_DECODERS[which]
    seeds = crane_seeds(which, random.Random(7))
    outcomes: dict[str, int] = {}
    for _kind, data in Mutator(13, seeds, []).cases(MUTATIONS_PER_CODEC):
        result = contract(decode, data, CraneFrameError, check)
        reason = result.reason if isinstance(result, CraneFrameError) else "valid"
        if len(data) != crane.FRAME_LENGTH:
            assert reason == "length"
        outcomes[reason] = outcomes.get(reason, 0) + 1
    assert outcomes.get("crc", 0) > 0 and outcomes.get("length", 0) > 0, outcomes
    # CRC-8/SAE-J1850 over the 64-bit frame detects every single and every double bit error
    for seed in seeds[:2]:
        for a in range(64):
            for b in range(a, 64):
                data = bytearray(seed)
                data[a // 8] ^= 1 << (a % 8)
                if b != a:
                    data[b // 8] ^= 1 << (b % 8)
                with pytest.raises(CraneFrameError) as err:
                    decode(bytes(data))
                assert err.value.reason == "crc"


def float_offsets(layout: SampleLayout) -> list[tuple[int, str]]:
    """(byte offset, field name) of every float64 field of ``layout``."""
    out, offset = [], 0
    for name, code in layout.fields:
        if code == "d":
            out.append((offset, name))
        offset += struct.calcsize("<" + code)
    return out


def layout_seed(layout: SampleLayout, rng: random.Random) -> bytes:
    values = []
    for _, code in layout.fields:
        if code in "fd":
            values.append(rng.uniform(-10.0, 10.0))
        else:
            bits = struct.calcsize(code) * 8
            signed = code.islower()
            values.append(rng.randrange(-(1 << (bits - 1)), 1 << (bits - 1)) if signed else rng.randrange(1 << bits))
    return layout.pack(*values)


@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda layout: layout.name)
def test_sample_layout_mutations(layout):
    rng = random.Random(17)
    seeds = [layout_seed(layout, rng) for _ in range(4)]
    offsets = float_offsets(layout)
    for _kind, data in Mutator(19, seeds, [o for o, _ in offsets]).cases(MUTATIONS_PER_CODEC // 3):
        result = contract(layout.unpack, data, ValueError, check_layout(layout))
        if len(data) != layout.size:
            assert isinstance(result, ValueError) and "bytes" in str(result)
    for offset, name in offsets:
        for pattern in NON_FINITE_PATTERNS:
            data = seeds[0][:offset] + pattern + seeds[0][offset + 8:]
            if layout.finite:
                with pytest.raises(ValueError, match=f"field {re.escape(name)} is not finite"):
                    layout.unpack(data)
            else:
                assert not math.isfinite(layout.unpack(data)[layout.names.index(name)])


# --- TOML: the suite and bench loaders ------------------------------------------------------------------

SHORT_SUITE = Path(__file__).parents[1] / "data" / "short_suite.toml"
EXAMPLE_BENCH = Path(__file__).parents[2] / "harness" / "benches" / "example_real.toml"
TOML_VALUES = ["nan", "inf", "-inf", "+inf", "-1", "0", "-0.0", "1e400", "1" + "0" * 400, "-" + "9" * 30, '"abc"',
               '""', "[]", "{}", "true", "1979-05-27", "07:32:00", "5e-324", "1.7976931348623157e308", "0x7FFF",
               "[1, 2]", "{ max = nan, source = \"x\" }", "{ min = 5, max = 1, source = \"x\" }",
               "{ max = -1, source = \"\" }", "{ max = 1e400, source = \"x\" }", "[" * 3000 + "]" * 3000,
               '"127.0.0.1.5"', '"::1"', '"socketcan:"', '"udp_multicast:127.0.0.9:1"', "70000", "65535"]


def toml_mutations(text: str, seed: int, n: int):
    """``n`` mutated versions of ``text``: values replaced, lines dropped/duplicated/swapped, garbage lines,
    a cut at any character."""
    rng = random.Random(seed)
    lines = text.splitlines()
    assignments = [i for i, line in enumerate(lines) if re.match(r"^\s*[A-Za-z_]+\s*=", line)]
    for _ in range(n):
        out = list(lines)
        for _ in range(rng.randint(1, 3)):
            op = rng.randrange(6)
            i = rng.choice(assignments)
            if op <= 1:
                out[i] = out[i].split("=", 1)[0] + "= " + rng.choice(TOML_VALUES)
            elif op == 2:
                out[i] = ""
            elif op == 3:
                out.insert(i, out[i])                   # duplicate key
            elif op == 4:
                j = rng.randrange(len(out))
                out[i], out[j] = out[j], out[i]
            else:
                out.insert(rng.randrange(len(out)), rng.choice(["[robot]", "[[trial]]", "x = 1", "=", "[", "\x00"]))
        mutated = "\n".join(out)
        if rng.random() < 0.1:
            mutated = mutated[:rng.randrange(len(mutated))]
        yield mutated


def check_suite(suite: Suite) -> None:
    """Every number the suite hands to the runtime is finite."""
    def walk(value):
        if dataclasses.is_dataclass(value):
            for f in dataclasses.fields(value):
                if f.name != "source_text":
                    walk(getattr(value, f.name))
        elif isinstance(value, (tuple, list)):
            for v in value:
                walk(v)
        elif isinstance(value, dict):
            for v in value.values():
                walk(v)
        elif isinstance(value, float):
            assert math.isfinite(value)
    walk(suite)
    assert suite.trials and suite.supervisor.x_min_m < suite.supervisor.x_max_m


def test_suite_loader_mutations():
    text = SHORT_SUITE.read_text()
    outcomes = {"valid": 0, "error": 0}
    for mutated in toml_mutations(text, 23, 1500):
        result = contract(parse_suite, mutated, SuiteError, check_suite)
        outcomes["error" if isinstance(result, SuiteError) else "valid"] += 1
    assert outcomes["valid"] > 50 and outcomes["error"] > 500, outcomes


@FUZZ
@given(st.text(max_size=200) | st.text(alphabet="[]{}=\"'.#\n ab1", max_size=200))
def test_suite_loader_on_arbitrary_text(text):
    contract(parse_suite, text, SuiteError, check_suite)


def check_bench(bench) -> None:
    import ipaddress

    from rcbench.protocols.canbus import parse_channel_spec

    ipaddress.ip_address(bench.robot_ip)
    ipaddress.ip_address(bench.pc_ip)
    assert 1 <= bench.robot_port <= 65535 and 1 <= bench.pc_port <= 65535
    parse_channel_spec(bench.crane_channel)
    assert all(math.isfinite(v) and v > 0 for v in bench.rated_speed_mps.values())


def test_bench_loader_mutations(tmp_path):
    path = tmp_path / "bench.toml"
    outcomes = {"valid": 0, "error": 0}
    for mutated in toml_mutations(EXAMPLE_BENCH.read_text(), 29, 600):
        path.write_text(mutated, encoding="utf-8")
        result = contract(load_bench, path, SuiteError, check_bench)
        outcomes["error" if isinstance(result, SuiteError) else "valid"] += 1
    assert outcomes["valid"] > 0 and outcomes["error"] > 200, outcomes      # both outcomes exercised
    path.write_bytes(b"[robot]\nip = \"\xff\xfe\"\n")           # not UTF-8
    with pytest.raises(SuiteError, match="not UTF-8"):
        load_bench(path)


# --- encoders refuse what the decoders would reject -----------------------------------------------------

@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_iiwa_state_encoder_refuses_non_finite_fields(bad):
    for i, name in enumerate(iiwa.STATE_FIELDS):
        values = [0.0] * 27
        values[i] = bad
        state = IiwaState(values[0:7], values[7:14], values[14:21], values[21:27])
        with pytest.raises(ValueError, match=re.escape(name)):
            iiwa.encode_state(state)
    with pytest.raises((ValueError, TypeError)):
        IiwaState(["x"] * 7, [0.0] * 7, [0.0] * 7, [0.0] * 6)


@pytest.mark.parametrize("call", [
    lambda: crane.encode_command(0, None, 0, True, 0),
    lambda: crane.encode_command(0, "5", 0, True, 0),
    lambda: crane.encode_command(0, 0, 0, True, 1.0),
    lambda: crane.encode_command(0, 0, 0, True, None),
    lambda: crane.encode_status(crane.CraneStatus(CraneState.READY, FaultBits.NONE, LimitBits.NONE, 0, 0, True, 16)),
    lambda: crane.encode_feedback(crane.CranePosition(0.0, math.inf, 0.0, 0)),
    lambda: crane.encode_feedback(crane.CranePosition(0.0, 0.0, -math.inf, 0)),
    lambda: crane.encode_feedback(crane.CranePosition(0.0, 0.0, 0.0, 99)),
    lambda: crane.speed_to_ref(0.1, math.nan),
    lambda: crane.speed_to_ref(0.1, -0.5),
    lambda: crane.speed_to_ref(0.1, math.inf),
    lambda: crane.position_to_raw(math.nan),
], ids=["ref-None", "ref-str", "counter-float", "counter-None", "status-counter-16", "feedback-inf",
        "feedback-minus-inf", "feedback-counter-99", "rated-nan", "rated-negative", "rated-inf", "position-nan"])
def test_crane_encoders_refuse_unencodable_input(call):
    with pytest.raises(ValueError):
        call()
