"""Which Zenoh sessions may send this hand targets: the holders of the inference role's liveliness token.

    glh hand --rig lab1 --profile inspire-right --driver inspire --require-source --zenoh-config hand.json5

Every target is attributed to the session that published it (the Zenoh id in
its timestamp; timestamping is on in every role's config). A session counts as
an inference host while a *router* reports it as holding
`glh/<rig>/alive/infer`: the router's admin space answers
`@/<router-zid>/router/token/glh/<rig>/alive/infer` with the clients and peers
that hold the token. On a secured site the router's ACL lets only the
`inference` role (certificate common name or user name) hold that token, and
no role may answer queries on `@/**`, so the chain is: credentials -> token ->
session id -> target. A reply is trusted only when the replier is the router
its key names (`reply.replier_id.zid`), so a rogue queryable on a site without
that ACL cannot vouch for itself either (the query is not consolidated: a
forged reply on the same key cannot hide the router's).

The view is refreshed when the token appears or goes (liveliness
subscriber), when a target arrives from a session not in the view (rate
limited: a new inference host is let in within one refresh, its first
targets are dropped), and every `refresh_s` (a dead host drops out).
Targets from anyone else are dropped and counted (`unattributed`) by the
Inbox; they never reach the driver.
"""

from __future__ import annotations

import json
import logging
import threading
import time

from edge.hand.controller import Inbox
from protocol import keys

log = logging.getLogger("glh.hand")

ROLE_TOKEN = "infer"  # the liveliness name the inference service declares: glh/<rig>/alive/infer


def token_holders(session, rig: str, timeout_s: float = 1.0) -> set[str]:
    """The Zenoh ids that routers report as holding glh/<rig>/alive/infer (replies checked against the replier)."""
    token = keys.alive(rig, ROLE_TOKEN)
    holders: set[str] = set()
    import zenoh

    # every router's reply, unconsolidated (a consolidating query would keep one reply per key: a forger's)
    for rep in session.get(f"@/*/router/token/{token}", target=zenoh.QueryTarget.ALL,
                           consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s):
        ok = rep.ok
        if ok is None:
            continue
        parts = str(ok.key_expr).split("/")
        replier = getattr(rep, "replier_id", None)
        if len(parts) < 3 or replier is None or str(replier.zid) != parts[1]:
            log.warning("attribution: ignored a reply on %s from %s (not the router it names)", ok.key_expr,
                        replier.zid if replier is not None else "an unknown replier")
            continue
        try:
            d = json.loads(ok.payload.to_bytes())
        except ValueError:
            continue
        if not isinstance(d, dict):  # every field of a reply is untrusted, its type too
            continue
        ids = [z for f in ("clients", "peers") if isinstance(d.get(f), list) for z in d[f]]
        holders.update(z for z in ids if isinstance(z, str))
    return holders


class SourceAttribution:
    """Keeps `inbox.attributed` = the current inference token holders; see the module docstring."""

    def __init__(self, session, rig: str, inbox: Inbox, refresh_s: float = 1.0, min_interval_s: float = 0.05):
        self.session, self.rig, self.inbox = session, rig, inbox
        self.refresh_s, self.min_interval_s = refresh_s, min_interval_s
        self.refreshes = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.ready = threading.Event()  # set after the first refresh
        inbox.on_unattributed = lambda _src: self._wake.set()
        self._sub = session.liveliness().declare_subscriber(keys.alive(rig, ROLE_TOKEN), lambda _s: self._wake.set(),
                                                             history=True)
        self._thread = threading.Thread(target=self._run, name="glh-hand-attribution", daemon=True)
        self._thread.start()

    def refresh(self) -> frozenset[str]:
        try:
            holders = frozenset(token_holders(self.session, self.rig))
        except Exception as e:  # noqa: BLE001 - a closing session; keep the last view
            log.debug("attribution: refresh failed: %s", e)
            return self.inbox.attributed
        with self.inbox.cond:
            old, self.inbox.attributed = self.inbox.attributed, holders
        if holders != old:
            log.info("%s: targets accepted from %s", self.rig, ", ".join(sorted(holders)) or "nobody (no inference "
                     "token holder)")
        self.refreshes += 1
        self.ready.set()
        return holders

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.clear()
            self.refresh()
            t_next = time.monotonic() + self.min_interval_s
            self._wake.wait(self.refresh_s)
            if self._stop.wait(max(0.0, t_next - time.monotonic())):  # rate limit: one query per min_interval_s
                return

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self.inbox.on_unattributed = None
        try:
            self._sub.undeclare()
        except Exception:  # noqa: BLE001 - the session may be closing
            pass
        self._thread.join(2.0)
