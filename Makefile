# The two commands of the README:
#   make demo   creates .venv on first use, installs gpmap3d and maps the built-in scene
#   make test   creates .venv on first use, installs gpmap3d with its test tools, runs the suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
# Reinstall when the package metadata or the compiled kernel changes.
BUILD_INPUTS := pyproject.toml setup.py src/gpmap3d/_ckernel.c src/gpmap3d/_ckernel_body.h
STAMP := $(VENV)/.installed-$(shell cat $(BUILD_INPUTS) | cksum | cut -d' ' -f1)
DEMO_OUT ?= demo_out
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: demo test lint clean

$(STAMP): $(BUILD_INPUTS)
	$(PYTHON) -m venv $(VENV)
	# The CPU build of torch first: a bare requirement would pull a multi-GB CUDA build.
	$(VENV)/bin/pip install --quiet torch==2.13.0
	$(VENV)/bin/pip install --quiet -e ".[test,octomap,eval,gpis,dask,ros]"
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/gpmap3d demo --out $(DEMO_OUT)

# The browser tests need Chromium (Debian's package); installed here when missing.
test: $(STAMP)
	@command -v chromium >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq chromium; }
	$(VENV)/bin/ruff check .
	GPMAP3D_REQUIRE_BROWSER=1 GPMAP3D_ARTEFACTS=test_artefacts $(VENV)/bin/pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check src

clean:
	rm -rf $(VENV) $(DEMO_OUT) test_artefacts .pytest_cache .ruff_cache
