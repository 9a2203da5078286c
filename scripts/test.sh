#!/usr/bin/env bash
# The test command README.md gives: installs into .venv if needed, then runs the suite.
# pytest's exit code 5 (no tests collected) is a failure here, never a pass.
set -uo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
. .venv/bin/activate
# Always (re)install: a no-op when nothing changed, and it catches dependencies added since
# the venv was made.
python -m pip install -q -c constraints.txt -e '.[dev]'

python -m pytest -q "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "scripts/test.sh: pytest collected no tests: failing" >&2
  exit 1
fi
exit "$rc"
