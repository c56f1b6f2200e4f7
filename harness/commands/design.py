"""``rcbench design``: the admittance design maths (paper section III).

With no parameter flags: the paper's three numerical examples side by side with the paper's values, and
the root-locus figure.  With flags: the same checks for any parameter set.  ``--json``: the same
results, machine-readable.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from rcbench.controllers import design as d
from rcbench.controllers.admittance import AdmittanceParams
from rcbench.validate import check_nonnegative, check_positive

#: parameter flag (argparse dest) -> (what it is, as the errors name it; its check)
PARAMETER_CHECKS = {
    "robot_M": ("M (virtual mass, kg)", check_positive),
    "robot_B": ("B (damping, N s/m)", check_nonnegative),
    "robot_K": ("K (stiffness, N/m)", check_positive),
    "crane_M": ("M (virtual mass, kg)", check_positive),
    "crane_B": ("B (damping, N s/m)", check_nonnegative),
    "crane_K": ("K (stiffness, N/m)", check_positive),
    "K_e": ("K_e (environment stiffness, N/m)", check_positive),
    "tau_r": ("tau_r (robot velocity-loop time constant, s)", check_positive),
    "tau_c": ("tau_c (crane velocity-loop time constant, s)", check_positive),
}
PARAMETER_FLAGS = tuple(PARAMETER_CHECKS)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("parameters (any flag switches from the paper's examples to a check of "
                                  "this set; missing values come from the paper's examples, a missing B "
                                  "is the critical damping 2 sqrt(M K))")
    g.add_argument("--robot-M", dest="robot_M", type=float, help="robot virtual mass M_r, kg")
    g.add_argument("--robot-B", dest="robot_B", type=float, help="robot damping B_r, N s/m")
    g.add_argument("--robot-K", dest="robot_K", type=float, help="robot stiffness K_r, N/m")
    g.add_argument("--crane-M", dest="crane_M", type=float, help="crane virtual mass M_c, kg")
    g.add_argument("--crane-B", dest="crane_B", type=float, help="crane damping B_c, N s/m")
    g.add_argument("--crane-K", dest="crane_K", type=float, help="crane stiffness K_c, N/m")
    g.add_argument("--K-e", dest="K_e", type=float, help="environment stiffness K_e, N/m")
    g.add_argument("--tau-r", dest="tau_r", type=float, help="robot velocity-loop time constant, s")
    g.add_argument("--tau-c", dest="tau_c", type=float, help="crane velocity-loop time constant, s")
    parser.add_argument("--dt", type=float, default=0.004, help="control period for the Euler check, s")
    parser.add_argument("--form", choices=d.FORMS, default="printed",
                        help="robot polynomial c4: as printed in the paper (tau_r K_e + K_r) or derived (K_r)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--out", type=Path, default=Path("runs") / "design", help="folder for the figure (default runs/design)")
    parser.add_argument("--no-figure", action="store_true", help="do not write the root-locus PNG")


def _complex_list(roots) -> list:
    return [[round(float(r.real), 6), round(float(r.imag), 6)] for r in roots]


def evaluate(robot: AdmittanceParams, crane: AdmittanceParams, K_e: float, tau_r: float, tau_c: float,
             dt: float, form: str) -> dict:
    """Every design check for one parameter set, as plain data."""
    robot_poly = d.robot_characteristic_polynomial(robot, K_e, tau_r, form)
    robot_roots = d.roots_sorted(robot_poly)
    locus = d.robot_root_locus(robot.M, K_e, tau_r, form=form)
    rh = d.two_mass_coefficients(robot, crane, K_e)
    return {
        "parameters": {"robot": vars(robot) | {}, "crane": vars(crane) | {}, "K_e": K_e, "tau_r_s": tau_r,
                       "tau_c_s": tau_c, "dt_s": dt, "form": form},
        "robot": {"omega_n_radps": robot.omega_n, "zeta": robot.zeta,
                  "critical_B": 2 * math.sqrt(robot.M * robot.K),
                  "polynomial": robot_poly.tolist(), "roots": _complex_list(robot_roots),
                  "stable": d.is_stable(robot_roots), "oscillatory": not d.all_real(robot_roots),
                  "root_locus_critical_K_r": locus.critical_K, "root_locus_first_all_real_K_r": locus.first_all_real_K,
                  "euler_margin": d.euler_stability(robot, dt).margin},
        "crane": {"omega_n_radps": crane.omega_n, "zeta": crane.zeta, "critical_B": 2 * math.sqrt(crane.M * crane.K),
                  "roots": _complex_list(d.crane_roots(crane, tau_c)),
                  "euler_margin": d.euler_stability(crane, dt).margin},
        "two_mass": {"a1": rh.a1, "a2": rh.a2, "a3": rh.a3, "a4": rh.a4, "lhs_a1a2a3": rh.lhs,
                     "rhs_a3sq_a1sq_a4": rh.rhs, "conditions": rh.conditions, "stable": rh.stable,
                     "roots": _complex_list(rh.roots())},
    }


def _fmt_roots(roots: list) -> str:
    return ", ".join(f"{re:.4g}" if abs(im) < 1e-9 else f"{re:.4g}{im:+.4g}j" for re, im in roots)


def paper_examples(dt: float) -> dict:
    """The three numerical examples of section III with the paper's values beside ours."""
    P = d.PAPER_VALUES
    printed = d.robot_root_locus(10.0, d.EXAMPLE_K_E, d.EXAMPLE_TAU_R_S, form="printed")
    derived = d.robot_root_locus(10.0, d.EXAMPLE_K_E, d.EXAMPLE_TAU_R_S, form="derived")
    crane_64 = d.crane_roots(d.EXAMPLE_CRANE, d.EXAMPLE_TAU_C_S)
    crane_exact = d.crane_roots(AdmittanceParams.critically_damped(1.0, 1000.0), d.EXAMPLE_TAU_C_S)
    rh = d.two_mass_coefficients(d.EXAMPLE_ROBOT, d.EXAMPLE_CRANE, d.EXAMPLE_K_E)
    rows = [
        ("robot: critical K_r (roots cross the imaginary axis)", P["robot_critical_K_r"], printed.critical_K,
         f"derived c4 = K_r gives {derived.critical_K:.2f}"),
        ("robot: first K_r with all roots real", P["robot_first_all_real_K_r"], printed.first_all_real_K,
         f"bisection to the double root; the paper's 487.178 is a sweep point past it; derived c4: "
         f"{derived.first_all_real_K:.1f}"),
        ("crane roots (B_c = 64)", " ".join(f"{r:g}" for r in P["crane_roots"]), _fmt_roots(_complex_list(crane_64)),
         f"with B_c = 2 sqrt(1000) = 63.25 exactly: {_fmt_roots(_complex_list(crane_exact))} (a double root; "
         f"the paper's pair -32.55/-30.69 is that double root split by coefficient rounding)"),
        ("two-mass a1", P["a1"], rh.a1, ""),
        ("two-mass a2", P["a2"], rh.a2, ""),
        ("two-mass a3", P["a3"], rh.a3, ""),
        ("two-mass a4", P["a4"], rh.a4, ""),
        ("Routh-Hurwitz a1 a2 a3", P["rh_lhs"], rh.lhs, ""),
        ("Routh-Hurwitz a3^2 + a1^2 a4", P["rh_rhs"], rh.rhs, "stable" if rh.stable else "UNSTABLE"),
    ]
    return {"rows": [{"quantity": q, "paper": p, "rcbench": r, "note": n} for q, p, r, n in rows],
            "root_locus": printed, "stable": rh.stable}


def plot_root_locus(locus: d.RootLocus, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the sweep's 10^5 gains drawn as ~4000 log-spaced ones: the same curves, drawn in a second, not 15 s
    shown = np.unique(np.geomspace(1, len(locus.K_values), 4000).astype(int) - 1)
    roots, K_shown = locus.roots[shown], locus.K_values[shown]
    fig, (ax, axz) = plt.subplots(1, 2, figsize=(12, 5))
    for a, lim in ((ax, None), (axz, (-60, 5, -15, 15))):
        sc = a.scatter(roots.real.ravel(), roots.imag.ravel(),
                       c=np.repeat(np.log10(K_shown), roots.shape[1]), s=1, cmap="viridis")
        for K, label, marker in ((locus.K_values[0], f"K_r = {locus.K_values[0]:g}", "x"),
                                 (locus.critical_K, f"critical K_r = {locus.critical_K:.2f}", "o"),
                                 (locus.first_all_real_K, f"all real from K_r = {locus.first_all_real_K:.1f}", "s")):
            if K is None:
                continue
            r = np.roots(d.robot_characteristic_polynomial(AdmittanceParams.critically_damped(locus.M_r, K),
                                                           locus.K_e, locus.tau_r_s, locus.form))
            a.plot(r.real, r.imag, marker, ms=7, mfc="none", label=label)
        a.axvline(0, color="k", lw=0.8)
        a.axhline(0, color="k", lw=0.5)
        a.set_xlabel("Re")
        a.set_ylabel("Im")
        a.grid(True, alpha=0.3)
        if lim:
            a.set_xlim(lim[0], lim[1])
            a.set_ylim(lim[2], lim[3])
            a.set_title("zoom near the origin")
        else:
            a.set_title(f"Robot loop roots, B_r = 2 sqrt(M_r K_r), M_r = {locus.M_r:g}, K_e = {locus.K_e:g}, "
                        f"tau_r = {locus.tau_r_s:g} ({locus.form} c4)", fontsize=9)
        a.legend(fontsize=8, loc="upper left")
    fig.colorbar(sc, ax=axz, label="log10 K_r")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _flag(dest: str) -> str:
    """The command-line spelling of a parameter's dest: robot_K -> --robot-K."""
    return "--" + dest.replace("_", "-")


def check_parameter_flags(args) -> None:
    """Every given parameter flag checked on its own, before any value is derived from it, so that an
    invalid value is reported under its own flag (a negative K must not surface as a NaN damping)."""
    for dest, (what, check) in PARAMETER_CHECKS.items():
        value = getattr(args, dest)
        if value is not None:
            try:
                check(what, value)
            except ValueError as exc:
                raise ValueError(f"{_flag(dest)}: {exc}") from None
    try:
        check_positive("dt (control period, s)", args.dt)
    except ValueError as exc:
        raise ValueError(f"--dt: {exc}") from None


def _parameters_from_args(args) -> tuple[AdmittanceParams, AdmittanceParams, float, float, float]:
    check_parameter_flags(args)

    def pick(name, default):
        value = getattr(args, name)
        return default if value is None else value

    rM, rK = pick("robot_M", d.EXAMPLE_ROBOT.M), pick("robot_K", d.EXAMPLE_ROBOT.K)
    cM, cK = pick("crane_M", d.EXAMPLE_CRANE.M), pick("crane_K", d.EXAMPLE_CRANE.K)
    def damping(given, M, K, example, M_flag, K_flag):
        if given is not None:
            return given
        if M_flag is None and K_flag is None:
            return example.B          # the paper's rounded value (283, 64)
        return 2 * math.sqrt(M * K)   # M and K were checked by check_parameter_flags

    rB = damping(args.robot_B, rM, rK, d.EXAMPLE_ROBOT, args.robot_M, args.robot_K)
    cB = damping(args.crane_B, cM, cK, d.EXAMPLE_CRANE, args.crane_M, args.crane_K)
    robot = AdmittanceParams(rM, rB, rK)
    crane = AdmittanceParams(cM, cB, cK)
    return robot, crane, pick("K_e", d.EXAMPLE_K_E), pick("tau_r", d.EXAMPLE_TAU_R_S), pick("tau_c", d.EXAMPLE_TAU_C_S)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=None if Console().is_terminal else 160)
    custom = any(getattr(args, name) is not None for name in PARAMETER_FLAGS)
    robot, crane, K_e, tau_r, tau_c = _parameters_from_args(args)
    result = evaluate(robot, crane, K_e, tau_r, tau_c, args.dt, args.form)
    figure = None
    if not args.no_figure:
        locus = d.robot_root_locus(robot.M, K_e, tau_r, form=args.form)
        figure = plot_root_locus(locus, args.out / "root_locus.png")
        result["figure"] = str(figure)
    if not custom:
        examples = paper_examples(args.dt)
        result["paper_examples"] = examples["rows"]
    if args.json:
        print(json.dumps(result, indent=2, default=str))
        return _exit_code(result)

    if not custom:
        table = Table(title="The paper's numerical examples (section III)")
        for col in ("quantity", "paper", "rcbench", "note"):
            table.add_column(col, overflow="fold")
        for row in result["paper_examples"]:
            fmt = lambda v: f"{v:.6g}" if isinstance(v, float) else str(v)  # noqa: E731
            table.add_row(row["quantity"], fmt(row["paper"]), fmt(row["rcbench"]), row["note"])
        console.print(table)
    r, c, t = result["robot"], result["crane"], result["two_mass"]
    console.print(f"[bold]Parameter set[/bold]: robot M={robot.M:g} B={robot.B:g} K={robot.K:g}; crane M={crane.M:g} "
                  f"B={crane.B:g} K={crane.K:g}; K_e={K_e:g}; tau_r={tau_r:g} s; tau_c={tau_c:g} s")
    console.print(f"robot: omega_n = {r['omega_n_radps']:.3f} rad/s, zeta = {r['zeta']:.3f} "
                  f"(critical B = {r['critical_B']:.1f}); roots ({args.form} c4): {_fmt_roots(r['roots'])} -> "
                  f"{'stable' if r['stable'] else 'UNSTABLE'}{', oscillatory' if r['oscillatory'] else ''}; "
                  f"root locus: stable from K_r = {r['root_locus_critical_K_r']:.2f}, non-oscillatory from "
                  f"{r['root_locus_first_all_real_K_r']:.1f}")
    console.print(f"crane: omega_n = {c['omega_n_radps']:.3f} rad/s, zeta = {c['zeta']:.3f}; roots of "
                  f"s(tau_c s+1)(M s^2+B s+K): {_fmt_roots(c['roots'])}")
    console.print(f"two-mass: a1..a4 = {t['a1']:.6g} / {t['a2']:.6g} / {t['a3']:.6g} / {t['a4']:.6g}; "
                  f"a1 a2 a3 = {t['lhs_a1a2a3']:.3g} vs a3^2 + a1^2 a4 = {t['rhs_a3sq_a1sq_a4']:.3g} -> "
                  f"{'STABLE' if t['stable'] else 'UNSTABLE'}")
    for name, margin in (("robot", r["euler_margin"]), ("crane", c["euler_margin"])):
        verdict = "stable" if margin > 0 else "UNSTABLE"
        warn = " (slow alternating mode: consider Tustin or a shorter period)" if 0 < margin < 0.02 else ""
        console.print(f"Euler at dt = {args.dt * 1e3:g} ms, {name} admittance: 1 - max|z| = {margin:.4f} -> {verdict}{warn}")
    if figure:
        console.print(f"wrote {figure}")
    return _exit_code(result)


def _exit_code(result: dict) -> int:
    """1 if the design is unstable: in continuous time (the robot loop, the two-mass system) or as it runs,
    discretised with Euler at ``--dt`` (either admittance)."""
    stable = (result["two_mass"]["stable"] and result["robot"]["stable"]
              and result["robot"]["euler_margin"] > 0 and result["crane"]["euler_margin"] > 0)
    return 0 if stable else 1
