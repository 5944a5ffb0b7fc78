"""What a Python-source FMU carries of fmu_hinf: exactly the import closure of its slave source.

The closure is found statically (every ``import`` and ``from … import`` in the
source and, transitively, in the package modules it reaches, wherever they
stand in a file), together with the ``__init__`` of every package on the way.
The build copies exactly these files into the FMU, and the digest that decides
whether a built FMU is current covers exactly them — so editing the command
line, the master or the documentation leaves built FMUs current.

Examples
--------
>>> modules = import_closure([fmus_source_folder() / "StochasticPlant" / "slave.py"])
>>> "fmu_hinf.dynamics.sde" in modules, "fmu_hinf.app.cli" in modules
(True, False)
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
"""The ``fmu_hinf`` package folder."""
PACKAGE = PACKAGE_ROOT.name


def fmus_source_folder() -> Path:
    """``fmus/`` beside the package (a source checkout), or the copy installed with it."""
    for candidate in (PACKAGE_ROOT.parent / "fmus", PACKAGE_ROOT / "_fmus"):
        if (candidate / "StochasticPlant" / "slave.py").exists():
            return candidate
    from ..core.errors import BuildError
    raise BuildError("the FMU sources (fmus/*/slave.py) are not found beside the package")


def module_file(module: str, root: Path = PACKAGE_ROOT) -> Path | None:
    """The file of a module of the package (``fmu_hinf.core.grid`` → ``core/grid.py``), or None."""
    parts = module.split(".")
    if parts[0] != PACKAGE:
        return None
    base = root.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imported(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    """Absolute names of what a module's imports may refer to (modules, or attributes of modules)."""
    names = set()
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def import_closure(sources: list[Path], root: Path = PACKAGE_ROOT) -> set[str]:
    """The package modules the sources import, directly or not, with every ``__init__`` on the way.

    Parameters
    ----------
    sources : list of Path
        Scripts outside the package (the slave sources) that import it absolutely.
    root : Path
        The package folder (a copy of it, for tests that edit it).

    Returns
    -------
    set of str
        Dotted module names, ``fmu_hinf`` and its subpackages included.
    """
    closure: set[str] = set()
    pending = [(source, "__slave__", False) for source in sources]
    while pending:
        path, module, is_package = pending.pop()
        for name in _imported(ast.parse(path.read_text(encoding="utf-8"), str(path)), module, is_package):
            parts = name.split(".")
            for depth in range(1, len(parts) + 1):
                candidate = ".".join(parts[:depth])
                file = module_file(candidate, root)
                if file is not None and candidate not in closure:
                    closure.add(candidate)
                    pending.append((file, candidate, file.name == "__init__.py"))
    return closure


def closure_files(sources: list[Path], root: Path = PACKAGE_ROOT) -> list[Path]:
    """The files of `import_closure`, sorted."""
    return sorted(module_file(module, root) for module in import_closure(sources, root))


def digest(files: list[Path], root: Path, *extra: str) -> str:
    """A short hash of files (by their path below ``root`` and their bytes) and of extra text."""
    hasher = hashlib.sha256()
    for path in sorted(files):
        hasher.update(str(path.relative_to(root)).encode())
        hasher.update(path.read_bytes())
    for text in extra:
        hasher.update(text.encode())
    return hasher.hexdigest()[:12]
