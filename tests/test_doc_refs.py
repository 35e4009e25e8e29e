"""No docstring, comment or README points at a file that does not ship with the repository.

    .venv/bin/python -m pytest -q tests/test_doc_refs.py

The design notes and issue tracker the code was written from are not part of the
repository, so citations of them ("SPEC §4", "issue 7", protocols.md, ../shared/…) are dead
links for a reader: state the fact, or point at a file that ships (edge/hand/README.md,
recorder/FORMAT.md, …).
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def packages() -> list[str]:
    """The shipped packages as pyproject.toml lists them (so a new package is scanned too), and tests/."""
    import tomllib

    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    return sorted({pattern.rstrip("*.") for pattern in find["include"]}) + ["tests"]


SUFFIXES = {".py", ".md", ".toml"}
DEAD = re.compile(r"SPEC §|SPEC\.md|protocols\.md|\.\./shared|\bissue \d+", re.IGNORECASE)


def shipped_text_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "pyproject.toml"]
    for pkg in packages():
        files += [p for p in sorted((ROOT / pkg).rglob("*"))
                  if p.suffix in SUFFIXES and p.is_file() and "__pycache__" not in p.parts]
    return [p for p in files if p.resolve() != Path(__file__).resolve()]


def test_the_scan_sees_the_tree():
    files = shipped_text_files()
    names = {p.relative_to(ROOT).as_posix() for p in files}
    assert {"README.md", "edge/hand/README.md", "recorder/FORMAT.md", "protocol/keys.py",
            "edge/hand/profiles/inspire-right.toml"} <= names
    assert len(files) > 100
    assert {"protocol", "edge", "inference", "recorder", "viewer", "deploy", "tests"} <= set(packages())


def test_pattern_catches_each_kind_of_dead_reference():
    for text in ("(SPEC §6)", "see ../shared/x", "SPEC.md", "shared/protocols.md", "see Issue 14", "(issue 7)"):
        assert DEAD.search(text), text
    for text in ("the issuer name", "x509 issuer", "spectral radius", "SPEC-like"):
        assert not DEAD.search(text), text


def test_no_file_cites_what_does_not_ship():
    hits = []
    for path in shipped_text_files():
        for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if DEAD.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not hits, "dead references:\n" + "\n".join(hits)
