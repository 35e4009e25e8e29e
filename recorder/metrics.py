"""Grasp metrics of paper §V-B, computed from recordings: real glove sessions and the bench alike.

    python -c "from recorder.metrics import attempts_from_recording, summarize; print(summarize(attempts_from_recording('bench/recordings/tk-stgn.mcap')))"

An *attempt* is one recorded episode (start/stop events): its glove forces
h (T, 25) N at the capture times, its labels (object, success, approach…)
and, where commands were recorded, the per-command processing times.

    SR        successful attempts / attempts, over all objects (%)
    FEM-AT    F_AT_aver = Σ_o Σ_i mean_j h_t,oij ;  F_AT_std = Σ_o Σ_i std_j h_t,oij   (population std, /S)
              h_t = the terminal force (last sample of the attempt), j over the S selected successful attempts
    FEM-KE    per object the 5 key pads (highest mean force over its selected attempts and times);
              F_KE = mean over the 5 key ranks of the mean over (objects, attempts, times) of that pad's force
    FEM-MAE   the maximum force over all selected attempts, pads and times
    S-Time    per attempt: the first time (from the episode start) after which more than 80 % of the forces
              stay within ±5 % of their variation range around their end value; averaged over the attempts
    P-Time    perception in -> command out: Command.t_command_ns - t_capture_ns of the sample it descends
              from, averaged over all commands (ms); absent without commands (human operation)

Force metrics use S successful attempts per object (paper: 5, chosen at
random; here the first S in recording order unless a seed is given); an
object with fewer than S successes contributes what it has (the count is
reported as `n_selected`).
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

STEADY_TOLERANCE = 0.05  # ±5 % of the variation range
STEADY_FRACTION = 0.8  # more than 80 % of the forces
MIN_RANGE_N = 0.05  # an untouched pad (no variation) is steady: tolerance floor 5 % of 0.05 N
KEY_PADS = 5
SELECTED = 5


@dataclass
class Attempt:
    """One grasp attempt as the metrics see it."""

    object: str
    success: bool
    t_s: np.ndarray  # (T,) seconds from the episode start
    force_n: np.ndarray  # (T, N) pad forces (invalid pads as recorded: 0)
    p_time_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,) per command
    labels: dict[str, str] = field(default_factory=dict)

    @property
    def terminal_n(self) -> np.ndarray:
        return self.force_n[-1]


# ---- single-attempt rules ----------------------------------------------------------------

def steady_mask(force: np.ndarray, tolerance: float = STEADY_TOLERANCE, min_range_n: float = MIN_RANGE_N) -> np.ndarray:
    """(T, N) -> (T, N) bool: force i stays within ±tolerance·range(i) of its end value from n on."""
    f = np.asarray(force, np.float64)
    end = f[-1]
    span = f.max(axis=0) - f.min(axis=0)
    tol = np.maximum(tolerance * span, tolerance * min_range_n)
    outside = np.abs(f - end) > tol
    later = np.flip(np.maximum.accumulate(np.flip(outside, 0), axis=0), 0)
    return ~later


def s_time_s(force: np.ndarray, t_s: np.ndarray | None = None, rate_hz: float = 15.0,
             fraction: float = STEADY_FRACTION) -> float:
    """S-Time of one attempt (s): the first time more than `fraction` of the forces are steady for good."""
    f = np.asarray(force, np.float64)
    t = np.arange(len(f)) / rate_hz if t_s is None else np.asarray(t_s, np.float64)
    steady = steady_mask(f).mean(axis=1) > fraction
    # steady "for good": from that sample on the grasp never leaves the steady state
    for_good = np.flip(np.minimum.accumulate(np.flip(steady)))
    return float(t[np.argmax(for_good)]) if for_good.any() else float(t[-1])


# ---- aggregates ----------------------------------------------------------------------------

def success_rate(attempts: Sequence[Attempt]) -> float:
    return 100.0 * sum(a.success for a in attempts) / len(attempts) if attempts else float("nan")


def per_object(attempts: Iterable[Attempt]) -> dict[str, list[Attempt]]:
    out: dict[str, list[Attempt]] = {}
    for a in attempts:
        out.setdefault(a.object, []).append(a)
    return out


def select_successful(attempts: Sequence[Attempt], s: int = SELECTED,
                      seed: int | None = None) -> dict[str, list[Attempt]]:
    """Per object up to `s` successful attempts: the first ones, or a seeded random choice."""
    out = {}
    for obj, rs in per_object(attempts).items():
        ok = [a for a in rs if a.success]
        if seed is not None and len(ok) > s:
            idx = np.sort(np.random.default_rng(seed).choice(len(ok), s, replace=False))
            ok = [ok[i] for i in idx]
        if ok:
            out[obj] = ok[:s]
    return out


def fem_at(selected: dict[str, list[Attempt]]) -> tuple[float, float]:
    """(F_AT_aver, F_AT_std) in N: Σ over objects and pads of the mean / std over attempts of terminal force."""
    aver = std = 0.0
    for rs in selected.values():
        term = np.stack([a.terminal_n for a in rs]).astype(np.float64)  # (S, N)
        aver += float(term.mean(axis=0).sum())
        std += float(term.std(axis=0).sum())  # population std (÷S), as the paper's formula
    return aver, std


def key_pads(rs: Sequence[Attempt], k: int = KEY_PADS) -> np.ndarray:
    """(k,) the pads with the highest mean force over the attempts and their times (ties: lower index)."""
    mean = np.mean([a.force_n.mean(axis=0) for a in rs], axis=0)
    return np.argsort(-mean, kind="stable")[:k]


def fem_ke(selected: dict[str, list[Attempt]], k: int = KEY_PADS) -> float:
    """F_KE (N): mean of the k key forces of each object over (objects, attempts, times)."""
    per_rank = []
    for rs in selected.values():
        pads = key_pads(rs, k)
        per_rank.append(np.mean([a.force_n[:, pads].mean(axis=0) for a in rs], axis=0))  # (k,) over S and T
    return float(np.mean(per_rank)) if per_rank else float("nan")


def fem_mae(selected: dict[str, list[Attempt]]) -> float:
    vals = [float(a.force_n.max()) for rs in selected.values() for a in rs]
    return max(vals) if vals else float("nan")


def mean_s_time(selected: dict[str, list[Attempt]]) -> float:
    vals = [s_time_s(a.force_n, a.t_s) for rs in selected.values() for a in rs]
    return float(np.mean(vals)) if vals else float("nan")


def mean_p_time(attempts: Sequence[Attempt]) -> float:
    vals = np.concatenate([a.p_time_ms for a in attempts] or [np.zeros(0)])
    return float(vals.mean()) if vals.size else float("nan")


def summarize(attempts: Sequence[Attempt], s: int = SELECTED, seed: int | None = None) -> dict[str, float]:
    """The paper's columns for one approach: sr_pct, fem_at_mean_n, fem_at_std_n, fem_ke_n, fem_mae_n,
    s_time_s, p_time_ms, attempts, successes, n_selected."""
    sel = select_successful(attempts, s, seed)
    aver, std = fem_at(sel)
    return {"sr_pct": success_rate(attempts), "fem_at_mean_n": aver, "fem_at_std_n": std, "fem_ke_n": fem_ke(sel),
            "fem_mae_n": fem_mae(sel), "s_time_s": mean_s_time(sel), "p_time_ms": mean_p_time(attempts),
            "attempts": float(len(attempts)), "successes": float(sum(a.success for a in attempts)),
            "n_selected": float(sum(len(v) for v in sel.values()))}


def per_object_sr(attempts: Sequence[Attempt]) -> dict[str, tuple[int, int]]:
    """object -> (successes, attempts)."""
    return {o: (sum(a.success for a in rs), len(rs)) for o, rs in per_object(attempts).items()}


# ---- from recordings ------------------------------------------------------------------------

def _truthy(v: str | None) -> bool:
    return str(v).lower() in ("true", "1", "yes", "held", "success")


def attempts_from_recording(paths: str | Path | Sequence[str | Path], where: dict[str, str] | None = None,
                            rigs: Iterable[str] | None = None) -> list[Attempt]:
    """Every episode of the recordings as an Attempt (labels `object`, `success` from its events);
    `where`: keep only episodes whose labels match (e.g. {"approach": "tk-stgn"}); `rigs`: only these rigs."""
    from protocol.messages import Command
    from recorder.read import Recording

    rec = Recording(paths)
    keep = set(rigs) if rigs is not None else None
    out = []
    for info in rec.episodes():
        if keep is not None and info.rig not in keep:
            continue
        labels = dict(info.labels)
        if where and any(labels.get(k) != v for k, v in where.items()):
            continue
        a = rec.load_episode(info.index)
        if a.glove.shape[0] == 0:  # an attempt that produced no samples (e.g. the physics blew up): a failure
            out.append(Attempt(labels.get("object", "?"), False, np.zeros(1), np.zeros((1, a.glove.shape[1])),
                               labels=labels))
            continue
        force = np.where(a.pad_valid, a.glove[..., 3], 0.0).astype(np.float64)
        t_s = (a.t_capture_ns - info.t_start_ns) / 1e9
        t_end = info.t_end_ns if info.t_end_ns is not None else np.iinfo(np.int64).max
        pt = [(m.t_command_ns - m.t_capture_ns) / 1e6
              for _k, _l, m in rec.messages(f"glh/{info.rig}/command",
                                            info.log_start_ns, info.log_end_ns)
              if isinstance(m, Command) and not m.safe and info.t_start_ns <= m.t_capture_ns < t_end]
        out.append(Attempt(labels.get("object", "?"), _truthy(labels.get("success")), t_s, force,
                           np.asarray(pt, np.float64), labels))
    return out
