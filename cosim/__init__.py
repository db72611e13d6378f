"""robocosim: FMI co-simulation of component-based robot control.

The Python API is at the root (documented in cosim.api): cosim.load(system file, fmus=...) ->
System, System.run(...) -> Results, Results.to_pandas(), cosim.sweep, cosim.tune,
cosim.build_robot, cosim.build_blocks, cosim.validate. The layers, each importing only those
below it: fmi (FMI tooling), core (components, the Sampler, results), files (system, scenario,
SSP), robot, studies (sweep, tune, timing), cli (the command line)."""


def _source_tree() -> None:
    """In a clone of the repository fmus/ and components/ sit beside cosim/, and setuptools
    maps them to cosim.fmus and cosim.components only when it installs the package: where
    `import cosim` takes the source folder (a notebook at the repository's root), they are
    made the same subpackages here."""
    import importlib.util
    import sys
    from pathlib import Path
    here = Path(__file__).resolve().parent
    for name in ("fmus", "components"):
        folder = here.parent / name
        if (here / name).is_dir() or f"{__name__}.{name}" in sys.modules or not (folder / "__init__.py").is_file():
            continue
        spec = importlib.util.spec_from_file_location(f"{__name__}.{name}", folder / "__init__.py",
                                                      submodule_search_locations=[str(folder)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        setattr(sys.modules[__name__], name, module)  # cosim.fmus as an attribute too, as an import makes it


_source_tree()

__all__ = ["load", "System", "Results", "StoredResults", "open_results", "sweep", "tune", "build_blocks",
           "build_robot", "validate", "Component", "PythonComponent", "Port", "SystemFileError",
           "ConfigurationError", "RunError"]


def __getattr__(name: str):
    """The Python API (cosim.api) on first use: `import cosim` (and every `cosim` command's
    start, before its signal handlers are in place) stays free of numpy, pandas and FMPy."""
    if name in __all__:
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
