"""SIGTERM and Ctrl-C on a running `glh hand` leave the hand in its safe state, announced on the wire."""

import signal
import threading

import pytest

from protocol import codec, keys
from protocol.messages import Command
from protocol.zenoh_args import open_session, zenoh_args
from tests.helpers import free_port, glh, stop, unique_rig


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_leaves_the_hand_safe(signum):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rig = unique_rig()
    router = glh("router", "--listen", endpoint, "--no-multicast")
    commands: list[Command] = []
    got_safe = threading.Event()

    def on_command(s):
        c = codec.decode(s.payload.to_bytes(), str(s.key_expr))
        commands.append(c)
        if c.safe and c.reason == "shutdown":
            got_safe.set()

    try:
        with open_session(zenoh_args("client", connect=[endpoint], no_multicast=True)) as session:
            session.declare_subscriber(keys.command(rig), on_command)
            alive = threading.Event()
            session.liveliness().declare_subscriber(keys.alive(rig, "hand"), lambda s: alive.set())
            hand = glh("hand", "--rig", rig, "--profile", "inspire-right", "--driver", "inspire",
                       "--port", "sim://inspire", "--simulated", "--mode", "client", "--connect", endpoint,
                       "--no-multicast")
            try:
                assert alive.wait(30), "the hand-controller never came up"
                hand.send_signal(signum)
                assert got_safe.wait(15), f"no safe shutdown command; got {len(commands)} commands"
                _, err = stop(hand, 15)
            finally:
                if hand.poll() is None:
                    hand.kill()
    finally:
        router.terminate()
        stop(router)
    assert hand.returncode == 0, err
    assert "hand left in the safe state (open)" in err
    last = next(c for c in reversed(commands) if c.safe)
    assert last.reason == "shutdown" and last.profile == "inspire-right"
