"""The `cosim` command, a thin layer over the Python API (cosim.api) and the layers below it: one
module per command group (fmu: build, validate, timing; robot: system, drives; run: run,
export-ssp, plot, compare; studies: sweep, tune, analyze) and their shared argument types
(common). Every failure a user can cause ends in a one-line message on stderr and a non-zero
exit, never a traceback."""
from __future__ import annotations

import sys

from . import fmu, run, studies
from .common import Parser, UsageError, received, restore_signals, stop_on_signals
from ..core.component import Stopped


def _run_commands(sub) -> None:
    """run, sweep, tune, analyze: running systems."""
    run.add_run_parser(sub)
    studies.add_parsers(sub)
    studies.add_analyze_parser(sub)


def parser() -> Parser:
    p = Parser(prog="cosim", description="robocosim: FMI co-simulation of component-based robot control.")
    sub = p.add_subparsers(dest="command", required=True)
    fmu.add_parsers(sub)
    _run_commands(sub)
    run.add_file_parsers(sub)
    return p


def main(argv=None) -> int:
    return dispatch(parser, argv)


def dispatch(make_parser, argv=None, prog: str = "cosim", usage_errors: tuple = ()) -> int:
    """The command argv asks for, args.func(args) with args = make_parser().parse_args(argv):
    every failure a one-line message and an exit status (2 bad input, 1 a failure, 130/143 a
    signal, 141 a closed pipe), never a traceback. The signals' handlers are the first thing
    in place and the last gone: a signal anywhere between (modules loading, the arguments
    parsed) is one line too."""
    previous, args = {}, None
    received.clear()
    try:
        stop_on_signals(previous)  # SIGTERM as Ctrl-C: stop, keep the results, clean up
        args = make_parser().parse_args(argv)
        status = _command(args, prog, usage_errors)
        if received and status == 0:  # Python dropped the Stopped where it landed: no success
            raise Stopped.by_signal(received[0])
        return status
    except KeyboardInterrupt as e:  # before the command's own handling, or after it
        print(f"{prog if args is None else f'{prog} {args.command}'}: {e}", file=sys.stderr)
        return getattr(e, "exit_status", 130)
    finally:
        restore_signals(previous)


def _command(args, prog: str, usage_errors: tuple) -> int:
    """args.func(args), each exception it raises as the message and exit status it gives."""
    import os

    from ..core.component import ComponentError, ConfigurationError
    from ..robot.urdf import RobotError
    from ..files.system import SystemFileError

    args.prog = prog
    try:
        return args.func(args)
    except (UsageError, SystemFileError, RobotError, ConfigurationError, *usage_errors) as e:
        print(f"{prog} {args.command}: {e}", file=sys.stderr)
        return 2
    except ComponentError as e:
        print(f"{prog} {args.command}: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # the reader went away (| head): nothing more to say to it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except KeyboardInterrupt as e:
        stopped = isinstance(e, Stopped)
        print(f"{prog} {args.command}: {e if stopped else 'interrupted'}", file=sys.stderr)
        return e.exit_status if stopped else 130
    except Exception as e:  # a bug of ours or a library's: still one line, unless debugging
        if os.environ.get("COSIM_DEBUG"):
            raise
        print(f"{prog} {args.command}: internal error: {type(e).__name__}: {e} "
              "(COSIM_DEBUG=1 shows where)", file=sys.stderr)
        return 1
