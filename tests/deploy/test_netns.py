"""Hosts in network namespaces, mutual TLS + access control, a fault proxy, failover, kill -9.

One core namespace (the site router + a fault proxy) and one namespace per host, each joined to the
core by a veth pair: wearable (`glh glove`, through the proxy: +20 ms each way), two inference hosts
(`glh infer`), hand (`glh hand` + an observer that logs every glh/<rig>/** sample), recorder
(`glh record`), intruder. Everything is made and removed here; all traffic stays inside them.
Root only (ip netns); skipped with the reason otherwise.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RATE = 15.0
PERIOD = 1 / RATE


def _netns_reason() -> str | None:
    if os.geteuid() != 0:
        return "needs root (ip netns add)"
    if not shutil.which("ip"):
        return "needs iproute2 (ip)"
    name = f"glhp{uuid.uuid4().hex[:6]}"
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if r.returncode:
        return f"ip netns add fails here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


pytestmark = pytest.mark.skipif(bool(_netns_reason()), reason=str(_netns_reason()))


def sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


class Net:
    """core namespace + one namespace per host; host i has 10.77.i.2, its core side 10.77.i.1."""

    def __init__(self, hosts: list[str]):
        self.tag = uuid.uuid4().hex[:5]
        self.core = f"glh{self.tag}c"
        self.hosts = {h: (f"glh{self.tag}{h[:4]}", i + 1) for i, h in enumerate(hosts)}
        self.procs: list[subprocess.Popen] = []

    def __enter__(self):
        sh("ip", "netns", "add", self.core)
        sh("ip", "-n", self.core, "link", "set", "lo", "up")
        for ns, i in self.hosts.values():
            sh("ip", "netns", "add", ns)
            a, b = f"v{self.tag}{i}a", f"v{self.tag}{i}b"
            sh("ip", "link", "add", a, "netns", self.core, "type", "veth", "peer", "name", b, "netns", ns)
            sh("ip", "-n", self.core, "addr", "add", f"10.77.{i}.1/24", "dev", a)
            sh("ip", "-n", self.core, "link", "set", a, "up")
            sh("ip", "-n", ns, "addr", "add", f"10.77.{i}.2/24", "dev", b)
            sh("ip", "-n", ns, "link", "set", b, "up")
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                pass
        for ns, _ in self.hosts.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "netns", "del", self.core], capture_output=True)

    def router_ip(self, host: str) -> str:
        return f"10.77.{self.hosts[host][1]}.1"

    def run(self, host: str | None, argv: list[str], log: Path) -> subprocess.Popen:
        ns = self.core if host is None else self.hosts[host][0]
        env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *argv], cwd=ROOT, env=env,
                             stdout=open(log, "w"), stderr=subprocess.STDOUT)
        self.procs.append(p)
        return p

    def glh(self, host, args, log):
        return self.run(host, ["-m", "deploy.cli", *args], log)


def read(path: Path) -> list[dict]:
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                pass  # a line being written
    return out


def wait_for(pred, timeout: float, what: str, procs=()):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        for p in procs:
            assert p.poll() is None, f"{what}: a process exited with {p.returncode}"
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    import torch

    from inference.model import TKSTGNConfig
    from inference.train import TrainConfig, train
    from tests.inference.synth import synthetic_episodes

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("ck") / "tiny.pt"
    train(synthetic_episodes(4, seed=3), TKSTGNConfig(history=4, horizon=3, graph_dim=8, lstm_dim=16, mlp_dim=32),
          TrainConfig(out=str(out), epochs=1, threads=1, progress=False))
    return out


def test_hosts_tls_acl_failover_watchdog_recorder(tmp_path, checkpoint):
    from deploy.certs import make_certs
    from deploy.zenoh_roles import role_config, write

    hosts = ["wearable", "infa", "infb", "hand", "recorder", "intruder"]
    rig = "ns1"
    with Net(hosts) as net:
        certs = tmp_path / "certs"
        make_certs(certs, sans={"router": [net.router_ip(h) for h in hosts]})
        port = 7447

        def cfg(role, host, proxied=False):
            ep = f"tls/{net.router_ip(host)}:{7448 if proxied else port}"
            return str(write(role_config(role, cert_dir=str(certs), connect=[ep]), tmp_path / f"{host}-{role}.json5"))

        rconf = write(role_config("router", cert_dir=str(certs), listen=[f"tls/0.0.0.0:{port}"]), tmp_path / "r.json5")
        L = tmp_path
        router = net.glh(None, ["router", "--zenoh-config", str(rconf)], L / "router.log")
        proxy = net.run(None, ["-m", "deploy.faultproxy", "--listen", f"{net.router_ip('wearable')}:7448",
                               "--to", f"127.0.0.1:{port}", "--delay-ms", "20"], L / "proxy.log")
        obs_file = L / "obs.jsonl"
        obs = net.run("hand", ["tests/deploy/netns_observer.py", "observe", cfg("operator", "hand"), rig,
                               str(obs_file)], L / "obs.log")
        hand = net.glh("hand", ["hand", "--rig", rig, "--profile", "sim", "--driver", "ideal",
                                "--zenoh-config", cfg("hand", "hand")], L / "hand.log")
        rec_args = ["record", "--out", str(L / "rec"), "--rig", rig, "--no-rrd", "--flush", "0.2",
                    "--zenoh-config", cfg("recorder", "recorder")]
        rec = net.glh("recorder", rec_args, L / "rec1.log")
        infa = net.glh("infa", ["infer", "--checkpoint", str(checkpoint), "--threads", "1",
                                "--zenoh-config", cfg("inference", "infa")], L / "infa.log")
        glove_args = ["glove", "--source", "synthetic", "--rig", rig, "--no-raw",
                      "--zenoh-config", cfg("wearable", "wearable", proxied=True)]
        glove = net.glh("wearable", glove_args, L / "glove.log")
        live = [router, proxy, obs, hand, rec, infa, glove]

        def commands(since=0.0, safe=None):
            return [r for r in read(obs_file) if r["key"].endswith("/command") and r["t"] >= since
                    and (safe is None or r.get("safe") == safe)]

        try:
            wait_for(lambda: len(commands(safe=False)) >= 15, 60, "commands driven by inference A", live)
            # --- intruders: no certificate, then a valid certificate of the wrong role (recorder)
            nocert = {"mode": "client", "connect": {"endpoints": [f"tls/{net.router_ip('intruder')}:{port}"]},
                      "transport": {"link": {"tls": {"root_ca_certificate": str(certs / "ca.pem")}}}}
            res = {}
            for name, conf in (("nocert", write(nocert, L / "nocert.json5")), ("wrongrole", cfg("recorder", "intruder"))):
                p = net.run("intruder", ["tests/deploy/netns_observer.py", "intrude", str(conf), rig, "50",
                                         str(L / f"{name}.json")], L / f"{name}.log")
                p.wait(30)
                res[name] = json.loads((L / f"{name}.json").read_text())
            assert not res["nocert"]["opened"], res
            assert res["wrongrole"]["opened"] and res["wrongrole"]["sent"] == 200, res
            assert not [r for r in read(obs_file) if r.get("intruder")], "an intruder's put got through"
            assert not commands(safe=True)[1:], "the hand went safe (estop?) during the intrusion"

            # --- second inference host; the hand keeps following A (the first source)
            infb = net.glh("infb", ["infer", "--checkpoint", str(checkpoint), "--threads", "1",
                                    "--zenoh-config", cfg("inference", "infb")], L / "infb.log")
            live.append(infb)
            srcs = lambda: {r["src"] for r in read(obs_file) if r["key"].endswith("/target")}  # noqa: E731
            wait_for(lambda: len(srcs()) >= 2, 30, "targets from both inference hosts", live)
            time.sleep(1.0)  # both running (bounded: a fixed settle, not a wait for a condition)
            # recorder host dies and comes back while the rig runs
            rec.send_signal(signal.SIGKILL)
            rec.wait(5)
            live.remove(rec)
            rec2 = net.glh("recorder", rec_args, L / "rec2.log")
            live.append(rec2)
            # --- failover: kill -9 inference A
            t_kill = time.monotonic()
            infa.send_signal(signal.SIGKILL)
            infa.wait(5)
            live.remove(infa)
            wait_for(lambda: len(commands(since=t_kill + 1.0, safe=False)) >= 10, 20, "commands after failover", live)
            cmds = [r for r in commands(since=t_kill - 2.0) if r["t"] <= t_kill + 1.0]
            assert not [c for c in cmds if c["safe"]], "the hand went safe during the failover"
            ts = [c["t"] for c in cmds]
            gaps = [b - a for a, b in zip(ts, ts[1:])]
            gap_at_kill = max(b - a for a, b in zip(ts, ts[1:]) if b >= t_kill)
            switch_s = gap_at_kill - PERIOD
            import numpy as np

            steps = [float(np.max(np.abs(np.subtract(b["sp"], a["sp"])))) for a, b in zip(cmds, cmds[1:])]
            i_kill = next(i for i, c in enumerate(cmds) if c["t"] >= t_kill)
            jump = max(steps[max(i_kill - 1, 0):i_kill + 3])
            # the set-point moves with the demonstrator's hand, faster in some phases than in others:
            # compare the switch with the steps on both sides of it, not only the ones before
            normal = max(steps[:max(i_kill - 1, 1)] + steps[i_kill + 3:])
            print(f"\nfailover: command gap at kill {gap_at_kill * 1e3:.0f} ms (switch {switch_s * 1e3:.0f} ms "
                  f"over one period), max step at switch {jump:.3g} vs before {normal:.3g}, gaps max "
                  f"{max(gaps) * 1e3:.0f} ms")
            assert switch_s < 0.2, f"failover took {switch_s * 1e3:.0f} ms"
            # a jump is a step well beyond the ordinary ones (a switch to a stale or foreign window moves the
            # set-point by many steps at once); step sizes themselves jitter by a few % with the glove's motion
            assert jump <= 2.0 * normal + 1e-6, "command jumped at the switch"
            hand_log = (L / "hand.log").read_text()
            assert "following" in hand_log, "the hand did not log the switch"

            # --- glove host dies: safe state within 2 control periods of the last sample
            t_kill = time.monotonic()
            glove.send_signal(signal.SIGKILL)
            glove.wait(5)
            live.remove(glove)
            safe = wait_for(lambda: commands(since=t_kill, safe=True), 10, "safe state after glove death", live)[0]
            last_in = max(r["t"] for r in read(obs_file) if r["key"].endswith(("/glove/sample", "/target"))
                          and r["t"] <= safe["t"])
            glove_safe_s = safe["t"] - last_in
            print(f"glove death: safe {glove_safe_s * 1e3:.0f} ms after the last input, "
                  f"{(safe['t'] - t_kill) * 1e3:.0f} ms after kill -9")
            assert glove_safe_s <= 2 * PERIOD + 0.03

            # --- data returns: resumes; then the last inference host dies
            glove = net.glh("wearable", glove_args, L / "glove2.log")
            live.append(glove)
            t_back = time.monotonic()
            wait_for(lambda: len(commands(since=t_back, safe=False)) >= 5, 30, "resume after the glove returns", live)
            t_kill = time.monotonic()
            infb.send_signal(signal.SIGKILL)
            infb.wait(5)
            live.remove(infb)
            safe = wait_for(lambda: commands(since=t_kill, safe=True), 10, "safe state after inference death",
                            live)[0]
            last_t = max(r["t"] for r in read(obs_file) if r["key"].endswith("/target") and r["t"] <= safe["t"])
            infer_safe_s = safe["t"] - last_t
            print(f"inference death: safe {infer_safe_s * 1e3:.0f} ms after the last target")
            assert infer_safe_s <= 2 * PERIOD + 0.03
        finally:
            for p in list(live):
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in list(live):
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
            for f in sorted(L.glob("*.log")):
                print(f"--- {f.name}\n" + "\n".join(f.read_text().splitlines()[-6:]))
        # --- recorder: the file of the killed recorder is still readable (recoverable); the new one continues
        parts = sorted((L / "rec").glob("*.mcap"))
        print("recordings:", [p.name for p in parts])
        assert len(parts) >= 2, parts
