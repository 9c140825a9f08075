#!/usr/bin/env bash
# Install the Debian packages the tests use, when running as root; otherwise say what is
# missing (the tests that need them skip with the reason printed).
set -u
need=()
command -v cyclictest >/dev/null 2>&1 || need+=(rt-tests)
command -v qemu-system-x86_64 >/dev/null 2>&1 || need+=(qemu-system-x86)
command -v busybox >/dev/null 2>&1 || need+=(busybox-static)
command -v candump >/dev/null 2>&1 || need+=(can-utils)
command -v mbpoll >/dev/null 2>&1 || need+=(mbpoll)
command -v tshark >/dev/null 2>&1 || need+=(tshark)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ]; then
    echo "sysdeps: not root, not installing ${need[*]}; tests that need them will be skipped"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "sysdeps: no apt-get, not installing ${need[*]}; tests that need them will be skipped"
    exit 0
fi
echo "sysdeps: installing ${need[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null && apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null \
    || echo "sysdeps: apt-get failed for ${need[*]}; tests that need them will be skipped"
exit 0
