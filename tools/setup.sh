#!/usr/bin/env bash
# Idempotent development setup: Debian packages (when root), .venv, the project with all its groups.
# A second run with nothing changed takes about a second.
set -euo pipefail
cd "$(dirname "$0")/.."

# The one list of Debian packages the project needs (DEVELOPERS.md repeats it for people).
APT_PACKAGES=(gcc-avr avr-libc binutils-avr arduino-core-avr simavr libsimavr-dev libelf-dev avrdude nlohmann-json3-dev
    chromium chromium-driver)  # the last two: the browser view's real-browser test (node and npm: tools/build_view.sh)

missing=()
installed=$(dpkg-query -W -f='${db:Status-Status} ${Package}\n' "${APT_PACKAGES[@]}" 2>/dev/null || true)
for pkg in "${APT_PACKAGES[@]}"; do
    grep -qx "installed $pkg" <<<"$installed" || missing+=("$pkg")
done
if ((${#missing[@]})); then
    if [ "$(id -u)" = 0 ]; then
        echo "setup: installing Debian packages: ${missing[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
    else
        echo "setup: missing Debian packages. Run:" >&2
        echo "    sudo apt-get install -y ${missing[*]}" >&2
        exit 1
    fi
fi

PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv with $($PYTHON --version)"
    "$PYTHON" -m venv .venv
fi

# Reinstall only when the project's dependency list changed.
want=$(sha256sum pyproject.toml | cut -c1-16)
stamp=.venv/.shapesense-setup
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "setup: installing shapesense with [train,dev,view] into .venv"
    .venv/bin/python -m pip install -q --upgrade "pip>=24"
    # pip byte-compiles what it installs on one core (45 of its 68 s here); compileall does it on every core
    # (27 s), so a fresh clone's setup takes about 20 s less and every module still has its bytecode
    .venv/bin/python -m pip install -q --no-compile -e '.[train,dev,view]'
    .venv/bin/python -m compileall -q -j 0 .venv/lib/python*/site-packages >/dev/null || true
    echo "$want" >"$stamp"
fi
bash tools/build_view.sh
echo "setup: ok"
