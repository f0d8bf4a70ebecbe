#!/usr/bin/env bash
# One-time (idempotent) set-up on a fresh Debian machine: a virtualenv in .venv, the package with
# every extra (wheels only: no system library is needed), and the compiled kernels. Re-running
# is cheap: pip is skipped while pyproject.toml is unchanged since the last successful install,
# and the kernels load from their cache (a few seconds; compiling them on a fresh clone takes
# about a minute).
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
stamp=.venv/.sq-retrieval-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    .venv/bin/python -m pip install -q --upgrade pip >/dev/null
    .venv/bin/python -m pip install -q -e ".[all]"
    echo "$want" > "$stamp"
fi

.venv/bin/python -m perception._warmup
.venv/bin/python -c "from retrieval.planning._cspace import warm_up; warm_up()"
