# The user guide: `make docs` builds it in strict mode into site/ (broken links, missing
# references and mkdocstrings warnings fail the build).
site_name: robocosim
site_description: FMI co-simulation of component-based robot control
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - System files: system-files.md
  - Robots: robots.md
  - Hardware in the loop: hil.md
  - Sweeps and tuning: sweeps.md
  - Interoperability: interop.md
  - Conformance and timing: conformance.md
  - Speed and real time: speed.md
  - The Python API:
      - Guide: python-api.md
      - Reference: reference.md
  - The package's layout: layout.md
  - The tests: tests.md

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            show_signature_annotations: true
