"""Command-line interface: ``cvxavoid solve | demo | scenarios``.

Usage::

    cvxavoid solve SCENARIO [--json] [--plot PNG] [--out FILE] [--solver {clarabel,osqp}]
                            [--maneuver {lateral,vertical,free}]
                            [--side {auto,left,right,up,down}]
    cvxavoid demo [--plot PNG] [--json]
    cvxavoid scenarios [--verbose]
    cvxavoid --version

SCENARIO is a ``.json`` / ``.yaml`` file or the name of a bundled scenario (``cvxavoid
scenarios`` lists them). ``solve`` prints the result summary, or with ``--json`` the result as
JSON (stdout is then exactly one JSON document; notes go to stderr). ``--out`` writes the
JSON to a file and ``--plot`` the figure (both atomically).

Exit codes:

- 0 -- solved: status ``optimal`` and verified (with or without a conflict);
- 1 -- infeasible: no trajectory satisfies the constraints (the result is still printed);
- 2 -- bad input: invalid scenario or option, unreadable file, unwritable output, or a usage
  error; one line ``cvxavoid: error: FIELD: REASON`` on stderr (outputs are checked before
  solving, so normally nothing reaches stdout);
- 3 -- solver error: the QP solver failed (the result is still printed);
- 4 -- solved but the independent verification failed (a warning on stderr names the check).

Nothing else in the package imports this module.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import textwrap
from pathlib import Path

from cvxavoid import __version__
from cvxavoid.exceptions import CvxAvoidError, ProblemError, ScenarioError, SolverError

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_INFEASIBLE", "EXIT_INPUT",
           "EXIT_SOLVER", "EXIT_UNVERIFIED"]

EXIT_OK = 0
EXIT_INFEASIBLE = 1
EXIT_INPUT = 2
EXIT_SOLVER = 3
EXIT_UNVERIFIED = 4

DEMO_SCENARIO = "simulation1"
DEMO_PLOT = "cvxavoid-demo.png"

_EPILOG = """\
exit codes:
  0  solved (optimal and verified; with or without a conflict)
  1  infeasible (the result is still printed)
  2  bad input: invalid scenario/option, file problem or usage error (one line on stderr)
  3  solver error (the result is still printed)
  4  solved, but the independent verification failed (warning on stderr)
"""


class _InputError(Exception):
    """A problem with a command-line argument or file (exit code 2)."""


# ---------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``cvxavoid`` command."""
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(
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
    return parser


def _output_options(p: argparse.ArgumentParser, *, plot_help: str) -> None:
    p.add_argument("--json", action="store_true",
                   help="print the result as JSON instead of the summary")
    p.add_argument("--plot", metavar="PNG", type=Path, help=plot_help)


# ---------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    """Run the ``cvxavoid`` command; returns the exit code (see the module docstring)."""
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


def _describe(e: Exception) -> str:
    if isinstance(e, ScenarioError) and e.field == "<file>":
        return e.reason  # a file problem: the reason names the file
    return " ".join(str(e).split())  # one line


def _fail(message: str, code: int) -> int:
    print(f"cvxavoid: error: {message}", file=sys.stderr)
    return code


# ---------------------------------------------------------------------------------- commands
def _cmd_solve(args: argparse.Namespace) -> int:
    from cvxavoid.planner import plan
    from cvxavoid.scenario import load_scenario

    _check_writable(args.out, "--out")
    _check_writable(args.plot, "--plot")
    scenario = load_scenario(args.scenario)
    result = plan(scenario, solver=args.solver.upper(), maneuver=args.maneuver, side=args.side)
    return _report(result, args, out=args.out, plot=args.plot)


def _cmd_demo(args: argparse.Namespace) -> int:
    from cvxavoid.planner import plan
    from cvxavoid.scenario import load_scenario

    plot = args.plot if args.plot is not None else Path(DEMO_PLOT).absolute()
    _check_writable(plot, "--plot")
    result = plan(load_scenario(DEMO_SCENARIO))
    return _report(result, args, out=None, plot=plot)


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


# ---------------------------------------------------------------------------------- output
def _report(result, args: argparse.Namespace, *, out: Path | None, plot: Path | None) -> int:
    """Print the result, write the requested files, and map the status to the exit code."""
    text = json.dumps(result.to_dict(), indent=2)
    print(text if args.json else result.summary())
    note = sys.stderr if args.json else sys.stdout
    if out is not None:
        _write_text(out, text + "\n", "--out")
        print(f"wrote JSON result to {out}", file=note)
    if plot is not None:
        from cvxavoid.plotting import plot_plan

        try:
            plot_plan(result, plot)
        except OSError as e:
            raise _InputError(f"--plot {plot}: cannot write: {e.strerror or e}") from e
        print(f"wrote plot to {plot}", file=note)
    return _exit_code(result)


def _exit_code(result) -> int:
    if result.status == "infeasible":
        return EXIT_INFEASIBLE
    if result.status != "optimal":
        return EXIT_SOLVER
    if result.verification is not None and not result.verification.ok:
        problems = "; ".join(result.verification.problems) or "unknown check"
        print(f"cvxavoid: warning: verification failed: {problems}", file=sys.stderr)
        return EXIT_UNVERIFIED
    return EXIT_OK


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


def _write_text(path: Path, text: str, option: str) -> None:
    """Write ``text`` atomically: a temporary file in the same directory, then os.replace."""
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise _InputError(f"{option} {path}: cannot write: {e.strerror or e}") from e
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except OSError as e:
        _unlink(tmp)
        raise _InputError(f"{option} {path}: cannot write: {e.strerror or e}") from e
    except BaseException:
        _unlink(tmp)
        raise


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
