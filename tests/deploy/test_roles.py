"""Role files, generated configs, certificates, the fault proxy, and the hand's inference failover (unit)."""

import socket
import threading
import time

import numpy as np

from deploy import deploy_cli
from deploy.certs import common_name
from deploy.faultproxy import FaultProxy
from deploy.zenoh_roles import ROLES, role_config
from edge.hand.controller import ControllerConfig, Inbox
from protocol import codec, keys
from protocol.messages import GloveSample, Target


def test_every_shipped_role_checks_ok(capsys):
    assert deploy_cli.main(["check", "all"]) == 0
    out = capsys.readouterr().out
    assert "on gpu-2: glh-inference-infer.service" in out and "ERROR" not in out


def test_shipped_zenoh_files_are_the_generated_ones():
    for r in ROLES:
        assert deploy_cli._load_json5(deploy_cli.ROLES_DIR / "zenoh" / f"{r}.json5") == role_config(r)
    acl = role_config("router")["access_control"]
    assert acl["default_permission"] == "deny"
    puts = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["id"].startswith("put-")}
    assert puts["put-inference"] == ["glh/*/target"] and "glh/*/estop" in puts["put-operator"]
    assert not any("glh/*/estop" in v for k, v in puts.items() if k != "put-operator")


def test_certs_and_a_bad_role(tmp_path, capsys):
    assert deploy_cli.main(["certs", "--out", str(tmp_path), "--san", "router=10.0.0.1"]) == 0
    assert common_name(tmp_path / "hand.pem") == "hand" and (tmp_path / "ca.key").stat().st_mode & 0o077 == 0
    assert deploy_cli.main(["check", "router", "--certs", str(tmp_path)]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text('role = "hand"\nzenoh = "nope.json5"\nhosts = []\n[[process]]\nname = "x"\ncommand = "fly"\n')
    assert deploy_cli.main(["check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "unknown glh command 'fly'" in out and "nope.json5 missing" in out


def test_faultproxy_delays_and_cuts():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]

    def echo():
        c, _ = srv.accept()
        while data := c.recv(100):
            c.sendall(data)

    threading.Thread(target=echo, daemon=True).start()
    with FaultProxy("127.0.0.1:0", f"127.0.0.1:{port}", delay_ms=20) as fp:
        c = socket.create_connection(fp._sock.getsockname(), timeout=2)
        t0 = time.monotonic()
        c.sendall(b"hi")
        assert c.recv(10) == b"hi" and time.monotonic() - t0 >= 0.04
        assert fp.cut() == 1 and c.recv(10) == b""


def _target(t):
    z = np.zeros((1, 25), np.float32)
    return codec.encode(Target("r1", t, t, t, "tk-stgn", z, z, 0.0))  # seq = capture time: in order


def _sample(seq, t):
    s = GloveSample.example("r1", seq)
    s.t_capture_ns = t
    return codec.encode(s)


def test_inbox_follows_one_source_and_fails_over():
    now = [0.0]  # the inbox's monotonic clock: each offer 10 ms after the last
    ib = Inbox(ControllerConfig(rig="r1", failover_grace_s=0.02), clock_ns=lambda: 3, clock=lambda: now[0])

    def offer(k, payload, kind, source):
        now[0] += 0.01
        return ib.offer(k, payload, kind, source=source)

    k, ks = keys.target("r1"), keys.glove_sample("r1")
    for t in (1, 2, 3):  # captures 1..3 are 'now' for the skew check
        assert offer(ks, _sample(t, t), GloveSample, "glove")
    assert offer(k, _target(1), Target, "A") and not offer(k, _target(1), Target, "B")
    assert not offer(k, _target(2), Target, "B")  # B first for sample 2: pending
    assert offer(k, _target(2), Target, "A")  # A in time: B's dropped
    ib.poll(now[0] + 1)
    assert ib.followed == "A" and not ib.switches
    offer(k, _target(4), Target, "B")  # for a glove sample this hand never received: never followed
    ib.poll(now[0] + 1, force=True)
    assert ib.followed == "A"
    offer(k, _target(3), Target, "B")  # A is gone
    ib.poll(now[0])
    assert ib.followed == "A"
    ib.poll(now[0] + 0.05)
    assert ib.followed == "B" and ib.target.t_capture_ns == 3 and len(ib.switches) == 1
    assert ib.standby["B"] == 4


def test_faultproxy_udp_drop_block_and_control(tmp_path):
    from deploy.faultproxy import control

    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", 0))
    srv.settimeout(2)
    with FaultProxy("127.0.0.1:0", f"127.0.0.1:{srv.getsockname()[1]}", drop=0.2, udp=True, seed=1) as fp:
        ctl = str(tmp_path / "fp.sock")
        fp.serve_control(ctl)
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i in range(200):
            c.sendto(b"%d" % i, fp._sock.getsockname())
        st = control(ctl, "stats")
        deadline = time.monotonic() + 5
        while st["datagrams"] + st["dropped"] < 200 and time.monotonic() < deadline:
            st = control(ctl, "stats")
        got = 0
        srv.settimeout(0.5)
        try:
            while got < st["datagrams"]:
                srv.recvfrom(100)
                got += 1
        except TimeoutError:
            pass
        assert got == st["datagrams"] and 20 <= st["dropped"] <= 60 and got + st["dropped"] == 200, st
        assert control(ctl, "block")["block"] is True
        c.sendto(b"x", fp._sock.getsockname())
        deadline = time.monotonic() + 5
        while control(ctl, "stats")["blocked"] < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        r = control(ctl, "unblock")
        assert r["blocked"] == 1 and r["block"] is False
        assert control(ctl, "drop 0")["drop"] == 0.0 and "error" in control(ctl, "fly")
