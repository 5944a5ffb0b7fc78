"""Read what a loader reads in ELF, Mach-O and PE shared libraries: the machine, what they export, what they import.

Small and independent of the tools that wrote the files (zig, the universal-binary writer of
``fmu_hinf.fmu.platforms``), so the tests check the binaries with code of their own. 64-bit little-endian
only: every target the native FMUs are built for.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Library:
    """What one shared library (one slice of a universal binary) says to its loader."""

    machine: str
    kind: str = "shared library"
    exports: set = field(default_factory=set)
    needs: list = field(default_factory=list)
    """Libraries it loads (ELF DT_NEEDED, Mach-O LC_LOAD_DYLIB, PE import descriptors)."""
    versions: set = field(default_factory=set)
    """ELF: the symbol versions it requires (GLIBC_2.2.5 …)."""
    minimum_os: str = ""
    install_name: str = ""
    timestamp: int = 0


def _string(data: bytes, offset: int) -> str:
    return data[offset:data.index(b"\0", offset)].decode()


# -- ELF ----------------------------------------------------------------------------------------------------------
ELF_MACHINES = {62: "x86_64", 183: "aarch64"}
SHT_DYNSYM, SHT_DYNAMIC, SHT_GNU_VERNEED = 11, 6, 0x6FFFFFFE


def read_elf(data: bytes) -> Library:
    assert data[:4] == b"\x7fELF" and data[4] == 2 and data[5] == 1, "not a 64-bit little-endian ELF file"
    kind, machine = struct.unpack_from("<HH", data, 16)
    section_offset, = struct.unpack_from("<Q", data, 0x28)
    entry_size, count = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, section_offset + i * entry_size) for i in range(count)]
    library = Library(ELF_MACHINES.get(machine, hex(machine)), "shared library" if kind == 3 else f"type {kind}")
    for _, type_, _, _, offset, size, link, info, _, _ in sections:
        strings = sections[link][4]  # the string table the section's names are in
        if type_ == SHT_DYNSYM:
            for position in range(offset + 24, offset + size, 24):  # the first symbol is the null symbol
                name, info_, other, index = struct.unpack_from("<IBBH", data, position)
                # defined, global or weak, default visibility, a function
                if index != 0 and info_ >> 4 in (1, 2) and other & 3 == 0 and info_ & 0xF == 2:
                    library.exports.add(_string(data, strings + name))
        elif type_ == SHT_DYNAMIC:
            for position in range(offset, offset + size, 16):
                tag, value = struct.unpack_from("<qQ", data, position)
                if tag == 1:  # DT_NEEDED
                    library.needs.append(_string(data, strings + value))
        elif type_ == SHT_GNU_VERNEED:
            position = offset
            for _ in range(info):  # Verneed entries, each with its Vernaux list
                _, auxiliaries, _, aux, following = struct.unpack_from("<HHIII", data, position)
                entry = position + aux
                for _ in range(auxiliaries):
                    _, _, _, name, next_aux = struct.unpack_from("<IHHII", data, entry)
                    library.versions.add(_string(data, strings + name))
                    entry += next_aux
                position += following
    return library


# -- Mach-O -------------------------------------------------------------------------------------------------------
MACHO_CPUS = {0x01000007: "x86_64", 0x0100000C: "arm64"}
MH_DYLIB = 6
LC_SYMTAB, LC_ID_DYLIB, LC_BUILD_VERSION, LC_VERSION_MIN_MACOSX = 0x2, 0xD, 0x32, 0x24
LC_DYLD_INFO_ONLY, LC_DYLD_EXPORTS_TRIE = 0x80000022, 0x80000033
LOAD_DYLIB = {0xC: "load", 0x80000018: "weak", 0x8000001F: "reexport", 0x20: "lazy", 0x80000023: "upward"}


def read_universal(data: bytes) -> list[tuple[int, int, bytes]]:
    """The slices of a universal binary: (CPU type, log2 alignment, bytes) each; a thin file is one slice."""
    magic, = struct.unpack_from(">I", data)
    if magic != 0xCAFEBABE:
        return [(struct.unpack_from("<I", data, 4)[0], 0, data)]
    count, = struct.unpack_from(">I", data, 4)
    slices = []
    for index in range(count):
        cpu, _, offset, size, alignment = struct.unpack_from(">IIIII", data, 8 + 20 * index)
        assert offset % (1 << alignment) == 0 and offset + size <= len(data), "a slice outside its alignment or file"
        slices.append((cpu, alignment, data[offset:offset + size]))
    spans = sorted((offset, offset + size) for offset, size in
                   (struct.unpack_from(">II", data, 8 + 20 * index + 8) for index in range(count)))
    assert all(end <= start for (_, end), (start, _) in zip(spans, spans[1:])), "slices overlap"
    return slices


def _uleb(data: bytes, position: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[position]
        position += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, position


def _export_trie(data: bytes, start: int) -> set:
    """Every name with terminal information in dyld's export trie (what dyld binds against)."""
    names, pending = set(), [(0, "")]
    while pending:
        node, prefix = pending.pop()
        terminal, position = _uleb(data, start + node)
        if terminal:
            names.add(prefix)
        position += terminal
        children, position = data[position], position + 1
        for _ in range(children):
            end = data.index(b"\0", position)
            edge = data[position:end].decode()
            child, position = _uleb(data, end + 1)
            pending.append((child, prefix + edge))
    return names


def read_macho(data: bytes) -> Library:
    magic, cpu, _, filetype, commands, _, _, _ = struct.unpack_from("<IIIIIIII", data)
    assert magic == 0xFEEDFACF, "not a thin 64-bit little-endian Mach-O"
    library = Library(MACHO_CPUS.get(cpu, hex(cpu)), "dylib" if filetype == MH_DYLIB else f"type {filetype}")
    position = 32
    for _ in range(commands):
        command, size = struct.unpack_from("<II", data, position)
        if command in LOAD_DYLIB or command == LC_ID_DYLIB:
            name = _string(data, position + struct.unpack_from("<I", data, position + 8)[0])
            if command == LC_ID_DYLIB:
                library.install_name = name
            else:
                library.needs.append(name)
        elif command in (LC_BUILD_VERSION, LC_VERSION_MIN_MACOSX):
            version, = struct.unpack_from("<I", data, position + (12 if command == LC_BUILD_VERSION else 8))
            library.minimum_os = f"{version >> 16}.{(version >> 8) & 0xFF}"
        elif command == LC_DYLD_INFO_ONLY:
            offset, size_ = struct.unpack_from("<II", data, position + 40)
            if size_:
                library.exports |= _export_trie(data, offset)
        elif command == LC_DYLD_EXPORTS_TRIE:
            offset, size_ = struct.unpack_from("<II", data, position + 8)
            if size_:
                library.exports |= _export_trie(data, offset)
        position += size
    library.exports = {name[1:] if name.startswith("_") else name for name in library.exports}  # C's leading _
    return library


# -- PE -----------------------------------------------------------------------------------------------------------
PE_MACHINES = {0x8664: "x86_64", 0xAA64: "aarch64"}


def read_pe(data: bytes) -> Library:
    header, = struct.unpack_from("<I", data, 0x3C)
    assert data[header:header + 4] == b"PE\0\0", "not a PE file"
    machine, sections, timestamp, _, _, optional_size, characteristics = struct.unpack_from("<HHIIIHH", data,
                                                                                            header + 4)
    optional = header + 24
    assert struct.unpack_from("<H", data, optional)[0] == 0x20B, "not PE32+"
    directories = [struct.unpack_from("<II", data, optional + 112 + 8 * index) for index in range(2)]
    table = [struct.unpack_from("<8sIIII", data, optional + optional_size + 40 * index) for index in range(sections)]

    def at(rva: int) -> int:  # the file offset of a relative virtual address
        for _, virtual_size, address, raw_size, raw in table:
            if address <= rva < address + max(virtual_size, raw_size):
                return raw + rva - address
        raise AssertionError(f"RVA {rva:#x} is in no section")

    kind = "dll" if characteristics & 0x2000 else "executable"
    library = Library(PE_MACHINES.get(machine, hex(machine)), kind, timestamp=timestamp)
    exports, _ = directories[0]
    if exports:  # the export directory: NumberOfNames, AddressOfFunctions, AddressOfNames from offset 24
        names, _, name_table = struct.unpack_from("<III", data, at(exports) + 24)
        library.exports = {_string(data, at(struct.unpack_from("<I", data, at(name_table) + 4 * index)[0]))
                           for index in range(names)}
    imports, _ = directories[1]
    position = at(imports) if imports else None
    while position is not None and any(struct.unpack_from("<5I", data, position)):
        library.needs.append(_string(data, at(struct.unpack_from("<I", data, position + 12)[0])))
        position += 20
    return library


def read_library(path: Path) -> list[Library]:
    """Every library in a file: one, or one per slice of a universal binary."""
    data = Path(path).read_bytes()
    if data[:4] == b"\x7fELF":
        return [read_elf(data)]
    if data[:2] == b"MZ":
        return [read_pe(data)]
    return [read_macho(part) for _, _, part in read_universal(data)]


def fmi_functions(header: Path, fmi: int) -> set:
    """The functions a co-simulation FMU exports, from fmpy's copy of the standard's header: FMI 3.0 all of them
    (the standard asks for every function), FMI 2.0 all but those for Model Exchange alone."""
    text = header.read_text(encoding="utf-8")
    exported = list(re.finditer(rf"FMI{fmi}_Export\s+fmi{fmi}\w+TYPE\s+(fmi{fmi}\w+);", text))
    if fmi == 3:
        return {match.group(1) for match in exported}
    model_exchange = text.rindex("Functions for FMI2 for Model Exchange")
    co_simulation = text.rindex("Functions for FMI2 for Co-Simulation")
    return {match.group(1) for match in exported if not model_exchange < match.start() < co_simulation}
