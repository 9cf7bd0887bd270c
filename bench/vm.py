"""Run a command in a small VM whose kernel has vcan (`turner vm`, turner/vm.py).

What it does and why, its options and examples: the manual in turner/vm.py
(`--help` shows it).
"""

from __future__ import annotations

import hashlib
import json
import lzma
import os
import platform
import resource
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from plc.emulation import ACCEL_ENV, TCG_SCALE, startup_scale

# Top-level modules the guest needs (sch_netem: a transmit queue that holds frames,
# for the ENOBUFS checks; sch_prio, cls_basic and em_canid: hold only one sender's
# frames, by CAN id, for the fault row); modprobe --show-depends adds what they need.
# The guest cannot load modules on demand (its root is the host's, without its
# kernel's modules), so every one is loaded at boot.
MODULES = (
    "virtio_pci",
    "9pnet_virtio",
    "9p",
    "vcan",
    "can-raw",
    "sch_netem",
    "sch_prio",
    "cls_basic",
    "em_canid",
)
KVM_BOOT_TIMEOUT_S = 15.0
TCG_BOOT_TIMEOUT_S = 600.0  # a safety bound: boots in ~5-20 s idle, minutes on a starved host
BOOTED = "TURNER-VM-BOOTED"
TCG_TIME_SCALE = TCG_SCALE  # waits under software emulation on a shared host (time_scale)
MEMORY_MIB = 2048
# Environment passed into the guest (everything else starts clean).
PASS_ENV = ("TERM", "LANG", "LC_ALL", "PYTHONPATH", "PYTHONHASHSEED", "TZ")
PASS_ENV_PREFIXES = ("TURNER_", "CAN_", "PYTEST_", "HYPOTHESIS_")

INIT = r"""#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
for m in $(cat /modules); do insmod /lib/modules/$m.ko || echo "turner-vm: insmod $m failed"; done
param() { sed -n "s/.*turner\.$1=\([^ ]*\).*/\1/p" /proc/cmdline; }
die() { echo "turner-vm: $*"; poweroff -f; }
OPTS=trans=virtio,version=9p2000.L,msize=524288
mkdir -p /host
mount -t 9p -o $OPTS,ro,cache=loose hostroot /host || die "cannot mount the host's root"
mount -t proc proc /host/proc
mount -t sysfs sysfs /host/sys
mount -o bind /dev /host/dev
mkdir -p /host/dev/pts /host/dev/shm
mount -t devpts devpts /host/dev/pts
mount -t tmpfs tmpfs /host/dev/shm
mount -t tmpfs tmpfs /host/tmp
mount -t tmpfs tmpfs /host/run
# The shares after the tmpfs mounts: a folder under /tmp stays the host's.
# The checkout (and the working directory, the Python environment) read-only at
# their own paths first, so one under the host's /tmp is there too.
for i in 0 1 2; do
  RO=$(param ro$i)
  [ -n "$RO" ] || continue
  mkdir -p /host$RO 2>/dev/null
  mount -t 9p -o $OPTS,ro,cache=loose ro$i /host$RO || die "cannot mount the checkout $RO"
done
JOB=$(param job)
WRITABLE=$(param writable)
mkdir -p /host$JOB 2>/dev/null
mount -t 9p -o $OPTS job /host$JOB || die "cannot mount the job folder $JOB"
if [ -n "$WRITABLE" ]; then
  mkdir -p /host$WRITABLE 2>/dev/null
  mount -t 9p -o $OPTS writable /host$WRITABLE || die "cannot mount $WRITABLE"
fi
ip link set lo up
ip link add dev vcan0 type vcan || die "cannot create vcan0"
ip link set up vcan0
echo TURNER-VM-BOOTED
chroot /host /bin/sh $JOB/job.sh >/host$JOB/stdout 2>/host$JOB/stderr
echo $? >/host$JOB/rc
sync
poweroff -f
"""


# The cache is rebuilt when the init script or the module list changes.
INIT_VERSION = hashlib.sha256((INIT + " ".join(MODULES)).encode()).hexdigest()[:12]


class VmError(RuntimeError):
    """The VM could not be built or booted; the message says what to do."""


def cache_dir() -> Path:
    return Path(os.environ.get("TURNER_VM_CACHE") or Path.home() / ".cache" / "turner" / "vm")


def time_scale() -> float:
    """How much longer start-up waits should be here: 1 on real hardware and
    under KVM, ``TCG_TIME_SCALE`` in a guest under software emulation."""
    return startup_scale()


def missing_tools() -> list[str]:
    """Debian packages whose tools the VM needs and that are not installed."""
    need = {
        "qemu-system-x86_64": "qemu-system-x86",
        "cpio": "cpio",
        "depmod": "kmod",
        "candump": "can-utils",
    }
    path = os.environ.get("PATH", "") + ":/usr/sbin:/sbin"
    missing = [pkg for tool, pkg in need.items() if shutil.which(tool, path=path) is None]
    if _busybox() is None:
        missing.append("busybox-static")
    return missing


def _busybox() -> Path | None:
    for p in (Path("/bin/busybox"), Path("/usr/bin/busybox")):
        if p.exists() and b"interpreter" not in _file_header(p):
            return p
    return None


def _file_header(path: Path) -> bytes:
    """A static binary has no PT_INTERP; a cheap check without `file`."""
    with open(path, "rb") as f:
        head = f.read(4096)
    return b"interpreter" if b"/lib64/ld-linux" in head or b"/lib/ld-" in head else b""


def available() -> str | None:
    """None if the VM can run here, else why not (for skips and messages)."""
    if platform.machine() != "x86_64" or sys.platform != "linux":
        return "the VM bench needs an x86_64 Linux host"
    missing = missing_tools()
    if missing:
        return f"missing packages: sudo apt-get install -y {' '.join(missing)}"
    return None


# -- build ------------------------------------------------------------------------------


def _run(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)  # type: ignore[call-overload]
    except FileNotFoundError as err:
        raise VmError(f"{cmd[0]} not found: {available() or err}") from err
    except subprocess.CalledProcessError as err:
        raise VmError(f"{' '.join(cmd)} failed: {err.stderr.strip()[-400:]}") from err


def kernel_package() -> str:
    """The versioned kernel package the metapackage linux-image-amd64 points to."""
    wanted = os.environ.get("TURNER_VM_KERNEL_PACKAGE")
    if wanted:
        return wanted
    out = _run(["apt-cache", "depends", "linux-image-amd64"]).stdout
    for line in out.splitlines():
        line = line.strip()
        if line.startswith("Depends: linux-image-"):
            return line.split()[1]
    raise VmError("apt-cache knows no linux-image-amd64 (apt-get update first?)")


def built(cache: Path | None = None) -> bool:
    cache = cache or cache_dir()
    try:
        meta = json.loads((cache / "kernel.json").read_text())
    except (OSError, ValueError):
        return False
    return (
        meta.get("init_version") == INIT_VERSION
        and (cache / "vmlinuz").exists()
        and (cache / "initramfs.img").exists()
    )


def build(cache: Path | None = None, force: bool = False, say=print) -> Path:
    """Fetch the kernel package and build the initramfs into ``cache`` (once)."""
    cache = cache or cache_dir()
    if built(cache) and not force:
        return cache
    why = available()
    if why:
        raise VmError(f"cannot build the VM: {why}")
    package = kernel_package()
    say(f"turner vm: building the VM once into {cache}: apt-get download {package} (~70 MB)")
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="turner-vm-build-", dir=cache) as tmp:
        work = Path(tmp)
        os.chmod(work, 0o755)  # apt-get download as root drops to _apt
        _run(["apt-get", "download", "-q", package], cwd=work)
        debs = sorted(work.glob("linux-image-*.deb"))
        if not debs:
            raise VmError(f"apt-get download {package} left no .deb in {work}")
        root = work / "root"
        _run(["dpkg-deb", "-x", str(debs[0]), str(root)])
        versions = sorted(p.name for p in (root / "lib" / "modules").iterdir())
        if not versions:
            raise VmError(f"{package} holds no modules")
        kver = versions[-1]
        _run(["depmod", "-b", str(root), kver])
        order: list[Path] = []
        for module in MODULES:
            out = _run(["modprobe", "-d", str(root), "-S", kver, "--show-depends", module]).stdout
            for line in out.splitlines():
                parts = line.split()
                if parts and parts[0] == "insmod" and Path(parts[1]) not in order:
                    order.append(Path(parts[1]))
        initrd = work / "initrd"
        for sub in ("bin", "dev", "proc", "sys", "lib/modules"):
            (initrd / sub).mkdir(parents=True, exist_ok=True)
        shutil.copy2(_busybox(), initrd / "bin" / "busybox")
        names = []
        for ko in order:
            name = ko.name.split(".ko")[0]
            data = ko.read_bytes()
            if ko.name.endswith(".xz"):
                data = lzma.decompress(data)
            elif ko.name.endswith(".zst"):
                import zstandard

                data = zstandard.ZstdDecompressor().decompress(data, max_output_size=64 << 20)
            (initrd / "lib" / "modules" / f"{name}.ko").write_bytes(data)
            names.append(name)
        (initrd / "modules").write_text("\n".join(names) + "\n")
        init = initrd / "init"
        init.write_text(INIT)
        init.chmod(0o755)
        files = sorted(str(p.relative_to(initrd)) for p in initrd.rglob("*"))
        listing = ("\n".join(["."] + files) + "\n").encode()
        proc = subprocess.run(
            ["cpio", "-o", "-H", "newc", "--quiet", "-R", "0:0"],
            input=listing,
            cwd=initrd,
            capture_output=True,
        )
        if proc.returncode != 0:
            raise VmError(f"cpio failed: {proc.stderr.decode(errors='replace')[-400:]}")
        (cache / "initramfs.img.new").write_bytes(proc.stdout)
        shutil.copy2(root / "boot" / f"vmlinuz-{kver}", cache / "vmlinuz.new")
        os.replace(cache / "initramfs.img.new", cache / "initramfs.img")
        os.replace(cache / "vmlinuz.new", cache / "vmlinuz")
        meta = {
            "package": package,
            "kernel": kver,
            "modules": names,
            "init_version": INIT_VERSION,
        }
        (cache / "kernel.json").write_text(json.dumps(meta, indent=2) + "\n")
    say(f"turner vm: kernel {kver} and initramfs ready in {cache}")
    return cache


# -- run --------------------------------------------------------------------------------


def _kvm_usable(cache: Path) -> bool:
    if not os.access("/dev/kvm", os.R_OK | os.W_OK):
        return False
    if Path("/sys/module/kvm_pvm").exists():
        # These hosts' /dev/kvm is PVM (kvm_pvm, nested virtualisation without
        # VMX): it runs only PVM-enabled guest kernels, Debian's hangs after
        # "Probing EDD".
        return False
    marker = cache / "kvm-hangs"
    return not (marker.exists() and marker.read_text().strip() == platform.release())


def _guest_env(accel: str) -> dict[str, str]:
    env = {
        "PATH": os.environ.get("PATH", "/usr/local/bin:/usr/bin:/bin") + ":/usr/sbin:/sbin",
        "HOME": "/tmp/home",
        "PYTHONDONTWRITEBYTECODE": "1",  # the checkout is read-only in the guest
        "MPLCONFIGDIR": "/tmp/matplotlib",
        ACCEL_ENV: accel,
    }
    for key, value in os.environ.items():
        if key in PASS_ENV or key.startswith(PASS_ENV_PREFIXES):
            env.setdefault(key, value)
    env[ACCEL_ENV] = accel
    return env


def _write_job(job: Path, cmd: list[str], cwd: Path, accel: str, fonts: Path | None = None) -> None:
    exports = "\n".join(
        f"export {k}={shlex.quote(v)}" for k, v in sorted(_guest_env(accel).items())
    )
    fonts_line = (
        f'mkdir -p "$MPLCONFIGDIR" && cp {shlex.quote(str(fonts))}/fontlist-*.json '
        '"$MPLCONFIGDIR"/ 2>/dev/null\n'
        if fonts is not None
        else ""
    )
    lost = shlex.quote(f"turner vm: the working directory {cwd} is not in the guest")
    (job / "job.sh").write_text(
        f'{exports}\nmkdir -p "$HOME"\n{fonts_line}'
        f"cd {shlex.quote(str(cwd))} || {{ echo {lost} >&2; exit 125; }}\n"
        f"exec {shlex.join(cmd)}\n"
    )
    for name in ("stdout", "stderr", "rc", "console.log"):
        (job / name).unlink(missing_ok=True)


MAX_READ_ONLY_SHARES = 3  # the init script's loop: ro0, ro1, ro2


def checkout_root() -> Path:
    """The tree this `turner` runs from (the folder that holds bench/)."""
    return Path(__file__).resolve().parents[1]


def read_only_shares(cwd: Path, writable: Path | None = None) -> list[Path]:
    """The folders the guest mounts read-only at their own paths over its root:
    the checkout, the working directory and the Python environment.

    The guest's root is the host's, but with its own tmpfs on /tmp and /run:
    without their own shares a checkout (or a virtualenv) under the host's /tmp
    is not there and the job cannot even ``cd`` into it. A folder inside
    another share (or inside ``writable``) needs none; parents come first."""
    wanted = [checkout_root(), cwd.resolve(), Path(sys.prefix).resolve()]
    covers = [writable.resolve()] if writable is not None else []
    out: list[Path] = []
    for path in sorted(set(wanted), key=lambda p: len(p.parts)):
        if path == Path("/") or any(path.is_relative_to(c) for c in [*covers, *out]):
            continue
        if any(c.isspace() for c in str(path)):
            raise VmError(f"{path}: the VM cannot share a path with whitespace; clone elsewhere")
        out.append(path)
    return out[:MAX_READ_ONLY_SHARES]


def _qemu_args(
    cache: Path, job: Path, writable: Path | None, accel: str, read_only: Sequence[Path] = ()
) -> list[str]:
    append = f"console=ttyS0 quiet panic=-1 edd=off turner.job={job}"
    shares = [
        "-virtfs",
        "local,path=/,mount_tag=hostroot,security_model=passthrough,readonly=on,"
        "multidevs=remap,id=hostroot",
        "-virtfs",
        f"local,path={job},mount_tag=job,security_model=passthrough,id=job",
    ]
    for i, path in enumerate(read_only[:MAX_READ_ONLY_SHARES]):
        append += f" turner.ro{i}={path}"
        shares += [
            "-virtfs",
            f"local,path={path},mount_tag=ro{i},security_model=passthrough,readonly=on,"
            f"multidevs=remap,id=ro{i}",
        ]
    if writable is not None:
        append += f" turner.writable={writable}"
        shares += [
            "-virtfs",
            f"local,path={writable},mount_tag=writable,security_model=passthrough,id=writable",
        ]
    cpu = (
        ["-accel", "kvm", "-cpu", "host"]
        if accel == "kvm"
        else ["-accel", "tcg,thread=multi", "-cpu", "max"]
    )
    return [
        "qemu-system-x86_64",
        *cpu,
        "-m",
        str(MEMORY_MIB),
        "-smp",
        str(min(2, os.cpu_count() or 1)),
        "-nodefaults",
        "-no-reboot",
        "-display",
        "none",
        "-serial",
        f"file:{job / 'console.log'}",
        "-kernel",
        str(cache / "vmlinuz"),
        "-initrd",
        str(cache / "initramfs.img"),
        "-append",
        append,
        *shares,
    ]


class _Relay(threading.Thread):
    """Copies what the guest writes to the job's stdout/stderr files to ours."""

    def __init__(self, job: Path, out, err) -> None:
        super().__init__(name="vm-relay", daemon=True)
        self._files = [(job / "stdout", out), (job / "stderr", err)]
        self._offsets = [0, 0]
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(0.1):
            self.pump()
        self.pump()

    def pump(self) -> None:
        for i, (path, sink) in enumerate(self._files):
            try:
                with open(path, "rb") as f:
                    f.seek(self._offsets[i])
                    data = f.read()
            except OSError:
                continue
            if data:
                self._offsets[i] += len(data)
                sink.write(data)
                sink.flush()


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _booted(console: Path) -> bool:
    try:
        return BOOTED.encode() in console.read_bytes()
    except OSError:
        return False


def _console_tail(job: Path, n: int = 25) -> str:
    try:
        lines = (job / "console.log").read_text(errors="replace").splitlines()
    except OSError:
        return "(no console output)"
    return "\n".join(lines[-n:])


def _font_cache(cache: Path) -> Path:
    """Matplotlib's font list, built once on the host: in the guest (a fresh
    tmpfs each boot) building it costs minutes of emulated CPU per run."""
    fonts = cache / "matplotlib"
    if not any(fonts.glob("fontlist-*.json")):
        fonts.mkdir(parents=True, exist_ok=True)
        subprocess.run(
            [sys.executable, "-c", "import matplotlib.font_manager"],
            env={**os.environ, "MPLCONFIGDIR": str(fonts)},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            timeout=300,
            check=False,
        )
    return fonts


def _compile_checkout(cwd: Path) -> None:
    """Byte-compile the checkout's packages on the host first: the guest sees
    them read-only and would otherwise compile every changed module in every
    process, at emulated speed."""
    if not (cwd / "pyproject.toml").exists():
        return
    packages = [str(p.parent) for p in cwd.glob("*/__init__.py")]
    if packages:
        subprocess.run(
            [sys.executable, "-m", "compileall", "-q", "-j0", *packages],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"},
            check=False,
        )


def _remove_stale_jobs(jobs: Path) -> None:
    """Job folders of runs whose process is gone (killed before its cleanup)."""
    for folder in jobs.iterdir():
        pid = folder.name.split("-", 1)[0]
        if pid.isdigit() and not Path(f"/proc/{pid}").exists():
            shutil.rmtree(folder, ignore_errors=True)


def run_in_vm(
    cmd: list[str],
    writable: Path | None = None,
    cwd: Path | None = None,
    accel: str = "auto",
    timeout_s: float | None = None,
    out=None,
    err=None,
    say=None,
) -> int:
    """Boot the VM, run ``cmd`` in it, return its exit status (see the module doc).

    ``out``/``err`` receive the command's output as bytes (default: ours).
    Raises ``VmError`` if the VM cannot be built or does not boot."""
    say = say or (lambda msg: print(msg, file=sys.stderr, flush=True))
    out = out or sys.stdout.buffer
    err = err or sys.stderr.buffer
    cache = build(say=say)
    cwd = (cwd or Path.cwd()).resolve()
    _compile_checkout(cwd)
    fonts = _font_cache(cache)
    if writable is not None:
        writable = writable.resolve()
        if any(c.isspace() for c in str(writable)):
            raise VmError(f"--writable {writable}: the path must not contain whitespace")
        writable.mkdir(parents=True, exist_ok=True)
    read_only = read_only_shares(cwd, writable)
    jobs = cache / "jobs"
    jobs.mkdir(parents=True, exist_ok=True)
    _remove_stale_jobs(jobs)
    job = Path(tempfile.mkdtemp(prefix=f"{os.getpid()}-", dir=jobs))
    os.chmod(job, 0o755)
    tries = ["tcg"] if accel == "tcg" else ["kvm"] if accel == "kvm" else []
    if not tries:
        tries = ["kvm", "tcg"] if _kvm_usable(cache) else ["tcg"]
    try:
        for i, how in enumerate(tries):
            _write_job(job, cmd, cwd, how, fonts)
            qemu = subprocess.Popen(
                _qemu_args(cache, job, writable, how, read_only),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=open(job / "qemu.err", "wb"),  # noqa: SIM115 - closed with the process
            )
            boot_timeout = KVM_BOOT_TIMEOUT_S if how == "kvm" else TCG_BOOT_TIMEOUT_S
            t0 = time.monotonic()
            while not _booted(job / "console.log"):
                if qemu.poll() is not None or time.monotonic() - t0 > boot_timeout:
                    break
                time.sleep(0.1)
            if not _booted(job / "console.log"):
                qemu.kill()
                qemu.wait()
                qemu_err = (job / "qemu.err").read_text(errors="replace").strip()
                if how == "kvm" and i + 1 < len(tries):
                    say(
                        f"turner vm: the KVM guest did not boot within {boot_timeout:.0f} s; "
                        "using TCG (software emulation, slower) from now on"
                    )
                    (cache / "kvm-hangs").write_text(platform.release() + "\n")
                    continue
                raise VmError(
                    f"the VM ({how}) did not boot within {boot_timeout:.0f} s.\n"
                    f"qemu: {qemu_err[-400:]}\nconsole:\n{_console_tail(job)}"
                )
            say(
                f"turner vm: booted ({how}) in {time.monotonic() - t0:.1f} s; "
                f"running {shlex.join(cmd)}"
            )
            relay = _Relay(job, out, err)
            relay.start()
            cpu0 = _children_cpu_s()
            t_run = time.monotonic()
            try:
                qemu.wait(timeout=timeout_s)
                # qemu's CPU time: the emulation's cost whatever else loads the host
                say(
                    f"turner vm: command ended after {time.monotonic() - t_run:.1f} s wall, "
                    f"qemu used {_children_cpu_s() - cpu0:.1f} s CPU"
                )
            except subprocess.TimeoutExpired:
                qemu.kill()
                qemu.wait()
                raise VmError(
                    f"the command did not end within {timeout_s:.0f} s; VM stopped"
                ) from None
            finally:
                relay.done.set()
                relay.join()
            try:
                return int((job / "rc").read_text().strip())
            except (OSError, ValueError):
                raise VmError(
                    f"the VM ended without the command's exit status.\nconsole:\n"
                    f"{_console_tail(job)}"
                ) from None
        raise VmError("no accelerator left to try")
    finally:
        shutil.rmtree(job, ignore_errors=True)


# -- command line -----------------------------------------------------------------------
