#!/usr/bin/env bash
# Shared set-up for scripts/up and scripts/test: a project venv with the package
# installed in editable mode. Re-installs only when pyproject.toml changes.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"

if ! "$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
  echo "mmteleop needs Python >= 3.11 (found: $("$PY" --version 2>&1))" >&2
  exit 1
fi
if [ ! -x "$VENV/bin/python" ]; then
  echo "[bootstrap] creating venv in .venv"
  if ! "$PY" -m venv "$VENV" 2>/dev/null; then
    # Debian's python3 needs the venv module from a separate package.
    if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
      apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
      "$PY" -m venv "$VENV"
    else
      echo "could not create a venv: install python3-venv" >&2; exit 1
    fi
  fi
  "$VENV/bin/python" -m pip install -q --upgrade pip
fi
STAMP="$VENV/.mmteleop-installed"
WANT="$(sha256sum "$ROOT/pyproject.toml" | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  echo "[bootstrap] installing mmteleop and its dependencies into .venv"
  "$VENV/bin/python" -m pip install -q -e "$ROOT[dev]" 2>&1 | grep -v "^WARNING: Location" || true
  "$VENV/bin/python" -c "import mmteleop, pinocchio" >/dev/null
  echo "$WANT" > "$STAMP"
fi
