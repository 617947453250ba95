#!/usr/bin/env bash
# The Python client's tests: a virtual environment in clients/python/.venv (or, where the
# interpreter cannot make one, the interpreter's user site), the package with its test
# dependencies from PyPI (numpy too, so the numpy tests run), then pytest against real
# `handover serve` processes (roslibpy too, for the rosbridge tests).
#
# The server binary is $HANDOVER_BIN (relative paths from the repository's top folder),
# default target/debug/handover, built here with cargo when it is missing.
# PYTHON picks the interpreter (default python3, 3.10 or newer). Arguments go to pytest.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
python="${PYTHON:-python3}"

if [ -z "${HANDOVER_BIN:-}" ] && [ ! -x "$repo/target/debug/handover" ]; then
  (cd "$repo" && cargo build --quiet --bin handover)
fi

venv="$here/.venv"
if [ -x "$venv/bin/python" ] || "$python" -m venv "$venv" >/dev/null 2>&1; then
  python="$venv/bin/python"
  pip=("$python" -m pip install --quiet --disable-pip-version-check)
else
  # No venv module (e.g. Debian without python3-venv): the user site, as root too.
  rm -rf "$venv"
  pip=("$python" -m pip install --quiet --disable-pip-version-check --user)
  if "$python" -c 'import sys, sysconfig, os; sys.exit(not os.path.exists(os.path.join(sysconfig.get_path("stdlib"), "EXTERNALLY-MANAGED")))'; then
    pip+=(--break-system-packages)
  fi
fi

# Not editable: the tests import the package as pip built and installed it.
"${pip[@]}" --force-reinstall --no-deps "$here"
"${pip[@]}" "$here[test,numpy]"
# The rosbridge endpoint's tests use the real rosbridge client.
"${pip[@]}" "roslibpy>=2,<3"
cd "$here"
exec "$python" -m pytest -p no:cacheprovider "$@"
