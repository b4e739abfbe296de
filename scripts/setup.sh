#!/usr/bin/env bash
# Installs what jointfree needs on Debian 12, skipping what is already there.
# Safe to run twice; needs root or sudo for the system packages.
set -euo pipefail

packages=(build-essential pkg-config libopencv-dev clang libclang-dev
          mesa-vulkan-drivers libvulkan1 libfontconfig1-dev)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

sudo_cmd=""
if [ "$(id -u)" -ne 0 ]; then sudo_cmd="sudo"; fi

if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  $sudo_cmd apt-get update -qq
  $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "setup: system packages present" >&2
fi

# The Rust toolchain: rustup's stable, only when cargo is absent.
if ! command -v cargo >/dev/null 2>&1 && [ ! -x "$HOME/.cargo/bin/cargo" ]; then
  echo "setup: installing the Rust toolchain with rustup" >&2
  if ! command -v curl >/dev/null 2>&1; then
    $sudo_cmd apt-get install -y -qq --no-install-recommends curl ca-certificates
  fi
  curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh -s -- -y --profile minimal
  echo "setup: run 'source \$HOME/.cargo/env' (or open a new shell) before cargo" >&2
fi
