#!/usr/bin/env bash
# Run the SocketCAN tier inside user-mode Linux, for hosts whose kernel has no vcan.
#
#   bash tests/socketcan/run_in_uml.sh [PYTEST ARGS…]      (as root; PYTHON=… picks the interpreter)
#   bash tests/socketcan/run_in_uml.sh --run COMMAND [ARGS…]   any command instead, e.g.
#        --run bench perf --transport socketcan:vcan0 (the interpreter's bin directory is on PATH)
#
# Debian's user-mode-linux package is a Linux kernel that runs as an ordinary process and
# ships vcan.ko. It boots with the host's filesystem as its root (hostfs), so the guest runs
# this checkout with the host's own Python and venv, unchanged. The guest's init script mounts
# proc and sysfs, loads can, can-raw, can-dev and vcan from the package's module tree, brings
# vcan0 up, runs pytest on the socketcan-marked tests, writes pytest's output and exit code
# into a scratch directory and powers off. This script then prints that output and exits
# with pytest's code (77 when user-mode Linux is not installed, 70 when the guest never ran
# pytest; the guest's console is printed then).
#
# Every system call of the guest is trapped by the host (about 1,500 CAN frames/s), so the
# tests of this tier are short. Needs: apt-get install user-mode-linux kmod can-utils.
set -euo pipefail

repo="$(cd "$(dirname "$0")/../.." && pwd)"
python="$(command -v "${PYTHON:-python}" || true)"
if [ -z "$python" ]; then
    echo "run_in_uml: no interpreter ${PYTHON:-python} (set PYTHON=path/to/venv/bin/python)" >&2
    exit 2
fi
# Made absolute, not resolved further: a venv's python finds its venv by the path it is run by.
case "$python" in /*) ;; *) python="$PWD/$python" ;; esac
uml="$(command -v linux.uml || true)"
if [ -z "$uml" ]; then
    echo "run_in_uml: linux.uml not found (Debian/Ubuntu: apt-get install user-mode-linux kmod can-utils)" >&2
    exit 77
fi
modules="$(ls -d /usr/lib/uml/modules/*/kernel 2>/dev/null | sort -V | tail -1)"
if [ -z "$modules" ] || [ ! -e "$modules/drivers/net/can/vcan.ko" ]; then
    echo "run_in_uml: no vcan.ko under /usr/lib/uml/modules (is user-mode-linux installed whole?)" >&2
    exit 77
fi
command=("$python" -m pytest -p no:cacheprovider --basetemp=@WORK@/pytest -v)
what="pytest"
if [ "${1:-}" = "--run" ]; then
    shift
    command=()
    what="${1:?run_in_uml: --run needs a command}"
elif [ "$#" -eq 0 ]; then
    set -- -m socketcan tests/socketcan tests/test_core_crossprocess.py
fi

work="$(mktemp -d /tmp/socketcan-uml.XXXXXX)"
trap 'rm -rf "$work"' EXIT
{
    echo '#!/bin/sh'
    printf 'export PATH=%q:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8\n' \
        "$(dirname "$python")"
    printf 'export TMPDIR=%q PYTHONPATH=%q PYTHONDONTWRITEBYTECODE=1\n' "$work" "$repo"
    printf 'work=%q\n' "$work"
    echo 'mount -t proc proc /proc && mount -t sysfs sysfs /sys'
    for module in net/can/can.ko net/can/can-raw.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do
        printf 'insmod %q >>"$work/setup.log" 2>&1\n' "$modules/$module"
    done
    echo 'if ip link add dev vcan0 type vcan >>"$work/setup.log" 2>&1 && ip link set up vcan0; then'
    printf '    cd %q &&' "$repo"
    for word in "${command[@]}" "$@"; do
        printf ' %q' "${word//@WORK@/$work}"
    done
    echo ' >"$work/pytest.out" 2>&1'
    echo '    echo $? >"$work/rc"'
    echo 'fi'
    echo 'sync; halt -f -p || poweroff -f || echo o >/proc/sysrq-trigger'
} >"$work/init.sh"
chmod +x "$work/init.sh"

echo "run_in_uml: booting linux.uml $("$uml" --version 2>/dev/null | head -1) (user-mode Linux, hostfs root) to run:" \
     "${command[*]:+pytest }$*"
start=$(date +%s)
# A guest that never powers off (it cannot, but a hung test could keep it) is stopped after 15 minutes.
# The kernel's own exit status is not the tests' (it may abort on its way down): the rc file is.
uml_status=0
(timeout 900 "$uml" mem=768M rootfstype=hostfs rw init="$work/init.sh" con0=fd:0,fd:1 con=null \
    </dev/null >"$work/console.log" 2>&1) 2>/dev/null || uml_status=$?
elapsed=$(( $(date +%s) - start ))
if [ ! -s "$work/rc" ]; then
    echo "run_in_uml: the guest did not run $what (linux.uml exit $uml_status after ${elapsed} s); its setup log and console:" >&2
    cat "$work/setup.log" "$work/console.log" >&2 2>/dev/null || true
    cat "$work/pytest.out" >&2 2>/dev/null || true
    exit 70
fi
cat "$work/pytest.out"
rc="$(cat "$work/rc")"
echo "run_in_uml: $what exited $rc inside user-mode Linux; boot, tests and power-off took ${elapsed} s"
exit "$rc"
