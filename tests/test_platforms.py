"""FMUs that Windows and ARM tools can import: every Janus FMU carries linux64, win64 and
aarch64-linux binaries in the folders the standards name, and each is proved by running it:
our C loader, compiled for each platform, runs the same call sequence natively, under Wine and
under qemu-aarch64, and the outputs are the native ones to the last bit. The native loader is
itself checked against FMPy driving the same calls. The cross tests skip, saying which
package is missing, where the toolchains are not installed (`make test` installs them)."""
from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from cosim.fmi import build, crossrun, platforms as pf, validate
from cosim.robot import urdf as robot
from cosim.fmi.build import fmi_headers
from cosim.cli import main

from conftest import JANUS_URDF

BLOCKS = build.CONTROL_BLOCKS + build.ROBOT_BLOCKS
CROSS = ["win64", "aarch64-linux"]
#: the standards' folder names: FMI 2.0.4 2.3 (win64, linux64; "for any other platforms the
#: platform tuples defined in the FMI 3.0 Specification"), FMI 3.0 2.5.1.4.2 (the table of tuples)
FOLDERS = {2: {"linux64": "linux64", "win64": "win64", "aarch64-linux": "aarch64-linux"},
           3: {"linux64": "x86_64-linux", "win64": "x86_64-windows", "aarch64-linux": "aarch64-linux"}}
#: the ELF e_machine (System V ABI) and the PE machine (Microsoft's PE Format) of each platform
MACHINES = {"linux64": ("elf", 62), "aarch64-linux": ("elf", 183), "win64": ("pe", 0x8664)}


def need(name: str, run: bool = True) -> pf.Platform:
    """The platform, or a skip naming the package that is missing to build (and run) it."""
    p = pf.PLATFORMS[name]
    why = pf.missing_toolchain(p) or (run and pf.runner(p)[1])
    if why:
        pytest.skip(f"skipped: {name}: {why}")
    return p


@pytest.fixture(scope="module")
def cross(tmp_path_factory):
    """The Janus FMUs with a binary for every platform whose toolchain is installed."""
    targets, _ = pf.available(list(pf.PLATFORMS.values()))
    data = robot.load(JANUS_URDF)
    requests = [build.Request(b, data.n) for b in build.CONTROL_BLOCKS]
    requests += [build.Request(b, data.n, data.starts(b)) for b in build.ROBOT_BLOCKS]
    out = tmp_path_factory.mktemp("cross")
    paths = build.build(requests, out, (2, 3), targets=targets)
    return {p.name: p for p in paths}


def machine_of(data: bytes) -> tuple[str, int]:
    if data[:4] == b"\x7fELF":
        return "elf", int.from_bytes(data[18:20], "little")
    pe = int.from_bytes(data[0x3C:0x40], "little")
    return "pe", int.from_bytes(data[pe + 4:pe + 6], "little")


@pytest.mark.parametrize("name", pf.PLATFORMS)
def test_every_fmu_carries_the_binary_in_the_standards_folder(cross, name, fmi):
    p = need(name, run=False)
    assert len(cross) == 2 * len(BLOCKS)
    for block in BLOCKS:
        with zipfile.ZipFile(cross[f"{block}_fmi{fmi}.fmu"]) as z:
            entry = f"binaries/{FOLDERS[fmi][name]}/{block}{'.dll' if name == 'win64' else '.so'}"
            assert machine_of(z.read(entry)) == MACHINES[p.name], entry


def native_rows(fmu: Path, steps: int = 100):
    return crossrun.run(fmu, pf.PLATFORMS["linux64"], steps)


@pytest.fixture(scope="module")
def cross_rows(cross):
    """(outputs, rows) of every Janus FMU on a platform, run in one loader process for all of
    them (crossrun.run_many: Wine and qemu start once per platform, not once per FMU)."""
    runs = {}

    def rows(name: str, fmu: str):
        if name not in runs:
            names = sorted(cross)
            runs[name] = dict(zip(names, crossrun.run_many([cross[n] for n in names], need(name))))
        result = runs[name][fmu]
        if isinstance(result, Exception):
            raise result
        return result
    return rows


#: libm's functions that no two C libraries need to round alike (C99 Annex F.3 makes only sqrt
#: IEEE 754's exactly rounded operation): MinGW-w64's differ from glibc's by up to 57 ulps (sin),
#: 2 (tanh), 1 (cos, log, exp) on a few arguments in a hundred or a thousand; glibc's are the
#: same on aarch64
TRANSCENDENTAL = re.compile(r"(?<![\w>.])(sin|cos|tan|tanh|sinh|cosh|log|exp|pow|atan2?|asin|acos)\s*\(")


def calls_transcendental(block: str) -> bool:
    from cosim.fmus import codegen
    sources = codegen.load(block, 2).sources
    return any(TRANSCENDENTAL.search((build.components_dir() / s).read_text()) for s in sources)


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("name", CROSS)
def test_outputs_equal_the_native_ones_to_the_last_bit(cross, cross_rows, name, block, fmi):
    """The same sources and the same arithmetic (no fused multiply-adds anywhere, see
    fmus/CMakeLists.txt) give the same bits, except where a block calls a libm function that
    Windows' C library rounds otherwise: there within 1e-12 of each output's range."""
    need(name)
    fmu = cross[f"{block}_fmi{fmi}.fmu"]
    outputs, reference = native_rows(fmu)
    _, rows = cross_rows(name, fmu.name)
    assert len(rows) == len(reference) == 101
    assert_same_outputs(block, name, outputs, reference, rows)


def assert_same_outputs(block, name, outputs, reference, rows) -> None:
    """Bit for bit, or within 1e-12 of each output's range where Windows' libm rounds otherwise."""
    if name == "win64" and calls_transcendental(block):
        def values(rs):
            return np.array([[crossrun.from_bits(x) if len(x) == 16 else float(x) for x in r[1:]] for r in rs])
        a, b = values(reference), values(rows)
        scale = np.maximum(np.abs(a).max(axis=0), 1e-300)
        assert np.all(np.abs(a - b) <= 1e-12 * scale), (np.abs(a - b) / scale).max()
        return
    for k, (a, b) in enumerate(zip(reference, rows)):
        assert a == b, (f"{block} on {name} differs at read {k}: " +
                        ", ".join(f"{v.name} {crossrun.from_bits(x)} vs {crossrun.from_bits(y)}"
                                  for v, x, y in zip(outputs, a[1:], b[1:]) if x != y))


def test_the_libm_exemption_covers_only_the_blocks_that_call_it():
    assert [b for b in BLOCKS if calls_transcendental(b)] == ["Plant", "RobotModel", "ControllerPIDFF", "ControllerModel"]


def fmpy_rows(fmu: Path, steps: int) -> list[list[str]]:
    """FMPy's own bindings driving the call sequence that crossrun.table describes."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    md = fmpy.read_model_description(str(fmu))
    text, outputs = crossrun.table(md, steps)
    sets, later = {-1: []}, {}
    for line in text.splitlines()[1:]:
        f = line.split()
        if f[0] == "set":
            sets[-1].append((f[1], int(f[2]), f[3]))
        elif f[0] == "at":
            later.setdefault(int(f[1]), []).append((f[2], int(f[3]), f[4]))
    version = 2 if md.fmiVersion.startswith("2") else 3
    cls = FMU2Slave if version == 2 else FMU3Slave
    fmu_ = cls(guid=md.guid, unzipDirectory=extract(str(fmu)),
               modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fmpy")
    fmu_.instantiate()

    def apply(entries):
        for kind, vr, x in entries:
            if kind == "r":
                (fmu_.setReal if version == 2 else fmu_.setFloat64)([vr], [crossrun.from_bits(x)])
            elif kind == "i":
                value = int(x, 16) - (2 ** 64 if int(x, 16) >= 2 ** 63 else 0)
                (fmu_.setInteger if version == 2 else fmu_.setInt32)([vr], [value])
            else:
                fmu_.setBoolean([vr], [x == "1"])

    def read(k):
        row = [str(k)]
        for v in outputs:
            if v.type in ("Real", "Float64"):
                x = (fmu_.getReal if version == 2 else fmu_.getFloat64)([v.valueReference])[0]
                row.append(crossrun._bits(x))
            elif v.type in ("Integer", "Int32"):
                row.append(str((fmu_.getInteger if version == 2 else fmu_.getInt32)([v.valueReference])[0]))
            else:
                row.append(str(int(fmu_.getBoolean([v.valueReference])[0])))
        return row

    apply(sets[-1])
    h = float(md.defaultExperiment.stepSize)
    if version == 2:
        fmu_.setupExperiment(startTime=0.0)
    fmu_.enterInitializationMode()
    fmu_.exitInitializationMode()
    rows = [read(0)]
    for k in range(steps):
        apply(later.get(k, []))
        fmu_.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        rows.append(read(k + 1))
    fmu_.terminate()
    fmu_.freeInstance()
    return rows


@pytest.mark.parametrize("block", ["PID", "Generator", "Joint", "Plant", "ControllerPIDFF"])
def test_the_native_loader_reads_what_fmpy_reads(janus, block, fmi):
    """The loader is an importer of our own: FMPy, driving the same calls, is its reference."""
    _, rows = native_rows(janus.path(block, fmi), steps=40)
    assert rows == fmpy_rows(janus.path(block, fmi), steps=40)


def with_token(fmu: Path, out: Path) -> Path:
    """fmu with another instantiation token in its modelDescription.xml: the binary refuses it."""
    with zipfile.ZipFile(fmu) as z, zipfile.ZipFile(out, "w") as w:
        for info in z.infolist():
            data = z.read(info.filename)
            if info.filename == "modelDescription.xml":
                data = re.sub(rb'(guid|instantiationToken)="[^"]*"', rb'\1="{not-this-one}"', data)
            w.writestr(info, data)
    return out


def test_a_failure_in_a_batch_is_that_fmus_and_the_ones_after_it_run(janus, tmp_path):
    """Many FMUs in one loader process: one whose binary refuses its token (fmi2Instantiate
    returns NULL, FMI 2.0.4 2.1.5) fails with that call named, and the FMUs before and after
    it give the rows they give run alone; one without a binary for the platform says so."""
    p = pf.PLATFORMS["linux64"]
    pid, joint = janus.path("PID", 2), janus.path("Joint", 3)
    bad = with_token(janus.path("Plant", 2), tmp_path / "Plant_fmi2.fmu")
    empty = tmp_path / "none.fmu"
    with zipfile.ZipFile(pid) as z, zipfile.ZipFile(empty, "w") as w:
        w.writestr("modelDescription.xml", z.read("modelDescription.xml"))
    results = crossrun.run_many([pid, bad, empty, joint, pid], p, 20)
    assert results[0][1] == results[4][1] == crossrun.run(pid, p, 20)[1]
    assert results[3][1] == crossrun.run(joint, p, 20)[1]
    assert [v.name for v in results[3][0]] == [v.name for v in crossrun.run(joint, p, 20)[0]]
    assert isinstance(results[1], crossrun.RunError) and "fmi2Instantiate returned NULL" in str(results[1])
    assert isinstance(results[2], crossrun.RunError) and "no binaries/linux64/PID.so" in str(results[2])
    with pytest.raises(crossrun.RunError, match="fmi2Instantiate returned NULL"):
        crossrun.run(bad, p, 20)


def header_functions(version: int) -> set[str]:
    """The functions the standard's header declares (fmi2Functions.h / fmi3Functions.h)."""
    text = (fmi_headers() / f"fmi{version}Functions.h").read_text()
    return set(re.findall(rf"FMI{version}_Export\s+fmi{version}\w+TYPE\s+(fmi{version}\w+)\s*;", text))


@pytest.mark.parametrize("name", pf.PLATFORMS)
def test_only_the_standards_functions_leave_each_binary(cross, tmp_path, name, fmi):
    """Exports against the standard's header; the DLL's read by MinGW's objdump as well as by
    cosim.fmi.pe, and it imports nothing beyond Windows' own DLLs (no winpthreads, no libgcc)."""
    p = need(name, run=False)
    with zipfile.ZipFile(cross[f"Plant_fmi{fmi}.fmu"]) as z:
        binary = Path(z.extract(f"binaries/{p.folder(fmi)}/Plant{p.suffix}", tmp_path))
    if p.suffix == ".dll":
        dump = subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(binary)], capture_output=True,
                              text=True, check=True).stdout
        table = dump[dump.index("[Ordinal/Name Pointer] Table\n"):].split("\n", 1)[1]
        exported = set(re.findall(r"^\s*\[\s*\d+\] (\w+)$", table.split("\n\n")[0], re.M))
        imported = set(re.findall(r"DLL Name: (\S+)", dump))
        from cosim.fmi.pe import tables
        machine, names, dlls = tables(binary)
        assert (machine, set(names), set(dlls)) == ("x86_64", exported, imported)
        assert {d.lower() for d in imported} <= {"kernel32.dll", "msvcrt.dll"}, imported
    else:
        dump = subprocess.run(["readelf", "--dyn-syms", "-W", str(binary)], capture_output=True,
                              text=True, check=True).stdout
        exported = {r.split()[7] for r in dump.splitlines()
                    if len(r.split()) >= 8 and r.split()[6] != "UND" and r.split()[4] == "GLOBAL"}
    assert exported == header_functions(fmi)
    assert validate.check_binary(binary, p.machine or "x86_64") == []


def test_a_windows_dll_builds_from_the_fmus_sources_alone(cross, tmp_path):
    """As an importer with MinGW would (FMPy's build_platform_binary does the same on Linux):
    the files that buildDescription.xml lists, the standard's headers, no pthreads, no
    -static; the DLL needs only Windows' own DLLs and gives the linux64 binary's outputs."""
    p = need("win64")
    fmu = cross["Plant_fmi3.fmu"]
    src = tmp_path / "src"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(src, [n for n in z.namelist() if n.startswith(("sources/", "modelDescription"))])
    files = re.findall(r'<SourceFile name="([^"]+)"', (src / "sources" / "buildDescription.xml").read_text())
    dll = tmp_path / "Plant.dll"
    r = subprocess.run(["x86_64-w64-mingw32-gcc", *STRICT, "-O2", "-shared",
                        "-ffp-contract=off", "-I", str(src / "sources"), "-I", str(fmi_headers()),
                        *[str(src / "sources" / f) for f in files], "-o", str(dll)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    from cosim.fmi.pe import tables
    assert {d.lower() for d in tables(dll)[2]} <= {"kernel32.dll", "msvcrt.dll"}
    rebuilt = tmp_path / "Plant_fmi3.fmu"
    shutil.copy(fmu, rebuilt)
    with zipfile.ZipFile(rebuilt, "a") as z:  # the rebuilt DLL in a folder of its own name
        z.write(dll, "binaries/x86_64-windows-mingw/Plant.dll")
    mingw = pf.Platform(**{**p.__dict__, "fmi3": "x86_64-windows-mingw"})
    outputs, reference = native_rows(fmu, 50)
    assert_same_outputs("Plant", "win64", outputs, reference, crossrun.run(rebuilt, mingw, 50)[1])


#: ISO C99 and nothing more (no strdup, no M_PI, no function pointer through void *), and no
#: variable-length arrays, which MSVC does not have
STRICT = ["-std=c99", "-pedantic", "-Wvla", "-Wall", "-Wextra", "-Werror"]


@pytest.mark.parametrize("block", BLOCKS)
def test_the_sources_are_plain_c99_that_msvc_and_macos_compilers_take(janus, tmp_path, block, fmi):
    """What MSVC and Apple's clang need beyond Linux: checked here with gcc's strict ISO mode."""
    src = tmp_path / "src"
    with zipfile.ZipFile(janus.path(block, fmi)) as z:
        z.extractall(src, [n for n in z.namelist() if n.startswith("sources/")])
        listing = z.read("modelDescription.xml" if fmi == 2 else "sources/buildDescription.xml").decode()
    files = re.findall(r'<(?:File|SourceFile) name="([^"]+)"', listing)
    assert files
    r = subprocess.run(["cc", *STRICT, "-fsyntax-only", "-I", str(src / "sources"), "-I",
                        str(fmi_headers()), *[str(src / "sources" / f) for f in files]],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]


def test_validate_reports_each_platform_and_refuses_a_wrong_binary(cross, tmp_path, capsys):
    need("aarch64-linux")
    need("win64")
    fmu = cross["PID_fmi2.fmu"]
    assert main(["validate", str(fmu)]) == 0
    out = capsys.readouterr().out
    assert "aarch64-linux: ran 10 steps under qemu-aarch64" in out and "win64: ran 10 steps under wine" in out
    bad = tmp_path / "PID_fmi2.fmu"  # the x86-64 library where the aarch64 one belongs
    with zipfile.ZipFile(fmu) as z, zipfile.ZipFile(bad, "w") as w:
        for info in z.infolist():
            source = "binaries/linux64/PID.so" if info.filename == "binaries/aarch64-linux/PID.so" else info.filename
            w.writestr(info.filename, z.read(source))
    assert main(["validate", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "binaries/aarch64-linux/PID.so: built for Advanced Micro Devices X86-64, not aarch64" in out


def test_validate_refuses_a_dll_that_exports_more_or_needs_more_than_windows(tmp_path):
    """What the pthread mutexes did to a MinGW build: the DLL needed libwinpthread-1.dll."""
    need("win64", run=False)
    src = tmp_path / "bad.c"
    src.write_text("#include <pthread.h>\n"
                   "__declspec(dllexport) int fmi2Bar(void) { return (int)pthread_self(); }\n"
                   "__declspec(dllexport) int helper(void) { return 2; }\n")
    dll = tmp_path / "bad.dll"
    subprocess.run(["x86_64-w64-mingw32-gcc", "-shared", "-o", str(dll), str(src), "-lpthread"],
                   check=True, capture_output=True)
    problems = validate.check_binary(dll)
    assert "exports symbols other than fmi*: helper" in problems, problems
    assert "needs DLLs beyond Windows' own: libwinpthread-1.dll" in problems, problems


def test_build_says_which_platforms_it_skipped_and_refuses_unknown_ones(tmp_path, capsys, monkeypatch):
    assert main(["build", "--joints", "1", "--out", str(tmp_path), "--platforms", "linux64,win32"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown platform 'win32'" in err
    which = shutil.which
    monkeypatch.setattr(pf.shutil, "which", lambda n, *a, **k: None if "mingw" in n else which(n, *a, **k))
    assert main(["build", "--joints", "1", "--fmi", "2", "--out", str(tmp_path), "--platforms", "win64"]) == 2
    assert "cannot build for win64: x86_64-w64-mingw32-gcc not found (Debian: apt-get install " \
           "gcc-mingw-w64-x86-64)" in capsys.readouterr().err
    assert main(["build", "--joints", "1", "--fmi", "2", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "cosim build: skipped win64: x86_64-w64-mingw32-gcc not found" in err
    with zipfile.ZipFile(tmp_path / "PID_fmi2.fmu") as z:
        assert not [n for n in z.namelist() if n.startswith("binaries/win64/")]
