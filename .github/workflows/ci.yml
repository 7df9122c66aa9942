# CI for users on GitHub-hosted Ubuntu runners, whose kernel has SocketCAN: vcan0 is created
# natively and the whole suite runs with the SocketCAN tests enabled (a missing vcan0 fails
# them instead of skipping). Machines whose kernel has no CAN use `make test-vcan` instead.
name: CI

on:
  push:
    branches: [main]
  pull_request:
  workflow_dispatch:

permissions:
  contents: read

jobs:
  test:
    name: test (Python ${{ matrix.python-version }}, vcan0)
    runs-on: ubuntu-latest
    timeout-minutes: 30
    strategy:
      fail-fast: false
      matrix:
        python-version: ["3.11", "3.12"]

    steps:
      - uses: actions/checkout@v4

      - uses: actions/setup-python@v5
        with:
          python-version: ${{ matrix.python-version }}
          cache: pip
          cache-dependency-path: pyproject.toml

      - name: Set up vcan0
        run: |
          sudo apt-get update
          sudo apt-get install -y linux-modules-extra-$(uname -r)
          sudo modprobe vcan
          sudo ip link add dev vcan0 type vcan
          sudo ip link set up vcan0
          ip -details link show vcan0

      - name: Lint and types (ruff, mypy)
        run: make lint PYTHON=python

      - name: Test
        env:
          CLUTCH_HIL_REQUIRE_VCAN: "1"
        run: make test PYTHON=python

      - name: SocketCAN tests on vcan0 (as .ci/run)
        run: make test-vcan PYTHON=python
