#!/usr/bin/env bash
# The README's main command: set up (idempotent, fast when done), then run the closed loop of the
# pendulum over LCM -- modemap-controller and modemap-sim as two processes, a push-recovery
# scenario, an LCM log, a summary and a plot (see docs/lcm.md). Extra arguments go to
# `modemap demo`, e.g. `tools/demo.sh --lockstep` or `tools/demo.sh --json`.
set -euo pipefail
cd "$(dirname "$0")/.."
tools/setup.sh
exec .venv/bin/modemap demo pendulum "$@"
