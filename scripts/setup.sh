#!/usr/bin/env bash
# Creates .venv (Python >= 3.12) and installs the project with everything it needs, once.
# Re-running is cheap: a stamp file records the pyproject.toml it installed.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python() {
  for cand in python3.12 python3.13 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      echo "$cand"; return
    fi
  done
  # pyenv's python3.12 shim refuses to run unless a version is selected: pick the newest 3.12/3.13.
  if command -v pyenv >/dev/null 2>&1; then
    local v
    for v in $(ls "$(pyenv root)/versions" 2>/dev/null | grep -E "^3\.1[23]\.[0-9]+$" | sort -V); do
      local py="$(pyenv root)/versions/$v/bin/python3"
      [ -x "$py" ] && { echo "$py"; return; }
    done
  fi
  echo "error: no Python >= 3.12 found; install one (e.g. 'pyenv install 3.12') and re-run" >&2
  exit 1
}

# System packages: ffmpeg (video decoding without warnings) and Debian's chromium (browser test).
need_apt=()
command -v ffmpeg >/dev/null 2>&1 || need_apt+=(ffmpeg)
[ -x /usr/bin/chromium ] || need_apt+=(chromium)
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "[setup] apt-get install ${need_apt[*]}"
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "[setup] warning: missing ${need_apt[*]} (not root: install them yourself for the browser test / ffmpeg)" >&2
  fi
fi

if [ ! -x .venv/bin/python ]; then
  py=$(find_python)
  echo "[setup] creating .venv with $($py --version)"
  "$py" -m venv .venv
fi
stamp=.venv/.p3po-installed
if [ ! -f "$stamp" ] || ! cmp -s pyproject.toml "$stamp"; then
  echo "[setup] installing lerobot_policy_p3po[dev] (first time: ~3 minutes, ~6 GB)"
  .venv/bin/pip install -q --upgrade pip
  .venv/bin/pip install -q -e ".[dev]"
  # gym-xarm pins mujoco<3 and is broken on gymnasium 1.x; we only need its MJCF scene assets.
  .venv/bin/pip install -q --no-deps gym-xarm==0.1.1
  cp pyproject.toml "$stamp"
fi
