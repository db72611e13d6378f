"""OpenModelica's OMSimulator on an SSP, driven through its C API (ctypes), in a process of its
own: `python omsimulator.py LIB SSP SCENARIO|- STOP OUT.json`.

It imports the package as a user's script would (oms_importFile), leaves the system's own
master and step size alone, applies the scenario's moveTo commands between steps (the
generator's target, duration and command counter, set the way an operator sets inputs of a
running model) and writes the plant's joint positions at every communication point. In a
child process because OMSimulator changes the working directory and aborts (exit 134) on an SSD
it cannot place; the tests read the exit status and the `error:` lines it prints.
"""
import ctypes as C
import json
import sys
import tomllib


def api(lib: str):
    L = C.CDLL(lib)
    s, d = C.c_char_p, C.c_double
    for name, args in {"oms_importFile": [s, C.POINTER(C.c_char_p)], "oms_instantiate": [s],
                       "oms_initialize": [s], "oms_doStep": [s], "oms_getReal": [s, C.POINTER(d)],
                       "oms_setReal": [s, d], "oms_setInteger": [s, C.c_int], "oms_terminate": [s],
                       "oms_delete": [s], "oms_setStopTime": [s, d], "oms_getFixedStepSize": [s, C.POINTER(d)],
                       "oms_setResultFile": [s, s, C.c_int], "oms_setTempDirectory": [s]}.items():
        f = getattr(L, name)
        f.argtypes, f.restype = args, C.c_int
    return L


def call(f, *args):
    status = f(*args)
    if status not in (0, 1):  # oms_status_ok, oms_status_warning
        raise SystemExit(f"{f.__name__} returned status {status}")


def main(lib, ssp, scenario_file, stop, out, tmp):
    L = api(lib)
    call(L.oms_setTempDirectory, tmp.encode())
    model = C.c_char_p()
    call(L.oms_importFile, ssp.encode(), C.byref(model))
    root = model.value.decode()
    system_ = f"{root}.{system_name(ssp)}"
    h = C.c_double()
    call(L.oms_getFixedStepSize, system_.encode(), C.byref(h))
    call(L.oms_setResultFile, root.encode(), b"", 0)  # no result file: the values are read here
    call(L.oms_setStopTime, root.encode(), stop)
    call(L.oms_instantiate, root.encode())
    call(L.oms_initialize, root.encode())
    commands = tomllib.load(open(scenario_file, "rb"))["command"] if scenario_file != "-" else []
    q = [f"{system_}.plant.q[{i}]".encode() for i in (1, 2)]
    value = C.c_double()
    times, rows, counter = [], [], 0
    k = 0
    while k * h.value <= stop + 1e-9:
        t = k * h.value
        if k:  # one step of the system's master (stepUntil(k h) would land on its rounding)
            call(L.oms_doStep, root.encode())
        for cmd in commands:  # applied at the first sample at or after its time, as the Sampler does
            if cmd["time"] <= t + 1e-9 and not cmd.get("_done"):
                cmd["_done"] = True
                counter += 1
                for i, target in enumerate(cmd["moveTo"], start=1):
                    call(L.oms_setReal, f"{system_}.generator.target[{i}]".encode(), float(target))
                call(L.oms_setReal, f"{system_}.generator.duration".encode(), float(cmd["duration"]))
                call(L.oms_setInteger, f"{system_}.generator.command".encode(), counter)
        row = []
        for name in q:
            call(L.oms_getReal, name, C.byref(value))
            row.append(value.value)
        times.append(t)
        rows.append(row)
        k += 1
    call(L.oms_terminate, root.encode())
    call(L.oms_delete, root.encode())
    json.dump({"period": h.value, "time": times, "q": rows}, open(out, "w"))


def system_name(ssp: str) -> str:
    import zipfile
    from xml.etree import ElementTree as ET
    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    return next(e for e in root if e.tag.endswith("}System")).get("name")


if __name__ == "__main__":
    lib, ssp, scenario_file, stop, out, tmp = sys.argv[1:7]
    main(lib, ssp, scenario_file, float(stop), out, tmp)
