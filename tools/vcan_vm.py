#!/usr/bin/env python3
"""Run a command inside a QEMU guest whose kernel has SocketCAN, with a real ``vcan0``.

The host kernel here has no CAN.  Recipe (docs/protocols.md):

* Debian's kernel package (``linux-image-amd64``'s dependency) is fetched with
  ``apt-get download`` and unpacked with ``dpkg -x`` into ``.cache/vcan-vm/``;
* a busybox-static initramfs loads virtio/9p/overlay/CAN modules (dependencies read from each
  module's ``.modinfo``), mounts the host root read-only over 9p with a tmpfs overlay and the
  project directory read-write at its own path, creates ``vcan0``, brings up ``lo`` and runs
  the command in a chroot of that root;
* ``qemu-system-x86_64`` boots it (KVM only where ``kvm_intel``/``kvm_amd`` is loaded, TCG
  otherwise); the command's exit code comes back through the shared project directory.

Usage: ``tools/vcan-vm [--memory MB] [--timeout S] -- COMMAND ...``  (run from the project).
Exit code: the command's (99 if ``vcan0`` could not be created in the guest); 3 if the guest
failed (could not be built from the kernel package, did not boot, timed out, reported no exit
code); 4 only if a prerequisite is missing on this machine: a tool, or no kernel package
reachable through apt (the message says which).
"""

from __future__ import annotations

import argparse
import gzip
import io
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

MODULES = ("virtio_pci", "9pnet_virtio", "9p", "overlay", "can_raw", "vcan")
MISSING = 4
GUEST_FAILED = 3


class MissingError(Exception):
    """A prerequisite this machine lacks (not a failure of the guest)."""


def sh(*argv: str, cwd: Path | None = None) -> str:
    """Run a command, return its stdout (raises on failure)."""
    return subprocess.run(argv, check=True, capture_output=True, text=True, cwd=cwd).stdout


def _why(err: subprocess.CalledProcessError) -> str:
    """Return the last line the failed command printed (apt puts the reason there)."""
    lines = (err.stderr or err.stdout or "").strip().splitlines()
    return lines[-1] if lines else f"exit code {err.returncode}"


def kernel_package() -> str:
    """Name of the kernel package linux-image-amd64 depends on.

    :raises MissingError: apt knows no such package (no Debian sources, or no ``apt-get update``).
    """
    try:
        out = sh("apt-cache", "depends", "linux-image-amd64")
    except subprocess.CalledProcessError as err:
        why = f"no kernel package reachable: apt-cache depends linux-image-amd64: {_why(err)}"
        raise MissingError(why) from err
    for line in out.splitlines():
        if "Depends:" in line and "linux-image-" in line:
            return line.split("Depends:")[1].strip()
    raise MissingError("no kernel package reachable: apt-cache finds no linux-image-amd64 kernel")


def fetch_kernel(cache: Path) -> tuple[Path, Path]:
    """Return (vmlinuz, modules dir), downloading and unpacking once.

    :raises MissingError: the kernel package cannot be downloaded.
    """
    root = cache / "kernel"
    if not (root / "boot").is_dir():
        pkg = kernel_package()
        cache.mkdir(parents=True, exist_ok=True)
        try:
            sh("apt-get", "download", pkg, cwd=cache)
        except subprocess.CalledProcessError as err:
            why = f"no kernel package reachable: apt-get download {pkg}: {_why(err)}"
            raise MissingError(why) from err
        deb = next(cache.glob(f"{pkg}_*.deb"))
        try:
            sh("dpkg", "-x", str(deb), str(root))
        except subprocess.CalledProcessError:
            shutil.rmtree(root, ignore_errors=True)  # no half-unpacked kernel in the cache
            raise
        finally:
            deb.unlink()
    vmlinuz = next((root / "boot").glob("vmlinuz-*"))
    mods = next((root / "lib" / "modules").iterdir())
    return vmlinuz, mods


def module_index(mods: Path) -> dict[str, Path]:
    """Map module names (with _) to their .ko files."""
    idx = {}
    for ko in mods.rglob("*.ko"):
        idx[ko.stem.replace("-", "_")] = ko
    return idx


def depends(ko: Path) -> list[str]:
    """Dependencies from the module's .modinfo section (no modinfo binary needed)."""
    data = ko.read_bytes()
    i = data.find(b"\0depends=")
    if i < 0:
        return []
    j = data.index(b"\0", i + 1)
    value = data[i + len(b"\0depends=") : j].decode()
    return [d.replace("-", "_") for d in value.split(",") if d]


def load_order(idx: dict[str, Path], wanted: tuple[str, ...]) -> list[Path]:
    """Modules to insmod, dependencies first (built-in ones skipped)."""
    order: list[Path] = []
    seen: set[str] = set()

    def visit(name: str) -> None:
        if name in seen:
            return
        seen.add(name)
        if name not in idx:
            return  # built into the kernel
        for dep in depends(idx[name]):
            visit(dep)
        order.append(idx[name])

    for w in wanted:
        visit(w)
    return order


INIT = r"""#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for m in $(cat /modules.order); do insmod /lib/modules/$m || echo "vcan-vm: insmod $m failed"; done
WORK=$(cat /workdir)
mkdir -p /host /upper /newroot
mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize=262144 hostroot /host
mount -t tmpfs -o size=1g tmpfs /upper
mkdir -p /upper/u /upper/w
mount -t overlay overlay -o lowerdir=/host,upperdir=/upper/u,workdir=/upper/w /newroot
mount -t proc proc /newroot/proc
mount -t sysfs sys /newroot/sys
mount -t devtmpfs dev /newroot/dev
mount -t tmpfs tmpfs /newroot/tmp
mount -t tmpfs tmpfs /newroot/run
# the project last: it may live under /tmp (CI clones do), which the tmpfs above would hide
mkdir -p /newroot$WORK
mount -t 9p -o trans=virtio,version=9p2000.L,cache=none,msize=262144 work /newroot$WORK
chroot /newroot /bin/bash $WORK/.vcan-vm/run.sh
echo $? > /newroot$WORK/.vcan-vm/exit
sync
poweroff -f
"""

RUN = """#!/bin/bash
ip link set lo up
ip link add dev vcan0 type vcan && ip link set up vcan0 || exit 99
export HOME=/root PATH={path} VCAN_VM=1 {env}
cd {work}
{cmd}
"""


def cpio_newc(files: dict[str, tuple[bytes, int]]) -> bytes:
    """Return a newc cpio archive of ``{path: (content, mode)}`` (directories: b'')."""
    out = io.BytesIO()
    ino = 1
    for name, (data, mode) in [*files.items(), ("TRAILER!!!", (b"", 0))]:
        nb = name.encode() + b"\0"
        hdr = "070701" + "".join(
            f"{v:08X}" for v in (ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(nb), 0)
        )
        out.write(hdr.encode() + nb)
        out.write(b"\0" * ((4 - (110 + len(nb)) % 4) % 4))
        out.write(data)
        out.write(b"\0" * ((4 - len(data) % 4) % 4))
        ino += 1
    return out.getvalue()


def initramfs(mods: Path, work: Path) -> bytes:
    """Build the gzipped initramfs: busybox, /init, the modules, the project path."""
    busybox = Path(shutil.which("busybox") or "/bin/busybox")
    if not busybox.is_file():
        raise FileNotFoundError("busybox")
    files: dict[str, tuple[bytes, int]] = {}
    for d in ("bin", "dev", "proc", "sys", "lib", "lib/modules"):
        files[d] = (b"", 0o040755)
    files["bin/busybox"] = (busybox.read_bytes(), 0o100755)
    files["init"] = (INIT.encode(), 0o100755)
    order = load_order(module_index(mods), MODULES)
    for ko in order:
        files[f"lib/modules/{ko.name}"] = (ko.read_bytes(), 0o100644)
    files["modules.order"] = (" ".join(k.name for k in order).encode(), 0o100644)
    files["workdir"] = (str(work).encode(), 0o100644)
    return gzip.compress(cpio_newc(files), compresslevel=1)


def accel() -> list[str]:
    """KVM where a real KVM module is loaded, TCG otherwise (docs/protocols.md)."""
    mods = Path("/proc/modules").read_text() if Path("/proc/modules").exists() else ""
    if Path("/dev/kvm").exists() and ("kvm_intel" in mods or "kvm_amd" in mods):
        return ["-enable-kvm", "-cpu", "host"]
    return ["-accel", "tcg", "-cpu", "max"]


def main(argv: list[str]) -> int:
    """Prepare and boot the guest; return the command's exit code."""
    ap = argparse.ArgumentParser(prog="vcan-vm", description=__doc__.splitlines()[0])
    ap.add_argument("--memory", type=int, default=2048, help="guest memory (MB)")
    ap.add_argument("--timeout", type=float, default=900.0, help="give up after S seconds")
    ap.add_argument("--env", action="append", default=[], help="NAME=VALUE for the command")
    ap.add_argument("command", nargs=argparse.REMAINDER)
    args = ap.parse_args(argv)
    cmd = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not cmd:
        ap.error("no command")
    for tool in ("qemu-system-x86_64", "busybox", "apt-get", "apt-cache", "dpkg"):
        if shutil.which(tool) is None:
            print(f"vcan-vm: {tool} not found", file=sys.stderr)
            return MISSING
    work = Path.cwd().resolve()
    state = work / ".vcan-vm"
    state.mkdir(exist_ok=True)
    (state / "exit").unlink(missing_ok=True)
    try:
        vmlinuz, mods = fetch_kernel(work / ".cache" / "vcan-vm")
        initrd = initramfs(mods, work)
    except MissingError as err:
        print(f"vcan-vm: {err}", file=sys.stderr)
        return MISSING
    except (subprocess.CalledProcessError, OSError, StopIteration) as err:
        why = _why(err) if isinstance(err, subprocess.CalledProcessError) else repr(err)
        print(f"vcan-vm: cannot build the guest from the kernel package: {why}", file=sys.stderr)
        return GUEST_FAILED
    (state / "initrd.gz").write_bytes(initrd)
    env = " ".join(shlex.quote(e) for e in args.env)
    (state / "run.sh").write_text(
        RUN.format(
            path=os.environ.get("PATH", "/usr/bin:/bin"),
            env=env,
            work=shlex.quote(str(work)),
            cmd=" ".join(shlex.quote(c) for c in cmd),
        )
    )
    qemu = [
        "qemu-system-x86_64", *accel(), "-m", str(args.memory), "-smp", "1",
        "-nographic", "-no-reboot", "-kernel", str(vmlinuz), "-initrd", str(state / "initrd.gz"),
        "-append", "console=ttyS0 panic=-1 quiet loglevel=3",
        "-fsdev", "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap",
        "-device", "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot",
        "-fsdev", f"local,id=work,path={work},security_model=none",
        "-device", "virtio-9p-pci,fsdev=work,mount_tag=work",
    ]  # fmt: skip
    t0 = time.monotonic()
    try:
        proc = subprocess.run(qemu, stdin=subprocess.DEVNULL, timeout=args.timeout, check=False,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
        console = proc.stdout.decode("utf-8", "replace")
    except subprocess.TimeoutExpired as err:
        console = (err.stdout or b"").decode("utf-8", "replace")
        print(console[-4000:])
        print(f"vcan-vm: guest timed out after {args.timeout:g} s", file=sys.stderr)
        return GUEST_FAILED
    print(console.replace("\r", ""), end="")
    code_file = state / "exit"
    if not code_file.exists():
        print(
            f"vcan-vm: the guest reported no exit code ({time.monotonic() - t0:.0f} s)",
            file=sys.stderr,
        )
        return GUEST_FAILED
    code = int(code_file.read_text().strip() or GUEST_FAILED)
    print(f"vcan-vm: guest exit code {code} after {time.monotonic() - t0:.0f} s", file=sys.stderr)
    return code


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
