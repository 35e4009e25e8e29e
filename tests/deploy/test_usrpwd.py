"""User/password authentication, the alternative to mutual TLS: `glh deploy users` + `render --security usrpwd`.

Real Zenoh sessions on loopback with the rendered configs: the right credentials open a session and publish
through the router's ACL; a wrong password or no credentials cannot open one; valid credentials of the
wrong role open one but their puts are denied. `glh deploy check` refuses the placeholder password.
"""

import json
import shutil
import threading
import time

import pytest
import zenoh

from deploy import deploy_cli
from deploy.certs import make_certs
from deploy.zenoh_roles import read_users
from tests.helpers import free_port, unique_rig



def _conf(d: dict, **over) -> "zenoh.Config":
    d = json.loads(json.dumps(d))
    d["connect"] |= {"timeout_ms": 1500, "exit_on_failure": True} if d["mode"] == "client" else {}
    for k, v in over.items():
        d[k] = v
    return zenoh.Config.from_json5(json.dumps(d))


def test_usrpwd_right_wrong_and_missing_credentials(tmp_path, capsys):
    rig, port = unique_rig(), free_port()
    certs, site = tmp_path / "certs", tmp_path / "site"
    make_certs(certs, ("router",), sans={"router": ["127.0.0.1"]})
    users = tmp_path / "zenoh-users.txt"
    assert deploy_cli.main(["users", "--out", str(users)]) == 0
    assert users.stat().st_mode & 0o077 == 0
    pw = read_users(users)
    assert set(pw) == {"wearable", "inference", "hand", "recorder", "operator"} and len(set(pw.values())) == 5
    ep = f"tls/127.0.0.1:{port}"
    # rendered without --users: the placeholder password, which `check` refuses
    site.mkdir()
    shutil.copy(deploy_cli.ROLES_DIR / "hand.toml", site / "hand.toml")
    assert deploy_cli.main(["render", "--out", str(site), "--security", "usrpwd", "--router", ep,
                            "--cert-dir", str(certs)]) == 0
    assert deploy_cli.main(["check", str(site / "hand.toml")]) == 1
    assert "placeholder password" in capsys.readouterr().out
    assert deploy_cli.main(["render", "--out", str(site), "--security", "usrpwd", "--router", ep,
                            "--cert-dir", str(certs), "--users", str(users)]) == 0
    assert deploy_cli.main(["check", str(site / "hand.toml")]) == 0, capsys.readouterr().out
    rendered = {r: deploy_cli._load_json5(site / "zenoh" / f"{r}.json5") for r in
                ("router", "hand", "operator", "recorder")}
    assert rendered["hand"]["transport"]["auth"]["usrpwd"] == {"user": "hand", "password": pw["hand"]}
    assert rendered["router"]["transport"]["auth"]["usrpwd"] == {"dictionary_file": "/etc/glh/zenoh-users.txt"}
    assert rendered["router"]["access_control"]["subjects"][1] == {"id": "wearable", "usernames": ["wearable"]}
    router_d = rendered["router"]
    router_d["listen"] = {"endpoints": [ep]}  # this test's port; the dictionary where the test wrote it
    router_d["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(users)

    router = zenoh.open(_conf(router_d))
    opened = [router]
    got: list[tuple[str, bytes]] = []
    arrived = threading.Event()

    def on(s):
        got.append((str(s.key_expr), s.payload.to_bytes()))
        arrived.set()

    try:
        op = zenoh.open(_conf(rendered["operator"]))
        opened.append(op)
        op.declare_subscriber(f"glh/{rig}/**", on)
        # wrong password, then no credentials at all: no session
        for label, d in (("wrong password", rendered["hand"] | {"transport": json.loads(json.dumps(
                rendered["hand"]["transport"]))}), ("no credentials", json.loads(json.dumps(rendered["hand"])))):
            if label == "wrong password":
                d["transport"]["auth"]["usrpwd"]["password"] = pw["hand"] + "x"
            else:
                del d["transport"]["auth"]
            with pytest.raises(Exception, match="(?i)unable to connect|timeout|auth"):
                opened.append(zenoh.open(_conf(d)))
        # the wrong role (valid recorder credentials) opens a session, but the router denies its command puts
        rec = zenoh.open(_conf(rendered["recorder"]))
        opened.append(rec)
        for k in range(20):
            rec.put(f"glh/{rig}/command", b"WRONGROLE%d" % k)
        # the right credentials: the hand's puts arrive (after the recorder's, on the same router)
        hand = zenoh.open(_conf(rendered["hand"]))
        opened.append(hand)
        t_end = time.monotonic() + 10
        while not [g for g in got if g[1] == b"HAND"] and time.monotonic() < t_end:
            hand.put(f"glh/{rig}/command", b"HAND")
            arrived.wait(0.05)
        assert [g for g in got if g[1] == b"HAND"], "the hand's command did not arrive"
        assert not [g for g in got if g[1].startswith(b"WRONGROLE")], "the recorder role put a command"
    finally:
        for s in reversed(opened):
            s.close()
