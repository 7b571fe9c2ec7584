#!/usr/bin/env bash
# Prepare a stock Debian kernel with SocketCAN, booted under qemu, for the
# socketcan test of a machine whose own kernel has no CAN (a container, a CI
# machine). Idempotent: a second call finds everything in the cache and
# returns at once.
#
#   scripts/vcan-qemu/setup.sh     # prints the kernel's and the initramfs' paths, one a line
#
# What it does, from clean (about 30 s and 90 MB of downloads):
# - installs qemu-system-x86, busybox-static and kmod with apt-get
#   (--no-install-recommends) where qemu or busybox is missing;
# - `apt-get download`s the kernel image package that linux-image-amd64
#   depends on and unpacks only the kernel and the modules the guest needs
#   (virtio, 9p, overlayfs, CAN) into the cache, not into the system;
# - extracts the uncompressed kernel (vmlinux: boots much faster under
#   software emulation than the bzImage) and builds a busybox initramfs
#   whose /init is init.sh beside this script.
#
# The cache is $GIMBAL_RIG_VCAN_CACHE, default ~/.cache/gimbal-rig/vcan-qemu
# (outside the repository), about 75 MB.
#
# Exit status: 0 ready; 77 this machine cannot run the guest (the reason is
# the last line on stderr: not x86-64 Linux, no qemu and no way to install
# it, no apt, no package registry); anything else is a failure.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
CACHE="${GIMBAL_RIG_VCAN_CACHE:-${XDG_CACHE_HOME:-${HOME:-/root}/.cache}/gimbal-rig/vcan-qemu}"
PYTHON="${PYTHON:-python3}"
# The guest's modules, by name; their dependencies come with them.
MODULES="virtio_pci 9pnet_virtio 9p overlay can can-raw can-bcm can-dev vcan"
# Where those live in the kernel package (the rest is never unpacked).
MODULE_DIRS="drivers/virtio net/9p fs/9p fs/netfs fs/fscache fs/overlayfs net/can drivers/net/can"

log() { echo "vcan-qemu: $*" >&2; }
cannot() { log "cannot run here: $*"; exit 77; }

[ "$(uname -s)" = Linux ] && [ "$(uname -m)" = x86_64 ] || cannot "not an x86-64 Linux machine ($(uname -sm))"

# One set-up at a time (a test run and a second one in another clone share the cache).
mkdir -p "$CACHE"
exec 9> "$CACHE/.lock"
flock 9

apt_updated=""
apt_update() {
    [ -n "$apt_updated" ] && return 0
    log "apt-get update"
    apt-get update -qq >&2 || cannot "apt-get update failed: no package registry reachable"
    apt_updated=yes
}

# --- host tools ----------------------------------------------------------------
missing=""
command -v qemu-system-x86_64 >/dev/null || missing="$missing qemu-system-x86"
busybox_static() { [ -x /bin/busybox ] && ! ldd /bin/busybox >/dev/null 2>&1; }
busybox_static || missing="$missing busybox-static"
command -v depmod >/dev/null && command -v modprobe >/dev/null || missing="$missing kmod"
if [ -n "$missing" ]; then
    command -v apt-get >/dev/null || cannot "needs$missing and there is no apt-get to install it"
    [ "$(id -u)" = 0 ] || cannot "needs$missing and installing it needs root (apt-get install$missing)"
    apt_update
    log "apt-get install$missing"
    # shellcheck disable=SC2086
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing >&2 \
        || cannot "apt-get install$missing failed"
fi
busybox_static || cannot "/bin/busybox is not statically linked (busybox-static replaces busybox)"

# --- the kernel ------------------------------------------------------------------
kernel_pkg() {
    apt-cache depends --no-recommends --no-suggests linux-image-amd64 2>/dev/null \
        | awk '$1 == "Depends:" && $2 ~ /^linux-image-[0-9]/ {print $2; exit}'
}
# As root, apt drops to its _apt user to download, who cannot write our
# private temporary folder: download as whoever we are.
apt_download() { apt-get download -qq -o APT::Sandbox::User="$(id -un)" "$1" >&2; }

# Download the kernel image package that linux-image-amd64 depends on and
# unpack what the guest needs into the cache; prints the kernel folder.
fetch_kernel() {
    command -v apt-cache >/dev/null || cannot "no apt-cache to find the kernel package"
    local pkg version kdir dl kver d
    pkg="$(kernel_pkg)"
    if [ -z "$pkg" ]; then
        apt_update
        pkg="$(kernel_pkg)"
    fi
    [ -n "$pkg" ] || cannot "apt knows no linux-image-amd64 (not a Debian-like system?)"
    version="$(apt-cache policy "$pkg" | awk '$1 == "Candidate:" {print $2}')"
    kdir="$CACHE/$pkg/kernel-$version"
    rm -rf "${CACHE:?}/$pkg"
    mkdir -p "$kdir"
    dl="$(mktemp -d "$CACHE/download.XXXXXX")"
    log "apt-get download $pkg=$version"
    if ! (cd "$dl" && apt_download "$pkg=$version"); then
        apt_update
        (cd "$dl" && apt_download "$pkg=$version") || {
            rm -rf "$dl"
            cannot "apt-get download $pkg failed: no package registry reachable"
        }
    fi
    local patterns=("./boot/vmlinuz-*" "./lib/modules/*/modules.*")
    for d in $MODULE_DIRS; do patterns+=("./lib/modules/*/kernel/$d/*"); done
    dpkg-deb --fsys-tarfile "$dl"/*.deb | tar -x -C "$kdir" --wildcards "${patterns[@]}"
    rm -rf "$dl"
    kver="$(basename "$kdir"/lib/modules/*)"
    # modules.dep and friends of only what was unpacked
    rm -f "$kdir/lib/modules/$kver"/modules.{dep,dep.bin,alias,alias.bin,symbols,symbols.bin,softdep,devname}
    depmod -b "$kdir" "$kver"
    # The bzImage's payload is xz; the plain ELF kernel boots in ~8 s under
    # TCG against ~26 s for the bzImage (its decompressor is emulated too).
    "$PYTHON" - "$kdir/boot/vmlinuz-$kver" "$kdir/vmlinux" <<'EOF'
import lzma, sys
data = open(sys.argv[1], "rb").read()
start = data.find(b"\xfd7zXZ\x00")
if start < 0:
    sys.exit(f"{sys.argv[1]}: no xz payload")
out = lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(data[start:])
if out[:4] != b"\x7fELF":
    sys.exit(f"{sys.argv[1]}: the xz payload is not an ELF kernel")
open(sys.argv[2], "wb").write(out)
EOF
    rm -f "$kdir/boot/vmlinuz-$kver"
    echo "$kver" > "$kdir/kernel-release"
    echo "$MODULE_DIRS" > "$kdir/.complete"
    echo "$kdir"
}

# A kernel unpacked before is used as it is: no registry needed, and the
# guest does not change under the tests with each kernel update.
kdir=""
for d in "$CACHE"/linux-image-*/kernel-*; do
    [ "$(cat "$d/.complete" 2>/dev/null)" = "$MODULE_DIRS" ] && kdir="$d"
done
[ -n "$kdir" ] || kdir="$(fetch_kernel)"
guest="$(dirname "$kdir")"
kver="$(cat "$kdir/kernel-release")"

# --- the initramfs: busybox, the modules, init.sh ---------------------------------
stamp="$(cat "$HERE/init.sh" "$HERE/setup.sh" /bin/busybox "$kdir/kernel-release" | sha256sum | cut -c1-16)"
initrd="$guest/initramfs-$stamp.cpio.gz"
if [ ! -e "$initrd" ]; then
    root="$(mktemp -d "$guest/initramfs.XXXXXX")"
    trap 'rm -rf "$root"' EXIT
    mkdir -p "$root"/{bin,sbin,dev,proc,sys,mnt,etc} "$root/lib/modules"
    cp /bin/busybox "$root/bin/busybox"
    for applet in $(/bin/busybox --list); do
        [ "$applet" = busybox ] || ln -s busybox "$root/bin/$applet"
    done
    ln -s ../bin/busybox "$root/sbin/modprobe"  # for the kernel's own module requests
    cp -a "$kdir/lib/modules/$kver" "$root/lib/modules/"
    # The load order, dependencies first, resolved here by kmod's modprobe.
    # shellcheck disable=SC2086
    modprobe -d "$kdir" -S "$kver" --all --show-depends $MODULES \
        | awk -v prefix="$kdir" '$1 == "insmod" {p = substr($2, length(prefix) + 1); if (!seen[p]++) print p}' \
        > "$root/etc/modules.order"
    cp "$HERE/init.sh" "$root/init"
    chmod 755 "$root/init"
    (cd "$root" && find . | /bin/busybox cpio -o -H newc 2>/dev/null | gzip -1) > "$initrd.tmp"
    mv "$initrd.tmp" "$initrd"
    rm -rf "$root"
    trap - EXIT
fi
touch "$initrd"
# Initramfs of other versions of this script (other clones) stay a week.
find "$guest" -maxdepth 1 -name 'initramfs-*.cpio.gz' -mtime +7 -delete
printf "%s\n%s\n" "$kdir/vmlinux" "$initrd"
