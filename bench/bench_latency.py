"""One-way latencies at the real rates (design.md §2.5, §9), each beside a bare-socket
baseline measured in the same run.

All processes of a host share CLOCK_MONOTONIC, so a send stamp of one process minus a receive stamp
of another is a one-way latency.

Phase 1 — the emulators (plant, iiwa, crane started as subprocesses by
``rcbench.emulators.launcher.EmulatorSet``), once with the iiwa's stock profile (state every 36 ms)
and once with the fast profile (4 ms).  A control loop in this process — PeriodicScheduler on a 2 ms
grid, SCHED_FIFO where permitted, garbage collector off, like the trial runtime — sends an absolute
pose every 4 ms (250 Hz) through ``IiwaClient`` and a CAN command every 10 ms through ``CraneClient``
(udp_multicast), polls both clients, and drains the emulators' wire telemetry from Zenoh FIFO channels
(``try_recv``, no Python callback).  Sends are matched to receives by payload digest
(``rcbench.harness.verdict.analysis.match_latency_ns``, as ``rcbench analyze`` does):

* harness -> iiwa (UDP commands): ``IiwaClient`` send stamp (just before ``sendto``) -> the iiwa's
  ``wire_rx`` stamp, which is the kernel's SO_TIMESTAMPNS arrival stamp;
* iiwa -> harness (UDP state): the iiwa's ``wire_tx`` stamp -> ``IiwaClient``'s kernel arrival stamp.
  The emulator stamps ``wire_tx`` at the start of the 1 ms tick that samples and sends the state (user
  space), so this figure includes the emulator's own work in that tick (inverse kinematics, wrench
  estimate) — the age of the state at arrival, not only the wire;
* harness -> crane (CAN frames): ``CraneClient`` send stamp (before ``bus.send``, which packs the frame
  with msgpack) -> the crane's ``wire_rx`` stamp (python-can's kernel SO_TIMESTAMPNS stamp).

Baseline, in the same loop and phase: a bare UDP peer process (no emulator work) gets a copy of every
command (stamped just before its own ``sendto``, kernel stamp on arrival) and sends 216-byte datagrams
at the iiwa's state period (stamped just before ``sendto``, kernel stamp on arrival here).

Phase 2 — the Zenoh backplane at 1 kHz between two processes: a publisher process stamps
``time.monotonic_ns()`` into each payload just before ``put``; this process receives with a FIFO
channel handler (blocking ``recv()``) and stamps on return — what an emulator reading the backplane
sees.  Measured with a default publisher (the emulators' telemetry) and an express publisher (the
plant's contact force).  Baseline: the same process pair over a bare UDP socket, stamped the same way.

    .venv/bin/python bench/bench_latency.py [--seconds 20] [--zenoh-seconds 8] [--json]

Ports (bench ranges): Zenoh base 17800/17810/17820, UDP 36000-36019, CAN multicast 43600.
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, emit, log, percentiles_us  # noqa: E402

BENCH = "bench-latency"
ZENOH_BASE_STOCK, ZENOH_BASE_FAST, ZENOH_BASE_PAIR = 17800, 17810, 17820
UDP_BASE = 36000                      # iiwa command +2, state +8; bare peer +10 (in), +11 (out)
CAN_PORT = 43600
LOOP_PERIOD_S = 0.002
COMMAND_EVERY = 2                     # 4 ms: 250 Hz, as the trial loop at period_s = 0.004
CAN_EVERY = 5                         # 10 ms: the crane command period (design.md §2.3)
WARMUP_S = 1.0                        # sends in the first second are not counted (routes settle)
STATE_PERIOD_S = {"stock": 0.036, "fast": 0.004}
_SEQ = struct.Struct("<qq")           # seq, send stamp (monotonic ns)
_PAIR = struct.Struct("<qqB")         # seq, send stamp, phase (0 warm-up, 1 measured, 2 end)
COMMAND_SIZE, STATE_SIZE = 48, 216

SCRIPT = "bench/bench_latency.py"


# --- the bare UDP peer (a subprocess: no emulator work, just the socket) -----------------------------

def udp_peer_main(args) -> int:
    """Receive datagrams (kernel stamps) on ``--listen`` and send 216-byte ones every ``--period-s`` to
    ``--reply-port``; on SIGTERM write {"rx": [[seq, t_ns], ...]} to ``--out``."""
    from rcbench.protocols.timestamps import enable_kernel_timestamps, recvfrom_stamped

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sock.bind(("127.0.0.1", args.listen))
    sock.setblocking(False)
    enable_kernel_timestamps(sock)
    rx: list[tuple[int, int]] = []
    period_ns = int(args.period_s * 1e9)
    next_send = time.monotonic_ns() + period_ns
    seq = 0
    pad = bytes(STATE_SIZE - _SEQ.size)
    print("ready", flush=True)
    while not stop.is_set():
        wait_s = max(0.0, (next_send - time.monotonic_ns()) / 1e9)
        readable, _, _ = select.select([sock], [], [], wait_s)
        if readable:
            while True:
                try:
                    data, _src, t_ns = recvfrom_stamped(sock, 2048)
                except (BlockingIOError, InterruptedError):
                    break
                if len(data) >= _SEQ.size:
                    rx.append((_SEQ.unpack_from(data)[0], t_ns))
        now = time.monotonic_ns()
        if now >= next_send:
            t = time.monotonic_ns()
            sock.sendto(_SEQ.pack(seq, t) + pad, ("127.0.0.1", args.reply_port))
            seq += 1
            next_send += period_ns
            if now - next_send > 10 * period_ns:
                next_send = now + period_ns
    Path(args.out).write_text(json.dumps({"rx": rx}))
    return 0


# --- a tap on the loopback device: the kernel's stamp of a datagram as it leaves the sender ------------

PACKET_OUTGOING = 4                   # <linux/if_packet.h>: sent by this host
SO_ATTACH_FILTER = 26
ETH_P_IP, ETH_P_ALL = 0x0800, 0x0003


def _udp_port_filter(port_a: int, port_b: int) -> bytes:
    """Classic BPF on an AF_PACKET SOCK_DGRAM socket (data starts at the IP header): accept UDP datagrams
    (first fragment) whose destination port is ``port_a`` or ``port_b``."""
    prog = [
        (0x28, 0, 0, 0xFFFFF000),    # ldh skb->protocol   (SKF_AD_OFF + SKF_AD_PROTOCOL)
        (0x15, 0, 9, ETH_P_IP),      # jeq #0x0800 (IPv4)  else drop
        (0x30, 0, 0, 9),             # ldb [9]             IP protocol
        (0x15, 0, 7, 17),            # jeq #17 (UDP)       else drop
        (0x28, 0, 0, 6),             # ldh [6]             flags + fragment offset
        (0x45, 5, 0, 0x1FFF),        # jset #0x1fff        a later fragment: drop
        (0xB1, 0, 0, 0),             # ldxb 4*([0]&0xf)    IP header length
        (0x48, 0, 0, 2),             # ldh [x+2]           UDP destination port
        (0x15, 1, 0, port_a),        # jeq port_a          accept
        (0x15, 0, 1, port_b),        # jeq port_b          accept, else drop
        (0x06, 0, 0, 0xFFFF),        # ret #65535
        (0x06, 0, 0, 0),             # ret #0
    ]
    return b"".join(struct.pack("HBBI", *ins) for ins in prog)


def open_lo_tap(port_a: int, port_b: int) -> socket.socket:
    """A packet socket on ``lo`` that receives the UDP datagrams to ``port_a``/``port_b`` with kernel
    stamps (SO_TIMESTAMPNS); both copies come through: PACKET_OUTGOING as the sender's datagram leaves,
    PACKET_HOST as it is looped back.  Raises OSError without CAP_NET_RAW."""
    import ctypes

    from rcbench.protocols.timestamps import enable_kernel_timestamps

    # ETH_P_ALL: only taps of every protocol see outgoing packets (dev_queue_xmit_nit)
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(ETH_P_ALL))
    try:
        code = _udp_port_filter(port_a, port_b)
        buf = ctypes.create_string_buffer(code)     # the kernel copies the program at attach time
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, struct.pack("HL", len(code) // 8, ctypes.addressof(buf)))
        sock.bind(("lo", ETH_P_ALL))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        enable_kernel_timestamps(sock)
    except OSError:
        sock.close()
        raise
    return sock


def read_tap(sock: socket.socket) -> tuple[int, int, int, bytes] | None:
    """One captured datagram: (packet type, destination port, kernel stamp ns, UDP payload), or None."""
    from rcbench.protocols.timestamps import recvfrom_stamped

    data, source, t_ns = recvfrom_stamped(sock, 2048)
    if len(data) < 28:
        return None
    ihl = (data[0] & 0x0F) * 4
    (dst_port,) = struct.unpack_from("!H", data, ihl + 2)
    return source[2], dst_port, t_ns, bytes(data[ihl + 8:])


def lo_tap_main(args) -> int:
    """Capture outgoing UDP datagrams to ``--listen``/``--reply-port`` on ``lo`` with the kernel's stamp
    (needs CAP_NET_RAW); on SIGTERM write {"tx": [[dst_port, t_ns, digest], ...]} to ``--out``."""
    from rcbench.protocols.backplane import payload_digest

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        sock = open_lo_tap(args.listen, args.reply_port)
    except (OSError, AttributeError) as exc:
        print(f"unavailable {exc.__class__.__name__}: {exc}", flush=True)
        return 0
    sock.settimeout(0.1)
    tx: list[tuple[int, int, int]] = []
    print("ready", flush=True)
    while not stop.is_set():
        try:
            got = read_tap(sock)
        except (TimeoutError, InterruptedError):
            continue
        if got is not None and got[0] == PACKET_OUTGOING:
            tx.append((got[1], got[2], payload_digest(got[3])))
    Path(args.out).write_text(json.dumps({"tx": tx}))
    return 0


# --- phase 1: the emulators at the real rates ---------------------------------------------------------

def _drain(sub, out: list[bytes]) -> None:
    while (sample := sub.try_recv()) is not None:
        out.append(bytes(sample.payload.to_bytes()))


def _wire_events(blobs: list[bytes]) -> np.ndarray:
    from rcbench.protocols.backplane import WIRE_EVENT

    if not blobs:
        return np.zeros(0, WIRE_EVENT.numpy_dtype())
    # the emulators batch their wire telemetry (several events per Zenoh sample: SampleBatch)
    ok = [b for b in blobs if b and len(b) % WIRE_EVENT.size == 0]
    return np.frombuffer(b"".join(ok), WIRE_EVENT.numpy_dtype())


def run_emulator_phase(profile: str, seconds: float, base_port: int, realtime: bool, log_dir: Path) -> dict:
    import zenoh

    from rcbench.emulators.launcher import EmulatorSet
    from rcbench.harness.verdict.analysis import match_latency_ns
    from rcbench.harness.live.crane_client import CraneClient
    from rcbench.harness.live.iiwa_client import IiwaClient
    from rcbench.harness.live.scheduler import GcPause, PeriodicScheduler, disable_realtime, enable_realtime
    from rcbench.protocols.backplane import BackplaneConfig, open_session, payload_digest
    from rcbench.protocols.timestamps import enable_kernel_timestamps, recvfrom_stamped

    bench = f"{BENCH}-{profile}"
    backplane = BackplaneConfig(bench, base_port)
    can_spec = f"udp_multicast:239.74.163.2:{CAN_PORT}"
    cmd_port, state_port = UDP_BASE + 2, UDP_BASE + 8
    peer_in, peer_out = UDP_BASE + 10, UDP_BASE + 11
    extra = {"iiwa": ["--bind", "127.0.0.1", "--command-port", str(cmd_port), "--pc-address", "127.0.0.1",
                      "--state-port", str(state_port), "--profile", profile],
             "crane": ["--channel", can_spec], "plant": []}
    peer_file, tap_file = log_dir / f"peer-{profile}.json", log_dir / f"tap-{profile}.json"
    iiwa = crane = session = peer = tap = base_sock = None
    tap_status = "not started"
    emulators = EmulatorSet(backplane, ("plant", "iiwa", "crane"), extra, log_dir=log_dir / profile)
    log(f"[latency] {profile}: starting plant, iiwa, crane on bench {bench!r} (Zenoh {base_port}, UDP "
        f"{cmd_port}/{state_port}, CAN {can_spec})")
    emulators.start(timeout_s=30.0)
    try:
        session = open_session(backplane, "harness")
        keys = backplane.keys
        subs = {name: session.declare_subscriber(key, zenoh.handlers.FifoChannel(1 << 16)) for name, key in (
            ("iiwa_rx", keys.wire_rx("iiwa")), ("iiwa_tx", keys.wire_tx("iiwa")), ("crane_rx", keys.wire_rx("crane")))}
        blobs: dict[str, list[bytes]] = {name: [] for name in subs}
        iiwa = IiwaClient(("127.0.0.1", cmd_port), ("127.0.0.1", state_port))
        crane = CraneClient(can_spec)
        base_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        base_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        base_sock.bind(("127.0.0.1", peer_out))
        base_sock.setblocking(False)
        enable_kernel_timestamps(base_sock)
        peer = subprocess.Popen([sys.executable, __file__, "--udp-peer", "--listen", str(peer_in), "--reply-port",
                                 str(peer_out), "--period-s", str(STATE_PERIOD_S[profile]), "--out", str(peer_file)],
                                stdout=subprocess.PIPE, text=True)
        if peer.stdout.readline().strip() != "ready":
            raise RuntimeError("bare UDP peer did not start")
        tap = subprocess.Popen([sys.executable, __file__, "--lo-tap", "--listen", str(state_port), "--reply-port",
                                str(peer_out), "--out", str(tap_file)], stdout=subprocess.PIPE, text=True)
        tap_status = tap.stdout.readline().strip()
        if tap_status != "ready":
            log(f"[latency] loopback tap {tap_status or 'failed'}: no sender-side kernel stamps")
            tap.wait()
            tap = None
        deadline = time.monotonic() + 10.0
        while iiwa.latest is None and time.monotonic() < deadline:     # the first state: the start pose
            iiwa.poll()
            time.sleep(0.005)
        if iiwa.latest is None:
            raise RuntimeError(f"no iiwa state within 10 s; log {emulators.log_path('iiwa')}")
        iiwa.reset_increments()

        cmd_tx: list[tuple[int, bytes]] = []         # (send ns, payload)
        can_tx: list[tuple[int, bytes]] = []
        state_rx: list[tuple[int, bytes]] = []       # (kernel arrival ns, payload)
        base_cmd_tx: dict[int, int] = {}             # seq -> send ns
        base_state: list[tuple[int, bytes]] = []     # (kernel arrival ns, payload)
        pad = bytes(COMMAND_SIZE - _SEQ.size)
        n_cycles = int((seconds + WARMUP_S) / LOOP_PERIOD_S)
        rt = enable_realtime() if realtime else {"scheduler": "not requested (--no-realtime)"}
        scheduler = PeriodicScheduler(LOOP_PERIOD_S)
        seq = 0
        t_measure = 0
        try:
            with GcPause():
                scheduler.start()
                t_measure = time.monotonic_ns() + int(WARMUP_S * 1e9)
                for _ in range(n_cycles):
                    wake = scheduler.wait()
                    for r in iiwa.poll():
                        state_rx.append((r.t_ns, r.payload))
                    crane.poll()                                  # drain status/feedback and our echoes
                    while True:
                        try:
                            data, _src, t_rx = recvfrom_stamped(base_sock, 2048)
                        except (BlockingIOError, InterruptedError):
                            break
                        base_state.append((t_rx, data))
                    if wake.cycle % COMMAND_EVERY == 0:
                        # the first send of a cycle pays the cold syscall path: alternate who goes first
                        for first in ((True, False) if seq % 2 else (False, True)):
                            if first:
                                sent = iiwa.send_increment(1e-9)      # 1 nm per command: every payload differs
                                cmd_tx.append((sent.t_ns, sent.payload))
                            else:
                                t = time.monotonic_ns()
                                base_sock.sendto(_SEQ.pack(seq, t) + pad, ("127.0.0.1", peer_in))
                                base_cmd_tx[seq] = t
                        seq += 1
                    if wake.cycle % CAN_EVERY == 0:
                        frame = crane.send_command(0.0, enable=True)
                        can_tx.append((frame.t_ns, frame.data))
                    for name, sub in subs.items():
                        _drain(sub, blobs[name])
        finally:
            if realtime:
                disable_realtime()
        time.sleep(0.2)                               # the last telemetry in flight
        for name, sub in subs.items():
            _drain(sub, blobs[name])
        late_wakeups = scheduler.late_wakeups
    finally:
        from rcbench.emulators.launcher import stop_processes

        stop_processes((peer, tap))
        for c in (iiwa, crane):
            if c is not None:
                c.close()
        if base_sock is not None:
            base_sock.close()
        if session is not None:
            session.close()
        codes = emulators.stop()
    window_ns = 100_000_000

    def latency(tx: list[tuple[int, bytes]], rx: np.ndarray) -> tuple[np.ndarray, int]:
        tx = [(t, p) for t, p in tx if t >= t_measure]
        t_tx = np.array([t for t, _ in tx], np.int64)
        d_tx = np.array([payload_digest(p) for _, p in tx], np.uint64)
        lat = match_latency_ns(t_tx, d_tx, rx["t_ns"], rx["digest"], window_ns)
        return lat[lat >= 0], len(tx)

    iiwa_rx, iiwa_tx, crane_rx = (_wire_events(blobs[n]) for n in ("iiwa_rx", "iiwa_tx", "crane_rx"))
    cmd_lat, cmd_n = latency(cmd_tx, iiwa_rx)
    can_lat, can_n = latency(can_tx, crane_rx)
    # state: a send log (emulator wire_tx, or the loopback tap) against our receive log (roles swapped)
    def received(log_: list[tuple[int, bytes]]) -> tuple[np.ndarray, np.ndarray]:
        kept = [(t, p) for t, p in log_ if t >= t_measure]
        return (np.array([t for t, _ in kept], np.int64), np.array([payload_digest(p) for _, p in kept], np.uint64))

    def matched(tx_t: np.ndarray, tx_d: np.ndarray, rx: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        lat = match_latency_ns(tx_t, tx_d, rx[0], rx[1], window_ns)
        return lat[lat >= 0]

    state_rx_log, base_rx_log = received(state_rx), received(base_state)
    sent_states = iiwa_tx[(iiwa_tx["verdict"] == 0) & (iiwa_tx["t_ns"] >= t_measure - window_ns)]
    state_age = matched(sent_states["t_ns"], sent_states["digest"], state_rx_log)
    base_st = np.array([t_rx - _SEQ.unpack_from(p)[1] for t_rx, p in base_state if t_rx >= t_measure], np.int64)
    tap_tx = np.array(json.loads(tap_file.read_text())["tx"] if tap_file.exists() else [], np.uint64).reshape(-1, 3)
    tap_state, tap_peer = tap_tx[tap_tx[:, 0] == state_port], tap_tx[tap_tx[:, 0] == peer_out]
    state_wire = matched(tap_state[:, 1].astype(np.int64), tap_state[:, 2], state_rx_log)
    base_wire = matched(tap_peer[:, 1].astype(np.int64), tap_peer[:, 2], base_rx_log)
    # the emulator's tick stamp -> its datagram on the loopback device: the emulator's own send delay
    emu_send = match_latency_ns(sent_states["t_ns"], sent_states["digest"], tap_state[:, 1].astype(np.int64),
                                tap_state[:, 2], window_ns)
    emu_send = emu_send[emu_send >= 0]
    peer_rx = json.loads(peer_file.read_text())["rx"] if peer_file.exists() else []
    base_cmd = np.array([t_rx - base_cmd_tx[s] for s, t_rx in peer_rx
                         if s in base_cmd_tx and base_cmd_tx[s] >= t_measure], np.int64)
    return {
        "profile": profile, "realtime": rt.get("scheduler", ""), "late_wakeups": late_wakeups,
        "emulator_exit_codes": codes,
        "udp_command": percentiles_us(cmd_lat) | {"sent": cmd_n},
        "udp_state_age": percentiles_us(state_age) | {"received": len(state_rx_log[0])},
        "udp_state_wire": percentiles_us(state_wire) | {"received": len(state_rx_log[0]), "tap": tap_status},
        "iiwa_tick_to_wire": percentiles_us(emu_send),
        "baseline_udp_state_wire": percentiles_us(base_wire),
        "can_command": percentiles_us(can_lat) | {"sent": can_n},
        "baseline_udp_command": percentiles_us(base_cmd) | {"sent": len([1 for v in base_cmd_tx.values() if v >= t_measure])},
        "baseline_udp_state": percentiles_us(base_st),
    }


# --- phase 2: the Zenoh backplane between two processes ----------------------------------------------

def pair_publisher_main(args) -> int:
    """Publish _PAIR samples at --rate-hz for --seconds (after a 1 s warm-up), over Zenoh or UDP."""
    from rcbench.protocols.backplane import BackplaneConfig, open_session

    period_ns = int(1e9 / args.rate_hz)
    if args.transport == "udp":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = ("127.0.0.1", args.port)

        def put(data: bytes) -> None:
            sock.sendto(data, target)
    else:
        backplane = BackplaneConfig(args.bench, args.base_port)
        session = open_session(backplane, "plant")
        pub = session.declare_publisher(f"{backplane.keys.root}/bench/latency", express=args.transport == "zenoh-express")

        def put(data: bytes) -> None:
            pub.put(data)
    print("ready", flush=True)
    start = time.monotonic_ns()
    warm_end = start + int(WARMUP_S * 1e9)
    end = warm_end + int(args.seconds * 1e9)
    deadline = start
    seq = 0
    while True:
        deadline += period_ns
        left = deadline - time.monotonic_ns()
        if left > 0:
            time.sleep(left / 1e9)          # absolute deadlines, no spin: the stamp is taken at the put
        t = time.monotonic_ns()
        if t >= end:
            break
        put(_PAIR.pack(seq, time.monotonic_ns(), 1 if t >= warm_end else 0))
        seq += 1
    for _ in range(3):                      # the end marker (repeated: the subscriber must see one)
        put(_PAIR.pack(seq, time.monotonic_ns(), 2))
        time.sleep(0.01)
    time.sleep(0.2)
    if args.transport != "udp":
        session.close()
    return 0


def run_pair(transport: str, seconds: float, rate_hz: float, base_port: int) -> dict:
    """Receive the publisher's samples in this process; latency = receive stamp - payload stamp."""
    stamps: list[tuple[int, int]] = []          # (send ns, receive ns)
    bench = f"{BENCH}-pair"
    cmd = [sys.executable, __file__, "--pair-publisher", "--transport", transport, "--seconds", str(seconds),
           "--rate-hz", str(rate_hz), "--bench", bench, "--base-port", str(base_port), "--port", str(UDP_BASE + 12)]
    timeout_s = seconds + WARMUP_S + 30
    if transport == "udp":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", UDP_BASE + 12))
        sock.settimeout(timeout_s)
        pub = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        pub.stdout.readline()
        try:
            while True:
                data = sock.recv(256)                    # blocking, like the FIFO channel's recv()
                t_rx = time.monotonic_ns()
                _seq, t_tx, phase = _PAIR.unpack(data)
                if phase == 2:
                    break
                if phase == 1:
                    stamps.append((t_tx, t_rx))
        except TimeoutError:
            log("[latency] udp pair: timed out")
        finally:
            sock.close()
    else:
        import zenoh

        from rcbench.protocols.backplane import BackplaneConfig, open_session

        backplane = BackplaneConfig(bench, base_port)
        session = open_session(backplane, "harness")
        sub = session.declare_subscriber(f"{backplane.keys.root}/bench/latency", zenoh.handlers.FifoChannel(1 << 16))
        pub = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        pub.stdout.readline()
        timer = threading.Timer(timeout_s, session.close)   # a dead publisher must not hang the bench
        timer.start()
        try:
            while True:
                sample = sub.recv()
                t_rx = time.monotonic_ns()
                _seq, t_tx, phase = _PAIR.unpack(bytes(sample.payload.to_bytes()))
                if phase == 2:
                    break
                if phase == 1:
                    stamps.append((t_tx, t_rx))
        except Exception as exc:   # noqa: BLE001 - the session closed by the timer
            log(f"[latency] {transport} pair: stopped ({exc.__class__.__name__}: {exc})")
        finally:
            timer.cancel()
            session.close()
    try:
        pub.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pub.kill()
        pub.wait()
    lat = np.array([b - a for a, b in stamps], np.int64)
    expected = int(seconds * rate_hz)
    return percentiles_us(lat) | {"expected": expected}


# --- the figures --------------------------------------------------------------------------------------

def _suite_limit_us(name: str) -> float | None:
    """A latency limit of the shipped suite's shared criteria (ms), as µs: one source for the targets."""
    try:
        from rcbench.harness.verdict.suite import load_suite

        limit = load_suite().trials[0].criteria[name]
        return None if limit.max is None else limit.max * 1e3
    except Exception:   # noqa: BLE001 - a target is informative only
        return None


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.0f}"


def figures(result: BenchResult, phases: dict[str, dict], pairs: dict[str, dict]) -> None:
    udp_t, can_t = _suite_limit_us("udp_latency_p99_ms"), _suite_limit_us("can_latency_p99_ms")
    src = "suite TOML udp/can_latency_p99_ms (design.md §9: 2 ms end-to-end budget)"

    def add_three(key: str, label: str, d: dict, base: dict | None, base_label: str, target: float | None,
                  note: str = "") -> None:
        for stat in ("p50", "p99", "max"):
            result.add(Figure(f"latency.{key}.{stat}", f"{label} {stat}", d.get(stat), "µs",
                              target if stat == "p99" else None, "<=", src if stat == "p99" and target else "",
                              base.get(stat) if base else None, base_label, note if stat == "p99" else ""))

    for profile, ph in phases.items():
        rate = "4 ms" if profile == "fast" else "36 ms"
        if profile == "stock" or len(phases) == 1:
            add_three("udp_command", "UDP harness→iiwa @ 250 Hz", ph["udp_command"], ph["baseline_udp_command"],
                      "bare UDP peer", udp_t, f"{ph['udp_command']['n']} of {ph['udp_command']['sent']} matched; "
                      f"iiwa {profile} profile")
            add_three("can_command", "CAN harness→crane @ 10 ms (udp_multicast)", ph["can_command"],
                      ph["baseline_udp_command"], "bare UDP peer", can_t,
                      f"{ph['can_command']['n']} of {ph['can_command']['sent']} matched")
        wire, age = ph["udp_state_wire"], ph["udp_state_age"]
        add_three(f"udp_state_{profile}", f"UDP iiwa→harness state @ {rate} ({profile}), kernel→kernel", wire,
                  ph["baseline_udp_state_wire"], "bare UDP peer", None,
                  f"{wire['n']} of {wire['received']} matched; sender stamp: lo tap" if wire["n"]
                  else f"no sender-side kernel stamp: loopback tap {wire['tap']}")
        add_three(f"udp_state_age_{profile}", f"UDP iiwa→harness state @ {rate} ({profile}), from emulator tick",
                  age, ph["baseline_udp_state"], "bare UDP peer, stamp before sendto", None,
                  f"{age['n']} of {age['received']} matched; includes the iiwa tick's own work, tick→wire p50 "
                  f"{_fmt(ph['iiwa_tick_to_wire'].get('p50'))} µs")
    for transport, label in (("zenoh", "Zenoh 1 kHz, 2 processes (default publisher)"),
                             ("zenoh-express", "Zenoh 1 kHz, 2 processes (express publisher)")):
        if transport in pairs:
            d = pairs[transport]
            add_three(transport.replace("-", "_"), label, d, pairs.get("udp"), "bare UDP, same processes", None,
                      f"{d['n']} of {d['expected']} received")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds per iiwa profile")
    ap.add_argument("--zenoh-seconds", type=float, default=8.0, help="measured seconds per Zenoh/UDP pair run")
    ap.add_argument("--profiles", default="stock,fast", help="iiwa profiles to run (comma-separated)")
    ap.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO in the loop")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    # internal: the helper processes
    ap.add_argument("--udp-peer", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--pair-publisher", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--lo-tap", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--listen", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--reply-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--period-s", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--transport", help=argparse.SUPPRESS)
    ap.add_argument("--rate-hz", type=float, default=1000.0, help=argparse.SUPPRESS)
    ap.add_argument("--bench", help=argparse.SUPPRESS)
    ap.add_argument("--base-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.udp_peer:
        return udp_peer_main(args)
    if args.pair_publisher:
        return pair_publisher_main(args)
    if args.lo_tap:
        return lo_tap_main(args)

    command = f".venv/bin/python {SCRIPT} --seconds {args.seconds:g} --zenoh-seconds {args.zenoh_seconds:g}"
    result = BenchResult("latency", command)
    phases: dict[str, dict] = {}
    pairs: dict[str, dict] = {}
    bases = {"stock": ZENOH_BASE_STOCK, "fast": ZENOH_BASE_FAST}
    with tempfile.TemporaryDirectory(prefix="rcbench-bench-latency-") as d:
        for profile in [p.strip() for p in args.profiles.split(",") if p.strip()]:
            if profile not in bases:
                raise SystemExit(f"unknown profile {profile!r}: stock or fast")
            phases[profile] = run_emulator_phase(profile, args.seconds, bases[profile], not args.no_realtime, Path(d))
            log(f"[latency] {profile}: {json.dumps({k: v for k, v in phases[profile].items()})}")
        if args.zenoh_seconds > 0:
            for i, transport in enumerate(("zenoh", "zenoh-express", "udp")):
                log(f"[latency] pair over {transport}: {args.zenoh_seconds:g} s at 1 kHz")
                pairs[transport] = run_pair(transport, args.zenoh_seconds, 1000.0, ZENOH_BASE_PAIR + 10 * i)
                log(f"[latency] pair over {transport}: {pairs[transport]}")
    figures(result, phases, pairs)
    result.details = {"phases": phases, "pairs": pairs, "loop_period_s": LOOP_PERIOD_S, "warmup_s": WARMUP_S}
    emit(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
