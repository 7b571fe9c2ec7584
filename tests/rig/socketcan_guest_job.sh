#!/usr/bin/env bash
# The job test_socketcan_vcan.py runs inside the Linux guest of
# scripts/vcan-qemu (vcan0 up): the emulator as its own process on SocketCAN
# vcan0, then `gimbal-rig run` against it, in lockstep.
#
#   socketcan_guest_job.sh WORK GIMBAL_RIG
#
# WORK holds rig.toml ([can] socketcan on vcan0, [gyro] port empty) and
# controller.json; each step leaves its stdout, stderr and exit status there
# (emulate.*, run.*), the run directory goes to WORK/runs. The
# test judges those files; this script only fails when the emulator does
# not come up.
set -u
work="$1" cli="$2"
t0=$(date +%s)
step() { echo "socketcan job, $(( $(date +%s) - t0 )) s: $*"; }

# The built-in gimbal on vcan0, both the defaults of the rig file: without
# --config the emulator does not load the rig-file schema, whose import of
# the design library takes minutes under software emulation.
step "gimbal-rig emulate --transport socketcan --lockstep"
"$cli" emulate --transport socketcan --lockstep > "$work/emulate.out" 2> "$work/emulate.err" &
emulator=$!
# The endpoint line comes once the emulator's imports are done (half a
# minute or more under software emulation).
for _ in $(seq 1200); do
    [ -s "$work/emulate.out" ] && break
    kill -0 "$emulator" 2> /dev/null || break
    sleep 0.5
done
if [ ! -s "$work/emulate.out" ]; then
    step "the emulator did not come up:"
    cat "$work/emulate.err"
    kill "$emulator" 2> /dev/null
    exit 10
fi
step "emulator up: $(cat "$work/emulate.out")"
gyro="$(sed -n 's/.*"gyro": "\([^"]*\)".*/\1/p' "$work/emulate.out")"
# The rig file with the emulator's gyro pseudo-terminal ([gyro] port is the
# only line of the file that says port = "").
sed "s|^port = \"\"\$|port = \"$gyro\"|" "$work/rig.toml" > "$work/rig-guest.toml"

step "gimbal-rig run --lockstep --duration 1"
"$cli" run --config "$work/rig-guest.toml" --controller "$work/controller.json" \
    --lockstep --duration 1 --runs "$work/runs" > "$work/run.out" 2> "$work/run.err"
echo $? > "$work/run.status"
step "gimbal-rig run exited with status $(cat "$work/run.status")"

kill -TERM "$emulator"
wait "$emulator"
echo $? > "$work/emulate.status"
step "emulator exited with status $(cat "$work/emulate.status")"
