"""What the commands share: the usage error, argument types and --start-values."""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse's parser, whose bad input is one line as every other (exit 2): the usage block,
    a dozen lines for `cosim run`, is what --help prints, so the line says where to find it.
    Subparsers are of the same class."""

    def error(self, message):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def prog_name(args) -> str:
    return f"{getattr(args, 'prog', 'cosim')} {args.command}"


def fmi_versions(text: str) -> tuple[int, ...]:
    return {"2": (2,), "3": (3,), "both": (2, 3)}[text]


def platforms(text: str) -> list:
    """--platforms: the named ones, each of which must build here; by default every known
    platform whose toolchain is installed, with one line naming the others and why."""
    from ..fmi import platforms as pf
    if text == "installed":
        targets, skipped = pf.available(list(pf.PLATFORMS.values()))
        if skipped:
            print(f"cosim build: skipped {'; '.join(skipped)}", file=sys.stderr)
        return targets
    try:
        wanted = pf.parse(text)
    except ValueError as e:
        raise UsageError(str(e)) from None
    targets, skipped = pf.available(wanted)
    if skipped:
        raise UsageError(f"cannot build for {skipped[0]}")
    return targets


def report_file(option: str, path: str | None) -> Path | None:
    """The absolute path of a report (--junit, --json), its folder made as pytest's --junitxml
    makes it: checked before the work whose verdict it holds, not found unwritable after it."""
    if not path:
        return None
    report = Path(path).resolve()
    try:
        report.parent.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=report.parent).close()
    except OSError as e:
        raise UsageError(f"{option} {path}: cannot write there ({e.strerror})") from None
    return report


def output_folder(path: str) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: a file of that name exists; give a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=out).close()  # an existing folder may be read-only
    except OSError as e:
        raise UsageError(f"--out {path}: cannot write there ({e.strerror})") from None
    return out


def positive_seconds(text: str) -> float:
    """argparse type of --stop-time: a finite, positive number of seconds."""
    return positive(text, "must be a positive number of seconds")


def positive(text: str, what: str) -> float:
    """text as a finite, positive number; else argparse's error: what, not text."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{what}, not {text!r}")
    return value


def positive_whole(text: str, what: str) -> int:
    """text as a whole number of at least 1; else argparse's error: what, not text (2.5 is no
    whole number: not truncated to 2)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{what}, not {text!r}")
    return value


def percentile(text: str) -> float:
    """argparse type of timing's --percentile: in (0, 100], what numpy takes (NaN is not)."""
    value = positive(text, "must be a percentile in (0, 100]")
    if value > 100:
        raise argparse.ArgumentTypeError(f"must be a percentile in (0, 100], not {text!r}")
    return value


def finite_seconds(text: str) -> float:
    """argparse type of --start-time: a finite number of seconds."""
    return finite(text, "must be a finite number of seconds")


def finite(text: str, what: str) -> float:
    """text as a finite number; else argparse's error: what, not text."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{what}, not {text!r}")
    return value


def _start_value(text: str, kind: str | None):
    """A --start-values value: TOML's literals (3, 2.5, true, "text"), else the text itself
    (an Enumeration item's name, a String, Binary as hex digits)."""
    import tomllib
    if kind in ("String", "Binary"):
        return text
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def start_values(args, spec, model: str | None = None) -> None:
    """--start-values NAME=VALUE (COMPONENT.NAME=VALUE for a system; names of the model's
    variables for a run of one FMU) into the spec."""
    import fmpy
    for item in getattr(args, "start_values", None) or ():
        name, eq, text = item.partition("=")
        if not eq or not name:
            raise UsageError(f"--start-values {item!r}: expected NAME=VALUE")
        comp, dot, var = name.partition(".")
        if model is not None:
            comp, var = model, name
        elif not dot or comp not in spec.components:
            raise UsageError(f"--start-values {item!r}: give COMPONENT.NAME, one of "
                             f"{', '.join(spec.components)}")
        c = spec.components[comp]
        kind = None
        if c.fmu is not None and c.fmu.is_file():
            try:
                md = fmpy.read_model_description(str(c.fmu), validate=False)
                kind = next((v.type for v in md.modelVariables if v.name == var.split("[")[0]), None)
            except Exception:
                pass  # instantiating it says what is wrong
        c.parameters[var] = _start_value(text, kind)


def stop_on_signals(previous: dict) -> None:
    """SIGINT and SIGTERM raise Stopped (an ignored one stays ignored, as a background job's
    SIGINT); the handlers they had go into previous as they are replaced. Each signal is also
    noted in `received`: where Python drops the exception it raised (a __del__, a weakref's
    callback), the command still ends as stopped."""
    import signal

    from ..core.component import Stopped

    def stop(signum, frame):
        received.append(signum)
        raise Stopped.by_signal(signum)
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) not in (signal.SIG_IGN, None):
            previous[sig] = signal.signal(sig, stop)


received: list[int] = []  # the signals stop_on_signals' handler raised Stopped for, in this command


def restore_signals(previous: dict) -> None:
    import signal
    for sig, handler in previous.items():
        signal.signal(sig, handler)
