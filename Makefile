# omnibench: two commands do all set-up on a fresh Debian 12 / Python 3.11 machine.
#   make demo   render the demo dataset, train tiny FastViDAR for its 1,024 steps (no time limit),
#               evaluate, print the leaderboard; DEMO_ARGS="--seed 1" passes options to omnibench demo
#   make test   run the test suite
# Both create/reuse .venv and install only what is missing (idempotent).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.omnibench-installed
PYTEST_ARGS ?=
DEMO_ARGS ?=

.PHONY: demo test setup system-deps clean-venv

demo: setup
	$(VENV)/bin/omnibench demo $(DEMO_ARGS)

test: setup
	$(PY) -m pytest -q $(PYTEST_ARGS)

setup: system-deps $(STAMP)

# Debian packages: libLLVM >= 17 for Mitsuba's CPU backend (a new machine has 14/15, with which
# Dr.Jit aborts the process; docs/rendering.md "LLVM"); OSMesa/EGL for the pyrender backend.
system-deps:
	@if ! /sbin/ldconfig -p | grep -q 'libLLVM[.-]so\.19\|libLLVM-19' \
	   || ! /sbin/ldconfig -p | grep -q 'libOSMesa\.so\.8'; then \
	  echo "installing Debian packages libllvm19 libosmesa6 libegl1 libgl1-mesa-dri"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq \
	    libllvm19 libosmesa6 libegl1 libgl1-mesa-dri >/dev/null; \
	fi

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip

# Re-install when the package metadata changes. torch first, the CPU build where there is no NVIDIA
# driver, and only when none imports (scripts/install_torch.sh).
$(STAMP): pyproject.toml scripts/install_torch.sh | $(VENV)/bin/python
	@sh scripts/install_torch.sh $(PY) -q
	$(PIP) install -q -e '.[dev]'
	# pyrender 0.1.45 pins PyOpenGL==3.1.0 (no OSMesa); its other needs come with the [pyrender] extra.
	$(PIP) install -q --no-deps pyrender==0.1.45
	@touch $(STAMP)

clean-venv:
	rm -rf $(VENV)
