#!/usr/bin/env python3
"""A Linux VM with a real SocketCAN bus (vcan0, vcan1) for machines whose kernel has no CAN.

A stock Debian kernel boots under qemu with a tiny initramfs (busybox and the CAN, vcan and
virtio-9p modules, ``init.sh`` beside this file) that mounts the host's ``/`` over virtio-9p
and runs a command in a chroot of it, so the guest sees the host's Python, virtualenv and
checkout at the same paths. qemu emulates the CPU in software (TCG, one vCPU): no KVM is
needed, and none is used (these machines' /dev/kvm is PVM, under which a stock kernel hangs).

    python3 hil_tests/vcan/vm.py prepare            # once: packages, kernel, initramfs (cached)
    python3 hil_tests/vcan/vm.py run -- CMD ARGS... # boot, run CMD in the checkout, power off
    python3 hil_tests/vcan/vm.py status             # prepared or not, and where

``run`` exits with the command's status (125: the VM gave none: it did not boot, or timed out).
The cache lives in ``$ECONAV_VCAN_CACHE`` (default ``~/.cache/econav-vcan``). Standard library
only, so it runs with any python3.

On a Linux host whose kernel has vcan no VM is needed:
``sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0``
(and the same for vcan1).
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import io
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
INIT = HERE / "init.sh"

PACKAGES = {
    "qemu-system-x86": "/usr/bin/qemu-system-x86_64",
    "busybox-static": "/bin/busybox",
    "kmod": "/usr/sbin/depmod",
    "can-utils": "/usr/bin/candump",
}
"""Debian packages the VM needs on the host, each with a file it installs. can-utils is for the
jobs (candump and cansend beside the tests), run from the host's root like everything else."""

KERNEL_META = "linux-image-amd64"
"""Debian's metapackage naming the current stock kernel (linux-image-<abi>-amd64). Not
linux-image-cloud-amd64: it has neither CAN nor 9p."""

MODULES = ("virtio_pci", "9pnet_virtio", "9p", "can_raw", "can_bcm", "can_gw", "vcan")
"""Modules the guest loads (with their dependencies, which modules.dep gives)."""

RECIPE = 1
"""Bump when the initramfs's make-up changes, so ``prepare`` rebuilds a cached one."""

MEMORY_MIB = 3072
"""Guest memory [MiB]: a SIL drive's four Python processes and the test session."""

BOOT_ARGS = "console=ttyS0 quiet loglevel=3 panic=-1"


def cache_dir() -> Path:
    default = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "econav-vcan"
    return Path(os.environ.get("ECONAV_VCAN_CACHE") or default)


def say(text: str) -> None:
    print(f"vcan-vm: {text}", flush=True)


# ---- prepare --------------------------------------------------------------------------------


def missing_packages() -> list[str]:
    return [pkg for pkg, path in PACKAGES.items() if not Path(path).exists()]


def install_packages() -> None:
    missing = missing_packages()
    if not missing:
        return
    command = ["apt-get", "install", "-y", "-q", "--no-install-recommends", *missing]
    if os.geteuid() != 0:
        raise SystemExit(f"vcan-vm: needs the packages {' '.join(missing)}: sudo {' '.join(command)}")
    say(f"installing {' '.join(missing)}")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run(["apt-get", "update", "-q"], check=True, env=env, stdin=subprocess.DEVNULL)
    subprocess.run(command, check=True, env=env, stdin=subprocess.DEVNULL)


def current_kernel_package() -> str:
    """linux-image-<abi>-amd64, the package KERNEL_META depends on (apt's lists needed)."""
    out = subprocess.run(
        ["apt-cache", "depends", KERNEL_META], capture_output=True, text=True, check=True
    ).stdout
    found = re.findall(r"Depends: (linux-image-[0-9][^\s]*-amd64)\b", out)
    if not found:
        subprocess.run(["apt-get", "update", "-q"], check=True, stdin=subprocess.DEVNULL)
        out = subprocess.run(["apt-cache", "depends", KERNEL_META], capture_output=True, text=True).stdout
        found = re.findall(r"Depends: (linux-image-[0-9][^\s]*-amd64)\b", out)
    if not found:
        raise SystemExit(f"vcan-vm: apt knows no {KERNEL_META} (is this Debian, with its main archive?)")
    return found[0]


def fetch_kernel(into: Path) -> Path:
    """The current stock kernel package unpacked under ``into`` (boot/vmlinuz-*, lib/modules/*):
    apt-get download and dpkg-deb -x, nothing installed into /boot."""
    package = current_kernel_package()
    say(f"fetching {package}")
    download = ["apt-get", "download", "-q", "-o", "APT::Sandbox::User=root", package]
    subprocess.run(download, cwd=into, check=True, stdin=subprocess.DEVNULL)
    (deb,) = into.glob("*.deb")
    root = into / "root"
    subprocess.run(["dpkg-deb", "-x", str(deb), str(root)], check=True)
    return root


def kernel_release(root: Path) -> str:
    (vmlinuz,) = root.glob("boot/vmlinuz-*")
    return vmlinuz.name.removeprefix("vmlinuz-")


def module_order(root: Path, release: str) -> list[Path]:
    """MODULES and their dependencies, each after what it needs (depmod's modules.dep)."""
    mod_dir = root / "lib" / "modules" / release
    if not (mod_dir / "modules.dep").exists():
        subprocess.run(["depmod", "-b", str(root), release], check=True)
    deps: dict[str, list[str]] = {}
    for line in (mod_dir / "modules.dep").read_text().splitlines():
        path, _, rest = line.partition(":")
        deps[path] = rest.split()
    by_name = {Path(p).name.split(".ko")[0].replace("-", "_"): p for p in deps}
    order: list[str] = []

    def visit(path: str) -> None:
        if path in order:
            return
        for dep in reversed(deps[path]):  # modules.dep lists the deepest dependency last
            visit(dep)
        order.append(path)

    for name in MODULES:
        if name not in by_name:
            raise SystemExit(f"vcan-vm: kernel {release} has no module {name}")
        visit(by_name[name])
    return [mod_dir / p for p in order]


def cpio_newc(entries: list[tuple[str, int, bytes]]) -> bytes:
    """A newc cpio archive of (name, mode, data) entries (a symlink's data is its target)."""
    out = io.BytesIO()
    for ino, (name, mode, data) in enumerate([*entries, ("TRAILER!!!", 0, b"")], start=1):
        encoded = name.encode() + b"\0"
        fields = (ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(encoded), 0)
        out.write(b"070701" + b"".join(b"%08X" % f for f in fields) + encoded)
        out.write(b"\0" * (-out.tell() % 4))  # header and name, then data, each padded to 4 bytes
        out.write(data)
        out.write(b"\0" * (-out.tell() % 4))
    return out.getvalue()


def build_initramfs(modules: list[Path], target: Path) -> None:
    entries: list[tuple[str, int, bytes]] = [
        (d, 0o40755, b"") for d in ("bin", "dev", "proc", "sys", "mnt", "modules")
    ]
    entries.append(("bin/busybox", 0o100755, Path(PACKAGES["busybox-static"]).read_bytes()))
    entries.append(("bin/sh", 0o120777, b"busybox"))
    entries.append(("init", 0o100755, INIT.read_bytes()))
    for m in modules:
        entries.append((f"modules/{m.name}", 0o100644, m.read_bytes()))
    entries.append(("modules.load", 0o100644, "".join(f"{m.name}\n" for m in modules).encode()))
    tmp = target.with_suffix(".tmp")
    tmp.write_bytes(gzip.compress(cpio_newc(entries), compresslevel=6))
    tmp.rename(target)


def recipe_stamp(release: str) -> dict[str, object]:
    return {
        "recipe": RECIPE,
        "kernel": release,
        "init_sha256": hashlib.sha256(INIT.read_bytes()).hexdigest(),
        "modules": list(MODULES),
    }


def prepare(cache: Path) -> None:
    """Idempotent: a cached VM of the current recipe is kept (delete the cache, or bump RECIPE,
    to fetch the newest kernel). Only the kernel image and the initramfs are kept."""
    if sys.platform != "linux" or os.uname().machine != "x86_64":
        raise SystemExit("vcan-vm: needs an x86_64 Linux host (Debian's amd64 kernel, qemu-system-x86_64)")
    cache.mkdir(parents=True, exist_ok=True)
    install_packages()
    if prepared(cache) is None:
        say(f"ready: kernel {json.loads((cache / 'vm.json').read_text())['kernel']}, {cache} (cached)")
        return
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        root = fetch_kernel(Path(tmp))
        release = kernel_release(root)
        modules = module_order(root, release)
        build_initramfs(modules, cache / "initramfs.cpio.gz")
        shutil.copyfile(root / "boot" / f"vmlinuz-{release}", cache / "vmlinuz")
    (cache / "vm.json").write_text(json.dumps(recipe_stamp(release), indent=2) + "\n")
    say(f"ready: kernel {release}, {len(modules)} modules ({', '.join(m.stem for m in modules)}), {cache}")


def prepared(cache: Path | None = None) -> str | None:
    """None when the VM is ready to run; else why not."""
    cache = cache or cache_dir()
    if missing := missing_packages():
        return f"packages missing: {' '.join(missing)}"
    for name in ("vmlinuz", "initramfs.cpio.gz", "vm.json"):
        if not (cache / name).exists():
            return f"no {cache / name}"
    release = json.loads((cache / "vm.json").read_text()).get("kernel", "")
    if json.loads((cache / "vm.json").read_text()) != recipe_stamp(release):
        return f"{cache} was prepared by an older recipe"
    return None


# ---- run ------------------------------------------------------------------------------------

PASSED_ENV = ("PATH", "HOME", "LANG", "LC_ALL", "VIRTUAL_ENV", "PYTHONPATH", "CI", "TERM")
"""Host variables the job gets (and every ECONAV_* one); TMPDIR is the guest's tmpfs."""


def job_script(command: list[str], cwd: Path, env: dict[str, str]) -> str:
    passed = {k: v for k, v in os.environ.items() if k in PASSED_ENV or k.startswith("ECONAV_")}
    passed.update(env, TMPDIR="/dev/shm", ECONAV_IN_VCAN_VM="1")
    lines = ["set -u"]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in sorted(passed.items())]
    lines += [f"cd {shlex.quote(str(cwd))} || exit 125", shlex.join(command)]
    return "\n".join(lines) + "\n"


def run(
    command: list[str],
    cwd: Path,
    env: dict[str, str] | None = None,
    timeout_s: float = 3600.0,
    memory_mib: int = MEMORY_MIB,
    console: Path | None = None,
    cache: Path | None = None,
) -> int:
    """Boot the VM, run ``command`` in ``cwd`` with vcan0 and vcan1 up, power off; its exit
    status (125 when the VM gave none). The guest's console (the command's output) goes to
    this process's stdout and, if given, to ``console``."""
    cache = cache or cache_dir()
    if (why := prepared(cache)) is not None:
        raise SystemExit(f"vcan-vm: not prepared ({why}): run {Path(__file__)} prepare")
    jobs = cache / "jobs"
    jobs.mkdir(exist_ok=True)
    job = Path(tempfile.mkdtemp(prefix="job-", dir=jobs))
    try:
        (job / "job.sh").write_text(job_script(command, cwd.resolve(), env or {}))
        qemu = [
            PACKAGES["qemu-system-x86"],
            *("-accel", "tcg", "-cpu", "max", "-smp", "1", "-m", str(memory_mib)),
            *("-kernel", str(cache / "vmlinuz"), "-initrd", str(cache / "initramfs.cpio.gz")),
            *("-append", f"{BOOT_ARGS} econav.job={job}"),
            *("-display", "none", "-monitor", "none", "-serial", "stdio", "-no-reboot", "-nodefaults"),
            *("-fsdev", "local,id=hostroot,path=/,security_model=none,multidevs=remap"),
            *("-device", "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot"),
        ]
        started = time.monotonic()
        log = console.open("wb") if console is not None else None
        try:
            proc = subprocess.Popen(qemu, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE)
            assert proc.stdout is not None
            try:
                _copy_console(proc, log, started + timeout_s)
            finally:
                if proc.poll() is None:
                    proc.kill()
                proc.wait()
        finally:
            if log is not None:
                log.close()
        took = time.monotonic() - started
        rc_file = job / "rc"
        if not rc_file.exists():
            say(f"the VM gave no exit status after {took:.0f} s (qemu rc {proc.returncode})")
            return 125
        rc = int(rc_file.read_text().strip() or 125)
        say(f"exit status {rc} after {took:.0f} s in the VM")
        return rc
    finally:
        shutil.rmtree(job, ignore_errors=True)


def _copy_console(proc: subprocess.Popen[bytes], log: io.BufferedWriter | None, deadline: float) -> None:
    import selectors

    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    out = sys.stdout.buffer
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            say("timed out: killing the VM")
            return
        if not sel.select(min(left, 1.0)):
            continue
        chunk = os.read(proc.stdout.fileno(), 65536)
        if not chunk:
            return
        chunk = chunk.replace(b"\r\n", b"\n")
        out.write(chunk)
        out.flush()
        if log is not None:
            log.write(chunk)
            log.flush()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="verb", required=True)
    sub.add_parser("prepare", help="install the packages, fetch the kernel, build the initramfs (cached)")
    sub.add_parser("status", help="prepared or not")
    r = sub.add_parser("run", help="run a command in the VM with vcan0 and vcan1 up")
    r.add_argument("--cwd", type=Path, default=Path.cwd(), help="the command's directory (default: here)")
    r.add_argument("--timeout", type=float, default=3600.0, help="kill the VM after this long [s]")
    r.add_argument("--memory", type=int, default=MEMORY_MIB, help="guest memory [MiB]")
    r.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="set in the job")
    r.add_argument("--console", type=Path, help="also write the guest's console here")
    r.add_argument("command", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    args = p.parse_args(argv)
    cache = cache_dir()
    if args.verb == "prepare":
        prepare(cache)
        return 0
    if args.verb == "status":
        why = prepared(cache)
        print(f"ready: {cache}" if why is None else f"not prepared: {why}")
        return 0 if why is None else 1
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        p.error("run needs a command: run -- CMD ARGS...")
    env = dict(item.split("=", 1) for item in args.env)
    return run(command, args.cwd, env, args.timeout, args.memory, args.console, cache)


if __name__ == "__main__":
    sys.exit(main())
