"""The one exception tree of glh.

    GlhError                      anything glh raises on purpose
    ├── DecodeError               a message failed to decode or validate (names key + reason)
    ├── KeyExprError              a key expression or rig name is malformed
    ├── ConfigError               a config/profile/calibration file is invalid (names file + field)
    ├── SourceError               a glove source cannot start or lost its device
    │   └── FrameError            one raw frame (BVH packet, serial frame) is malformed
    ├── DriverError               a hand driver failed to talk to its hand
    └── SimulationError           the physics blew up (NaN / runaway state)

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
    """One raw frame (BVH packet, tactile serial frame) is malformed; it is counted and skipped."""


class DriverError(GlhError):
    """A hand driver failed to talk to its hand."""


class SimulationError(GlhError):
    """The physics blew up (NaN / runaway state); names the scene and the simulated time."""
