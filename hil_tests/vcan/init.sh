#!/bin/busybox sh
# /init of the vcan VM's initramfs (vm.py builds it: busybox, this file, the modules in
# modules.load in dependency order). It loads CAN and virtio-9p, mounts the host's / over 9p,
# gives it fresh /proc, /sys, /dev, /dev/pts and a tmpfs /dev/shm, brings up lo, vcan0 and
# vcan1, runs the job named on the kernel command line (econav.job=DIR: DIR/job.sh, in a
# chroot, so the host's Python and virtualenv are at the same paths), writes its exit status
# to DIR/rc and powers off.
/bin/busybox mkdir -p /bin /sbin /proc /sys /dev /mnt
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
say() { echo "vm: $*" >/dev/console; }
die() { say "$*"; sync; poweroff -f; }

while read -r m; do
    insmod "/modules/$m" || die "insmod $m failed"
done </modules.load

job=""
for word in $(cat /proc/cmdline); do
    case "$word" in econav.job=*) job="${word#econav.job=}" ;; esac
done
[ -n "$job" ] || die "no econav.job= on the kernel command line"

# msize 512 KiB: fewer round trips per read; cache=loose: the guest keeps what it read (the
# host's files do not change under a job that only reads them)
mount -t 9p -o trans=virtio,version=9p2000.L,msize=524288,cache=loose hostroot /mnt ||
    die "cannot mount the host's root over 9p"
mount -t proc proc /mnt/proc
mount -t sysfs sysfs /mnt/sys
mount -t devtmpfs devtmpfs /mnt/dev
mkdir -p /mnt/dev/pts /mnt/dev/shm
mount -t devpts devpts /mnt/dev/pts
# the job's TMPDIR: AF_UNIX sockets cannot be bound on a 9p mount
mount -t tmpfs -o mode=1777 tmpfs /mnt/dev/shm

ip link set lo up
for dev in vcan0 vcan1; do
    ip link add dev "$dev" type vcan && ip link set up "$dev" || die "cannot bring up $dev"
done
say "vcan0 and vcan1 up; running $job/job.sh"
chroot /mnt /bin/sh -c "/bin/sh '$job/job.sh' </dev/null >/dev/console 2>&1; echo \$? >'$job/rc'"
sync
say "job done (rc $(cat "/mnt$job/rc" 2>/dev/null || echo missing)); powering off"
poweroff -f
