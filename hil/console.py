"""The console over a running loop (the paper's TaskBrowser): commands typed at `hil run
--console`, or from another terminal with `hil console DIR/console.sock`.

    moveTo 1.0 1.0 10       the generator's moveTo: a target per joint, then the duration (s)
    moveTo tilt=0.5 4       by the URDF's joint names (the system file's `joints`): the joints
                            left out keep their targets
    status                  per joint: position, the voltage sent, the card's status; overruns
    enable | disable        the power stages: disable switches every card off and applies the
                            brakes of the joints that have one; enable gives them back and
                            releases the brakes disable applied (not those of `brake N on`)
    brake N|all on|off      hold joint N (or every joint with a brake) with its brake, or
                            give it back to the controller
    set pid1.Kp 40          any input or tunable parameter of any component
    stop                    the safe state, and the run ends
    names                   the components and ports (what completion offers)

A line is checked as it arrives and carried out by the Sampler at the start of the next sample
(cosim.core.master's inbox), so a command never lands in the middle of a cycle.

What `disable` and `brake ... on` do to the loop: a joint switched off or braked is held. The
move in progress stops where the joints are (the generator's targets become their positions);
the gateway sends a held joint 0 V (a brake is never driven against); its PID is clamped to
[0, 0] V, so its output is 0 and the u[k-1] of eq. (6) it keeps is 0: nothing winds up. With a
feedforward (ControllerPIDFF) the clamp is [-ff, -ff], ff the controller's feedforward of the
sample before (kept up every sample), so that the controller's act, what the results record,
is the 0 V the card gets once the held reference is still (from the sample after the command).
Given back (`enable`, `brake ... off`) the PID starts from 0 V where the joint is (a reset: a
held integral would push with what it had when the move was stopped). The gateway's fault checks
know what the operator commanded (a held joint is not a stuck encoder).

When the run ends, every `hil console` attached is told how, and exits 0.
"""
from __future__ import annotations

import os
import queue
import signal
import socket
import sys
import threading

from cosim.core.component import ComponentError, convert
from cosim.core.joints import check_move, value
from cosim.core.master import Stopped

from .gateway import Gateway

ENDED = "\x01"  # the first character of the line that says how the run ended

COMMANDS = ["moveTo", "status", "enable", "disable", "brake", "set", "stop", "names", "help"]


class Console:
    def __init__(self, sampler, generator: str = "generator", joints: list[str] | None = None):
        self.sampler = sampler
        self.joints = list(joints or [])  # the URDF's names of the generator's targets
        self.components = sampler.components
        self.gateways = [c for c in self.components.values() if isinstance(c, Gateway)]
        self.generator = self.components.get(generator)
        self.inbox: queue.Queue = queue.Queue()
        self.moves = 0
        self._server = None
        self._clients = {}  # the files of the connected `hil console`s, told when the run ends
        self.applied = set()   # (gateway, joint index): the brakes `disable` applied, which `enable` releases
        self.clamped = {}      # PID component name -> its (u_min, u_max) while its joint is held
        self.releasing = {}    # PID component name -> its (u_min, u_max), back at the next sample

    def names(self) -> list[str]:
        return COMMANDS + [f"{c}.{p}" for c, comp in self.components.items() for p in comp.ports]

    def submit(self, line: str, reply) -> None:
        """Check a command line now; queue what it does for the next sample, which calls
        reply(text) with the outcome."""
        words = line.split()
        if not words:
            return
        try:
            action = self._parse(words)
        except (ValueError, ComponentError) as e:
            reply(f"error: {e}")
            return
        if isinstance(action, str):
            reply(action)
            return

        def run():
            try:
                reply(action() or "ok")
            except Stopped:
                reply("stopping: the safe state at every card")
                raise
            except ComponentError as e:
                reply(f"error: {e}")
        self.inbox.put(run)

    def _parse(self, words):
        cmd, args = words[0], words[1:]
        if cmd == "help":
            return __doc__.split("\n\n")[1]
        if cmd == "names":
            return " ".join(self.names())
        if cmd == "stop":
            def stop():
                raise Stopped("stopped from the console", 0)
            return stop
        if cmd == "status":
            return self._status
        if cmd == "enable":
            return self._enable
        if cmd == "disable":
            return self._disable
        if cmd == "brake":
            return self._brake(args)
        if cmd == "set":
            if len(args) != 2 or "." not in args[0]:
                raise ValueError("set component.port value")
            name, _, port = args[0].partition(".")
            comp = self.components.get(name)
            if comp is None or port not in comp.ports:
                raise ValueError(f"no port {args[0]}")
            why = _not_settable(comp, port)
            if name in self.clamped and port in ("u_min", "u_max"):
                why = "is held at 0 while its joint is braked or switched off"
            if why:
                raise ValueError(f"{args[0]} {why}: a running loop takes inputs and tunable parameters only")
            p = comp.ports[port]
            text = args[1]
            value = {"true": True, "false": False}.get(text.lower()) if p.type == "Boolean" else \
                int(text) if p.type == "Integer" else float(text)
            value = convert(name, p, value)
            write = comp.writer([port])
            return lambda: write([value])
        if cmd == "moveTo":
            return self._move(args)
        raise ValueError(f"unknown command {cmd!r} ({', '.join(COMMANDS)})")

    def _move(self, args):
        gen = self.generator
        if gen is None:
            raise ValueError("no generator component to move")
        targets = [p for p in gen.ports if p.startswith("target[")]
        if any("=" in a for a in args[:-1]):
            values = self._named(args[:-1], len(targets)) + [float(args[-1])]
        elif len(args) != len(targets) + 1:
            raise ValueError(f"moveTo takes {len(targets)} targets and a duration, or name=target ... and a duration")
        else:
            values = [float(a) for a in args]
        if not values[-1] > 0:
            raise ValueError("the duration must be positive")
        check_move(self.components, self.sampler.connections, values[:-1], gen.name)
        write = gen.writer(targets + ["duration", "command"])
        read, current = gen.reader(["command"]), gen.reader(targets)
        start = [value(gen, f"InitialPos[{i}]") if f"InitialPos[{i}]" in gen.ports else 0.0
                 for i in range(1, len(targets) + 1)]

        def move():  # in the Sampler's thread, at the start of a sample
            command = int(read()[0])
            now = (current() if command else start) if None in values else values  # no move yet: the start pose
            given = [x if x is not None else float(c) for x, c in zip(values[:len(targets)], now)]
            given.append(values[-1])  # the duration
            write(given + [_own_number(command)])
        return move

    def _named(self, pairs, n: int) -> list[float | None]:
        """The targets of `name=target` words; None for the joints they leave out, which keep
        the targets they have when the move starts."""
        if not self.joints:
            raise ValueError("moveTo by joint names needs the system's joint names (joints = [...] in its file)")
        values: list[float | None] = [None] * n
        for pair in pairs:
            name, sep, text = pair.partition("=")
            if not sep or name not in self.joints:
                raise ValueError(f"moveTo names no joint {name!r} (the system's joints: {', '.join(self.joints)})")
            values[self.joints.index(name)] = float(text)
        return values

    def _brake(self, args):
        """`brake N|all on|off`, checked now: joint N must exist and have a brake."""
        if len(args) != 2 or args[1] not in ("on", "off") or not (args[0].isdigit() or args[0] == "all"):
            raise ValueError("brake N|all on|off")
        on = True if args[1] == "on" else None
        if args[0] == "all":
            joints = [(g, j) for g in self.gateways for j in range(g.n) if self._has_brake(g, j)]
        else:
            joint = int(args[0])
            if not any(1 <= joint <= g.n for g in self.gateways):
                raise ValueError(f"no joint {joint}: the joints are 1 to {max((g.n for g in self.gateways), default=0)}"
                                 " (brake all on|off for every joint)")
            joints = [(g, joint - 1) for g in self.gateways if joint <= g.n]
            if not all(self._has_brake(g, j) for g, j in joints):
                raise ValueError(f"joint {joint} has no brake")

        def brake():
            if on:
                self._hold()
            for g, j in joints:
                self._set(g, "brake", j, on)
                self.applied.discard((g, j))  # the operator's now: `enable` leaves it
            self._controllers()
        return brake

    def _disable(self) -> None:
        self._hold()
        for g in self.gateways:
            for j in range(g.n):
                self._set(g, "enable", j, False)
                if self._has_brake(g, j) and not g.override.get(("brake", j)):
                    self._set(g, "brake", j, True)
                    self.applied.add((g, j))
        self._controllers()

    def _enable(self) -> None:
        """The power stages back on, and the brakes `disable` applied released (not those
        the operator applied with `brake N on`)."""
        for g in self.gateways:
            for j in range(g.n):
                self._set(g, "enable", j, None)
        for g, j in self.applied:
            self._set(g, "brake", j, None)
        self.applied.clear()
        self._controllers()

    def _controllers(self) -> None:
        """The PID of every held joint (switched off or braked) clamped so that its joint's
        controller asks 0 V in total: to [0, 0] V, or with a feedforward to [-ff, -ff] (kept
        up every sample by `_follow`), so nothing winds up while the joint cannot move. Given
        back, its PID is clamped to [0, 0] for one sample, then freed: it starts from 0 V
        where the joint is (a reset: a held integral would push with what it had when the
        joint was stopped, mid-move), the feedforward alone holding it."""
        held = {j for g in self.gateways for j in range(g.n)
                if g.override.get(("enable", j)) is False or g.override.get(("brake", j))}
        for name, j in self._pids():
            comp = self.components[name]
            if j in held and name not in self.clamped:
                self.clamped[name] = self.releasing.pop(name, None) or tuple(comp.reader(["u_min", "u_max"])())
                self._clamp(name, j)
            elif j not in held and name in self.clamped:
                comp.writer(["u_min", "u_max"])([0.0, 0.0])
                self.releasing[name] = self.clamped.pop(name)
        for g in self.gateways:
            if self._follow not in g.on_sample:
                g.on_sample.append(self._follow)

    def _clamp(self, name: str, j: int) -> None:
        """PID `name` (joint j) clamped to minus its controller's feedforward, the last computed
        (0 without one): the controller's act, PID plus feedforward, is 0 V."""
        ff = self._feedforward(name, j)
        self.components[name].writer(["u_min", "u_max"])([-ff, -ff])

    def _follow(self) -> None:
        """At the start of every sample (the gateway calls it before the controllers run): the
        held PIDs follow their feedforward; those given back a sample ago are freed."""
        if not self.clamped and not self.releasing:
            return
        for name, j in self._pids():
            if name in self.clamped:
                self._clamp(name, j)
            elif name in self.releasing:
                self.components[name].writer(["u_min", "u_max"])(list(self.releasing.pop(name)))

    def _feedforward(self, name: str, j: int) -> float:
        """The feedforward[j] of the controller PID `name` feeds, if it has one (ControllerPIDFF)."""
        for c in getattr(self.sampler, "connections", []):
            comp = self.components.get(c.target)
            if c.source == name and c.output == "Out" and comp is not None \
                    and f"feedforward[{j + 1}]" in comp.ports:
                return float(comp.reader([f"feedforward[{j + 1}]"])()[0])
        return 0.0

    def _pids(self) -> list[tuple[str, int]]:
        """(component, joint index) of each PID whose Out drives a controller's Out[j]."""
        found = []
        for c in getattr(self.sampler, "connections", []):
            comp = self.components.get(c.source)
            if comp is not None and c.output == "Out" and {"u_min", "u_max"} <= set(comp.ports) \
                    and c.input.startswith("Out[") and c.input.endswith("]"):
                found.append((c.source, int(c.input[4:-1]) - 1))
        return found

    def _has_brake(self, gateway, j: int) -> bool:
        """Unless the component that drives the gateway's brake[j] says Brake = false."""
        for c in getattr(self.sampler, "connections", []):
            if c.target == gateway.name and c.input == f"brake[{j + 1}]":
                return bool(getattr(self.components[c.source], "parameters", {}).get("Brake", True))
        return True

    def _hold(self) -> None:
        """The move in progress stops where the joints are: no error for a controller to wind up."""
        gen = self.generator
        targets = [p for p in gen.ports if p.startswith("target[")] if gen is not None else []
        q = [g.values[f"q[{j + 1}]"] for g in self.gateways for j in range(g.n)]
        if not targets or len(targets) != len(q):
            return
        read = gen.reader(["command"])
        gen.writer(targets + ["duration", "command"])(q + [self.sampler.period, _own_number(int(read()[0]))])

    @staticmethod
    def _set(gateway, what, j, value) -> None:
        if value is None:
            gateway.override.pop((what, j), None)
        else:
            gateway.override[(what, j)] = value

    def _status(self) -> str:
        lines = []
        for g in self.gateways:
            for j in range(g.n):
                r = g.status[j]
                card = "no reply yet" if r is None else \
                    f"card {'on' if r.actuator_on else 'off'}, brake {'on' if r.brake_on else 'off'}" + \
                    (", watchdog" if r.watchdog else "") + (", fault" if r.fault else "")
                q = g.values[f"q[{j + 1}]"]  # None before the first sample's reading
                lines.append(f"{g.name} joint {j + 1}: q {'not read yet' if q is None else f'{q:+.4f} rad'}, "
                             f"voltage sent {g.volts[j]:+.3f} V, {card}")
        if self.gateways:
            lines.append(f"t = {self.gateways[0].time:g} s")
        pacer = getattr(self.sampler, "pacer", None)
        if pacer is not None:
            lines.append(f"overruns: {pacer.overruns}")
        return "\n".join(lines) or "no gateway"

    # -- where lines come from
    def serve_stdin(self) -> None:
        def loop():
            for line in sys.stdin:
                self.submit(line, lambda text: print(text, flush=True))
        threading.Thread(target=loop, name="console-stdin", daemon=True).start()

    def serve_socket(self, path) -> None:
        """Accept `hil console` clients on a Unix socket at path."""
        if os.path.exists(path):
            os.unlink(path)
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        server.bind(f"{path}.new")
        server.listen(4)
        os.replace(f"{path}.new", path)  # it appears only once it accepts
        self._server = (server, path)

        def client(conn):
            with conn, conn.makefile("rw") as f:
                self._clients[f] = conn
                for line in f:
                    done = threading.Event()

                    def reply(text, f=f, done=done):
                        try:
                            f.write(text + "\n\x00\n")
                            f.flush()
                        except OSError:
                            pass
                        done.set()
                    self.submit(line, reply)
                    done.wait(timeout=5)

        def accept():
            while True:
                try:
                    conn, _ = server.accept()
                except OSError:
                    return
                threading.Thread(target=client, args=(conn,), daemon=True).start()
        threading.Thread(target=accept, name="console-socket", daemon=True).start()

    def close(self, ended: str | None = None) -> None:
        """No more clients; those connected are told how the run ended (ended: None, nothing
        said, as when the run is killed) and their connections closed."""
        if self._server:
            server, path = self._server
            server.close()
            if os.path.exists(path):
                os.unlink(path)
        for f, conn in list(self._clients.items()):
            try:
                if ended is not None:
                    f.write(f"{ENDED}{ended}\n\x00\n")
                    f.flush()
                conn.shutdown(socket.SHUT_RDWR)  # the client reads the end of the connection
            except (OSError, ValueError):
                pass  # a client that went first


def _not_settable(comp, port) -> str | None:
    """Why a console may not set comp.port while the loop runs (None: it may)."""
    p = comp.ports[port]
    if p.causality == "input":
        return None
    if p.causality != "parameter":
        return f"is an {p.causality}" if p.causality[0] in "aeiou" else f"is a {p.causality}"
    elements = getattr(getattr(comp, "fmu", None), "elements", {})
    if port in elements and elements[port][0].variability == "tunable":
        return None
    return "is a fixed parameter"


class RunEnded(Exception):
    """The run the console was attached to has ended (args[0]: how, or None if it did not say)."""


class Client:
    """A connection to a running console: ask(line) returns its answer, or raises RunEnded if
    the run has ended; on_end(text) is called, in the client's reader thread, when the run
    says it ended."""

    def __init__(self, path, on_end=None):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.connect(str(path))
        # read through a file, written unbuffered: a line that could not be sent is not kept
        # to be sent again when the file is closed (at exit: an "Exception ignored" after it)
        self.file = self.sock.makefile("r")
        self.answers: queue.Queue = queue.Queue()
        self.ended = None
        self.on_end = on_end
        threading.Thread(target=self._read, name="console-client", daemon=True).start()

    def _read(self) -> None:
        out = []
        try:
            for text in self.file:
                if text.startswith(ENDED):
                    self.ended = text[1:].rstrip("\n")
                elif text == "\x00\n":  # the end of one answer
                    if self.ended is None:
                        self.answers.put("\n".join(out))
                    out = []
                else:
                    out.append(text.rstrip("\n"))
        except (OSError, ValueError):
            pass
        self.file.close()
        self.sock.close()
        self.answers.put(RunEnded(self.ended))  # the connection closed: the run has ended
        if self.ended is not None and self.on_end is not None:
            self.on_end(self.ended)

    def ask(self, line: str) -> str:
        try:
            self.sock.sendall((line.strip() + "\n").encode())
        except OSError:  # the run has gone (or its socket was closed on its end)
            raise RunEnded(self.ended) from None
        answer = self.answers.get()
        if isinstance(answer, RunEnded):
            self.answers.put(answer)  # for the next ask too
            raise answer
        return answer


def attach(path) -> int:
    """`hil console SOCKET`: a prompt with history and completion, against a running loop.
    When the run ends it says so, with how it ended, and exits 0; a command that finds the run
    gone is one sentence and exit 2."""
    try:
        import readline
    except ImportError:
        readline = None
    prompt = threading.Event()  # the main thread waits at the prompt (not for an answer)
    main = threading.main_thread().ident

    def on_end(text):  # the reader thread: wake the prompt up (a signal interrupts input())
        if prompt.is_set():
            signal.pthread_kill(main, signal.SIGUSR1)

    def interrupted(signum, frame):
        raise RunEnded(client.ended)
    signal.signal(signal.SIGUSR1, interrupted)
    try:
        client = Client(path, on_end)
    except OSError as e:
        print(f"hil console: cannot connect to {path} ({e.strerror}): is `hil run --console` running?",
              file=sys.stderr)
        return 2
    if readline is not None:
        _completion(readline, client)
    return _prompt(client, path, prompt)


def _completion(readline, client) -> None:
    """Tab completes the run's names; the history kept in ~/.hil_history."""
    history = os.path.expanduser("~/.hil_history")
    try:
        words = client.ask("names").split()
    except RunEnded:
        return
    readline.set_completer(lambda text, k: ([w for w in words if w.startswith(text)] + [None])[k])
    readline.parse_and_bind("tab: complete")
    try:
        readline.read_history_file(history)
    except OSError:
        pass
    import atexit
    atexit.register(readline.write_history_file, history)


def _prompt(client, path, prompt) -> int:
    while True:
        line = None
        try:
            if client.ended is not None:
                raise RunEnded(client.ended)
            prompt.set()
            line = input("hil> ")
            prompt.clear()
            if not line.strip():
                continue
            answer = client.ask(line)
        except (EOFError, KeyboardInterrupt):
            print()
            return 0
        except RunEnded as e:
            prompt.clear()
            if line is None and e.args[0] is not None:  # at the prompt: the run said it ended
                print(f"\nhil console: the run at {path} ended: {e.args[0]}", flush=True)
                return 0
            how = f" ({e.args[0]})" if e.args[0] else ""
            print(f"hil console: the run at {path} has ended{how}: {line.strip()!r} was not carried out",
                  file=sys.stderr)
            return 2
        print(answer)
        if line.strip() == "stop":
            return 0


def _own_number(command: int) -> int:
    """The command number of a console's move (a moveTo, or a hold) after `command`: a new number
    starts the Generator's move. The console's are negative, so that none is the number a
    scenario's next move writes (they count 1, 2, ...), nor the current one."""
    return min(command, 0) - 1
