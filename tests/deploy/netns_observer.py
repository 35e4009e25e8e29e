"""Helper run inside a test namespace: log every glh/<rig>/** sample as a JSON line, or act as an intruder.

    python tests/deploy/netns_observer.py observe CONFIG RIG OUT.jsonl
    python tests/deploy/netns_observer.py intrude CONFIG RIG N OUT.json
"""

import json
import sys
import threading
import time
from pathlib import Path

import msgpack
import zenoh

from protocol import codec


def observe(conf: str, rig: str, out: str) -> None:
    f = open(out, "w", buffering=1)  # noqa: SIM115 - written to until the process is killed
    lock = threading.Lock()

    def on(s: zenoh.Sample) -> None:
        key, b = str(s.key_expr), s.payload.to_bytes()
        rec = {"t": time.monotonic(), "key": key, "src": str(s.timestamp.get_id()) if s.timestamp else None}
        if b.startswith(b"INTRUDER"):
            rec["intruder"] = True
        elif key.endswith(("/glove/sample", "/target")):  # the publisher's seq: losses are counted per source
            try:
                rec["seq"] = msgpack.unpackb(b).get("seq")
            except Exception:  # noqa: BLE001
                rec["bad"] = "undecodable"
        elif key.endswith("/command"):
            try:
                m = codec.decode(b, key)
                rec |= {"safe": bool(m.safe), "sp": [float(x) for x in m.setpoint], "reason": m.reason}
            except Exception as e:  # noqa: BLE001
                rec["bad"] = str(e)
        with lock:
            f.write(json.dumps(rec) + "\n")

    with zenoh.open(zenoh.Config.from_file(conf)) as s:
        s.declare_subscriber(f"glh/{rig}/**", on)
        f.write(json.dumps({"t": time.monotonic(), "key": "ready"}) + "\n")
        threading.Event().wait(120)


def intrude(conf: str, rig: str, n: int, out: str) -> None:
    c = zenoh.Config.from_file(conf) if conf != "-" else zenoh.Config()
    res = {"opened": False, "sent": 0}
    try:
        c.insert_json5("connect/timeout_ms", "3000")
        c.insert_json5("connect/exit_on_failure", "true")
        with zenoh.open(c) as s:
            res["opened"] = True
            time.sleep(0.5)
            for k in range(n):
                for kind in ("command", "target", "estop", "hand/state"):
                    s.put(f"glh/{rig}/{kind}", b"INTRUDER%d" % k)
                    res["sent"] += 1
                time.sleep(0.005)
            time.sleep(0.5)
    except Exception as e:  # noqa: BLE001
        res["error"] = str(e)[:200]
    Path(out).write_text(json.dumps(res))


if __name__ == "__main__":
    if sys.argv[1] == "observe":
        observe(sys.argv[2], sys.argv[3], sys.argv[4])
    else:
        intrude(sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5])
