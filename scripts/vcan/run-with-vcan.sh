#!/usr/bin/env bash
# Run a command with a virtual CAN interface `vcan0` up, and return its exit status.
#
#   scripts/vcan/run-with-vcan.sh <command> [args...]
#
# If this machine's kernel has CAN (vcan0 exists or can be created), the command runs here.
# Otherwise (kernel built without CONFIG_CAN: many CI containers, WSL2) it runs inside a small
# QEMU Linux VM that boots Debian's kernel with vcan loaded and shares this machine's root
# filesystem read-only, so host binaries (cargo test binaries, python3, can-utils) run unchanged,
# in the same working directory and with the same environment, as root.
#
# Inside the VM: / is read-only; /tmp, /run and /dev/shm are empty tmpfs (but for the working
# directory, when it lies under one of them); the loopback interface is up. Directories listed in VCAN_RW_DIRS (colon-separated host paths, created if missing) are
# shared writable at the same path. The command's stdout and stderr come back on this script's
# stdout and stderr. The command's stdin is /dev/null in the VM.
#
# Environment knobs:
#   VCAN_FORCE_VM=1        use the VM even if the host kernel has CAN
#   VCAN_RW_DIRS=a:b       host directories the command may write (VM only)
#   VCAN_VM_DIR=path       where the kernel and initramfs are kept (default <repo>/target/vcan-vm)
#   VCAN_VM_TIMEOUT_S=N    kill the VM after N seconds (default 1800); exit status 124
#   VCAN_VM_MEMORY_MB=N    guest memory (default 1024)
#   VCAN_VM_CPUS=N         guest CPUs (default 2)
#   VCAN_VM_CPU=model      guest CPU model (default qemu64: baseline x86-64 without AVX, so every
#                          test inside shows the host binaries need no AVX2)
# Exit status: the command's, or 125 if the VM could not be prepared or gave no status.
set -euo pipefail

if [[ $# -eq 0 ]]; then
    echo "usage: $0 <command> [args...]" >&2
    exit 2
fi

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vm_dir="${VCAN_VM_DIR:-$repo_root/target/vcan-vm}"
readonly vcan_modules=(virtio_ring virtio virtio_pci_legacy_dev virtio_pci_modern_dev virtio_pci
    netfs fscache 9pnet 9pnet_virtio 9p can can-dev can-raw can-bcm vcan)

log() { echo "run-with-vcan: $*" >&2; }
die() { log "error: $*"; exit 125; }

host_has_vcan() {
    [[ "${VCAN_FORCE_VM:-0}" == 1 ]] && return 1
    if ip link show vcan0 >/dev/null 2>&1; then
        ip link set up vcan0 2>/dev/null || true
        return 0
    fi
    modprobe vcan 2>/dev/null || true
    ip link add dev vcan0 type vcan 2>/dev/null && ip link set up vcan0
}

# Debian's kernel, unpacked into $vm_dir (never installed into /boot).
prepare_kernel() {
    if [[ -f "$vm_dir/kernel.ready" ]]; then return; fi
    command -v apt-get >/dev/null || die "no apt-get: put a kernel with vcan modules in $vm_dir"
    local pkg
    pkg="$(apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ {print $2; exit}')"
    if [[ -z "$pkg" ]]; then
        apt-get update -qq >/dev/null 2>&1 || true
        pkg="$(apt-cache depends linux-image-amd64 | awk '/Depends: linux-image-[0-9]/ {print $2; exit}')"
    fi
    [[ -n "$pkg" ]] || die "cannot find Debian's linux-image package (apt-cache depends linux-image-amd64)"
    log "downloading $pkg into $vm_dir"
    rm -rf "$vm_dir/kernel" && mkdir -p "$vm_dir/kernel"
    (cd "$vm_dir" && rm -f ./*.deb && apt-get download "$pkg" >/dev/null 2>&1) ||
        die "apt-get download $pkg failed"
    dpkg -x "$vm_dir"/"$pkg"_*.deb "$vm_dir/kernel"
    rm -f "$vm_dir"/*.deb
    touch "$vm_dir/kernel.ready"
}

# initramfs: busybox, the modules in load order (there is no modules.dep) and /init.
prepare_initrd() {
    local initrd="$vm_dir/initrd.gz" init_src="$repo_root/scripts/vcan/vm-init.sh"
    if [[ -f "$initrd" && "$initrd" -nt "$init_src" ]]; then return; fi
    local busybox
    busybox="$(command -v busybox)" || die "busybox is missing (apt-get install busybox-static)"
    file -L "$busybox" 2>/dev/null | grep -q "statically linked" ||
        [[ -x /bin/busybox && "$(ldd /bin/busybox 2>&1)" == *"not a dynamic"* ]] ||
        log "warning: $busybox may not be static (apt-get install busybox-static)"
    local root="$vm_dir/initramfs"
    rm -rf "$root" && mkdir -p "$root"/{bin,dev,proc,sys,host,modules}
    cp "$busybox" "$root/bin/busybox"
    local module_root
    module_root="$(echo "$vm_dir"/kernel/lib/modules/*/kernel)"
    local order=()
    for module in "${vcan_modules[@]}"; do
        local path
        path="$(find "$module_root" -name "$module.ko*" | head -n1)"
        [[ -n "$path" ]] || die "kernel module $module not found under $module_root"
        case "$path" in
            *.ko.xz) xz -dc "$path" >"$root/modules/$module.ko" ;;
            *.ko.zst) zstd -qdc "$path" >"$root/modules/$module.ko" ;;
            *) cp "$path" "$root/modules/$module.ko" ;;
        esac
        order+=("$module")
    done
    echo "${order[*]}" >"$root/modules/order"
    cp "$init_src" "$root/init" && chmod +x "$root/init"
    (cd "$root" && find . | cpio -o -H newc --quiet | gzip -1) >"$initrd.tmp"
    mv "$initrd.tmp" "$initrd"
}

run_in_vm() {
    command -v qemu-system-x86_64 >/dev/null ||
        die "qemu-system-x86_64 is missing (apt-get install qemu-system-x86)"
    mkdir -p "$vm_dir"
    prepare_kernel
    prepare_initrd
    local kernel
    kernel="$(echo "$vm_dir"/kernel/boot/vmlinuz-*)"
    [[ -f "$kernel" ]] || die "no vmlinuz in $vm_dir/kernel/boot"

    # The job folder is shared writable: it carries the command in and the exit status out.
    local job
    job="$(mktemp -d "$vm_dir/job.XXXXXX")"
    trap 'rm -rf "$job"' EXIT
    {
        echo "# generated by run-with-vcan.sh"
        export -p | grep -v -E '^declare -[a-zA-Z]*r|^declare -x (BASH_[A-Z_]*|SHLVL|PWD|OLDPWD|_)='
        printf 'cd %q || exit 125\n' "$PWD"
        printf '%q ' "$@"
        echo '</dev/null'
        echo "echo \$? >$(printf %q "$job/status")"
    } >"$job/command.sh"

    local rw_mounts="" ro_mounts="" fsdev_args=() index=0
    # /tmp, /run and /dev/shm are empty tmpfs in the VM: a working directory under one of them (a
    # checkout in /tmp) is shared read-only at its path, so its binaries are still there.
    case "$PWD/" in
    /tmp/* | /run/* | /dev/shm/*)
        fsdev_args+=(-virtfs "local,path=$PWD,mount_tag=ro0,security_model=none,readonly=on,multidevs=remap")
        ro_mounts="ro0=$PWD"
        ;;
    esac
    IFS=':' read -r -a rw_dirs <<<"${VCAN_RW_DIRS:-}"
    for dir in "$job" "${rw_dirs[@]}"; do
        [[ -n "$dir" ]] || continue
        mkdir -p "$dir"
        dir="$(cd "$dir" && pwd)"
        fsdev_args+=(-virtfs "local,path=$dir,mount_tag=rw$index,security_model=none,multidevs=remap")
        rw_mounts+="rw$index=$dir "
        index=$((index + 1))
    done

    # stderr travels on a second serial port through a fifo, so it stays separate and live.
    mkfifo "$job/stderr.fifo"
    cat "$job/stderr.fifo" >&2 &
    timeout --foreground -k 5 "${VCAN_VM_TIMEOUT_S:-1800}" qemu-system-x86_64 \
        -accel tcg -cpu "${VCAN_VM_CPU:-qemu64}" -m "${VCAN_VM_MEMORY_MB:-1024}" -smp "${VCAN_VM_CPUS:-2}" \
        -display none -monitor none -no-reboot \
        -serial stdio -serial "file:$job/stderr.fifo" -serial "file:$vm_dir/console.log" \
        -kernel "$kernel" -initrd "$vm_dir/initrd.gz" \
        -virtfs local,path=/,mount_tag=host,security_model=none,readonly=on,multidevs=remap \
        "${fsdev_args[@]}" \
        -append "console=ttyS2 panic=-1 loglevel=4 vcan_job=$job/command.sh vcan_ro=$ro_mounts vcan_rw=${rw_mounts// /,}" \
        </dev/null || {
        local qemu_status=$?
        [[ $qemu_status == 124 ]] && { log "VM timed out after ${VCAN_VM_TIMEOUT_S:-1800} s"; exit 124; }
        die "qemu exited with status $qemu_status"
    }
    if [[ ! -s "$job/status" ]]; then
        tail -n 30 "$vm_dir/console.log" >&2 || true
        die "the VM gave no exit status (kernel console above, full log in $vm_dir/console.log)"
    fi
    local status
    status="$(cat "$job/status")"
    exit "$status"
}

if host_has_vcan; then
    exec "$@"
fi
run_in_vm "$@"
