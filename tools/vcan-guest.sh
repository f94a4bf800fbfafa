#!/usr/bin/env bash
# tools/vcan-guest.sh - run a command on a real Linux CAN stack (vcan0) inside a QEMU guest.
#
#   tools/vcan-guest.sh -- CMD [ARGS...]   boot, run CMD in the current directory, exit with its status
#   tools/vcan-guest.sh --setup-only       install, download and build only; do not boot
#
# For hosts whose kernel has no CAN (socket(AF_CAN) fails with errno 97). The guest boots Debian's
# stock kernel, whose can, can_raw and vcan modules are the real kernel code, with the host's own
# "/" as its root: a read-only 9p share under a tmpfs overlay, so the guest runs the host's Python,
# venv and can-utils at the same paths, and its writes are thrown away. Inside, vcan0 is created with
# mtu 72 (CAN FD capable), CMD runs as root in a chroot with its output on the serial console, and
# its exit status comes back on a second serial port. The guest sees all of the host's files (read-only).
#
# Setup, once, cached in $HIL_VCAN_CACHE (default ~/.cache/hil-vcan-guest, about 140 MB):
#   * qemu-system-x86 and can-utils (candump, cansend) installed with apt-get when missing;
#   * the kernel package linux-image-amd64 depends on, and busybox-static, fetched with
#     `apt-get download` (not installed), unpacked with dpkg -x;
#   * an initramfs with busybox, the modules the guest needs, and tools/vcan-guest/init.
#
# Environment (all optional):
#   HIL_VCAN_CACHE    cache directory (no spaces or commas)
#   HIL_VCAN_IFACES   interfaces to create, space separated (default "vcan0")
#   HIL_VCAN_SMP      guest vCPUs (default 2); HIL_VCAN_MEM guest RAM in MiB (default 1024)
#   HIL_VCAN_TIMEOUT  wall-clock limit of one boot, in s (default 3600)
#   HIL_TIME_SCALE    passed to CMD: how much slower the guest runs than the host, for tests that
#                     scale timing tolerances (default 25 under software emulation, 1 under KVM)
# CMD also gets HIL_SOCKETCAN_REQUIRED=1: a socketcan test that finds no vcan0 fails instead of skipping.
#
# Exit status: CMD's own; 77 when this machine cannot set up the guest (no apt-get, not root,
# no network): nothing ran; 124 when the guest timed out; 125 when it gave no status (failed boot).
set -euo pipefail

HERE=$(cd "$(dirname "$0")" && pwd)
INIT=$HERE/vcan-guest/init
CACHE=${HIL_VCAN_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/hil-vcan-guest}
IFACES=${HIL_VCAN_IFACES:-vcan0}
SMP=${HIL_VCAN_SMP:-2}
MEM=${HIL_VCAN_MEM:-1024}
TIMEOUT=${HIL_VCAN_TIMEOUT:-3600}
# Kernel modules the guest loads (init's modprobe list); their dependencies come from .modinfo.
MODULES="virtio_pci 9pnet_virtio 9p overlay can can_raw vcan"

log() { echo "vcan-guest: $*" >&2; }
cannot() { log "cannot set up the guest on this machine: $*"; exit 77; }

SETUP_ONLY=0
CMD=()
while [ $# -gt 0 ]; do
  case $1 in
    --setup-only) SETUP_ONLY=1; shift ;;
    --) shift; CMD=("$@"); break ;;
    -h|--help) sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "$0"; exit 0 ;;
    *) log "unknown argument $1 (put the guest command after --)"; exit 2 ;;
  esac
done
[ "$SETUP_ONLY" = 1 ] || [ ${#CMD[@]} -gt 0 ] || { log "no command (usage: $0 -- CMD [ARGS...])"; exit 2; }
case $CACHE in *[[:space:],]*) log "HIL_VCAN_CACHE must not contain spaces or commas: $CACHE"; exit 2 ;; esac

# ------------------------------------------------------------------ 1. host packages
as_root() {  # run apt-get as root, or say why we cannot
  if [ "$(id -u)" -eq 0 ]; then "$@"
  elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then sudo -n "$@"
  else cannot "need root (or password-less sudo) to run: $*"
  fi
}
need_apt() { command -v apt-get >/dev/null && command -v dpkg >/dev/null || cannot "no apt-get/dpkg to $1"; }
APT_UPDATED=0
apt_update() {
  [ "$APT_UPDATED" = 1 ] && return 0
  as_root apt-get update -qq >&2 || cannot "apt-get update failed (no network or no apt sources?)"
  APT_UPDATED=1
}
MISSING=()
command -v qemu-system-x86_64 >/dev/null || MISSING+=(qemu-system-x86)
{ command -v candump && command -v cansend; } >/dev/null || MISSING+=(can-utils)
if [ ${#MISSING[@]} -gt 0 ]; then
  log "installing ${MISSING[*]}"
  need_apt "install ${MISSING[*]}"
  apt_update
  mkdir -p "$CACHE"
  DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq --no-install-recommends "${MISSING[@]}" \
    >"$CACHE/apt-install.log" 2>&1 || { cat "$CACHE/apt-install.log" >&2; cannot "apt-get install ${MISSING[*]} failed"; }
fi

# ------------------------------------------------- 2. kernel and busybox (downloaded, not installed)
kernel_package() { apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/{print $2; exit}'; }
need_apt "find and download a Debian kernel"
KPKG=$(kernel_package)
[ -n "$KPKG" ] || { apt_update; KPKG=$(kernel_package); }
[ -n "$KPKG" ] || cannot "apt knows no linux-image-amd64 (not a Debian amd64 apt source?)"

mkdir -p "$CACHE/debs"
fetch() {  # fetch PACKAGE: print the path of its .deb in the cache, downloading it when missing
  local deb
  deb=$(find "$CACHE/debs" -name "${1}_*.deb" | head -n1)
  if [ -z "$deb" ]; then
    log "downloading $1"
    (cd "$CACHE/debs" && apt-get download -q "$1" >/dev/null 2>&1) \
      || { apt_update; (cd "$CACHE/debs" && apt-get download -q "$1" >&2); } \
      || cannot "apt-get download $1 failed"
    deb=$(find "$CACHE/debs" -name "${1}_*.deb" | head -n1)
  fi
  echo "$deb"
}

BOOT=$CACHE/$KPKG            # kernel image and initramfs built for this kernel package
if [ ! -s "$BOOT/initrd.gz" ] || [ "$BOOT/initrd.gz" -ot "$INIT" ] || [ "$BOOT/initrd.gz" -ot "$0" ]; then
  KDEB=$(fetch "$KPKG")
  BBDEB=$(fetch busybox-static)
  log "building the guest kernel and initramfs for $KPKG"
  WORK=$(mktemp -d "$CACHE/build.XXXXXX")
  trap 'rm -rf "$WORK"' EXIT
  dpkg -x "$KDEB" "$WORK/kernel"
  dpkg -x "$BBDEB" "$WORK/busybox"
  VMLINUZ=$(find "$WORK/kernel/boot" -name 'vmlinuz-*' | head -n1)
  KVER=${VMLINUZ##*/vmlinuz-}
  mkdir -p "$BOOT"
  # Under software emulation the in-guest decompressor costs about 2 s a boot: with CONFIG_PVH
  # QEMU boots the uncompressed ELF directly.
  rm -f "$BOOT/kernel"
  if ! grep -q '^CONFIG_PVH=y' "$WORK/kernel/boot/config-$KVER" \
      || ! python3 "$HERE/vcan-guest/extract_vmlinux.py" "$VMLINUZ" "$BOOT/kernel"; then
    cp "$VMLINUZ" "$BOOT/kernel"
  fi

  ROOT=$WORK/initramfs
  MODSRC=$WORK/kernel/lib/modules/$KVER
  mkdir -p "$ROOT/bin" "$ROOT/dev" "$ROOT/proc" "$ROOT/sys" "$ROOT/lib/modules/$KVER"
  cp "$WORK/busybox/bin/busybox" "$ROOT/bin/busybox"
  cp "$INIT" "$ROOT/init"
  chmod 755 "$ROOT/init"
  declare -A ADDED=()
  add_module() {  # add_module NAME: copy NAME.ko, uncompressed, and the modules it depends on
    local name=${1//-/_} file dst dep
    [ -n "${ADDED[$name]:-}" ] && return 0
    ADDED[$name]=1
    file=$(find "$MODSRC/kernel" \( -name "$name.ko*" -o -name "${name//_/-}.ko*" \) | head -n1)
    if [ -z "$file" ]; then
      grep -qE "/(${name}|${name//_/-})\.ko" "$MODSRC/modules.builtin" \
        || { log "kernel module $name is neither in $KPKG nor built in"; exit 1; }
      return 0
    fi
    dst=$ROOT/lib/modules/$KVER/${file#"$MODSRC"/}
    dst=${dst%.xz}; dst=${dst%.zst}; dst=${dst%.gz}
    mkdir -p "$(dirname "$dst")"
    case $file in
      *.xz) xz -dc "$file" >"$dst" ;;
      *.zst) zstd -qdc "$file" >"$dst" ;;
      *.gz) gzip -dc "$file" >"$dst" ;;
      *) cp "$file" "$dst" ;;
    esac
    for dep in $(tr '\0' '\n' <"$dst" | sed -n 's/^depends=//p' | tr ',' ' '); do add_module "$dep"; done
  }
  for m in $MODULES; do add_module "$m"; done
  cp "$MODSRC/modules.builtin" "$MODSRC/modules.order" "$ROOT/lib/modules/$KVER/"
  "$ROOT/bin/busybox" depmod -b "$ROOT" "$KVER"
  (cd "$ROOT" && find . | "$WORK/busybox/bin/busybox" cpio -o -H newc 2>/dev/null | gzip -1 >"$BOOT/initrd.gz.new")
  mv "$BOOT/initrd.gz.new" "$BOOT/initrd.gz"
  rm -rf "$WORK"
  trap - EXIT
  log "built $BOOT (kernel $KVER, modules: ${!ADDED[*]})"
fi
if [ "$SETUP_ONLY" = 1 ]; then log "setup done: $BOOT"; exit 0; fi

# ------------------------------------------------------------------ 3. the guest command
# A stock kernel runs under KVM only with a real hardware backend (kvm_intel or kvm_amd).
if [ -w /dev/kvm ] && { [ -d /sys/module/kvm_intel ] || [ -d /sys/module/kvm_amd ]; }; then
  ACCEL=(-accel kvm -cpu host); SCALE=${HIL_TIME_SCALE:-1}
else
  ACCEL=(-accel tcg,thread=multi -cpu max); SCALE=${HIL_TIME_SCALE:-25}
fi
RUN=$(mktemp -d "$CACHE/run.XXXXXX")
QEMU=
cleanup() {
  [ -z "$QEMU" ] || kill -TERM "$QEMU" 2>/dev/null || true
  wait
  rm -rf "$RUN"
}
trap cleanup EXIT
trap 'exit 130' INT TERM
{
  echo "set -e"
  printf 'cd %q\n' "$PWD"
  printf 'export HIL_TIME_SCALE=%q HIL_SOCKETCAN_REQUIRED=1\n' "$SCALE"
  printf 'exec'; printf ' %q' "${CMD[@]}"; echo
} >"$RUN/cmd.sh"

# ------------------------------------------------------------------ 4. boot
log "booting $KPKG (${ACCEL[1]}, $SMP vCPUs, $MEM MiB; HIL_TIME_SCALE=$SCALE)"
START=$SECONDS
mkfifo "$RUN/serial"
sed -u 's/\r$//' <"$RUN/serial" &   # unbuffered: CI logs show the guest's output live
QRC=0
timeout -k 10 "$TIMEOUT" qemu-system-x86_64 -nodefaults -no-user-config -no-reboot \
  -M q35 "${ACCEL[@]}" -smp "$SMP" -m "$MEM" -display none -monitor none \
  -serial stdio -serial "file:$RUN/status" \
  -kernel "$BOOT/kernel" -initrd "$BOOT/initrd.gz" \
  -append "console=ttyS0 panic=-1 quiet loglevel=3 tsc=reliable hil.cmd=$RUN/cmd.sh hil.ifaces=${IFACES// /,}" \
  -fsdev local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap \
  -device virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot \
  </dev/null >"$RUN/serial" &
QEMU=$!
wait "$QEMU" || QRC=$?
QEMU=
wait
log "guest ran $((SECONDS - START)) s"
[ "$QRC" -ne 124 ] || { log "timed out after $TIMEOUT s"; exit 124; }
RC=$(tr -dc 0-9 <"$RUN/status" 2>/dev/null || true)
[ -n "$RC" ] || { log "the guest reported no exit status (qemu exited $QRC)"; exit 125; }
exit "$RC"
