"""Per-glove tactile calibration: raw ADC counts -> normal force (N), one TOML file per glove.

    python -c "from edge.glove.calibration import Calibration; import numpy as np; print(Calibration.nominal(1).apply(np.full(25, 32768)))"

Physics. Each pad is a printed FSR read through a transimpedance stage, so the
ADC count is proportional to the pad's conductance G = 1/R:

    G = counts / full_scale_counts            (dimensionless, 0..1; full scale 65535)

FSR conductance is close to linear in force (edge/glove/TACTILE.md),
so per pad, with x = G - G0 (G0 = the no-load conductance, from the baseline
averaged over ~10 frames):

    linear:  F = a*x + b                coefficients = [a, b]
    poly2:   F = c2*x**2 + c1*x + c0    coefficients = [c2, c1, c0]

(coefficients are highest power first, like numpy.polyval). Negative forces
clip to 0 and forces above protocol.messages.FORCE_MAX_N clip to it; disabled
pads always read 0 N (and PadHealth marks them invalid).

`Calibration.nominal(glove_id)` is the documented default for a board that was
never calibrated: linear, baseline 0, a = 20 N, b = 0, i.e. 20 N at full scale.

File format (TOML, read with tomllib, written by `save`):

    glove_id = 4660                      # the board_id the tactile board sends
    created = "2025-01-01T12:00:00+00:00"
    model = "linear"                     # or "poly2"
    full_scale_counts = 65535
    notes = ""

    [[pads]]                             # exactly 25, in protocol.topology.NODE_NAMES order
    name = "Thumb3"                      # optional; when present it must match the order
    baseline_counts = 1310.2
    coefficients = [50.0, 0.0]
    enabled = true
    r2 = 0.9996                          # optional, goodness of fit

`load` validates every field and raises ConfigError naming the file and the
field, e.g. "calib.toml: pads[7].coefficients: expected 2 numbers for model 'linear'".
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import contextlib
import logging
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, UTC
from pathlib import Path
from typing import Any

import numpy as np

from protocol.config import read_toml
from protocol.errors import ConfigError
from protocol.messages import FORCE_MAX_N
from protocol.topology import NODE_NAMES, NUM_NODES

log = logging.getLogger(__name__)

FULL_SCALE_COUNTS = 65535
MODELS: tuple[str, ...] = ("linear", "poly2")
#: number of coefficients per model
N_COEFFICIENTS: dict[str, int] = {"linear": 2, "poly2": 3}
NOMINAL_FORCE_AT_FULL_SCALE_N = 20.0
#: a pad whose conductance moves less than this over all weights "does not respond" (~6.5 counts)
MIN_RESPONSE_G = 1e-4


@dataclass(frozen=True)
class PadCalibration:
    """Calibration of one pad: no-load baseline, model coefficients (highest power first)."""

    baseline_counts: float
    coefficients: tuple[float, ...]
    enabled: bool = True
    r2: float | None = None


@dataclass
class Calibration:
    """One glove's tactile calibration; `pads` is in protocol.topology.NODE_NAMES order.

    Treat it as immutable: `apply` uses arrays built from `pads` at construction.
    """

    glove_id: int
    created: str
    model: str
    pads: list[PadCalibration]
    full_scale_counts: float = FULL_SCALE_COUNTS
    notes: str = ""
    _c: np.ndarray = field(init=False, repr=False, compare=False)  # (25, 3) c2 c1 c0
    _g0: np.ndarray = field(init=False, repr=False, compare=False)
    _enabled: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = f"calibration of glove {self.glove_id}"
        _check_calibration(self, where)
        self._refresh()

    def _refresh(self) -> None:
        c = np.zeros((NUM_NODES, 3), dtype=np.float64)
        for i, p in enumerate(self.pads):
            c[i, 3 - len(p.coefficients):] = p.coefficients
        self._c = c
        self._g0 = np.array([p.baseline_counts for p in self.pads], dtype=np.float64) / self.full_scale_counts
        self._enabled = np.array([p.enabled for p in self.pads], dtype=bool)

    # ---- use ---------------------------------------------------------------------------

    def conductance(self, raw_counts: np.ndarray) -> np.ndarray:
        """(25,) normalised conductance G = counts / full_scale (transimpedance readout)."""
        return np.asarray(raw_counts, dtype=np.float64) / self.full_scale_counts

    def apply(self, raw_counts: np.ndarray) -> np.ndarray:
        """(25,) raw counts -> (25,) float32 force in N, clipped to [0, FORCE_MAX_N]; disabled pads 0."""
        raw = np.asarray(raw_counts, dtype=np.float64)
        if raw.shape != (NUM_NODES,):
            raise ValueError(f"raw_counts: expected shape ({NUM_NODES},), got {raw.shape}")
        x = raw / self.full_scale_counts - self._g0
        c = self._c
        f = (c[:, 0] * x + c[:, 1]) * x + c[:, 2]
        f = np.where(self._enabled & np.isfinite(f), f, 0.0)
        return np.clip(f, 0.0, FORCE_MAX_N).astype(np.float32)

    def enabled_mask(self) -> np.ndarray:
        """(25,) bool: pads that have a usable calibration."""
        return self._enabled.copy()

    @classmethod
    def nominal(cls, glove_id: int) -> Calibration:
        """The default for a board never calibrated: linear, 20 N at full scale, baseline 0."""
        pads = [PadCalibration(0.0, (NOMINAL_FORCE_AT_FULL_SCALE_N, 0.0)) for _ in range(NUM_NODES)]
        return cls(glove_id, _now_iso(), "linear", pads, notes="nominal default (not measured): 20 N at full scale")

    # ---- files -------------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calibration:
        return load(path)

    def save(self, path: str | os.PathLike[str]) -> None:
        save(self, path)

    def to_toml(self) -> str:
        """The file text `save` writes."""
        lines = [
            "# glh tactile calibration (edge/glove/calibration.py documents the format)",
            f"glove_id = {int(self.glove_id)}",
            f"created = {_toml_str(self.created)}",
            f"model = {_toml_str(self.model)}",
            f"full_scale_counts = {_toml_num(self.full_scale_counts)}",
            f"notes = {_toml_str(self.notes)}",
        ]
        for name, p in zip(NODE_NAMES, self.pads, strict=True):
            lines += [
                "",
                "[[pads]]",
                f"name = {_toml_str(name)}",
                f"baseline_counts = {_toml_num(p.baseline_counts)}",
                "coefficients = [" + ", ".join(_toml_num(c) for c in p.coefficients) + "]",
                f"enabled = {'true' if p.enabled else 'false'}",
            ]
            if p.r2 is not None:
                lines.append(f"r2 = {_toml_num(p.r2)}")
        return "\n".join(lines) + "\n"


# ---- load / save ---------------------------------------------------------------------

_TOP_KEYS = {"glove_id", "created", "model", "full_scale_counts", "notes", "pads"}
_PAD_KEYS = {"name", "baseline_counts", "coefficients", "enabled", "r2"}


def load(path: str | os.PathLike[str]) -> Calibration:
    """Read and validate a calibration file; ConfigError names the file and the field."""
    doc = read_toml(path, "calibration", " (run `glh calibrate tactile`)")
    return from_dict(doc, str(path))


def from_dict(doc: dict[str, Any], where: str = "<calibration>") -> Calibration:
    """Build a Calibration from parsed TOML, validating every field."""

    def err(fieldname: str, msg: str) -> ConfigError:
        return ConfigError(f"{where}: {fieldname}: {msg}")

    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise err(unknown[0], f"unknown key (expected {', '.join(sorted(_TOP_KEYS))})")
    for key in ("glove_id", "created", "model", "pads"):
        if key not in doc:
            raise err(key, "missing")
    glove_id = doc["glove_id"]
    if isinstance(glove_id, bool) or not isinstance(glove_id, int) or not 0 <= glove_id <= 0xFFFF:
        raise err("glove_id", f"expected an integer board id in [0, 65535], got {glove_id!r}")
    created = doc["created"]
    if isinstance(created, datetime):
        created = created.isoformat()
    if not isinstance(created, str):
        raise err("created", f"expected an ISO 8601 time string, got {created!r}")
    try:
        datetime.fromisoformat(created)
    except ValueError:
        raise err("created", f"not an ISO 8601 time: {created!r}") from None
    model = doc["model"]
    if model not in MODELS:
        raise err("model", f"unknown model {model!r} (expected one of {', '.join(MODELS)})")
    full_scale = doc.get("full_scale_counts", FULL_SCALE_COUNTS)
    if not _is_number(full_scale) or not math.isfinite(full_scale) or full_scale <= 0:
        raise err("full_scale_counts", f"expected a positive finite number, got {full_scale!r}")
    notes = doc.get("notes", "")
    if not isinstance(notes, str):
        raise err("notes", f"expected a string, got {notes!r}")
    pads_doc = doc["pads"]
    if not isinstance(pads_doc, list) or not all(isinstance(p, dict) for p in pads_doc):
        raise err("pads", f"expected an array of {NUM_NODES} [[pads]] tables")
    if len(pads_doc) != NUM_NODES:
        raise err("pads", f"expected {NUM_NODES} pads, got {len(pads_doc)}")
    pads = []
    ncoef = N_COEFFICIENTS[model]
    for i, p in enumerate(pads_doc):
        at = f"pads[{i}]"
        unknown = sorted(set(p) - _PAD_KEYS)
        if unknown:
            raise err(f"{at}.{unknown[0]}", f"unknown key (expected {', '.join(sorted(_PAD_KEYS))})")
        if "name" in p and p["name"] != NODE_NAMES[i]:
            raise err(f"{at}.name", f"expected {NODE_NAMES[i]!r} (pads are in NODE_NAMES order), got {p['name']!r}")
        for key in ("baseline_counts", "coefficients"):
            if key not in p:
                raise err(f"{at}.{key}", "missing")
        base = p["baseline_counts"]
        if not _is_number(base) or not math.isfinite(base) or not 0 <= base <= full_scale:
            raise err(f"{at}.baseline_counts", f"expected a finite number in [0, {full_scale}], got {base!r}")
        coef = p["coefficients"]
        if not isinstance(coef, list) or len(coef) != ncoef or not all(_is_number(c) for c in coef):
            raise err(f"{at}.coefficients", f"expected {ncoef} numbers for model {model!r}, got {coef!r}")
        if not all(math.isfinite(c) for c in coef):
            raise err(f"{at}.coefficients", f"contains NaN or inf: {coef!r}")
        enabled = p.get("enabled", True)
        if not isinstance(enabled, bool):
            raise err(f"{at}.enabled", f"expected true or false, got {enabled!r}")
        r2 = p.get("r2")
        if r2 is not None and (not _is_number(r2) or not math.isfinite(r2)):
            raise err(f"{at}.r2", f"expected a finite number, got {r2!r}")
        pads.append(PadCalibration(float(base), tuple(float(c) for c in coef), enabled,
                                   None if r2 is None else float(r2)))
    return Calibration(glove_id, created, model, pads, float(full_scale), notes)


def save(cal: Calibration, path: str | os.PathLike[str]) -> None:
    """Write `cal` as TOML atomically (temp file + rename: an interrupted save leaves no half file)."""
    _check_calibration(cal, str(path))
    text = cal.to_toml()
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent or ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a calibration file is not a secret
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _check_calibration(cal: Calibration, where: str) -> None:
    """The in-memory counterpart of `load`'s checks (ConfigError names the field)."""

    def err(fieldname: str, msg: str) -> ConfigError:
        return ConfigError(f"{where}: {fieldname}: {msg}")

    if cal.model not in MODELS:
        raise err("model", f"unknown model {cal.model!r} (expected one of {', '.join(MODELS)})")
    if not 0 <= int(cal.glove_id) <= 0xFFFF:
        raise err("glove_id", f"expected an integer board id in [0, 65535], got {cal.glove_id!r}")
    if not math.isfinite(cal.full_scale_counts) or cal.full_scale_counts <= 0:
        raise err("full_scale_counts", f"expected a positive finite number, got {cal.full_scale_counts!r}")
    if len(cal.pads) != NUM_NODES:
        raise err("pads", f"expected {NUM_NODES} pads, got {len(cal.pads)}")
    ncoef = N_COEFFICIENTS[cal.model]
    for i, p in enumerate(cal.pads):
        if len(p.coefficients) != ncoef:
            raise err(f"pads[{i}].coefficients", f"expected {ncoef} numbers for model {cal.model!r}")
        if not all(math.isfinite(c) for c in p.coefficients) or not math.isfinite(p.baseline_counts):
            raise err(f"pads[{i}]", "contains NaN or inf")


# ---- fitting -------------------------------------------------------------------------

def fit(
    weights_n: Sequence[float],
    mean_counts: np.ndarray,
    baseline_counts: np.ndarray,
    model: str = "linear",
    *,
    glove_id: int = 0,
    full_scale_counts: float = FULL_SCALE_COUNTS,
    min_response_g: float = MIN_RESPONSE_G,
) -> Calibration:
    """Least-squares fit per pad of F against x = (counts - baseline) / full_scale.

    weights_n: the W applied forces (N). mean_counts: (W, 25) averaged counts of each pad
    under each weight; a pad whose column is not finite (NaN) was not measured and is
    disabled. baseline_counts: (25,) no-load counts, included as the point (x=0, F=0).
    A pad is disabled, with a logged warning, when its fit is degenerate: the conductance
    hardly moves (< min_response_g) or the fitted force does not rise with load.
    """
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r} (expected one of {', '.join(MODELS)})")
    w = np.asarray(weights_n, dtype=np.float64)
    counts = np.asarray(mean_counts, dtype=np.float64)
    base = np.asarray(baseline_counts, dtype=np.float64)
    if w.ndim != 1 or counts.shape != (len(w), NUM_NODES):
        raise ValueError(f"mean_counts: expected shape ({len(w)}, {NUM_NODES}), got {counts.shape}")
    if base.shape != (NUM_NODES,) or not np.isfinite(base).all():
        raise ValueError(f"baseline_counts: expected {NUM_NODES} finite numbers")
    if not np.isfinite(w).all() or (w <= 0).any():
        raise ValueError("weights_n: expected positive finite forces")
    ncoef = N_COEFFICIENTS[model]
    if len(np.unique(w)) + 1 < ncoef:
        raise ValueError(f"model {model!r} needs at least {ncoef - 1} distinct weights, got {len(np.unique(w))}")
    f_pts = np.concatenate([[0.0], w])
    pads: list[PadCalibration] = []
    for i, name in enumerate(NODE_NAMES):
        base_i = float(np.clip(base[i], 0.0, full_scale_counts))
        zero = (0.0,) * ncoef
        col = counts[:, i]
        if not np.isfinite(col).all():
            log.info("pad %s: not measured, disabled", name)
            pads.append(PadCalibration(base_i, zero, False, None))
            continue
        x = np.concatenate([[0.0], (col - base[i]) / full_scale_counts])
        design = np.vander(x, ncoef)  # columns x^(n-1) .. x^0, highest power first
        coef, *_ = np.linalg.lstsq(design, f_pts, rcond=None)
        pred = design @ coef
        ss_tot = float(((f_pts - f_pts.mean()) ** 2).sum())
        r2 = 1.0 - float(((f_pts - pred) ** 2).sum()) / ss_tot if ss_tot > 0 else 0.0
        span = float(x.max() - x.min())
        xmax = float(x[np.argmax(f_pts)])
        rises = float(np.polyval(coef, xmax)) > float(np.polyval(coef, 0.0)) and xmax > 0
        if span < min_response_g or not rises or not np.isfinite(coef).all():
            why = "no response to load" if span < min_response_g else "force does not rise with conductance"
            log.warning("pad %s: degenerate fit (%s, conductance span %.2g), disabled", name, why, span)
            pads.append(PadCalibration(base_i, zero, False, None))
            continue
        pads.append(PadCalibration(base_i, tuple(float(c) for c in coef), True, round(r2, 6)))
    return Calibration(glove_id, _now_iso(), model, pads, float(full_scale_counts))


# ---- helpers -------------------------------------------------------------------------

def _now_iso() -> str:
    return datetime.now(UTC).replace(microsecond=0).isoformat()


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _toml_num(v: float) -> str:
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"cannot write {v} to TOML")
    return repr(v)


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)
