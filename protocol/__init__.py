"""The wire contract every glh process shares: topology, keys, messages, codec.

    python -c "import protocol; print(protocol.topology.NODE_NAMES)"

No I/O happens here (the Zenoh helpers only build configs and open sessions
when asked). This is the bottom floor: it imports no other glh package, and
processes talk to each other only through what it defines (the README's
Layout section draws the floors).
"""

from protocol import codec, errors, keys, messages, topology

__all__ = ["codec", "errors", "keys", "messages", "topology"]
