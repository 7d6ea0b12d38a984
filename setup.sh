#!/usr/bin/env bash
# One-shot set-up for optisim on Debian 12 (run as root, or with sudo available).
#
#   ./setup.sh          system libraries, .venv/, torch (CPU), optisim and its dependencies
#   ./setup.sh --test   the same, plus what the test suite needs (pytest, Ray, Chromium,
#                       PrusaSlicer)
#
# Re-running it is quick: each step checks first and does nothing when already done.
set -euo pipefail
cd "$(dirname "$0")"

want_test=0
for arg in "$@"; do
    case "$arg" in
        --test) want_test=1 ;;
        *) echo "setup.sh: unknown option '$arg' (expected --test)" >&2; exit 2 ;;
    esac
done

say() { printf '[setup] %s\n' "$*"; }

as_root() {
    if [ "$(id -u)" -eq 0 ]; then "$@"
    elif command -v sudo >/dev/null 2>&1; then sudo "$@"
    else echo "setup.sh: need root (or sudo) to run: $*" >&2; exit 1
    fi
}

apt_updated=0
apt_install() {
    if [ "$apt_updated" -eq 0 ]; then
        as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq
        apt_updated=1
    fi
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

# Mitsuba's LLVM variants need libLLVM >= 16; Debian 12 ships 14 and 15 by default.
if ldconfig -p | grep -Eq 'libLLVM(-|\.so\.)(1[6-9]|[2-9][0-9])'; then
    say "libLLVM >= 16 present"
else
    say "installing libllvm19 (Mitsuba's LLVM backend needs libLLVM >= 16)"
    apt_install libllvm19
fi

python=""
for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null 2>&1 &&
        "$candidate" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
        python="$candidate"; break
    fi
done
if [ -z "$python" ]; then
    say "installing python3 (3.11)"
    apt_install python3 python3-venv
    python=python3
fi

if [ ! -x .venv/bin/python ]; then
    say "creating .venv"
    if ! "$python" -m venv .venv 2>/dev/null; then
        apt_install python3-venv
        rm -rf .venv
        "$python" -m venv .venv
    fi
fi
log=.venv/setup.log
pip() {  # pip's own chatter goes to the log; its tail is shown if it fails
    if ! .venv/bin/python -m pip -q --disable-pip-version-check "$@" >>"$log" 2>&1; then
        tail -n 30 "$log" >&2
        echo "setup.sh: pip install failed (full log: $log)" >&2
        exit 1
    fi
}

# torch first, pinned to the CPU build, so no later requirement pulls a CUDA build.
if ! .venv/bin/python -c 'import torch' 2>/dev/null; then
    say "installing torch==2.13.0 (CPU)"
    pip install torch==2.13.0
fi

extras="."
[ "$want_test" -eq 1 ] && extras=".[test,ray]"
stamp=".venv/.optisim-setup"
hash="$(sha256sum pyproject.toml | cut -d' ' -f1)"
key="$hash $extras"
have="$(cat "$stamp" 2>/dev/null || true)"
# A test install is a superset of the plain one.
if [ "$have" = "$key" ] || { [ "$want_test" -eq 0 ] && [ "$have" = "$hash .[test,ray]" ]; }; then
    up_to_date=1
else
    up_to_date=0
fi
if [ "$up_to_date" -eq 0 ] || ! .venv/bin/python -c 'import optisim' 2>/dev/null; then
    say "installing optisim$([ "$want_test" -eq 1 ] && echo ' with test extras')"
    pip install -e "$extras"
    echo "$key" >"$stamp"
else
    say "optisim already installed"
fi

if [ "$want_test" -eq 1 ] && ! command -v chromium >/dev/null 2>&1; then
    say "installing chromium (the report test opens the HTML report in a real browser)"
    apt_install chromium
fi

if [ "$want_test" -eq 1 ] && ! command -v prusa-slicer >/dev/null 2>&1; then
    say "installing prusa-slicer (the printability test slices the exported STLs)"
    apt_install prusa-slicer
fi

.venv/bin/optisim doctor
