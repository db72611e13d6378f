"""SSP 1.0: a system as one file for other tools, and other tools' systems for `cosim run`.

The package holds the FMUs (resources/), SystemStructure.ssd with the components, their
connected ports and the connections, and the parameters of the system file twice: bound to each
component (inline, as libcosim and OMSimulator read them) and to the system in
resources/parameters.ssv (as FMPy reads them). Inside the system, annotations carry the
Sampler's period and what to record (type "org.robocosim.sampler") and, for OMSimulator, its
fixed-step master and step size (type "org.openmodelica"), and the DefaultExperiment an empty
one of OMSimulator's (without it, it warns of "deprecated content"); other tools ignore them.

No SSP says in which order a master moves values: masters that exchange values only between
steps (Jacobi: FMPy, libcosim, `cosim run --algorithm jacobi`) add a sample of delay per block
to the loop the controller was tuned for in port order (see the README's interop table).

FMPy runs it with
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv
    simulate_ssp(path, stop_time=60, step_size=0.01,
                 parameter_set=read_ssv(path, "resources/parameters.ssv"))
(FMPy reads the parameter binding but applies only a parameter set that it is given.)
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from ..core.component import ConfigurationError
from ..core.names import vector_elements  # vector connections, as the master expands them
from .system import ComponentSpec, SystemFileError, SystemSpec

NS = {"ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
ANNOTATION = "org.robocosim.sampler"
ROBOCOSIM_NS = "urn:robocosim:sampler"
OMS_NS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
_SSC_TYPE = {"Real": "Real", "Float64": "Real", "Float32": "Real", "Integer": "Integer",
             "Boolean": "Boolean", "String": "String",
             **{f"{u}Int{b}": "Integer" for u in ("", "U") for b in (8, 16, 32)}}


def _literal(type_: str, value) -> str:
    if type_ == "String":
        return str(value)
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ == "Integer":
        return str(int(value))
    return repr(float(value))


def identifier(text: str) -> str:
    """text as an identifier (letters, digits, _; not starting with a digit)."""
    import re
    name = re.sub(r"\W+", "_", text).strip("_") or "system"
    return f"_{name}" if name[0].isdigit() else name


def _parameter_set(name: str, items, indent: str) -> list[str]:
    """An ssv:ParameterSet of (name, SSC type, literal) items."""
    return ([f'{indent}<ssv:ParameterSet version="1.0" name={quoteattr(name)}>', f"{indent}  <ssv:Parameters>"]
            + [f'{indent}    <ssv:Parameter name={quoteattr(n)}><ssv:{t} value={quoteattr(v)}/></ssv:Parameter>'
               for n, t, v in items]
            + [f"{indent}  </ssv:Parameters>", f"{indent}</ssv:ParameterSet>"])


def _annotations(spec: SystemSpec) -> list[str]:
    """The system's annotations: OMSimulator's (its fixed-step master at the period) first,
    since OMSimulator reads only the first annotation of a system and aborts on an SSD it
    cannot place; then ours (the period, what to record)."""
    def signals(tag, items):
        return "".join(f'<rc:{tag} name={quoteattr(f"{c}.{p}")}/>' for c, p in items)
    return ["    <ssd:Annotations>",
            f'      <ssc:Annotation type="org.openmodelica"><oms:Annotations xmlns:oms="{OMS_NS}">'
            f'<oms:SimulationInformation><oms:FixedStepMaster description="oms-ma" stepSize="{spec.period!r}" '
            'absoluteTolerance="0.0001" relativeTolerance="0.0001"/></oms:SimulationInformation>'
            '</oms:Annotations></ssc:Annotation>',
            f'      <ssc:Annotation type="{ANNOTATION}"><rc:Sampler xmlns:rc="{ROBOCOSIM_NS}" '
            f'period="{spec.period!r}">{signals("Desired", spec.desired)}{signals("Measured", spec.measured)}'
            f'{signals("Signal", spec.signals)}</rc:Sampler></ssc:Annotation>',
            "    </ssd:Annotations>"]


def export(spec: SystemSpec, target: str | Path) -> Path:
    """Write spec as an SSP package at target."""
    target = Path(target)
    descriptions = _descriptions(spec)
    connections = _scalar_connections(spec, descriptions)
    used = _connectors(spec, descriptions, connections)
    parameters = {name: _component_parameters(name, c, descriptions[name])
                  for name, c in spec.components.items()}  # component -> (name, SSC type, literal)
    system_name = identifier(spec.path.stem)
    ssd = _ssd(spec, system_name, descriptions, connections, used, parameters)
    items = [(f"{name}.{n}", t, v) for name, ps in parameters.items() for n, t, v in ps]
    ssv = ['<?xml version="1.0" encoding="UTF-8"?>'] + _parameter_set(system_name, items, "")
    ssv[1] = ssv[1].replace("<ssv:ParameterSet ", f'<ssv:ParameterSet xmlns:ssv="{NS["ssv"]}" ')
    tmp = target.with_suffix(target.suffix + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", "\n".join(ssd) + "\n")
        z.writestr("resources/parameters.ssv", "\n".join(ssv) + "\n")
        for c in {c.fmu.name: c.fmu for c in spec.components.values()}.values():
            z.write(c, f"resources/{c.name}")
    tmp.replace(target)
    return target


def _descriptions(spec: SystemSpec) -> dict[str, dict]:
    """Each component's model variables by name, read from its FMU (every component must be one)."""
    import fmpy
    descriptions = {}
    for name, c in spec.components.items():
        if c.fmu is None:
            raise ConfigurationError(f"{name} is a Python component: SSP holds FMUs only")
        if not c.fmu.is_file():
            raise ConfigurationError(f"FMU file not found: {c.fmu}")
        md = fmpy.read_model_description(str(c.fmu))
        descriptions[name] = {v.name: v for v in md.modelVariables}
    return descriptions


def _elements(descriptions: dict, comp: str, port: str) -> list[str]:
    """The scalar variables of a port, a vector's elements as the master expands them."""
    found = vector_elements(descriptions[comp], port)
    if not found:
        raise ConfigurationError(f"{comp} has no port {port!r}")
    return found


def _scalar_connections(spec: SystemSpec, descriptions: dict) -> list[tuple[str, str, str, str]]:
    """The system's connections, vector connections element by element."""
    connections = []
    for source, output, dest, input_ in spec.connections:
        outs, ins = _elements(descriptions, source, output), _elements(descriptions, dest, input_)
        if len(outs) != len(ins):
            raise ConfigurationError(f"connection {source}.{output} -> {dest}.{input_}: sizes differ")
        connections += [(source, o, dest, i) for o, i in zip(outs, ins)]
    return connections


def _connectors(spec: SystemSpec, descriptions: dict, connections: list) -> dict[str, dict[str, str]]:
    """Each component's connectors (port -> kind): the connected ports, and the recorded
    outputs, since FMPy records connectors only."""
    used = {n: {} for n in spec.components}
    for s, o, d, i in connections:
        used[s][o] = "output"
        used[d][i] = "input"
    for comp, port in spec.desired + spec.measured + spec.signals:
        for p in _elements(descriptions, comp, port):
            if descriptions[comp][p].causality == "output":
                used[comp].setdefault(p, "output")
    return used


def _component_parameters(name: str, c: ComponentSpec, variables: dict) -> list[tuple[str, str, str]]:
    """The system file's parameters of one component as (name, SSC type, literal)."""
    parameters = []
    for key, value in c.parameters.items():
        v = variables.get(key)
        if v is None:
            raise ConfigurationError(f"{name}: {c.fmu.name} has no parameter {key!r}")
        t = _SSC_TYPE.get(v.type)
        if t is None:
            raise ConfigurationError(f"{name}.{key}: a {v.type} parameter has no SSP 1.0 type here")
        parameters.append((key, t, _literal(t, value)))
    return parameters


def _component_element(name: str, c: ComponentSpec, connectors: dict[str, str], variables: dict,
                       parameters: list) -> list[str]:
    """One ssd:Component: its FMU, its connectors and its parameters bound inline."""
    lines = [f'      <ssd:Component name="{name}" type="application/x-fmu-sharedlibrary" '
             f'source="resources/{c.fmu.name}">']
    if connectors:
        lines.append("        <ssd:Connectors>")
        for port, kind in connectors.items():
            t = _SSC_TYPE[variables[port].type]
            lines.append(f'          <ssd:Connector name={quoteattr(port)} kind="{kind}"><ssc:{t}/></ssd:Connector>')
        lines.append("        </ssd:Connectors>")
    if parameters:
        lines += ["        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>",
                  *_parameter_set(name, parameters, "          "),
                  "        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"]
    lines.append("      </ssd:Component>")
    return lines


def _ssd(spec: SystemSpec, system_name: str, descriptions: dict, connections: list, used: dict,
         parameters: dict) -> list[str]:
    """The lines of SystemStructure.ssd."""
    ssd = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<ssd:SystemStructureDescription xmlns:ssc="{NS["ssc"]}" xmlns:ssd="{NS["ssd"]}" '
           f'xmlns:ssv="{NS["ssv"]}" version="1.0" name="{identifier(spec.name)}" '
           f'description={quoteattr(spec.name)} generationTool="robocosim">',
           f'  <ssd:System name="{system_name}">',
           '    <ssd:ParameterBindings><ssd:ParameterBinding source="resources/parameters.ssv"/>'
           '</ssd:ParameterBindings>',
           '    <ssd:Elements>']
    for name, c in spec.components.items():
        ssd += _component_element(name, c, used[name], descriptions[name], parameters[name])
    ssd.append("    </ssd:Elements>")
    if connections:
        ssd.append("    <ssd:Connections>")
        ssd += [f'      <ssd:Connection startElement="{s}" startConnector={quoteattr(o)} '
                f'endElement="{d}" endConnector={quoteattr(i)}/>' for s, o, d, i in connections]
        ssd.append("    </ssd:Connections>")
    ssd += _annotations(spec) + ["  </ssd:System>"]
    stop = f' stopTime="{spec.stop_time!r}"' if spec.stop_time else ""
    # OMSimulator takes a DefaultExperiment without its (empty) annotation for an older
    # format's and warns "Wrong/deprecated content detected"
    ssd.append(f'  <ssd:DefaultExperiment startTime="0.0"{stop}><ssd:Annotations><ssc:Annotation '
               f'type="org.openmodelica"><oms:Annotations xmlns:oms="{OMS_NS}"/></ssc:Annotation>'
               '</ssd:Annotations></ssd:DefaultExperiment>')
    ssd.append("</ssd:SystemStructureDescription>")
    return ssd


def load(path: str | Path) -> SystemSpec:
    """An SSP package (ours or another tool's) as a system the master runs. Only what the
    SystemStructure.ssd references (the components' FMUs, parameter sets) is unpacked, into a
    temporary folder that lives as long as the process; a reference must stay inside the
    package, and sizes are bounded (cosim.fmi.unpack)."""
    path = Path(path)
    if not path.is_file():
        raise SystemFileError(f"SSP file not found: {path}")
    root, system, sources, folder = _unpack(path)
    components = _components(system, folder, path, sources)
    connections = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
                    c.get("endConnector")) for c in system.findall("ssd:Connections/ssd:Connection", NS)]
    for s, o, d, i in connections:
        if s not in components or d not in components:
            raise SystemFileError(f"{path}: connection {s}.{o} -> {d}.{i} to the system's own "
                                  "connectors is not supported")
    period, desired, measured, signals = _sampler(root, system)
    if period is None:  # another tool's SSP: the components' own step
        period = _default_step(components.values(), path)
    if not signals and not desired:
        signals = [(s, o) for s, o, _, _ in connections]
    experiment = root.find("ssd:DefaultExperiment", NS)
    stop = experiment.get("stopTime") if experiment is not None else None
    return SystemSpec(path, root.get("description") or root.get("name") or path.stem, period,
                      float(stop) if stop else None,
                      components, connections, desired, measured, list(dict.fromkeys(signals)))


def _unpack(path: Path):
    """The SSD's root and System elements, what it references (element -> member of the
    package: the components' sources, the parameter bindings' files), and the folder they are
    unpacked into."""
    from lxml import etree

    from ..fmi.unpack import PackageError, entry_problems, extract, member, scratch_dir
    try:
        with zipfile.ZipFile(path) as z:
            ssd = member(z, "SystemStructure.ssd", "the system structure")
            if entry_problems(z, [ssd]):
                raise PackageError("; ".join(entry_problems(z, [ssd])))
            root = etree.fromstring(z.read(ssd))
            system = root.find("ssd:System", NS)
            if system is None:
                raise SystemFileError(f"{path}: SystemStructure.ssd has no System")
            if system.find("ssd:Elements/ssd:System", NS) is not None:
                raise SystemFileError(f"{path}: nested systems are not supported")
            sources = {}
            for c in system.findall("ssd:Elements/ssd:Component", NS):
                if c.get("type", "application/x-fmu-sharedlibrary") != "application/x-fmu-sharedlibrary":
                    raise SystemFileError(f"{path}: component {c.get('name')} is not an FMU")
                sources[c] = member(z, c.get("source", ""), f"component {c.get('name')}: source")
            bindings = system.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS) + \
                system.findall("ssd:Elements/ssd:Component/ssd:ParameterBindings/ssd:ParameterBinding", NS)
            for b in bindings:
                if b.get("source"):
                    sources[b] = member(z, b.get("source"), "parameter binding: source")
            folder = scratch_dir("cosim-ssp-")
            extract(z, sorted(set(sources.values())), folder)
    except (zipfile.BadZipFile, etree.XMLSyntaxError) as e:
        raise SystemFileError(f"{path}: not an SSP package ({e})") from None
    except PackageError as e:
        raise SystemFileError(f"{path}: {e}") from None
    return root, system, sources, folder


def _components(system, folder: Path, path: Path, sources: dict) -> dict[str, ComponentSpec]:
    """The system's components with their parameters: the system's bindings (COMPONENT.NAME)
    first, then each component's own (its names), which win."""
    components = {}
    for c in system.findall("ssd:Elements/ssd:Component", NS):
        components[c.get("name")] = ComponentSpec(c.get("name"), folder / sources[c], None, {})
    for name, value in _parameters(system, folder, path, sources).items():
        comp, _, port = name.partition(".")
        if comp not in components:
            raise SystemFileError(f"{path}: parameter {name!r} of no component")
        components[comp].parameters[port] = value
    for c in system.findall("ssd:Elements/ssd:Component", NS):
        components[c.get("name")].parameters.update(_parameters(c, folder, path, sources))
    return components


def _sampler(root, system) -> tuple[float | None, list, list, list]:
    """Our annotation's period and what to record (desired, measured, signals); a period of
    None and empty lists without one."""
    period, desired, measured, signals = None, [], [], []
    where = f"ssd:Annotations/ssc:Annotation[@type='{ANNOTATION}']/{{{ROBOCOSIM_NS}}}Sampler"
    sampler = system.find(where, NS)
    if sampler is None:
        sampler = root.find(where, NS)  # where earlier exports wrote it
    if sampler is not None:
        period = float(sampler.get("period"))
        for tag, items in (("Desired", desired), ("Measured", measured), ("Signal", signals)):
            for e in sampler.findall(f"{{{ROBOCOSIM_NS}}}{tag}"):
                comp, _, port = e.get("name").partition(".")
                items.append((comp, port))
    return period, desired, measured, signals


def _parameters(element, folder: Path, path: Path, sources: dict) -> dict:
    """The values of the parameter bindings of a system or a component, by name."""
    from lxml import etree
    values = {}
    for b in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        prefix = b.get("prefix", "")
        sets = b.findall("ssd:ParameterValues/ssv:ParameterSet", NS)
        if b.get("source"):
            try:
                sets.append(etree.parse(str(folder / sources[b])).getroot())
            except (OSError, etree.XMLSyntaxError) as e:
                raise SystemFileError(f"{path}: parameter set {b.get('source')}: {e}") from None
        for s in sets:
            for p in s.findall("ssv:Parameters/ssv:Parameter", NS):
                for t, convert in (("Real", float), ("Integer", int), ("Boolean", lambda x: x == "true"),
                                   ("String", str)):
                    e = p.find(f"ssv:{t}", NS)
                    if e is not None:
                        try:
                            values[prefix + p.get("name")] = convert(e.get("value"))
                        except (TypeError, ValueError):
                            raise SystemFileError(f"{path}: parameter {p.get('name')}: {e.get('value')!r} "
                                                  f"is not a{'n' if t[0] == 'I' else ''} {t}") from None
    return values


def _default_step(components, path: Path) -> float:
    import fmpy
    steps = []
    for c in components:
        de = fmpy.read_model_description(str(c.fmu)).defaultExperiment
        if de is not None and de.stepSize:
            steps.append(float(de.stepSize))
    if not steps:
        raise SystemFileError(f"{path}: no period: neither a robocosim annotation nor an FMU "
                              "with a DefaultExperiment stepSize")
    return min(steps)
