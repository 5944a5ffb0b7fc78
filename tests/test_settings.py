"""The numerical settings are one table (fmu_hinf.core.settings): the settings.h every native FMU and the numerics
library compile against is generated from it, and the C sources write none of its numbers by hand."""

import dataclasses
import re
from pathlib import Path

import pytest

from fmu_hinf import load_scenario
from fmu_hinf.core import settings
from fmu_hinf.core.settings import NUMERICS
from fmu_hinf.fmu import native

C_TREE = native.numerics_folder().parent
NUMBER = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+|\d+)[uUlLfF]*(?![\w.])")

# Numbers in the C sources that equal a setting's value and are not that setting: each is part of the definition of
# an algorithm (or of C), not a choice the Python side makes too. (file, code on the line, why)
NOT_SETTINGS = {
    ("linalg.c", "if (++iterations > 30) return LA_NOT_CONVERGED;", "EISPACK tql2's iteration limit per eigenvalue"),
    ("linalg.c", "itmax = 30 * (n > 10 ? n : 10);", "LAPACK dlahqr's ITMAX = 30 max(10, n)"),
    ("linalg.c", "} else if (kdefl % 10 == 0) {", "LAPACK dlahqr's exceptional shift every KEXSH = 10 iterations"),
    ("linalg.c", "static const double PADE3[] = {120.0, 60.0, 12.0, 1.0};", "the Padé coefficients of expm"),
    ("linalg.c", "static const double PADE5[] = {30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0};",
     "the Padé coefficients of expm"),
    ("riccati.c", "round++, rtol /= 10)", "fold_approach_rounds: each start ten times closer, as its meaning says"),
    ("streams.c", "value >>= 32;", "the upper half of a 64-bit word"),
    ("streams.c", "(value << ((64 - rotation) & 63))", "a 64-bit rotation"),
    ("synthesis.c", 'snprintf(end, 60, "', "the room of a message"),
    ("synthesis.c", "int capacity = o->capacity ? 2 * o->capacity : 64;", "the first room of the oracle's memo"),
    ("synthesis.c", "double scale = pow(10.0, 5.0 - floor(log10(value)));", "six significant digits"),
}


def _code(text: str) -> str:
    """C source without its comments and string contents (lines kept where they are)."""
    text = re.sub(r"/\*.*?\*/", lambda comment: "\n" * comment.group(0).count("\n"), text, flags=re.S)
    text = re.sub(r"//[^\n]*", "", text)
    return re.sub(r'"(?:\\.|[^"\\\n])*"', '""', text)


def numbers_written_by_hand(tree: Path, table=NUMERICS) -> list[str]:
    """Each place in the C files below ``tree`` that writes the value of a setting as a literal, unless excused.

    Small integers (up to 4) are everyone's, so they are not looked for; array sizes and indices and the
    operands of shifts are not settings."""
    values = {}
    for name, value, _ in table.items():
        if not (float(value).is_integer() and abs(value) <= 4):
            values.setdefault(float(value), []).append(name)
    found = []
    for path in sorted(tree.rglob("*.[ch]")):
        text = path.read_text()
        original = text.splitlines()
        for number, line in enumerate(_code(text).splitlines(), 1):
            if any(path.name == file and code in original[number - 1] for file, code, _ in NOT_SETTINGS):
                continue
            bare = re.sub(r"(<<|>>)=?\s*\(?\d+", r"\1", re.sub(r"\[[^\]]*\]", "[]", line))
            for literal in NUMBER.finditer(bare):
                if float(literal.group(1)) in values:
                    found.append(f"{path.relative_to(tree)}:{number}: {literal.group(1)} "
                                 f"(the value of {', '.join(values[float(literal.group(1))])}): {line.strip()}")
    return found


def test_no_c_source_writes_a_setting_by_hand():
    assert numbers_written_by_hand(C_TREE) == []


def test_a_setting_written_by_hand_is_found(tmp_path):
    (tmp_path / "model.c").write_text("/* 1e-13 in a comment is fine, and \"1e-13\" in a string */\n"
                                      "static const char *s = \"40\";\n"
                                      "if (change <= 1e-13 * scale) return 0;\n"
                                      "for (k = 0; k < 40; k++) v[40] = x >> 40;\n")
    found = numbers_written_by_hand(tmp_path)
    assert len(found) == 2, found  # the loop bound; not the comment, the strings, the index or the shift
    assert found[0].startswith("model.c:3: 1e-13 (the value of lyapunov_rtol)")
    assert found[1].startswith("model.c:4: 40 (the value of max_sweeps, ")


def test_every_excuse_names_a_line_that_exists():
    for file, code, _ in NOT_SETTINGS:
        assert any(code in path.read_text() for path in C_TREE.rglob(file)), (file, code)


def test_changing_a_setting_in_the_table_changes_the_generated_header():
    changed = dataclasses.replace(NUMERICS, time_tolerance=2e-9, newton_steps=61)
    before, after = settings.c_header().splitlines(), settings.c_header(changed).splitlines()
    differ = [(old, new) for old, new in zip(before, after, strict=True) if old != new]
    assert [(old.split()[1:3], new.split()[1:3]) for old, new in differ] == [
        (["TIME_TOLERANCE", "1e-09"], ["TIME_TOLERANCE", "2e-09"]), (["NEWTON_STEPS", "60"], ["NEWTON_STEPS", "61"])]


@pytest.fixture(scope="module")
def carried_header(tmp_path_factory) -> str:
    """settings.h as the sources of a native controller FMU carry it."""
    folder = tmp_path_factory.mktemp("controller-sources")
    native.write_sources("controller", load_scenario("example1"), 2, folder, "token")
    return next(folder.rglob("settings.h")).read_text()


@pytest.mark.parametrize("name, value", [(item.name, getattr(NUMERICS, item.name))
                                         for item in dataclasses.fields(NUMERICS)])
def test_every_setting_is_in_the_header_a_native_fmu_carries(name, value, carried_header):
    assert re.search(rf"^#define {name.upper()} {re.escape(repr(value if isinstance(value, int) else float(value)))} ",
                     carried_header, flags=re.M)
