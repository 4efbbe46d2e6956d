"""Command-line interface: ``cvxavoid solve | demo | scenarios | bench | certify | simulate``.

Usage::

    cvxavoid solve SCENARIO [--json] [--plot PNG] [--out FILE] [--solver {clarabel,osqp}]
                            [--maneuver {lateral,vertical,free}]
                            [--side {auto,left,right,up,down}] [--max-iter N]
    cvxavoid demo [--plot PNG] [--json]
    cvxavoid scenarios [--verbose]
    cvxavoid bench [--quick] [--json PATH] [--csv PATH] [--plots DIR] [--markdown PATH]
    cvxavoid certify SCENARIO [--starts N] [--seed S] [--method auto|ipopt|slsqp|trust-constr]
                              [--solver {clarabel,osqp}] [--json]
    cvxavoid simulate SCENARIO [--plant {linear,nonlinear}] [--noise SIGMA] [--wind SPEED]
                               [--runs N] [--seed S] [--json] [--plot PNG] [--out FILE]
                               [--attitude-limit RAD|none] [--integrator {rk4,adaptive}]
                               [--dt DT] [--gain {finite,infinite}] [--solver {clarabel,osqp}]
    cvxavoid library build (SPEC | --preset NAME) --out DIR [--workers N] [--scheduler ADDRESS]
    cvxavoid library info DIR [--json]
    cvxavoid library query DIR SCENARIO [--json] [--no-fallback]
    cvxavoid encounter SCENARIO_OR_TRAFFIC [--time T] [--lookahead S] [--json] [--plot PNG]
                       [--safety-distance R | --normalized-safety RN]
    cvxavoid fleet FLEET [--json] [--out DIR] [--dt DT] [--workers N] [--scheduler ADDRESS]
                         [--library DIR] [--plot PNG] [--animate GIF]
    cvxavoid --version

SCENARIO is a ``.json`` / ``.yaml`` file or the name of a bundled scenario (``cvxavoid
scenarios`` lists them). ``solve`` prints the result summary, or with ``--json`` the result as
JSON (stdout is then exactly one JSON document; notes go to stderr). ``--out`` writes the
JSON to a file and ``--plot`` the figure (both atomically).

``simulate`` plans the encounter and flies the plan on a plant (the paper's linear model or a
nonlinear rigid-body quadrotor) open loop and with the finite-horizon LQR tracking law, with
optional measurement noise and wind; ``--runs N`` adds N seeded Monte Carlo flights. For the
nonlinear plant the plan is made with a roll/pitch bound (``--attitude-limit``, default
0.3 rad). Its exit codes are those of ``solve`` for the plan.

Exit codes:

- 0 -- solved: status ``optimal`` and verified (with or without a conflict);
- 1 -- infeasible: no trajectory satisfies the constraints (the result is still printed);
- 2 -- bad input: invalid scenario or option, unreadable file, unwritable output, or a usage
  error; one line ``cvxavoid: error: FIELD: REASON`` on stderr (outputs are checked before
  solving, so normally nothing reaches stdout);
- 3 -- solver error: the QP solver failed (the result is still printed);
- 4 -- solved but the independent verification failed (a warning on stderr names the check);
- 5 -- not converged: the SCP of a free maneuver stopped (iteration limit, ``--max-iter``, or a
  failed subproblem) before its convergence test held, or had no feasible start; the best
  feasible plan found, if any, is printed (verified), but it is not a local optimum. A plan that
  also fails the verification exits 4: so does a one-sided plan whose mesh refinement stopped
  at its round limit with the mesh error above ``discretization.mesh_tolerance`` (status
  ``not_converged``, the verification's mesh check failed).

Nothing else in the package imports this module.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import sys
import textwrap
import warnings
from collections.abc import Iterator
from pathlib import Path

from cvxavoid._version import __version__
from cvxavoid.exceptions import CvxAvoidError, FallbackWarning, ProblemError, ScenarioError, SolverError
from cvxavoid.files import atomic_write
from cvxavoid.status import INFEASIBLE, NOT_CONVERGED, OPTIMAL

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_INFEASIBLE", "EXIT_INPUT",
           "EXIT_SOLVER", "EXIT_UNVERIFIED", "EXIT_NOT_CONVERGED"]

EXIT_OK = 0
EXIT_INFEASIBLE = 1
EXIT_INPUT = 2
EXIT_SOLVER = 3
EXIT_UNVERIFIED = 4
EXIT_NOT_CONVERGED = 5

DEMO_SCENARIO = "simulation1"
DEMO_PLOT = "cvxavoid-demo.png"

_EPILOG = """\
exit codes:
  0  solved (optimal and verified; with or without a conflict)
  1  infeasible (the result is still printed)
  2  bad input: invalid scenario/option, file problem or usage error (one line on stderr)
  3  solver error (the result is still printed)
  4  solved, but the independent verification failed (warning on stderr)
  5  not converged: the SCP (free maneuver) stopped before converging; the best
     feasible plan found, if any, is printed, not a local optimum (a not converged
     plan that fails the verification, e.g. a mesh refinement stopped above its
     tolerance, exits 4)
"""


class _InputError(Exception):
    """A problem with a command-line argument or file (exit code 2)."""


# ---------------------------------------------------------------------------------- parser
class _Parser(argparse.ArgumentParser):
    """argparse with usage errors on one line, ``cvxavoid: error: FIELD: REASON``, like every
    other input error (the usage itself is one ``--help`` away). Sub-parsers inherit the class."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        hint = f" (see '{self.prog} --help')"
        self.exit(EXIT_INPUT, f"cvxavoid: error: {' '.join(message.split())}{hint}\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``cvxavoid`` command."""
    fmt = argparse.RawDescriptionHelpFormatter
    parser = _Parser(
        prog="cvxavoid", formatter_class=fmt, epilog=_EPILOG,
        description="Collision-avoidance trajectory planning for quadrotor UAVs by convex "
                    "optimization (Legendre-Gauss collocation, certified side search).")
    parser.add_argument("--version", action="version", version=f"cvxavoid {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("solve", help="plan one encounter", formatter_class=fmt, epilog=_EPILOG,
                       description="Plan the optimal collision-free trajectory of one encounter.")
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario file (.json, .yaml, .yml) or bundled scenario name")
    _output_options(p, plot_help="write the figure to PNG")
    p.add_argument("--out", metavar="FILE", type=Path, help="write the JSON result to FILE")
    p.add_argument("--solver", choices=("clarabel", "osqp"), default="clarabel",
                   type=str.lower, help="QP solver (default: clarabel)")
    p.add_argument("--maneuver", choices=("lateral", "vertical", "free"), type=str.lower,
                   help="override the scenario's maneuver channel")
    p.add_argument("--side", choices=("auto", "left", "right", "up", "down"), type=str.lower,
                   help="force the passing side for the conflicting intruders "
                        "(auto: certified best; left/right for lateral, up/down for vertical)")
    p.add_argument("--samples", metavar="N", type=_positive_int("--samples"), default=None,
                   help="output samples of the trajectory in the JSON result (default 1201)")
    p.add_argument("--max-iter", metavar="N", type=_positive_int("--max-iter"), default=None,
                   help="free maneuvers only: most SCP iterations per start (default 30); a "
                        "run cut short exits 5")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("demo", help=f"solve the paper's Simulation I ({DEMO_SCENARIO})",
                       formatter_class=fmt, epilog=_EPILOG,
                       description=f"Solve the bundled {DEMO_SCENARIO} (the paper's "
                                   f"Simulation I), print the result and plot it.")
    _output_options(p, plot_help=f"write the figure to PNG (default: ./{DEMO_PLOT})")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("scenarios", help="list the bundled scenarios",
                       description="List the bundled scenarios and their descriptions.")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="print the full descriptions")
    p.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser("certify", help="check the global-optimality claim against a multi-start NLP",
                       formatter_class=fmt, epilog=_EPILOG,
                       description="Solve the encounter (certified convex optimum, or SCP for a "
                                   "free maneuver) and a local NLP on the same discretized "
                                   "nonconvex problem from seeded starts; report every local "
                                   "optimum and the gap. Exit 0 if no start beat the convex "
                                   "result, 4 if one did.")
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario file (.json, .yaml, .yml) or bundled scenario name")
    p.add_argument("--starts", type=_positive_int("--starts"), default=20,
                   help="number of NLP starts (default 20)")
    p.add_argument("--seed", type=_nonnegative_int("--seed"), default=0, help="seed (default 0)")
    p.add_argument("--method", choices=("auto", "ipopt", "slsqp", "trust-constr"), default="auto",
                   help="NLP solver (auto: IPOPT if CasADi is installed, else SciPy SLSQP)")
    p.add_argument("--solver", choices=("clarabel", "osqp"), default="clarabel", type=str.lower,
                   help="QP solver of the convex side (default: clarabel)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_certify)

    p = sub.add_parser("bench", help="benchmark solvers and methods side by side", add_help=False,
                       description="Run the benchmark runner (cvxavoid.bench); "
                                   "'cvxavoid bench --help' lists its options.")
    p.add_argument("bench_args", nargs=argparse.REMAINDER)
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("simulate", help="fly the plan: open loop, LQR closed loop, Monte Carlo",
                       formatter_class=fmt, epilog=_EPILOG,
                       description="Plan one encounter, then fly the plan on a plant open loop "
                                   "and with the finite-horizon LQR tracking law (paper eqs. "
                                   "(13)-(14)), optionally with measurement noise, wind and "
                                   "Monte Carlo runs (the paper's Fig. 7).")
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario file (.json, .yaml, .yml) or bundled scenario name")
    _output_options(p, plot_help="write the Fig. 7-like figure to PNG")
    p.add_argument("--out", metavar="FILE", type=Path, help="write the JSON result to FILE")
    p.add_argument("--plant", choices=("linear", "nonlinear"), default="linear", type=str.lower,
                   help="linear: the paper's eq. (1); nonlinear: rigid-body quadrotor with "
                        "motor forces >= 0 and drag (default: linear)")
    p.add_argument("--noise", metavar="SIGMA", type=_nonnegative("--noise"), default=0.0,
                   help="measurement noise: SIGMA m on position, 0.2 SIGMA m/s on velocity, "
                        "0.02 SIGMA rad (rad/s) on angles (rates) (default: 0)")
    p.add_argument("--wind", metavar="SPEED", type=_nonnegative("--wind"), default=0.0,
                   help="steady wind SPEED m/s in a random direction per run, plus "
                        "Ornstein-Uhlenbeck gusts of 0.3 SPEED m/s (default: 0)")
    p.add_argument("--runs", metavar="N", type=_positive_int("--runs"), default=1,
                   help="Monte Carlo flights (default: 1, a single flight)")
    p.add_argument("--seed", metavar="S", type=_nonnegative_int("--seed"), default=0,
                   help="random seed of the disturbances (default: 0)")
    p.add_argument("--attitude-limit", metavar="RAD", type=_attitude_limit, default=None,
                   help="roll/pitch bound the plan is made with (rad, or 'none'); default "
                        "0.3 for the nonlinear plant unless the scenario sets one, none for "
                        "the linear plant")
    p.add_argument("--integrator", choices=("rk4", "adaptive"), default="rk4", type=str.lower,
                   help="fixed-step RK4 (default) or adaptive RK45 for the two single flights")
    p.add_argument("--dt", metavar="DT", type=_positive("--dt"), default=None,
                   help="largest RK4 step in s (default: 0.005)")
    p.add_argument("--gain", choices=("finite", "infinite"), default="finite", type=str.lower,
                   help="finite-horizon Riccati (14) or steady-state control.lqr gain")
    p.add_argument("--solver", choices=("clarabel", "osqp"), default="clarabel",
                   type=str.lower, help="QP solver (default: clarabel)")
    p.set_defaults(func=_cmd_simulate)
    _library_parsers(sub, fmt)
    _add_encounter_parser(sub, fmt)
    _add_fleet_parser(sub, fmt)
    return parser


def _number_type(option: str, check, what: str, cast=float):
    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option}: expected {what}, got {text!r}") from None
        if not check(value):
            raise argparse.ArgumentTypeError(f"{option}: expected {what}, got {text!r}")
        return value

    return parse


def _nonnegative(option: str):
    return _number_type(option, lambda v: math.isfinite(v) and v >= 0, "a number >= 0")


def _positive(option: str):
    return _number_type(option, lambda v: math.isfinite(v) and v > 0, "a number > 0")


def _positive_int(option: str):
    return _number_type(option, lambda v: v >= 1, "an integer >= 1", int)


def _nonnegative_int(option: str):
    return _number_type(option, lambda v: v >= 0, "an integer >= 0", int)


def _attitude_limit(text: str):
    if text.strip().lower() in ("none", "null", "off"):
        return "none"
    return _number_type("--attitude-limit", lambda v: 0 < v < math.pi / 2,
                        "a number in (0, pi/2) or 'none'")(text)


def _output_options(p: argparse.ArgumentParser, *, plot_help: str) -> None:
    p.add_argument("--json", action="store_true",
                   help="print the result as JSON instead of the summary")
    p.add_argument("--plot", metavar="PNG", type=Path, help=plot_help)


# ---------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    """Run the ``cvxavoid`` command; returns the exit code (see the module docstring)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    with warnings.catch_warnings():
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None) -> None:
            # a missing accelerator: one line on stderr (the message says how to get it)
            if issubclass(category, FallbackWarning):
                print(f"cvxavoid: note: {message}", file=sys.stderr)
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        return _main(argv)


def _main(argv: list[str]) -> int:
    if argv[:1] == ["bench"]:  # the runner parses its own options
        return _cmd_bench(argparse.Namespace(bench_args=argv[1:]))
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version and usage errors (argparse already printed)
        return e.code if isinstance(e.code, int) else EXIT_INPUT
    try:
        return args.func(args)
    except (ScenarioError, ProblemError, _InputError) as e:
        return _fail(_describe(e), EXIT_INPUT)
    except SolverError as e:
        return _fail(str(e), EXIT_SOLVER)
    except CvxAvoidError as e:
        return _fail(str(e), EXIT_INPUT)
    except KeyboardInterrupt:
        return _fail("interrupted", 130)
    except BrokenPipeError:  # e.g. `cvxavoid scenarios | head`: the reader left, not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail
        return EXIT_OK


def _describe(e: Exception) -> str:
    if isinstance(e, ScenarioError) and e.field == "<file>":
        return e.reason  # a file problem: the reason names the file
    return " ".join(str(e).split())  # one line


def _fail(message: str, code: int) -> int:
    print(f"cvxavoid: error: {message}", file=sys.stderr)
    return code


# ---------------------------------------------------------------------------------- commands
# Every command checks its input (options, output paths, the scenario) before it imports the
# numerical stack, so that bad input is reported at once (benchmarks/cli_latency.py).
def _cmd_solve(args: argparse.Namespace) -> int:
    from cvxavoid.scenario import load_scenario

    _check_writable(args.out, "--out")
    _check_writable(args.plot, "--plot")
    scenario = load_scenario(args.scenario)
    from cvxavoid.api import plan

    result = plan(scenario, solver=args.solver.upper(), maneuver=args.maneuver, side=args.side,
                  max_iter=args.max_iter)
    return _report(result, args, out=args.out, plot=args.plot)


def _cmd_demo(args: argparse.Namespace) -> int:
    from cvxavoid.scenario import load_scenario

    plot = args.plot if args.plot is not None else Path(DEMO_PLOT).absolute()
    _check_writable(plot, "--plot")
    scenario = load_scenario(DEMO_SCENARIO)
    from cvxavoid.api import plan

    result = plan(scenario)
    return _report(result, args, out=None, plot=plot)


def _cmd_bench(args: argparse.Namespace) -> int:
    from cvxavoid.bench import main as bench_main

    try:
        return bench_main(args.bench_args)
    except SystemExit as e:  # its own --help or usage error
        return e.code if isinstance(e.code, int) else EXIT_INPUT


def _cmd_certify(args: argparse.Namespace) -> int:
    from cvxavoid.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    from cvxavoid.evidence.certify import certify

    rep = certify(scenario, starts=args.starts, seed=args.seed,
                  solver=args.solver.upper(), method=args.method)
    print(json.dumps(rep, indent=2) if args.json else rep["summary"])
    status = rep.get("convex_status", OPTIMAL)
    if status != OPTIMAL:
        return _status_code(status)
    return EXIT_OK if rep["certified"] else EXIT_UNVERIFIED


def _cmd_simulate(args: argparse.Namespace) -> int:
    from cvxavoid.scenario import Scenario, load_scenario

    if args.runs > 1 and args.noise == 0 and args.wind == 0:
        raise _InputError(f"--runs: without --noise or --wind the {args.runs} runs would be the same "
                          "flight; add a disturbance, or drop --runs for the single flight")
    _check_writable(args.out, "--out")
    _check_writable(args.plot, "--plot")
    scenario = load_scenario(args.scenario)
    from cvxavoid.api import plan
    from cvxavoid.flight.disturbances import Disturbances, StateSigma, Wind
    from cvxavoid.flight.montecarlo import run_study
    from cvxavoid.flight.simulation import DEFAULT_DT, flight_scenario
    from cvxavoid.verification.verify import SEPARATION_RTOL

    if args.attitude_limit is None:
        scenario = flight_scenario(scenario, args.plant)  # 0.3 rad for the nonlinear plant
    else:
        limit = None if args.attitude_limit == "none" else args.attitude_limit
        # through the loader, so the option gets the same checks as the scenario file key
        scenario = Scenario.from_dict(scenario.to_dict() | {"attitude_limit": limit},
                                      name=scenario.name)
    result = plan(scenario, solver=args.solver.upper())
    if result.status != OPTIMAL:
        # nothing to fly: report the plan as ``solve`` does
        return _report(result, args, out=args.out, plot=None)
    dist = Disturbances(noise=StateSigma.scaled(args.noise) if args.noise > 0 else None,
                        wind=Wind(args.wind) if args.wind > 0 else None)
    study = run_study(result, plant=args.plant, disturbances=dist, runs=args.runs,
                      seed=args.seed, integrator=args.integrator,
                      dt=args.dt if args.dt is not None else DEFAULT_DT, gain=args.gain)
    text = json.dumps(study.to_dict(), indent=2)
    print(text if args.json else study.summary())
    note = sys.stderr if args.json else sys.stdout
    if args.out is not None:
        _write_text(args.out, text + "\n", "--out")
        print(f"wrote JSON result to {args.out}", file=note)
    if args.plot is not None:
        from cvxavoid.plotting import plot_simulation

        with _writing("--plot", args.plot):
            plot_simulation(study, args.plot)
        print(f"wrote plot to {args.plot}", file=note)
    r = scenario.safety_distance
    if study.closed_loop.min_separation < r * (1 - SEPARATION_RTOL):
        print(f"cvxavoid: warning: the closed-loop flight comes to "
              f"{study.closed_loop.min_separation:.4f} m of an intruder (r = {r:g} m)",
              file=sys.stderr)
    return _exit_code(result)


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from cvxavoid.scenario import bundled_scenarios

    names = bundled_scenarios()
    width = max((len(n) for n in names), default=0)
    columns = shutil.get_terminal_size((100, 24)).columns
    for name in names:
        text = _description(name)
        if args.verbose:
            print(name)
            body = textwrap.fill(text, width=max(columns - 4, 40), initial_indent="    ",
                                 subsequent_indent="    ")
            print(body if text else "    (no description)")
        else:
            first = text.splitlines()[0] if text else ""
            first = textwrap.shorten(first, width=max(columns - width - 3, 30), placeholder=" ...")
            print(f"{name:<{width}}  {first}".rstrip())
    return EXIT_OK


def _description(name: str) -> str:
    """The ``description`` of a bundled scenario file ('' if it has none)."""
    import yaml

    from cvxavoid.scenario import bundled_path

    path = bundled_path(name)
    text = path.read_text(encoding="utf-8")
    data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    desc = data.get("description", "") if isinstance(data, dict) else ""
    return desc.strip() if isinstance(desc, str) else ""


# ---------------------------------------------------------------------------------- encounter
def _add_encounter_parser(sub, fmt) -> None:
    """``cvxavoid encounter``: relative coordinates and DAIDALUS metrics per intruder."""
    p = sub.add_parser(
        "encounter", help="relative coordinates (D_n, alpha, eq. 17) and DAA metrics per intruder",
        formatter_class=fmt,
        description="Describe every own-intruder pair of a scenario or a DAIDALUS traffic file\n"
                    "(.daa / .xyz): the paper's normalized relative coordinates (|v_r|, D_n, r_n,\n"
                    "alpha, the eq. (17) limit and test) and DAIDALUS's metrics (separation,\n"
                    "closure rates, tcpa, dcpa, hmd, vmd, tcoa, taumod) plus the exact\n"
                    "loss-of-separation window of the sphere of radius r. SI units, angles in\n"
                    "degrees. Exit 0, or 2 on bad input.")
    p.add_argument("source", metavar="SCENARIO_OR_TRAFFIC",
                   help="scenario file or bundled name, or a traffic file (.daa, .xyz)")
    p.add_argument("--time", metavar="T", type=_finite("--time"), default=None,
                   help="traffic file: its time step T (s; default the first); scenario: the "
                        "states T s after t = 0 (straight lines)")
    p.add_argument("--lookahead", metavar="S", type=_positive("--lookahead"), default=None,
                   help="lookahead for hmd, vmd and [t_in, t_out] (s; default the scenario "
                        "horizon, 180 s for a traffic file)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--safety-distance", metavar="R", type=_positive("--safety-distance"),
                       help="r (m); default the scenario's, 0.66 nmi (DMOD) for a traffic file")
    group.add_argument("--normalized-safety", metavar="RN", type=_positive("--normalized-safety"),
                       help="r_n (s): r = r_n |v_r| per intruder")
    _output_options(p, plot_help="write the paper's Fig. 3 for each intruder to PNG")
    p.set_defaults(func=_cmd_encounter)


def _finite(option: str):
    return _number_type(option, math.isfinite, "a finite number")


def _cmd_encounter(args: argparse.Namespace) -> int:
    from cvxavoid.encounter.daa import DMOD, LOOKAHEAD
    from cvxavoid.encounter.report import encounter_report, report_table
    from cvxavoid.scenario import Track, load_scenario, traffic_tracks
    from cvxavoid.traffic import is_traffic_file, traffic_states

    _check_writable(args.plot, "--plot")
    if is_traffic_file(args.source):
        states = traffic_states(args.source, args.time)
        own, intruders = traffic_tracks(states)
        names = list(states.names[1:])
        lookahead, r = LOOKAHEAD, DMOD
        where = f"{args.source} at t = {states.time:g} s"
    else:
        scenario = load_scenario(args.source)
        t = 0.0 if args.time is None else args.time
        own, *intruders = (Track(tuple(map(float, tr.at(t))), tr.velocity)
                           for tr in (scenario.own, *scenario.intruders))
        names = [f"intruder {i}" for i in range(len(intruders))]
        lookahead, r = scenario.horizon, scenario.safety_distance
        where = f"{scenario.name or args.source} at t = {t:g} s"
    lookahead = args.lookahead if args.lookahead is not None else lookahead
    if args.normalized_safety is not None:
        report = encounter_report(own, intruders, lookahead=lookahead,
                                  normalized_safety=args.normalized_safety)
    else:
        report = encounter_report(own, intruders, lookahead=lookahead,
                                  safety_distance=args.safety_distance or r)
    note = sys.stderr if args.json else sys.stdout
    if args.json:
        print(json.dumps({"intruders": report}, indent=2))
    else:
        print(f"{where}: {len(intruders)} intruder(s), lookahead {lookahead:g} s")
        if report:
            print(report_table(report))
    if args.plot is not None:
        from cvxavoid.plotting import plot_relative

        with _writing("--plot", args.plot):
            plot_relative(report, args.plot, names=names, title=f"{where}: relative coordinates")
        print(f"wrote plot to {args.plot}", file=note)
    return EXIT_OK


# ---------------------------------------------------------------------------------- fleet
def _add_fleet_parser(sub, fmt) -> None:
    """``cvxavoid fleet``: prioritized deconfliction of a fleet file (issue 14)."""
    p = sub.add_parser(
        "fleet", help="deconflict a fleet of UAVs by priority (the paper's Simulation III)",
        formatter_class=fmt,
        description="Plan every UAV of a fleet file against the final trajectories of the\n"
                    "higher-priority UAVs it can meet, then verify every pair over continuous\n"
                    "time. Exit 0 when every UAV is unchanged or has a verified maneuver and no\n"
                    "pair is below its r; 1 if a UAV is infeasible, 3 on a solver error, 4 if\n"
                    "pairs remain in conflict otherwise; 2 on bad input.")
    p.add_argument("fleet", metavar="FLEET", help="fleet file (.json / .yaml) or bundled name "
                                                  "(simulation3)")
    p.add_argument("--json", action="store_true", help="print the fleet summary as JSON")
    p.add_argument("--out", metavar="DIR", type=Path,
                   help="write DIR/<name>.csv, DIR/<name>.poly.csv (Crazyswarm) and DIR/fleet.json")
    p.add_argument("--dt", metavar="DT", type=_positive("--dt"), default=0.1,
                   help="CSV sample spacing (s, default 0.1)")
    p.add_argument("--workers", metavar="N", type=_positive_int("--workers"), default=1,
                   help="worker processes (default 1: plan in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask distributed scheduler address")
    p.add_argument("--library", metavar="DIR", type=Path,
                   help="query this offline library (cvxavoid library build) first for every UAV "
                        "that meets one higher-priority UAV on its route (default: none)")
    p.add_argument("--plot", metavar="PNG", type=Path, help="plan view, altitudes, pair distances")
    p.add_argument("--animate", metavar="GIF", type=Path, help="animated plan view (GIF)")
    p.set_defaults(func=_cmd_fleet)


def _cmd_fleet(args: argparse.Namespace) -> int:
    from cvxavoid.fleet import load_fleet, plan_fleet
    from cvxavoid.status import SOLVER_ERROR

    _check_writable(args.plot, "--plot")
    _check_writable(args.animate, "--animate")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise _InputError(f"--out {args.out}: is not a directory")
    fleet = load_fleet(args.fleet)
    result = plan_fleet(fleet, workers=args.workers, scheduler=args.scheduler, library=args.library)
    note = sys.stderr if args.json else sys.stdout
    if args.json:
        print(json.dumps(result.to_dict(), indent=2, allow_nan=False))
    else:
        print(f"{fleet.name or args.fleet}: {len(fleet.uavs)} UAVs, "
              f"{'verified' if result.verified else 'NOT verified'}, min separation "
              f"{result.min_separation:.4f} r ({' & '.join(result.min_separation_pair or ('-',))})")
        for u in result.uavs:
            how = f" {u.maneuver} ({u.source}), cost {u.cost:.6g}" if u.maneuvered else ""
            why = f" - {u.message}" if u.message and not u.maneuvered else ""
            print(f"  {u.name}: {u.status}{how}{why}")
        for a, b, sep, r, t in result.conflicts:
            print(f"  conflict {a} & {b}: {sep:.4f} m < r = {r:.4g} m at t = {t:.3f} s")
    if args.out is not None:
        from cvxavoid.fleet.export import write_fleet

        with _writing("--out", args.out):
            write_fleet(args.out, result, dt=args.dt)
        print(f"wrote {len(fleet.uavs)} trajectories and fleet.json to {args.out}", file=note)
    for option, target in (("--plot", args.plot), ("--animate", args.animate)):
        if target is None:
            continue
        from cvxavoid.plotting import animate_fleet, plot_fleet

        with _writing(option, target):
            (plot_fleet if option == "--plot" else animate_fleet)(result, target)
        print(f"wrote {option[2:]} to {target}", file=note)
    if result.verified:
        return EXIT_OK
    statuses = {u.status for u in result.uavs}
    if INFEASIBLE in statuses:
        return EXIT_INFEASIBLE
    if SOLVER_ERROR in statuses:
        return EXIT_SOLVER
    return EXIT_UNVERIFIED


# ---------------------------------------------------------------------------------- output
def _report(result, args: argparse.Namespace, *, out: Path | None, plot: Path | None) -> int:
    """Print the result, write the requested files, and map the status to the exit code."""
    samples = getattr(args, "samples", None)  # solve --samples N (planner results only)
    text = json.dumps(result.to_dict(samples=samples) if samples else result.to_dict(), indent=2)
    print(text if args.json else result.summary())
    note = sys.stderr if args.json else sys.stdout
    if out is not None:
        _write_text(out, text + "\n", "--out")
        print(f"wrote JSON result to {out}", file=note)
    if plot is not None:
        from cvxavoid.plotting import plot_plan

        with _writing("--plot", plot):
            plot_plan(result, plot)
        print(f"wrote plot to {plot}", file=note)
    return _exit_code(result)


def _status_code(status: str) -> int:
    """The exit code of a result status other than ``optimal`` (see the module docstring)."""
    return {INFEASIBLE: EXIT_INFEASIBLE, NOT_CONVERGED: EXIT_NOT_CONVERGED}.get(status, EXIT_SOLVER)


def _exit_code(result) -> int:
    planned = result.status == OPTIMAL or (result.status == NOT_CONVERGED and math.isfinite(result.cost))
    if not planned:
        return _status_code(result.status)
    if result.verification is not None and not result.verification.ok:
        problems = "; ".join(result.verification.problems) or "unknown check"
        print(f"cvxavoid: warning: verification failed: {problems}", file=sys.stderr)
        return EXIT_UNVERIFIED
    return EXIT_OK if result.status == OPTIMAL else EXIT_NOT_CONVERGED


def _check_writable(path: Path | None, option: str) -> None:
    """Fail before solving if an output file cannot be created."""
    if path is None:
        return
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise _InputError(f"{option} {path}: is a directory")
    if not parent.is_dir():
        raise _InputError(f"{option} {path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise _InputError(f"{option} {path}: directory {parent} is not writable")


@contextlib.contextmanager
def _writing(option: str, path: object) -> Iterator[None]:
    """Writes inside the block that fail are bad output (exit 2), named by their option."""
    try:
        yield
    except OSError as e:
        raise _InputError(f"{option} {path}: cannot write: {e.strerror or e}") from e


def _write_text(path: Path, text: str, option: str) -> None:
    """Write ``text`` atomically (:func:`cvxavoid.files.atomic_write`); a failure is bad
    output, named by its option."""
    with _writing(option, path):
        atomic_write(path, lambda fh: fh.write(text))


# ---------------------------------------------------------------------------------- library
def _library_parsers(sub, fmt) -> None:
    """``cvxavoid library build | info | query`` (the offline trajectory library)."""
    p = sub.add_parser("library", help="offline trajectory library: build, info, query",
                       formatter_class=fmt, epilog=_EPILOG,
                       description="Offline trajectory library (the paper's Simulation II).")
    lsub = p.add_subparsers(dest="library_command", metavar="ACTION", required=True)
    b = lsub.add_parser("build", help="build (or resume building) a library",
                        description="Solve every grid point (certified) and store the library in "
                                    "DIR; killed, the same command resumes.")
    b.add_argument("spec", metavar="SPEC", nargs="?", help="library spec file (.json / .yaml)")
    b.add_argument("--preset", metavar="NAME", help="a named spec instead (simulation2)")
    b.add_argument("--out", metavar="DIR", type=Path, required=True, help="library directory")
    b.add_argument("--workers", metavar="N", type=int, help="local worker processes (default: CPUs)")
    b.add_argument("--scheduler", metavar="ADDRESS", help="Dask distributed scheduler address")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--json", action="store_true", help="print the build report as JSON")
    b.set_defaults(func=_cmd_library_build)
    i = lsub.add_parser("info", help="describe a library directory (complete or partial)")
    i.add_argument("dir", metavar="DIR", type=Path)
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=_cmd_library_info)
    q = lsub.add_parser("query", help="plan an encounter from a library (verified)",
                        epilog=_EPILOG, formatter_class=fmt)
    q.add_argument("dir", metavar="DIR", type=Path)
    q.add_argument("scenario", metavar="SCENARIO", help="scenario file or bundled name")
    q.add_argument("--json", action="store_true", help="print the result as JSON")
    q.add_argument("--no-fallback", action="store_true",
                   help="fail (exit 2) instead of solving online when the library cannot serve it")
    q.add_argument("--out", metavar="FILE", type=Path, help="write the JSON result to FILE")
    q.add_argument("--plot", metavar="PNG", type=Path, help="write the figure to PNG")
    q.set_defaults(func=_cmd_library_query)


def _cmd_library_build(args: argparse.Namespace) -> int:
    from cvxavoid.library.build import build_library
    from cvxavoid.library.spec import load_spec, preset

    if (args.spec is None) == (args.preset is None):
        raise _InputError("SPEC: give a spec file or --preset NAME (one of them)")
    if args.workers is not None and args.workers < 1:
        raise _InputError(f"--workers: must be >= 1, got {args.workers}")
    spec = preset(args.preset) if args.preset else load_spec(args.spec)
    report = build_library(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                           progress=not args.no_progress)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(f"library {args.out}: {report.points} points ({report.solved_now} solved now, "
              f"{report.done_before} before) in {report.wall_time:.1f} s on {report.executor}; "
              f"content hash {report.content_hash[:16]}")
    return EXIT_OK


def _cmd_library_info(args: argparse.Namespace) -> int:
    from cvxavoid.library.store import library_info

    info = library_info(args.dir)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        spec = info["spec"]
        print(f"{args.dir}: {'complete' if info['complete'] else 'INCOMPLETE'}, "
              f"{info['points_done']} of {info['points']} grid points")
        print(f"  spec {spec.get('name') or '-'}: r_n = {spec['normalized_safety']:g} s, "
              f"|v_r| {spec['speeds'][0]:g}-{spec['speeds'][-1]:g} m/s ({len(spec['speeds'])}), "
              f"w 0-{spec['half_windows'][-1]:g} s ({len(spec['half_windows'])}), "
              f"cell {spec['cell']:g} s")
        if info["complete"]:
            print(f"  content hash {info['content_hash']}")
    return EXIT_OK


def _cmd_library_query(args: argparse.Namespace) -> int:
    from cvxavoid.library.library import Library
    from cvxavoid.scenario import load_scenario

    _check_writable(args.out, "--out")
    _check_writable(args.plot, "--plot")
    lib = Library.open(args.dir)
    scenario = load_scenario(args.scenario)
    result = lib.query(scenario, fallback=not args.no_fallback)
    return _report(result, args, out=args.out, plot=args.plot)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
