"""``rcbench simulate``: the paper's offline simulation (section IV-A), the velocity-control comparison,
and the experiment's trapezoids with the design model (linear K_e) against the nonlinear pendulum.

Writes PNG figures in the paper's layout, one MCAP file with every signal of every run, and prints a
summary with the paper's claims beside the measured values.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path

from rcbench.controllers.plant import DynamicPendulum, PendulumParams, estimate_stiffness
from rcbench.controllers.simulation import (PAPER_EXPERIMENT, PAPER_EXPERIMENT_PEAKS_MPS, PAPER_SIMULATION,
                                            PAPER_SIMULATION_PROFILE, SimResult, simulate_scheme,
                                            simulate_velocity_control)
from rcbench.controllers.trajectory import Trapezoid
from rcbench.harness.verdict.figures import paper_layout_figure
from rcbench.protocols.backplane import SampleLayout

#: One MCAP message per simulation step: every signal of SimResult (float64, SI units).
SIM_SAMPLE = SampleLayout("rcbench/SimSample", tuple((name, "d") for name in (
    "t_s", "v_xd_mps", "v_cmd_mps", "v_xr_mps", "x_r_m", "force_N", "v_ar_mps", "v_ac_mps", "v_c_mps", "x_c_m")))

#: The paper's claims for section IV-A (Fig. 7) that the summary checks.
PAPER_CLAIMS = {"peak_force_N": 100.0, "peak_v_ac_mps": 0.1}
EXPERIMENT_PENDULUM = PendulumParams(mass_kg=10.0, rope_m=0.5, contact="push")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=None, help="output folder (default runs/simulate-<time>)")
    parser.add_argument("--dt", type=float, default=0.004, help="fixed step, s (paper: 0.004)")
    parser.add_argument("--method", choices=("euler", "tustin"), default="euler",
                        help="discretisation (paper: Euler)")
    parser.add_argument("--only", choices=GROUPS, action="append", default=None, metavar="GROUP",
                        help=f"run only this group (repeatable; default all): {', '.join(GROUPS)}")


#: The command's groups of runs: the paper's 20 s scenario (Fig. 7), the velocity-control comparison,
#: the experiment's trapezoids.
GROUPS = ("paper", "comparison", "experiment")
#: the longest step the command takes (a longer one would not resolve the 20 ms robot lag at all)
MAX_DT_S = 1.0


def run_all(dt_s: float = 0.004, method: str = "euler", groups: tuple[str, ...] = GROUPS) -> dict[str, SimResult]:
    """Every run of the given groups, by name (the comparison includes the paper's scenario it is set
    beside)."""
    runs: dict[str, SimResult] = {}
    if "paper" in groups or "comparison" in groups:
        runs["paper_simulation"] = simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE, dt_s, method)
    if "comparison" in groups:
        slow_crane = replace(PAPER_SIMULATION, tau_c_s=4.0)
        runs["scheme_tau_c_4"] = simulate_scheme(slow_crane, PAPER_SIMULATION_PROFILE, dt_s, method)
        runs["velocity_control_tau_c_4"] = simulate_velocity_control(slow_crane, PAPER_SIMULATION_PROFILE, dt_s,
                                                                     method)
    if "experiment" in groups:
        for v_peak in PAPER_EXPERIMENT_PEAKS_MPS:
            profile = Trapezoid(v_peak_mps=v_peak)
            tag = f"{v_peak:.3f}".replace(".", "p")
            runs[f"experiment_{tag}_linear"] = simulate_scheme(PAPER_EXPERIMENT, profile, dt_s, method)
            runs[f"experiment_{tag}_pendulum"] = simulate_scheme(
                PAPER_EXPERIMENT, profile, dt_s, method, plant=DynamicPendulum(EXPERIMENT_PENDULUM))
    return runs


def write_mcap(runs: dict[str, SimResult], path: Path, parameters: dict[str, str]) -> Path:
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="rcbench simulate")
        schema_id = writer.register_schema(SIM_SAMPLE.name, "ros1msg", SIM_SAMPLE.ros1msg_schema().encode())
        writer.add_metadata("parameters", parameters)
        base_ns = time.time_ns()
        for name, result in runs.items():
            channel_id = writer.register_channel(f"/simulate/{name}", "ros1", schema_id,
                                                 metadata={"label": result.label})
            columns = [result.signals()[n] for n in SIM_SAMPLE.names]
            for k, row in enumerate(zip(*columns)):
                t_ns = base_ns + int(row[0] * 1e9)
                writer.add_message(channel_id, log_time=t_ns, data=SIM_SAMPLE.pack(*row), publish_time=t_ns,
                                   sequence=k)
        writer.finish()
    return path


def write_figures(runs: dict[str, SimResult], out: Path) -> list[Path]:
    def column(title, result):
        return title, result.t_s, result.signals()

    figures = []
    if "paper_simulation" in runs:
        figures.append(paper_layout_figure([column("Collaborative scheme, $\\tau_c$ = 0.1 s (paper Fig. 7)",
                                                   runs["paper_simulation"])], out / "simulation_paper.png"))
    if "scheme_tau_c_4" in runs:
        figures.append(paper_layout_figure(
            [column("admittance scheme, $\\tau_c$ = 0.1 s", runs["paper_simulation"]),
             column("(a-c) admittance scheme, $\\tau_c$ = 4 s", runs["scheme_tau_c_4"]),
             column("(d-f) velocity control, $\\tau_c$ = 4 s", runs["velocity_control_tau_c_4"])],
            out / "comparison_velocity_control.png"))
    experiment = [k for k in runs if k.startswith("experiment_") and k.endswith("_linear")]
    if not experiment:
        return figures
    columns, overlays = [], []
    for j, key in enumerate(experiment):
        v = key.split("_")[1].replace("p", ".")
        columns.append(column(f"{v} m/s: design model (solid) vs pendulum (dashed)", runs[key]))
        pend = runs[key.replace("_linear", "_pendulum")]
        overlays.append((j, " pendulum", pend.t_s, pend.signals(), "--"))
    figures.append(paper_layout_figure(columns, out / "experiment_offline.png", overlays))
    return figures


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=None if Console().is_terminal else 140)
    out = args.out or Path("runs") / f"simulate-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    groups = tuple(dict.fromkeys(args.only)) if args.only else GROUPS
    if not (math.isfinite(args.dt) and 0.0 < args.dt <= MAX_DT_S):
        raise ValueError(f"--dt: a step of more than 0 and at most {MAX_DT_S:g} s (the scenarios' dynamics "
                         f"are 0.02-4 s), got {args.dt:g}")
    t0 = time.perf_counter()
    try:
        runs = run_all(args.dt, args.method, groups)   # before anything is written
    except ValueError as exc:
        if "finite" not in str(exc):
            raise
        # a signal went to inf/NaN: the discretised loop is unstable at this step
        raise ValueError(f"the simulation diverged at --dt {args.dt:g} s with --method {args.method} ({exc}): "
                         "use a smaller --dt" + (" or --method tustin" if args.method == "euler" else "")) from None
    t_sim = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    figures = write_figures(runs, out)
    t_fig = time.perf_counter() - t0 - t_sim
    mcap_path = write_mcap(runs, out / "simulate.mcap", {
        "dt_s": str(args.dt), "method": args.method, "groups": ",".join(groups),
        "paper_simulation": repr(PAPER_SIMULATION), "paper_experiment": repr(PAPER_EXPERIMENT),
        "pendulum": repr(EXPERIMENT_PENDULUM)})
    t_mcap = time.perf_counter() - t0 - t_sim - t_fig

    table = Table(title=f"rcbench simulate ({args.method}, dt = {args.dt * 1e3:g} ms; "
                        f"{len(runs)} runs in {t_sim:.2f} s)")
    for col in ("run", "peak F [N]", "peak v_ac [m/s]", "peak v_xr [m/s]", "peak v_c [m/s]",
                "final x_r [m]", "final x_c [m]"):
        table.add_column(col, justify="left" if col == "run" else "right")
    for name, result in runs.items():
        s = result.summary()
        table.add_row(name, f"{s['peak_force_N']:.1f}", f"{s['peak_v_ac_mps']:.4f}", f"{s['peak_v_xr_mps']:.4f}",
                      f"{s['peak_v_c_mps']:.4f}", f"{s['final_x_r_m']:.4f}", f"{s['final_x_c_m']:.4f}")
    console.print(table)

    if "paper_simulation" in runs:
        _print_claims(console, runs)
    for path in [*figures, mcap_path]:
        console.print(f"wrote {path}")
    console.print(f"time: simulation {t_sim:.2f} s, figures {t_fig:.2f} s, MCAP {t_mcap:.2f} s")
    return 0


def _print_claims(console, runs: dict[str, SimResult]) -> None:
    paper = runs["paper_simulation"].summary()
    console.print("[bold]Paper section IV-A claims[/bold] (measured | paper):")
    console.print(f"  peak F     {paper['peak_force_N']:.1f} N | ≈ {PAPER_CLAIMS['peak_force_N']:.0f} N")
    console.print(f"  peak v_ac  {paper['peak_v_ac_mps']:.4f} m/s | ≈ {PAPER_CLAIMS['peak_v_ac_mps']:.1f} m/s")
    if "scheme_tau_c_4" in runs:
        scheme, velocity = runs["scheme_tau_c_4"].summary(), runs["velocity_control_tau_c_4"].summary()
        console.print(f"  tau_c = 4 s: peak F admittance {scheme['peak_force_N']:.1f} N, velocity control "
                      f"{velocity['peak_force_N']:.1f} N; peak v_c {scheme['peak_v_c_mps']:.3f} vs "
                      f"{velocity['peak_v_c_mps']:.3f} m/s (paper: velocity control gives the larger F, "
                      f"the scheme moves the crane faster); with the scheme at tau_c = 0.1 s: peak F "
                      f"{paper['peak_force_N']:.1f} N")
    console.print(f"  K_e estimate (eq. 1): {estimate_stiffness(100.0, 2.0):.1f} N/m for 100 kg / 2 m (paper 500), "
                  f"{estimate_stiffness(10.0, 0.5):.1f} N/m for 10 kg / 0.5 m (paper 200)")

