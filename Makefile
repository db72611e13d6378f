# The two commands of the README: `make demo` (the Janus experiment) and `make test`.
# Both set up everything on a fresh Debian with python3, gcc/g++, cmake and make: a virtual
# environment in .venv with robocosim installed from this folder (not in editable mode, so
# what runs is the installed package).

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
JANUS := examples/janus

# the cross toolchains and emulators of the win64 and aarch64-linux binaries and their tests
CROSS_PACKAGES := gcc-mingw-w64-x86-64 gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user wine64

.PHONY: install cross-tools demo test docs figures clean

$(BIN)/python:
	@$(PYTHON) -m venv $(VENV) 2>/dev/null || { \
	  rm -rf $(VENV); \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "python3 -m venv failed: installing Debian's python3-venv"; \
	    apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null && $(PYTHON) -m venv $(VENV); \
	  else \
	    echo "python3 -m venv failed: install python3-venv (sudo apt-get install python3-venv)"; exit 1; \
	  fi; }
	@$(BIN)/python -m pip install --quiet --upgrade pip

# build/ first: setuptools packs what an earlier build left there, modules since moved included
install: $(BIN)/python
	@rm -rf build
	$(BIN)/pip install --quiet ".[test]"

demo: install
	$(BIN)/cosim build --robot $(JANUS)/janus.urdf --out out/fmus
	$(BIN)/cosim validate out/fmus/*.fmu
	$(BIN)/cosim run $(JANUS)/pid.toml --scenario $(JANUS)/table2.toml --out out/pid --profile
	$(BIN)/cosim run $(JANUS)/pidff.toml --scenario $(JANUS)/table2.toml --out out/pidff
	$(BIN)/cosim compare out/pid out/pidff --out out/comparison.png

# installed where they are missing and we may (root with apt-get); else the cross tests skip
cross-tools:
	@if command -v x86_64-w64-mingw32-gcc >/dev/null && command -v aarch64-linux-gnu-gcc >/dev/null && \
	    command -v qemu-aarch64 >/dev/null && [ -e /usr/aarch64-linux-gnu/lib/ld-linux-aarch64.so.1 ] && \
	    { command -v wine64 >/dev/null || [ -x /usr/lib/wine/wine64 ]; }; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing Debian's $(CROSS_PACKAGES)"; \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	      $(CROSS_PACKAGES) >/dev/null; } || echo "could not install them: the win64/aarch64 tests will skip"; \
	else \
	  echo "the win64/aarch64 tests will skip: install $(CROSS_PACKAGES) (sudo apt-get install ...)"; \
	fi

# a pytest worker per CPU (pytest-xdist)
test: install cross-tools
	$(BIN)/pytest -q -n auto

# the user guide (docs/, mkdocs.yml) into site/, in strict mode: a broken link or anchor, a
# missing reference or a mkdocstrings warning fails the build. The reference is read from the
# source tree (mkdocstrings' static analysis), the docs extra installed beside the package.
docs: $(BIN)/python
	@rm -rf build
	$(BIN)/pip install --quiet ".[docs]"
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --clean --site-dir site

# the README's figures, from the last `make demo`
figures:
	cp out/pid/positions.png docs/figures/positions.png
	cp out/comparison.png docs/figures/errors.png
	cp out/pid/timeline.png docs/figures/timeline.png

clean:
	rm -rf $(VENV) out build site *.egg-info
