#!/usr/bin/env bash
# Run one command in a Linux guest that has SocketCAN (vcan0 up), under qemu.
#
#   scripts/vcan-qemu/run.sh [--timeout S] WORK_DIR COMMAND [ARG...]
#
# The guest sees this machine's whole tree read-only (with a throw-away
# overlay on top) and WORK_DIR read-write, both at their paths here; the
# command runs as root in the current directory, with vcan0 up. Its output
# and the guest's console come on stdout. The exit status is the command's;
# 124 when the whole boot-run-power-off took longer than S seconds
# (default 900, then qemu is killed), 125 when the guest ended without the
# command's status, 77 when this machine cannot run the guest (setup.sh).
#
# Without KVM (or with a nested one that cannot run a stock kernel) qemu
# emulates the CPU in software: expect Python to run 10-250 times slower
# than here, and a full host CPU per guest CPU (GIMBAL_RIG_VCAN_SMP, default 2).
set -uo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
timeout_s=900
if [ "${1:-}" = --timeout ]; then
    timeout_s="$2"
    shift 2
fi
if [ $# -lt 2 ]; then
    echo "usage: $0 [--timeout S] WORK_DIR COMMAND [ARG...]" >&2
    exit 2
fi
work="$(cd "$1" && pwd)" || exit 2
shift
case "$work" in
    *[[:space:],]*) echo "vcan-qemu: WORK_DIR must not contain white space or commas: $work" >&2; exit 2 ;;
esac

prepared="$("$HERE/setup.sh")" || exit $?
mapfile -t guest <<< "$prepared"  # the kernel, the initramfs

{
    echo "cd $(printf %q "$PWD") || exit 126"
    printf '%q ' "$@"
    echo
} > "$work/.guest-job"
rm -f "$work/.guest-status"

# KVM only where it is the real thing (kvm_intel / kvm_amd): a paravirtual
# nested /dev/kvm hangs or stops on a stock kernel, and qemu stays paused.
if [ -w /dev/kvm ] && { [ -d /sys/module/kvm_intel ] || [ -d /sys/module/kvm_amd ]; }; then
    accel=(-accel kvm -cpu host)
else
    accel=(-accel tcg,thread=multi -cpu max)
fi

timeout -k 10 "$timeout_s" qemu-system-x86_64 "${accel[@]}" \
    -smp "${GIMBAL_RIG_VCAN_SMP:-2}" -m "${GIMBAL_RIG_VCAN_MEMORY:-2048M}" \
    -kernel "${guest[0]}" -initrd "${guest[1]}" \
    -append "console=ttyS0 panic=-1 tsc=reliable quiet gimbal_work=$work" \
    -virtfs local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap \
    -virtfs "local,path=$work,mount_tag=work,security_model=none,multidevs=remap" \
    -serial stdio -display none -monitor none -no-reboot -nodefaults -nic none < /dev/null
qemu_status=$?

if [ -s "$work/.guest-status" ]; then
    exit "$(cat "$work/.guest-status")"
fi
if [ "$qemu_status" = 124 ] || [ "$qemu_status" = 137 ]; then
    echo "vcan-qemu: the guest did not finish within $timeout_s s; qemu was stopped" >&2
    exit 124
fi
echo "vcan-qemu: the guest ended (qemu status $qemu_status) without the command's exit status" >&2
exit 125
