"""A small userspace fault proxy for tests between hosts (where `tc netem` is missing).

    python -m deploy.faultproxy --listen 10.0.0.1:7448 --to 10.0.0.1:7447 --delay-ms 20
    python -m deploy.faultproxy --udp --listen 0.0.0.0:7448 --to 10.0.0.2:7447 --drop 0.05
    python -m deploy.faultproxy --listen 10.0.0.1:7448 --to 127.0.0.1:7447 --control /tmp/fp.sock
    echo cut | socat - UNIX-CONNECT:/tmp/fp.sock

TCP: forwards every connection, each direction delayed by `delay_ms` (bytes
keep their order; TCP itself never loses them); `cut()` closes every
connection at once (a network cut: both ends see a reset/EOF) and `block`
refuses new ones while set. UDP: forwards datagrams both ways, each dropped
with probability `drop` and delayed by `delay_ms`; while `block` is set every
datagram is dropped (an outage). Counters: connections, cuts, bytes,
datagrams forwarded / dropped / blocked.

`--control PATH` serves a unix socket (a path socket works across network
namespaces, so a test in the root namespace steers a proxy inside one): one
command per line, one JSON line back with the counters: `stats`, `cut`,
`block`, `unblock`, `drop P`, `delay MS`.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import socket
import threading
import time
from dataclasses import dataclass, field


def _addr(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    return host, int(port)


@dataclass
class Counters:
    connections: int = 0
    cuts: int = 0
    bytes: int = 0
    datagrams: int = 0
    dropped: int = 0
    blocked: int = 0


class _Delayer(threading.Thread):
    """Deliver (due, seq, fn, data) items in time order; one thread per proxy."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.q: list = []
        self.cond = threading.Condition()
        self.n = 0
        self.closed = False

    def put(self, due: float, fn, data: bytes) -> None:
        with self.cond:
            self.n += 1
            heapq.heappush(self.q, (due, self.n, fn, data))
            self.cond.notify()

    def run(self) -> None:
        while True:
            with self.cond:
                while not self.closed and (not self.q or self.q[0][0] > time.monotonic()):
                    self.cond.wait(None if not self.q else max(0.0, self.q[0][0] - time.monotonic()))
                if self.closed:
                    return
                _, _, fn, data = heapq.heappop(self.q)
            try:
                fn(data)
            except OSError:
                pass

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify()


@dataclass
class FaultProxy:
    listen: str
    to: str
    delay_ms: float = 0.0
    drop: float = 0.0
    udp: bool = False
    seed: int = 0
    counters: Counters = field(default_factory=Counters)

    def __post_init__(self) -> None:
        self.block = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._conns: list[socket.socket] = []
        self._rng = random.Random(self.seed)
        self._delayer = _Delayer()
        self._threads: list[threading.Thread] = []

    # ---- lifecycle
    def start(self) -> FaultProxy:
        self._delayer.start()
        fam = socket.SOCK_DGRAM if self.udp else socket.SOCK_STREAM
        self._sock = socket.socket(socket.AF_INET, fam)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(_addr(self.listen))
        if not self.udp:
            self._sock.listen(16)
        self._sock.settimeout(0.2)
        t = threading.Thread(target=self._udp_loop if self.udp else self._accept_loop, daemon=True)
        t.start()
        self._threads.append(t)
        return self

    def close(self) -> None:
        self._stop.set()
        self.cut()
        self._delayer.close()
        self._sock.close()
        control = getattr(self, "_control", None)
        if control is not None:
            control[0].close()
            try:
                os.unlink(control[1])
            except OSError:
                pass

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def cut(self) -> int:
        """Close every live TCP connection now; -> how many."""
        with self._lock:
            conns, self._conns = self._conns, []
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        if conns:
            self.counters.cuts += 1
        return len(conns) // 2

    # ---- TCP
    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                c, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if self.block.is_set():
                c.close()
                continue
            try:
                u = socket.create_connection(_addr(self.to), timeout=2)
            except OSError:
                c.close()
                continue
            for s in (c, u):
                s.settimeout(None)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns += [c, u]
            self.counters.connections += 1
            for a, b in ((c, u), (u, c)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                data = b""
            if not data:
                for s in (src, dst):
                    try:
                        s.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                return
            self.counters.bytes += len(data)
            if self.delay_ms:
                self._delayer.put(time.monotonic() + self.delay_ms / 1e3, dst.sendall, data)
            else:
                try:
                    dst.sendall(data)
                except OSError:
                    return

    # ---- UDP
    def _udp_loop(self) -> None:
        up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        up.settimeout(0.2)
        client: list[tuple[str, int]] = []
        target = _addr(self.to)

        def back() -> None:
            while not self._stop.is_set():
                try:
                    data, _ = up.recvfrom(65536)
                except TimeoutError:
                    continue
                except OSError:
                    return
                if client:
                    self._udp_send(data, lambda d: self._sock.sendto(d, client[0]))

        threading.Thread(target=back, daemon=True).start()
        while not self._stop.is_set():
            try:
                data, src = self._sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            client[:] = [src]
            self._udp_send(data, lambda d: up.sendto(d, target))

    def _udp_send(self, data: bytes, send) -> None:
        if self.block.is_set():
            self.counters.blocked += 1
            return
        if self.drop and self._rng.random() < self.drop:
            self.counters.dropped += 1
            return
        self.counters.datagrams += 1
        self._delayer.put(time.monotonic() + self.delay_ms / 1e3, send, data)


    # ---- control
    def command(self, line: str) -> dict:
        """One control command (see the module docstring) -> the counters (+ `cut`: connections closed)."""
        words = line.split()
        out: dict = {}
        if not words or words[0] == "stats":
            pass
        elif words[0] == "cut":
            out["cut"] = self.cut()
        elif words[0] == "block":
            self.block.set()
        elif words[0] == "unblock":
            self.block.clear()
        elif words[0] == "drop" and len(words) == 2:
            self.drop = float(words[1])
        elif words[0] == "delay" and len(words) == 2:
            self.delay_ms = float(words[1])
        else:
            return {"error": f"unknown command {line.strip()!r} (stats, cut, block, unblock, drop P, delay MS)"}
        return {**out, **self.counters.__dict__, "block": self.block.is_set(), "drop": self.drop,
                "delay_ms": self.delay_ms}

    def serve_control(self, path: str) -> None:
        """Answer control commands on the unix socket `path` (a thread; removed at close)."""
        if os.path.exists(path):
            os.unlink(path)
        srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        srv.bind(path)
        srv.listen(4)
        srv.settimeout(0.2)
        self._control = (srv, path)

        def loop() -> None:
            while not self._stop.is_set():
                try:
                    c, _ = srv.accept()
                except TimeoutError:
                    continue
                except OSError:
                    return
                with c, c.makefile("rw") as f:
                    for line in f:
                        try:
                            reply = self.command(line)
                        except ValueError as e:
                            reply = {"error": str(e)}
                        f.write(json.dumps(reply) + "\n")
                        f.flush()

        threading.Thread(target=loop, daemon=True).start()


def control(path: str, line: str, timeout_s: float = 5.0) -> dict:
    """Send one command to a proxy's --control socket -> its JSON reply."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as c:
        c.settimeout(timeout_s)
        c.connect(path)
        c.sendall(line.encode() + b"\n")
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = c.recv(65536)
            if not chunk:
                break
            buf += chunk
    return json.loads(buf)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.faultproxy", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", required=True, metavar="HOST:PORT")
    p.add_argument("--to", required=True, metavar="HOST:PORT")
    p.add_argument("--delay-ms", type=float, default=0.0)
    p.add_argument("--drop", type=float, default=0.0, help="UDP: drop probability per datagram")
    p.add_argument("--udp", action="store_true")
    p.add_argument("--cut-every", type=float, default=None, metavar="S", help="TCP: cut all connections every S s")
    p.add_argument("--control", default=None, metavar="PATH",
                   help="unix socket for commands: stats, cut, block, unblock, drop P, delay MS (one per line)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the drops (default: 0)")
    a = p.parse_args(argv)
    from protocol.shutdown import stop_on_signals

    stop = stop_on_signals()
    fp = FaultProxy(a.listen, a.to, a.delay_ms, a.drop, a.udp, a.seed).start()
    if a.control:
        fp.serve_control(a.control)
    print(f"faultproxy {'udp' if a.udp else 'tcp'} {a.listen} -> {a.to} delay {a.delay_ms} ms drop {a.drop}"
          + (f", control {a.control}" if a.control else ""), flush=True)
    try:
        while not stop.wait(a.cut_every or 1.0):
            if a.cut_every:
                fp.cut()
    except KeyboardInterrupt:
        pass
    fp.close()
    print(fp.counters, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
