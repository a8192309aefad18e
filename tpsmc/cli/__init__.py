"""The ``tpsmc`` command line (also ``python -m tpsmc``).

Commands (``tpsmc COMMAND --help`` for each)::

    tpsmc build     [--scenario NAME | --config FILE.toml] [--out DIR]
                    [--native | --pythonfmu] [--fmi-version {2,3}] [--fmi3-arrays]
                    [--platforms LIST]
    tpsmc simulate  --scenario NAME [--set name=value ...] [--stop-time T] [--step H]
                    [--out DIR] [--engine {master,ssp,container,library}] [--fmus DIR]
                    [--no-plot] [--native | --pythonfmu]
    tpsmc figures   [--out DIR] [--scenarios NAME ...] [--stop-time T] [--step H]
                    [--engine ...] [--fmus DIR] [--no-plot] [--native | --pythonfmu]
    tpsmc sweep     STUDY.toml [--workers N | --scheduler ADDRESS] [--out DIR]
                    [--resume | --overwrite]
    tpsmc info      [--plant] [--no-design] [--toml] NAME | FILE.toml | FILE.fmu | FILE.ssp
    tpsmc embed     PLANT.toml | --scenario FILE.toml [--out DERIVED.toml] [--grid N]
                    [--hull H] [--gamma G --phi P] [--damping Z]

``build``, ``simulate`` and ``figures`` also take ``--max-steps N`` and
``--max-grid-points N`` (bounds on the work, checked before anything is
allocated).  ``figures`` runs the paper's scenarios (fig12, fig34, fig56) unless
``--scenarios`` names others (bundled ``duffing``, ``tora``, ``pendulum``, ``arm2``,
``wing2``, or TOML files).

``simulate`` and ``figures`` build the controller and plant FMUs of each
scenario (``<out>/fmus/<scenario>/``, or use ``--fmus DIR``), co-simulate them
(default engine ``master``: :func:`tpsmc.cosim.closed_loop.closed_loop`, Gauss-Seidel)
and write, per scenario, ``<out>/<scenario>.csv`` (FMI cross-check format:
quoted header, one row per communication point, the columns of
:func:`tpsmc.simulate.simulate`) and ``<out>/<scenario>.png`` (the paper's
figure layout), then print a summary table (``<out>/summary.csv``).

Engines: ``master`` (tpsmc.cosim, Gauss-Seidel), ``ssp`` (the SSP archive
``<out>/<scenario>.ssp`` run by FMPy's SSP simulator: Jacobi, every connector
starting at 0, no row at t = 0), ``container`` (``<out>/<scenario>_closed_loop.fmu``
run by ``fmpy.simulate_fmu``), ``library`` (:func:`tpsmc.simulate.simulate`,
no FMU).

``--set name=value`` takes the scenario's override names
(``controller.kbar``, ``plant.d1``, ``plant.x0[3]``, ``pdc.alpha``, ...; see
``tpsmc info NAME``); values are JSON literals (``2``, ``0.1``, ``[1, 2, 3]``,
``true``) or plain strings (``controller.surface=integral``).  FMU variables
that are no scenario field (``controller.K[1,2]``, ``controller.ref_sin[1]``)
are passed to the FMUs as start values (FMU engines only).

A scenario with a plant FMU from another tool (``[plant_fmu]``, docs/plant_fmus.md):
``simulate`` and ``figures`` build the controller FMU for it and run the loop in the
master (``ssp`` where the plant FMU is an FMI 2.0 Co-Simulation FMU; the other engines
refuse it), ``build`` writes the controller FMU and ``<scenario>.ssp`` wiring the two by
the FMU's names, ``info`` prints the mapping and the form derived from the FMU; the FMU
is checked against the scenario and its plant file first (exit 2 with the reason).
Without ``plant_model`` the controller is designed from the FMU alone (its Model
Exchange derivatives on ``[plant_fmu] region``; ``info`` prints the form).

Failures.  Bad input: a message on stderr and exit status 2, nothing
written.  A run that fails part-way (an FMU error, a diverging plant): the
message (FMU instance, time, FMI call, status, the FMU's log) on stderr,
exit status 1, no ``<scenario>.csv`` or ``.png``; the rows computed before
the failure go to ``<scenario>.partial.csv`` and the message says so.
"""

from __future__ import annotations

import argparse
import sys

from ..runtime.errors import TPSMCError, clipped
from .options import PROG, CLIError, Parser, error_message, parse_assignment

__all__ = ["main", "build_parser", "parse_assignment", "summary_row", "CLIError", "PROG"]


_LAZY = {"summary_row": "run", "cmd_simulate": "run", "cmd_figures": "run", "cmd_info": "info",
         "cmd_embed": "embed"}


def __getattr__(name):
    # the commands are imported when they run: `tpsmc sweep` needs neither the
    # co-simulation engines nor the design layer
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def build_parser() -> argparse.ArgumentParser:
    from .embed import add_embed_options
    from .info import add_info_options
    from .run import add_run_options

    ap = Parser(
        prog=PROG,
        description="TP-model-based adaptive (integral) sliding-mode control (Zhao, Sun, Li 2013) "
                    "as FMI co-simulation units (FMI 2.0; native also FMI 3.0), for the paper's plant "
                    "or a plant file: build the FMUs, co-simulate the scenarios, reproduce the "
                    "figures, run parameter-variation studies.",
        epilog=f"Run `{PROG} COMMAND --help` for the options of a command.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    sub.add_parser("build", help="design step + controller and plant FMUs (tpsmc.export)",
                   add_help=False, description="See `tpsmc build --help`.")
    p = sub.add_parser("simulate", help="co-simulate one scenario, write CSV + PNG",
                       description="Co-simulate one scenario through the FMUs (or another engine) "
                                   "and write <out>/<scenario>.csv and .png.")
    add_run_options(p, single=True)
    p = sub.add_parser("figures", help="all paper figures: build, co-simulate, CSV + PNG + summary",
                       description="Build the FMUs of every paper scenario, co-simulate each "
                                   "through them, and write <out>/<scenario>.csv, .png and "
                                   "<out>/summary.csv.")
    add_run_options(p, single=False)
    sub.add_parser("sweep", help="parameter-variation study on all cores or a Dask cluster "
                                 "(tpsmc.sweep)", add_help=False,
                   description="See `tpsmc sweep --help`.")
    p = sub.add_parser("info", help="what a scenario, plant, FMU or SSP contains",
                       description="Print what a scenario (name or TOML file), a plant (bundled "
                                   "name or plant file), an FMU or an SSP archive contains: "
                                   "variables, parameters, equations, design summary; without "
                                   "a target, the bundled scenarios and plants.")
    add_info_options(p)
    p = sub.add_parser("embed", help="derive a plant's quasi-LPV form from its equations and "
                                     "[region], write it as a plant file",
                       description="Derive the quasi-LPV form of a plant file that gives "
                                   "[region] (plant_models.embedding): the candidate forms "
                                   "(the FTC embedding, term-wise factorizations, scheduling "
                                   "on states or on nonlinear factors) are judged by the "
                                   "largest feasible decay rate of their PDC design, and the "
                                   "best is written as an ordinary plant file with "
                                   "[[scheduling]] and [lpv], every candidate's figure in its "
                                   "header. A hand-written [lpv] in the file is judged too, "
                                   "for comparison.")
    add_embed_options(p)
    return ap


class _QuietStdout:
    """``sys.stdout`` that goes quiet when its reader goes away (``tpsmc ... | head``).

    A closed pipe is no error of the command: the first ``BrokenPipeError``
    points the stream's file descriptor at ``os.devnull`` (so that nothing fails
    when Python flushes it at exit) and every later write is dropped; the command
    runs to its end and writes its files as usual.
    """

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def _silence(self):
        self.broken = True
        try:
            import os
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self._stream.fileno())
            os.close(null)
        except (OSError, ValueError, AttributeError):  # no real file descriptor
            pass

    def write(self, text):
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._silence()
        return len(text)

    def flush(self):
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._silence()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def main(argv=None) -> int:
    """Entry point of the ``tpsmc`` console script; returns the exit status.

    No traceback reaches the user: bad input exits 2 with a message, a run that
    failed part-way 1; an unexpected exception is reported in one line (exit 1;
    ``TPSMC_TRACEBACK=1`` prints the traceback).  Output into a closed pipe is
    dropped quietly (:class:`_QuietStdout`).
    """
    stdout = sys.stdout
    if not isinstance(stdout, _QuietStdout):
        sys.stdout = _QuietStdout(stdout)
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence, see the docstring
        import os
        if os.environ.get("TPSMC_TRACEBACK"):
            raise
        print(clipped(f"{PROG}: internal error: {type(exc).__name__}: {exc} (this is a bug "
                      f"in tpsmc; TPSMC_TRACEBACK=1 shows the traceback)", 1000),
              file=sys.stderr)
        return 1
    finally:
        try:
            sys.stdout.flush()
        except Exception:  # noqa: BLE001
            pass
        sys.stdout = stdout


def _main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "build":
        from .build import main as build_main
        return build_main(argv[1:], prog=f"{PROG} build")
    if argv and argv[0] == "sweep":
        from .sweep import main as sweep_main
        return sweep_main(argv[1:], prog=f"{PROG} sweep")
    ap = build_parser()
    args = ap.parse_args(argv)
    commands = sys.modules[__name__]  # the commands through the module (__getattr__)
    try:
        if args.command == "simulate":
            return commands.cmd_simulate(args)
        if args.command == "figures":
            return commands.cmd_figures(args)
        if args.command == "info":
            return commands.cmd_info(args)
        if args.command == "embed":
            return commands.cmd_embed(args)
    except (CLIError, TPSMCError, ValueError, OSError) as exc:
        print(error_message(f"{PROG} {args.command}: error: ", exc), file=sys.stderr)
        return 2
    ap.error(f"unknown command {args.command!r}")  # pragma: no cover
    return 2
