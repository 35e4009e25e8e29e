"""Reading the TOML data files of glh (skeletons, calibrations, hand profiles, local configs).

    python -c "from protocol.config import read_toml; print(read_toml('deploy/local.toml', 'config')['role'])"

One place turns a missing, unreadable or malformed file into a ConfigError that
names the file; each loader then validates its own fields.
"""

from __future__ import annotations

import os
import tomllib
from typing import Any

from protocol.errors import ConfigError


def read_toml(path: str | os.PathLike[str], what: str, hint: str = "") -> dict[str, Any]:
    """Parse a TOML file; ConfigError('<path>: no such <what> file<hint>' / cannot read / not valid TOML)."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what} file{hint}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
