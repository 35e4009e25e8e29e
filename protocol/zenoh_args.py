"""The Zenoh flags every glh process takes, and the embedded default.

    glh glove --source synthetic                                   # embedded default
    glh glove --source synthetic --mode client --connect tcp/10.0.0.2:7447
    glh router --listen tcp/0.0.0.0:7447

Embedded default (no flags): a peer that connects to the local router endpoint
`tcp/127.0.0.1:7447` (where `glh router` and `glh up` listen) and keeps
retrying until it is there; peers on one machine also find each other by
multicast scouting, so two processes work even before a router starts.
`--mode client` waits (retrying) until a router answers.
A `--zenoh-config FILE` (JSON5) is loaded first; the flags given then override
it (mode, listen and connect endpoints of the file stay unless a flag names
them: deploy/roles/zenoh/*.json5 carry TLS, auth and access control).
"""

from __future__ import annotations

import argparse
import json
import logging
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:  # zenoh is imported only when a session is really wanted
    import zenoh

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
Mode = Literal["peer", "client", "router"]


def add_zenoh_args(parser: argparse.ArgumentParser, router: bool = False) -> None:
    """Add --mode --connect --listen --zenoh-config --no-multicast to a command's parser."""
    g = parser.add_argument_group("zenoh", "where to find the other glh processes (default: this machine)")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=None,
                   help=f"zenoh mode (default: the --zenoh-config file's, else {'router' if router else 'peer'})")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                   help=f"endpoint to connect to, repeatable (default: {'none' if router else DEFAULT_ENDPOINT})")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help="endpoint to listen on, repeatable "
                        f"(default: {DEFAULT_ENDPOINT if router else 'zenoh default'})")
    g.add_argument("--zenoh-config", metavar="FILE", default=None, help="zenoh JSON5 config file, loaded first")
    g.add_argument("--no-multicast", action="store_true", help="disable multicast scouting (isolated tests, routers)")


def zenoh_config_from_args(args: argparse.Namespace, router: bool = False) -> zenoh.Config:
    """Build a zenoh.Config from the parsed flags (see module docstring for the default)."""
    import zenoh

    from_file = bool(getattr(args, "zenoh_config", None))
    conf = zenoh.Config.from_file(args.zenoh_config) if from_file else zenoh.Config()
    mode: str = getattr(args, "mode", None) or (json.loads(conf.get_json("mode")) if from_file else None) \
        or ("router" if router else "peer")
    connect = getattr(args, "connect", None)
    listen = getattr(args, "listen", None)
    conf.insert_json5("mode", json.dumps(mode))
    if mode == "router":
        if listen or not from_file:
            conf.insert_json5("listen/endpoints", json.dumps(listen or [DEFAULT_ENDPOINT]))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
    else:
        if not getattr(args, "zenoh_config", None) or connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect or [DEFAULT_ENDPOINT]))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        # keep retrying until the router is there, instead of failing at start
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    if getattr(args, "no_multicast", False):
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def open_session(args: argparse.Namespace, router: bool = False) -> zenoh.Session:
    """Open a zenoh session from the parsed flags (a context manager: use `with`)."""
    import zenoh

    conf = zenoh_config_from_args(args, router=router)
    log.debug("opening zenoh session: %s", conf)
    return zenoh.open(conf)


def zenoh_args(mode: Mode = "peer", connect: list[str] | None = None, listen: list[str] | None = None,
               no_multicast: bool = False) -> argparse.Namespace:
    """The same Namespace the flags would give, for components wired in code (tests, `glh up`)."""
    return argparse.Namespace(mode=mode, connect=connect, listen=listen, zenoh_config=None, no_multicast=no_multicast)


def zenoh_argv(args: argparse.Namespace) -> list[str]:
    """Turn parsed zenoh flags back into argv, to hand them to a child process."""
    out: list[str] = ["--mode", args.mode] if getattr(args, "mode", None) else []
    for flag, values in (("--connect", args.connect), ("--listen", args.listen)):
        for v in values or ():
            out += [flag, v]
    if getattr(args, "zenoh_config", None):
        out += ["--zenoh-config", args.zenoh_config]
    if getattr(args, "no_multicast", False):
        out.append("--no-multicast")
    return out
