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
# Extras to install (scripts/test adds "ray" so the Ray executor is tested too).
EXTRAS="${MMTELEOP_EXTRAS:-dev}"
STAMP="$VENV/.mmteleop-installed"
HASH="$(sha256sum "$ROOT/pyproject.toml" | cut -d' ' -f1)"
WANT="$HASH $EXTRAS"
needs_install() {  # unless pyproject is unchanged and every wanted extra is installed
  [ -f "$STAMP" ] || return 0
  read -r have_hash have_extras < "$STAMP" || return 0
  [ "$have_hash" = "$HASH" ] || return 0
  for e in ${EXTRAS//,/ }; do
    case ",$have_extras," in *",$e,"*) ;; *) return 0 ;; esac
  done
  return 1
}
if needs_install; then
  echo "[bootstrap] installing mmteleop[$EXTRAS] and its dependencies into .venv"
  LOG="$(mktemp)"
  if ! "$VENV/bin/python" -m pip install -q -e "$ROOT[$EXTRAS]" >"$LOG" 2>&1; then
    grep -v "^WARNING: Location" "$LOG" >&2
    echo "[bootstrap] pip install failed" >&2
    exit 1
  fi
  rm -f "$LOG"
  "$VENV/bin/python" -c "import mmteleop, pinocchio" >/dev/null
  echo "$WANT" > "$STAMP"
fi
