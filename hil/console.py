"""The console over a running loop (the paper's TaskBrowser): commands typed at `hil run
--console`, or from another terminal with `hil console DIR/console.sock`.

    moveTo 1.0 1.0 10       the generator's moveTo: a target per joint, then the duration (s)
    status                  per joint: position, voltage, the card's status; overruns
    enable | disable        the power stages: disable switches every card off, enable gives
                            them back to the controller
    brake N on|off          hold joint N with its brake, or give it back to the controller
    set pid1.Kp 40          any input or tunable parameter of any component
    stop                    the safe state, and the run ends
    names                   the components and ports (what completion offers)

A line is checked as it arrives and carried out by the Sampler at the start of the next sample
(cosim.master's inbox), so a command never lands in the middle of a cycle.
"""
from __future__ import annotations

import os
import queue
import socket
import sys
import threading

from cosim.component import ComponentError, convert
from cosim.master import Stopped

from .gateway import Gateway

COMMANDS = ["moveTo", "status", "enable", "disable", "brake", "set", "stop", "names", "help"]


class Console:
    def __init__(self, sampler, generator: str = "generator"):
        self.sampler = sampler
        self.components = sampler.components
        self.gateways = [c for c in self.components.values() if isinstance(c, Gateway)]
        self.generator = self.components.get(generator)
        self.inbox: queue.Queue = queue.Queue()
        self.moves = 0
        self._server = None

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
        if cmd in ("enable", "disable"):
            return lambda: self._override("enable", None, None if cmd == "enable" else False)
        if cmd == "brake":
            if len(args) != 2 or args[1] not in ("on", "off") or not args[0].isdigit():
                raise ValueError("brake N on|off")
            joint = int(args[0])
            return lambda: self._override("brake", joint, True if args[1] == "on" else None)
        if cmd == "set":
            if len(args) != 2 or "." not in args[0]:
                raise ValueError("set component.port value")
            name, _, port = args[0].partition(".")
            comp = self.components.get(name)
            if comp is None or port not in comp.ports:
                raise ValueError(f"no port {args[0]}")
            p = comp.ports[port]
            if p.causality not in ("input", "parameter"):
                raise ValueError(f"{args[0]} is an {p.causality}")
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
        if len(args) != len(targets) + 1:
            raise ValueError(f"moveTo takes {len(targets)} targets and a duration")
        values = [float(a) for a in args]
        if not values[-1] > 0:
            raise ValueError("the duration must be positive")
        write = gen.writer(targets + ["duration", "command"])
        read = gen.reader(["command"])

        def move():
            write(values + [int(read()[0]) + 1])  # a new command number starts the move
        return move

    def _override(self, what, joint, value):
        for g in self.gateways:
            for j in ([joint - 1] if joint else range(g.n)):
                if not 0 <= j < g.n:
                    raise ComponentError(f"{g.name} has no joint {joint}")
                if value is None:
                    g.override.pop((what, j), None)
                else:
                    g.override[(what, j)] = value

    def _status(self) -> str:
        lines = []
        for g in self.gateways:
            for j in range(g.n):
                r = g.status[j]
                card = "no reply yet" if r is None else \
                    f"card {'on' if r.actuator_on else 'off'}, brake {'on' if r.brake_on else 'off'}" + \
                    (", watchdog" if r.watchdog else "") + (", fault" if r.fault else "")
                lines.append(f"{g.name} joint {j + 1}: q {g.values[f'q[{j + 1}]']:+.4f} rad, "
                             f"voltage {g.values[f'voltage[{j + 1}]']:+.3f} V, {card}")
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

    def close(self) -> None:
        if self._server:
            server, path = self._server
            server.close()
            if os.path.exists(path):
                os.unlink(path)


class Client:
    """A connection to a running console: ask(line) returns its answer."""

    def __init__(self, path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.connect(str(path))
        self.file = self.sock.makefile("rw")

    def ask(self, line: str) -> str:
        self.file.write(line.strip() + "\n")
        self.file.flush()
        out = []
        for text in self.file:
            if text == "\x00\n":  # the end of one answer
                break
            out.append(text.rstrip("\n"))
        return "\n".join(out)


def attach(path) -> int:
    """`hil console SOCKET`: a prompt with history and completion, against a running loop."""
    try:
        import readline
    except ImportError:
        readline = None
    try:
        client = Client(path)
    except OSError as e:
        print(f"hil console: cannot connect to {path} ({e.strerror}): is `hil run --console` running?",
              file=sys.stderr)
        return 2
    history = os.path.expanduser("~/.hil_history")
    if readline is not None:
        words = client.ask("names").split()
        readline.set_completer(lambda text, k: ([w for w in words if w.startswith(text)] + [None])[k])
        readline.parse_and_bind("tab: complete")
        try:
            readline.read_history_file(history)
        except OSError:
            pass
        import atexit
        atexit.register(readline.write_history_file, history)
    while True:
        try:
            line = input("hil> ")
        except (EOFError, KeyboardInterrupt):
            print()
            return 0
        if not line.strip():
            continue
        answer = client.ask(line)
        print(answer)
        if line.strip() == "stop" or not answer:
            return 0
