# Sourced by scripts/serve, scripts/riskpricing and scripts/test: `ensure_venv [EXTRAS]` sets up
# .venv in the repository root (first run) and installs the package in it, editable, with the
# given extras (e.g. dev). The install is skipped when it is up to date: after a successful
# install a copy of pyproject.toml is kept as .venv/.installed-pyproject[-EXTRAS], and while
# pyproject.toml is byte for byte that copy nothing needs installing again (the code itself is
# installed editable, so only pyproject.toml's dependencies and entry points can go stale).
# An install with extras serves a plain one too. Changing pyproject.toml (or deleting the copy)
# reinstalls on the next run. pip's output goes to standard error, so a command's standard
# output stays its own.

ensure_venv() {
    local root extras stamp spec installed
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    extras="${1:-}"
    stamp="$root/.venv/.installed-pyproject${extras:+-$extras}"
    spec="$root${extras:+[$extras]}"
    if [ ! -x "$root/.venv/bin/python" ]; then
        "${PYTHON:-python3}" -m venv "$root/.venv" >&2
    fi
    local up_to_date=("$stamp")  # a plain install is up to date when any install is
    if [ -z "$extras" ]; then
        up_to_date=("$root"/.venv/.installed-pyproject*)
    fi
    if [ -x "$root/.venv/bin/riskpricing" ]; then
        for installed in "${up_to_date[@]}"; do
            if cmp -s "$root/pyproject.toml" "$installed"; then
                return 0
            fi
        done
    fi
    "$root/.venv/bin/python" -m pip install --quiet --upgrade pip >&2
    "$root/.venv/bin/python" -m pip install --quiet -e "$spec" >&2
    cp "$root/pyproject.toml" "$stamp"
}
