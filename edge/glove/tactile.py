"""The glove's tactile board: framed serial format, stream parser, threaded reader, pad health.

    python -c "from edge.glove.tactile import encode_frame; print(encode_frame(0x1234, 1, range(0, 25000, 1000)).hex(' '))"

Frame (59 bytes, little-endian; edge/glove/TACTILE.md has the table and a worked frame):

    A5 5A | board_id u16 | seq u16 | n u8 (=25) | n x u16 raw counts | CRC-16 u16

The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0)
over every byte from board_id through the last count. `TactileStreamParser`
accepts arbitrary chunking, resynchronises after garbage, and after a CRC or
length failure resumes scanning at the byte after the false sync, so one
corrupted frame never swallows the next good one. `TactileReader` runs the
parser on a serial port in a daemon thread, survives the port vanishing, and
applies the glove's Calibration. `PadHealth` flags shorted and stuck pads.
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import binascii
import collections
import dataclasses
import logging
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import serial

from edge.glove.calibration import Calibration
from protocol.errors import SourceError
from protocol.messages import FORCE_MAX_N, RawTactileFrame
from protocol.topology import NUM_NODES

log = logging.getLogger(__name__)

SYNC = b"\xa5\x5a"
HEADER_LEN = 7  # sync 2 + board_id 2 + seq 2 + n 1
FRAME_LEN = HEADER_LEN + 2 * NUM_NODES + 2  # 59
DEFAULT_BAUD = 921600
#: a raw count at or above this is "at the rail" (shorted pad / saturated ADC)
RAIL_COUNTS = 65500


# ---- CRC and encoding ----------------------------------------------------------------

def crc16_ccitt(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0 (check 0x29B1).

    The standard library's `binascii.crc_hqx` is this CRC given the 0xFFFF start value (C speed).
    """
    return binascii.crc_hqx(data, crc)


def encode_frame(board_id: int, seq: int, counts: Iterable[int]) -> bytes:
    """One 59-byte frame; counts are the 25 raw u16 values in NODE_NAMES order."""
    values = [int(c) for c in counts]
    if len(values) != NUM_NODES:
        raise ValueError(f"counts: expected {NUM_NODES} values, got {len(values)}")
    if not all(0 <= v <= 0xFFFF for v in values):
        raise ValueError("counts: values must be in [0, 65535]")
    body = struct.pack(f"<HHB{NUM_NODES}H", board_id & 0xFFFF, seq & 0xFFFF, NUM_NODES, *values)
    return SYNC + body + struct.pack("<H", crc16_ccitt(body))


# ---- parsing -------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class TactileFrame:
    """One decoded frame: the board's id and sequence number, and (25,) uint16 raw counts."""

    board_id: int
    seq: int
    raw_counts: np.ndarray
    #: bytes of the chunk that completed this frame that came after its last byte (the reader back-dates the
    #: frame's arrival by this many byte times)
    bytes_after: int = 0


@dataclass
class TactileStats:
    """Counters of one parser (and reader)."""

    frames_ok: int = 0
    crc_errors: int = 0
    length_errors: int = 0
    bytes_skipped: int = 0
    seq_gaps: int = 0  # board seq discontinuities (mod 65536), counted per board_id
    last_error: str | None = None


class TactileStreamParser:
    """Bytes in, frames out; never raises on bad data.

    Invariant: every byte fed is either in a good frame, counted in
    stats.bytes_skipped, or still `buffered` (waiting for the rest of a frame).
    """

    def __init__(self) -> None:
        self.stats = TactileStats()
        self._buf = bytearray()
        self._last_seq: dict[int, int] = {}

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def reset_buffer(self) -> None:
        """Drop a partial frame (after a reconnect); counters are kept."""
        self.stats.bytes_skipped += len(self._buf)
        self._buf.clear()

    def _skip(self, n: int) -> None:
        del self._buf[:n]
        self.stats.bytes_skipped += n

    def feed(self, data: bytes | bytearray | memoryview) -> list[TactileFrame]:
        """Frames completed by `data`, oldest first; each knows how many bytes of `data` followed it."""
        buf = self._buf
        buf += data
        # every frame completed here ends inside `data`: its end's distance from the end of the buffer is
        # the number of bytes of `data` that came after it
        out: list[TactileFrame] = []
        st = self.stats
        while True:
            i = buf.find(SYNC)
            if i < 0:
                # keep a trailing A5: it may be the first half of a sync split across chunks
                keep = 1 if buf.endswith(SYNC[:1]) else 0
                self._skip(len(buf) - keep)
                return out
            if i:
                self._skip(i)
            if len(buf) < HEADER_LEN:
                return out
            n = buf[6]
            if n != NUM_NODES:
                st.length_errors += 1
                st.last_error = f"frame announces {n} pads, expected {NUM_NODES}"
                self._skip(1)
                continue
            if len(buf) < FRAME_LEN:
                return out
            body = bytes(buf[2:FRAME_LEN - 2])
            (sent,) = struct.unpack_from("<H", buf, FRAME_LEN - 2)
            got = crc16_ccitt(body)
            if got != sent:
                st.crc_errors += 1
                st.last_error = f"CRC mismatch: frame says 0x{sent:04X}, computed 0x{got:04X}"
                self._skip(1)  # resume at the byte after the false sync
                continue
            board_id, seq = struct.unpack_from("<HH", body)
            counts = np.frombuffer(body, dtype="<u2", count=NUM_NODES, offset=5).astype(np.uint16)
            del buf[:FRAME_LEN]
            after = len(buf)
            st.frames_ok += 1
            last = self._last_seq.get(board_id)
            if last is not None and seq != (last + 1) & 0xFFFF:
                st.seq_gaps += 1
                st.last_error = f"board {board_id}: seq jumped from {last} to {seq}"
            self._last_seq[board_id] = seq
            out.append(TactileFrame(board_id, seq, counts, after))


# ---- reader --------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class TactileReading:
    """One frame as the glove source sees it: stamped, raw and (when calibrated) in newtons.

    calibrated=False means force_n is all zero and must not be used (no calibration,
    or the calibration belongs to another glove). t_capture_ns is the frame's own
    arrival (time.time_ns() scale): when several frames come in one serial read, each
    is back-dated from the read's return by the bytes that followed it at the line
    rate and spaced at least one board period apart by their board seq (the period
    from `frame_rate_hz`, or measured from seq over >= 1 s of arrivals); with no
    period known yet, never before the previous read returned. Stamps strictly
    increase. See TactileReader.stamp_frames.
    """

    t_capture_ns: int
    board_id: int
    board_seq: int
    raw_counts: np.ndarray  # (25,) uint16
    force_n: np.ndarray  # (25,) float32 in [0, FORCE_MAX_N]
    calibrated: bool

    def to_message(self, rig: str, seq: int) -> RawTactileFrame:
        """The `glh/<rig>/glove/raw/tactile` message of this reading."""
        return RawTactileFrame(
            rig, seq, self.t_capture_ns, self.board_id, self.board_seq,
            self.raw_counts.astype(np.float32), self.force_n,
        )


@dataclass
class ReaderStats(TactileStats):
    """Parser counters plus the reader's own."""

    disconnects: int = 0
    reconnects: int = 0
    calibration_mismatch: int = 0
    readings_dropped: int = 0  # poll() was not called often enough and the queue overflowed
    thread_errors: int = 0


_HELP = "check the port path, its permissions (dialout group), the cable, and {flag}"


class TactileReader:
    """Reads the tactile board on a serial port in a daemon thread.

        with TactileReader("/dev/ttyUSB0", calibration=load("calib.toml")) as r:
            while r.wait(1.0):
                for reading in r.poll(): ...

    `port` is a path or pyserial URL (`loop://`, `/dev/pts/N`, `socket://...`), or an
    already open pyserial port object (tests). A port that cannot be opened at start
    raises SourceError; one that disappears later is counted in stats.disconnects and
    reopened with backoff, forever, until close().
    """

    def __init__(
        self,
        port: str | serial.Serial,
        baud: int = DEFAULT_BAUD,
        calibration: Calibration | None = None,
        board_id_check: bool = True,
        *,
        read_timeout_s: float = 0.05,
        reopen_backoff_s: tuple[float, float] = (0.05, 2.0),
        max_pending: int = 4096,
        port_flag: str = "--tactile-port",
        frame_rate_hz: float | None = None,
    ) -> None:
        self.port_flag = port_flag  # the command-line flag the error hint names
        if isinstance(port, serial.SerialBase):
            self._port_obj: serial.Serial | None = port
            self.port_name = str(port.port or port)
        else:
            self._port_obj = None
            self.port_name = port
        self.baud = baud
        self.calibration = calibration
        self.board_id_check = board_id_check
        self.read_timeout_s = min(read_timeout_s, 0.1)
        self.reopen_backoff_s = reopen_backoff_s
        self.parser = TactileStreamParser()
        self._extra = ReaderStats()
        self._pending: collections.deque[TactileReading] = collections.deque(maxlen=max_pending)
        self._latest: TactileReading | None = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ser: serial.Serial | None = None
        self._mismatch_logged = False
        # per-frame time stamps: the board's frame period (given, or measured from seq over time), the time the
        # previous read returned (no frame of a later read arrived before it), the last frame's stamp and seq
        self.frame_rate_hz = frame_rate_hz
        self._byte_ns = 10e9 / baud  # 8N1: 10 bits a byte
        self._t_prev_read = 0
        self._last_stamp: tuple[int, int] | None = None  # (t_ns, seq)
        self._rate_anchor: tuple[int, int] | None = None  # (t_ns, frames counted by seq) for the measured rate
        self._seq_count = 0

    # ---- lifecycle ---------------------------------------------------------------------

    def _open_port(self) -> serial.Serial:
        """Open the port (override in tests); raises SerialException / OSError / ValueError."""
        if self._port_obj is not None:
            if not self._port_obj.is_open:
                self._port_obj.open()
            return self._port_obj
        return serial.serial_for_url(self.port_name, baudrate=self.baud, timeout=self.read_timeout_s)

    def start(self) -> TactileReader:
        if self._thread is not None:
            return self
        try:
            self._ser = self._open_port()
        except (serial.SerialException, OSError, ValueError) as e:
            raise SourceError(f"tactile board: cannot open {self.port_name!r}: {e}; "
                              f"{_HELP.format(flag=self.port_flag)}") from e
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"tactile-reader {self.port_name}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        t, self._thread = self._thread, None
        if t is not None:
            t.join(timeout=2.0)
        self._close_port()
        with self._cond:
            self._cond.notify_all()

    def __enter__(self) -> TactileReader:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def connected(self) -> bool:
        return self._ser is not None

    # ---- consumer API ------------------------------------------------------------------

    @property
    def stats(self) -> ReaderStats:
        """A snapshot of all counters (parser + reader)."""
        with self._cond:
            return dataclasses.replace(self._extra, **dataclasses.asdict(self.parser.stats))

    def poll(self) -> list[TactileReading]:
        """Every reading since the last poll, oldest first."""
        with self._cond:
            out = list(self._pending)
            self._pending.clear()
            return out

    @property
    def latest(self) -> TactileReading | None:
        """The most recent reading (polled or not)."""
        return self._latest

    def wait(self, timeout_s: float) -> bool:
        """Block until at least one reading is pending (True) or timeout_s passes (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: bool(self._pending), timeout=timeout_s)

    def wait_until(self, predicate: Callable[[TactileReader], bool], timeout_s: float) -> bool:
        """Block until predicate(self) holds; it is re-checked on every frame and every error."""
        with self._cond:
            return bool(self._cond.wait_for(lambda: predicate(self), timeout=timeout_s))

    # ---- the thread --------------------------------------------------------------------

    def _close_port(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # noqa: BLE001 - closing a dead port may fail any way
                pass

    def _run(self) -> None:
        backoff = self.reopen_backoff_s[0]
        while not self._stop.is_set():
            if self._ser is None:
                try:
                    self._ser = self._open_port()
                except Exception as e:  # noqa: BLE001 - keep trying, never crash
                    log.debug("tactile board: reopen %s failed: %s", self.port_name, e)
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, self.reopen_backoff_s[1])
                    continue
                backoff = self.reopen_backoff_s[0]
                with self._cond:
                    self._extra.reconnects += 1
                    self.parser.reset_buffer()
                    self._rate_anchor = None  # the board may have restarted: measure its rate again
                    self._last_stamp = None
                    self._seq_count = 0
                    self._cond.notify_all()
                log.warning("tactile board: %s reopened", self.port_name)
            try:
                ser = self._ser
                waiting = ser.in_waiting
                data = ser.read(waiting if waiting else 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as e:
                # TypeError/AttributeError: pyserial's posix read on a port closed under it
                if self._stop.is_set():
                    break
                with self._cond:
                    self._extra.disconnects += 1
                    self.parser.stats.last_error = f"port lost: {e}"
                    self._cond.notify_all()
                log.warning("tactile board: lost %s (%s); reopening", self.port_name, e)
                self._close_port()
                continue
            if data:
                try:
                    self._handle(data)
                except Exception:  # a bug here must not kill the source
                    log.exception("tactile board: error handling data")
                    with self._cond:
                        self._extra.thread_errors += 1
                        self._cond.notify_all()

    def frame_period_ns(self) -> float | None:
        """The board's frame period: from frame_rate_hz, else measured (board seq over arrival time, >= 1 s)."""
        if self.frame_rate_hz:
            return 1e9 / self.frame_rate_hz
        a = self._rate_anchor
        if a is None or self._last_stamp is None or self._seq_count - a[1] < 20:
            return None
        dt = self._last_stamp[0] - a[0]
        return dt / (self._seq_count - a[1]) if dt >= 1e9 else None

    def stamp_frames(self, t_read_ns: int, frames: list[TactileFrame]) -> list[int]:
        """Arrival time of each frame of one read that returned at t_read_ns (see TactileReading)."""
        if not frames:
            return []
        period = self.frame_period_ns()
        ts = [t_read_ns - int(fr.bytes_after * self._byte_ns) for fr in frames]
        for i in range(len(frames) - 2, -1, -1):  # back from the newest: at least one period per seq step
            if period:
                step = (frames[i + 1].seq - frames[i].seq) & 0xFFFF or 1
                ts[i] = min(ts[i], ts[i + 1] - int(step * period))
            ts[i] = min(ts[i], ts[i + 1] - 1)
        # without a board rate, no frame of this read can have arrived before the previous read returned; with
        # one, frames the adapter held back (USB latency timer) are dated by seq from the newest, as captured
        floor = (self._t_prev_read + 1) if not period else 0
        if self._last_stamp is not None:
            floor = max(floor, self._last_stamp[0] + 1)
        for i in range(len(ts)):  # never before the previous read (nor the previous frame): strictly increasing
            ts[i] = max(ts[i], floor)
            floor = ts[i] + 1
        for fr, t in zip(frames, ts, strict=True):
            if self._last_stamp is not None:
                self._seq_count += (fr.seq - self._last_stamp[1]) & 0xFFFF or 1
            self._last_stamp = (t, fr.seq)
            if self._rate_anchor is None:
                self._rate_anchor = (t, self._seq_count)
        return ts

    def _handle(self, data: bytes) -> None:
        t_ns = time.time_ns()
        with self._cond:
            frames = self.parser.feed(data)
            for fr, t in zip(frames, self.stamp_frames(t_ns, frames), strict=True):
                self._push(self._reading(t, fr))
            self._t_prev_read = t_ns
            self._cond.notify_all()

    def _reading(self, t_ns: int, fr: TactileFrame) -> TactileReading:
        cal = self.calibration
        zero = np.zeros(NUM_NODES, dtype=np.float32)
        if cal is None:
            return TactileReading(t_ns, fr.board_id, fr.seq, fr.raw_counts, zero, False)
        if self.board_id_check and cal.glove_id != fr.board_id:
            self._extra.calibration_mismatch += 1
            if not self._mismatch_logged:
                self._mismatch_logged = True
                log.error(
                    "tactile board %d on %s: the calibration is for glove %d; forces are flagged "
                    "uncalibrated (zero). Load the calibration file of this glove or run "
                    "`glh calibrate tactile`.", fr.board_id, self.port_name, cal.glove_id,
                )
            return TactileReading(t_ns, fr.board_id, fr.seq, fr.raw_counts, zero, False)
        force = np.clip(cal.apply(fr.raw_counts), 0.0, FORCE_MAX_N).astype(np.float32)
        return TactileReading(t_ns, fr.board_id, fr.seq, fr.raw_counts, force, True)

    def _push(self, r: TactileReading) -> None:
        if len(self._pending) == self._pending.maxlen:
            self._extra.readings_dropped += 1
        self._pending.append(r)
        self._latest = r


# ---- pad health ----------------------------------------------------------------------

@dataclass
class PadHealth:
    """Which pads can be trusted: not shorted (at the rail), not stuck, not disabled.

    A pad is invalid while its raw value has been >= rail_counts for >= rail_s, or exactly
    the same non-zero value for >= stuck_s (a live FSR channel jitters by a few counts;
    an exact repeat means a frozen ADC channel or a broken trace), or when the calibration
    disables it. A pad becomes valid again as soon as its value moves off the rail / changes.
    """

    calibration: Calibration | None = None
    rail_counts: int = RAIL_COUNTS
    rail_s: float = 0.5
    stuck_s: float = 2.0
    _rail_since: np.ndarray = field(init=False, repr=False)
    _same_since: np.ndarray = field(init=False, repr=False)
    _last: np.ndarray = field(init=False, repr=False)
    _t_ns: int | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._rail_since = np.full(NUM_NODES, -1, dtype=np.int64)  # -1 = not at the rail
        self._same_since = np.full(NUM_NODES, -1, dtype=np.int64)
        self._last = np.full(NUM_NODES, -1, dtype=np.int64)
        self._t_ns = None

    def update(self, t_ns: int, raw_counts: np.ndarray) -> None:
        raw = np.asarray(raw_counts).astype(np.int64)
        if raw.shape != (NUM_NODES,):
            raise ValueError(f"raw_counts: expected shape ({NUM_NODES},), got {raw.shape}")
        rail = raw >= self.rail_counts
        self._rail_since = np.where(rail, np.where(self._rail_since < 0, t_ns, self._rail_since), -1)
        same = (raw == self._last) & (raw != 0)
        self._same_since = np.where(same, self._same_since, np.where(raw != 0, t_ns, -1))
        self._last = raw
        self._t_ns = t_ns

    def _durations(self, since: np.ndarray) -> np.ndarray:
        if self._t_ns is None:
            return np.zeros(NUM_NODES)
        return np.where(since >= 0, (self._t_ns - since) / 1e9, 0.0)

    def reasons(self) -> list[str]:
        """Per pad: 'ok', 'disabled', 'rail' or 'stuck'."""
        rail = self._durations(self._rail_since) >= self.rail_s
        stuck = (self._durations(self._same_since) >= self.stuck_s) & (self._same_since >= 0)
        enabled = self.calibration.enabled_mask() if self.calibration is not None else np.ones(NUM_NODES, bool)
        out = []
        for i in range(NUM_NODES):
            if not enabled[i]:
                out.append("disabled")
            elif rail[i] and self._rail_since[i] >= 0:
                out.append("rail")
            elif stuck[i]:
                out.append("stuck")
            else:
                out.append("ok")
        return out

    def valid_mask(self) -> np.ndarray:
        """(25,) bool, True = pad usable."""
        return np.array([r == "ok" for r in self.reasons()], dtype=bool)
