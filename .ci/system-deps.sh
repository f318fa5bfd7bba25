#!/usr/bin/env bash
# Debian packages the test-suite needs; installs only what is missing.
set -euo pipefail
need=()
for pkg in chromium libosmesa6; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
# A compose implementation validates docker/compose.yaml (tests/test_compose.py): the docker compose plugin
# where it works, else Debian's docker-compose (1.29; without its recommended container engine).
compose=()
if ! docker compose version >/dev/null 2>&1 && ! command -v docker-compose >/dev/null 2>&1; then
  compose=(docker-compose)
fi
if [ $((${#need[@]} + ${#compose[@]})) -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    echo "missing system packages: ${need[*]} ${compose[*]} (run as root or apt-get install them)" >&2
    exit 1
  fi
  apt-get update -qq
  if [ ${#need[@]} -gt 0 ]; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
  fi
  if [ ${#compose[@]} -gt 0 ]; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${compose[@]}" >/dev/null
  fi
fi
