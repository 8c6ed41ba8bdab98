"""Live condition monitoring of one bearing: the logic of the monitor node (``twin-monitor``), without Zenoh.

:class:`Monitor` takes the decoded blocks of the three streams of one bearing that a plant has (state,
roller_loads, ring_forces: the sensors and the twin's estimates, never the simulator's truth), pairs them by
``seq`` (per stream restart, with a bounded number of blocks waiting for their partners, like the recorder),
keeps a sliding window of the paired samples and, every ``period_s`` of stream time, evaluates it:

* indicators from the twin's roller loads (:mod:`twin.monitor.indicators`): largest Hertz contact
  pressure, smallest static safety factor s0, mean radial load, load zone, mean speed, the
  characteristic frequencies, the rating life at the mean load, and the life consumed since the
  stream started (Palmgren-Miner over every paired sample, not only the window's);
* defect findings from the residual of :func:`twin.monitor.residual.outer_residual`: the measured
  outer-ring net force (the state block's accelerometer, m a) - the twin's estimate (ring_forces
  ``or_force``), plus the contact force the estimate's offset from the probes stands for, with
  :func:`twin.monitor.diagnosis.diagnose` in ``auto`` mode: the envelope spectrum where the stream is
  fast enough for its band, else the raw spectrum with the lines folded (a 1 kHz stream);
* edge-triggered alerts: s0 falling below its limit (and back), a finding appearing (and clearing).

The health and alert documents it returns are the wire's :data:`twin.service.wire.HEALTH_SCHEMA` and
:data:`twin.service.wire.ALERT_SCHEMA` (the node encodes and publishes them).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.monitor import indicators as ind
from twin.monitor.diagnosis import (
    SIGNATURES,
    Diagnosis,
    DiagnosisSettings,
    analysis_mode,
    diagnose,
    folded_frequency,
    min_duration,
)
from twin.monitor.residual import outer_residual
from twin.service import defaults, wire
from twin.service.stream import SeqTracker

#: the streams the monitor pairs by seq: the measured state and the twin's estimates (a plant has no truth stream)
STREAMS = ("state", "roller_loads", "ring_forces")
#: blocks kept waiting for their partners before they are counted unpaired and dropped
MAX_PENDING = 512
#: mean shaft speed (rpm) below which the bearing counts as standing still: no frequencies, no diagnosis
STANDSTILL_RPM = 1.0
#: a window whose shaft speed spreads by more than this fraction of its mean gets a note (lines smear)
STEADY_SPEED = 0.01
#: the envelope spectrum is published up to this multiple of the highest of BPFO and BPFI
ENVELOPE_TOP = 3.2
#: health documents mark these characteristic lines (name, label) at their first and second harmonic
MARKED = (("bpfo", "BPFO"), ("bpfi", "BPFI"), ("ftf", "FTF"))


@dataclass(frozen=True)
class MonitorSettings:
    """What the monitor evaluates and when (s of stream time, i.e. simulated seconds)."""

    #: the sliding window the indicators and the diagnosis look at
    window_s: float = defaults.MONITOR_WINDOW
    #: stream time between health documents (once a second at real-time speed)
    period_s: float = defaults.MONITOR_PERIOD
    #: an alert is raised when the window's smallest s0 falls below this
    s0_limit: float = defaults.S0_LIMIT
    #: the diagnosis waits until the window holds this much (or the whole window, when shorter)
    min_window_s: float = 1.0
    #: the most values of the published spectrum (peaks kept: the largest over each group of bins)
    spectrum_points: int = 1024
    diagnosis: DiagnosisSettings = field(default_factory=lambda: DiagnosisSettings(mode="auto"))

    def __post_init__(self) -> None:
        for name in ("window_s", "period_s", "min_window_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise TwinError(f"{name} must be finite and > 0 s, got {v!r}")
        if not (math.isfinite(self.s0_limit) and self.s0_limit >= 0):
            raise TwinError(f"s0 limit must be finite and >= 0, got {self.s0_limit!r}")
        if not 16 <= self.spectrum_points <= wire.MAX_SPECTRUM:
            raise TwinError(f"spectrum_points must be in [16, {wire.MAX_SPECTRUM}], got {self.spectrum_points}")
        analysis_mode(1.0, self.diagnosis)  # an unknown mode is refused here


@dataclass
class PairedBlock:
    """One block of samples whose three streams arrived: what the window keeps (SI units)."""

    epoch: str  # the stream id
    seq: int
    t0: float
    dt: float
    shaft_speed: np.ndarray  # (n,) rad/s
    cage_angle: np.ndarray  # (n,) rad
    roller_angles: np.ndarray  # (n, Z) rad
    roller_loads: np.ndarray  # (n, Z) N, the twin's
    residual: np.ndarray  # (n, 2) N, measured - estimated outer-ring net force
    model: str | None
    #: per-sample indicators, computed once when the block enters the window (each health evaluation reads them
    #: over a window of several blocks, and windows overlap): largest contact pressure (Pa), radial load (N), load
    #: zone extent (rad), each (n,)
    p_max: np.ndarray | None = None
    radial_load: np.ndarray | None = None
    load_zone: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Samples in the block."""
        return len(self.shaft_speed)


class Monitor:
    """Pairs the three streams of one bearing, keeps the window, and evaluates health and alerts (see the module).

    :meth:`add` takes a validated :class:`twin.service.wire.Message` of one of :data:`STREAMS` and returns the
    documents due: ``[("health", doc), ("alerts", doc), ...]`` (without ``schema``, ``bearing_id`` set). A repeated
    or out-of-order ``seq`` raises :class:`twin.service.wire.WireError` (the node counts it); a new stream id is a
    stream restart (see :class:`twin.service.stream.SeqTracker`): the window, the life consumed and the alert states
    start again.
    """

    def __init__(self, cfg: BearingConfig, bearing_id: str, settings: MonitorSettings | None = None):
        self.cfg, self.bearing_id = cfg, wire.check_bearing_id(bearing_id)
        self.s = settings or MonitorSettings()
        self.trackers = {k: SeqTracker() for k in STREAMS}
        self._pending: dict[str, dict[tuple[str, int], wire.Message]] = {k: {} for k in STREAMS}
        self.paired = 0
        self.unpaired = 0
        self.window_resets = 0  # gaps in the paired stream that started the window afresh
        self.health_seq = 0
        self.alert_seq = 0
        self.last_health: dict[str, Any] | None = None
        self._window: deque[PairedBlock] = deque()
        self._epoch: str | None = None  # the stream id of the paired blocks in the window
        self._reset_stream()

    # -- pairing ---------------------------------------------------------------------
    def _reset_stream(self) -> None:
        self.life = 0.0
        self.stream_time = 0.0
        self._window.clear()
        self._window_n = 0  # samples in the window
        self._next_eval: float | None = None
        self._s0_low = False
        self._findings: set[str] = set()

    def add(self, msg: wire.Message) -> list[tuple[str, dict[str, Any]]]:
        """Take one validated block; returns the health and alert documents now due (see the class)."""
        if msg.kind not in STREAMS:
            raise TwinError(f"the monitor pairs {', '.join(STREAMS)}, not {msg.kind!r}")
        tracker = self.trackers[msg.kind]
        tracker.accept_message(msg)  # WireError for duplicates, reordering, jumps, bad t0; a new stream id resets it
        key = (msg.stream, msg.seq)
        pend = self._pending
        pend[msg.kind][key] = msg
        for d in pend.values():
            while len(d) > MAX_PENDING:  # a partner that never comes (e.g. no inference node): drop the oldest
                d.pop(next(iter(d)))
                self.unpaired += 1
        if not all(key in pend[k] for k in STREAMS):
            return []
        state, loads, rings = (pend[k].pop(key) for k in STREAMS)
        self.paired += 1
        block = PairedBlock(epoch=key[0], seq=msg.seq, t0=state.t0, dt=state.dt, shaft_speed=state["shaft_speed"],
                            cage_angle=state["cage_angle"], roller_angles=state["roller_angles"],
                            roller_loads=loads["roller_loads"], residual=outer_residual(
                                self.cfg, state["or_acc"], rings["or_force"], state["ir_pos"], state["or_pos"],
                                rings["ir_pos"], rings["or_pos"], state["roller_angles"]),
                            model=rings.model)
        return self._take(block)

    def _take(self, b: PairedBlock) -> list[tuple[str, dict[str, Any]]]:
        out: list[tuple[str, dict[str, Any]]] = []
        if b.epoch != self._epoch:  # the stream restarted: a new run
            if self._epoch is not None:
                out += self._clear_alerts(b.t0, "the stream restarted (a new stream id): a new run")
                self._reset_stream()
            self._epoch = b.epoch
        last = self._window[-1] if self._window else None
        if last is not None and (abs(b.t0 - (last.t0 + last.n * last.dt)) > 0.5 * b.dt or
                                 abs(b.dt - last.dt) > 1e-9 * b.dt):
            self._window.clear()  # missed blocks or another rate: a window must be uniformly sampled
            self._window_n = 0
            self.window_resets += 1
        self._window.append(b)
        self._window_n += b.n
        need = max(1, round(self.s.window_s / b.dt))
        while self._window_n - self._window[0].n >= need:
            self._window_n -= self._window.popleft().n
        b.p_max = ind.max_contact_pressure(self.cfg, b.roller_loads)
        b.radial_load = ind.radial_load(self.cfg, b.roller_loads, b.roller_angles)
        b.load_zone = ind.load_zone(self.cfg, b.roller_loads, b.roller_angles)[0]
        self.life += ind.life_consumed(self.cfg, b.radial_load, b.shaft_speed, b.dt)
        self.stream_time += b.n * b.dt
        t_end = b.t0 + b.n * b.dt
        if self._next_eval is None:
            self._next_eval = self._window[0].t0 + self.s.period_s
        if t_end >= self._next_eval - 0.5 * b.dt:
            while self._next_eval <= t_end + 0.5 * b.dt:
                self._next_eval += self.s.period_s
            health = self.evaluate()
            out.append(("health", health))
            out += self._alerts(health)
        return out

    # -- evaluation ------------------------------------------------------------------
    def window_arrays(self) -> dict[str, np.ndarray]:
        """The window's samples, concatenated: shaft_speed, cage_angle, roller_angles, roller_loads, residual and the
        per-sample indicators p_max, radial_load, load_zone."""
        w = list(self._window)
        names = ("shaft_speed", "cage_angle", "roller_angles", "roller_loads", "residual", "p_max", "radial_load",
                 "load_zone")
        return {k: np.concatenate([getattr(b, k) for b in w]) for k in names}

    def evaluate(self) -> dict[str, Any]:
        """The health document of the current window (the window must hold at least one block)."""
        cfg, s = self.cfg, self.s
        first, last = self._window[0], self._window[-1]
        a = self.window_arrays()
        dt = last.dt
        n = len(a["shaft_speed"])
        fs = 1.0 / dt
        p_max = a["p_max"]
        s0 = float(np.min(ind.static_safety_factor(p_max)))
        load, zone = a["radial_load"], a["load_zone"]
        mean_load = float(np.mean(load))
        mean_w = float(np.mean(a["shaft_speed"]))
        mean_hz = mean_w / (2 * math.pi)
        notes: list[str] = []
        frequencies = None
        diagnosis: Diagnosis | None = None
        detector = "none"
        if mean_hz * 60 < STANDSTILL_RPM:
            notes.append("the shaft stands still: no characteristic frequencies, no defect diagnosis")
        else:
            frequencies = ind.characteristic_frequencies(cfg, mean_hz).as_dict()
            spread = float(np.ptp(a["shaft_speed"])) / mean_w
            if spread > STEADY_SPEED:
                notes.append(f"the shaft speed varies by {100 * spread:.1f} % over the window: its lines smear")
            need = max(min(s.min_window_s, s.window_s), min_duration(cfg, mean_hz, s.diagnosis))
            if n * dt < need - 0.5 * dt:
                notes.append(f"the window holds {n * dt:.3g} s; the diagnosis needs {need:.3g} s")
            else:
                try:
                    diagnosis = diagnose(cfg, a["residual"], fs, mean_hz, mean_load, a["cage_angle"], s.diagnosis)
                    detector = diagnosis.mode
                except TwinError as exc:
                    notes.append(f"no diagnosis: {exc}")
        spectrum, df, lines = self._spectrum(diagnosis, fs, frequencies)
        findings = [] if diagnosis is None else [_finite_finding(g.as_dict()) for g in diagnosis.findings]
        doc = {
            "bearing_id": self.bearing_id, "seq": self.health_seq,
            "t0": first.t0, "t1": last.t0 + last.n * dt, "model": last.model, "samples": n, "sample_rate": fs,
            "mean_rpm": max(0.0, mean_hz * 60), "max_contact_pressure": float(np.max(p_max)),
            "min_s0": s0 if math.isfinite(s0) else None, "s0_limit": s.s0_limit, "radial_load": mean_load,
            "load_zone": float(np.nanmean(zone)) if np.any(np.isfinite(zone)) else None,
            "frequencies": frequencies, "load_rating": ind.dynamic_load_rating(cfg),
            "l10": _finite(float(ind.rating_life(cfg, mean_load))), "life_consumed": self.life,
            "stream_time": self.stream_time, "detector": detector,
            "snr": {} if diagnosis is None else {k: v for k, v in diagnosis.snr.items() if math.isfinite(v)},
            "amplitude": {} if diagnosis is None else dict(diagnosis.amplitude),
            "threshold": None if diagnosis is None else self._amplitude_threshold(detector, mean_load),
            "findings": findings, "spectrum_df": df, "spectrum": spectrum, "spectrum_lines": lines, "notes": notes,
        }
        self.health_seq += 1
        self.last_health = doc
        return doc

    def _spectrum(self, diagnosis: Diagnosis | None, fs: float, frequencies: dict[str, float] | None
                  ) -> tuple[list[float], float, list[dict[str, Any]]]:
        """The analysed spectrum as line amplitudes (N), peak-decimated to at most ``spectrum_points`` values from
        0 Hz, its step (Hz), and where the characteristic lines appear in it."""
        if diagnosis is None or diagnosis.envelope_freqs is None or frequencies is None:
            return [], 0.0, []
        f, p = diagnosis.envelope_freqs, diagnosis.envelope_spectrum
        raw = diagnosis.mode == "raw"
        top = fs / 2 if raw else min(fs / 2, ENVELOPE_TOP * max(frequencies["bpfo"], frequencies["bpfi"]))
        keep = f <= top
        amp = np.sqrt(2 * np.maximum(p[keep], 0.0))
        group = max(1, math.ceil(len(amp) / self.s.spectrum_points))
        pad = (-len(amp)) % group
        amp = np.concatenate([amp, np.zeros(pad)]).reshape(-1, group).max(axis=1)
        df = float(f[1] - f[0]) * group if len(f) > 1 else 0.0
        lines = []
        for name, label in MARKED:
            for m in (1, 2):
                at = m * frequencies[name]
                at = folded_frequency(at, fs) if raw else at
                if 0 < at <= top:
                    lines.append({"label": label if m == 1 else f"{m}x{label}", "frequency": float(at)})
        return [float(v) for v in amp], df, lines

    # -- alerts ----------------------------------------------------------------------
    def _alert(self, t: float, event: str, active: bool, reason: str, kind: str | None = None,
               value: float | None = None, limit: float | None = None) -> tuple[str, dict[str, Any]]:
        doc = {"bearing_id": self.bearing_id, "seq": self.alert_seq, "t": t, "event": event, "active": active,
               "kind": kind, "reason": reason, "value": value, "limit": limit}
        self.alert_seq += 1
        return "alerts", doc

    def _alerts(self, h: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
        """The edges of this evaluation: s0 crossing its limit, findings appearing or clearing."""
        out = []
        t, s0, limit = h["t1"], h["min_s0"], self.s.s0_limit
        low = s0 is not None and s0 < limit
        if low != self._s0_low:
            self._s0_low = low
            if low:
                out.append(self._alert(t, "s0_low", True, f"static safety factor s0 = {s0:.3g} fell below the limit "
                                       f"{limit:g} (largest contact pressure {h['max_contact_pressure'] / 1e6:.0f} "
                                       "MPa)", value=s0, limit=limit))
            else:
                out.append(self._alert(t, "s0_ok", False, f"static safety factor back at or above the limit {limit:g}"
                                       + (f" (s0 = {s0:.3g})" if s0 is not None else " (unloaded)"),
                                       value=s0, limit=limit))
        if h["detector"] == "none" and h["frequencies"] is not None:
            return out  # no analysis yet (window too short): findings neither appear nor clear
        now = {g["kind"]: g for g in h["findings"]}
        threshold = h["threshold"] if h["threshold"] is not None else 0.0
        for kind in sorted(set(now) - self._findings):
            g = now[kind]
            where = f" at {math.degrees(g['angle']):.1f} deg" if g["angle"] is not None else ""
            name = SIGNATURES[kind][0].upper()
            out.append(self._alert(t, "finding", True, f"{kind} defect{where}: a line at {g['frequency']:.2f} Hz "
                                   f"({name} {g['expected_frequency']:.2f} Hz) {g['snr']:.0f} dB over its background, "
                                   f"{h['amplitude'].get(kind, 0.0):.3g} N (threshold {threshold:.3g} N)",
                                   kind=kind, value=h["amplitude"].get(kind), limit=threshold))
        for kind in sorted(self._findings - set(now)):
            why = ("the shaft stands still" if h["frequencies"] is None else
                   f"its line is down to {h['amplitude'].get(kind, 0.0):.3g} N (threshold {threshold:.3g} N)")
            out.append(self._alert(t, "finding_cleared", False, f"{kind} finding cleared: {why}", kind=kind,
                                   value=h["amplitude"].get(kind), limit=threshold))
        self._findings = set(now)
        return out

    def _amplitude_threshold(self, detector: str, load: float) -> float:
        d = self.s.diagnosis
        return (d.raw_min_amplitude if detector == "raw" else d.min_amplitude) * load

    def _clear_alerts(self, t: float, reason: str) -> list[tuple[str, dict[str, Any]]]:
        out = []
        if self._s0_low:
            out.append(self._alert(t, "s0_ok", False, f"s0 alert cleared: {reason}"))
        for kind in sorted(self._findings):
            out.append(self._alert(t, "finding_cleared", False, f"{kind} finding cleared: {reason}", kind=kind))
        return out

    # -- bookkeeping -----------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters and the last evaluation in brief: pairing, window, life, s0, findings, documents made."""
        h = self.last_health or {}
        return {"paired": self.paired, "unpaired": self.unpaired,
                "pending": {k: len(v) for k, v in self._pending.items()},
                "missed_blocks": {k: t.missed for k, t in self.trackers.items()},
                "restarts": self.trackers["state"].restarts, "window_resets": self.window_resets,
                "window_s": self._window_n * self._window[-1].dt if self._window else 0.0, "health": self.health_seq,
                "alerts": self.alert_seq, "life_consumed": self.life, "stream_time": self.stream_time,
                "min_s0": h.get("min_s0"), "max_contact_pressure": h.get("max_contact_pressure"),
                "detector": h.get("detector"), "findings": [g["kind"] for g in h.get("findings", [])],
                "active": sorted(self._findings) + (["s0_low"] if self._s0_low else [])}


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None  # JSON has no infinity


def _finite_finding(g: dict[str, Any]) -> dict[str, Any]:
    """A finding with a NaN angle (no pulse found) as null: the wire carries finite numbers only."""
    if g.get("angle") is not None and not math.isfinite(g["angle"]):
        g["angle"] = None
    return g
