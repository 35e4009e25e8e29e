"""The one exception tree of glh: every error glh raises on purpose derives from GlhError.

    GlhError                      anything glh raises on purpose
    ├── DecodeError               a message failed to decode or validate (names key + reason)
    ├── KeyExprError              a key expression or rig name is malformed            (also ValueError)
    ├── ConfigError               a config/profile/calibration file is invalid (names file + field; also ValueError)
    │   ├── RoleError             a deployment role file or its users file is invalid
    │   ├── DatasetError          recordings that yield no usable episodes or windows
    │   └── CheckpointError       a checkpoint is unreadable, foreign or from another model version
    ├── SourceError               a glove source cannot start or lost its device
    │   └── FrameError            one raw frame (BVH packet, serial frame) is malformed
    ├── SessionError              a Zenoh session cannot be opened (port in use, unknown link, timeout)
    ├── DriverError               a hand driver failed to talk to its hand
    ├── SimulationError           the physics blew up (NaN / runaway state)
    ├── RecorderError             the recorder cannot write its files (names the file)
    ├── RecordingError            a recording cannot be read (missing, not MCAP, unknown episode)
    └── ExportError               a recording cannot be exported, or a dataset imported
        └── FoxgloveError         the Foxglove export or live server cannot run (missing package, file)

The classes live here, below every package, so any layer can raise or catch any of them; the
modules that raise them also export them (`inference.checkpoint.CheckpointError`, ...). A command
catches GlhError at its top, prints the one-line message and exits 2; anything else is a bug and
keeps its traceback. Add a new error here, under the closest parent, rather than in a module.

    python -c "from protocol.errors import DecodeError; raise DecodeError('glh/r1/target', 'bad version')"
"""

from __future__ import annotations


class GlhError(Exception):
    """Base of every error glh raises on purpose."""


class DecodeError(GlhError):
    """A message failed to decode or validate; `key` and `reason` say where and why."""

    def __init__(self, key: str | None, reason: str):
        self.key = key
        self.reason = reason
        super().__init__(f"{key or '<no key>'}: {reason}")


class KeyExprError(GlhError, ValueError):
    """A key expression or rig name does not follow protocol.keys."""


class ConfigError(GlhError, ValueError):
    """A data file (profile, calibration, skeleton) is invalid; the message names file and field."""


class SourceError(GlhError):
    """A glove source cannot start (missing port, unreachable mocap host) or lost its device."""


class FrameError(SourceError):
    """One raw frame (BVH packet, tactile serial frame) is malformed; it is counted and skipped.

    `kind` is the counter it is counted under (e.g. "values", "header"); the message says the rest.
    """

    def __init__(self, message: str, kind: str = "malformed"):
        super().__init__(message)
        self.kind = kind


class SessionError(GlhError):
    """The Zenoh session cannot be opened (a port in use, an endpoint no link supports, a timeout)."""


class DriverError(GlhError):
    """A hand driver failed to talk to its hand."""


class SimulationError(GlhError):
    """The physics blew up (NaN / runaway state); names the scene and the simulated time."""


class RoleError(ConfigError):
    """A deployment role file (deploy/roles/*.toml) or its users file is missing or invalid; names the file."""


class DatasetError(ConfigError):
    """Recordings that yield no usable episodes or windows (the message says why)."""


class CheckpointError(ConfigError):
    """A checkpoint file is unreadable, not a glh checkpoint, or from another model version."""


class RecorderError(GlhError):
    """The recorder cannot write its files (unwritable directory, disk full); the message says which file."""


class RecordingError(GlhError):
    """A recording cannot be read (missing, not MCAP, unknown episode); the message names the file."""


class ExportError(GlhError):
    """A recording cannot be exported, or a dataset imported; the message names what and where."""


class FoxgloveError(ExportError):
    """The Foxglove export or server cannot run (missing package, unwritable file); the message says what."""
