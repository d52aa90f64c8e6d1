#!/usr/bin/env bash
# The test matrix: the whole suite on each supported Blender release, as the bpy module from the
# package index, each in its own virtual environment made from requirements/bpy-<leg>.txt.
#
#   bash scripts/matrix.sh [LEG ...] [-- PYTEST_ARGS ...]     (make test-matrix, make test-4.2, ...)
#
# LEG is one of 4.2 4.5 5.0 5.3 (all when none is given). bpy 4.2–5.0 need Python 3.11, bpy 5.1+
# Python 3.13: each interpreter is looked for under pyenv first, then on PATH (PY311/PY313 override
# both); a leg whose interpreter is missing is skipped with one line saying so. Exits non-zero
# when any leg that ran failed (pytest's exit 5, "no tests ran", counts as a failure).
set -uo pipefail
cd "$(dirname "$0")/.."

ALL_LEGS="4.2 4.5 5.0 5.3"
legs=()
pytest_args=()
while [ $# -gt 0 ]; do
    case "$1" in
        --) shift; pytest_args=("$@"); break ;;
        *) legs+=("$1"); shift ;;
    esac
done
[ ${#legs[@]} -eq 0 ] && read -r -a legs <<<"$ALL_LEGS"
NEWEST_REQUESTED=0
[ "${legs[*]}" = "newest" ] && NEWEST_REQUESTED=1
[ ${#pytest_args[@]} -eq 0 ] && pytest_args=(-q)

python_version_for() {  # the CPython that bpy <leg> is built for
    case "$1" in
        4.2|4.5|5.0) echo 3.11 ;;
        *) echo 3.13 ;;
    esac
}

works() {  # works PYTHON X.Y: PYTHON runs and is CPython X.Y
    [ -n "$1" ] && "$1" -c "import sys; sys.exit(0 if '%d.%d' % sys.version_info[:2] == '$2' else 1)" >/dev/null 2>&1
}

find_python() {  # find_python X.Y: prints a working interpreter path, or nothing
    local want="$1" override="" candidate prefix
    case "$want" in 3.11) override="${PY311:-}" ;; 3.13) override="${PY313:-}" ;; esac
    if [ -n "$override" ]; then works "$override" "$want" && echo "$override"; return; fi
    if command -v pyenv >/dev/null 2>&1; then
        # newest installed X.Y.* first; `pyenv prefix` gives its directory
        for candidate in $(pyenv versions --bare 2>/dev/null | grep -E "^${want//./\\.}\.[0-9]+$" | sort -t. -k3,3nr); do
            prefix="$(pyenv prefix "$candidate" 2>/dev/null)" || continue
            if works "$prefix/bin/python$want" "$want"; then echo "$prefix/bin/python$want"; return; fi
        done
    fi
    for candidate in "python$want" "/usr/bin/python$want" "/usr/local/bin/python$want"; do
        if works "$candidate" "$want"; then command -v "$candidate"; return; fi
    done
}

make_venv() {  # make_venv LEG PYTHON: (re)creates .venv-LEG when its pins changed
    local leg="$1" python="$2" venv=".venv-$1" req="requirements/bpy-$1.txt"
    local stamp="$venv/.installed"
    if [ -f "$stamp" ] && [ "$stamp" -nt "$req" ] && [ "$stamp" -nt requirements/common.txt ] \
        && [ "$stamp" -nt requirements.txt ]; then
        return 0
    fi
    echo "matrix: $leg: installing $req into $venv with $python"
    rm -rf "$venv"
    "$python" -m venv "$venv" \
        && "$venv/bin/python" -m pip install --quiet --upgrade pip \
        && "$venv/bin/python" -m pip install --quiet -r "$req" \
        && touch "$stamp"
}

if [ "$NEWEST_REQUESTED" = 1 ]; then  # `make test`: the newest release this machine can run
    legs=(5.0)
    for leg in $(tr ' ' '\n' <<<"$ALL_LEGS" | sort -t. -k1,1nr -k2,2nr); do
        if [ -n "$(find_python "$(python_version_for "$leg")")" ]; then legs=("$leg"); break; fi
    done
    echo "matrix: newest release with its Python here: ${legs[0]}"
fi

declare -A result seconds
status=0
total_passed=0 total_failed=0 total_skipped=0
for leg in "${legs[@]}"; do
    if [ ! -f "requirements/bpy-$leg.txt" ]; then
        echo "matrix: unknown leg '$leg' (known: $ALL_LEGS)"; status=1; continue
    fi
    want="$(python_version_for "$leg")"
    python="$(find_python "$want")"
    if [ -z "$python" ]; then
        echo "matrix: $leg: SKIPPED: no Python $want found (pyenv or PATH; set PY${want//./}=/path/to/python$want)"
        result[$leg]="skipped (no Python $want)"; seconds[$leg]=0
        continue
    fi
    start=$SECONDS
    if ! make_venv "$leg" "$python"; then
        echo "matrix: $leg: FAILED to install requirements/bpy-$leg.txt"
        result[$leg]="install failed"; seconds[$leg]=$((SECONDS - start)); status=1
        continue
    fi
    installed=$((SECONDS - start))
    bpy_version="$(".venv-$leg/bin/python" -c 'import bpy; print(bpy.app.version_string)' 2>/dev/null | tail -n1)"
    echo "matrix: $leg: Blender ${bpy_version:-?} on $(".venv-$leg/bin/python" -V 2>&1): pytest ${pytest_args[*]}"
    log="$(mktemp)"
    tstart=$SECONDS
    ".venv-$leg/bin/python" -m pytest "${pytest_args[@]}" 2>&1 | tee "$log"
    code=${PIPESTATUS[0]}
    seconds[$leg]=$((SECONDS - tstart))
    summary="$(grep -E '(^|= )[0-9]+ (passed|failed|errors?|skipped|deselected|tests? collected)|no tests ran' "$log" \
        | tail -n1 | sed -E 's/^=+ //; s/ =+$//')"
    rm -f "$log"
    count() { grep -oE "[0-9]+ $1" <<<"$summary" | grep -oE '^[0-9]+' || echo 0; }
    total_passed=$((total_passed + $(count passed)))
    total_failed=$((total_failed + $(count failed) + $(count error)))
    total_skipped=$((total_skipped + $(count skipped)))
    [ "$code" -ne 0 ] && [ "$(count failed)" -eq 0 ] && [ "$(count error)" -eq 0 ] && total_failed=$((total_failed + 1))
    if [ "$code" -ne 0 ]; then status=1; result[$leg]="FAILED (exit $code): $summary"
    else result[$leg]="ok: $summary"; fi
    [ "$installed" -gt 1 ] && result[$leg]+=" (+${installed}s install)"
done

echo "matrix summary:"
for leg in "${legs[@]}"; do
    [ -n "${result[$leg]:-}" ] && printf '  Blender %-4s %5ss  %s\n' "$leg" "${seconds[$leg]}" "${result[$leg]}"
done
# one plain closing line for all legs (a leg that exited non-zero without a failed test counts one)
echo "matrix: $total_passed passed, $total_failed failed, $total_skipped skipped"
exit $status
