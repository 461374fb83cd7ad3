# Sourced by scripts/bootstrap.sh (and its test): which Python builds the project's venv.
# Needs ROOT (the checkout). Standard tools only: it runs before any venv exists.
# The interpreters to choose from: every CPython >= 3.11 on PATH or in /usr/bin, as
# "seconds path" lines, PATH's python3 first, timed by scripts/pyspeed.py. Builds of one
# version differ: a distribution's optimised build runs a mission about a fifth faster
# than one built without profile-guided optimisation (README, "Which Python").
candidates() {
  local seen="" c exe t
  for c in python3 /usr/bin/python3 python3.13 python3.12 python3.11 \
    /usr/bin/python3.13 /usr/bin/python3.12 /usr/bin/python3.11; do
    command -v "$c" >/dev/null 2>&1 || continue
    exe="$("$c" -c 'import os, sys
if sys.version_info >= (3, 11): print(os.path.realpath(sys.executable))' 2>/dev/null)" || continue
    [ -n "$exe" ] || continue
    case " $seen " in *" $exe "*) continue ;; esac
    seen="$seen $exe"
    t="$("$exe" "$ROOT/scripts/pyspeed.py" 2>/dev/null)" || continue
    echo "$t $exe"
  done
}
# The fastest of them, unless it is less than 10 % faster than the first.
pick_python() {
  awk '{ exe = substr($0, index($0, " ") + 1) }
       NR == 1 { first = exe; ft = $1; best = exe; bt = $1; next }
       $1 < bt { best = exe; bt = $1 }
       END { if (NR == 0) exit 1; if (bt < 0.9 * ft) print best; else print first }'
}
