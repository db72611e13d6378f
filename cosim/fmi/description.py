"""Why FMPy cannot read an FMU's modelDescription.xml, as a sentence. FMPy reads the root
element's fmiVersion before anything else and, unvalidated, turns attributes with int() and
float(): a wrong root element or a malformed value comes out of it as Python's own words
("'NoneType' object has no attribute 'startswith'", "invalid literal for int() with base 10"),
which name neither the element nor the attribute. FMI 2.0.5 §2.2 and FMI 3.0.2 §2.4.1: the
root element is fmiModelDescription, its fmiVersion attribute required."""
from __future__ import annotations

import zipfile
from pathlib import Path

ROOT = "fmiModelDescription"


def structure_problem(path: str | Path) -> str | None:
    """What makes the file at path no FMU before FMPy looks at its variables: not a zip, no
    modelDescription.xml, XML that is not well-formed, another root element or no fmiVersion;
    None where it has none of these."""
    from lxml import etree

    from .unpack import entry_problems
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        return "not a zip file"
    try:
        with zf:
            if "modelDescription.xml" not in zf.namelist():
                return "the zip file holds no modelDescription.xml"
            unsafe = entry_problems(zf, ["modelDescription.xml"])
            if unsafe:
                return f"unsafe zip entry: {unsafe[0]}"
            data = zf.read("modelDescription.xml")
    except zipfile.BadZipFile as e:
        return f"a damaged zip file ({e})"
    try:
        root = etree.fromstring(data, etree.XMLParser(resolve_entities=False, no_network=True))
    except etree.XMLSyntaxError as e:
        return f"modelDescription.xml is not well-formed XML ({e.msg or e})"
    tag = etree.QName(root).localname if isinstance(root.tag, str) else str(root.tag)
    if tag != ROOT:
        return f"modelDescription.xml's root element is <{tag}>, not <{ROOT}>"
    if root.get("fmiVersion") is None:
        return f"modelDescription.xml's {ROOT} has no fmiVersion attribute, which FMI requires"
    return None


def unreadable(path: str | Path, error: Exception) -> str:
    """Why FMPy's reading of the FMU at path, whose structure_problem is None, raised error: the
    first of what FMPy's validation against FMI's schema finds, else error's own text."""
    import fmpy
    from fmpy.model_description import ValidationError
    try:
        fmpy.read_model_description(str(path), validate=True)
    except ValidationError as e:
        if e.problems:
            return f"modelDescription.xml: {e.problems[0]}"
    except Exception:  # noqa: BLE001 - the validation's failure says no more than the reading's
        pass
    return str(error)
