"""Files that hold secrets (private keys, passwords) and paths that come from flags.

    python -c "from deploy.safe_files import write_private; print(write_private('/tmp/k', 'x'))"

`write_private(path, data)` writes through a temporary file created 0600 in
the same directory and renames it over `path`, so the result is 0600 whether
`path` is new or an existing 0644 file, a symlink at `path` is replaced
rather than followed, and a crash never leaves a half-written key.
`inside(base, name, suffix)` is `base / (name + suffix)` after checking that
`name` is a plain file name (no `/`, no `..`, no leading dot), so a flag
such as `--roles ../escaped` cannot write outside `--out`.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def safe_name(name: str, what: str = "name") -> str:
    """`name` if it is a plain file-name component; ValueError naming `what` otherwise."""
    if not _NAME.fullmatch(name) or ".." in name:
        raise ValueError(f"{what} {name!r}: use letters, digits, '-', '_' or '.' (no '/', no '..'), "
                         "at most 64 characters")
    return name


def inside(base: str | Path, name: str, suffix: str = "", what: str = "name") -> Path:
    """base / (name + suffix), refusing any `name` that would leave `base`."""
    base = Path(base)
    path = base / (safe_name(name, what) + suffix)
    if os.path.dirname(os.path.abspath(path)) != os.path.abspath(base):  # lexical: a symlink there is replaced
        raise ValueError(f"{what} {name!r}: {path} is outside {base}")
    return path


def write_private(path: str | Path, data: str | bytes) -> Path:
    """Write `data` to `path` with mode 0600 (new or replaced), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)  # mkstemp creates it 0600
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
