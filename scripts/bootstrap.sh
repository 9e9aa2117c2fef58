#!/usr/bin/env bash
# One idempotent set-up for a fresh Debian 12 machine (run as root, or with sudo available):
#   1. the apt packages in scripts/apt-packages.txt that are not installed yet;
#   2. the virtual environment .venv with the exact versions of requirements.lock.
# A second run checks both and changes nothing (a stamp holds the hash of what .venv was built from).
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
while read -r pkg _; do
  [[ -z "$pkg" || "$pkg" == \#* ]] && continue
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done < scripts/apt-packages.txt
if ((${#missing[@]})); then
  echo "bootstrap: installing apt packages: ${missing[*]}"
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

python=${NETCATCH_PYTHON:-/usr/bin/python3}
stamp=.venv/.netcatch-bootstrap
want=$(cat requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x .venv/bin/netcatch ]; then
  exit 0
fi
echo "bootstrap: building .venv from requirements.lock (python: $python)"
[ -x .venv/bin/python ] || "$python" -m venv .venv
# PIP_CONSTRAINT pins the build backend (setuptools) too, not only the runtime packages.
export PIP_CONSTRAINT="$PWD/requirements.lock" PIP_DISABLE_PIP_VERSION_CHECK=1
.venv/bin/python -m pip install -q "pip==$(sed -n 's/^pip==//p' requirements.lock)"
.venv/bin/python -m pip install -q -e '.[dev]'
echo "$want" > "$stamp"
echo "bootstrap: .venv ready"
