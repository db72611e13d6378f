"""The monolithic baseline: a system's blocks compiled into one C program that calls the
component code directly (block_outputs / block_step), in the master's port order, with the
values copied through pointers: the loop of Santini and Lages (2008) that the paper compares
its architecture with, built from the same sources the FMUs carry (sources/ in each .fmu).

    python benchmarks/monolithic.py SYSTEM.toml --samples N   (prints microseconds per sample)
"""
from __future__ import annotations

import subprocess
import tempfile
import zipfile
from pathlib import Path

from cosim.fmi import build
from cosim.core import master
from cosim.files import system
from cosim.cli.common import Parser

GLUE = """/* glue for one block: an instance with its start values, and pointers to its variables */
#define MODEL_VARIABLE_TABLE
#include <stdlib.h>
#include <string.h>
#include "instance.h"

static void quiet(const Block *b, BlockStatus s, const char *m) { (void)b, (void)s, (void)m; }

Block *{B}_new(void) {
    Block *b = calloc(1, sizeof *b);
    b->r = calloc(NUM_REALS + 1, sizeof(double));
    b->i = calloc(NUM_INTEGERS + 1, sizeof(int32_t));
    b->b = calloc(NUM_BOOLEANS + 1, sizeof(int));
    memcpy(b->r, START_REAL, sizeof START_REAL);
    memcpy(b->i, START_INTEGER, sizeof START_INTEGER);
    memcpy(b->b, START_BOOLEAN, sizeof START_BOOLEAN);
    b->log = quiet;
    return b;
}

void *{B}_ptr(Block *b, unsigned vr) {
    const VariableInfo *v = &VARIABLES[vr];
    return v->type == TYPE_REAL ? (void *)&b->r[v->offset]
         : v->type == TYPE_INTEGER ? (void *)&b->i[v->offset] : (void *)&b->b[v->offset];
}
"""


CTYPE = {"Real": "double", "Float64": "double", "Integer": "int32_t", "Int32": "int32_t", "Boolean": "int"}


def generate(spec, folder: Path) -> Path:
    """Write the C program and its CMakeLists.txt for spec into folder."""
    comps = system.instantiate(spec)
    sampler = master.Sampler(comps, spec.connections, spec.period, native=False)
    blocks, kinds = _unpack_sources(spec, folder)
    for comp in comps.values():
        comp.terminate()
    (folder / "main.c").write_text("\n".join(_main(spec, sampler, blocks, kinds)) + "\n")
    (folder / "CMakeLists.txt").write_text("\n".join(_cmake(folder, blocks)) + "\n")
    return folder


def _unpack_sources(spec, folder: Path) -> tuple[dict, dict]:
    """Each block's sources (sources/ of its FMU) and glue in folder/<model name>, once per
    model; the model name of each component, and its variables' (value reference, type)."""
    import fmpy
    blocks, kinds = {}, {}
    for name, c in spec.components.items():
        md = fmpy.read_model_description(str(c.fmu))
        blocks[name] = md.modelName
        kinds[name] = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
        src = folder / md.modelName
        if not src.exists():
            src.mkdir(parents=True)
            with zipfile.ZipFile(c.fmu) as z:
                for n in z.namelist():
                    if n.startswith("sources/") and not n.endswith("/"):
                        (src / Path(n).name).write_bytes(z.read(n))
            (src / "glue.c").write_text(GLUE.replace("{B}", md.modelName))
    return blocks, kinds


def _instances(spec, blocks: dict, kinds: dict) -> list[str]:
    """main's lines that create each block with the system file's parameters and initialize it."""
    lines = []
    for name in spec.components:
        b = blocks[name]
        lines.append(f"    Block *{name} = {b}_new();")
        for key, value in spec.components[name].parameters.items():
            vr, t = kinds[name][key]
            lines.append(f"    *({CTYPE[t]} *){b}_ptr({name}, {vr}) = {float(value) if t in ('Real', 'Float64') else int(value)};")
        lines.append(f"    if ({b}_init({name}) != BLOCK_OK) {{ fprintf(stderr, \"{name}: init failed\\n\"); return 1; }}")
    return lines


def _copies(sampler, blocks: dict, kinds: dict) -> tuple[list[str], list[str]]:
    """In the Sampler's plan order, for each connection: the pointers main declares (its
    source's and its destination's variable), and the copy the loop makes; the outputs of
    a block are computed where the plan reads them."""
    pointers, copies = [], []
    for kind, comp, ports, slots in sampler.plan:
        if kind == "read":
            copies.append(f"        {blocks[comp]}_outputs({comp});")
        else:
            for port, slot in zip(ports, slots):
                conn = next(c for c in sampler.connections if c.target == comp and c.input == port)
                svr, t = kinds[conn.source][conn.output]
                dvr, _ = kinds[comp][port]
                var = f"p{len(copies)}"
                pointers.append(f"    {CTYPE[t]} *{var}s = {blocks[conn.source]}_ptr({conn.source}, {svr}), "
                                f"*{var}d = {blocks[comp]}_ptr({comp}, {dvr});")
                copies.append(f"        *{var}d = *{var}s;")
    return pointers, copies


def _main(spec, sampler, blocks: dict, kinds: dict) -> list[str]:
    """The lines of main.c: the blocks' functions, then main, which runs `skip` samples, then
    times the next `samples` (argv: samples, clock, skip)."""
    lines = ["#include <stdint.h>", "#include <stdio.h>", "#include <stdlib.h>", "#include <string.h>", "#include <time.h>",
             '#include "block.h"', ""]
    for b in sorted(set(blocks.values())):
        lines += [f"Block *{b}_new(void);", f"void *{b}_ptr(Block *b, unsigned vr);",
                  f"BlockStatus {b}_init(Block *b);", f"BlockStatus {b}_outputs(Block *b);",
                  f"BlockStatus {b}_step(Block *b, double h);"]
    lines += ["", "int main(int argc, char **argv) {",
              "    const long samples = argc > 1 ? atol(argv[1]) : 1000;",
              "    /* `cpu`: this thread's CPU time, which leaves out what the host gave others */",
              "    const clockid_t clock = argc > 2 && !strcmp(argv[2], \"cpu\") ? CLOCK_THREAD_CPUTIME_ID : CLOCK_MONOTONIC;",
              "    const long skip = argc > 3 ? atol(argv[3]) : 0;",
              f"    const double h = {spec.period!r};"]
    lines += _instances(spec, blocks, kinds)
    pointers, copies = _copies(sampler, blocks, kinds)
    lines += pointers
    lines += ["    struct timespec t0, t1;",
              "    for (long k = 0; k < skip + samples; k++) {",
              "        if (k == skip) clock_gettime(clock, &t0);"]
    lines += copies
    for name in spec.components:  # as the FMU shell does before doStep: outputs of the latest inputs
        lines.append(f"        {blocks[name]}_outputs({name});")
        lines.append(f"        if ({blocks[name]}_step({name}, h) != BLOCK_OK) return 2;")
        lines.append(f"        {name}->time += h;")
    lines += ["    }", "    clock_gettime(clock, &t1);",
              "    const double us = ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / 1e3;",
              "    printf(\"%.3f\\n\", us / samples);",
              "    return 0;", "}"]
    return lines


def _cmake(folder: Path, blocks: dict) -> list[str]:
    """The lines of CMakeLists.txt: one object library per block, its block_* functions
    renamed <Block>_*, and the robot dynamics shared by Plant and RobotModel once."""
    cmake = ["cmake_minimum_required(VERSION 3.16)", "project(monolithic C)",
             "set(CMAKE_BUILD_TYPE Release)", f'set(FMI_HEADERS "{build.fmi_headers()}")',
             "add_executable(monolithic main.c)"]
    needs_dynamics = False
    for b in sorted(set(blocks.values())):
        srcs = [p.name for p in (folder / b).iterdir()
                if p.suffix == ".c" and p.name not in ("instance.c", "fmi2.c", "fmi3.c", "robot_dynamics.c")]
        if (folder / b / "robot_dynamics.c").exists():
            needs_dynamics = b
        renames = " ".join(f"block_{f}={b}_{f}" for f in ("init", "free", "outputs", "derivatives", "step", "event"))
        cmake += [f"add_library({b}_obj OBJECT {' '.join(f'{b}/{s}' for s in srcs)})",
                  f"target_include_directories({b}_obj PRIVATE {b} ${{FMI_HEADERS}})",
                  f"target_compile_definitions({b}_obj PRIVATE {renames})",
                  f"target_link_libraries(monolithic PRIVATE {b}_obj)"]
    if needs_dynamics:
        cmake += [f"add_library(dynamics_obj OBJECT {needs_dynamics}/robot_dynamics.c)",
                  f"target_include_directories(dynamics_obj PRIVATE {needs_dynamics})",
                  "target_link_libraries(monolithic PRIVATE dynamics_obj)"]
    cmake += ["target_include_directories(monolithic PRIVATE " + next(iter(sorted(set(blocks.values())))) + ")",
              "target_link_libraries(monolithic PRIVATE m)"]
    return cmake


def compile_program(spec, folder: Path) -> Path:
    generate(spec, folder)
    subprocess.run(["cmake", "-S", str(folder), "-B", str(folder / "build")], check=True,
                   capture_output=True)
    r = subprocess.run(["cmake", "--build", str(folder / "build"), "-j", "2"], capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(r.stdout[-3000:] + r.stderr[-3000:])
    return folder / "build" / "monolithic"


def time_per_sample(program: Path, samples: int, clock: str = "wall", skip: int = 0) -> float:
    """Microseconds per sample of the program's loop over samples skip .. skip + samples - 1, on
    the wall clock or (clock="cpu") in the loop's CPU time (the work per sample varies over a run:
    a like-for-like comparison times the same stretch)."""
    return float(subprocess.run([str(program), str(samples), clock, str(skip)], capture_output=True,
                                text=True, check=True).stdout)


def main():
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("system")
    p.add_argument("--fmus")
    p.add_argument("--samples", type=int, default=2000)
    args = p.parse_args()
    spec = system.load(args.system, args.fmus)
    with tempfile.TemporaryDirectory() as tmp:
        program = compile_program(spec, Path(tmp))
        print(f"{time_per_sample(program, args.samples):.1f} us per sample")


if __name__ == "__main__":
    main()
