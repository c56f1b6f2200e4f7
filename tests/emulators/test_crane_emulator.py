"""Crane PLC emulator: drive model and state machine in-process (synthetic clock, fake bus), then the
real process over udp_multicast with a raw python-can client (frames built by hand) and Zenoh."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace

import can
import pytest

from crane_bench import Bench, booted, command_bytes, running
from crane_reference import ref_crc8
from samples import split_samples, world_command

from rcbench.emulators.crane import AxisConfig, AxisDrive, CraneConfig, CraneEmulator, load_config
from rcbench.emulators.faults import FaultSettings
from rcbench.protocols import crane as proto
from rcbench.protocols.backplane import TROLLEY_POSITION, WIRE_EVENT, BackplaneConfig, open_session, payload_digest
from rcbench.protocols.crane import CraneState, FaultBits, LimitBits, WireVerdict
from rcbench.emulators.launcher import stop_processes




def decode_status_by_hand(data: bytes) -> tuple[int, int, int, int, int, int]:
    """(state, fault byte, crc error count, stale error count, flag byte, interface version) of a
    CraneStatus, CRC checked by hand."""
    assert len(data) == 8 and data[7] == ref_crc8(data[:7])
    return data[0], data[1], data[3], data[4], data[5], data[6] & 0x0F


# status byte 5
ENABLE_ACTIVE, RUN_ACTIVE, REMOTE, DRIVE_READY, BRAKE_RELEASED, INTERLOCK = (1 << k for k in range(6))


# --- in-process: drive model ------------------------------------------------------------------------

def ramp_lag_response(t: float, accel: float, v_final: float, tau: float) -> float:
    """Speed of a ramp (slope accel, saturating at v_final) through 1/(tau s + 1), from rest at t=0."""
    def r(x: float) -> float:   # response to a unit-slope ramp
        return 0.0 if x <= 0 else x - tau + tau * math.exp(-x / tau)
    return accel * (r(t) - r(t - v_final / accel))


def test_axis_drive_follows_ramp_limit_then_first_order_lag():
    cfg = AxisConfig(rated_speed_mps=0.5, accel_mps2=0.5, decel_mps2=0.25, tau_c_s=0.1, min_m=-10, max_m=10)
    drive = AxisDrive("trolley", cfg, 0.0)
    dt, worst, x_expected = 1e-4, 0.0, 0.0
    for k in range(1, 15001):
        drive.step(dt, 0.25)
        expected = ramp_lag_response(k * dt, 0.5, 0.25, 0.1)
        worst = max(worst, abs(drive.v_mps - expected))
        x_expected += expected * dt
    assert worst < 2e-4
    assert drive.x_m == pytest.approx(x_expected, abs=1e-4)
    # stopping uses the deceleration limit: setpoint slope -0.25 m/s^2
    drive.step(dt, 0.0)
    sp0 = drive.setpoint_mps
    for _ in range(2000):
        drive.step(dt, 0.0)
    assert sp0 - drive.setpoint_mps == pytest.approx(0.25 * 0.2, rel=1e-6)


def test_axis_drive_step_response_is_the_paper_first_order_lag():
    cfg = AxisConfig(rated_speed_mps=0.5, accel_mps2=1e9, decel_mps2=1e9, tau_c_s=0.1, min_m=-10, max_m=10)
    drive = AxisDrive("trolley", cfg, 0.0)
    for _ in range(100):                                 # one tau at 1 ms
        drive.step(0.001, 0.1)
    assert drive.v_mps == pytest.approx(0.1 * (1 - math.exp(-1)), rel=1e-9)


def test_axis_drive_limit_switch_stops_motion_into_the_limit_only():
    cfg = AxisConfig(rated_speed_mps=0.5, accel_mps2=0.5, decel_mps2=0.5, tau_c_s=0.1, min_m=-1, max_m=1)
    drive = AxisDrive("trolley", cfg, 0.9)
    for _ in range(3000):
        drive.step(0.001, 0.3)
    assert drive.at_max and drive.v_mps == 0.0
    overtravel = drive.x_m - 1.0
    assert 0 < overtravel < 0.3 ** 2 / (2 * 0.5) + 0.3 * 0.1 + 1e-3   # ramp stop distance plus lag
    for _ in range(2000):
        drive.step(0.001, -0.3)
    assert drive.v_mps < 0 and not drive.at_max


# --- in-process: state machine on a synthetic clock (tests/crane_bench.py) ----------------------------------

def test_boot_ready_enabled_running_and_disable():
    bench = Bench()
    bench.tick(100)
    assert bench.emu.state == CraneState.OFF
    bench.command(5000)                    # commands while OFF are checked but do not activate
    bench.tick(101)
    assert bench.emu.state == CraneState.READY and bench.trolley.v_mps == 0.0
    bench.run(0.05, enable=False)
    bench.run(0.05, run=False)             # Enable (dead-man) with zero reference
    assert bench.emu.state == CraneState.ENABLED and bench.trolley.v_mps == 0.0
    bench.run(0.05, run=True)              # Run with zero reference: brake released
    assert bench.emu.state == CraneState.REMOTE_ACTIVE and bench.emu.brake_released
    bench.run(1.0, trolley=5000)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE
    assert bench.trolley.v_mps == pytest.approx(0.25, abs=1e-3)     # 50 % of 0.5 m/s
    bench.run(0.05, trolley=5000, enable=False)
    assert bench.emu.state == CraneState.STOPPING and bench.emu.brake_released
    bench.run(1.5, trolley=5000, enable=False)
    assert bench.emu.state == CraneState.READY and bench.trolley.v_mps == 0.0 and not bench.emu.brake_released
    assert set(bench.verdicts()) == {WireVerdict.VALID}


def test_run_low_stops_to_enabled_and_needs_a_new_run_edge():
    bench = running()
    bench.run(1.0, trolley=5000)
    bench.run(0.05, trolley=5000, run=False)
    assert bench.emu.state == CraneState.STOPPING
    bench.run(1.5, trolley=5000, run=False)
    assert bench.emu.state == CraneState.ENABLED and bench.trolley.v_mps == 0.0
    bench.run(0.5, trolley=5000)           # Run edge with a non-zero reference: refused
    assert bench.emu.state == CraneState.ENABLED and bench.trolley.v_mps == 0.0
    bench.run(0.05, run=False)
    bench.run(0.05)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE
    bench.run(0.05, run=False, enable=False)
    assert bench.emu.state in (CraneState.STOPPING, CraneState.READY)
    bench.run(0.05, enable=False)
    assert bench.emu.state == CraneState.READY


def test_a_stop_ends_enabled_only_after_run_low_with_enable_held():
    """Enable dropped while stopping, or a switch to Local and back with Enable held: the stop ends READY,
    and the next start needs its own Enable edge at zero reference -- a 50 % reference held throughout
    never re-enables the crane."""
    bench = running()
    bench.run(1.0, trolley=5000)
    bench.run(0.05, trolley=5000, enable=False)           # Enable low: STOPPING ...
    assert bench.emu.state == CraneState.STOPPING
    bench.run(1.5, trolley=5000)                          # ... Enable high again while stopping
    assert bench.emu.state == CraneState.READY and bench.trolley.v_mps == 0.0
    bench.run(0.2, trolley=5000)                          # no edge: nothing, and never with a reference
    assert bench.emu.state == CraneState.READY and bench.emu.counters["interlock_rejects"] == 0

    bench = running()
    bench.run(1.0, trolley=5000)
    _set_faults(bench, local=True)
    bench.run(0.3, trolley=5000)
    _set_faults(bench)                                    # back to Remote, Enable held all along
    bench.run(1.5, trolley=5000)
    assert bench.emu.state == CraneState.READY and bench.trolley.v_mps == 0.0


def test_zero_reference_interlock_refuses_enable_and_run_and_never_moves():
    bench = booted()
    bench.run(0.05, enable=False)
    # Enable (with Run) rising while the reference asks 50 %: refused, flagged, counted, nothing moves
    bench.run(0.5, trolley=5000)
    assert bench.emu.state == CraneState.READY and bench.trolley.x_m == 0.57587 and bench.trolley.cmd_mps == 0.0
    assert bench.emu.counters["interlock_rejects"] == 1           # one edge, one reject
    status = bench.statuses()[-1]
    assert status.interlock_zero_ref and status.enable_active and status.state == CraneState.READY
    # going to zero with Enable held does not enable: the edge was consumed
    bench.run(0.2)
    assert bench.emu.state == CraneState.READY
    # Enable low clears the flag; an edge with a reference on another axis is refused too
    bench.run(0.05, enable=False)
    assert not bench.statuses()[-1].interlock_zero_ref
    bench.run(0.05, run=False, hoist=-300)
    assert bench.emu.state == CraneState.READY and bench.emu.counters["interlock_rejects"] == 2
    # a reference inside the dead band (0.05 % = 5 raw) counts as zero
    bench.run(0.05, enable=False)
    bench.run(0.05, run=False, trolley=5)
    assert bench.emu.state == CraneState.ENABLED and not bench.statuses()[-1].interlock_zero_ref
    # Run edge with a non-zero reference: refused
    bench.run(0.2, trolley=2000)
    assert bench.emu.state == CraneState.ENABLED and bench.emu.counters["interlock_rejects"] == 3
    assert bench.trolley.v_mps == 0.0 and bench.statuses()[-1].interlock_zero_ref
    assert all(d.x_m == bench.emu.config.initial_position(a) for a, d in bench.emu.drives.items())


def test_run_without_enable_and_run_held_through_enabling_start_nothing():
    bench = booted()
    bench.run(0.3, enable=False, run=True)                      # Run alone: ignored
    assert bench.emu.state == CraneState.READY
    assert not bench.statuses()[-1].run_active                   # Run counts only with Enable
    assert bench.emu.counters["run_without_enable"] == 1            # one edge, counted
    bench.run(0.05, enable=False)
    bench.run(0.3, run=True)                                     # Enable and Run rise together
    assert bench.emu.state == CraneState.ENABLED                 # enabled, but Run needs its own edge
    bench.run(0.05, run=False)
    bench.run(0.05, run=True)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE


def test_enable_held_through_boot_needs_a_new_edge():
    bench = Bench()
    bench.run(0.3, run=False)                                    # Enable high from power-up
    assert bench.emu.state == CraneState.READY
    bench.run(0.05, enable=False)
    bench.run(0.05, run=False)
    assert bench.emu.state == CraneState.ENABLED


def test_status_reports_version_remote_drive_ready_brake():
    bench = Bench()
    bench.tick(50)
    off = bench.statuses()[-1]
    assert off.state == CraneState.OFF and not off.drive_ready and off.remote
    assert off.interface_version == proto.INTERFACE_VERSION == 2
    bench.tick(200)
    bench.start()
    bench.run(0.5, trolley=3000)
    s = bench.statuses()[-1]
    assert (s.state, s.enable_active, s.run_active, s.remote, s.drive_ready, s.brake_released) == \
        (CraneState.REMOTE_ACTIVE, True, True, True, True, True)
    raw = decode_status_by_hand(bytes([m for m in bench.bus.sent if m.arbitration_id == proto.STATUS_ID][-1].data))
    assert raw[4] == ENABLE_ACTIVE | RUN_ACTIVE | REMOTE | DRIVE_READY | BRAKE_RELEASED and raw[5] == 2


def test_watchdog_trips_after_three_periods_ramps_and_needs_a_fault_reset():
    bench = running()
    bench.run(1.0, trolley=5000)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE
    # last valid command, then silence: the tick after "more than 30 ms" trips
    bench.command(5000)
    last_ns = bench.now_ns
    bench.tick(31)
    assert bench.emu.latched == FaultBits.NONE
    bench.tick(1)
    assert bench.emu.latched == FaultBits.WATCHDOG and bench.emu.state == CraneState.STOPPING
    assert bench.emu.last_watchdog_trip["since_last_valid_ms"] == pytest.approx(31.0)
    assert bench.emu.last_watchdog_trip["last_valid_rx_ns"] == last_ns
    # ramp to zero at the deceleration limit (0.5 m/s^2)
    sp0 = bench.trolley.setpoint_mps
    bench.tick(200)
    assert sp0 - bench.trolley.setpoint_mps == pytest.approx(0.5 * 0.2, abs=1e-9)
    bench.tick(1000)
    assert bench.emu.state == CraneState.FAULT and bench.trolley.v_mps == 0.0
    assert not bench.statuses()[-1].drive_ready
    # commands resume with Enable and Run high: no clearing, no motion; nor does an Enable edge clear
    bench.run(0.3, trolley=5000)
    bench.run(0.05, enable=False)
    bench.run(0.3, trolley=5000)
    assert bench.emu.state == CraneState.FAULT and bench.trolley.v_mps == 0.0
    assert FaultBits.WATCHDOG in bench.emu.reported_faults()
    # FaultReset with a non-zero reference: refused by the interlock, counted
    bench.run(0.05, trolley=5000, run=False, reset=True)
    assert bench.emu.state == CraneState.FAULT and bench.emu.counters["interlock_rejects"] == 1
    # FaultReset without Enable: ignored
    bench.run(0.05, enable=False)
    bench.run(0.05, enable=False, reset=True)
    assert bench.emu.state == CraneState.FAULT and bench.emu.counters["fault_resets_ignored"] == 1
    # FaultReset held high is no new edge when Enable comes
    bench.run(0.05, run=False, reset=True)
    assert bench.emu.state == CraneState.FAULT
    # a FaultReset pulse with zero reference: cleared, ENABLED (not running)
    bench.run(0.05, run=False)
    bench.fault_reset()
    assert bench.emu.state == CraneState.ENABLED and bench.emu.latched == FaultBits.NONE
    assert bench.emu.counters["fault_resets"] == 1 and bench.statuses()[-1].drive_ready
    bench.run(0.05)
    bench.run(0.5, trolley=5000)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE and bench.trolley.v_mps > 0.1
    assert bench.emu.counters["watchdog_trips"] == 1


def test_watchdog_is_judged_while_enabled_too():
    bench = booted()
    bench.run(0.05, enable=False)
    bench.run(0.05, run=False)
    assert bench.emu.state == CraneState.ENABLED
    bench.tick(40)
    assert bench.emu.latched == FaultBits.WATCHDOG
    bench.tick(20)
    assert bench.emu.state == CraneState.FAULT


def _stamped_command(bench: Bench, arrival_ns: int, trolley: int = 5000) -> None:
    """A command that reached the socket at ``arrival_ns`` (bench clock): its bus timestamp is that
    time in CLOCK_REALTIME seconds, as the kernel stamps it."""
    realtime_ns = arrival_ns + (time.time_ns() - time.monotonic_ns())
    bench.bus.inbox.append(can.Message(arbitration_id=proto.COMMAND_ID, timestamp=realtime_ns / 1e9, is_extended_id=False,
                                       data=command_bytes(trolley=trolley, counter=bench.counter)))
    bench.counter = (bench.counter + 1) % 16


def test_a_plc_paused_40_ms_with_commands_queued_reads_them_before_it_judges_its_watchdog():
    bench = running()
    bench.run(1.0, trolley=5000)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE
    # the PLC process stops for 40 ms (> the 30 ms watchdog) while the harness goes on commanding every
    # 10 ms: the frames wait in the socket with their arrival stamps
    paused_from = bench.now_ns
    for k in range(1, 5):
        _stamped_command(bench, paused_from + k * 10_000_000)
    bench.now_ns = paused_from + 40_500_000
    bench.tick()
    assert bench.emu.latched == FaultBits.NONE and bench.emu.state == CraneState.REMOTE_ACTIVE
    assert bench.emu.counters["watchdog_trips"] == 0
    assert bench.emu._last_valid_ns == pytest.approx(paused_from + 40_000_000, abs=1_000)   # the kernel stamp


def test_a_flood_beyond_one_ticks_share_does_not_hide_the_command_behind_it():
    from rcbench.emulators.crane import MAX_RX_PER_TICK

    bench = running()
    bench.run(1.0, trolley=5000)
    bench.tick(20)                                  # 30 ms since the last command: due now
    for _ in range(2 * MAX_RX_PER_TICK):            # garbage first, then the command that is in time
        bench.frame(b"\x00" * 8, can_id=0x300)
    bench.command(5000)
    bench.tick(2)                                   # 31 ms, but the input is not drained: not judged
    assert bench.emu.latched == FaultBits.NONE
    bench.tick(1)                                   # drained, the command read: in time
    assert bench.emu.latched == FaultBits.NONE and bench.emu.counters["rx_unknown_id"] == 2 * MAX_RX_PER_TICK
    bench.tick(31)                                  # then silence really trips it
    assert bench.emu.latched == FaultBits.WATCHDOG


def test_bad_frames_are_counted_flagged_and_never_move_the_crane():
    bench = booted()
    bench.command(0, enable=False)              # counter 0 accepted
    bench.tick(5)
    bench.frame(command_bytes(trolley=10000, counter=1, corrupt_crc=True))           # crc
    bench.frame(command_bytes(trolley=10000, counter=0))                             # stale: repeat
    bench.frame(command_bytes(trolley=10000, counter=12))                            # stale: 12 steps back
    bench.frame(command_bytes(trolley=10000, counter=1)[:7])                         # length
    bench.frame(command_bytes(trolley=10000, counter=1) + b"\x00", check=False)      # length 9 (bad DLC)
    bench.frame(command_bytes(trolley=10000, counter=1), can_id=0x7FF)               # unknown id
    bench.frame(command_bytes(trolley=10000, counter=1), is_extended_id=True)        # extended id
    bench.frame(b"", is_remote_frame=True, dlc=8)                                    # remote frame
    bench.frame(proto.encode_status(proto.CraneStatus(CraneState.READY, FaultBits.NONE, LimitBits.NONE, 0, 0,
                                                      True, 1)), can_id=proto.STATUS_ID)   # echo: ignored
    bench.tick(200)
    assert bench.verdicts() == [WireVerdict.VALID, WireVerdict.CRC, WireVerdict.STALE, WireVerdict.STALE,
                                WireVerdict.LENGTH, WireVerdict.LENGTH, WireVerdict.UNKNOWN_ID,
                                WireVerdict.FORMAT, WireVerdict.FORMAT]
    c = bench.emu.counters
    assert (c["rx_valid"], c["rx_crc"], c["rx_stale"], c["rx_length"], c["rx_unknown_id"], c["rx_format"],
            c["rx_echoes"]) == (1, 1, 2, 2, 1, 2, 1)
    assert bench.emu.state == CraneState.READY
    assert all(d.v_mps == 0.0 and d.x_m == bench.emu.config.initial_position(a) for a, d in bench.emu.drives.items())
    # the status frame of that period flagged crc and stale, with the count; the next one is clean
    statuses = [decode_status_by_hand(bytes(m.data)) for m in bench.bus.sent if m.arbitration_id == proto.STATUS_ID]
    flagged = [s for s in statuses if s[1] & (FaultBits.CRC | FaultBits.STALE_COUNTER)]
    assert flagged and flagged[0][1] & FaultBits.CRC and flagged[0][1] & FaultBits.STALE_COUNTER
    assert flagged[0][2] == 1 and statuses[-1][1] == 0
    # counter 1 is still fresh: the interface works after the garbage
    bench.counter = 1
    bench.start()
    bench.run(0.5, trolley=4000)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE and bench.trolley.v_mps > 0.1


def test_overspeed_requests_are_clamped_and_flagged():
    bench = running()
    bench.run(2.0, trolley=15000)
    assert bench.trolley.v_mps == pytest.approx(0.5, abs=1e-3)          # 100 % of rated, not 150 %
    assert FaultBits.OVERSPEED_REQUEST in bench.emu.reported_faults()
    bench.run(0.05, trolley=-32768)
    assert bench.trolley.cmd_mps == -0.5
    bench.run(0.05, trolley=10000)
    assert FaultBits.OVERSPEED_REQUEST not in bench.emu.reported_faults()
    assert bench.emu.state == CraneState.REMOTE_ACTIVE                   # not a latched fault


def test_limit_switch_bit():
    bench = running(initial_position_m={"x": 4.9, "y": 0.0, "z": 1.5})
    bench.run(2.0, trolley=10000)
    assert bench.emu.limits() == LimitBits.TROLLEY_MAX
    assert FaultBits.LIMIT_SWITCH in bench.emu.reported_faults() and bench.trolley.v_mps == 0.0
    bench.run(1.5, trolley=-5000)
    assert bench.emu.limits() == LimitBits.NONE and bench.trolley.v_mps < 0


def test_estop_latches_ramps_and_clears_only_after_release_and_reset():
    bench = running()
    bench.run(1.0, trolley=5000)
    old, bench.emu.faults = bench.emu.faults, FaultSettings(estop=True)
    bench.emu.on_faults_changed(old, bench.emu.faults)
    assert bench.emu.latched == FaultBits.ESTOP and bench.emu.state == CraneState.STOPPING
    bench.run(1.5, trolley=5000)
    assert bench.emu.state == CraneState.FAULT and bench.trolley.v_mps == 0.0
    bench.fault_reset()
    assert bench.emu.state == CraneState.FAULT                            # e-stop still open
    old, bench.emu.faults = bench.emu.faults, FaultSettings()
    bench.emu.on_faults_changed(old, bench.emu.faults)
    bench.run(0.1, trolley=5000)
    assert bench.emu.state == CraneState.FAULT                            # needs a FaultReset edge
    bench.fault_reset()
    assert bench.emu.state == CraneState.ENABLED
    bench.run(0.05)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE


def _set_faults(bench: Bench, **faults) -> None:
    old, bench.emu.faults = bench.emu.faults, FaultSettings(**faults)
    bench.emu.on_faults_changed(old, bench.emu.faults)


def test_local_mode_ignores_commands_stops_reports_and_needs_a_new_enable_edge():
    bench = running()
    bench.run(1.0, trolley=5000)
    _set_faults(bench, local=True)                # the key switch to Local, live
    bench.run(0.05, trolley=5000)
    assert bench.emu.state == CraneState.STOPPING and bench.trolley.cmd_mps == 0.0
    bench.run(1.5, trolley=5000)
    assert bench.emu.state == CraneState.READY and bench.trolley.v_mps == 0.0
    s = bench.statuses()[-1]
    assert not s.remote and not s.enable_active and not s.run_active and s.drive_ready
    assert bench.emu.counters["rx_ignored_local"] >= 150 and bench.emu.latched == FaultBits.NONE
    # Enable edges, resets, silence: nothing happens in Local (no watchdog either)
    bench.run(0.05, enable=False)
    bench.run(0.2, run=False)
    bench.tick(100)
    assert bench.emu.state == CraneState.READY and bench.emu.latched == FaultBits.NONE
    # back to Remote with Enable held: no start until a new Enable edge
    _set_faults(bench)
    bench.run(0.2, run=False)
    assert bench.emu.state == CraneState.READY and bench.statuses()[-1].remote
    bench.start()


def test_local_from_the_configuration():
    bench = booted(remote=False)
    bench.run(0.05, enable=False)
    bench.run(0.3, run=False)
    assert bench.emu.state == CraneState.READY and not bench.statuses()[-1].remote
    assert bench.emu.status()["remote"] is False


def test_dead_band_and_minimum_speed_give_zero():
    trolley = replace(CraneConfig().axes["trolley"], dead_band_pct=0.5, min_speed_pct=2.0)
    bench = running(axes={**CraneConfig().axes, "trolley": trolley})
    assert trolley.dead_band_raw == 50
    bench.run(0.5, trolley=50)                    # inside the dead band
    assert bench.trolley.cmd_mps == 0.0 and bench.trolley.v_mps == 0.0
    bench.run(0.5, trolley=-199)                  # outside the dead band, below the 2 % minimum speed
    assert bench.trolley.cmd_mps == 0.0 and bench.trolley.v_mps == 0.0
    assert bench.emu.state == CraneState.REMOTE_ACTIVE and bench.emu.brake_released
    bench.run(0.5, trolley=-200)                  # at the minimum speed: 1 cm/s
    assert bench.trolley.cmd_mps == pytest.approx(-0.01)
    assert trolley.shaped_speed_mps(10000) == 0.5 and trolley.shaped_speed_mps(51) == 0.0


def test_position_feedback_is_quantised_with_seeded_noise():
    bench = Bench(position_resolution_mm=0.1, position_noise_mm=0.2)
    bench.emu._encoder_rng.seed("fixed")
    bench.tick(4000)                              # 200 feedback cycles at standstill
    frames = [proto.decode_feedback(m.arbitration_id, bytes(m.data)) for m in bench.bus.sent
              if m.arbitration_id == proto.POSITION_BT_ID]
    trolley = [f.trolley_mm for f in frames]
    assert len(trolley) == 200
    assert all(abs(x / 0.1 - round(x / 0.1)) < 1e-6 for x in trolley)          # on the 0.1 mm grid
    mean = sum(trolley) / len(trolley)
    std = (sum((x - mean) ** 2 for x in trolley) / (len(trolley) - 1)) ** 0.5
    assert mean == pytest.approx(575.87, abs=0.06)                             # 5 sigma of the mean: 0.07
    assert 0.15 < std < 0.27                                                   # sqrt(0.2^2 + 0.1^2/12) = 0.202
    assert len(set(trolley)) > 5
    # the same seed gives the same samples; noise 0 gives the grid point of the true position
    a, b = CraneEmulator(BackplaneConfig(bench="x"), CraneConfig(), seed=7), \
        CraneEmulator(BackplaneConfig(bench="x"), CraneConfig(), seed=7)
    assert [a.encoder_mm(1.0) for _ in range(20)] == [b.encoder_mm(1.0) for _ in range(20)]
    quiet = CraneEmulator(BackplaneConfig(bench="x"), replace(CraneConfig(), position_noise_mm=0.0,
                                                               position_resolution_mm=0.5), seed=7)
    assert quiet.encoder_mm(0.57587) == pytest.approx(576.0) and quiet.encoder_mm(-0.00024) == pytest.approx(0.0)


def test_cyclic_frames_and_backplane_samples():
    bench = booted()
    bench.bus.sent.clear()
    bench.tx.samples.clear()
    bench.tick(1000)
    ids = [m.arbitration_id for m in bench.bus.sent]
    assert ids.count(proto.STATUS_ID) == 50 and ids.count(proto.POSITION_BT_ID) == 50
    assert ids.count(proto.POSITION_H_ID) == 50
    status = [proto.decode_status(bytes(m.data)) for m in bench.bus.sent if m.arbitration_id == proto.STATUS_ID]
    assert all(proto.counter_advanced(a.counter, b.counter) for a, b in zip(status, status[1:]))
    assert {s.state for s in status} == {CraneState.READY}
    bt = proto.decode_feedback(proto.POSITION_BT_ID, bytes(bench.bus.sent[1].data))
    # the encoder's: 0.1 mm resolution, 0.05 mm noise (std)
    assert bt.trolley_mm == pytest.approx(575.87, abs=0.35) and abs(bt.bridge_mm) <= 0.3
    t_ns, x, y, z = TROLLEY_POSITION.unpack(bench.position.samples[-1])
    assert (x, y, z) == (0.57587, 0.0, 1.5) and t_ns == bench.now_ns - 1_000_000
    truth = proto.CRANE_TRUTH.unpack(bench.truth.samples[-1])
    assert truth[1] == CraneState.READY and truth[2] == 0
    assert len(bench.tx.samples) == len(bench.bus.sent)
    tx = WIRE_EVENT.unpack(bench.tx.samples[-1])
    assert tx[1] == bench.bus.sent[-1].arbitration_id and tx[3] == payload_digest(bytes(bench.bus.sent[-1].data))


def test_wire_faults_act_on_received_and_sent_frames():
    bench = booted()
    bench.emu.faults = FaultSettings(delay_s=0.02)
    bench.command(0, run=False)
    bench.tick(19)
    assert bench.emu.state == CraneState.READY and bench.rx.samples == []
    bench.tick(2)
    assert bench.emu.state == CraneState.ENABLED
    assert WIRE_EVENT.unpack(bench.rx.samples[0])[0] >= bench.now_ns - 2_000_000   # stamped on delivery
    bench.emu.faults = FaultSettings(loss_pct=100.0)
    bench.tick(25)                                # frames already in the 20 ms delay queue go out
    bench.bus.sent.clear()
    bench.run(0.2, trolley=5000)                  # every command lost: the watchdog trips
    assert bench.emu.latched == FaultBits.WATCHDOG and bench.bus.sent == []
    assert bench.emu.counters["rx_valid"] == 1 and bench.emu.status()["rx_dropped_by_fault"] == 20


# --- configuration ---------------------------------------------------------------------------------

def test_packaged_toml_is_the_dataclass_default_and_rated_speeds_match_the_protocol():
    assert load_config() == CraneConfig()
    assert CraneConfig().rated_speeds == proto.DEFAULT_RATED_SPEEDS
    assert CraneConfig().watchdog_s == pytest.approx(0.03)


@pytest.mark.parametrize("text, key", [
    ("[plc]\ncommand_period = 0.01\n", "plc.command_period"),
    ("[plc]\ncommand_period_s = -0.01\n", "plc.command_period_s"),
    ("[plc]\nwatchdog_periods = 2.5\n", "plc.watchdog_periods"),
    ("[plc]\nchannel = 'udp_multicast:127.0.0.9:43200'\n", "239.0.0.0/8"),
    ("[axes.trolley]\ntau_c_s = 0\n", "axes.trolley.tau_c_s"),
    ("[axes.gantry]\ntau_c_s = 0.1\n", "axes.gantry"),
    ("[axes.hoist]\nmin_m = 5.0\n", "axes.hoist"),
    ("[initial_position_m]\nx = 7.0\n", "initial_position_m.x"),
    ("[initial_position_m]\nx = 'a'\n", "initial_position_m.x"),
    ("[plc]\nremote = 1\n", "plc.remote"),
    ("[plc]\nposition_resolution_mm = 0.015\n", "plc.position_resolution_mm"),
    ("[plc]\nposition_resolution_mm = 0\n", "plc.position_resolution_mm"),
    ("[plc]\nposition_noise_mm = -1\n", "plc.position_noise_mm"),
    ("[axes.trolley]\ndead_band_pct = 100\n", "axes.trolley.dead_band_pct"),
    ("[axes.trolley]\nmin_speed_pct = -0.1\n", "axes.trolley.min_speed_pct"),
])
def test_bad_config_names_the_key(tmp_path, text, key):
    path = tmp_path / "crane.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=key.replace(".", r"\.").replace("/", "/")):
        load_config(path)


def test_config_file_overrides_key_by_key(tmp_path):
    path = tmp_path / "crane.toml"
    path.write_text("[plc]\ncommand_period_s = 0.004\n[axes.trolley]\ntau_c_s = 4.0\n")
    config = load_config(path)
    assert config.command_period_s == 0.004 and config.axes["trolley"].tau_c_s == 4.0
    assert config.axes["trolley"].rated_speed_mps == 0.5 and config.axes["hoist"].tau_c_s == 0.1


# --- the real process over udp_multicast ---------------------------------------------------------------

GROUP = "239.74.163.2"
_next_slot = iter(range(9))      # each emulator of this module: its own CAN port, Zenoh ports, bench


class LiveCrane:
    """A crane emulator subprocess plus a raw CAN bus and a Zenoh session listening to it."""

    def __init__(self, slot: int, *extra: str) -> None:
        self.port = 43210 + slot
        self.channel = f"udp_multicast:{GROUP}:{self.port}"
        self.backplane = BackplaneConfig(bench=f"crane-test-emu{slot}", base_port=17100 + 10 * slot)
        self.keys = self.backplane.keys
        self.world = subprocess.Popen(
            [sys.executable, "-m", *world_command(self.backplane.bench, self.backplane.base_port)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rcbench.emulators.crane", "--channel", self.channel,
             "--bench", self.backplane.bench, "--base-port", str(self.backplane.base_port), *extra],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.bus = can.Bus(interface="udp_multicast", channel=GROUP, port=self.port, hop_limit=0, fd=False)
        self.session = open_session(self.backplane, None)
        self.lock = threading.Lock()
        self.samples: dict[str, list[bytes]] = {"rx": [], "truth": [], "position": [], "status": []}
        self._subs = [self.session.declare_subscriber(key, self._collector(name)) for name, key in (
            ("rx", self.keys.wire_rx("crane")), ("truth", self.keys.truth("crane")),
            ("position", self.keys.trolley_position), ("status", self.keys.status("crane")))]
        self.counter = 0
        self.sent: list[tuple[int, bytes]] = []     # (monotonic ns before send, payload)

    def _collector(self, name: str):
        def collect(sample) -> None:
            samples = split_samples(self.backplane.bench, str(sample.key_expr), bytes(sample.payload.to_bytes()))
            with self.lock:
                self.samples[name].extend(samples)
        return collect

    def taken(self, name: str) -> list[bytes]:
        with self.lock:
            return list(self.samples[name])

    def send_raw(self, data: bytes, can_id: int = proto.COMMAND_ID, **kw) -> None:
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=kw.pop("is_extended_id", False), **kw)
        t_ns = time.monotonic_ns()
        self.bus.send(msg)
        self.sent.append((t_ns, data))

    def command(self, trolley: int = 0, enable: bool = True, **kw) -> None:
        self.send_raw(command_bytes(trolley=trolley, enable=enable, counter=self.counter, **kw))
        self.counter = (self.counter + 1) % 16

    def drain_status(self) -> list[tuple[int, int, int, int]]:
        out = []
        while True:
            try:
                msg = self.bus.recv(timeout=0)
            except can.CanOperationError:      # the flood test's non-frame datagrams
                continue
            if msg is None:
                break
            if msg.arbitration_id == proto.STATUS_ID:
                out.append(decode_status_by_hand(bytes(msg.data)))
        return out

    def stream(self, seconds: float, trolley: int = 0, enable: bool = True, **kw) -> list[tuple]:
        """Command every 10 ms for ``seconds`` (absolute deadlines); the status frames seen meanwhile."""
        statuses = []
        deadline = time.monotonic()
        end = deadline + seconds
        while deadline < end:
            self.command(trolley, enable, **kw)
            statuses += self.drain_status()
            deadline += 0.01
            time.sleep(max(0.0, deadline - time.monotonic()))
        return statuses + self.drain_status()

    def wait_state(self, state: CraneState, timeout_s: float = 15.0, **stream_kw) -> None:
        """Until a status frame shows ``state`` (and the backplane delivers the emulator's truth)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if not self.taken("truth"):
                self._idle(0.02)
                continue
            if self.proc.poll() is not None:
                raise AssertionError(f"emulator exited: {self.proc.stderr.read()}")
            statuses = self.stream(0.05, **stream_kw) if stream_kw else self._idle(0.05)
            if statuses and statuses[-1][0] == state:
                return
        raise AssertionError(f"crane never reached {state.name}")

    def start(self) -> None:
        """The start-up handshake from READY: Enable with zero reference, then Run with zero reference."""
        self.stream(0.05, enable=False)
        self.wait_state(CraneState.ENABLED, timeout_s=3.0, run=False)
        self.wait_state(CraneState.REMOTE_ACTIVE, timeout_s=3.0, trolley=0)

    def fault_reset(self) -> None:
        """A FaultReset pulse (Enable high, Run low, zero reference)."""
        self.stream(0.05, run=False, reset=True)
        self.stream(0.05, run=False)

    def _idle(self, seconds: float):
        time.sleep(seconds)
        return self.drain_status()

    def truth(self) -> list[tuple]:
        return [proto.CRANE_TRUTH.unpack(s) for s in self.taken("truth")]

    def close(self) -> None:
        stop_processes((self.proc, self.world))
        for sub in self._subs:
            sub.undeclare()
        self.session.close()
        self.bus.shutdown()


@pytest.fixture
def live():
    started: list[LiveCrane] = []

    def start(*extra: str) -> LiveCrane:
        crane = LiveCrane(next(_next_slot), *extra)
        started.append(crane)
        return crane

    yield start
    for crane in started:
        crane.close()


STATE_IDX, FAULT_IDX = 1, 2
TROLLEY_V_IDX = 3 + 3 + 1          # t, state, faults, 3 x cmd, then bridge_v, trolley_v
TROLLEY_CMD_IDX = 3 + 1


@pytest.mark.slow
def test_live_activation_speed_tracking_and_trolley_position(live):
    crane = live("--initial-x-m", "1.0")
    crane.wait_state(CraneState.READY)
    crane.start()
    t_start = time.monotonic_ns()
    crane.stream(1.5, trolley=5000)                      # 0.25 m/s
    crane.stream(0.1, trolley=0)
    truth = crane.truth()
    active = [s for s in truth if s[0] >= t_start and s[STATE_IDX] == CraneState.REMOTE_ACTIVE]
    assert active, "never REMOTE_ACTIVE"
    t0 = next(s[0] for s in active if s[TROLLEY_CMD_IDX] > 0)
    # speed vs. the analytic ramp (0.5 m/s^2) + lag (tau_c = 0.1 s), over the first second of motion
    errors = [abs(s[TROLLEY_V_IDX] - ramp_lag_response((s[0] - t0) / 1e9, 0.5, 0.25, 0.1))
              for s in active if t0 <= s[0] < t0 + 1_000_000_000]
    # the PLC's speed is differenced from its encoder (0.1 mm counts, 0.05 mm noise, every 20 ms): one
    # count per sample period (5 mm/s) on top of the 10 mm/s the drive model is held to
    encoder_mps = CraneConfig().position_resolution_mm / 1000.0 / proto.POSITION_PERIOD_S
    assert len(errors) > 0.5 / proto.POSITION_PERIOD_S and max(errors) < 0.01 + encoder_mps   # truth at 50 Hz
    # the trolley position on Zenoh (the world's, from the PLC's configuration on): starts at the
    # configured x and moved about 0.3 m
    positions = [TROLLEY_POSITION.unpack(p) for p in crane.taken("position")]
    positions = [p for p in positions if p[0] >= t0 - 10_000_000]      # from the motion's start
    assert positions[0][1:] == pytest.approx((1.0, 0.0, 1.5), abs=1e-4)
    assert 0.25 < positions[-1][1] - 1.0 < 0.40
    # the CAN position feedback gives the speed by differencing (the encoder's 0.1 mm, with noise)
    # (commands every 10 ms on absolute deadlines; the last 0.5 s, after the re-acceleration from 0.2 m/s)
    feedback = []
    deadline = time.monotonic()
    end = deadline + 1.0
    while deadline < end:
        crane.command(5000)
        while (msg := crane.bus.recv(timeout=0)) is not None:
            if msg.arbitration_id == proto.POSITION_BT_ID:
                data = bytes(msg.data)
                assert data[7] == ref_crc8(data[:7])
                trolley_raw = int.from_bytes(data[3:6], "little", signed=True)
                feedback.append((msg.timestamp, trolley_raw * 0.01e-3))
        deadline += 0.01
        time.sleep(max(0.0, deadline - time.monotonic()))
    feedback = [f for f in feedback if f[0] >= feedback[-1][0] - 0.5]
    speeds = [(b[1] - a[1]) / (b[0] - a[0]) for a, b in zip(feedback, feedback[1:])]
    assert speeds and abs(sorted(speeds)[len(speeds) // 2] - 0.25) < 0.02
    # every command got a wire_rx event with our payload's digest and verdict VALID
    rx = [WIRE_EVENT.unpack(s) for s in crane.taken("rx")]
    digests = {payload_digest(d) for _, d in crane.sent}
    assert {e[3] for e in rx} <= digests and {e[4] for e in rx} == {WireVerdict.VALID}


@pytest.mark.slow
def test_live_watchdog_trip_timing_ramp_and_reenable(live):
    crane = live()
    crane.wait_state(CraneState.READY)
    crane.start()
    crane.stream(1.0, trolley=5000)
    last_payload = crane.sent[-1][1]
    time.sleep(0.5)                                       # silence
    statuses = crane.drain_status()
    assert statuses[-1][0] == CraneState.STOPPING and statuses[-1][1] & FaultBits.WATCHDOG
    rx = [WIRE_EVENT.unpack(s) for s in crane.taken("rx")]
    last_rx_ns = next(e[0] for e in reversed(rx) if e[3] == payload_digest(last_payload))
    # the PLC's own record of the trip (its judging time; truth samples carry the world's time)
    time.sleep(0.3)                                       # a status JSON after the trip
    trips = [json.loads(s)["last_watchdog_trip"] for s in crane.taken("status")]
    trip_rec = next(t for t in trips if t is not None)
    assert trip_rec["last_valid_rx_ns"] == last_rx_ns     # judged from our last command's receive stamp
    trip_ms = (trip_rec["t_ns"] - last_rx_ns) / 1e6
    assert trip_ms > 30.0                                 # never before 3 command periods
    assert trip_ms < 100.0                                # generous: a loaded 2-core VM
    truth = crane.truth()
    trip = next(s for s in truth if s[FAULT_IDX] & FaultBits.WATCHDOG)
    # deceleration at the limit: speed falls ~0.5 m/s^2 (the lag delays, does not change, the slope)
    after = [s for s in truth if trip[0] + 150e6 <= s[0] <= trip[0] + 350e6]
    slope = (after[-1][TROLLEY_V_IDX] - after[0][TROLLEY_V_IDX]) / ((after[-1][0] - after[0][0]) / 1e9)
    assert slope == pytest.approx(-0.5, rel=0.1)
    crane.wait_state(CraneState.FAULT, timeout_s=3.0)
    # Enable and Run high do not clear, nor does an Enable edge; a FaultReset pulse does (-> ENABLED)
    statuses = crane.stream(0.3, trolley=5000)
    crane.stream(0.1, enable=False)
    statuses += crane.stream(0.2, run=False)
    assert {s[0] for s in statuses} == {CraneState.FAULT}
    crane.fault_reset()
    crane.wait_state(CraneState.ENABLED, timeout_s=3.0, run=False)
    crane.wait_state(CraneState.REMOTE_ACTIVE, timeout_s=3.0, trolley=0)
    print(f"\nwatchdog trip {trip_ms:.2f} ms after the last valid command's receive stamp")


@pytest.mark.slow
def test_live_garbage_flood_neither_crashes_nor_moves(live):
    crane = live()
    crane.wait_state(CraneState.READY)
    crane.command(0, enable=False)                        # counter 0 accepted: later repeats are stale
    time.sleep(0.05)
    t_flood_ns = time.monotonic_ns()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    try:
        for i in range(600):
            crane.send_raw(command_bytes(trolley=10000, counter=1, corrupt_crc=True))      # bad crc
            crane.send_raw(command_bytes(trolley=10000, counter=0))                        # stale
            crane.send_raw(command_bytes(trolley=10000, counter=1)[: i % 8])               # short
            crane.send_raw(command_bytes(trolley=10000, counter=1), can_id=0x100 + i % 32)  # other ids
            crane.send_raw(command_bytes(trolley=10000, counter=1), is_extended_id=True)  # extended
            raw.sendto(os.urandom(1 + i % 40), (GROUP, crane.port))                        # not a frame
            if i % 50 == 0:
                time.sleep(0.005)
    finally:
        raw.close()
    time.sleep(0.5)
    assert crane.proc.poll() is None, crane.proc.stderr.read()
    statuses = crane.drain_status()
    assert statuses and {s[0] for s in statuses} == {CraneState.READY}
    truth = crane.truth()
    assert any(s[FAULT_IDX] & FaultBits.CRC for s in truth) and any(s[FAULT_IDX] & FaultBits.STALE_COUNTER for s in truth)
    flood = [s for s in truth if s[0] >= t_flood_ns]       # truth is 50 Hz: judge from the flood on
    assert len(flood) > 20
    assert all(s[TROLLEY_V_IDX] == 0.0 and s[STATE_IDX] == CraneState.READY for s in flood)
    positions = {TROLLEY_POSITION.unpack(p)[1:] for p in crane.taken("position")}
    assert positions == {(0.57587, 0.0, 1.5)}
    time.sleep(0.3)
    status = json.loads(crane.taken("status")[-1])
    assert status["rx_crc"] > 100 and status["rx_stale"] > 100 and status["rx_length"] > 100
    assert status["rx_unknown_id"] > 100 and status["rx_format"] > 100 and status["rx_undecodable"] > 100
    assert status["rx_valid"] == 1
    last = crane.drain_status()[-1]                             # crc / stale counts, modulo 256
    assert (last[2], last[3]) == (status["rx_crc"] % 256, status["rx_stale"] % 256)
    # still serving: counter 1 is fresh
    crane.counter = 1
    crane.start()


@pytest.mark.slow
def test_live_estop_over_zenoh(live):
    crane = live()
    crane.wait_state(CraneState.READY)
    crane.start()
    crane.stream(0.8, trolley=5000)
    crane.session.put(crane.keys.fault("crane"), json.dumps({"estop": True}))
    statuses = crane.stream(0.3, trolley=5000)
    assert statuses[-1][0] == CraneState.STOPPING and statuses[-1][1] & FaultBits.ESTOP
    crane.wait_state(CraneState.FAULT, timeout_s=3.0, trolley=5000)
    crane.fault_reset()
    statuses = crane.stream(0.2, run=False)
    assert statuses[-1][0] == CraneState.FAULT                   # e-stop still open
    crane.session.put(crane.keys.fault("crane"), json.dumps({"estop": False}))
    crane.stream(0.1, run=False)
    crane.fault_reset()
    crane.wait_state(CraneState.ENABLED, timeout_s=3.0, run=False)
    crane.wait_state(CraneState.REMOTE_ACTIVE, timeout_s=3.0, trolley=0)
    assert crane.truth()[-1][FAULT_IDX] == 0


@pytest.mark.slow
def test_live_local_switch_from_the_command_line_and_over_zenoh(live):
    crane = live("--local")
    crane.wait_state(CraneState.READY)
    crane.stream(0.05, enable=False)
    statuses = crane.stream(0.3, run=False) + crane.stream(0.3, trolley=0)   # a start-up handshake: ignored
    assert statuses and {s[0] for s in statuses} == {CraneState.READY}
    assert all(not s[4] & REMOTE and s[4] & DRIVE_READY and s[5] == proto.INTERFACE_VERSION for s in statuses)
    crane.session.put(crane.keys.fault("crane"), json.dumps({"local": False}))
    time.sleep(0.2)
    crane.start()
    crane.stream(0.3, trolley=2000)
    crane.session.put(crane.keys.fault("crane"), json.dumps({"local": True}))
    crane.stream(0.3, trolley=2000)
    crane.wait_state(CraneState.READY, timeout_s=3.0, trolley=2000)
    statuses = crane.stream(0.1, trolley=2000)
    assert statuses and not statuses[-1][4] & REMOTE and statuses[-1][0] == CraneState.READY
