#!/usr/bin/env bash
# Create the project virtual environment (.venv) with Python >= 3.12 and install
# ddenrich with its extras, pinned by constraints.txt.
#
#   tools/bootstrap.sh [EXTRAS]      EXTRAS defaults to "acquisition,test"
#
# The interpreter is found, in this order:
#   1. $PYTHON, if set;
#   2. python3.13, python3.12, python3 on PATH (a pyenv shim that is not selected
#      fails to run and is skipped);
#   3. pyenv: the newest installed 3.12+ version (`pyenv versions --bare`).
# The DOLFINx wheel needs Python >= 3.12 and glibc >= 2.34.
set -euo pipefail

here=$(cd "$(dirname "$0")/.." && pwd)
venv=${VENV:-$here/.venv}
extras=${1:-acquisition,test}

is_recent_python() {
    "$1" -c 'import sys, venv, ensurepip; sys.exit(0 if sys.version_info >= (3, 12) else 1)' \
        >/dev/null 2>&1
}

find_python() {
    if [ -n "${PYTHON:-}" ]; then
        if is_recent_python "$PYTHON"; then echo "$PYTHON"; return 0; fi
        echo "bootstrap: PYTHON=$PYTHON is not a Python >= 3.12 with the venv module" >&2
        return 1
    fi
    local cand path
    for cand in python3.13 python3.12 python3; do
        path=$(command -v "$cand" 2>/dev/null) || continue
        if is_recent_python "$path"; then echo "$path"; return 0; fi
    done
    if command -v pyenv >/dev/null 2>&1; then
        local v
        for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.(1[2-9]|[2-9][0-9])\.[0-9]+$' | sort -V -r); do
            path=$(PYENV_VERSION=$v pyenv which python3 2>/dev/null) || continue
            if is_recent_python "$path"; then echo "$path"; return 0; fi
        done
    fi
    return 1
}

if [ ! -x "$venv/bin/python" ] || ! is_recent_python "$venv/bin/python"; then
    if ! python=$(find_python); then
        cat >&2 <<'MSG'
bootstrap: no Python >= 3.12 found (tried $PYTHON, python3.13, python3.12, python3, pyenv).
Install one, then rerun:
  Debian/Ubuntu:  sudo apt-get install python3.12 python3.12-venv
  macOS:          brew install python@3.12
  pyenv:          pyenv install 3.12
or point PYTHON at an interpreter:  PYTHON=/path/to/python3.12 make test
MSG
        exit 1
    fi
    echo "bootstrap: creating $venv with $python ($("$python" --version 2>&1))"
    rm -rf "$venv"
    "$python" -m venv "$venv"
fi

glibc=$(ldd --version 2>/dev/null | head -n1 | grep -oE '[0-9]+\.[0-9]+$' || true)
case ",$extras," in
    *,acquisition,*)
        if [ -n "$glibc" ] && [ "$(printf '%s\n2.34\n' "$glibc" | sort -V | head -n1)" != "2.34" ]; then
            echo "bootstrap: glibc $glibc found; the DOLFINx wheel needs glibc >= 2.34" >&2
            exit 1
        fi ;;
esac

echo "bootstrap: installing ddenrich[$extras] into $venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    -c "$here/constraints.txt" -e "$here[$extras]"
"$venv/bin/python" - <<'PY'
import importlib.metadata as md
print("bootstrap: ddenrich", md.version("ddenrich"), "with numpy", md.version("numpy"),
      "h5py", md.version("h5py"), end="")
try:
    print(", dolfinx-solver-real", md.version("dolfinx-solver-real"))
except md.PackageNotFoundError:
    print()
PY
