#!/usr/bin/env bash
# Install the ecos FMI/SSP co-simulation host (PyPI package ecospy) for tests/native.
#
#   bash tests/native/setup_ecos.sh [VENV_DIR]      (default: .venv-ecos)
#   export EHSS_FMI_ECOS="$(bash tests/native/setup_ecos.sh VENV_DIR | tail -1)"
#
# ecos goes into its own venv so that it does not pollute the project's environment.
# Needs root (or sudo) for apt-get: ecos links libtbb.so.12 (Debian/Ubuntu: libtbb12).
# The wheel ships the binaries without their executable bit, hence the chmod.
# Prints the absolute path of the ecos executable on its last line.
set -euo pipefail
venv="${1:-.venv-ecos}"
python="${PYTHON:-python3}"

if ! ldconfig -p | grep -q 'libtbb\.so\.12 '; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >&2
    apt-get install -y -qq libtbb12 >&2
fi
if [ ! -x "$venv/bin/python" ]; then
    "$python" -m venv "$venv" >&2
fi
"$venv/bin/python" -m pip install -q "ecospy==0.7.2" >&2
bindir="$("$venv/bin/python" -c 'import pathlib, ecospy; print(pathlib.Path(ecospy.__file__).resolve().parent / "binaries")')"
chmod +x "$bindir/ecos" "$bindir/proxyfmu"
"$bindir/ecos" --version >&2
echo "$bindir/ecos"
