#!/bin/busybox sh
# /init of the vcan VM (see run-with-vcan.sh): load CAN, bring vcan0 up, mount the host's root
# read-only, run the job's command in a chroot of it, power off.
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for module in $(cat /modules/order); do
    insmod "/modules/$module.ko" || echo "vm-init: insmod $module failed" >/dev/ttyS1
done
ip link set lo up
ip link add dev vcan0 type vcan && ip link set up vcan0
mount -t 9p -o trans=virtio,version=9p2000.L,ro,msize=262144,cache=loose host /host
mount -t proc proc /host/proc
mount -t sysfs sys /host/sys
mount -t devtmpfs dev /host/dev
# QEMU -serial pty (the serial runner's tests) needs /dev/pts; devtmpfs has no pts folder.
mkdir -p /host/dev/pts && mount -t devpts -o ptmxmode=0666 devpts /host/dev/pts
for dir in /tmp /run /dev/shm; do mount -t tmpfs tmpfs "/host$dir" 2>/dev/null; done
# Shares come as tag=path pairs, comma-separated, mounted at the same path: first the read-only
# ones (a working directory under /tmp, hidden by the tmpfs above), then the writable ones. A
# mount point under a tmpfs does not exist yet.
share() {
    for pair in $(echo "$2" | tr ',' ' '); do
        mkdir -p "/host${pair#*=}" 2>/dev/null
        mount -t 9p -o "trans=virtio,version=9p2000.L,msize=262144$1" "${pair%%=*}" "/host${pair#*=}" ||
            echo "vm-init: cannot mount ${pair#*=}" >/dev/ttyS1
    done
}
share ,ro "$vcan_ro"
share "" "$vcan_rw"
stty -F /dev/ttyS0 -onlcr raw 2>/dev/null
stty -F /dev/ttyS1 -onlcr raw 2>/dev/null
chroot /host /bin/bash "$vcan_job" >/dev/ttyS0 2>/dev/ttyS1
sync
poweroff -f
