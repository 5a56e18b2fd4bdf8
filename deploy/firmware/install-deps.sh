#!/usr/bin/env bash
# Install the AVR toolchain and simavr for building and testing the FCB firmware.
# Idempotent: does nothing when every package is already installed.
# Usage: bash deploy/firmware/install-deps.sh   (as root, or with sudo available)
set -euo pipefail

PKGS=(make gcc gcc-avr avr-libc binutils-avr simavr libsimavr-dev avrdude)

missing=()
for p in "${PKGS[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done

if [ ${#missing[@]} -eq 0 ]; then
    echo "install-deps: all present (${PKGS[*]})"
    exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo -n"; fi  # never wait for a password (CI has no tty)

echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update
$SUDO apt-get install -y "${PKGS[@]}"
