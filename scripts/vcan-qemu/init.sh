#!/bin/sh
# /init of the vcan guest (busybox, in the initramfs that setup.sh builds).
#
# Loads the modules, brings up vcan0, mounts the host's whole tree read-only
# (virtfs "hostroot") under a tmpfs overlay, mounts the work folder (virtfs
# "work", read-write) at the same path as on the host, and runs the work
# folder's .guest-job with bash in a chroot of that tree, so paths are the
# host's: the project, its .venv and the work folder. The job's exit status
# goes to the work folder's .guest-status; then the guest powers off.
export PATH=/bin:/sbin

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev

say() { echo "vcan-guest: $*"; }
power_off() {
    sync
    echo 1 > /proc/sys/kernel/sysrq
    echo o > /proc/sysrq-trigger
    sleep 30  # the power-off is asynchronous; if it never comes, the host's timeout ends qemu
}
fail() { say "$*"; power_off; }

WORK=""
for arg in $(cat /proc/cmdline); do
    case "$arg" in gimbal_work=*) WORK="${arg#gimbal_work=}" ;; esac
done
[ -n "$WORK" ] || fail "no gimbal_work=DIR on the kernel command line"

while read -r ko; do
    insmod "$ko" || fail "insmod $ko failed"
done < /etc/modules.order

ip link set lo up
ip link add dev vcan0 type vcan || fail "cannot create vcan0"
ip link set up vcan0 || fail "cannot bring vcan0 up"

mkdir -p /mnt/host /mnt/rw /mnt/root
# cache=loose: the host tree is read-only here and Python's imports stat and
# read many files; without a cache each is a round trip through the emulation.
mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize=262144 hostroot /mnt/host \
    || fail "cannot mount the host tree (virtfs hostroot)"
mount -t tmpfs -o mode=755 tmpfs /mnt/rw
mkdir -p /mnt/rw/upper /mnt/rw/work
mount -t overlay overlay -o lowerdir=/mnt/host,upperdir=/mnt/rw/upper,workdir=/mnt/rw/work /mnt/root \
    || fail "cannot mount the overlay on the host tree"
R=/mnt/root
mount -t proc proc "$R/proc"
mount -t sysfs sysfs "$R/sys"
mount -t devtmpfs devtmpfs "$R/dev"
mkdir -p "$R/dev/pts" "$R/dev/shm"
# A private devpts: the emulator's pseudo-terminals (/dev/ptmx finds it as its sibling "pts").
mount -t devpts -o newinstance,ptmxmode=0666,mode=0620 devpts "$R/dev/pts"
mount -t tmpfs tmpfs "$R/dev/shm"
# /run private (lock files of the host's sessions mean nothing here); /tmp
# stays the host's through the overlay, so that a checkout or a work folder
# under /tmp is visible in the guest (writes go to the overlay's tmpfs).
mkdir -p "$R/run" && mount -t tmpfs tmpfs "$R/run"
kver="$(uname -r)"
mkdir -p "$R/lib/modules/$kver" && mount --bind "/lib/modules/$kver" "$R/lib/modules/$kver"
mkdir -p "$R$WORK"
mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144 work "$R$WORK" \
    || fail "cannot mount the work folder (virtfs work)"

say "vcan0 up, running $WORK/.guest-job"
chroot "$R" /usr/bin/env -i HOME=/root LANG=C.UTF-8 TERM=dumb \
    PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    /bin/bash "$WORK/.guest-job"
status=$?
echo "$status" > "$R$WORK/.guest-status.tmp" && mv "$R$WORK/.guest-status.tmp" "$R$WORK/.guest-status"
say "job exited with status $status"
umount "$R$WORK"
power_off
