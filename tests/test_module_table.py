"""docs/design.md §2's module table holds against the files of ``fbmm/`` (issue 27), as
tests/test_errors_table.py holds docs/errors.md against the code: every module and folder of the package is
in the table, and every name in the table exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "docs" / "design.md"
PACKAGE = ROOT / "fbmm"
#: The sentence that introduces the table of ``fbmm``'s modules in §2.
INTRO = "Inside `fbmm` each module owns one idea:"


def _table_names() -> set[str]:
    """The backquoted names in the first column of the table after :data:`INTRO`."""
    text = DESIGN.read_text(encoding="utf-8")
    assert INTRO in text, f"docs/design.md lost the line {INTRO!r}"
    rows = []
    for line in text.split(INTRO, 1)[1].lstrip().splitlines():
        if not line.startswith("|"):
            break
        rows.append(line)
    names: set[str] = set()
    for row in rows[2:]:  # past the header and its rule
        first = row.split("|")[1]
        names.update(re.findall(r"`([^`]+)`", first))
    return names


def _package_entries() -> set[str]:
    """Every module (``name.py``, not ``__init__.py``) and every folder (``name/``) of ``fbmm/``."""
    out = {p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py"}
    out |= {f"{p.name}/" for p in PACKAGE.iterdir() if p.is_dir() and not p.name.startswith(("_", "."))}
    return out


def test_every_module_of_fbmm_is_in_the_table() -> None:
    missing = sorted(_package_entries() - _table_names())
    assert not missing, f"docs/design.md §2 does not list {missing}: add a row saying what each holds"


def test_every_name_in_the_table_exists() -> None:
    names = _table_names()
    assert len(names) > 10
    stale = sorted(n for n in names if not (PACKAGE / n.rstrip("/")).exists())
    assert not stale, f"docs/design.md §2 lists {stale}, which fbmm/ does not have"
