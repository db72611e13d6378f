"""robocosim: FMI co-simulation of component-based robot control."""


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


_source_tree()

__all__ = ["sweep"]


def __getattr__(name: str):
    """cosim.sweep on first use: `import cosim` (and every `cosim` command's start, before its
    signal handlers are in place) stays free of numpy and pandas."""
    if name == "sweep":
        from .studies import sweep
        return sweep
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")
