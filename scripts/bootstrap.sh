#!/usr/bin/env bash
# Shared set-up for scripts/up and scripts/test: a project venv with the package
# installed in editable mode. Re-installs only when pyproject.toml changes.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"

# candidates, pick_python: which Python builds the venv (README, Set-up).
# shellcheck source=scripts/python_choice.sh
source "$ROOT/scripts/python_choice.sh"

make_venv() {  # make_venv PY: a new venv in .venv (any old one goes) with an up-to-date pip
  rm -rf "$VENV"
  if ! "$1" -m venv "$VENV" 2>/dev/null; then
    rm -rf "$VENV"
    # Debian's pythons need the venv module from a separate package.
    command -v apt-get >/dev/null && [ "$(id -u)" = 0 ] || return 1
    local v
    v="$("$1" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
    apt-get update -qq && apt-get install -y -qq "python$v-venv" >/dev/null 2>&1 \
      && "$1" -m venv "$VENV" || { rm -rf "$VENV"; return 1; }
  fi
  "$VENV/bin/python" -m pip install -q --upgrade pip
}

if [ ! -x "$VENV/bin/python" ]; then
  if [ -n "${PYTHON:-}" ]; then
    if ! "$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
      echo "mmteleop needs Python >= 3.11 (PYTHON=$PYTHON is $("$PYTHON" --version 2>&1))" >&2
      exit 1
    fi
    PY="$PYTHON"
    FIRST="$PYTHON"
  else
    CHOICES="$(candidates)"
    if [ -z "$CHOICES" ]; then
      echo "mmteleop needs Python >= 3.11 (found: $(python3 --version 2>&1))" >&2
      exit 1
    fi
    PY="$(echo "$CHOICES" | pick_python)"
    FIRST="$(echo "$CHOICES" | head -1 | cut -d' ' -f2-)"
    if [ "$(echo "$CHOICES" | wc -l)" -gt 1 ]; then
      echo "[bootstrap] interpreters (scripts/pyspeed.py, s):"
      echo "$CHOICES" | sed 's/^/[bootstrap]   /'
    fi
  fi
  echo "[bootstrap] creating venv in .venv with $PY ($("$PY" --version 2>&1))"
  if ! make_venv "$PY"; then
    if [ "$PY" != "$FIRST" ] && make_venv "$FIRST"; then
      echo "[bootstrap] $PY could not make a venv; using $FIRST" >&2
      PY="$FIRST"
    else
      echo "could not create a venv with $PY: install its venv module (python3-venv)" >&2
      exit 1
    fi
  fi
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
install_project() {  # the project and its dependencies into .venv, quietly; the log on failure
  local log
  log="$(mktemp)"
  if "$VENV/bin/python" -m pip install -q -e "$ROOT[$EXTRAS]" >"$log" 2>&1 \
    && "$VENV/bin/python" -c "import mmteleop, pinocchio" >>"$log" 2>&1; then
    rm -f "$log"
    return 0
  fi
  grep -v "^WARNING: Location" "$log" >&2
  rm -f "$log"
  return 1
}
if needs_install; then
  echo "[bootstrap] installing mmteleop[$EXTRAS] and its dependencies into .venv"
  if ! install_project; then
    # A venv this run made with a faster interpreter than PATH's: PATH's gets a try.
    if [ -n "${FIRST:-}" ] && [ "${PY:-}" != "$FIRST" ]; then
      echo "[bootstrap] pip install failed with $PY; trying $FIRST" >&2
      make_venv "$FIRST" && install_project \
        || { echo "[bootstrap] pip install failed" >&2; exit 1; }
    else
      echo "[bootstrap] pip install failed" >&2
      exit 1
    fi
  fi
  echo "$WANT" > "$STAMP"
fi
