#!/usr/bin/env bash
# Installs the Debian libraries the Python stack loads at run time, when missing:
#   libosmesa6    - pyrender's headless (OSMesa) OpenGL context
#   libusb-1.0-0  - needed to import open3d
# As root it uses apt-get; otherwise it prints the exact command and exits 2.
set -euo pipefail
pkgs=(libosmesa6 libusb-1.0-0)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ]; then
  echo "error: missing system packages ${missing[*]}; install them with: sudo apt-get install -y ${missing[*]}" >&2
  exit 2
fi
echo "installing system packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
