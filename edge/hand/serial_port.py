"""Open a serial port by device path, pyserial URL, or the shipped simulated devices.

    python -c "from edge.hand.serial_port import open_serial; p = open_serial('sim://inspire'); print(p)"

`sim://inspire` and `sim://ti5` open an in-process simulated hand that answers
like the device (edge/hand/inspire_sim.py, edge/hand/ti5_sim.py); anything
else goes to `serial.serial_for_url` (`/dev/ttyUSB0`, `loop://`, `rfc2217://…`).
"""

from __future__ import annotations

import importlib
from typing import Any

from protocol.errors import DriverError

#: sim URL -> "module:Class" of a pyserial-like port
SIM_PORTS: dict[str, str] = {
    "sim://inspire": "edge.hand.inspire_sim:SimInspirePort",
    "sim://ti5": "edge.hand.ti5_sim:SimTi5Port",
}


def open_serial(url: str, baudrate: int = 115200, timeout_s: float = 0.05) -> Any:
    """A pyserial-like object with read/write/reset_input_buffer/close; DriverError names the port."""
    if url.startswith("sim://"):
        if url not in SIM_PORTS:
            raise DriverError(f"unknown simulated port {url!r}; known: {', '.join(SIM_PORTS)}")
        module, _, cls = SIM_PORTS[url].partition(":")
        return getattr(importlib.import_module(module), cls)(timeout=timeout_s)
    try:
        import serial
    except ImportError as e:  # pragma: no cover - pyserial is a dependency
        raise DriverError(f"pyserial is not installed ({e})") from None
    try:
        return serial.serial_for_url(url, baudrate=baudrate, bytesize=8, parity="N", stopbits=1, timeout=timeout_s)
    except (serial.SerialException, ValueError) as e:
        raise DriverError(f"cannot open serial port {url!r}: {e}") from None
