"""`python tests/sweep_signal_in_lock.py ARGS...`: `cosim ARGS` in which SIGTERM's handler (the
one in place then) runs once, as a signal's would, at the worst moment for dask.distributed: the
main thread inside distributed's code (a client call), a threading.Condition's lock just taken
(its __enter__ returning, its `with` block not entered yet), after the sweep's first row. A
handler that raises there leaves that lock held: the event loop's thread, which takes it too
(an Event set, as_completed told of a result), waits for it for ever. The moment is made with a
trace function of the main thread (sys.settrace), not waited for; its stack goes to stderr as
one line starting "injected:" only when $SWEEP_INJECT_SAY is set (a test reads stderr whole)."""
import os
import signal
import sys
import threading


def _inside_distributed(frame) -> bool:
    while frame is not None:
        if f"{os.sep}distributed{os.sep}" in frame.f_code.co_filename:
            return True
        frame = frame.f_back
    return False


def arm() -> None:
    from cosim.studies import sweep
    state = {"rows": 0, "fired": False}
    write = sweep.SweepFile.write

    def counted(self, row):
        write(self, row)
        state["rows"] += 1
    sweep.SweepFile.write = counted
    enter = threading.Condition.__enter__.__code__

    def at_return(frame, event, arg):
        if event == "return" and not state["fired"] and state["rows"] and _inside_distributed(frame.f_back):
            state["fired"] = True
            if os.environ.get("SWEEP_INJECT_SAY"):
                print("injected:", frame.f_back.f_code.co_qualname, file=sys.stderr, flush=True)
            handler = signal.getsignal(signal.SIGTERM)
            if callable(handler):
                handler(signal.SIGTERM, frame)
        return at_return

    sys.settrace(lambda frame, event, arg: at_return if frame.f_code is enter else None)


if __name__ == "__main__":
    arm()
    from cosim.cli import main
    sys.exit(main(sys.argv[1:]))
