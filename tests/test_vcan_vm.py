"""tools/vcan-vm: its pure parts without QEMU, and a python-can round trip on a real vcan0.

The round trip is marked socketcan: it runs where vcan0 exists (natively or in the micro-VM
of `make test-vcan`).
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import lzma
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str, path: Path):
    loader = importlib.machinery.SourceFileLoader(name, str(path))
    spec = importlib.util.spec_from_loader(name, loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


vm = _load("vcan_vm_script", ROOT / "tools" / "vcan-vm")


# --- argument parsing ------------------------------------------------------------------


def test_options_before_double_dash_command_after():
    args, command = vm.parse_args(["--timeout", "30", "--cache", "/x", "--", "pytest", "-v"])
    assert args.timeout == 30.0
    assert args.cache == Path("/x")
    assert args.accel == "auto" and not args.vm
    assert command == ["pytest", "-v"]


def test_command_options_are_not_taken_as_ours():
    args, command = vm.parse_args(["--", "python", "--timeout", "1", "--", "x"])
    assert args.timeout == vm.DEFAULT_TIMEOUT
    assert command == ["python", "--timeout", "1", "--", "x"]


def test_default_cache_follows_xdg_cache_home(monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", "/somewhere")
    args, _ = vm.parse_args(["--", "true"])
    assert args.cache == Path("/somewhere/clutch-hil/vcan-vm")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["true"], "after `--`"),
        (["--"], "no COMMAND"),
        (["--timeout", "0", "--", "true"], "more than 0"),
        (["--timeout", "soon", "--", "true"], "not a number"),
        (["--accel", "hvf", "--", "true"], "invalid choice"),
        (["--smp", "0", "--", "true"], "at least 1"),
    ],
)
def test_bad_usage_exits_2_with_a_message(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        vm.parse_args(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_script_runs_and_reports_bad_usage():
    result = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "vcan-vm"), "true"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "put it after `--`" in result.stderr


# --- kernel modules and packages -------------------------------------------------------

MODULES_DEP = """\
kernel/fs/9p/9p.ko: kernel/net/9p/9pnet.ko kernel/fs/fscache/fscache.ko kernel/fs/netfs/netfs.ko
kernel/fs/netfs/netfs.ko:
kernel/fs/fscache/fscache.ko: kernel/fs/netfs/netfs.ko
kernel/net/9p/9pnet.ko:
kernel/net/9p/9pnet_virtio.ko: kernel/net/9p/9pnet.ko kernel/drivers/virtio/virtio.ko
kernel/drivers/virtio/virtio.ko:
kernel/drivers/net/can/dev/can-dev.ko:
kernel/drivers/net/can/vcan.ko.xz: kernel/drivers/net/can/dev/can-dev.ko
kernel/net/can/can.ko:
kernel/net/can/can-raw.ko: kernel/net/can/can.ko
"""


def test_module_order_puts_dependencies_first_and_skips_builtins():
    order = vm.module_load_order(
        MODULES_DEP,
        "kernel/drivers/virtio/virtio_pci.ko\n",
        ["virtio_pci", "9pnet_virtio", "9p", "can_raw", "vcan"],
    )
    names = [vm.module_name(p) for p in order]
    assert names == [
        "9pnet",
        "virtio",
        "9pnet_virtio",
        "netfs",
        "fscache",
        "9p",
        "can",
        "can_raw",
        "can_dev",
        "vcan",
    ]
    assert order[-1] == "kernel/drivers/net/can/vcan.ko.xz"


def test_missing_module_is_a_clear_error():
    with pytest.raises(vm.VmError, match="no module 'vxcan'"):
        vm.module_load_order(MODULES_DEP, "", ["vxcan"])


def test_kernel_package_from_apt_cache_depends():
    text = "linux-image-amd64\n  Depends: linux-image-6.1.0-58-amd64\n"
    assert vm.parse_apt_depends(text) == "linux-image-6.1.0-58-amd64"
    with pytest.raises(vm.VmError, match="names no linux-image package"):
        vm.parse_apt_depends("linux-image-amd64\n")


def _elf(phdrs: list[tuple[int, bytes]]) -> bytes:
    """A minimal 64-bit little-endian ELF: header, program headers, then segment data."""
    header = bytearray(64)
    header[:6] = b"\x7fELF\x02\x01"
    struct.pack_into("<QHHH", header, 32, 64, 0, 0, 0)  # e_phoff (e_flags, e_ehsize ...)
    struct.pack_into("<HH", header, 54, 56, len(phdrs))
    table, data = b"", b""
    offset = 64 + 56 * len(phdrs)
    for ptype, content in phdrs:
        table += struct.pack(
            "<IIQQQQQQ", ptype, 0, offset + len(data), 0, 0, len(content), len(content), 8
        )
        data += content
    return bytes(header) + table + data


def _note(name: bytes, ntype: int, desc: bytes) -> bytes:
    pad = lambda b: b + b"\0" * (-len(b) % 4)  # noqa: E731
    return struct.pack("<III", len(name) + 1, len(desc), ntype) + pad(name + b"\0") + pad(desc)


def test_static_elf_detection(tmp_path):
    static, dynamic = tmp_path / "static", tmp_path / "dynamic"
    static.write_bytes(_elf([(1, b"code")]))
    dynamic.write_bytes(_elf([(3, b"/lib64/ld-linux-x86-64.so.2\0"), (1, b"code")]))
    assert vm.is_static_elf(static)
    assert not vm.is_static_elf(dynamic)
    (tmp_path / "script").write_text("#!/bin/sh\n")
    assert not vm.is_static_elf(tmp_path / "script")


def test_pvh_kernel_is_found_inside_a_compressed_image():
    pvh = _elf([(4, _note(b"GNU", 3, b"id") + _note(b"Xen", 18, b"\0" * 8)), (1, b"text")])
    image = b"setup code \xfd7zXZ\x00 not a stream " + lzma.compress(pvh) + b"trailer"
    assert vm.pvh_vmlinux(image) == pvh
    plain = _elf([(4, _note(b"Xen", 6, b"linux\0")), (1, b"text")])
    assert vm.pvh_vmlinux(b"setup" + lzma.compress(plain)) is None
    assert vm.pvh_vmlinux(b"no kernel in here") is None


# --- what the VM runs ------------------------------------------------------------------


def test_job_script_keeps_argv_cwd_and_environment(tmp_path):
    command = [
        sys.executable,
        "-c",
        "import json, os, sys; print(json.dumps([sys.argv[1:], os.getcwd(), dict(os.environ)]))",
        "two words",
        "it's",
        "$HOME",
        "a\nb",
    ]
    environ = {
        "KEEP": "x y 'z' $PATH",
        "HOME": "/root",
        "TMPDIR": "/elsewhere",
        "BASH_FUNC_f%%": "() { :; }",
        "PATH": os.environ["PATH"],
    }
    home = tmp_path / "home"
    script = vm.job_script(command, str(tmp_path), environ, home=str(home))
    result = subprocess.run(
        ["/bin/sh", "-c", script], capture_output=True, text=True, env={}, timeout=60
    )
    assert result.returncode == 0, result.stderr
    argv, cwd, env = json.loads(result.stdout)
    assert argv == ["two words", "it's", "$HOME", "a\nb"]
    assert cwd == str(tmp_path)
    assert env["KEEP"] == "x y 'z' $PATH"
    assert env["HOME"] == str(home) and home.is_dir()
    assert env["TMPDIR"] == "/tmp" and env["PYTHONDONTWRITEBYTECODE"] == "1"
    assert "BASH_FUNC_f%%" not in env


def test_job_script_exit_status_is_the_commands(tmp_path):
    script = vm.job_script(["/bin/sh", "-c", "exit 7"], str(tmp_path), {}, home=str(tmp_path))
    assert subprocess.run(["/bin/sh", "-c", script], timeout=60).returncode == 7
    script = vm.job_script(["true"], str(tmp_path / "missing"), {}, home=str(tmp_path))
    result = subprocess.run(["/bin/sh", "-c", script], capture_output=True, text=True, timeout=60)
    assert result.returncode == 125 and "cannot cd" in result.stderr


def test_qemu_command_has_no_network_and_a_read_only_host_root(tmp_path):
    cmd = vm.qemu_command(
        "qemu", "tcg", Path("/k"), Path("/i"), Path("/tmp/a,b"), tmp_path / "console.log"
    )
    joined = " ".join(cmd)
    assert cmd[cmd.index("-nic") + 1] == "none"
    assert cmd[cmd.index("-cpu") + 1] == "max"
    assert "mount_tag=hostroot,security_model=none,readonly=on" in joined
    assert "path=/tmp/a,,b,mount_tag=vcanvm" in joined  # QEMU's comma escape
    kvm = vm.qemu_command("qemu", "kvm", Path("/k"), Path("/i"), Path("/r"), Path("/c"))
    assert kvm[kvm.index("-cpu") + 1] == "host"


# --- a real vcan0 ----------------------------------------------------------------------


@pytest.mark.socketcan
def test_python_can_round_trip_on_vcan0():
    """Frames sent by one python-can socketcan bus arrive intact on a second one.

    tests/conftest.py skips it without vcan0, or fails it with CLUTCH_HIL_REQUIRE_VCAN=1."""
    roundtrip = _load("vcan_roundtrip", ROOT / "tools" / "vcan_vm" / "roundtrip.py")
    assert roundtrip.main(["vcan0", "20"]) == 0


def test_a_working_directory_under_a_fresh_vm_mount_is_kept():
    assert vm.kept_paths("/work/main") == []
    assert vm.kept_paths("/tmp/ci/clone") == ["/tmp/ci/clone"]
    assert vm.kept_paths("/var/tmp/x") == ["/var/tmp/x"]
    with pytest.raises(vm.VmError, match="under /proc"):
        vm.kept_paths("/proc/self")
