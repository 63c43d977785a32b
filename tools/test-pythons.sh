#!/usr/bin/env bash
# `make test-pythons`: a venv per CPython found (default 3.11 3.12 3.13) under .venvs/,
# the package installed into it as a user would (not editable) with the demo's and the
# tests' extras, then pytest (by default its fast part, -m "not slow") on each.
#   PYTHONS="3.12 3.13" PYTEST_ARGS="-q" tools/test-pythons.sh     # other set / whole suite
# An interpreter is `python3.X` on PATH if it runs, else pyenv's newest 3.X.* if pyenv is
# there. Exit status: non-zero if any suite failed; interpreters not found are reported.
set -uo pipefail
cd "$(dirname "$0")/.."

PYTHONS=${PYTHONS:-3.11 3.12 3.13}
PYTEST_ARGS=${PYTEST_ARGS:-'-q -m "not slow"'}
EXTRAS=${EXTRAS:-sim,plots,dev,ray,bags,kinect}

find_python() {  # $1 = 3.X -> path of a working interpreter, or nothing
    local v=$1 py
    py=$(command -v "python$v" 2>/dev/null) && "$py" -c 'pass' 2>/dev/null && { echo "$py"; return; }
    if command -v pyenv >/dev/null 2>&1; then
        py=$(ls -d "$(pyenv root)"/versions/"$v".*/bin/python"$v" 2>/dev/null | sort -V | tail -n 1)
        [ -n "$py" ] && "$py" -c 'pass' 2>/dev/null && echo "$py"
    fi
}

mkdir -p .venvs
summary=()
status=0
for v in $PYTHONS; do
    py=$(find_python "$v")
    if [ -z "$py" ]; then
        summary+=("python$v: not found")
        continue
    fi
    venv=.venvs/py$v
    log=.venvs/py$v.log
    echo "== python$v ($py, $("$py" -c 'import platform; print(platform.python_version())')) -> $venv, log $log"
    {
        [ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
        "$venv/bin/python" -m pip install -q ".[$EXTRAS]" &&
            "$venv/bin/python" -m pip install -q --force-reinstall --no-deps .
    } >"$log" 2>&1
    if [ $? -ne 0 ]; then
        summary+=("python$v: install FAILED (see $log)")
        status=1
        continue
    fi
    # the tests import the installed copy: src/ is not on sys.path (tests/ adds only itself)
    "$venv/bin/python" -c 'import palletrack; print("palletrack from", palletrack.__file__)' >>"$log" 2>&1
    eval "MPLBACKEND=Agg \"$venv/bin/python\" -m pytest $PYTEST_ARGS" 2>&1 | tee -a "$log" | tail -n 3
    rc=${PIPESTATUS[0]}
    last=$(grep -E '(passed|failed|error|no tests ran)' "$log" | tail -n 1)
    if [ "$rc" -ne 0 ]; then status=1; summary+=("python$v: FAILED: $last"); else summary+=("python$v: ok: $last"); fi
done

echo
echo "test-pythons ($PYTEST_ARGS):"
printf '  %s\n' "${summary[@]}"
exit $status
