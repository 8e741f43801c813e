#!/bin/sh
# PID 1 of the User-Mode Linux guest (started by tests/uml/guest.py).
#
# Usage (as init, through the per-run wrapper the host writes):
#     /bin/sh guest_init.sh RUN_DIR
#
# The host's root file system is the guest's root, read-only (hostfs), so the
# project and its .venv are visible at the same paths. RUN_DIR is this run's
# writable host folder: it holds the request (env.sh, command.sh, ifaces,
# mounts: further host folders to mount writable, and modules: guest kernel
# modules to load besides the CAN ones) and receives the answer:
#     stage       the step the guest reached (boot, modules, vcan, command, done)
#     init.log    this script's own output (mounts, modprobe, ip)
#     output      the command's stdout and stderr
#     exit_code   the command's exit status, written last (atomically)
# linux.uml itself always exits 0, so exit_code is the only verdict; a missing
# exit_code means the guest failed before or while running the command.
# Whatever happens, the script ends by powering the guest off.

PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export PATH
RUN="$1"

poweroff() {
    sync
    echo o > /proc/sysrq-trigger
    # PID 1 must not exit (the kernel would panic); the power-off is asynchronous.
    while :; do sleep 1; done
}

fail() {
    echo "guest_init: $*" >&2
    [ -w "$RUN" ] && echo "guest_init: $*" > "$RUN/failure"
    poweroff
}

mount -t proc proc /proc || fail "mount proc"
mount -t sysfs sysfs /sys || fail "mount sysfs"
mount -t tmpfs -o mode=0755 tmpfs /run || fail "mount tmpfs on /run"
mountpoint -q /dev || mount -t devtmpfs devtmpfs /dev || fail "mount devtmpfs"
mkdir -p /dev/shm && mount -t tmpfs -o mode=1777 tmpfs /dev/shm || fail "mount /dev/shm"
mount -t hostfs -o "$RUN" none "$RUN" || fail "mount hostfs $RUN"
[ -w "$RUN" ] || fail "$RUN is not writable"
# More writable host folders the caller asked for (e.g. a persistent numba cache).
for dir in $(cat "$RUN/mounts"); do
    mount -t hostfs -o "$dir" none "$dir" || fail "mount hostfs $dir"
done

exec >> "$RUN/init.log" 2>&1
echo boot > "$RUN/stage"
echo "guest_init: uptime $(cut -d' ' -f1 /proc/uptime) s, kernel $(uname -r)"

# The guest kernel's modules (vcan, can-raw, can-gw, can-bcm: python-can's cyclic
# sends on SocketCAN, e.g. canopen's heartbeat producers) are on the host under
# /usr/lib/uml/modules/<version>; modprobe -d wants <dir>/lib/modules/<version>.
echo modules > "$RUN/stage"
mkdir -p /run/m/lib && ln -s /usr/lib/uml/modules /run/m/lib/modules \
    || fail "link the modules tree"
extra=""
[ -f "$RUN/modules" ] && extra=$(cat "$RUN/modules")
for module in vcan can_raw can_gw can_bcm $extra; do
    modprobe -d /run/m "$module" || fail "modprobe $module"
done

echo vcan > "$RUN/stage"
# Loopback (the supervisor's OPC UA server binds 127.0.0.1): no other network.
ip link set up lo || fail "ip link set up lo"
for ifname in $(cat "$RUN/ifaces"); do
    ip link add dev "$ifname" type vcan || fail "ip link add $ifname"
    ip link set up "$ifname" || fail "ip link set up $ifname"
done
ip -brief link

# The root is read-only: everything that writes goes to the tmpfs.
mkdir -p /run/home /run/tmp /run/numba /run/mpl
export HOME=/run/home TMPDIR=/run/tmp NUMBA_CACHE_DIR=/run/numba MPLCONFIGDIR=/run/mpl
export PYTHONDONTWRITEBYTECODE=1
. "$RUN/env.sh" || fail "source env.sh"

echo command > "$RUN/stage"
echo "guest_init: command starts at uptime $(cut -d' ' -f1 /proc/uptime) s"
date +%s.%N > "$RUN/command_started"
/bin/sh "$RUN/command.sh" > "$RUN/output" 2>&1 < /dev/null
rc=$?
echo "guest_init: command exited $rc at uptime $(cut -d' ' -f1 /proc/uptime) s"
echo "$rc" > "$RUN/exit_code.tmp" && mv "$RUN/exit_code.tmp" "$RUN/exit_code"
echo done > "$RUN/stage"
poweroff
