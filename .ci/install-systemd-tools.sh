#!/bin/sh
# What tests/test_systemd_*.py need on Debian 12 (bookworm): systemd-analyze (package systemd) for
# `verify`, `security --offline` and `syscall-filter`, and libseccomp2 for the ExecStart sandbox test.
# Idempotent: installs only what is missing. CI runs it as root.
set -eu
missing=""
command -v systemd-analyze >/dev/null 2>&1 || missing="$missing systemd"
ldconfig -p 2>/dev/null | grep -q 'libseccomp\.so\.2' || missing="$missing libseccomp2"
if [ -z "$missing" ]; then
    echo "install-systemd-tools: systemd-analyze and libseccomp2 already present"
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
# shellcheck disable=SC2086
apt-get install -y -qq --no-install-recommends $missing
systemd-analyze --version | head -n 1
