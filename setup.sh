#!/usr/bin/env bash
# Set up rcrm-harness on a fresh Linux machine (no GPU needed):
#   ./setup.sh          Debian's Mesa for offscreen rendering + .venv with rcrm-harness (scripted/zero/random backbones)
#   ./setup.sh --all    also every extra (LeRobot, OpenVLA-OFT, Ray, test tools) and the test-only Debian packages
# Idempotent: packages already there are not reinstalled. RCRM_VENV chooses the venv folder (default .venv).
set -euo pipefail
cd "$(dirname "$0")"

mode=core
[ "${1:-}" = "--all" ] && mode=all
venv="${RCRM_VENV:-.venv}"

# Debian packages: every line of .ci/apt-packages.txt; lines marked "# test" only with --all.
wanted=()
while IFS= read -r line; do
  name="${line%%#*}"; name="$(echo "$name" | xargs)"
  [ -z "$name" ] && continue
  if [[ "$line" == *"# test"* ]] && [ "$mode" != all ]; then continue; fi
  wanted+=("$name")
done < .ci/apt-packages.txt
missing=()
for p in "${wanted[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  if [ "$(id -u)" -eq 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO="sudo"; else SUDO="none"; fi
  if [ "$SUDO" = none ] || ! command -v apt-get >/dev/null; then
    echo "setup.sh: please install these Debian packages, then rerun: ${missing[*]}" >&2
    exit 2
  fi
  echo "setup.sh: installing Debian packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

python=""
for candidate in python3.11 python3; do
  if command -v "$candidate" >/dev/null && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    python="$candidate"; break
  fi
done
if [ -z "$python" ]; then
  echo "setup.sh: rcrm-harness needs Python 3.11 (lerobot 0.4.x and the pinned LIBERO stack); none found" >&2
  exit 2
fi
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
if [ "$mode" = all ]; then extras="[all]"; else extras=""; fi
echo "setup.sh: installing rcrm-harness$extras into $venv"
"$venv/bin/python" -m pip install -q -e ".$extras"
if [ "$mode" = all ]; then
  # The tests' reference for OpenPI's wire format and image preprocessing. Its numpy < 2 pin conflicts with
  # lerobot's stack (see the openpi extra in pyproject.toml); its code runs on numpy 2, and what it needs
  # (msgpack, websockets, pillow) comes with the openpi extra.
  "$venv/bin/python" -m pip install -q --no-deps "openpi-client==0.1.2"
fi
echo "setup.sh: ready ($("$venv/bin/rcrm-harness" --version))"
