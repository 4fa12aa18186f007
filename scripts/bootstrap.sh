#!/usr/bin/env bash
# Set up everything omnibench needs on a fresh machine; safe to re-run.
#  - Debian's libllvm19 (Dr.Jit's LLVM backend crashes with Debian 12's default
#    libLLVM 15), installed with apt when running as root and no libLLVM >= 16
#    is present; otherwise a warning (rendering then falls back to scalar_rgb).
#  - Debian's python3-mrcal (the mrcal-* methods), with apt when running as root.
#  - .venv with Python 3.11 or 3.12 and the package (editable) with its
#    dependencies from pyproject.toml at the versions pinned in constraints.txt,
#    reinstalled when either file changes (refresh the pins with `make lock`).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}

have_llvm() {
  local f
  for f in /usr/lib/*-linux-gnu/libLLVM.so.1[6-9]* /usr/lib/*-linux-gnu/libLLVM.so.[2-9][0-9]* \
           /usr/lib/*-linux-gnu/libLLVM-1[6-9]*.so* /usr/lib/llvm-1[6-9]/lib/libLLVM*.so*; do
    [ -e "$f" ] && return 0
  done
  return 1
}
if ! have_llvm; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "bootstrap: installing libllvm19 (Debian) for Dr.Jit's LLVM backend"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq || true
    apt-get install -y -qq libllvm19 >/dev/null || echo "bootstrap: warning: apt-get install libllvm19 failed; rendering will use scalar_rgb (slow)"
  else
    echo "bootstrap: warning: no libLLVM >= 16 and not root: install libllvm19 (or set DRJIT_LIBLLVM_PATH); rendering will use scalar_rgb (slow)"
  fi
fi

# Debian's python3-mrcal for the mrcal-* peer methods (imported by /usr/bin/python3
# in a subprocess, not by the venv); without it those methods fail with the reason.
if ! /usr/bin/python3 -c "import mrcal" >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "bootstrap: installing python3-mrcal (Debian) for the mrcal-* methods"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -qq python3-mrcal >/dev/null 2>&1 \
      || { apt-get update -qq || true; apt-get install -y -qq python3-mrcal >/dev/null; } \
      || echo "bootstrap: warning: apt-get install python3-mrcal failed; the mrcal-* methods will report mrcal unavailable"
  else
    echo "bootstrap: note: /usr/bin/python3 cannot import mrcal and not root: the mrcal-* methods will report mrcal unavailable"
  fi
fi

# headless Chromium: tests/test_report.py opens report.html in it
if ! command -v chromium >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "bootstrap: installing chromium (Debian) for the report test"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1 \
    || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1; } \
    || echo "bootstrap: warning: could not install chromium; the HTML report test will be skipped"
fi

PY=""
for cand in python3.11 python3.12 python3; do
  if command -v "$cand" >/dev/null && "$cand" -c 'import sys; sys.exit(not ((3, 11) <= sys.version_info[:2] < (3, 13)))' 2>/dev/null; then
    PY=$cand; break
  fi
done
[ -n "$PY" ] || { echo "bootstrap: need Python 3.11 or 3.12" >&2; exit 1; }

if [ ! -x "$VENV/bin/python" ]; then
  echo "bootstrap: creating $VENV with $("$PY" --version)"
  "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.omnibench-installed"
# OMNIBENCH_UNPINNED=1 (make lock): the newest versions pyproject.toml allows, not constraints.txt's
CONSTRAINTS=(-c constraints.txt)
[ -n "${OMNIBENCH_UNPINNED:-}" ] && CONSTRAINTS=()
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ] || [ constraints.txt -nt "$STAMP" ]; then
  echo "bootstrap: installing omnibench and its dependencies into $VENV${CONSTRAINTS:+ (pinned by constraints.txt)}"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip 2>/dev/null || true
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check "${CONSTRAINTS[@]}" -e . 2>&1 \
    | grep -v "^WARNING: Location" || true
  "$VENV/bin/python" -c "import omnibench.bench.cli, mitsuba, cv2.omnidir" || { echo "bootstrap: install failed" >&2; exit 1; }
  touch "$STAMP"
fi
