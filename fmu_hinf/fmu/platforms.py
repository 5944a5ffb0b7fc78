"""The platforms a native FMU carries binaries for, and the toolchain that compiles each.

FMI 2.0 names four binaries folders and FMI 3.0 five platform tuples; behind them are five compiler targets:

==============  ==============  ======================  ==========================================
FMI 2.0         FMI 3.0         zig target              loads on
==============  ==============  ======================  ==========================================
linux64         x86_64-linux    x86_64-linux-gnu.2.17   glibc 2.17 and later (manylinux2014)
aarch64-linux   aarch64-linux   aarch64-linux-gnu.2.17  glibc 2.17 and later
win64           x86_64-windows  x86_64-windows-gnu      Windows 10 and later (the UCRT)
darwin64        x86_64-darwin   x86_64-macos.10.13      macOS 10.13 and later
(one universal  aarch64-darwin  aarch64-macos.11.0      macOS 11 and later
Mach-O of both)
==============  ==============  ======================  ==========================================

zig (the ``ziglang`` wheel, ``pip install 'fmu-hinf[cross]'``) compiles all five from any machine, with the
C libraries it ships (so an old glibc and macOS without an SDK). Without zig, the machine's own ``cc``
compiles the platform the build runs on, and nothing else. Environment:

``FMU_HINF_ZIG``
    a zig executable to use in place of the wheel; empty: no zig (as if it were not installed).
``FMU_HINF_BINARY_CACHE``
    where compiled binaries are kept, by the hash of their sources, flags, toolchain and target (default
    ``~/.cache/fmu-hinf/binaries``); empty: no cache.
``ZIG_GLOBAL_CACHE_DIR``
    zig's own cache, where it keeps the C libraries it builds once per target (default
    ``~/.cache/fmu-hinf/zig``). Each compile's objects go to a temporary ``ZIG_LOCAL_CACHE_DIR`` that is
    removed afterwards, so the cache does not grow with every build.

Examples
--------
>>> [PLATFORMS[2][name] for name in PLATFORMS[2]]
[('x86_64-linux',), ('x86_64-windows',), ('x86_64-darwin', 'aarch64-darwin'), ('aarch64-linux',)]
>>> binary_name("darwin64", "HybridHinfController", 2)
'binaries/darwin64/HybridHinfController.dylib'
"""

from __future__ import annotations

import calendar
import functools
import hashlib
import importlib.util
import os
import platform
import struct
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from ..core.errors import BuildError, InputError
from . import native
from .archive import FIXED_DATE


@dataclass(frozen=True)
class Target:
    """One compiler target: what zig calls it, the shared library's extension, where it loads."""

    zig: str
    extension: str
    baseline: str


TARGETS = {
    "x86_64-linux": Target("x86_64-linux-gnu.2.17", ".so", "glibc 2.17"),
    "aarch64-linux": Target("aarch64-linux-gnu.2.17", ".so", "glibc 2.17"),
    "x86_64-windows": Target("x86_64-windows-gnu", ".dll", "Windows 10 (UCRT)"),
    "x86_64-darwin": Target("x86_64-macos.10.13", ".dylib", "macOS 10.13 (Intel)"),
    "aarch64-darwin": Target("aarch64-macos.11.0", ".dylib", "macOS 11 (Apple silicon)"),
}
"""The five targets by their FMI 3.0 platform tuple."""

PLATFORMS = {
    2: {"linux64": ("x86_64-linux",), "win64": ("x86_64-windows",),
        # FMI 2.0 has one darwin folder: the convention is a universal binary of both architectures
        "darwin64": ("x86_64-darwin", "aarch64-darwin"),
        # FMI 2.0 names no ARM64 Linux folder; tools that load FMI 2.0 FMUs there use the FMI 3.0 tuple
        "aarch64-linux": ("aarch64-linux",)},
    3: {name: (name,) for name in TARGETS},
}
"""binaries folder → the targets its binary holds, per FMI version."""

PORTABLE_FLAGS = ("-ffp-contract=off", "-Wno-strict-prototypes")
"""Added to native.COMPILER_FLAGS for every target: no fused multiply-adds (the aarch64 compilers fuse a*b + c
by default, which changes the numbers), and clang's warning on fmpy's fmi3FunctionTypes.h (``()`` parameter
lists) off, since the warnings are errors."""
LINK_FLAGS = ("-s",)
"""No symbol table: it would hold the temporary paths the objects were compiled from."""
SOURCE_DATE_EPOCH = str(calendar.timegm(FIXED_DATE + (0, 0, 0)))
"""The link time zig's Windows linker writes into a DLL's header when it writes one (it reads SOURCE_DATE_EPOCH, else
the clock; an optimised link writes a hash of the content instead)."""
ZIG_VARIABLE, CACHE_VARIABLE = "FMU_HINF_ZIG", "FMU_HINF_BINARY_CACHE"
CACHE_ENTRIES = 400
"""The binary cache keeps the binaries used last, this many (about 150 kB each)."""
CROSS_HINT = "pip install 'fmu-hinf[cross]' (the ziglang package), or set FMU_HINF_ZIG to a zig executable"


def binary_name(folder: str, identifier: str, fmi: int) -> str:
    """The archive path of an FMU's binary for one platform folder."""
    return f"binaries/{folder}/{identifier}{TARGETS[PLATFORMS[fmi][folder][0]].extension}"


def host_target() -> str | None:
    """The target of this machine (``x86_64-linux`` …), None if it is none of the five."""
    system = {"Linux": "linux", "Darwin": "darwin", "Windows": "windows"}.get(platform.system())
    machine = {"x86_64": "x86_64", "amd64": "x86_64", "aarch64": "aarch64", "arm64": "aarch64"}.get(
        platform.machine().lower())
    name = f"{machine}-{system}"
    return name if name in TARGETS else None


def host_platform(fmi: int) -> str:
    """The binaries folder this machine loads for an FMI version: the build checks every FMU loads here, so it
    always builds this one."""
    target = host_target()
    for folder, targets in PLATFORMS[fmi].items():
        if target in targets:
            return folder
    raise BuildError(f"native FMUs are built on {', '.join(TARGETS)}; this machine is {platform.system()} "
                     f"{platform.machine()}")


@dataclass(frozen=True)
class Toolchain:
    """A C compiler: zig (``cross``: any target, given with -target) or the machine's cc (its own target)."""

    name: str
    command: tuple
    cross: bool

    def compiler(self, target: str) -> tuple:
        return (*self.command, "-target", TARGETS[target].zig) if self.cross else self.command

    def described(self, target: str) -> str:
        """What compiled a target's binary, as the manifest records it (the flags by their hash)."""
        flags = hashlib.sha256(" ".join(compile_flags() + LINK_FLAGS).encode()).hexdigest()[:12]
        return f"{self.name}{' -target ' + TARGETS[target].zig if self.cross else ''} (flags {flags})"


def compile_flags() -> tuple:
    # read at each call: a caller may have extended native.COMPILER_FLAGS (the sanitizer runs do)
    return native.COMPILER_FLAGS + PORTABLE_FLAGS


@functools.lru_cache(maxsize=None)
def _first_line(*command: str) -> str | None:
    """The first line a program prints (its version), None when it does not run."""
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    lines = result.stdout.strip().splitlines()
    return lines[0].strip() if result.returncode == 0 and lines else None


def zig_toolchain() -> tuple[Toolchain | None, str]:
    """zig, and why not when it is missing: the ``ziglang`` wheel, or ``FMU_HINF_ZIG``'s executable."""
    configured = os.environ.get(ZIG_VARIABLE)
    if configured is None:
        spec = importlib.util.find_spec("ziglang")
        if spec is None:
            return None, f"needs zig, the cross toolchain: {CROSS_HINT}"
        # the wheel's executable itself: `python -m ziglang` would start a Python for every one of a build's
        # hundred-odd compiles (a fifth of a second each)
        executable = Path(spec.origin).parent / ("zig.exe" if os.name == "nt" else "zig")
        command = (str(executable),) if executable.is_file() else (sys.executable, "-m", "ziglang")
    elif not configured:
        return None, f"needs zig, the cross toolchain, which {ZIG_VARIABLE}='' switches off"
    else:
        command = (configured,)
    version = _first_line(*command, "version")
    if version is None:
        return None, f"needs zig, and `{' '.join(command)} version` does not run: {CROSS_HINT}"
    return Toolchain(f"zig {version}", (*command, "cc"), cross=True), ""


def cc_toolchain() -> tuple[Toolchain | None, str]:
    version = _first_line("cc", "--version")
    if version is None:
        return None, "needs a C compiler, and there is no cc"
    return Toolchain(f"cc, {version}", ("cc",), cross=False), ""


@dataclass(frozen=True)
class Selection:
    """The platforms one build makes, the toolchain of each target, and the platforms left out with why."""

    fmi: int
    platforms: tuple
    toolchains: dict
    missing: dict = field(default_factory=dict)

    def built_with(self) -> dict:
        """binaries folder → what compiled it (for the manifest)."""
        return {folder: " + ".join(self.toolchains[target].described(target) for target in PLATFORMS[self.fmi][folder])
                for folder in self.platforms}

    def lines(self) -> list[str]:
        """What a build says about its platforms: each one built and where it loads, each one left out and why."""
        lines = []
        for folder in self.platforms:
            targets = PLATFORMS[self.fmi][folder]
            chain = self.toolchains[targets[0]]
            baseline = " and ".join(TARGETS[target].baseline for target in targets)
            if not chain.cross:  # the machine's cc links against this machine's C library, not the baseline
                baseline = f"{' '.join(platform.libc_ver()).strip() or 'this machine'} or later"
            lines.append(f"{folder}: {chain.name}, loads on {baseline}")
        lines += [f"{folder}: not built, {reason}" for folder, reason in self.missing.items()]
        return lines


def select_platforms(fmi: int, requested=None) -> Selection:
    """The platforms to build for an FMI version.

    ``requested``: None, every platform the installed toolchain can build (the others are named in
    ``missing`` with the reason); ``"all"``, every platform or a :class:`BuildError` naming those it cannot
    build; or a list of binaries folders (the same refusal). The platform of this machine is always built.
    """
    table = PLATFORMS[fmi]
    if requested is None or requested == "all":
        wanted = list(table)
    else:
        wanted = [requested] if isinstance(requested, str) else list(requested)
        unknown = [name for name in wanted if name not in table]
        if unknown or not wanted:
            raise InputError("platforms", f"{', '.join(unknown) or 'none given'}: the FMI {fmi}.0 platforms are "
                                          f"{', '.join(table)} (or all)")
    wanted = set(wanted) | {host_platform(fmi)}
    zig, zig_reason = zig_toolchain()
    cc, cc_reason = (None, "") if zig else cc_toolchain()
    toolchains, platforms, missing = {}, [], {}
    for folder in (name for name in table if name in wanted):
        targets = table[folder]
        if zig is not None:
            chain = zig
        elif targets == (host_target(),) and cc is not None:
            chain = cc
        else:
            missing[folder] = zig_reason if targets != (host_target(),) else cc_reason
            continue
        platforms.append(folder)
        toolchains.update((target, chain) for target in targets)
    if missing and requested is not None:
        raise BuildError("cannot build " + "; ".join(f"{folder}: {reason}" for folder, reason in missing.items()))
    if not platforms:
        raise BuildError("cannot build any platform: " + "; ".join(missing.values()))
    return Selection(fmi, tuple(platforms), toolchains, missing)


def _user_cache() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fmu-hinf"


def binary_cache() -> Path | None:
    configured = os.environ.get(CACHE_VARIABLE)
    if configured is not None:
        return Path(configured) if configured else None
    return _user_cache() / "binaries"


def zig_environment(local_cache: Path) -> dict:
    """The environment of a zig call: its global cache kept, the local one ``local_cache`` (removed by the caller),
    the link time fixed."""
    return {**os.environ, "ZIG_GLOBAL_CACHE_DIR": os.environ.get("ZIG_GLOBAL_CACHE_DIR") or str(_user_cache() / "zig"),
            "ZIG_LOCAL_CACHE_DIR": str(local_cache), "SOURCE_DATE_EPOCH": SOURCE_DATE_EPOCH}


def _link_flags(target: str, identifier: str, scratch: Path) -> tuple:
    extension = TARGETS[target].extension
    if extension == ".dll":
        # the import library zig writes beside its cache otherwise, under the unit's name: two units collide
        return LINK_FLAGS + (f"-Wl,--out-implib,{scratch / (identifier + '.lib')}",)
    if extension == ".dylib":
        return LINK_FLAGS + (f"-Wl,-install_name,@rpath/{identifier}.dylib",)
    return LINK_FLAGS


def _cache_key(sources: Path, identifier: str, target: str, chain: Toolchain) -> str:
    # what compiled it (toolchain, target, flags), the unit's name (in the link flags) and every source file
    hasher = hashlib.sha256("\0".join((chain.described(target), *_link_flags(target, identifier, Path()))).encode())
    for path in sorted(sources.iterdir()):
        hasher.update(path.name.encode() + b"\0" + path.read_bytes())
    return hasher.hexdigest()


def _kept(key: str, extension: str, data: bytes | None = None) -> bytes | None:
    """The cached binary of ``key`` (``data`` given: keep it, and drop the binaries used longest ago)."""
    folder = binary_cache()
    if folder is None:
        return data
    path = folder / f"{key}{extension}"
    try:
        if data is None:
            found = path.read_bytes()
            os.utime(path)  # used now: the pruning below keeps what was used last
            return found
        folder.mkdir(parents=True, exist_ok=True)
        staged = path.with_suffix(f".{os.getpid()}.{id(data)}.part")
        staged.write_bytes(data)
        os.replace(staged, path)  # another build may store the same binary: both are whole
        entries = sorted(folder.glob("*.*"), key=lambda entry: entry.stat().st_mtime)
        for entry in entries[:max(0, len(entries) - CACHE_ENTRIES)]:
            entry.unlink(missing_ok=True)
    except OSError:
        pass  # no cache (read-only or full disk, or another build pruned it): compile
    return data


def _binary(sources: Path, files: list[str], identifier: str, target: str, chain: Toolchain, scratch: Path) -> bytes:
    """One target's binary of one FMU: from the cache, or compiled (and cached)."""
    extension = TARGETS[target].extension
    key = _cache_key(sources, identifier, target, chain)
    found = _kept(key, extension)
    if found is not None:
        return found
    folder = scratch / target
    local_cache = folder / "zig-cache"
    output = folder / f"{identifier}{extension}"
    try:
        native.compile_binary(sources, files, output, compiler=chain.compiler(target), flags=compile_flags(),
                              link_flags=_link_flags(target, identifier, folder),
                              environment=zig_environment(local_cache) if chain.cross else None)
    except BuildError as error:
        raise BuildError(f"{identifier} for {target} ({chain.name}): {error}") from None
    return _kept(key, extension, output.read_bytes())


def compile_platforms(sources: Path, files: list[str], folder: Path, identifier: str, *, selection: Selection) -> None:
    """Compile one native FMU's binaries into ``folder`` (its ``binaries/``): one per platform of ``selection``,
    the targets in parallel, darwin64 as one universal binary."""
    table = PLATFORMS[selection.fmi]
    targets = list(dict.fromkeys(target for name in selection.platforms for target in table[name]))
    with tempfile.TemporaryDirectory(prefix="fmu_hinf_targets_") as scratch, \
            ThreadPoolExecutor(max_workers=min(len(targets), os.cpu_count() or 1)) as pool:
        binaries = dict(zip(targets, pool.map(
            lambda target: _binary(sources, files, identifier, target, selection.toolchains[target], Path(scratch)),
            targets)))
    for name in selection.platforms:
        parts = [binaries[target] for target in table[name]]
        path = folder.parent / binary_name(name, identifier, selection.fmi)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(parts[0] if len(parts) == 1 else universal_binary(parts))


MACHO_ALIGNMENT = {0x01000007: 12, 0x0100000C: 14}
"""Mach-O CPU type → log2 of the alignment of its slice in a universal binary (x86_64: 4 KiB pages, arm64: 16 KiB)."""


def universal_binary(slices: list[bytes]) -> bytes:
    """One universal (fat) Mach-O of thin 64-bit slices, laid out as ``lipo -create`` lays it out: a big-endian
    header, each slice at a multiple of its page size, ordered by that alignment and then by CPU type.

    Examples
    --------
    >>> thin = lambda cpu: struct.pack("<III", 0xFEEDFACF, cpu, 0) + bytes(20)
    >>> fat = universal_binary([thin(0x0100000C), thin(0x01000007)])
    >>> struct.unpack(">IIIIIII", fat[:28])  # magic, slices, then x86_64: cpu, subtype, offset, size, alignment
    (3405691582, 2, 16777223, 0, 4096, 32, 12)
    >>> struct.unpack(">IIIII", fat[28:48])  # arm64 at the next 16 KiB
    (16777228, 0, 16384, 32, 14)
    """
    heads = []
    for data in slices:
        magic, cpu, subtype = struct.unpack_from("<III", data)
        if magic != 0xFEEDFACF or cpu not in MACHO_ALIGNMENT:
            raise BuildError(f"not a thin 64-bit Mach-O of x86_64 or arm64 (magic {magic:#x}, CPU type {cpu:#x})")
        heads.append((MACHO_ALIGNMENT[cpu], cpu, subtype & 0x00FFFFFF, data))  # the subtype without capability bits
    heads.sort(key=lambda head: head[:2])
    offset, table, body = 8 + 20 * len(heads), b"", b""
    for alignment, cpu, subtype, data in heads:
        offset = -(-offset // (1 << alignment)) * (1 << alignment)
        table += struct.pack(">IIIII", cpu, subtype, offset, len(data), alignment)
        body += bytes(offset - 8 - 20 * len(heads) - len(body)) + data
        offset += len(data)
    return struct.pack(">II", 0xCAFEBABE, len(heads)) + table + body
