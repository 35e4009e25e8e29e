"""The wire contract every glh process shares: topology, keys, messages, codec.

    python -c "import protocol; print(protocol.topology.NODE_NAMES)"

No I/O happens here (the Zenoh helpers only build configs and open sessions
when asked). Processes import this package, never each other.
"""

from protocol import codec, errors, keys, messages, topology

__all__ = ["codec", "errors", "keys", "messages", "topology"]
