"""One declaration per block (fmus/blocks/<Block>.toml) -> modelDescription.xml for FMI 2.0
and FMI 3.0, the C variable table (model.h) and FMI 3's buildDescription.xml.

Everything an importer sees (names, value references, causality, start values, units,
dependencies, the GUID / instantiationToken) is derived here from one declaration, so the XML
and the compiled code cannot drift apart: the token is a hash of the declaration as expanded
for this build and is compiled into the binary, which refuses any other.
"""
from __future__ import annotations

import hashlib
import re
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

BLOCKS_DIR = Path(__file__).resolve().parent / "blocks"

TYPES = {"Real": ("Real", "Float64", "r"), "Integer": ("Integer", "Int32", "i"),
         "Boolean": ("Boolean", "Boolean", "b")}
CAUSALITIES = {"parameter", "calculatedParameter", "input", "output", "local"}

# SI base-unit exponents of the units the blocks use (FMI's BaseUnit element).
BASE_UNITS = {
    "s": {"s": 1}, "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2}, "m": {"m": 1}, "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "A": {"A": 1}, "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "H": {"kg": 1, "m": 2, "s": -2, "A": -2}, "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/A": {"kg": 1, "m": 2, "s": -2, "A": -1}, "V.s/rad": {"kg": 1, "m": 2, "s": -2, "A": -1, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1}, "V/rad": {"kg": 1, "m": 2, "s": -3, "A": -1, "rad": -1},
    "A/s": {"A": 1, "s": -1},
}


class SpecError(ValueError):
    """A block declaration that cannot be turned into an FMU."""


@dataclass
class Variable:
    """One scalar variable of the FMU (a vector port is expanded into its elements)."""
    name: str          # as the importer sees it, e.g. "voltage[2]"
    base: str          # the declared name, e.g. "voltage"
    element: int       # 1-based element of the vector, 0 for a scalar
    type: str          # Real | Integer | Boolean
    causality: str
    variability: str
    initial: str | None
    start: float | int | bool | None
    unit: str | None
    description: str
    offset: int        # index into the block's array of its type
    vr: int = 0
    depends: list[str] = field(default_factory=list)  # names of scalar variables
    derivative_of: str | None = None                  # name of the state


@dataclass
class Block:
    name: str
    description: str
    sources: list[str]
    continuous: bool   # has continuous states: Model Exchange too, variable step size
    step: float
    n: int
    variables: list[Variable]
    token: str = ""
    bodies: int = 0    # NB: the rigid bodies of _robot.toml (N, plus a robot's mimic joints)

    def variable(self, name: str) -> Variable:
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(name)

    def count(self, type_: str) -> int:
        return sum(1 for v in self.variables if v.type == type_)

    @property
    def states(self) -> list[Variable]:
        return [self.variable(v.derivative_of) for v in self.variables if v.derivative_of]

    @property
    def derivatives(self) -> list[Variable]:
        return [v for v in self.variables if v.derivative_of]


def _arithmetic(expr, names: dict, where: str) -> int:
    """An integer expression of digits, + - * and the given names (N, i), e.g. "2*N", "i-N"."""
    if isinstance(expr, int):
        return expr
    if not re.fullmatch(r"[0-9+\-* %s]+" % "".join(names), str(expr)):
        raise SpecError(f"{where}: {expr!r} may hold integers, + - * and {', '.join(names)} only")
    return int(eval(str(expr), {"__builtins__": {}}, names))  # nothing else can get through


def _element_name(base: str, k: int | None) -> str:
    if k is None:
        return base
    m = re.fullmatch(r"der\((\w+)\)", base)
    return f"der({m.group(1)}[{k}])" if m else f"{base}[{k}]"


def _c_name(base: str) -> str:
    m = re.fullmatch(r"der\((\w+)\)", base)
    return "der_" + m.group(1) if m else base


def load(name: str, n: int, starts: dict | None = None, blocks_dir: Path = BLOCKS_DIR) -> Block:
    """Expand the declaration of block `name` for n joints; `starts` overrides start values
    (a scalar or one value per element), e.g. the robot data of the Plant. NB, the number of
    rigid bodies, is the length of starts' `parent` (N without one)."""
    path = Path(blocks_dir) / f"{name}.toml"
    try:
        spec = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise SpecError(f"{path}: {e}") from None
    starts = dict(starts or {})
    continuous = spec.get("interface", "discrete") == "continuous"
    nb = len(starts["parent"]) if isinstance(starts.get("parent"), list) else n
    block = Block(spec["name"], spec.get("description", ""), list(spec.get("sources", [])),
                  continuous, float(spec.get("step", 0.01)), n, [], bodies=nb)
    offsets = {"Real": 0, "Integer": 0, "Boolean": 0}
    declared = {}
    for d in _declarations(spec, path, Path(blocks_dir)):
        declared[d["name"]] = (_expand(block, name, d, starts, offsets), d)
    if starts:
        raise SpecError(f"{name}: no such parameters {sorted(starts)}")
    _link(block, name, declared)
    for vr, v in enumerate(block.variables, start=1):
        v.vr = vr
    block.token = "{%s}" % uuid.UUID(hashlib.sha256(_fingerprint(block).encode()).hexdigest()[:32])
    return block


def _declarations(spec: dict, path: Path, blocks_dir: Path) -> list[dict]:
    """The block's variable declarations: those of its included files (declarations shared by
    blocks, _robot.toml) first, then its own."""
    variables = []
    for fragment in spec.get("include", []):
        try:
            variables += tomllib.loads((blocks_dir / fragment).read_text()).get("variable", [])
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise SpecError(f"{path}: include {fragment}: {e}") from None
    return variables + spec.get("variable", [])


def _variability(d: dict, causality: str, type_: str, continuous: bool) -> str:
    if causality in ("parameter", "calculatedParameter"):
        return d.get("variability", "fixed")
    if type_ == "Real" and continuous and d.get("variability") != "discrete":
        return "continuous"
    return "discrete"


def _initial(d: dict, causality: str) -> str | None:
    """The declared initial attribute, else FMI's default for the causality."""
    initial = d.get("initial")
    if initial is None:
        initial = {"parameter": "exact", "calculatedParameter": "calculated",
                   "output": "calculated", "local": "exact" if "start" in d else "calculated",
                   "input": None}[causality]
    return initial


def _element_starts(where: str, start, type_: str, initial, causality: str, count: int) -> list:
    """One start value per element: a scalar for all, a list one each (or a pattern repeated
    per joint, e.g. an axis), the type's zero where FMI needs a start and none is declared."""
    if start is None and initial in ("exact", "approx") or causality == "input" and start is None:
        start = {"Real": 0.0, "Integer": 0, "Boolean": False}[type_]
    if not isinstance(start, list):
        return [start] * count
    if len(start) < count and len(start) and count % len(start) == 0:
        start = start * (count // len(start))
    if len(start) != count:
        raise SpecError(f"{where}: {len(start)} start values for {count} elements")
    return start


def _expand(block: Block, name: str, d: dict, starts: dict, offsets: dict) -> int | None:
    """Append the scalar variables of declaration d to the block (popping its start values
    from `starts`, advancing `offsets`); its size, None for a scalar."""
    base, type_, caus = d["name"], d.get("type", "Real"), d["causality"]
    if type_ not in TYPES:
        raise SpecError(f"{name}.{base}: unknown type {type_}")
    if caus not in CAUSALITIES:
        raise SpecError(f"{name}.{base}: unknown causality {caus}")
    size = None if d.get("size") is None else _arithmetic(
        d["size"], {"N": block.n, "NB": block.bodies}, f"{name}.{base} size")
    variability = _variability(d, caus, type_, block.continuous)
    initial = _initial(d, caus)
    elements = [None] if size is None else list(range(1, size + 1))
    start = _element_starts(f"{name}.{base}", starts.pop(base, d.get("start")), type_, initial, caus,
                            len(elements))
    for k, s in zip(elements, start):
        if initial == "calculated":
            s = None
        elif s is not None:
            s = {"Real": float, "Integer": int, "Boolean": bool}[type_](s)
        block.variables.append(Variable(
            _element_name(base, k), base, k or 0, type_, caus, variability,
            initial if caus != "input" else None, s, d.get("unit"),
            d.get("description", ""), offsets[type_]))
        offsets[type_] += 1
    return size


def _link(block: Block, name: str, declared: dict) -> None:
    """Each variable's dependencies and, for a derivative, its state (of the same shape)."""
    for v in block.variables:
        size, d = declared[v.base]
        for dep in d.get("depends", []):
            v.depends += _dependencies(block, declared, v, dep)
        if "derivative" in d:
            state = d["derivative"]
            if state not in declared or declared[state][0] != size:
                raise SpecError(f"{name}.{v.base}: derivative of {state!r}, which has another shape")
            v.derivative_of = _element_name(state, v.element or None)


def _dependencies(block, declared, v, dep) -> list[str]:
    """'x' means every element of x; 'x[i]', 'x[i-N]' the element of x with that index,
    where i is the element of v (dropped if out of range)."""
    m = re.fullmatch(r"(\w+)(?:\[(.+)\])?", dep)
    if not m or m.group(1) not in declared:
        raise SpecError(f"{block.name}.{v.base}: depends on unknown variable {dep!r}")
    base, index = m.groups()
    size = declared[base][0]
    if index is None:
        return [_element_name(base, k) for k in ([None] if size is None else range(1, size + 1))]
    k = _arithmetic(index, {"i": v.element, "N": block.n}, f"{block.name}.{v.base} index")
    return [_element_name(base, k)] if size and 1 <= k <= size else []


def _fingerprint(block: Block) -> str:
    return repr((block.name, block.n, block.continuous, block.step,
                 [(v.name, v.type, v.causality, v.variability, v.initial, v.start, v.unit, v.depends,
                   v.derivative_of) for v in block.variables]))


# ---------------------------------------------------------------- modelDescription.xml

def _fmt(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _units(block: Block) -> list[str]:
    units = sorted({v.unit for v in block.variables if v.unit} | {"s"})  # s: time
    if not units:
        return []
    lines = ["  <UnitDefinitions>"]
    for u in units:
        base = BASE_UNITS.get(u)
        if base:
            attrs = " ".join(f'{k}="{e}"' for k, e in base.items())
            lines.append(f'    <Unit name={quoteattr(u)}><BaseUnit {attrs}/></Unit>')
        else:
            lines.append(f'    <Unit name={quoteattr(u)}/>')
    lines.append("  </UnitDefinitions>")
    return lines


LOG_CATEGORIES = [("logEvents", "Events, initialization and resources"),
                  ("logStatusWarning", "Messages with status warning"),
                  ("logStatusError", "Messages with status error"),
                  ("logCalls", "Every FMI call")]


def initial_dependencies(block: Block, v: Variable) -> list[Variable]:
    """The knowns an InitialUnknown depends on (FMI 2 section 2.2.8, FMI 3 section 2.4.8: the
    inputs, the parameters and the continuous states with initial exact): its inputs exactly as
    at run time (`depends`, followed through variables that are not knowns), every input for a
    derivative (the state equations), and every parameter, conservatively: a parameter closes
    no loop between blocks, an undeclared dependency would mean "on every input"."""
    states = {d.derivative_of for d in block.derivatives}

    def known(u: Variable) -> bool:
        return (u.causality == "input" or (u.causality == "parameter" and u.initial in (None, "exact"))
                or (u.name in states and u.initial == "exact"))
    found, seen = set(), {v.name}

    def follow(u: Variable) -> None:
        for name in u.depends:
            if name in seen:
                continue
            seen.add(name)
            d = block.variable(name)
            if known(d):
                found.add(name)
            else:
                follow(d)
    follow(v)
    if v.derivative_of:
        found |= {u.name for u in block.variables if u.causality == "input"}
    found |= {u.name for u in block.variables if u.causality == "parameter" and known(u)}
    return [u for u in block.variables if u.name in found]


def _interfaces(block: Block, fmi: int, sources: list[str]) -> list[str]:
    """The root element and the interfaces: co-simulation, and model exchange for a block
    with continuous states (FMI 2 lists the sources in each, FMI 3 in buildDescription.xml)."""
    mid = block.name
    desc = quoteattr(block.description)
    variable_step = "true" if block.continuous else "false"
    out = []
    if fmi == 2:
        out.append(f'<fmiModelDescription fmiVersion="2.0" modelName="{mid}" guid="{block.token}" '
                   f'description={desc} generationTool="robocosim" '
                   f'variableNamingConvention="structured" numberOfEventIndicators="0">')
        files = "".join(f'<File name="{s}"/>' for s in sources if s.endswith((".c", ".cpp")))
        if block.continuous:
            out.append(f'  <ModelExchange modelIdentifier="{mid}" canNotUseMemoryManagementFunctions="true">'
                       f'<SourceFiles>{files}</SourceFiles></ModelExchange>')
        out.append(f'  <CoSimulation modelIdentifier="{mid}" canHandleVariableCommunicationStepSize='
                   f'"{variable_step}" canNotUseMemoryManagementFunctions="true">'
                   f'<SourceFiles>{files}</SourceFiles></CoSimulation>')
    else:
        out.append(f'<fmiModelDescription fmiVersion="3.0" modelName="{mid}" instantiationToken='
                   f'"{block.token}" description={desc} generationTool="robocosim" '
                   f'variableNamingConvention="structured">')
        if block.continuous:
            out.append(f'  <ModelExchange modelIdentifier="{mid}" providesDirectionalDerivatives="false"/>')
        out.append(f'  <CoSimulation modelIdentifier="{mid}" canHandleVariableCommunicationStepSize='
                   f'"{variable_step}" providesIntermediateUpdate="false" hasEventMode="false"/>')
    return out


def _model_variables(block: Block, fmi: int, index: dict[str, int]) -> list[str]:
    """The ModelVariables element: time (value reference 0), then every scalar variable."""
    out = ["  <ModelVariables>"]
    if fmi == 2:
        out.append('    <ScalarVariable name="time" valueReference="0" causality="independent" '
                   'variability="continuous" description="Simulation time"><Real unit="s"/></ScalarVariable>')
    else:
        out.append('    <Float64 name="time" valueReference="0" causality="independent" '
                   'variability="continuous" description="Simulation time" unit="s"/>')
    for v in block.variables:
        attrs = (f'name={quoteattr(v.name)} valueReference="{v.vr}" causality="{v.causality}" '
                 f'variability="{v.variability}"')
        if v.initial:
            attrs += f' initial="{v.initial}"'
        if v.description:
            attrs += f" description={quoteattr(v.description)}"
        type_attrs = ""
        if v.start is not None:
            type_attrs += f' start="{_fmt(v.start)}"'
        if v.unit:
            type_attrs += f' unit={quoteattr(v.unit)}'
        if v.derivative_of:
            state = block.variable(v.derivative_of)
            type_attrs += f' derivative="{index[state.name] if fmi == 2 else state.vr}"'
        if fmi == 2:
            out.append(f"    <ScalarVariable {attrs}><{v.type}{type_attrs}/></ScalarVariable>")
        else:
            out.append(f"    <{TYPES[v.type][1]} {attrs}{type_attrs}/>")
    out.append("  </ModelVariables>")
    return out


def _initial_unknowns(block: Block, index: dict[str, int]) -> list[Variable]:
    """The outputs and states computed at initialization, the calculated parameters, and the
    derivatives, in the order of ModelVariables."""
    outputs = [v for v in block.variables if v.causality == "output"]
    initial_unknowns = [v for v in outputs if v.initial in ("approx", "calculated")]
    initial_unknowns += [v for v in block.variables if v.causality == "calculatedParameter"]
    for d in block.derivatives:
        for v in (block.variable(d.derivative_of), d):
            if v.initial in ("approx", "calculated") and v not in initial_unknowns:
                initial_unknowns.append(v)
    initial_unknowns.sort(key=lambda v: index[v.name])
    return initial_unknowns


def _model_structure(block: Block, fmi: int, index: dict[str, int]) -> list[str]:
    """The ModelStructure element: outputs, derivatives and initial unknowns, each with what
    it depends on."""
    def ref(name):  # FMI 2 refers to variables by index, FMI 3 by value reference
        return str(index[name]) if fmi == 2 else str(block.variable(name).vr)

    def deps(v):
        return " ".join(ref(d) for d in v.depends)

    def initial_deps(v):
        return " ".join(ref(d.name) for d in initial_dependencies(block, v))

    outputs = [v for v in block.variables if v.causality == "output"]
    initial_unknowns = _initial_unknowns(block, index)
    out = ["  <ModelStructure>"]
    if fmi == 2:
        if outputs:
            out.append("    <Outputs>")
            out += [f'      <Unknown index="{ref(v.name)}" dependencies="{deps(v)}"/>' for v in outputs]
            out.append("    </Outputs>")
        if block.derivatives:
            out.append("    <Derivatives>")
            out += [f'      <Unknown index="{ref(v.name)}"/>' for v in block.derivatives]
            out.append("    </Derivatives>")
        if initial_unknowns:
            out.append("    <InitialUnknowns>")
            out += [f'      <Unknown index="{ref(v.name)}" dependencies="{initial_deps(v)}"/>'
                    for v in initial_unknowns]
            out.append("    </InitialUnknowns>")
    else:
        out += [f'    <Output valueReference="{v.vr}" dependencies="{deps(v)}"/>' for v in outputs]
        out += [f'    <ContinuousStateDerivative valueReference="{v.vr}"/>' for v in block.derivatives]
        out += [f'    <InitialUnknown valueReference="{v.vr}" dependencies="{initial_deps(v)}"/>'
                for v in initial_unknowns]
    out.append("  </ModelStructure>")
    return out


def model_description(block: Block, fmi: int, sources: list[str]) -> str:
    """The modelDescription.xml text for FMI version `fmi` (2 or 3)."""
    out = ['<?xml version="1.0" encoding="UTF-8"?>']
    out += _interfaces(block, fmi, sources)
    out += _units(block)
    out.append("  <LogCategories>")
    out += [f'    <Category name="{n}" description="{d}"/>' for n, d in LOG_CATEGORIES]
    out.append("  </LogCategories>")
    out.append(f'  <DefaultExperiment startTime="0" stopTime="10" stepSize="{_fmt(block.step)}"/>')
    # FMI 2's ModelStructure refers to variables by their index in ModelVariables (1: time)
    index = {"time": 1} | {v.name: i for i, v in enumerate(block.variables, start=2)}
    out += _model_variables(block, fmi, index)
    out += _model_structure(block, fmi, index)
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def build_description(block: Block, sources: list[str], defines: dict[str, str]) -> str:
    """FMI 3's sources/buildDescription.xml: how an importer rebuilds the binary."""
    c = [s for s in sources if s.endswith(".c")]
    cpp = [s for s in sources if s.endswith(".cpp")]
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<fmiBuildDescription fmiVersion="3.0">',
           f'  <BuildConfiguration modelIdentifier="{block.name}">']
    for language, files in (("C99", c), ("C++17", cpp)):
        if not files:
            continue
        out.append(f'    <SourceFileSet language="{language}">')
        out += [f'      <PreprocessorDefinition name="{k}" value={quoteattr(v)}/>' for k, v in defines.items()]
        out += [f'      <SourceFile name="{s}"/>' for s in files]
        out.append("    </SourceFileSet>")
    out.append("  </BuildConfiguration>")
    out.append("</fmiBuildDescription>")
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- model.h

def _real_runs(block: Block, keep) -> str:
    """The offsets of the variables kept, as runs [first, end) ending in -1: a loop over a run
    has no offset to load, and vectorizes."""
    found = []
    for v in block.variables:
        if keep(v):
            if found and found[-1][1] == v.offset:
                found[-1][1] += 1
            else:
                found.append([v.offset, v.offset + 1])
    return ", ".join([f"{a}, {b}" for a, b in found] + ["-1"])


def c_header(block: Block) -> str:
    """The variable table the shells and the component compile against."""
    nr, ni, nb = block.count("Real"), block.count("Integer"), block.count("Boolean")
    lines = [f"/* Generated by robocosim from fmus/blocks/{block.name}.toml for N = {block.n}. Do not edit. */",
             "#ifndef MODEL_H", "#define MODEL_H", "",
             f"#define MODEL_IDENTIFIER {block.name}",
             f'#define MODEL_NAME "{block.name}"',
             f'#define INSTANTIATION_TOKEN "{block.token}"',
             f"#define N_JOINTS {block.n}",
             f"#define N_BODIES {block.bodies}",
             f"#define NUM_REALS {nr}", f"#define NUM_INTEGERS {ni}", f"#define NUM_BOOLEANS {nb}",
             f"#define NUM_STATES {len(block.states)}",
             f"#define NUM_VARIABLES {len(block.variables) + 1}",
             f"#define HAS_MODEL_EXCHANGE {int(block.continuous)}",
             f"#define DEFAULT_STEP {block.step!r}", ""]
    seen = set()
    for v in block.variables:
        c = _c_name(v.base)
        if c not in seen:
            seen.add(c)
            lines.append(f"#define V_{c} {v.offset} /* {v.type} {v.causality}"
                         + (f", {v.unit}" if v.unit else "") + " */")
    lines += ["", "#ifdef MODEL_VARIABLE_TABLE",
              "/* indexed by value reference; 0 is time */",
              "static const VariableInfo VARIABLES[NUM_VARIABLES] = {",
              '    {TYPE_REAL, CAUSALITY_INDEPENDENT, VARIABILITY_CONTINUOUS, -1, "time"},']
    for v in block.variables:
        lines.append(f"    {{TYPE_{v.type.upper()}, CAUSALITY_{v.causality.upper()}, "
                     f'VARIABILITY_{v.variability.upper()}, {v.offset}, "{v.name}"}},')
    lines.append("};")

    def starts(type_, ctype, fmt):
        vals = [fmt(v.start if v.start is not None else 0) for v in block.variables if v.type == type_]
        return f"static const {ctype} START_{type_.upper()}[] = {{{', '.join(vals + ['0'])}}};"

    # the Reals the block computes, which the shell checks for finiteness after each outputs
    # and step computation (parameters and inputs hold a start value or one a set checked);
    # the state derivatives apart (computed when read, block_derivatives)
    derivative = {id(d) for d in block.derivatives}
    lines.append("static const int COMPUTED_REALS[] = {%s};" % _real_runs(block, lambda v: (
        v.type == "Real" and v.causality in ("output", "local", "calculatedParameter") and id(v) not in derivative)))
    lines.append("static const int DERIVATIVE_REALS[] = {%s};" % _real_runs(block, lambda v: id(v) in derivative))
    lines.append(starts("Real", "double", lambda x: repr(float(x))))
    lines.append(starts("Integer", "int32_t", lambda x: str(int(x))))
    lines.append(starts("Boolean", "int", lambda x: str(int(bool(x)))))
    lines.append("static const int STATE_OFFSETS[] = {%s};" % ", ".join(
        [str(s.offset) for s in block.states] + ["0"]))
    lines.append("static const int DERIVATIVE_OFFSETS[] = {%s};" % ", ".join(
        [str(d.offset) for d in block.derivatives] + ["0"]))
    lines += ["#endif", "", "#endif", ""]
    return "\n".join(lines)

