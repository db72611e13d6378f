"""FMUs written for the tests without robocosim's shell (tests/data/*.c with a hand-written
modelDescription): what a third party's FMU looks like to the master and to `cosim validate`.

    decay   FMI 2 co-simulation: Real, Enumeration and String variables; asks to terminate
            (fmi2Discard + fmi2Terminated) past t_end
    kinds   FMI 3 co-simulation: Float32, Int64, UInt8, String, Binary, Enumeration, a Float64
            array; asks to terminate (terminateSimulation) at t_end
    bounce  FMI 2 model exchange: a state event (the bounce) and a time event (the kick)
    probe   FMI 2 co-simulation that follows the standard's state machine, with defects to
            plant (-DSEGV_IN_WRONG_STATE, -DHANG_IN_DO_STEP, -DOK_ON_UNKNOWN_VR, -DLEAK)
"""
from __future__ import annotations

import re
import subprocess
import zipfile
from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
FMUS = {"decay": "Decay", "kinds": "Kinds", "bounce": "Bounce", "probe": "Probe"}


def build(tmp_path: Path, name: str, defines=(), description: str | None = None) -> Path:
    """tests/data/<name>.c as <tmp_path>/<Identifier>.fmu; defines (-D...) plant defects,
    description replaces the model description's text."""
    from cosim.fmi.build import fmi_headers, fmi_platform
    identifier = FMUS[name]
    md = description if description is not None else (DATA / f"{name}.xml").read_text()
    version = 3 if 'fmiVersion="3.0"' in md else 2
    tag = "-".join(re.sub(r"\W", "", d) for d in defines)
    folder = tmp_path / (f"{name}-{tag}" if tag else name)
    folder.mkdir(parents=True, exist_ok=True)
    so = folder / f"{identifier}.so"
    r = subprocess.run(["cc", "-shared", "-fPIC", "-O1", f"-I{fmi_headers()}", *defines, "-o", str(so),
                        str(DATA / f"{name}.c"), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    fmu = folder / f"{identifier}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", md)
        z.write(so, f"binaries/{fmi_platform(version)}/{identifier}.so")
    return fmu
