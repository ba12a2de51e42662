# hcviz — two commands: `make demo` and `make test`. Everything else is set up by `make setup`.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.hcviz-setup
APT_PACKAGES := libusb-1.0-0 chromium postgresql postgresql-15-postgis-3

.PHONY: setup demo test bench lint clean-venv system-packages

setup: system-packages $(STAMP)

system-packages:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(STAMP): pyproject.toml tests/support/pyproject.toml
	@[ -x $(BIN)/python ] || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip >/dev/null 2>&1 || true
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[dev]"
	$(BIN)/pip install -q --no-deps -e tests/support  # hcviz_testkit: the tests' and benchmarks' builders
	@touch $(STAMP)

demo: setup
	$(BIN)/hcviz demo

test: setup
	$(BIN)/python -m pytest -q

# Every benchmark, then the rows of the performance issue's table (lines "TARGET | ...") as one table.
bench: setup
	@rm -f .bench-output.txt; echo "== machine: $$(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2 | xargs), $$(nproc) cores, load $$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null)" | tee -a .bench-output.txt; \
	  for b in bench/bench_*.py; do echo "== $$b" | tee -a .bench-output.txt; \
	  $(BIN)/python $$b 2>&1 | tee -a .bench-output.txt; [ $${PIPESTATUS[0]} = 0 ] || exit 1; done; \
	echo; echo "== targets (figure | measured | target | baseline | ratio | verdict | load)"; \
	grep '^TARGET |' .bench-output.txt || echo "(no target rows printed)"

# The linter, the formatter's check and the type checker ([tool.mypy] in pyproject.toml); each fails it.
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
