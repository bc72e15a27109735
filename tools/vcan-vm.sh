#!/usr/bin/env bash
# vcan-vm.sh - run a command where a real SocketCAN vcan0 exists, although this kernel has no CAN.
#
# Boots Debian's stock kernel (linux-image-amd64 ships can, can-raw, can-bcm, vcan as modules)
# under QEMU.  The guest's root is the HOST's / (9p, read-only) under a throw-away tmpfs overlay,
# so the host's python, pyenv and the checkout's .venv are there at their usual paths.  The folder
# given to `run` is shared read-write at its own path: what the command writes there (caches,
# reports) comes back; everything else written in the guest vanishes at power-off.  No network.
#
#   tools/vcan-vm.sh setup                 apt packages, kernel, initramfs into the cache (idempotent)
#   tools/vcan-vm.sh run <folder> <cmd...> boot, vcan0 up, cd <folder>, run cmd, power off
#   tools/vcan-vm.sh check                 boot once and prove vcan0 carries frames (cansend/candump -L)
#
# Exit status of `run`: the guest command's own; 125 if the guest never reported one (boot failed,
# timeout, crash); 2 on usage errors; 3 when setup cannot get its packages/kernel here (as `run`
# runs setup first, a command's own 3 is ambiguous: run `setup` separately to tell them apart).
# Guest stdout+stderr arrive merged on this script's stdout.
# Knobs (environment):
#   VCANVM_DIR      cache dir (default ${XDG_CACHE_HOME:-/tmp}/affosmc-vcan-vm)
#   VCANVM_TIMEOUT  seconds before the VM is killed (default 1800)
#   VCANVM_MEM      guest MiB (2048)        VCANVM_SMP  guest CPUs (2)
#   VCANVM_VCAN     interfaces to create ("vcan0")
#   VCANVM_DEBUG=1  show the guest kernel's boot messages
# Software emulation (TCG) only: this host's KVM cannot boot a stock kernel; expect Python to be
# 15-30x slower in the guest than on the host.
set -euo pipefail

D=${VCANVM_DIR:-${XDG_CACHE_HOME:-/tmp}/affosmc-vcan-vm}
SELF=$(readlink -f "${BASH_SOURCE[0]}")
log() { printf '[vcan-vm] %s\n' "$*" >&2; }
# Exit 3 = this machine cannot provide the VM (no root/apt, package or kernel unavailable), as
# opposed to the VM or the command failing; CI uses it to report the tier as not run.
cannot() { log "CANNOT SET UP: $*"; exit 3; }

# Modules the guest loads at boot.  Their dependencies (virtio core, netfs, can-dev, ...) are
# resolved by modprobe --show-depends at setup time, in load order.
MODULES="virtio_pci 9pnet_virtio 9p overlay vcan can_raw can_bcm"
PACKAGES="qemu-system-x86 busybox-static can-utils kmod cpio xz-utils iproute2"

setup() {
  mkdir -p "$D"
  # Serialise concurrent setups (parallel CI jobs, several shells); released when setup returns.
  exec 9> "$D/.lock"; flock 9
  local need=() p
  for p in $PACKAGES; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'ok installed' || need+=("$p")
  done
  if ((${#need[@]})); then
    ((EUID == 0)) && command -v apt-get >/dev/null || cannot "need root and apt-get to install ${need[*]}"
    log "apt-get install ${need[*]}"
    # `apt-get update` only when the lists do not know a package yet (fresh container/CI image).
    apt-cache show "${need[@]}" >/dev/null 2>&1 || apt-get update -qq || cannot "apt-get update failed"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null \
      || cannot "apt-get install ${need[*]} failed"
  fi

  if [[ ! -s $D/kver || ! -d $D/kernel/lib/modules/$(cat "$D/kver" 2>/dev/null) ]]; then
    # linux-image-amd64 is a metapackage; its Depends names the versioned image
    # (e.g. linux-image-6.1.0-42-amd64), which is what we download.  Nothing gets installed:
    # the .deb is only unpacked into the cache.
    local img
    kimg() { apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/{print $2}' | head -1 || true; }
    img=$(kimg)
    [[ -n $img ]] || { apt-get update -qq || true; img=$(kimg); }
    [[ -n $img ]] || cannot "apt knows no linux-image-amd64"
    local kver=${img#linux-image-}
    log "downloading and unpacking $img"
    rm -rf "$D/dl" "$D/kernel" "$D/vmlinux" "$D/initramfs.cpio.gz"
    mkdir -p "$D/dl" "$D/kernel"
    (cd "$D/dl" && apt-get download -qq -o APT::Sandbox::User=root "$img") || cannot "apt-get download $img failed"
    dpkg -x "$D"/dl/"$img"_*.deb "$D/kernel"
    rm -rf "$D/dl" "$D/kernel/usr/share/doc"
    depmod -b "$D/kernel" "$kver"        # modules.dep, so modprobe -d can resolve dependencies
    echo "$kver" > "$D/kver"
  fi
  local kver; kver=$(cat "$D/kver")

  if [[ ! -s $D/vmlinux ]]; then
    # The bzImage's payload is an xz-compressed ELF vmlinux with a PVH entry note.  QEMU boots
    # that ELF directly, skipping the in-guest decompression (~3 s under TCG).  `xz -dc` exits
    # non-zero because of the data after the xz stream; the ELF magic check decides.
    local off
    off=$(LC_ALL=C grep -obUaP '\xfd7zXZ\x00' "$D/kernel/boot/vmlinuz-$kver" | head -1 | cut -d: -f1 || true)
    if [[ -n $off ]]; then
      tail -c +$((off + 1)) "$D/kernel/boot/vmlinuz-$kver" | xz -dcq > "$D/vmlinux.tmp" 2>/dev/null || true
      [[ $(head -c 4 "$D/vmlinux.tmp" | od -An -tx1 | tr -d ' ') == 7f454c46 ]] && mv "$D/vmlinux.tmp" "$D/vmlinux"
    fi
    rm -f "$D/vmlinux.tmp"
  fi

  # The initramfs holds /init (below), so rebuild it whenever this script changes.
  local stamp; stamp=$(sha1sum < "$SELF" | cut -c1-16)
  if [[ ! -s $D/initramfs.cpio.gz || $(cat "$D/initramfs.stamp" 2>/dev/null) != "$stamp" ]]; then
    build_initramfs "$kver"
    echo "$stamp" > "$D/initramfs.stamp"
  fi
  exec 9>&-
}

build_initramfs() {
  local kver=$1 ird=$D/initramfs f
  rm -rf "$ird"; mkdir -p "$ird"/{bin,dev,proc,sys,mods,ro,rw,newroot,ctl}
  cp /bin/busybox "$ird/bin/busybox"   # busybox-static: no libraries needed in the initramfs
  # "insmod /path/x.ko[.xz]" lines in dependency order; "builtin x" lines are skipped.
  modprobe -d "$D/kernel" -S "$kver" -a --show-depends $MODULES | awk '$1=="insmod"{print $2}' | awk '!seen[$0]++' |
  while read -r f; do
    local b=${f##*/}; b=${b%.xz}
    case $f in *.xz) xz -dc "$f" > "$ird/mods/$b" ;; *) cp "$f" "$ird/mods/$b" ;; esac
    echo "$b" >> "$ird/mods/order"
  done
  [[ -s $ird/mods/order ]] || { log "no modules resolved for $MODULES"; exit 1; }

  cat > "$ird/init" <<'EOF'
#!/bin/busybox sh
# Guest PID 1.  /ctl is the per-run control folder shared by the host (share path, env, script;
# the command's exit status goes back through it).
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc; mount -t sysfs sys /sys; mount -t devtmpfs dev /dev
die() { echo "vcan-vm init: $*" > /dev/console; poweroff -f; }
for m in $(cat /mods/order); do insmod /mods/$m || die "insmod $m"; done
O=trans=virtio,version=9p2000.L,msize=512000
mount -t 9p -o $O,cache=mmap ctl /ctl || die "mount ctl"          # mmap: writes reach the host
mount -t 9p -o $O,ro,cache=loose hostroot /ro || die "mount hostroot"
# Writable root: host / read-only underneath, tmpfs on top (lost at power-off).
mount -t tmpfs -o mode=755 tmpfs /rw; mkdir -p /rw/u /rw/w
mount -t overlay -o lowerdir=/ro,upperdir=/rw/u,workdir=/rw/w overlay /newroot || die "mount overlay"
N=/newroot
mount -t proc proc $N/proc; mount -t sysfs sys $N/sys; mount -t devtmpfs dev $N/dev
mkdir -p $N/dev/pts $N/dev/shm; mount -t devpts -o ptmxmode=666 devpts $N/dev/pts
mount -t tmpfs tmpfs $N/dev/shm                 # multiprocessing needs a working /dev/shm
mount -t tmpfs -o mode=755 tmpfs $N/run; mkdir -p $N/run/vcan-vm; mount --bind /ctl $N/run/vcan-vm
mount -t tmpfs tmpfs $N/tmp
SHARE="$(cat /ctl/share)"
# The shared folder over the (read-only) host copy, at the same path; cache=loose is fast but
# does not see host-side changes made during the run.
mkdir -p "$N$SHARE"; mount -t 9p -o $O,cache=loose share "$N$SHARE" || die "mount share"
hostname vcan-vm; ip link set lo up
for i in $(cat /ctl/vcan); do ip link add dev $i type vcan && ip link set up $i || die "vcan $i"; done
stty -onlcr -F /dev/console 2>/dev/null          # no \n -> \r\n on the serial console
cut -d' ' -f1 /proc/uptime > /ctl/t_ready        # guest seconds from kernel start to vcan0 up
if [ -e /ctl/notty ]; then   # host stdout is not a tty: give the command a pipe, as on the host
  chroot $N /bin/bash /run/vcan-vm/stage2.sh < /dev/null 2>&1 | cat > /dev/console
else
  chroot $N /bin/bash /run/vcan-vm/stage2.sh < /dev/null > /dev/console 2>&1
fi
sync; umount "$N$SHARE"; umount $N/run/vcan-vm; umount /ctl
poweroff -f
EOF
  chmod +x "$ird/init"
  # Written aside and renamed: a VM starting meanwhile reads the old or the new file, never half.
  (cd "$ird" && find . | cpio -o -H newc --quiet | gzip -1) > "$D/initramfs.cpio.gz.tmp"
  mv "$D/initramfs.cpio.gz.tmp" "$D/initramfs.cpio.gz"
  rm -rf "$ird"
}

run() {
  (($# >= 2)) || { echo "usage: $0 run <folder> <command...>" >&2; exit 2; }
  setup >&2
  local share; share=$(readlink -f "$1"); shift
  [[ -d $share && $share != / ]] || { echo "not a folder (or is /): $share" >&2; exit 2; }
  mkdir -p "$D/runs"
  local ctl; ctl=$(mktemp -d "$D/runs/XXXXXX")
  printf '%s\n' "$share" > "$ctl/share"
  printf '%s\n' "${VCANVM_VCAN:-vcan0}" > "$ctl/vcan"
  [[ -t 1 ]] || : > "$ctl/notty"
  # The caller's exported environment (PATH, VIRTUAL_ENV, NUMBA_*, ...) minus per-session values.
  export -p | grep -Ev '^declare -x (PWD|OLDPWD|SHLVL|_|DISPLAY|SSH_[A-Z_]*|XDG_RUNTIME_DIR|TMPDIR)(=|$)' \
    | sed 's/^declare -x /export /' > "$ctl/env.sh" || true
  {
    echo '. /run/vcan-vm/env.sh; export VCANVM=1'
    printf 'cd %q || { echo 125 > /run/vcan-vm/rc; exit; }\n' "$share"
    printf '%q ' "$@"; echo
    echo 'echo $? > /run/vcan-vm/rc'
  } > "$ctl/stage2.sh"

  local quiet="quiet loglevel=0"; [[ ${VCANVM_DEBUG:-0} == 1 ]] && quiet="loglevel=7"
  local kernel=$D/vmlinux; [[ -s $kernel ]] || kernel=$D/kernel/boot/vmlinuz-$(cat "$D/kver")
  local t0=$EPOCHREALTIME qrc=0
  # -cpu max: TCG's richest CPU model.  -nodefaults: no NIC, no VGA; the console is the serial
  # port on stdio.  -no-reboot + panic=-1: a guest panic ends QEMU instead of looping.
  timeout -k 10 "${VCANVM_TIMEOUT:-1800}" qemu-system-x86_64 \
    -accel tcg,thread=multi -cpu max -machine q35 -m "${VCANVM_MEM:-2048}" -smp "${VCANVM_SMP:-2}" \
    -nodefaults -no-user-config -display none -no-reboot \
    -chardev stdio,id=con -serial chardev:con \
    -kernel "$kernel" -initrd "$D/initramfs.cpio.gz" \
    -append "console=ttyS0 $quiet panic=-1 rdinit=/init mitigations=off tsc=reliable" \
    -fsdev local,id=fsroot,path=/,security_model=none,readonly=on,multidevs=remap \
    -device virtio-9p-pci,fsdev=fsroot,mount_tag=hostroot \
    -fsdev local,id=fsshare,path="$share",security_model=passthrough,multidevs=remap \
    -device virtio-9p-pci,fsdev=fsshare,mount_tag=share \
    -fsdev local,id=fsctl,path="$ctl",security_model=passthrough \
    -device virtio-9p-pci,fsdev=fsctl,mount_tag=ctl \
    </dev/null || qrc=$?
  local rc=125 wall; wall=$(awk -v a="$t0" -v b="$EPOCHREALTIME" 'BEGIN{printf "%.1f", b-a}')
  [[ -s $ctl/rc ]] && rc=$(cat "$ctl/rc")
  if [[ -s $ctl/t_ready ]]; then
    log "vcan0 up at guest uptime $(cat "$ctl/t_ready")s; wall ${wall}s; rc=$rc"
  else
    log "guest never got ready (qemu rc=$qrc, wall ${wall}s); rerun with VCANVM_DEBUG=1"
  fi
  ((qrc == 124 || qrc == 137)) && log "killed after VCANVM_TIMEOUT=${VCANVM_TIMEOUT:-1800}s"
  rm -rf "$ctl"
  return "$rc"
}

check() {
  # can-utils only (no Python): candump -L must log both frames sent by cansend.
  mkdir -p "$D/check"
  cat > "$D/check/check.sh" <<'EOF'
echo "guest kernel $(uname -r)"; ip -details link show vcan0 | head -3
candump -L vcan0 > candump.log & pid=$!
sleep 0.5; cansend vcan0 123#DEADBEEF; cansend vcan0 1FFFFFFF#0102; sleep 0.5; kill $pid
cat candump.log
grep -q ' vcan0 123#DEADBEEF$' candump.log && grep -q ' vcan0 1FFFFFFF#0102$' candump.log
EOF
  run "$D/check" bash check.sh && log "check: vcan0 OK"
}

case ${1:-} in
  setup) setup ;;
  run) shift; run "$@" ;;
  check | selftest) setup; check ;;
  *) echo "usage: $0 setup | run <folder> <command...> | check" >&2; exit 2 ;;
esac
