#!/bin/busybox sh
# /init of the vcan-vm initramfs (PID 1 inside the micro-VM), packed by tools/vcan-vm.
#
# Loads the kernel's own virtio, 9p and CAN modules (listed in /modules.list in load
# order), mounts the host's root read-only over 9p (tag "hostroot") and the host's
# result folder read-write (tag "vcanvm"), creates and raises vcan0, runs
# /results/job.sh chrooted into the host root with its output in /results/output,
# writes the exit status to /results/status and powers off.
# Progress lines on the serial console start with "vcan-vm:"; the host shows them.

/bin/busybox mkdir -p /bin /sbin /usr/bin /usr/sbin /proc /sys /dev /newroot /results
/bin/busybox --install -s
export PATH=/bin:/sbin:/usr/bin:/usr/sbin

mount -t devtmpfs devtmpfs /dev
exec </dev/console >/dev/console 2>&1
mount -t proc proc /proc
mount -t sysfs sysfs /sys

results_mounted=0
say() { echo "vcan-vm: $*"; }
off() {
    sync
    poweroff -f
    echo o >/proc/sysrq-trigger   # poweroff -f does not return; this is a last resort
    sleep 5
}
fail() {
    echo "vcan-vm: ERROR in the VM: $*"
    [ "$results_mounted" = 1 ] && echo "$*" >/results/error
    off
}

while read -r mod; do
    [ -n "$mod" ] || continue
    insmod "/lib/modules/$mod" || fail "insmod $mod failed"
done </modules.list

p9="trans=virtio,version=9p2000.L,msize=262144"
mount -t 9p -o "$p9" vcanvm /results || fail "cannot mount the result share (9p tag vcanvm)"
results_mounted=1
: >/results/booted
mount -t 9p -o "$p9,ro,cache=loose" hostroot /newroot ||
    fail "cannot mount the host's root read-only (9p tag hostroot)"
for d in proc sys dev tmp run; do
    [ -d "/newroot/$d" ] || fail "the host's root has no /$d to mount over"
done
# Host paths under /tmp, /run or /var/tmp that the command needs (a checkout in /tmp): held
# aside now, bound back over the fresh tmpfs mounts below.
n=0
while read -r path; do
    [ -n "$path" ] || continue
    n=$((n + 1))
    mkdir -p "/keep/$n"
    mount -o bind "/newroot$path" "/keep/$n" || fail "cannot hold $path aside"
done </results/keep
mount -t proc proc /newroot/proc
mount -t sysfs sysfs /newroot/sys
mount -t devtmpfs devtmpfs /newroot/dev
mkdir -p /newroot/dev/pts /newroot/dev/shm
mount -t devpts devpts /newroot/dev/pts
mount -t tmpfs -o mode=1777 tmpfs /newroot/dev/shm
mount -t tmpfs -o mode=1777 tmpfs /newroot/tmp
mount -t tmpfs -o mode=755 tmpfs /newroot/run
[ -d /newroot/var/tmp ] && mount -t tmpfs -o mode=1777 tmpfs /newroot/var/tmp
n=0
while read -r path; do
    [ -n "$path" ] || continue
    n=$((n + 1))
    mkdir -p "/newroot$path" && mount -o bind "/keep/$n" "/newroot$path" || fail "cannot bind $path"
done </results/keep

ip link set lo up || fail "cannot raise lo"
ip link add dev vcan0 type vcan || fail "ip link add dev vcan0 type vcan failed"
ip link set up vcan0 || fail "ip link set up vcan0 failed"
say "vcan0 is up in the VM ($(uname -sr)): $(ip link show vcan0 | head -n 1)"

mkdir -p /newroot/run/vcan-vm
cp /results/job.sh /newroot/run/vcan-vm/job.sh || fail "cannot copy the job script"
say "running the command in the VM"
env -i chroot /newroot /bin/sh /run/vcan-vm/job.sh </dev/null >/results/output 2>&1
rc=$?
echo "$rc" >/results/status.tmp && mv /results/status.tmp /results/status
say "command exit status $rc; powering off"
off
