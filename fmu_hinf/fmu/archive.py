"""FMU archives: every entry readable by every user that extracts it, with a fixed date.

Examples
--------
>>> import tempfile, zipfile
>>> from pathlib import Path
>>> with tempfile.TemporaryDirectory() as folder:
...     (Path(folder) / "stage" / "sources").mkdir(parents=True)
...     _ = (Path(folder) / "stage" / "sources" / "model.c").write_text("int x;")
...     fmu = write_archive(Path(folder) / "stage", Path(folder) / "Model.fmu")
...     info = zipfile.ZipFile(fmu).getinfo("sources/model.c")
>>> oct(info.external_attr >> 16), info.date_time
('0o100644', (2020, 1, 1, 0, 0, 0))
"""

from __future__ import annotations

import os
import zipfile
from datetime import datetime, timezone
from pathlib import Path

FILE_MODE = 0o644
"""Permissions of every file inside a built FMU: readable by every user that extracts it."""


FIXED_DATE = (2020, 1, 1, 0, 0, 0)
"""The date of every entry an archive of ours writes anew: the same inputs give the same bytes."""


def generation_time(environment=os.environ) -> str:
    """When an FMU is generated, as its model description says (``generationDateAndTime``): SOURCE_DATE_EPOCH when it
    is set (the reproducible-builds convention, so that the same sources give the same FMU byte for byte), else now.

    Examples
    --------
    >>> generation_time({"SOURCE_DATE_EPOCH": "1577836800"})
    '2020-01-01T00:00:00Z'
    """
    epoch = environment.get("SOURCE_DATE_EPOCH")
    moment = datetime.fromtimestamp(int(epoch), timezone.utc) if epoch else datetime.now(timezone.utc)
    return moment.strftime("%Y-%m-%dT%H:%M:%SZ")


def archive_entry(name: str, date_time=FIXED_DATE) -> zipfile.ZipInfo:
    """The entry of one file (or, ending in ``/``, a folder) in an archive: deflated, ``FILE_MODE``, a fixed date."""
    info = zipfile.ZipInfo(name, date_time)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = (0o40755 if name.endswith("/") else 0o100000 | FILE_MODE) << 16
    return info


def rewrite_archive(fmu: Path, renames: dict | None = None, additions: dict | None = None) -> None:
    """Rewrite an FMU archive with every entry readable by all (``FILE_MODE``), renaming and adding entries."""
    renames, additions = renames or {}, additions or {}
    rewritten = fmu.with_suffix(".rewrite")
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(rewritten, "w", zipfile.ZIP_DEFLATED) as target:
        for item in source.infolist():
            target.writestr(archive_entry(renames.get(item.filename, item.filename), item.date_time),
                            source.read(item.filename))
        for name, data in additions.items():
            target.writestr(archive_entry(name), data)
    os.replace(rewritten, fmu)


def write_archive(folder: Path, fmu: Path) -> Path:
    """Zip every file below ``folder`` into ``fmu`` (paths relative to the folder, sorted, ``FILE_MODE``)."""
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                archive.writestr(archive_entry(str(path.relative_to(folder))), path.read_bytes())
    return fmu
