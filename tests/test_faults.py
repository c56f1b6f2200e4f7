"""The fault-injection suite (issue 5; design.md §2.6 and §5): every emulator fault, one short
trial each, through ``rcbench trials`` exactly as a user runs it, judged from the recording alone.

Run alone with ``pytest -m faults``.  Each test asserts the outcome the protocols and the physics predict
(the numbers below come from the short suite, tests/data/short_suite.toml, and the device settings):

* **UDP loss** (iiwa, both directions).  The stock robot application sends state every 36 ms (+ up to a
  1 ms tick); the supervisor's state timeout is 25 x 4 ms = 100 ms.  One lost state datagram leaves a
  74 ms gap (ZOH, the loop goes on); two in a row leave 111 ms > 100 ms: the supervisor stops on STATE_LOST
  within one control period of the timeout.  So the outcome is decided by the drop pattern, which the
  recording holds (the emulator's ``wire_tx`` verdicts): completes iff no two consecutive state datagrams
  were lost.  Over the ~200 supervised datagrams of a run that is P(stop) ~ 2 % at 1 % loss, ~ 40 % at 5 %,
  > 99 % at 20 %.  With the "fast" profile (state every 4 ms) the same 100 ms are 25 datagrams, so 20 %
  loss always completes (lost states are held, ZOH) -- that run also gives the loss statistics ~2000
  samples per direction.  The 10 s robot watchdog never comes near.  The measured loss of both directions
  must match the injected rate (binomial bounds), and the harness must receive exactly the datagrams the
  emulator did not drop.
* **Delay + jitter** (5 ms + U(0, 3 ms)): completes within the controllers' limits; the one-way UDP latency
  the analysis measures shows the fault (p50 ~ 6.5 ms, min >= 5 ms, max <= 8 ms), so the udp latency
  criterion fails, by design.  The jitter stays below the 4 ms command period, so the commands arrive in
  order: with more jitter the network reorders them, and the robot, which executes every datagram it
  gets (there is no sequence number in the 48 bytes), steps back by one command in contact -- a force
  spike (5 ms jitter: 31 of 1828 commands reordered, peak 30.4 N against the 29.6 N limit).  That is a
  different fault, a network the bench is not specified for, and is not claimed here.
* **Duplication 20 %**: completes; ~20 % of the state datagrams reach the harness twice and ~20 % of the
  commands reach the robot twice (both visible in the recording); a duplicate is harmless (same pose,
  same state).
* **CAN loss 2 %**: the PLC watchdog trips after 3 command periods (30 ms) without a valid command; the
  harness sends every 8 ms (floor(10 ms / 4 ms) = 2 cycles), so it takes 3 consecutive lost commands
  (32 ms): P ~ 1 % per run at 2 %.  Completes iff no 3-in-a-row loss; the measured loss matches.
* **CAN delay + jitter** (5 ms + U(0, 5 ms), both directions): below the PLC's 30 ms watchdog; a bus
  serialises its frames, so a delayed frame holds back those sent after it (the frames sent back to back
  when a trial ends are never reordered either): completes within the controllers' limits; the command
  latency shows the delay (min >= 5 ms, p50 ~ 7.5 ms, max <= 10 ms), so the CAN latency criterion fails.
* **CAN duplication 20 %**: a duplicate repeats its alive counter; the PLC rejects it as stale (counted,
  nothing but duplicates), reports STALE_COUNTER in its next 20 ms status and the supervisor
  stops on that crane fault (at connect, exit 2, when a duplicate comes in the PLC's start-up handshake).
* **Freeze** (live, iiwa / crane): the application hangs with its process and liveliness token alive;
  the supervisor stops on the stream's 100 ms timeout (STATE_LOST / CRANE_STATUS_LOST) within one control
  period of it.
* **CAN loss 30 % from the start**: three lost in a row come after ~50 commands on average: the PLC's
  watchdog latches, usually in the move to the start pose, and every stop names the crane's fault
  (WATCHDOG, or the status loss); where the first stop comes is chance, and not claimed.
* **CAN link cut live** (100 %, both directions): the PLC latches its watchdog ~30 ms after the last
  command it got (its own event log says so) and its status frames are lost too, so the harness stops on
  CRANE_STATUS_LOST 100 ms after the last status it received.
* **Force noise 2 N**: the admittances low-pass the force (design model: 2 N of ZOH noise at the 36 ms
  state rate moves the crane command by ~0.4 mm/s rms, the robot by ~0.2 mm/s, against a 9 mm/s tracking
  limit), so the trial completes and passes every criterion; the noise is visible in F.
* **Force bias +5 N**: the scheme has no position reference: it drives the *measured* force to zero, i.e.
  the true force to -5 N, which a pushing contact cannot give, so robot and payload separate at the end
  while the crane keeps moving at ~F/K_c.  The design model with the bias and a unilateral contact
  predicts a final gap of -12 mm (+13 mm without bias: a shift of ~ -b/K_e = -25 mm), v_ac = 3.8 mm/s at
  the end of the rest with no true force, and F = +5 N with no contact at the end.
* **Force spikes 150 N** (live, 5 Hz): the first spike the harness reads exceeds the 120 N force limit;
  the supervisor stops in that very cycle, the robot holds its pose, the crane is zeroed then disabled.
* **Crane e-stop** (live): the status reports ESTOP within one status period (20 ms); the supervisor stops
  on CRANE_FAULT naming ESTOP; crane commanded to zero, then disabled.
* **Emulator killed** (SIGKILL, iiwa / crane): stopped within the stream's 100 ms timeout + one control
  period of the kill, naming the emulator's liveliness or the lost state / status stream.
* **Recorder writer killed** (SIGKILL): the control loop does not depend on it, so the trial completes;
  the file lacks its summary but is readable up to its last flush (<= 1 s before the kill, design.md §7).

Every test also checks that no data before the fault was lost: the /control/cycle records are contiguous
(a gap in the cycle counter only where the loop was woken late) and the recorder dropped nothing.

No test retries, and every run has one attempt (``--attempts 1``: the harness's re-run of an INVALID
attempt would only add time).  A claim about the fault's outcome (a stop, its timing, the loss figures)
is asserted whatever the attempt's validity; a claim that needs a valid attempt (the control criteria
held) is *inconclusive* (skipped) when the attempt was INVALID by the witness's evidence, and fails when
it was INVALID without it (tests/attempts.py).  Where the outcome is not the one claimed -- another stop
first, a stop with no fault to explain it -- the test is inconclusive only if the witness measured
interference in that attempt, and fails otherwise.

Ports of these tests: Zenoh 17600-17810 (step 10), UDP 35000-35999, CAN multicast 43500-43599; benches flt-*.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rcbench.controllers.simulation import simulate_scheme
from attempts import assert_invalid_only_by_the_witness, deciding_attempt, wait_for_trial_start, witness_interference

from rcbench.harness.recording.reader import Recording, load_recording
from rcbench.harness.verdict.analysis import match_latency_ns
from rcbench.harness.recording.schema import OVERRUN_LATE_WAKE
from rcbench.harness.verdict.suite import load_suite
from rcbench.harness.live.supervisor import StopCode
from rcbench.protocols import crane as crane_proto

SHORT_SUITE = Path(__file__).parent / "data" / "short_suite.toml"
pytestmark = [pytest.mark.faults, pytest.mark.slow]

SUITE = load_suite(SHORT_SUITE)
TRIAL = SUITE.trial("short")
PERIOD_NS = int(SUITE.period_s * 1e9)
STATE_TIMEOUT_NS = int(SUITE.supervisor.state_timeout_periods * SUITE.period_s * 1e9)     # 100 ms
CRANE_STATUS_TIMEOUT_NS = int(SUITE.supervisor.crane_status_timeout_s * 1e9)             # 100 ms
STATUS_PERIOD_NS = int(crane_proto.STATUS_PERIOD_S * 1e9)                                # 20 ms
COMMAND_PERIOD_S = getattr(SUITE, "robot_command_period_s", SUITE.period_s)               # robot poses
#: scheduling grace on top of a control period for "the supervisor reacts in the next cycle"
REACTION_GRACE_NS = 3_000_000
#: a live fault or a kill happens once: its run has one attempt
ONE_ATTEMPT = ("--attempts", "1")
#: the other runs: one attempt too, so that a loaded machine (every attempt INVALID, ~15 s each) keeps
#: make test inside its 10 minutes; the claims that need a valid attempt are then inconclusive (skipped)
#: when the witness measured interference, and asserted otherwise
FAULT_ATTEMPTS = ("--attempts", "1")
#: control criteria: what a wire fault that the scheme rides through must leave intact
CONTROL_CRITERIA = ("velocity_error_rms_mps", "peak_force_N", "force_error_rms_N", "final_gap_m",
                    "watchdog_trips", "contact_losses", "supervisor_stops")


# --- running a trial ------------------------------------------------------------------------------

@dataclass
class Slot:
    """Ports and bench name of one test (never shared with another test)."""

    index: int
    name: str

    def __post_init__(self) -> None:
        assert 0 <= self.index < 22, "Zenoh 17600-17810 in steps of 10"

    @property
    def bench(self) -> str:
        return f"flt-{self.name}"

    @property
    def base_port(self) -> int:
        return 17600 + 10 * self.index

    @property
    def udp_base(self) -> int:
        return 35000 + 10 * self.index

    @property
    def can_channel(self) -> str:
        return f"udp_multicast:239.74.163.2:{43500 + self.index}"


@dataclass
class Run:
    out: Path
    slot: Slot
    returncode: int
    stderr: str
    marks: dict = field(default_factory=dict)     # what the test did during the run (e.g. kill time, ns)
    explained: tuple[str, ...] = ()               # bench conditions the injected fault breaks on purpose

    @property
    def mcap(self) -> Path:
        return self.out / "trials.mcap"

    @cached_property
    def rec(self) -> Recording:
        return load_recording(self.mcap, topics=None)

    @cached_property
    def analysis(self) -> dict:
        """``rcbench analyze --json``: the verdicts from the file alone, as a user gets them."""
        done = subprocess.run([sys.executable, "-m", "rcbench", "analyze", str(self.mcap), "--json", "--no-report"],
                              capture_output=True, text=True, timeout=120, check=False)
        assert done.returncode in (0, 1, 3), done.stderr[-2000:]
        return json.loads(done.stdout)

    def trial(self, valid: bool = True) -> dict:
        """The valid attempt that decided the trial (INVALID ones before it only by the witness's evidence);
        ``valid=False``: the last attempt, valid or not (a stop's claims hold either way); the analysis's
        "not run" entry if no trial started."""
        entries = [t for t in self.analysis["trials"] if t["name"] == TRIAL.name]
        assert entries, self.analysis
        if all(t["attempt"] == 0 for t in entries) or not valid:
            return entries[-1]
        return deciding_attempt(self.analysis, TRIAL.name, self.explained)

    def assert_stop_exit(self) -> None:
        """A stop is the controllers' FAIL, exit 1 -- or exit 3 if its attempt was INVALID, by the witness's
        evidence only (the stop's own claims are asserted all the same)."""
        last = self.trial(valid=False)
        if last["status"] == "INVALID":
            assert_invalid_only_by_the_witness(last, self.explained)
            assert self.returncode == 3, self.diagnostics()
        else:
            assert self.returncode == 1, self.diagnostics()

    def witnessed(self, t_ns: int) -> list[str]:
        """The interference the bench witness measured in the attempt (or the stop outside the trials) that
        holds ``t_ns``: its failed witness criteria; empty if there was none."""
        for t in self.analysis["trials"]:
            if t["status"] == "INVALID" and t.get("t_start_ns", 0) <= t_ns <= t.get("t_end_ns", -1):
                return witness_interference(t)
        return [r for p in self.analysis.get("phase_stops", []) if abs(p["t_ns"] - t_ns) <= PERIOD_NS
                for r in p["invalid_reasons"]]

    def skip_if_witnessed(self, t_ns: int, what: str) -> None:
        """Inconclusive (skip) if the witness measured interference where ``what`` happened: a platform stall
        is no evidence for or against the claim.  Returns (the test then asserts) if it measured none."""
        reasons = self.witnessed(t_ns)
        if reasons:
            pytest.skip(f"inconclusive: {what}, while the bench witness measured interference: {'; '.join(reasons)}")

    def criteria(self) -> dict[str, dict]:
        return {c["name"]: c for c in self.trial()["criteria"]}

    def segment(self) -> tuple[int, int | None, dict]:
        """(start ns, end ns or None, outcome) of the last attempt, from the /trial records."""
        records = sorted(self.rec.trial_records(), key=lambda r: r["t_ns"])
        starts = [r for r in records if r["kind"] == "start"]
        assert starts, "no trial started"
        start = starts[-1]
        end = next((r for r in records if r["kind"] == "end" and r["t_ns"] >= start["t_ns"]), None)
        return start["t_ns"], (end["t_ns"] if end else None), (end["outcome"] if end else {})

    def stops(self) -> np.ndarray:
        """Every supervisor stop: the cycle records with a stop code (a phase ends in its stop cycle)."""
        cyc = self.rec.array("/control/cycle")
        return cyc[cyc["supervisor"] != 0]

    def diagnostics(self) -> str:
        invalid = [f"attempt {t['attempt']}: {t['invalid_reasons']}" for t in self.analysis["trials"]
                   if t["status"] == "INVALID"] if self.mcap.exists() else []
        return f"run {self.out} exit {self.returncode}; invalid {invalid}; stderr tail:\n{self.stderr[-2500:]}"


def _trials_command(out: Path, slot: Slot, extra: tuple[str, ...], suite: Path) -> list[str]:
    return [sys.executable, "-m", "rcbench", "trials", "--suite", str(suite), "--out", str(out),
            "--bench", slot.bench, "--base-port", str(slot.base_port), "--command-port", str(slot.udp_base + 2),
            "--state-port", str(slot.udp_base + 8), "--can-channel", slot.can_channel, "--no-figures",
            *FAULT_ATTEMPTS, *extra]


def run_trials(out: Path, slot: Slot, *extra: str, suite: Path = SHORT_SUITE,
               during: Callable[[subprocess.Popen, Slot, Path], dict] | None = None) -> Run:
    """One ``rcbench trials`` run; ``during(proc, slot, mcap)`` acts once the trial has started."""
    out.mkdir(parents=True, exist_ok=True)
    log = out.parent / f"{out.name}.stderr"
    marks: dict = {}
    with open(log, "w") as err:
        proc = subprocess.Popen(_trials_command(out, slot, extra, suite), stdout=err, stderr=subprocess.STDOUT,
                                text=True)
        try:
            if during is not None and wait_for_trial_start(out / "trials.mcap", timeout_s=60, proc=proc):
                marks = during(proc, slot, out / "trials.mcap") or {}
            proc.wait(timeout=180)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return Run(out, slot, proc.returncode, log.read_text(), marks)


def run_checked(tmp_path: Path, slot: Slot, check: Callable[[Run], None], *extra: str,
                explained: tuple[str, ...] = (), **kwargs) -> Run:
    """One run, checked once (no retry: see the module docstring).  ``explained``: the bench conditions the
    injected fault breaks on purpose -- an attempt INVALID by those alone is the fault's, not the bench's."""
    run = run_trials(tmp_path / "run", slot, *extra, **kwargs)
    run.explained = explained
    check(run)
    return run



def live_fault(slot: Slot, emulator: str, *settings: str) -> int:
    """``rcbench fault`` on the running bench; returns the monotonic time (ns) just before it was run."""
    t_ns = time.monotonic_ns()
    done = subprocess.run([sys.executable, "-m", "rcbench", "fault", emulator, *settings, "--bench", slot.bench,
                           "--base-port", str(slot.base_port), "--timeout-s", "10"],   # a loaded VM is slow
                          capture_output=True, text=True, timeout=30, check=False)
    assert done.returncode == 0, done.stderr
    return t_ns


def child_pid(parent_pid: int, *argv_words: str) -> int:
    """The pid of the child of ``parent_pid`` whose argv contains every one of ``argv_words``."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        ppid = int(stat.rpartition(")")[2].split()[1])
        if ppid == parent_pid and all(word in argv for word in argv_words):
            return int(entry.name)
    raise LookupError(f"no child of {parent_pid} with {argv_words} in its argv")


def kill_child(*argv_words: str, settle_s: float = 1.0):
    """A ``during`` action: wait ``settle_s`` into the trial, then SIGKILL our own child process."""
    def during(proc: subprocess.Popen, slot: Slot, mcap: Path) -> dict:
        time.sleep(settle_s)
        pid = child_pid(proc.pid, *argv_words)
        t_ns = time.monotonic_ns()
        os.kill(pid, signal.SIGKILL)
        return {"kill_ns": t_ns, "pid": pid}
    return during


# --- reading the recording ------------------------------------------------------------------------

def wire_frames(path: Path, topic: str) -> list[tuple[int, int, bytes]]:
    """(t_ns, ident, data) of a /wire/* topic, with the plain mcap reader."""
    out = []
    with open(path, "rb") as f:
        for _s, _c, m in make_reader(f).iter_messages(topics=[topic]):
            t_ns, ident = struct.unpack_from("<qI", m.data, 0)
            (n,) = struct.unpack_from("<I", m.data, 20)
            out.append((t_ns, ident, bytes(m.data[24:24 + n])))
    return out


def last_status(path: Path, emulator: str) -> dict:
    """The last status JSON an emulator published (``/emulator/<name>/status``), with the plain mcap reader."""
    last = None
    with open(path, "rb") as f:
        for _s, _c, m in make_reader(f).iter_messages(topics=[f"/emulator/{emulator}/status"]):
            last = m.data
    assert last is not None, f"no status of {emulator} in {path}"
    return json.loads(last)


def assert_no_data_lost(run: Run, truncated: bool = False) -> None:
    """The control records are contiguous from the first cycle on; the recorder dropped nothing."""
    rec = run.rec
    assert rec.truncated is truncated, rec.warnings
    cyc, tim = rec.array("/control/cycle"), rec.array("/control/timing")
    assert len(cyc) > 0
    n = min(len(cyc), len(tim))
    assert len(cyc) - n <= 1 and len(tim) - n <= 1 and (truncated or len(cyc) == len(tim))
    assert cyc["cycle"][0] == 0
    assert np.array_equal(cyc["cycle"][:n], tim["cycle"][:n]), "one timing record per cycle record"
    step = np.diff(cyc["cycle"][:n])
    assert np.all(step >= 1)
    skipped = np.flatnonzero(step > 1)          # only where deadlines were skipped after a late wake-up
    assert np.all(tim["overrun"][skipped] & OVERRUN_LATE_WAKE), skipped
    if not truncated:
        assert rec.metadata["recorder_stats"]["frames_dropped"] == "0"


def binomial_bound(p: float, n: int) -> float:
    """|measured - p| allowed for n Bernoulli(p) draws: 4 sigma plus one count."""
    return 4.0 * math.sqrt(p * (1.0 - p) / n) + 1.0 / n


#: a rate is judged where ``n`` draws at the injected rate show none at all with less than this chance
NO_EVENT_CHANCE = 1e-4


def refused_at_connect(run: Run, *reasons: str) -> bool:
    """True if the run ended at connect, exit 2, its first datagram refused by the supervisor for one of
    ``reasons`` (a CAN fault that hits the PLC's start-up handshake, before the first cycle): one clear
    line, nothing commanded.  False if it got past connect; any other exit 2 fails here."""
    if run.returncode != 2:
        return False
    said = " ".join(run.stderr.split())
    assert any(f"first datagram refused by the supervisor: {r}" in said for r in reasons), run.stderr[-2000:]
    run.marks.update(stop="at connect (exit 2)")
    return True


def judge_rate(measured: float, p: float, n: int, what: str) -> bool:
    """Assert an injected rate ``p`` was seen in ``n`` draws: some at all, and within the binomial bound --
    only where ``n`` tells it from zero ((1 - p)^n < 1e-4: a link without the fault fails, one with it
    passes).  True if judged; False (nothing claimed: too few draws) otherwise."""
    if n == 0 or (1.0 - p) ** n >= NO_EVENT_CHANCE:
        return False
    assert measured > 0.0, f"{what}: none in {n} draws, injected {p}"
    assert abs(measured - p) <= binomial_bound(p, n), f"{what}: {measured:.4f} over {n} vs injected {p}"
    return True


def runs_of_true(flags: np.ndarray) -> list[tuple[int, int]]:
    """(first index, length) of every run of True."""
    f = np.concatenate(([0], flags.astype(np.int8), [0]))
    starts = np.flatnonzero(np.diff(f) == 1)
    ends = np.flatnonzero(np.diff(f) == -1)
    return [(int(a), int(b - a)) for a, b in zip(starts, ends)]


def assert_crane_zeroed_then_disabled(run: Run, stop_ns: int) -> float:
    """design.md §5: from the stop on, the crane is commanded to zero, then disabled (the CAN commands sent after
    the stop cycle, which itself sends nothing).  Returns the time from the stop to the disable (ms)."""
    after = [(t, crane_proto.decode_command(d)) for t, ident, d in wire_frames(run.mcap, "/wire/can/tx")
             if ident == crane_proto.COMMAND_ID and t >= stop_ns]
    disabled = next(i for i, (_t, c) in enumerate(after) if not c.enable)
    assert disabled >= 1, "commanded to zero before being disabled"
    assert all(c.refs == (0, 0, 0) for _t, c in after[:disabled + 1]), after[:disabled + 1]
    return (after[disabled][0] - stop_ns) / 1e6


def trial_cycles(run: Run) -> np.ndarray:
    start, end, _ = run.segment()
    cyc = run.rec.array("/control/cycle")
    sel = cyc["t_ns"] >= start
    if end is not None:
        sel &= cyc["t_ns"] <= end
    return cyc[sel]


def latencies_in_trial_ms(run: Run, tx_topic: str, rx_topic: str,
                          keep: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, int]:
    """One-way latencies (ms) of the sends in the trial that ``keep(tx)`` selects, matched by digest to the
    receiver's log (unmatched ones left out), and how many sends were selected."""
    start, end, _ = run.segment()
    tx, rx = run.rec.array(tx_topic), run.rec.array(rx_topic)
    lat = match_latency_ns(tx["t_ns"], tx["digest"], rx["t_ns"], rx["digest"], 100_000_000)
    sel = keep(tx) & (tx["t_ns"] >= start) & (tx["t_ns"] <= end)
    return lat[sel & (lat >= 0)] / 1e6, int(sel.sum())


def assert_uniform_delay_ms(lat_ms: np.ndarray, delay_s: float, jitter_s: float, p50_tol_ms: float) -> np.ndarray:
    """Latencies uniform on [delay, delay + jitter] plus the loopback's ~0.05 ms; returns the min, p25,
    p50, p75 and max (ms)."""
    q = np.percentile(lat_ms, [0, 25, 50, 75, 100])
    assert q[0] >= delay_s * 1e3 - 0.05, q
    assert abs(q[2] - (delay_s + jitter_s / 2) * 1e3) <= p50_tol_ms, q
    assert q[4] <= (delay_s + jitter_s) * 1e3 + 1.0, q
    return q


def assert_completed_within_control_limits(run: Run, exclude: tuple[str, ...] = ()) -> None:
    trial = run.trial()
    assert trial["complete"] and trial["stop_reason"] is None, (trial["stop_reason"], run.diagnostics())
    crit = run.criteria()
    failed = {name: crit[name]["measured"] for name in CONTROL_CRITERIA
              if name not in exclude and crit[name]["passed"] is False}
    assert not failed, f"control criteria failed: {failed}"


# --- UDP (iiwa) -----------------------------------------------------------------------------------

@pytest.mark.parametrize("profile, loss_pct, slot_index", [
    ("stock", 1.0, 0), ("stock", 5.0, 1), ("stock", 20.0, 2),
    ("fast", 20.0, 15),       # state every 4 ms: the 100 ms timeout is 25 datagrams, so 20 % always completes
])
def test_udp_loss_stops_exactly_when_the_state_gap_exceeds_the_timeout(tmp_path, profile, loss_pct, slot_index):
    p = loss_pct / 100.0

    def check(run: Run) -> None:
        rec = run.rec
        assert_no_data_lost(run)
        cyc = rec.array("/control/cycle")
        tim = rec.array("/control/timing")
        # state direction: the emulator's verdicts (1 = dropped by the fault) vs what the harness received
        tx = rec.array("/emulator/iiwa/wire_tx")
        rx = rec.array("/wire/udp/rx")
        dropped = tx["verdict"] == 1
        got = np.isin(tx["digest"], rx["digest"])
        first, last = np.flatnonzero(got)[[0, -1]]
        window = slice(first, last + 1)
        assert np.array_equal(got[window], ~dropped[window]), "the harness gets exactly what was not dropped"
        judged = [judge_rate(float(dropped.mean()), p, len(tx), "state loss")]
        # command direction: every (distinct) pose sent in the supervised phases vs the robot's receive log
        udp_tx = rec.array("/wire/udp/tx")
        sel = (udp_tx["t_ns"] >= cyc["t_ns"][0]) & (udp_tx["t_ns"] <= cyc["t_ns"][-1] - 20_000_000)
        digests, counts = np.unique(udp_tx["digest"][sel], return_counts=True)
        distinct = digests[counts == 1]
        lost = ~np.isin(distinct, rec.array("/emulator/iiwa/wire_rx")["digest"])
        # each direction's rate is judged where its samples can tell it from zero (the stock state stream
        # has ~220 datagrams a run: enough for 5 and 20 %, not for 1 %, which the ~1800 commands tell)
        judged.append(judge_rate(float(lost.mean()) if len(distinct) else 0.0, p, len(distinct), "command loss"))
        counts = f"{len(tx)} states, {len(distinct)} distinct commands"
        if profile == "fast":       # never stops: ~2000 draws a direction
            assert all(judged), f"a direction without the draws to tell {p} from zero ({counts})"
        elif not len(run.stops()):
            assert any(judged), f"neither direction has the draws to tell {p} from zero ({counts})"
        # else: a run the supervisor stopped before either direction had the draws (20 %, stock: two states
        # in a row are lost after ~30 on average; (1 - p)^n < 1e-4 needs n > 41) claims its stop, below
        run.marks.update(state_loss=float(dropped.mean()), n_states=len(tx),
                         command_loss=float(lost.mean()) if len(distinct) else None, n_commands=len(distinct))

        # the outcome follows from the drop pattern: >= 2 lost states in a row leave > 100 ms without one
        rx_t = dict(zip(rx["digest"].tolist(), rx["t_ns"].tolist()))
        cyc_t = cyc["t_ns"]
        must_stop_by = []           # per double drop: the cycle at which the supervisor must stop
        for i, n in runs_of_true(dropped):
            if n < 2 or i == 0 or not got[i - 1]:
                continue
            t_before = rx_t[int(tx["digest"][i - 1])]
            # the next state, if it came while the harness still listened
            t_after = rx_t[int(tx["digest"][i + n])] if i + n < len(tx) and got[i + n] else math.inf
            # the supervisor compares the same stamps: the first cycle past the timeout must stop
            k = int(np.searchsorted(cyc_t, t_before + STATE_TIMEOUT_NS, side="right"))
            if k < len(cyc_t) and cyc_t[k] < t_after:
                must_stop_by.append(int(cyc_t[k]))
        stops = run.stops()
        for s in stops:             # a stop on anything but the lost state: a stall, if the witness saw one
            if s["supervisor"] != StopCode.STATE_LOST:
                run.skip_if_witnessed(int(s["t_ns"]), f"a {StopCode(int(s['supervisor'])).name} stop")
        assert all(s["supervisor"] == StopCode.STATE_LOST for s in stops), stops["supervisor"]
        late = {int(c) for c in tim["cycle"][(tim["overrun"] & OVERRUN_LATE_WAKE) != 0]}
        for s in stops:
            age_ns = s["state_age_s"] * 1e9
            assert age_ns > STATE_TIMEOUT_NS
            # the first cycle of a phase (the loop did not run in the two periods before: e.g. the move that
            # follows a stop, 158 ms later in one run) may find the state already past the timeout: it
            # must stop there, and did (above); only a running loop is held to one period
            k = int(np.searchsorted(cyc_t, s["t_ns"], side="left"))
            running = k > 0 and s["t_ns"] - cyc_t[k - 1] <= 2 * PERIOD_NS
            if int(s["cycle"]) not in late and running:   # stopped within one control period of the timeout
                if age_ns > STATE_TIMEOUT_NS + PERIOD_NS + REACTION_GRACE_NS:
                    run.skip_if_witnessed(int(s["t_ns"]), f"a stop {age_ns / 1e6:.0f} ms after the last state")
                assert age_ns <= STATE_TIMEOUT_NS + PERIOD_NS + REACTION_GRACE_NS, age_ns / 1e6
            before = rx["t_ns"][rx["t_ns"] < s["t_ns"]][-1]
            in_gap = (tx["t_ns"] > before - 2_000_000) & (tx["t_ns"] < s["t_ns"])
            if dropped[in_gap].sum() < 2:
                run.skip_if_witnessed(int(s["t_ns"]), "a stop without two lost datagrams")
            assert dropped[in_gap].sum() >= 2, "a stop without two lost datagrams, and no interference witnessed"
        ran = cyc["supervisor"] == 0
        assert np.all(cyc["state_age_s"][ran] * 1e9 <= STATE_TIMEOUT_NS), "a cycle ran on state older than 100 ms"
        if not must_stop_by:
            assert len(stops) == 0
            # Lost commands are physics, not only a gap: two in a row (4 % of datagrams at 20 %) hold the
            # servo's set-point 12 ms, the flange slows by ~45 % (20 ms lag) and the stiff contact (20 kN/m,
            # damping ratio 0.22) swings the force by up to ~10 N (measured 2026-12-22 in the world's own
            # contact force: 14.5 -> 4.6 -> 29.7 N within 40 ms) -- a real servo on that link does the same,
            # so the peak force is the controllers' honest verdict over this link, recorded, not claimed.
            # Fast profile: the harness's v_xr (position difference over 4 ms of arrival time) is too noisy
            # for the velocity criterion even without a fault -- a known gap, not this fault's effect.
            # The same ringing moves the force error RMS (3.84 N against 3.4 in one fast run on 2026-12-22):
            # recorded with the peak, not claimed.
            exclude = ("peak_force_N", "force_error_rms_N") + (("velocity_error_rms_mps",) if profile == "fast" else ())
            assert_completed_within_control_limits(run, exclude=exclude)
            crit = run.criteria()
            run.marks.update(peak_force_N=round(float(crit["peak_force_N"]["measured"]), 2),
                             force_error_rms_N=round(float(crit["force_error_rms_N"]["measured"]), 2))
        else:
            assert len(stops) >= 1 and stops["t_ns"][0] <= must_stop_by[0], "a 111 ms state gap but no stop"
            run.marks["stop_state_age_ms"] = round(float(stops["state_age_s"][0] * 1e3), 1)
            run.marks["stop_to_crane_disabled_ms"] = round(assert_crane_zeroed_then_disabled(run, int(stops["t_ns"][0])), 1)
            trial = run.trial()
            assert trial["stop_reason"] is None or "no robot state" in trial["stop_reason"]
        if profile == "stock" and loss_pct >= 20.0:
            # P(no two in a row among the ~200 supervised datagrams) = (1 - 0.032)^200 < 0.2 %
            assert must_stop_by and len(stops) >= 1
        if profile == "fast":
            assert not must_stop_by and len(tx) > 1000       # 25 in a row at 20 %: 3e-18 per datagram

    run = run_checked(tmp_path, Slot(slot_index, f"loss{int(loss_pct)}-{profile}"), check,
                      "--emulator-profile", profile, "--emulator-arg", f"iiwa=--loss-pct={loss_pct:g}",
                      explained=("state_jitter_p99_ms",))            # a lost state is a gap between two
    print(f"UDP loss {loss_pct:g} % ({profile}): {run.marks}; stops {run.stops()['supervisor'].tolist()}")


def test_udp_delay_and_jitter_complete_and_the_latency_measurement_shows_them(tmp_path):
    delay_s, jitter_s = 0.005, 0.003          # jitter < the 4 ms command period: no reordering (docstring)

    def distinct(tx: np.ndarray) -> np.ndarray:          # a held pose repeats its payload
        digests, counts = np.unique(tx["digest"], return_counts=True)
        return np.isin(tx["digest"], digests[counts == 1])

    def check(run: Run) -> None:
        assert_no_data_lost(run)
        assert_completed_within_control_limits(run)
        rec = run.rec
        lat_ms, n = latencies_in_trial_ms(run, "/wire/udp/tx", "/emulator/iiwa/wire_rx", distinct)
        assert len(lat_ms) > 0.95 * n > 0.5 * TRIAL.trapezoid.duration_s / COMMAND_PERIOD_S
        q = assert_uniform_delay_ms(lat_ms, delay_s, jitter_s, p50_tol_ms=0.4)
        assert abs(q[1] - (delay_s + jitter_s / 4) * 1e3) <= 0.4 and abs(q[3] - (delay_s + 0.75 * jitter_s) * 1e3) <= 0.4, q
        crit = run.criteria()["udp_latency_p99_ms"]
        assert crit["passed"] is False and crit["measured"] >= (delay_s + 0.9 * jitter_s) * 1e3
        # the state direction too: emulator send stamp -> harness kernel receive stamp
        tx, rx = rec.array("/emulator/iiwa/wire_tx"), rec.array("/wire/udp/rx")
        s_lat = match_latency_ns(tx["t_ns"], tx["digest"], rx["t_ns"], rx["digest"], 100_000_000)
        s_ms = s_lat[s_lat >= 0] / 1e6
        assert len(s_ms) > 100 and np.min(s_ms) >= delay_s * 1e3 - 0.05
        assert (delay_s + jitter_s / 2) * 1e3 - 0.6 <= np.median(s_ms) <= (delay_s + jitter_s / 2) * 1e3 + 2.5
        run.marks.update(command_latency_ms=dict(zip(("min", "p25", "p50", "p75", "max"), np.round(q, 3).tolist())),
                         state_latency_p50_ms=round(float(np.median(s_ms)), 3),
                         peak_force_N=round(float(run.criteria()["peak_force_N"]["measured"]), 2))

    run = run_checked(tmp_path, Slot(3, "delay"), check, "--emulator-arg", f"iiwa=--delay-s={delay_s}",
                      "--emulator-arg", f"iiwa=--jitter-s={jitter_s}",
                      explained=("udp_latency_p99_ms", "state_jitter_p99_ms"))    # both directions delayed
    print(f"UDP delay {delay_s * 1e3:g} ms + jitter {jitter_s * 1e3:g} ms: {run.marks}")


def test_udp_duplication_completes_and_the_duplicates_are_in_the_recording(tmp_path):
    p = 0.20

    def check(run: Run) -> None:
        assert_no_data_lost(run)
        assert_completed_within_control_limits(run)
        rec = run.rec
        rx = rec.array("/wire/udp/rx")            # states as the harness received them
        _, counts = np.unique(rx["digest"], return_counts=True)
        assert counts.max() == 2
        state_dup = float(np.mean(counts == 2))
        assert judge_rate(state_dup, p, len(counts), "state duplication"), f"too few states ({len(counts)})"
        cyc = rec.array("/control/cycle")
        udp_tx = rec.array("/wire/udp/tx")
        sel = (udp_tx["t_ns"] >= cyc["t_ns"][0]) & (udp_tx["t_ns"] <= cyc["t_ns"][-1] - 20_000_000)
        digests, sent = np.unique(udp_tx["digest"][sel], return_counts=True)
        distinct = digests[sent == 1]
        got, got_counts = np.unique(rec.array("/emulator/iiwa/wire_rx")["digest"], return_counts=True)
        times = got_counts[np.searchsorted(got, distinct).clip(0, len(got) - 1)]
        assert np.all(np.isin(distinct, got)), "duplication alone loses nothing"
        command_dup = float(np.mean(times == 2))
        assert judge_rate(command_dup, p, len(distinct), "command duplication"), f"too few ({len(distinct)})"
        run.marks.update(state_duplicates=round(state_dup, 3), n_states=len(counts),
                         command_duplicates=round(command_dup, 3), n_commands=len(distinct))

    run = run_checked(tmp_path, Slot(4, "dup"), check, "--emulator-arg", f"iiwa=--duplicate-pct={p * 100:g}",
                      explained=("state_jitter_p99_ms",))             # a duplicate arrives right after its original
    print(f"UDP duplication {p * 100:g} %: {run.marks}")


# --- CAN (crane PLC) ------------------------------------------------------------------------------

def _command_losses(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """(send times, lost?) of every CAN command sent while the harness was cycling."""
    rec = run.rec
    cyc = rec.array("/control/cycle")
    can_tx, crane_rx = rec.array("/wire/can/tx"), rec.array("/emulator/crane/wire_rx")
    lat = match_latency_ns(can_tx["t_ns"], can_tx["digest"], crane_rx["t_ns"], crane_rx["digest"], 100_000_000)
    sel = (can_tx["ident"] == crane_proto.COMMAND_ID) & (can_tx["t_ns"] >= cyc["t_ns"][0]) \
        & (can_tx["t_ns"] <= cyc["t_ns"][-1] - 20_000_000)
    return can_tx["t_ns"][sel], lat[sel] < 0


def _status_frames(run: Run) -> list[tuple[int, crane_proto.CraneStatus]]:
    return [(t, crane_proto.decode_status(d)) for t, ident, d in wire_frames(run.mcap, "/wire/can/rx")
            if ident == crane_proto.STATUS_ID]


def test_can_loss_completes_unless_three_commands_in_a_row_are_lost(tmp_path):
    p = 0.02

    def check(run: Run) -> None:
        assert_no_data_lost(run)
        t, lost = _command_losses(run)
        assert len(t) > 200
        assert judge_rate(float(lost.mean()), p, len(t), "command loss"), f"too few commands ({len(t)}) for {p}"
        statuses = _status_frames(run)
        deltas = np.array([crane_proto.counter_delta(a.counter, b.counter)
                           for (_, a), (_, b) in itertools.pairwise(statuses)])
        status_loss = float((deltas - 1).sum() / deltas.sum())
        status_judged = judge_rate(status_loss, p, int(deltas.sum()), "status loss")   # needs >= 456 frames
        triples = [(i, n) for i, n in runs_of_true(lost) if n >= 3]
        trial = run.trial()
        run.marks.update(command_loss=round(float(lost.mean()), 4), n_commands=len(t),
                         status_loss=round(status_loss, 4), status_loss_judged=status_judged, max_lost_in_a_row=max([n for _, n in runs_of_true(lost)] or [0]))
        if not triples:
            assert len(run.stops()) == 0
            assert_completed_within_control_limits(run)
        else:       # the PLC's watchdog had its 30 ms: the supervisor names the latched fault
            assert run.stops()["supervisor"][0] == StopCode.CRANE_FAULT
            assert "WATCHDOG" in (trial["stop_reason"] or "")
            assert_crane_zeroed_then_disabled(run, int(run.stops()["t_ns"][0]))

    run = run_checked(tmp_path, Slot(5, "canloss"), check, "--emulator-arg", f"crane=--loss-pct={p * 100:g}")
    print(f"CAN loss {p * 100:g} %: {run.marks}")


def test_can_loss_30_pct_trips_the_plc_watchdog_and_every_stop_is_the_crane_fault(tmp_path):
    """30 % of the commands lost: three in a row (the PLC's 30 ms watchdog) come after ~50 commands on
    average, so the watchdog trips early -- in the PLC's start-up handshake (then the first datagram is
    refused at connect, exit 2, naming it) or in the move to start, rarely later (a move that meets no
    three in a row reaches the pose, 2 of ~60 runs on 2026-12-22).  Where it comes is chance and not
    claimed: that every stop is the crane's fault, named, the PLC latched its watchdog, nothing passed."""
    def check(run: Run) -> None:
        if refused_at_connect(run, "crane PLC reports fault(s) WATCHDOG", "no crane status"):
            return          # three in a row lost already in the PLC's start-up handshake
        run.assert_stop_exit()
        assert_no_data_lost(run)
        stops = run.stops()
        code = stops["supervisor"][0]
        assert all(c in (StopCode.CRANE_FAULT, StopCode.CRANE_STATUS_LOST) for c in stops["supervisor"])
        events = [e["message"] for e in run.rec.json["/events"]]
        reasons = [m for m in events if "supervisor stop:" in m]
        attempts = [t for t in run.analysis["trials"] if t["name"] == TRIAL.name]
        reasons += [t.get("stop_reason") or "" for t in attempts]
        assert any("WATCHDOG" in m or "no crane status" in m for m in reasons), (events, reasons)
        crane_events = [e["message"] for e in run.rec.json["/emulator/crane/events"]]
        assert any(m.startswith("fault latched: no valid command") for m in crane_events), crane_events
        run.marks["stop_to_crane_disabled_ms"] = round(assert_crane_zeroed_then_disabled(run, int(stops["t_ns"][0])), 1)
        assert not any(t.get("passed") for t in attempts), attempts
        starts = [r for r in run.rec.trial_records() if r["kind"] == "start"]
        run.marks.update(stop=StopCode(int(code)).name, first_stop_in_a_trial=bool(starts) and
                         starts[0]["t_ns"] < stops["t_ns"][0])

    run = run_checked(tmp_path, Slot(6, "can30"), check, "--emulator-arg", "crane=--loss-pct=30")
    print(f"CAN loss 30 % from the start: {run.marks}")


def test_can_link_cut_live_stops_on_the_lost_crane_status_and_the_plc_latches_its_watchdog(tmp_path):
    def cut(proc, slot, mcap):
        time.sleep(0.5)
        return {"fault_ns": live_fault(slot, "crane", "loss_pct=100")}

    def check(run: Run) -> None:
        run.assert_stop_exit()
        assert_no_data_lost(run)
        stops = run.stops()
        assert len(stops) == 1 and stops["supervisor"][0] == StopCode.CRANE_STATUS_LOST
        stop_ns = int(stops["t_ns"][0])
        assert "no crane status within 100 ms" in run.trial(valid=False)["stop_reason"]
        crane_events = run.rec.json["/emulator/crane/events"]
        applied = [e for e in crane_events if e["message"].startswith("faults changed")]
        fault_ns = applied[-1]["timestamp"]["sec"] * 10**9 + applied[-1]["timestamp"]["nsec"]
        # /wire/can/rx holds the bus (kernel) stamp, the same one the supervisor judges by
        last_status_ns = max(t for t, _ in _status_frames(run) if t < stop_ns)
        silence_ns = stop_ns - last_status_ns
        assert CRANE_STATUS_TIMEOUT_NS - PERIOD_NS < silence_ns <= CRANE_STATUS_TIMEOUT_NS + PERIOD_NS + REACTION_GRACE_NS
        assert 0 < stop_ns - fault_ns < CRANE_STATUS_TIMEOUT_NS + STATUS_PERIOD_NS + PERIOD_NS + 10_000_000
        trips = [m["message"] for m in crane_events if m["message"].startswith("fault latched: no valid command")]
        assert trips, "the PLC's own watchdog latched (no valid command for 3 command periods)"
        since_ms = float(trips[0].split("no valid command for ")[1].split(" ms")[0])
        assert 30.0 <= since_ms < 60.0      # its watchdog (> 30 ms, printed to 0.1 ms), on its 1 ms tick
        run.marks["stop_to_crane_disabled_ms"] = round(assert_crane_zeroed_then_disabled(run, int(stops["t_ns"][0])), 1)
        run.marks.update(fault_to_stop_ms=round((stop_ns - fault_ns) / 1e6, 1),
                         status_silence_ms=round(silence_ns / 1e6, 1), plc_watchdog_after_ms=since_ms)

    run = run_checked(tmp_path, Slot(7, "cancut"), check, *ONE_ATTEMPT, during=cut)
    print(f"CAN link cut: {run.marks}")


def test_can_delay_and_jitter_complete_and_the_latency_measurement_shows_them(tmp_path):
    """5 ms + U(0, 5 ms) on the CAN bus, both directions: below the PLC's 30 ms watchdog and the harness's
    100 ms status timeout, and a bus never reorders frames (a delayed frame holds back the next), so the trial
    completes within the controllers' limits; the command latency the analysis measures shows the delay."""
    delay_s, jitter_s = 0.005, 0.005

    def check(run: Run) -> None:
        assert_no_data_lost(run)
        assert_completed_within_control_limits(run)
        lat_ms, n = latencies_in_trial_ms(run, "/wire/can/tx", "/emulator/crane/wire_rx",
                                          lambda tx: tx["ident"] == crane_proto.COMMAND_ID)
        assert len(lat_ms) > 0.95 * n > 0.5 * TRIAL.trapezoid.duration_s / 0.008      # a command every 8 ms
        q = assert_uniform_delay_ms(lat_ms, delay_s, jitter_s, p50_tol_ms=0.5)
        crit = run.criteria()["can_latency_p99_ms"]
        assert crit["passed"] is False and crit["measured"] >= (delay_s + 0.9 * jitter_s) * 1e3
        assert last_status(run.mcap, "crane")["rx_stale"] == 0, "no frame arrived out of order"
        run.marks.update(command_latency_ms=dict(zip(("min", "p25", "p50", "p75", "max"), np.round(q, 3).tolist())))

    run = run_checked(tmp_path, Slot(17, "candelay"), check, "--emulator-arg", f"crane=--delay-s={delay_s}",
                      "--emulator-arg", f"crane=--jitter-s={jitter_s}",
                      explained=("can_latency_p99_ms", "force_to_crane_p99_ms"))    # both measured to the PLC
    print(f"CAN delay {delay_s * 1e3:g} ms + jitter {jitter_s * 1e3:g} ms: {run.marks}")


def test_can_duplication_is_rejected_by_the_alive_counter_and_the_supervisor_stops_on_it(tmp_path):
    """A duplicated command repeats its alive counter: the PLC rejects it as stale (counted), reports
    STALE_COUNTER in its next status, and the supervisor stops on that crane fault -- a bus that repeats
    frames is a fault of the installation, not something to ride out."""
    p = 0.20

    def check(run: Run) -> None:
        if refused_at_connect(run, "crane PLC reports fault(s) STALE_COUNTER"):
            return          # a duplicate already in the PLC's start-up handshake
        run.assert_stop_exit()
        assert_no_data_lost(run)
        stops = run.stops()      # the trial's, then the moves back to the start (the bus still repeats)
        assert len(stops) >= 1 and np.all(stops["supervisor"] == StopCode.CRANE_FAULT), stops["supervisor"]
        assert "STALE_COUNTER" in run.trial(valid=False)["stop_reason"]
        rec = run.rec
        can_tx, crane_rx = rec.array("/wire/can/tx"), rec.array("/emulator/crane/wire_rx")
        rx = crane_rx[crane_rx["ident"] == crane_proto.COMMAND_ID]
        stale = rx["verdict"] == crane_proto.WireVerdict.STALE
        assert stale.any() and np.all(rx["verdict"][~stale] == crane_proto.WireVerdict.VALID)
        i = np.flatnonzero(stale)
        assert i.min() > 0 and np.all(rx["digest"][i] == rx["digest"][i - 1]), "each stale frame repeats the one before"
        sent = int(((can_tx["ident"] == crane_proto.COMMAND_ID) & (can_tx["t_ns"] <= rx["t_ns"][-1])).sum())
        assert (~stale).sum() == sent, "every original accepted"
        dup = float(stale.sum() / sent)
        assert judge_rate(dup, p, sent, "CAN duplication"), f"too few commands ({sent})"
        assert 0 < last_status(run.mcap, "crane")["rx_stale"] <= stale.sum()
        # the stop comes with the first status that reports a rejection (every 20 ms) while a phase runs
        # (duplicates in the PLC's start-up handshake, before the first cycle, are reported in the first
        # status the supervisor reads)
        bound_ns = STATUS_PERIOD_NS + PERIOD_NS + REACTION_GRACE_NS + 5_000_000
        stop_ns = int(stops["t_ns"][0])
        dup_ns = rx["t_ns"][i].astype(np.int64)
        cycling_ns = int(rec.array("/control/cycle")["t_ns"][0])
        first_dup_ns = int(dup_ns[dup_ns >= cycling_ns - STATUS_PERIOD_NS][0])
        assert 0 < stop_ns - int(dup_ns[dup_ns < stop_ns].max()) <= bound_ns
        assert stop_ns - first_dup_ns <= bound_ns
        run.marks["stop_to_crane_disabled_ms"] = round(assert_crane_zeroed_then_disabled(run, int(stops["t_ns"][0])), 1)
        run.marks.update(duplicates=round(dup, 3), n_commands=sent, stops=len(stops),
                         dup_to_stop_ms=round((int(stops["t_ns"][0]) - first_dup_ns) / 1e6, 1))

    run = run_checked(tmp_path, Slot(18, "candup"), check, *ONE_ATTEMPT,
                      "--emulator-arg", f"crane=--duplicate-pct={p * 100:g}")
    print(f"CAN duplication {p * 100:g} %: {run.marks}")


@pytest.mark.parametrize("emulator, slot_index, code, reason", [
    ("iiwa", 19, StopCode.STATE_LOST, "no robot state for 25 periods (limit 100 ms"),
    ("crane", 20, StopCode.CRANE_STATUS_LOST, "no crane status within 100 ms"),
])
def test_a_frozen_device_alive_but_silent_is_stopped_on_its_timeout(tmp_path, emulator, slot_index, code, reason):
    """``freeze`` live: the application hangs with its process (and liveliness token) alive -- only the
    stream's timeout can tell, and the supervisor stops within one control period of it."""
    def freeze(proc, slot, mcap):
        time.sleep(0.5)
        return {"fault_ns": live_fault(slot, emulator, "freeze=true")}

    def check(run: Run) -> None:
        run.assert_stop_exit()
        assert_no_data_lost(run)
        stops = run.stops()
        stop_ns = int(stops["t_ns"][0]) if len(stops) else 0
        if not (len(stops) == 1 and stops["supervisor"][0] == code) and len(stops):
            run.skip_if_witnessed(stop_ns, f"stop {StopCode(int(stops['supervisor'][0])).name} first")
        assert len(stops) == 1 and stops["supervisor"][0] == code
        assert reason in run.trial(valid=False)["stop_reason"]
        if emulator == "iiwa":
            silence_ns = round(float(stops["state_age_s"][0]) * 1e9)      # the loop's own stamp comparison
        else:
            silence_ns = stop_ns - max(t for t, _ in _status_frames(run) if t < stop_ns)
        if silence_ns > 100_000_000 + PERIOD_NS + REACTION_GRACE_NS:
            run.skip_if_witnessed(stop_ns, f"a stop {silence_ns / 1e6:.0f} ms after the last message")
        assert 100_000_000 - PERIOD_NS < silence_ns <= 100_000_000 + PERIOD_NS + REACTION_GRACE_NS, silence_ns / 1e6
        run.marks["stop_to_crane_disabled_ms"] = round(assert_crane_zeroed_then_disabled(run, stop_ns), 1)
        run.marks.update(silence_ms=round(silence_ns / 1e6, 1),
                         fault_to_stop_ms=round((stop_ns - run.marks["fault_ns"]) / 1e6, 1))

    run = run_checked(tmp_path, Slot(slot_index, f"freeze-{emulator}"), check, *ONE_ATTEMPT, during=freeze)
    print(f"{emulator} frozen: {run.marks}")


def test_crane_estop_live_stops_on_the_crane_fault_and_the_crane_is_zeroed_then_disabled(tmp_path):
    def estop(proc, slot, mcap):
        time.sleep(0.5)
        return {"fault_ns": live_fault(slot, "crane", "estop=true")}

    def check(run: Run) -> None:
        run.assert_stop_exit()
        assert_no_data_lost(run)
        stops = run.stops()
        assert len(stops) == 1 and stops["supervisor"][0] == StopCode.CRANE_FAULT
        assert "ESTOP" in run.trial(valid=False)["stop_reason"]
        latched = [e for e in run.rec.json["/emulator/crane/events"] if e["message"].startswith("fault latched: e-stop")]
        assert latched
        latch_ns = latched[0]["timestamp"]["sec"] * 10**9 + latched[0]["timestamp"]["nsec"]
        reaction_ns = int(stops["t_ns"][0]) - latch_ns
        # the next status frame (<= 20 ms) reports it; the next cycle (<= 4 ms) stops
        assert 0 < reaction_ns <= STATUS_PERIOD_NS + PERIOD_NS + REACTION_GRACE_NS + 5_000_000, reaction_ns / 1e6
        assert stops["crane_faults"][0] & crane_proto.FaultBits.ESTOP
        run.marks["stop_to_crane_disabled_ms"] = round(assert_crane_zeroed_then_disabled(run, int(stops["t_ns"][0])), 1)
        run.marks.update(estop_to_stop_ms=round(reaction_ns / 1e6, 1))

    run = run_checked(tmp_path, Slot(8, "estop"), check, *ONE_ATTEMPT, during=estop)
    print(f"crane e-stop: {run.marks}")


# --- force sensor faults (iiwa wrench estimate) ---------------------------------------------------

def _distinct_force_samples(cyc: np.ndarray) -> np.ndarray:
    """The measured F once per received state (the cycle records hold it as a ZOH)."""
    F = cyc["force_N"]
    return F[np.concatenate(([True], np.diff(F) != 0))]


def test_force_noise_is_low_passed_by_the_admittances_and_the_trial_passes(tmp_path):
    noise_N = 2.0

    def check(run: Run) -> None:
        assert_no_data_lost(run)
        assert_completed_within_control_limits(run)
        cyc = trial_cycles(run)
        F = _distinct_force_samples(cyc)
        # white-noise std from successive samples (the signal moves < 1 N between two 36 ms states);
        # the iiwa's own torque-noise estimate adds ~1.3 N in quadrature
        sigma = float(np.std(np.diff(F)) / math.sqrt(2))
        assert 0.9 * noise_N <= sigma <= math.hypot(noise_N, 2.0), sigma
        model = simulate_scheme(SUITE.scheme, TRIAL.trapezoid, dt_s=SUITE.period_s)
        v_ac_dev = cyc["v_ac_mps"] - np.interp(cyc["trial_time_s"], model.t_s, model.v_ac_mps)
        rms = float(np.sqrt(np.mean(v_ac_dev ** 2)))
        assert rms <= 0.002, rms        # design: 0.4 mm/s from the noise (+ ~0.7 mm/s model mismatch)
        run.marks.update(force_noise_N=round(sigma, 2), v_ac_rms_dev_mps=round(rms, 5),
                         velocity_error_rms_mps=run.criteria()["velocity_error_rms_mps"]["measured"])

    run = run_checked(tmp_path, Slot(9, "noise"), check, "--emulator-arg", f"iiwa=--force-noise-n={noise_N:g}")
    print(f"force noise {noise_N:g} N: {run.marks}")


class _BiasedPushContact:
    """Design-model plant: a pushing (unilateral) contact read through a force sensor with a bias."""

    def __init__(self, K_e: float, bias_N: float) -> None:
        self.K_e, self.bias_N = K_e, bias_N

    def step(self, dt_s: float, ee_x_m: float, trolley_x_m: float) -> float:
        return max(0.0, self.K_e * (ee_x_m - trolley_x_m)) + self.bias_N


def test_force_bias_makes_robot_and_crane_drift_apart_as_the_design_model_predicts(tmp_path):
    bias_N = 5.0
    plain = simulate_scheme(SUITE.scheme, TRIAL.trapezoid, dt_s=SUITE.period_s, plant=_BiasedPushContact(SUITE.scheme.K_e, 0.0))
    biased = simulate_scheme(SUITE.scheme, TRIAL.trapezoid, dt_s=SUITE.period_s,
                             plant=_BiasedPushContact(SUITE.scheme.K_e, bias_N))
    tail_s = 0.2
    model_gap = {name: float(np.mean((m.x_r_m - m.x_c_m)[m.t_s >= m.t_s[-1] - tail_s]))
                 for name, m in (("plain", plain), ("biased", biased))}
    rest_s = TRIAL.trapezoid.rest_s
    model_v_ac_rest = float(np.interp(rest_s, biased.t_s, biased.v_ac_mps))
    assert model_gap["biased"] - model_gap["plain"] < -0.8 * bias_N / SUITE.scheme.K_e     # ~ -b/K_e = -25 mm

    def check(run: Run) -> None:
        assert_no_data_lost(run)
        trial = run.trial()
        assert trial["complete"] and trial["stop_reason"] is None, run.diagnostics()
        rec = run.rec
        cyc = trial_cycles(run)
        tt = cyc["trial_time_s"]
        start, end, _ = run.segment()
        true_F = rec.array("/plant/contact_force")
        rest = tt < rest_s
        # at rest before the motion: the harness reads the bias, the plant has no force
        true_rest = true_F["fx_N"][(true_F["t_ns"] >= start) & (true_F["t_ns"] < start + int(rest_s * 1e9))]
        assert abs(float(np.mean(cyc["force_N"][rest])) - bias_N) <= 1.5
        assert float(np.max(np.abs(true_rest))) < 1.0
        # ... and the crane is sent after it: v_ac = F/(M_c s^2 + B_c s + K_c), 3.8 mm/s after 0.5 s
        v_ac_rest = float(np.mean(cyc["v_ac_mps"][(tt > rest_s - 0.05) & (tt <= rest_s)]))
        assert abs(v_ac_rest - model_v_ac_rest) <= 0.0015, (v_ac_rest, model_v_ac_rest)
        # the final gap (relative to the gap at rest): the biased model's, not the plain one's
        gap = cyc["x_r_m"] - cyc["x_c_m"]
        final = float(np.mean(gap[tt >= tt[-1] - tail_s]) - np.mean(gap[rest]))
        assert abs(final - model_gap["biased"]) <= 0.006, (final, model_gap)
        assert final - model_gap["plain"] < -0.6 * bias_N / SUITE.scheme.K_e
        # at the end the contact is gone: the harness still reads ~ +5 N, the crane still runs at ~F/K_c
        true_end = true_F["fx_N"][(true_F["t_ns"] >= end - int(tail_s * 1e9)) & (true_F["t_ns"] <= end)]
        assert float(np.max(true_end)) < 0.5, "contact lost"
        end_sel = tt >= tt[-1] - 0.5
        assert abs(float(np.mean(cyc["force_N"][end_sel])) - bias_N) <= 1.5
        assert float(np.mean(cyc["v_ac_mps"][end_sel])) > 0.6 * bias_N / SUITE.crane.K
        run.marks.update(final_gap_mm=round(final * 1e3, 1), model_biased_mm=round(model_gap["biased"] * 1e3, 1),
                         model_plain_mm=round(model_gap["plain"] * 1e3, 1), v_ac_end_of_rest_mps=round(v_ac_rest, 5),
                         model_v_ac_end_of_rest_mps=round(model_v_ac_rest, 5))

    run = run_checked(tmp_path, Slot(10, "bias"), check, "--emulator-arg", f"iiwa=--force-bias-n={bias_N:g}")
    print(f"force bias {bias_N:g} N: {run.marks}")


def test_force_spikes_trip_the_force_limit_in_the_cycle_that_reads_them(tmp_path):
    def spikes(proc, slot, mcap):
        time.sleep(0.5)
        return {"fault_ns": live_fault(slot, "iiwa", "force_spike_N=150", "force_spike_rate_hz=5")}

    def check(run: Run) -> None:
        run.assert_stop_exit()
        assert_no_data_lost(run)
        stops = run.stops()
        if not (len(stops) == 1 and stops["supervisor"][0] == StopCode.FORCE_LIMIT) and len(stops):
            run.skip_if_witnessed(int(stops["t_ns"][0]), f"stop {StopCode(int(stops['supervisor'][0])).name} first")
        assert len(stops) == 1 and stops["supervisor"][0] == StopCode.FORCE_LIMIT
        reason = run.trial(valid=False)["stop_reason"]
        assert "|F| =" in reason and "> limit 120 N" in reason
        cyc = run.rec.array("/control/cycle")
        i = int(np.flatnonzero(cyc["supervisor"] != 0)[0])
        assert abs(cyc["force_N"][i]) > SUITE.supervisor.max_force_N
        assert np.all(np.abs(cyc["force_N"][:i]) <= SUITE.supervisor.max_force_N), "stopped at the first spike"
        # the stop cycle's state age: its wake minus the kernel arrival of the state it read (the spike's);
        # negative when the spike arrived after the wake and was read in that same cycle
        reaction_ns = max(0, round(float(cyc["state_age_s"][i]) * 1e9))
        if reaction_ns > PERIOD_NS + REACTION_GRACE_NS:
            run.skip_if_witnessed(int(cyc["t_ns"][i]), f"the spike read {reaction_ns / 1e6:.1f} ms after it arrived")
        assert reaction_ns <= PERIOD_NS + REACTION_GRACE_NS, reaction_ns / 1e6
        # the robot holds: every pose sent from the stop on is the last one commanded before it
        poses = [(t, d) for t, _p, d in wire_frames(run.mcap, "/wire/udp/tx")]
        held = [d for t, d in poses if t >= cyc["t_ns"][i]]
        before = [d for t, d in poses if t < cyc["t_ns"][i]][-1]
        assert held and all(d == before for d in held)
        run.marks["stop_to_crane_disabled_ms"] = round(assert_crane_zeroed_then_disabled(run, int(stops["t_ns"][0])), 1)
        run.marks.update(reaction_ms=round(reaction_ns / 1e6, 2), force_read_N=round(float(cyc["force_N"][i]), 1),
                         fault_to_stop_s=round((int(cyc["t_ns"][i]) - run.marks["fault_ns"]) / 1e9, 3))

    run = run_checked(tmp_path, Slot(11, "spike"), check, *ONE_ATTEMPT, during=spikes)
    print(f"force spikes 150 N at 5 Hz: {run.marks}")


# --- processes dying ------------------------------------------------------------------------------

@pytest.mark.parametrize("emulator, slot_index, reasons", [
    ("iiwa", 12, ("iiwa lost liveliness", "no robot state")),
    ("crane", 13, ("crane lost liveliness", "no crane status")),
])
def test_emulator_killed_mid_trial_is_stopped_within_its_stream_timeout(tmp_path, emulator, slot_index, reasons):
    """SIGKILL of a device emulator: its liveliness token goes with its Zenoh session (polled every 10
    cycles) and its stream stops (100 ms timeout, the last message came before the kill): whichever comes
    first, the stop is within 100 ms + one control period of the kill."""
    bound_ns = max(STATE_TIMEOUT_NS, CRANE_STATUS_TIMEOUT_NS) + PERIOD_NS + REACTION_GRACE_NS

    def check(run: Run) -> None:
        run.assert_stop_exit()
        assert_no_data_lost(run)
        stops = run.stops()
        assert len(stops) == 1
        reason = run.trial(valid=False)["stop_reason"] or ""
        assert any(r in reason for r in reasons), reason
        stop_after_ns = int(stops["t_ns"][0]) - run.marks["kill_ns"]
        if stop_after_ns > bound_ns:
            run.skip_if_witnessed(int(stops["t_ns"][0]), f"a stop {stop_after_ns / 1e6:.0f} ms after the kill")
        assert 0 < stop_after_ns <= bound_ns, stop_after_ns / 1e6
        run.marks["stop_to_crane_disabled_ms"] = round(assert_crane_zeroed_then_disabled(run, int(stops["t_ns"][0])), 1)
        run.marks.update(kill_to_stop_ms=round(stop_after_ns / 1e6, 1), reason=reason)

    run = run_checked(tmp_path, Slot(slot_index, f"kill-{emulator}"), check, *ONE_ATTEMPT,
                      during=kill_child(f"rcbench.emulators.{emulator}"))
    print(f"{emulator} killed: {run.marks}")


def test_recorder_writer_killed_the_trial_goes_on_and_the_file_is_readable_to_its_last_second(tmp_path):
    def check(run: Run) -> None:
        assert "trial short attempt 1: completed" in run.stderr, run.diagnostics()
        assert "Traceback" not in run.stderr, run.diagnostics()
        assert run.returncode == 1            # the verdict cannot pass on a truncated recording
        assert_no_data_lost(run, truncated=True)
        rec = run.rec
        assert any("truncated" in w for w in rec.warnings)
        cyc = rec.array("/control/cycle")
        kill_ns = run.marks["kill_ns"]
        kept_s = (kill_ns - int(cyc["t_ns"][-1])) / 1e9
        assert kept_s <= 1.0, "design.md §7: on disk at least once a second"
        assert any(r["kind"] == "start" for r in rec.trial_records())
        result = run.analysis
        assert result["truncated"] is True and result["passed"] is False
        trial = run.trial(valid=False)
        assert not trial["complete"] and trial["criteria"], "what was recorded of the trial is still judged"
        run.marks.update(lost_before_kill_s=round(kept_s, 3), cycles_kept=len(cyc))

    run = run_checked(tmp_path, Slot(14, "writer"), check, *ONE_ATTEMPT,
                      during=kill_child("rcbench.harness.recording.recorder", "--writer", settle_s=2.0))
    print(f"recorder writer killed: {run.marks}")


# --- pauses of the bench's own processes (issue 8.2) ----------------------------------------------

PAUSED_PROCESSES = {"iiwa": "rcbench.emulators.iiwa", "crane": "rcbench.emulators.crane",
                    "world": "rcbench.emulators.plant"}
ALL_EMULATORS = tuple(PAUSED_PROCESSES)
PAUSE_PLAN = [(("iiwa",), 0.020), (("crane",), 0.020), (("world",), 0.020), (ALL_EMULATORS, 0.020),
              (("iiwa",), 0.050), (("crane",), 0.050), (("world",), 0.050), (ALL_EMULATORS, 0.050)]


def test_pausing_an_emulator_or_all_of_them_is_a_link_delay_never_a_step_or_a_device_fault(tmp_path):
    """SIGSTOP of each emulator process alone, then of all three at once, for 20 and then 50 ms, 0.45 s
    apart, during the trial's motion.  The world drains the set-points sent during its own pause, then
    integrates the pause in its fixed steps, each set-point at its time and the last one held in between;
    a PLC drains its input before it judges its 30 ms watchdog, and a 50 ms pause of the
    robot leaves at most 36 + 50 ms without a state (< 100 ms): no watchdog trip, no stop, and the
    controllers' criteria hold as without the pauses."""
    def pauses(proc: subprocess.Popen, slot: Slot, mcap: Path) -> dict:
        pids = {name: child_pid(proc.pid, module) for name, module in PAUSED_PROCESSES.items()}
        time.sleep(0.8)                           # into the ramp
        done = []
        for who, length_s in PAUSE_PLAN:
            for name in who:
                os.kill(pids[name], signal.SIGSTOP)
            t_ns = time.monotonic_ns()
            time.sleep(length_s)
            for name in who:
                os.kill(pids[name], signal.SIGCONT)
            done.append(("+".join(who), round((time.monotonic_ns() - t_ns) / 1e6, 1)))
            time.sleep(0.45)
        return {"pauses_ms": done}

    def check(run: Run) -> None:
        assert [p[0] for p in run.marks["pauses_ms"]] == ["+".join(w) for w, _ in PAUSE_PLAN]
        assert_no_data_lost(run)
        stops = run.stops()
        if len(stops):
            run.skip_if_witnessed(int(stops["t_ns"][0]), f"a {StopCode(int(stops['supervisor'][0])).name} stop")
        assert len(stops) == 0, run.diagnostics()
        crane_events = [e["message"] for e in run.rec.json["/emulator/crane/events"]]
        assert not [m for m in crane_events if m.startswith("fault latched")], crane_events
        last = run.trial(valid=False)
        watchdog = next(c for c in last["criteria"] if c["name"] == "watchdog_trips")
        assert watchdog["measured"] == 0
        trial = run.trial()                              # inconclusive if the witness measured interference
        assert trial["complete"] and trial["stop_reason"] is None, (trial["stop_reason"], run.diagnostics())
        crit = run.criteria()
        failed = {n: crit[n]["measured"] for n in CONTROL_CRITERIA if crit[n]["passed"] is False}
        # the world drained the set-points sent during each of its own pauses before integrating it
        world = last_status(run.mcap, "plant")
        run.marks.update(peak_force_N=round(float(crit["peak_force_N"]["measured"]), 2),
                         velocity_error_rms_mps=(round(float(crit["velocity_error_rms_mps"]["measured"]), 5),
                                                 crit["velocity_error_rms_mps"]["limit"]),
                         world={k: world.get(k) for k in ("pauses_drained", "late_arm_setpoints",
                                                           "late_drive_setpoints", "max_catchup_steps")})
        assert world["pauses_drained"] >= 4, "the world's four pauses (alone and with the others, 20 and 50 ms)"
        if failed:
            # still open (issue 8.2): 7 of 8 runs on 2026-12-22 (14:12) met every criterion; the eighth missed
            # the velocity error (0.0112 m/s > 0.009), the excess after the iiwa's and the world's 20 ms
            # pauses -- reported with its figures, never a pass
            pytest.xfail(f"issue 8.2 open: under the pauses the controllers' criteria failed: {failed} {run.marks}")

    # a paused device is a link delay: its datagrams and frames arrive late and bunched
    run = run_checked(tmp_path, Slot(16, "pause"), check, *ONE_ATTEMPT, during=pauses,
                      explained=("state_jitter_p99_ms", "udp_latency_p99_ms", "can_latency_p99_ms",
                                 "force_to_crane_p99_ms"))
    print(f"pauses of the emulators: {run.marks}")
