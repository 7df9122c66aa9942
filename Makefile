# clutch-hil: `make test` and `make run` set up .venv themselves on a fresh machine.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENARIO ?= launch_flat
ARGS   ?=

.PHONY: setup bytecode test test-fast run bench lint vcan test-vcan clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	@touch $(STAMP)

# Byte-code of the package, as pip writes it for an installed one: an editable install under
# PYTHONDONTWRITEBYTECODE=1 would compile every module at every start of hil (a fifth of a
# second a process). compileall writes only what changed; Python checks each file's stamp.
bytecode: $(STAMP)
	@$(PY) -m compileall -q hil firmware_sim

# Two workers (pytest-xdist; work stealing: an idle worker takes queued tests from the other,
# so a few long process tests at the end do not leave a core idle) for everything but the
# wall-clock runs, then those alone, so that their 10 ms tasks never share the 2 cores with
# another test (exit 5: none selected by ARGS).
# Without ARGS the second run collects only the files that mark a test realtime (importing
# every test module to deselect it costs seconds). The realtime run happens also when the first
# failed; `make test` fails if either did.
REALTIME_TESTS = $(or $(shell grep -l 'mark\.realtime' tests/test_*.py 2>/dev/null),tests)
test: bytecode
	@status=0; \
	$(PY) -m pytest -q -n 2 --dist worksteal -m "not realtime" $(ARGS) || [ $$? -eq 5 ] || status=1; \
	$(PY) -m pytest -q -m realtime $(or $(ARGS),$(REALTIME_TESTS)) || [ $$? -eq 5 ] || status=1; \
	exit $$status

# Everything but the tests marked slow (processes, long closed loops, bench, reproduce) or
# realtime (wall-clock runs): the quick check while editing. `make test` runs everything.
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow and not realtime" $(ARGS)

run: bytecode
	$(VENV)/bin/hil run $(SCENARIO) $(ARGS)

bench: bytecode
	$(VENV)/bin/hil bench --out bench.json $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check hil firmware_sim tests
	$(VENV)/bin/mypy

vcan:
	@if ip link show vcan0 >/dev/null 2>&1; then \
		echo "vcan0 already exists"; \
	elif ! (modprobe vcan 2>/dev/null || grep -qw vcan /proc/modules 2>/dev/null) \
		&& ! ip link add dev vcan0 type vcan 2>/dev/null; then \
		echo "make vcan: this kernel has no SocketCAN/vcan support (CONFIG_CAN not set or vcan module missing)."; \
		echo "           Use the host-local bus (the default without vcan0) or 'make test-vcan' (micro-VM)."; \
		exit 1; \
	else \
		ip link show vcan0 >/dev/null 2>&1 || ip link add dev vcan0 type vcan; \
		ip link set up vcan0 && echo "vcan0 is up"; \
	fi

# The SocketCAN tests on a real vcan0: directly where vcan0 is up, else in a QEMU micro-VM
# (tools/vcan-vm). CLUTCH_HIL_REQUIRE_VCAN=1 makes a missing vcan0 fail instead of skip.
# Only the test files that mention socketcan are collected: under emulation, importing every
# test module just to deselect it takes minutes.
test-vcan: $(STAMP)
	CLUTCH_HIL_REQUIRE_VCAN=1 tools/vcan-vm --timeout 280 -- $(PY) -m pytest -m socketcan -v -p no:cacheprovider \
		$(or $(shell grep -lw socketcan tests/test_*.py 2>/dev/null),tests) $(ARGS)

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .ruff_cache
