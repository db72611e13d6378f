"""`cosim build` keeps each compiled FMU binary under a hash of its inputs: a block built again
with the same model.h, sources, compiler and flags compiles nothing and gets the same bytes a
compile gives; any change of an input compiles again."""
from __future__ import annotations

import os
import shutil
import time
import zipfile

import pytest

from cosim.cli import main
from cosim.fmi import build, platforms as pf


@pytest.fixture
def compiled(monkeypatch, tmp_path):
    """The blocks each build compiles, in a cache of the test's own."""
    monkeypatch.setenv("ROBOCOSIM_CACHE", str(tmp_path / "cache"))
    calls = []
    real = build._compile

    def counting(target, gen, blocks, *rest):
        calls.append(sorted(f"{b.name}_fmi{v}" for b, v in blocks))
        return real(target, gen, blocks, *rest)
    monkeypatch.setattr(build, "_compile", counting)
    return calls


def binary(fmu) -> bytes:
    with zipfile.ZipFile(fmu) as z:
        [name] = [n for n in z.namelist() if n.startswith("binaries/")]
        return z.read(name)


def test_a_block_built_again_compiles_nothing_and_gets_a_compile_s_bytes(compiled, tmp_path, monkeypatch):
    first = build.build([build.Request("PID", 1), build.Request("Joint", 1)], tmp_path / "a", (2,))
    assert compiled == [["Joint_fmi2", "PID_fmi2"]]
    again = build.build([build.Request("PID", 1)], tmp_path / "b", (2,))
    assert compiled == [["Joint_fmi2", "PID_fmi2"]]  # nothing compiled the second time
    assert binary(again[0]) == binary(first[0])
    monkeypatch.setenv("ROBOCOSIM_CACHE", str(tmp_path / "empty"))
    fresh = build.build([build.Request("PID", 1)], tmp_path / "c", (2,))
    assert compiled[-1] == ["PID_fmi2"] and binary(fresh[0]) == binary(first[0])


def test_any_change_of_an_input_compiles_again(compiled, tmp_path, monkeypatch):
    build.build([build.Request("PID", 1)], tmp_path / "a", (2,))
    build.build([build.Request("PID", 1, {"Kp": [3.0]})], tmp_path / "b", (2,))  # another model.h
    build.build([build.Request("PID", 2)], tmp_path / "c", (2,))
    build.build([build.Request("PID", 1)], tmp_path / "d", (3,))
    monkeypatch.setenv("CFLAGS", "-DROBOCOSIM_UNUSED=1")  # CMake takes it into every compile
    build._toolchain_identity.cache_clear()
    build.build([build.Request("PID", 1)], tmp_path / "e", (2,))
    build._toolchain_identity.cache_clear()
    components = tmp_path / "components"
    shutil.copytree(build.components_dir(), components)
    with open(components / "pid.c", "a") as f:
        f.write("/* an edit of the block's source */\n")
    monkeypatch.setattr(build, "components_dir", lambda: components)
    build.build([build.Request("PID", 1)], tmp_path / "f", (2,))
    assert compiled == [["PID_fmi2"]] * 3 + [["PID_fmi3"], ["PID_fmi2"], ["PID_fmi2"]]


def test_platforms_native_builds_this_machine_s_binary_alone(compiled, tmp_path, capsys):
    [native] = [p for p in pf.PLATFORMS.values() if p.native()]
    assert pf.parse("native") == [native] and pf.parse(f"native,{native.name}") == [native]
    assert main(["build", "--joints", "1", "--fmi", "2", "--platforms", "native", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().err == ""  # no "skipped" line: nothing else was asked for
    with zipfile.ZipFile(tmp_path / "PID_fmi2.fmu") as z:
        assert {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/")} == {native.fmi2}


def test_a_binary_no_build_used_for_30_days_is_dropped(compiled, tmp_path):
    build.build([build.Request("PID", 1)], tmp_path / "a", (2,))
    [entry] = (tmp_path / "cache" / "binaries").iterdir()
    month = time.time() - 31 * 86400
    os.utime(entry, (month, month))
    build.build([build.Request("PID", 1)], tmp_path / "b", (2,))  # found stale: compiled again
    assert compiled == [["PID_fmi2"]] * 2 and entry.stat().st_mtime > month
