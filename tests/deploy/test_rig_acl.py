"""Per-rig wearables (`glh deploy certs --rigs`, `render --rigs`): a wearable's certificate may publish only its
own rig's keys. Real Zenoh sessions over mutual TLS on loopback, through a router with the rendered ACL."""

import json
import threading
import time

import zenoh

from deploy import deploy_cli
from tests.helpers import free_port, unique_rig



def _conf(path, **over) -> "zenoh.Config":
    d = deploy_cli._load_json5(path)
    d.update(over)
    return zenoh.Config.from_json5(json.dumps(d))


def test_a_wearable_may_publish_only_its_own_rig(tmp_path, capsys):
    a, b = unique_rig("a"), unique_rig("b")
    certs, site = tmp_path / "certs", tmp_path / "site"
    ep = f"tls/127.0.0.1:{free_port()}"
    assert deploy_cli.main(["certs", "--out", str(certs), "--rigs", f"{a},{b}", "--san", "router=127.0.0.1"]) == 0
    assert not (certs / "wearable.pem").exists() and (certs / f"wearable-{a}.key").stat().st_mode & 0o077 == 0
    assert deploy_cli.main(["render", "--out", str(site), "--rigs", f"{a},{b}", "--cert-dir", str(certs),
                            "--router", ep]) == 0
    capsys.readouterr()
    acl = deploy_cli._load_json5(site / "zenoh" / "router.json5")["access_control"]
    assert {"id": f"wearable-{a}", "cert_common_names": [f"wearable-{a}"]} in acl["subjects"]
    got: list[str] = []
    arrived = threading.Event()

    def on(s):
        got.append(str(s.key_expr))
        if str(s.key_expr).endswith("/done"):
            arrived.set()

    with zenoh.open(_conf(site / "zenoh" / "router.json5", listen={"endpoints": [ep]})), \
            zenoh.open(_conf(site / "zenoh" / "operator.json5")) as op:
        op.declare_subscriber("glh/**", on)
        with zenoh.open(_conf(site / "zenoh" / f"wearable-{a}.json5")) as w:
            # the other rig's keys and token first, then its own: when its own arrive, the others would have
            tok_b = w.liveliness().declare_token(f"glh/{b}/alive/glove")
            tok_a = w.liveliness().declare_token(f"glh/{a}/alive/glove")
            t_end = time.monotonic() + 20
            while not arrived.is_set():  # until the session is up and routed (bounded)
                assert time.monotonic() < t_end, f"nothing arrived from wearable-{a}: {got}"
                w.put(f"glh/{b}/glove/sample", b"x")
                w.put(f"glh/{b}/target", b"x")
                w.put(f"glh/{a}/target", b"x")  # a wearable never publishes targets
                w.put(f"glh/{a}/glove/sample", b"x")
                w.put(f"glh/{a}/glove/done", b"x")
                arrived.wait(0.2)
            alive = {str(r.ok.key_expr) for r in op.liveliness().get("glh/*/alive/glove", timeout=3) if r.ok}
            del tok_a, tok_b
    assert f"glh/{a}/glove/sample" in got
    assert not [k for k in got if k.startswith(f"glh/{b}/") or k.endswith("/target")], got
    assert alive == {f"glh/{a}/alive/glove"}
