"""The `cosim` command, a thin layer over the Python API (cosim.api) and the layers below it: one
module per command group (fmu: build, validate, timing; robot: system, drives; run: run,
export-ssp, plot, compare; studies: sweep, tune, analyze) and their shared argument types
(common). Every failure a user can cause ends in a one-line message on stderr and a non-zero
exit, never a traceback."""
from __future__ import annotations

import argparse
import sys

from . import fmu, run, studies
from .common import UsageError


def _run_commands(sub) -> None:
    """run, sweep, tune, analyze: running systems."""
    run.add_run_parser(sub)
    studies.add_parsers(sub)
    studies.add_analyze_parser(sub)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosim", description="robocosim: FMI co-simulation of component-based robot control.")
    sub = p.add_subparsers(dest="command", required=True)
    fmu.add_parsers(sub)
    _run_commands(sub)
    run.add_file_parsers(sub)
    return p


def stop_on_signals() -> dict:
    """SIGINT and SIGTERM raise Stopped (an ignored one stays ignored, as a background job's
    SIGINT); returns the handlers they had."""
    import signal

    from ..core.component import Stopped

    def stop(signum, frame):
        raise Stopped.by_signal(signum)
    return {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)
            if signal.getsignal(sig) not in (signal.SIG_IGN, None)}


def restore_signals(previous: dict) -> None:
    import signal
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def main(argv=None) -> int:
    previous = stop_on_signals()  # first: from here a signal ends in one line and its exit status
    try:
        try:
            args = parser().parse_args(argv)
        except KeyboardInterrupt as e:
            print(f"cosim: {e}", file=sys.stderr)
            return getattr(e, "exit_status", 130)
        return dispatch(args)
    finally:
        restore_signals(previous)


def dispatch(args, prog: str = "cosim", usage_errors: tuple = ()) -> int:
    """Run args.func(args) as a command: every failure a one-line message and an exit status
    (2 bad input, 1 a failure, 130/143 a signal, 141 a closed pipe), never a traceback."""
    import os

    from ..core.component import ComponentError, ConfigurationError, Stopped
    from ..robot.urdf import RobotError
    from ..files.system import SystemFileError

    args.prog = prog
    previous = stop_on_signals()  # SIGTERM as Ctrl-C: stop, keep the results, clean up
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
    finally:
        restore_signals(previous)
