"""`glh view`: replay a recording, or watch rigs live, in Rerun with the glh layout.

    glh view recordings/demo-20261213-101500-000.mcap --save /tmp/demo.rrd

PATH is an .mcap, a directory of recordings (rotated and recovered parts
are read together) or an .rrd (loaded as it is, with the glh blueprint).
Where it goes: the native viewer (default), `--web` (the web viewer of
rerun-sdk on 127.0.0.1, URL printed), `--connect-viewer URL` (a running
viewer), `--save FILE.rrd`, or with `--headless` nowhere but a gRPC server
that viewers can connect to (URL printed). `--save` combines with the others.
(`--connect` is the Zenoh flag every glh service shares, hence `--connect-viewer`.)
"""

from __future__ import annotations

import argparse
import logging
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import rerun as rr

from protocol.errors import GlhError
from protocol.shutdown import stop_on_signals
from protocol.zenoh_args import add_zenoh_args
from recorder.rrd import APPLICATION_ID

log = logging.getLogger("glh.view")
DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
WEB_BIND = "127.0.0.1"
START_TIMEOUT_S = 30.0

EPILOG = """examples:
  glh view recordings/                                  replay a session in the native viewer
  glh view recordings/ --episode 3 --web                one episode in the browser (URL printed)
  glh view demo.mcap --save demo.rrd                    convert only (passes `rerun rrd verify`)
  glh view --live --rig demo --web                      watch a glove live
  glh view demo.rrd --rig demo --headless                a recorder .rrd, served over gRPC
  glh view demo.mcap --connect-viewer rerun+http://127.0.0.1:9876/proxy
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="glh view", description=__doc__.split("\n\n", 1)[1].split("\n\n")[0],
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", nargs="?", type=Path, help=".mcap, .rrd or a directory of recordings")
    p.add_argument("--live", action="store_true", help="subscribe over Zenoh instead of reading a file")
    p.add_argument("--rig", default="*", help="live: only this rig (default: every rig)")
    p.add_argument("--episode", type=int, default=None, help="replay only this episode (index in the recording)")
    p.add_argument("--save", type=Path, metavar="FILE.rrd", help="also (or only) write an .rrd")
    p.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its URL")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer HTTP port (default: %(default)s)")
    p.add_argument("--grpc-port", type=int, default=9876, help="gRPC port of the served data (default: %(default)s)")
    p.add_argument("--bind", default=WEB_BIND, help="address the web viewer binds to (default: %(default)s)")
    p.add_argument("--headless", action="store_true", help="open no window or browser: serve, print the URL, wait")
    p.add_argument("--connect-viewer", nargs="?", const=DEFAULT_VIEWER_URL, metavar="URL",
                   help=f"send to a running viewer (default URL: {DEFAULT_VIEWER_URL})")
    p.add_argument("--duration", type=float, default=None,
                   help="live: stop after this many seconds; served views: keep serving this long (default: Ctrl-C)")
    add_zenoh_args(p)
    return p


def _rerun_exe() -> str:
    here = Path(sys.executable).with_name("rerun")
    return str(here) if here.exists() else (shutil.which("rerun") or "rerun")


def wait_port(host: str, port: int, timeout_s: float = START_TIMEOUT_S) -> None:
    """Return once host:port accepts TCP connections; GlhError after timeout_s."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.05)
    raise GlhError(f"nothing listens on {host}:{port} after {timeout_s:.0f} s")


@contextmanager
def web_server(bind: str, grpc_port: int, web_port: int) -> Iterator[tuple[str, str]]:
    """`rerun --serve-web` bound to `bind` as a child process: yields (gRPC proxy URL, browser URL)."""
    cmd = [_rerun_exe(), "--serve-web", "--bind", bind, "--port", str(grpc_port),
           "--web-viewer-port", str(web_port), "--expect-data-soon"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        try:
            wait_port(bind, grpc_port)
            wait_port(bind, web_port)
        except GlhError:
            proc.terminate()
            why = (proc.communicate(timeout=5)[1] or "").strip()[-400:]
            raise GlhError(f"rerun --serve-web did not start: {why}") from None
        grpc = f"rerun+http://{bind}:{grpc_port}/proxy"
        yield grpc, f"http://{bind}:{web_port}/?url={grpc.replace('+', '%2B')}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


def open_stream(a: argparse.Namespace, stack: ExitStack, name: str) -> tuple[rr.RecordingStream, str | None]:
    """The recording stream with its sinks (file, web, viewer, gRPC server); returns it and a URL to print."""
    rec = rr.RecordingStream(APPLICATION_ID, send_properties=True)
    rec.send_recording_name(name)
    sinks: list[object] = []
    url = None
    if a.save:
        sinks.append(rr.FileSink(str(a.save)))
    if a.web:
        grpc, url = stack.enter_context(web_server(a.bind, a.grpc_port, a.web_port))
        sinks.append(rr.GrpcSink(grpc))
    elif a.connect_viewer:
        sinks.append(rr.GrpcSink(a.connect_viewer))
    elif a.headless and not a.save:
        url = rec.serve_grpc(grpc_port=a.grpc_port)
    elif not a.headless and not a.save:
        rr.spawn(port=a.grpc_port, connect=False)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{a.grpc_port}/proxy"))
    if sinks:
        rec.set_sinks(*sinks)
    stack.callback(rec.disconnect)
    stack.callback(rec.flush)
    return rec, url


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if bool(a.live) == bool(a.path):
        build_parser().error("give a PATH to replay, or --live")
    if a.save and a.save.suffix != ".rrd":
        build_parser().error(f"--save {a.save}: the file name must end in .rrd")
    stop = stop_on_signals()
    try:
        with ExitStack() as stack:
            rec, url = open_stream(a, stack, "live" if a.live else a.path.stem)
            if url:
                print(f"glh view: open {url}", flush=True)
                if a.web and not a.headless:
                    import webbrowser

                    webbrowser.open(url)
            summary = _live(a, rec, stop) if a.live else _replay(a, rec)
            print(f"glh view: {summary}", flush=True)
            if url and not a.live:  # a served view lasts until Ctrl-C (or --duration)
                stop.wait(a.duration)
    except (GlhError, IndexError, OSError) as e:
        print(f"glh view: {e}", file=sys.stderr)
        return 2
    return 0


def _replay(a: argparse.Namespace, rec: rr.RecordingStream) -> str:
    from recorder.read import Recording
    from viewer.blueprint import blueprint
    from viewer.convert import convert

    t0 = time.perf_counter()
    path = a.path
    if path.suffix == ".rrd":
        if not path.with_suffix(".mcap").exists():
            return _replay_rrd(a, rec)
        path = path.with_suffix(".mcap")  # the recorder's .rrd has a sibling MCAP: convert it for the full view
        log.info("reading %s (beside %s) for the full view", path.name, a.path.name)
    recording = Recording(path)
    for f in recording.files:
        if not f.complete:
            log.warning("%s is truncated (no summary): replaying what it holds; `glh record recover` mends it",
                        f.path)
    conv = convert(recording, rec, a.episode)
    rec.send_blueprint(blueprint(sorted(conv.stats.rigs)))
    rec.flush()
    s = conv.stats
    return (f"{s.rows} messages of {len(s.keys)} keys, rigs {', '.join(sorted(s.rigs)) or '-'}, "
            f"{sum(s.skipped.values())} undecodable left out, {s.unknown} raw, {time.perf_counter() - t0:.2f} s")


def _replay_rrd(a: argparse.Namespace, rec: rr.RecordingStream) -> str:
    """An .rrd as it is, with the glh blueprint for `--rig` (default: the file name's rig prefix)."""
    from viewer.blueprint import blueprint

    rig = a.rig if a.rig != "*" else a.path.stem.split("-", 1)[0]
    rec.log_file_from_path(a.path)
    rec.send_blueprint(blueprint([rig]))
    rec.flush()
    return f"{a.path.name} as recorded (rig {rig}); its .mcap gives the full view (3D hand, per-finger plots)"


def _live(a: argparse.Namespace, rec: rr.RecordingStream, stop: threading.Event) -> str:
    from viewer.live import run_live

    conv = run_live(rec, a, a.rig, a.duration, stop)
    return f"{conv.stats.rows} messages live from rigs {', '.join(sorted(conv.stats.rigs)) or '-'}"


if __name__ == "__main__":
    sys.exit(main())
