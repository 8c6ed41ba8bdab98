"""Rerun recording of the live twin: truth versus GNN per roller, ring forces and their residual, the
error, the external load, ring displacements, cage rotation and a 2D drawing of the turning bearing.

Everything is logged on the ``sim_time`` timeline (simulated seconds, as a duration) with batched
``send_columns`` calls, never one log call per value: each series collects its blocks and goes out as
one column batch per entity every ``flush_s`` seconds of stream time (and on :meth:`Recorder.close`);
the drawing takes one ``log`` per entity and drawn block (the block's last sample).

Rates (see :meth:`Recorder.__init__`, ``twin-viz --series-rate / --draw-rate``): the per-roller loads,
ring forces, state and error series can be decimated to at most ``series_rate`` samples per stream
second (every k-th sample, counted from the start of the stream), and the drawing to at most
``draw_rate`` frames per stream second; the ring-force residuals (what a diagnosis reads) and the
monitor's health documents always keep every sample. Truth and predictions are paired by ``seq``
(and by stream restart) to log the percent error and the ring-force residual; gaps, duplicates and
blocks that never found their partner are counted, so nothing goes missing silently.

Series colours: truth is a thin blue line over the GNN's wide translucent orange band, so the two stay
apart where they coincide; every roller has its own colour in the all-rollers panel.

The drawing (entities under ``bearing/drawing``, millimetres) is in the bearing's own frame, x right
and y UP, roller 0 at the bottom: Rerun's 2D view draws y downwards and ignores ViewCoordinates
(rerun-io/rerun#1387), so one static ``Transform3D(scale=(1, -1, 1))`` on ``bearing/drawing`` mirrors
it into the view (origin ``bearing``); screen y = -y. Rollers sit at their current angle (the state
block's last per-sample ``roller_angles`` when the stream carries them, else the fixed angles),
coloured by the GNN load on a FIXED scale, 0 to :func:`load_range` (plasma colour map, with a static
colour bar in the drawing); the load zone (rollers above LOADED_FRACTION of the largest GNN load) is a
shaded band behind them; every roller's index, and further out the load in kN of the loaded ones, is
written radially outside the outer ring; an arrow from the centre shows the external load on the outer ring.

Condition monitoring (the monitor node's ``health`` and ``alerts`` documents, :meth:`Recorder.add_document`):
the largest contact pressure against the 4000 MPa of ISO 76, the smallest s0 against the alert limit, and
the spectrum the detector searched in the last window (``spectrum/plot``, a 2D plot of line amplitude in
dB re 1 N over frequency, mirrored like the drawing) with the characteristic lines marked and labelled
and the detection threshold; alerts, and each change of the findings, are ``TextLog`` entries on
``health/log``. Everything at the health window's end on ``sim_time``.
"""

from __future__ import annotations

import colorsys
import logging
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from twin.config import BearingConfig
from twin.physics.contact import LOADED_FRACTION, contact_load
from twin.physics.paper import DEFAULT_LOAD
from twin.service import defaults, wire
from twin.service.segments import segment_path
from twin.service.stream import REJECT_LOG_EVERY, REJECT_LOG_FIRST, Rejects, SeqRanges, SeqTracker

log = logging.getLogger("twin.viz")
TIMELINE = "sim_time"
#: blocks kept waiting for their partner before they are counted unpaired (20 s of the default 10 kHz stream in blocks
#: of 100, so an inference node that falls that far behind on a busy machine still gets its blocks paired)
MAX_PENDING = 2048
#: default s of stream time a series collects before it is sent as one column batch
FLUSH_S = defaults.RECORD_FLUSH
#: the column batches end at FLUSH_PHASE of a flush period past its whole multiples of stream time (half a second at
#: the defaults), away from the monitor's health evaluation at whole seconds: the two nodes' once-a-second work
#: would otherwise land on the same blocks (a 120 s bench_live run found 85 of its 120 slowest blocks in the first
#: 20 of each second)
FLUSH_PHASE = 0.5
#: truth: a thin blue line, drawn over the GNN's wide translucent orange band (Rerun draws ``pred`` before
#: ``truth``), so both stay visible where they coincide; mid-tone colours read on dark and light themes (RGBA)
TRUTH_COLOR = (30, 90, 220, 255)
TRUTH_COLOR_2 = (0, 160, 190, 255)  # the y component of a truth vector
PRED_COLOR = (255, 140, 0, 150)
PRED_COLOR_2 = (230, 50, 70, 150)
TRUTH_WIDTH, PRED_WIDTH = 1.5, 6.0
#: text of the drawing's labels (a label's text takes its instance's colour): mid grey reads on both themes
LABEL_COLOR = (128, 128, 128)
#: the load zone's band behind the rollers: teal, apart from every colour of the load scale
LOAD_ZONE_COLOR = (90, 175, 165)
#: the drawing: mirror y so that up is up in Rerun's y-down 2D view
DRAWING = "bearing/drawing"
FLIP_Y = (1.0, -1.0, 1.0)
#: matplotlib's "plasma" at 0, 1/8, ..., 1 (perceptually uniform; interpolated linearly in between)
#: the spectrum plot (entities under ``spectrum/plot``): SPECTRUM_W plot units wide for 0..f_top, SPECTRUM_H high
#: for DB_RANGE (dB re 1 N: 1 mN to 1 kN, fixed so windows compare)
SPECTRUM = "spectrum/plot"
SPECTRUM_W, SPECTRUM_H = 100.0, 50.0
DB_RANGE = (-60.0, 60.0)
#: marker colours of the characteristic lines (the first word of a spectrum_lines label)
LINE_COLORS = {"BPFO": (220, 40, 40), "BPFI": (40, 170, 70), "FTF": (150, 50, 200)}
THRESHOLD_COLOR = (230, 140, 0)
SPECTRUM_COLOR = (30, 90, 220)
PLASMA = np.array([(13, 8, 135), (76, 2, 161), (126, 3, 168), (170, 35, 149), (204, 71, 120), (230, 108, 92),
                   (248, 149, 64), (253, 197, 39), (240, 249, 33)], dtype=np.float64)


def roller_entity(j: int) -> str:
    """The entity path of roller ``j``, ``rollers/rJJ``."""
    return f"rollers/r{j:02d}"


def _nice_ceil(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k that is >= x (x > 0)."""
    e = 10.0 ** math.floor(math.log10(x))
    return next(m * e for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * e >= x * (1 - 1e-12))


def load_range(cfg: BearingConfig, load: float = DEFAULT_LOAD) -> float:
    """Top of the drawing's fixed colour scale (N): the static largest roller load under 2 ``load``, rounded up.

    ``load`` is F0 of the live profile (twin-sim's default, 13 kN: the paper profile peaks at 2 F0); 10 %
    headroom, rounded up to a multiple of a 1-2-2.5-5 step, makes it 0 to 8 kN (step 2 kN) for the default
    bearing; loads above it show in the top colour.
    """
    from twin.physics.static import static_solution  # scipy: only when the recorder starts

    try:
        q_max = float(static_solution(cfg, 2.0 * load).roller_loads.max())
    except Exception as exc:  # noqa: BLE001 - a scale must not stop the recorder; Stribeck's estimate instead
        log.warning("static solution failed (%s); colour scale from Stribeck's 4.08 F / Z", exc)
        q_max = 4.08 * 2.0 * load / cfg.n_rollers
    q = 1.1 * q_max  # headroom: a turning roller passes top dead centre, the dynamics overshoot
    step = _nice_ceil(q / 5.0)
    return math.ceil(q / step - 1e-9) * step


def load_colors(q: np.ndarray, q_range: float) -> np.ndarray:
    """RGB (uint8, (Z, 3)) of loads ``q`` (N) on the fixed scale 0..``q_range`` (plasma; clipped at both ends)."""
    s = np.clip(np.asarray(q, dtype=np.float64) / q_range, 0.0, 1.0) * (len(PLASMA) - 1)
    i = np.minimum(s.astype(int), len(PLASMA) - 2)
    f = (s - i)[..., None]
    return np.round(PLASMA[i] * (1 - f) + PLASMA[i + 1] * f).astype(np.uint8)


def _newtons(v: float) -> str:
    """A tick label of an amplitude (N): 1 mN, 10 mN, 0.1 N, 1 N, 10 N, 100 N, 1 kN."""
    if v >= 1e3:
        return f"{v / 1e3:g} kN"
    if v < 0.1:
        return f"{v * 1e3:.0f} mN"
    return f"{v:g} N"


def roller_colors(z: int) -> np.ndarray:
    """One distinct RGB colour per roller (uint8, (Z, 3)): hues a golden angle apart, so neighbours differ most."""
    out = []
    for j in range(z):
        h = (j * 0.618033988749895) % 1.0
        s, v = (0.8, 0.9) if j % 2 == 0 else (0.9, 0.65)
        out.append(colorsys.hsv_to_rgb(h, s, v))
    return np.round(np.array(out) * 255).astype(np.uint8)


#: entity of the sensor panels (measured vs estimated vs true, estimator vs baseline error)
SENSORS = "sensors"
#: colours of the measured (grey), estimated (orange) and true (blue) traces
MEASURED_COLOR, ESTIMATED_COLOR = (150, 150, 150), (255, 140, 0)

def _series_style(colors: Any, names: Any, widths: Any) -> rr.SeriesLines:
    return rr.SeriesLines(colors=colors, names=names, widths=widths)


def blueprint(cfg: BearingConfig, q_range: float | None = None) -> rrb.Blueprint:
    """The layout a recording opens with: rollers and error | drawing, rings, residual | load, rotation | condition
    (contact pressure, s0, the residual's spectrum, findings and alerts).

    The first view of the first column is the figures' loaded roller, :meth:`BearingConfig.top_roller`.
    """
    z = cfg.n_rollers
    top = cfg.top_roller()  # most loaded under a downward load
    q_range = load_range(cfg) if q_range is None else q_range
    palette = roller_colors(z)
    lim = _drawing_limits(cfg)
    rollers = rrb.Vertical(
        rrb.TimeSeriesView(origin=roller_entity(top), contents=["$origin/truth", "$origin/pred"],
                           name=f"Roller {top} (loaded): truth (thin blue) vs GNN (wide orange), N"),
        rrb.TimeSeriesView(origin=roller_entity(0), contents=["$origin/truth", "$origin/pred"],
                           name="Roller 0 (unloaded at rest): truth (thin blue) vs GNN (wide orange), N"),
        rrb.TimeSeriesView(origin="error", name="GNN error, % (loaded rollers)"),
        rrb.TimeSeriesView(origin="rollers", contents=[f"$origin/r{j:02d}/pred" for j in range(z)],
                           name="All roller loads (GNN), N",
                           overrides={f"{roller_entity(j)}/pred": _series_style(palette[j], f"roller {j}", 1.5)
                                      for j in range(z)}),
    )
    drawing = rrb.Vertical(
        rrb.Spatial2DView(origin="bearing", name=f"Bearing (up is up): rollers coloured by GNN load, "
                                                 f"0-{q_range / 1e3:g} kN; load zone shaded",
                          visual_bounds=rrb.VisualBounds2D(x_range=[-lim, lim + 0.45 * lim],
                                                           y_range=[-lim, lim])),
        rrb.TimeSeriesView(origin="rings", name="Ring net forces: truth (thin) vs GNN (wide), N"),
        rrb.TimeSeriesView(origin="residual", name="Ring net force residual: truth - GNN, N"),
        row_shares=[2.0, 1.0, 1.0],
    )
    state = rrb.Vertical(
        rrb.TimeSeriesView(origin="state/f_ext", name="External load on the outer ring, N"),
        rrb.TimeSeriesView(origin="state", contents=["$origin/ir_pos_um", "$origin/or_pos_um"],
                           name="Ring displacements, um"),
        rrb.TimeSeriesView(origin="state/cage_angle_deg", name="Cage angle, deg (wrapped to 0-360)"),
        rrb.TimeSeriesView(origin="state/shaft_speed_rpm", name="Shaft speed, rpm"),
    )
    condition = rrb.Vertical(
        rrb.TimeSeriesView(origin="health/pressure_mpa", name="Largest contact pressure (twin) vs 4000 MPa (ISO 76), "
                                                             "MPa"),
        rrb.TimeSeriesView(origin="health/s0", name="Static safety factor s0 (smallest over the window) vs the alert "
                                                    "limit"),
        rrb.Spatial2DView(origin="spectrum", name="Residual spectrum of the last window (dB re 1 N), characteristic "
                                                  "lines marked",
                          visual_bounds=rrb.VisualBounds2D(x_range=[-12.0, SPECTRUM_W + 8.0],
                                                           y_range=[-12.0, SPECTRUM_H + 10.0])),
        rrb.TextLogView(origin="health/log", name="Findings and alerts"),
        row_shares=[1.0, 1.0, 1.6, 1.0],
    )
    return rrb.Blueprint(
        rrb.Horizontal(rollers, drawing, state, condition, sensor_views(), column_shares=[1.0, 1.2, 0.8, 1.0, 0.9]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )


def sensor_views() -> rrb.Vertical:
    """The sensors column: measured vs estimated vs true ring positions (um; zoom in on time to see the probe
    noise) and the roller-load error of the estimator's GNN beside the raw-input baseline's contact law."""
    return rrb.Vertical(
        rrb.TimeSeriesView(origin=f"{SENSORS}/outer_y_um", name="Outer ring y: measured (grey) vs estimated "
                                                                "(orange) vs true (blue), um"),
        rrb.TimeSeriesView(origin=f"{SENSORS}/relative_y_um", name="Ring approach y (inner - outer): measured vs "
                                                                   "estimated vs true, um"),
        rrb.TimeSeriesView(origin=f"{SENSORS}/error_pct", name="Median loaded-roller error: estimator + GNN vs "
                                                               "baseline (contact law on raw probes), %"),
    )


def _drawing_limits(cfg: BearingConfig) -> float:
    """Half the drawing's extent (mm): the load labels outside the outer ring, with a margin."""
    return (cfg.outer_race_radius + 2.4 * cfg.roller_diameter) * 1e3


def _circle(r: float, a0: float = 0.0, a1: float = 2 * np.pi, n: int = 181) -> np.ndarray:
    a = np.linspace(a0, a1, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], -1)


def load_zone_arc(angles: np.ndarray, loaded: np.ndarray, half_width: float) -> tuple[float, float] | None:
    """(start, end) angles (rad, end > start, counter-clockwise) of the arc over the loaded rollers, widened by
    ``half_width`` rad each side; None when no roller is loaded, (0, 2 pi) when all are."""
    if not loaded.any():
        return None
    if loaded.all():
        return 0.0, 2 * np.pi
    a = np.sort(np.mod(angles[loaded], 2 * np.pi))
    gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))  # gap after each loaded roller
    k = int(np.argmax(gaps))  # the unloaded side: the arc runs from the roller after it to the one before it
    start = a[(k + 1) % len(a)]
    end = start + 2 * np.pi - gaps[k]
    return float(start - half_width), float(end + half_width)


class Recorder:
    """Turns decoded messages into Rerun columns; :meth:`close` flushes the file.

    The file is written in segments of ``segment_s`` seconds of the timeline (None: one file): each segment is a
    complete .rrd of its own (static parts and blueprint included, the same recording id, so the viewer merges
    them), closed with its footer when the timeline passes its end, so a killed recorder loses at most the open
    segment's unflushed tail. ``first_segment`` numbers the first file (a restarted recorder goes on after the
    segments it wrote before).
    """

    def __init__(self, cfg: BearingConfig, bearing_id: str, path: Path | None, viewer: str | None = None,
                 spawn: bool = False, q_range: float | None = None, segment_s: float | None = None,
                 first_segment: int = 0, recording_id: str | None = None,
                 series_rate: float | None = None, draw_rate: float | None = None, flush_s: float = FLUSH_S,
                 stream: Any = None):
        """``series_rate`` (Hz): the decimated series keep at most this many samples per stream second (None or
        0: every sample); ``draw_rate`` (Hz): at most this many drawings per stream second (None or 0: one per
        block); ``flush_s``: stream seconds a series collects before it is sent (0: every block at once); ``stream``:
        a part of a shared recording (viz.fleet: one entity subtree per bearing), never segmented."""
        if path is None and viewer is None and not spawn and stream is None:
            raise ValueError("nowhere to record: give a path, a viewer URL or spawn")
        if segment_s is not None and not segment_s > 0:
            raise ValueError(f"segment length must be > 0 s, got {segment_s}")
        for name, v in (("series_rate", series_rate), ("draw_rate", draw_rate), ("flush_s", flush_s)):
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        self.cfg, self.bearing_id = cfg, bearing_id
        self.series_rate, self.draw_rate, self.flush_s = series_rate or None, draw_rate or None, float(flush_s)
        #: series waiting to be sent: entity -> (times, values) of each block
        self._columns: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        self._flush_at: float | None = None  # stream time (s) the waiting series go out at
        self._last_drawing_t = -math.inf
        self.column_batches = 0  # send_columns calls
        #: the drawing's colour scale, 0..q_range N (fixed for the whole recording)
        self.q_range = load_range(cfg) if q_range is None else float(q_range)
        #: a shared recording this one logs into (viz.fleet), else None: this recorder's own segments
        self._shared = stream
        if stream is not None:
            segment_s = None
        self.path, self.viewer, self.segment_s = path, viewer, segment_s
        self.recording_id = recording_id or f"bearing-twin-{bearing_id}"
        self.segment = first_segment
        #: every segment file written so far, the open one last
        self.segments: list[str] = []
        self._segment_end: float | None = None  # timeline time (s) at which the open segment closes
        self._blueprint = blueprint(cfg, self.q_range)
        self._live = viewer is not None or spawn  # every segment also streams to the viewer
        self._open(spawn=spawn)
        self.trackers = {k: SeqTracker() for k in wire.KINDS}
        self.counts: Counter[str] = Counter()  # blocks logged per kind
        self.duplicates = 0  # blocks the sequence check skipped (any reason; per reason in seq_rejects)
        self.seq_rejects = Rejects(log)  # counts per reason, logs the first few, then every 1000th
        self.unpaired = 0
        self.paired = 0
        #: the seqs paired, per stream id (what ``twin up`` checks against what was published)
        self.paired_seqs: dict[str, SeqRanges] = {}
        self.drawings = 0
        self.documents: Counter[str] = Counter()  # health and alerts documents logged
        self._findings_text: str | None = None
        self.last_error_pct: float | None = None
        #: time offset (s) of each stream id on the timeline, in order of appearance, so a restart never overwrites
        #: history
        self._epochs: dict[str, float] = {}
        self._t_end = 0.0
        self._pending: dict[str, dict[tuple[str, int], wire.Message]] = {"truth": {}, "roller_loads": {},
                                                                           "ring_forces": {}}
        # the drawing pairs a state block (angles, load) with the roller_loads of the same (epoch, seq)
        self._draw_state: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}
        self._draw_loads: dict[tuple[str, int], tuple[np.ndarray, float]] = {}
        self._fixed_angles = cfg.roller_angles()
        # the sensor panels pair a state block's measured positions with the truth and ring_forces of its key
        self._sense_state: dict[tuple[str, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.last_baseline_error_pct: float | None = None
        #: catching up (see :meth:`catch_up`): the drawing and the sensor panels pause, everything else is recorded
        self.catching_up = False
        self.caught_up_blocks = 0  # blocks paired while catching up (no drawing, no sensor panels)
        self._static()

    def _open(self, spawn: bool = False) -> None:
        """A new RecordingStream writing segment :attr:`segment` (and streaming to the viewer, if any); the shared
        recording's part, if this recorder has one."""
        if self._shared is not None:
            self.rec = self._shared
            return
        self.rec = rr.RecordingStream("bearing-twin", recording_id=self.recording_id)
        self.rec.set_log_time_enabled(False)  # one timeline, sim_time: the drawing's log calls add no log_time
        sinks: list[Any] = []
        if self.path is not None:
            seg = segment_path(self.path, self.segment)
            seg.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(seg)))
            self.segments.append(str(seg))
        if spawn:
            self.rec.spawn(connect=False)
        if self._live:
            sinks.append(rr.GrpcSink(self.viewer) if self.viewer else rr.GrpcSink())
        self.rec.set_sinks(*sinks, default_blueprint=self._blueprint)

    def _advance_segment(self, t: float) -> None:
        """Close the open segment and start the next once the timeline reaches ``t`` s past its end."""
        if self.segment_s is None:
            return
        if self._segment_end is None:
            self._segment_end = (math.floor(t / self.segment_s) + 1) * self.segment_s
        elif t >= self._segment_end:
            self.flush_columns()  # the batched series of the closing segment's blocks go into it
            self.rec.flush()
            self.rec.disconnect()  # the segment's footer: a complete file
            log.info("closed recording segment %s", self.segments[-1] if self.segments else "(viewer only)")
            self.segment += 1
            self._segment_end = (math.floor(t / self.segment_s) + 1) * self.segment_s
            self._open()
            self._static()

    # -- static parts ---------------------------------------------------------------
    def _static(self) -> None:
        rec, cfg = self.rec, self.cfg
        z = cfg.n_rollers
        for j in range(z):
            e = roller_entity(j)
            rec.log(f"{e}/truth", _series_style(TRUTH_COLOR, f"roller {j} truth", TRUTH_WIDTH), static=True)
            rec.log(f"{e}/pred", _series_style(PRED_COLOR, f"roller {j} GNN", PRED_WIDTH), static=True)
        for ring in ("inner", "outer"):
            rec.log(f"rings/{ring}/truth", _series_style([TRUTH_COLOR, TRUTH_COLOR_2],
                                                         [f"{ring} fx truth", f"{ring} fy truth"],
                                                         [TRUTH_WIDTH, TRUTH_WIDTH]), static=True)
            rec.log(f"rings/{ring}/pred", _series_style([PRED_COLOR, PRED_COLOR_2],
                                                        [f"{ring} fx GNN", f"{ring} fy GNN"],
                                                        [PRED_WIDTH, PRED_WIDTH]), static=True)
        rec.log("residual/inner", _series_style([(150, 50, 200), (220, 80, 160)], ["inner fx", "inner fy"],
                                                [1.5, 1.5]), static=True)
        rec.log("residual/outer", _series_style([(20, 150, 90), (110, 180, 30)], ["outer fx", "outer fy"],
                                                [1.5, 1.5]), static=True)
        rec.log("error/median_loaded_pct", _series_style((220, 40, 40), "median |error| over loaded rollers, %",
                                                         2.0), static=True)
        rec.log("error/max_loaded_pct", _series_style((128, 128, 128), "max |error| over loaded rollers, %", 1.0),
                static=True)
        rec.log("state/f_ext", _series_style([(128, 128, 128), (220, 40, 40)], ["Fx", "Fy (down < 0)"],
                                             [1.5, 2.0]), static=True)
        # the rings move together to within the contact deflection: the inner ring (drawn first) wide, the outer thin
        rec.log("state/ir_pos_um", _series_style([(20, 150, 90, 150), (110, 180, 30, 150)], ["inner x", "inner y"],
                                                 [PRED_WIDTH, PRED_WIDTH]), static=True)
        rec.log("state/or_pos_um", _series_style([(150, 50, 200), (220, 80, 160)], ["outer x", "outer y"],
                                                 [1.5, 1.5]), static=True)
        rec.log("state/cage_angle_deg", _series_style((20, 150, 90), "cage angle, deg", 1.5), static=True)
        rec.log("state/shaft_speed_rpm", _series_style((150, 50, 200), "shaft speed, rpm", 1.5), static=True)
        rec.log("health/pressure_mpa", _series_style([(30, 90, 220), (220, 40, 40)],
                                                     ["largest contact pressure (twin), MPa",
                                                      "ISO 76 static rating, 4000 MPa"], [2.0, 1.5]), static=True)
        rec.log("health/s0", _series_style([(20, 150, 90), (220, 40, 40)],
                                           ["s0, smallest over the window", "alert limit"], [2.0, 1.5]), static=True)
        rec.log(SPECTRUM, rr.Transform3D(scale=FLIP_Y), static=True)
        rec.log(f"{SPECTRUM}/frame", rr.LineStrips2D([[[0.0, 0.0], [SPECTRUM_W, 0.0]], [[0.0, 0.0], [0.0, SPECTRUM_H]]],
                                                     colors=LABEL_COLOR, radii=0.15, draw_order=1.0), static=True)
        self._static_drawing()
        self._static_sensors()

    def _static_sensors(self) -> None:
        """Series styles of the sensor panels (:func:`sensor_views`)."""
        for panel in ("outer_y_um", "relative_y_um"):
            for part, colour, width in (("measured", MEASURED_COLOR, 1.0), ("estimated", ESTIMATED_COLOR, PRED_WIDTH),
                                        ("true", TRUTH_COLOR, TRUTH_WIDTH)):
                self.rec.log(f"{SENSORS}/{panel}/{part}", _series_style(colour, part, width), static=True)
        self.rec.log(f"{SENSORS}/error_pct/estimator", _series_style(ESTIMATED_COLOR, "state estimator + GNN", 2.0),
                     static=True)
        self.rec.log(f"{SENSORS}/error_pct/baseline", _series_style(MEASURED_COLOR, "baseline: contact law on the "
                                                                                    "raw probes", 1.0), static=True)

    def _static_drawing(self) -> None:
        """Mirror transform, ring outlines, pitch circle, outer-race defects and the colour bar (mm)."""
        rec, cfg = self.rec, self.cfg
        mm = 1e3
        ri, ro, d = cfg.inner_race_radius * mm, cfg.outer_race_radius * mm, cfg.roller_diameter * mm
        rec.log(DRAWING, rr.Transform3D(scale=FLIP_Y), static=True)
        rec.log(f"{DRAWING}/rings", rr.LineStrips2D([_circle(ri - d / 2), _circle(ri), _circle(ro),
                                                     _circle(ro + d / 2)],
                                                    colors=(140, 140, 140), radii=0.25, draw_order=10.0), static=True)
        rec.log(f"{DRAWING}/cage", rr.LineStrips2D([_circle(cfg.pitch_diameter / 2 * mm)], colors=(140, 140, 140),
                                                   radii=0.08, draw_order=11.0), static=True)
        # the frames' constant parts (each frame logs positions, colours, strips, vectors and the load labels)
        rec.log(f"{DRAWING}/rollers", rr.Points2D.from_fields(radii=d / 2, draw_order=30.0), static=True)
        rec.log(f"{DRAWING}/load_zone", rr.LineStrips2D.from_fields(colors=LOAD_ZONE_COLOR, radii=d / 2 + 1.5,
                                                                    draw_order=5.0), static=True)
        rec.log(f"{DRAWING}/labels", rr.Points2D.from_fields(radii=0.01, colors=LABEL_COLOR, show_labels=True,
                                                             labels=[str(j) for j in range(cfg.n_rollers)],
                                                             draw_order=40.0), static=True)
        rec.log(f"{DRAWING}/load_labels", rr.Points2D.from_fields(radii=0.01, colors=LABEL_COLOR, show_labels=True,
                                                                  draw_order=40.0), static=True)
        rec.log(f"{DRAWING}/external_load", rr.Arrows2D.from_fields(origins=[[0.0, 0.0]], colors=LABEL_COLOR, radii=0.6,
                                                                    show_labels=True, draw_order=35.0), static=True)
        dents = [dft for dft in getattr(cfg, "defects", ()) if getattr(dft, "kind", None) == "outer"]
        if dents:  # outer-race defects stay put in the ground frame
            arcs = [_circle(ro, dft.angle - max(dft.length, 1e-4) / 2 / cfg.outer_race_radius,
                            dft.angle + max(dft.length, 1e-4) / 2 / cfg.outer_race_radius, 9) for dft in dents]
            rec.log(f"{DRAWING}/defects", rr.LineStrips2D(arcs, colors=(255, 40, 40), radii=0.8, draw_order=12.0,
                                                          labels=["defect"] * len(arcs)), static=True)
        # colour bar, 0 at the bottom, q_range at the top, to the right of the bearing
        lim = _drawing_limits(cfg)
        x, y0, y1, nseg = lim + 0.12 * lim, -0.7 * lim, 0.7 * lim, 48
        ys = np.linspace(y0, y1, nseg + 1)
        segs = [np.array([[x, ys[k]], [x, ys[k + 1]]]) for k in range(nseg)]
        mid = (np.arange(nseg) + 0.5) / nseg * self.q_range
        rec.log(f"{DRAWING}/colorbar", rr.LineStrips2D(segs, colors=load_colors(mid, self.q_range),
                                                       radii=0.035 * lim, draw_order=20.0), static=True)
        ticks = np.linspace(0.0, self.q_range, 5)
        tick_pos = np.stack([np.full(len(ticks), x + 0.12 * lim), y0 + (y1 - y0) * ticks / self.q_range], -1)
        rec.log(f"{DRAWING}/colorbar_ticks",
                rr.Points2D(np.vstack([tick_pos, [[x, y1 + 0.12 * lim]]]), radii=0.01,
                            colors=LABEL_COLOR, labels=[f"{v / 1e3:g} kN" for v in ticks] + ["GNN load"],
                            show_labels=True, draw_order=21.0), static=True)

    # -- per block ------------------------------------------------------------------
    def _series(self, entity: str, t: np.ndarray, values: np.ndarray) -> None:
        """Queue ``values`` (n,) or (n, k) at simulated times ``t`` (s) for ``entity``'s next column batch."""
        if len(t) == 0:
            return
        ts, vs = self._columns.setdefault(entity, ([], []))
        ts.append(np.asarray(t, dtype=np.float64))
        vs.append(np.asarray(values, dtype=np.float64))
        if self._flush_at is None:
            self._flush_at = self._period_end(float(t[0]))
        if float(t[-1]) >= self._flush_at:
            self.flush_columns()
            self._flush_at = self._period_end(float(t[-1]))

    def _period_end(self, t: float) -> float:
        """The first end of a flush period after stream time ``t`` (s): FLUSH_PHASE of a period past one of its
        multiples (-inf for flush_s 0: every block goes out at once)."""
        f = self.flush_s
        return (math.floor(t / f - FLUSH_PHASE) + 1 + FLUSH_PHASE) * f if f > 0 else -math.inf

    def flush_columns(self) -> None:
        """Send every queued series as one ``send_columns`` batch per entity."""
        for entity, (ts, vs) in self._columns.items():
            t, values = np.concatenate(ts), np.concatenate(vs)
            cols = rr.Scalars.columns(scalars=values)
            if values.ndim == 2:
                cols = cols.partition([values.shape[1]] * values.shape[0])
            self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t)], columns=cols)
            self.column_batches += 1
        self._columns.clear()

    def _decimation(self, msg: wire.Message) -> np.ndarray | slice:
        """Which samples of ``msg`` the decimated series keep: every k-th of the stream (k = sample rate over
        ``series_rate``, rounded; sample index from t0 / dt), or all of them."""
        if self.series_rate is None:
            return slice(None)
        k = max(1, round(1.0 / (msg.dt * self.series_rate)))
        if k == 1:
            return slice(None)
        return (round(msg.t0 / msg.dt) + np.arange(msg.n)) % k == 0

    def add(self, msg: wire.Message) -> None:
        """Log one validated message (any kind) of this bearing."""
        tracker = self.trackers[msg.kind]
        try:
            gap = tracker.accept_message(msg)  # a new stream id resets the kind's tracker
        except wire.WireError as exc:
            self.duplicates += 1
            self.seq_rejects.add(exc.reason, f"{msg.kind} block skipped: {exc}")
            return
        if gap:
            log.warning("%d %s block(s) missing before seq %d", gap, msg.kind, msg.seq)
        if msg.stream not in self._epochs:  # the first kind to see a stream id opens its epoch
            self.new_stream(msg.stream)
        t = msg.times + self._epochs[msg.stream]
        self._advance_segment(float(t[0]))
        self._t_end = max(self._t_end, float(t[-1]) + msg.dt)
        key = (msg.stream, msg.seq)
        keep = self._decimation(msg)
        td = t[keep]
        if msg.kind == "state":
            self._state(msg, td, key, keep)
        elif msg.kind == "truth":
            q = msg["roller_loads"][keep]
            for j in range(msg.n_rollers or 0):
                self._series(f"{roller_entity(j)}/truth", td, q[:, j])
            self._series("rings/inner/truth", td, msg["ir_force"][keep])
            self._series("rings/outer/truth", td, msg["or_force"][keep])
        elif msg.kind == "roller_loads":
            q = msg["roller_loads"][keep]
            for j in range(msg.n_rollers or 0):
                self._series(f"{roller_entity(j)}/pred", td, q[:, j])
            self._keep(self._draw_loads, key, (msg["roller_loads"][-1], float(t[-1])))
            self._draw_if_ready(key)
        else:
            self._series("rings/inner/pred", td, msg["ir_force"][keep])
            self._series("rings/outer/pred", td, msg["or_force"][keep])
        self.counts[msg.kind] += 1
        if msg.kind != "state":
            self._pair(msg, key, t, keep)

    def new_stream(self, stream: str) -> None:
        """Open stream id ``stream``'s epoch: its times go after everything recorded so far (a restart appends)."""
        if self._epochs:
            log.warning("stream restarted: stream id %s, recorded from %.3f s on the timeline", stream, self._t_end)
        self._epochs[stream] = self._t_end
        while len(self._epochs) > MAX_PENDING:  # bounded: forged stream ids must not grow it
            self._epochs.pop(next(iter(self._epochs)))

    def _state(self, msg: wire.Message, t: np.ndarray, key: tuple[str, int], keep: np.ndarray | slice) -> None:
        """External load, ring displacements, cage angle and shaft speed (when sent) at the kept samples ``keep``
        (times ``t``); the drawing's angles."""
        self._series("state/f_ext", t, msg["f_ext"][keep])
        self._series("state/ir_pos_um", t, msg["ir_pos"][keep] * 1e6)
        self._series("state/or_pos_um", t, msg["or_pos"][keep] * 1e6)
        cage = msg.arrays.get("cage_angle")
        if cage is not None:
            self._series("state/cage_angle_deg", t,
                         np.mod(np.degrees(np.asarray(cage, dtype=np.float64)[keep]), 360.0))
        speed = msg.arrays.get("shaft_speed")
        if speed is not None:
            self._series("state/shaft_speed_rpm", t, np.asarray(speed, dtype=np.float64)[keep] * (30.0 / np.pi))
        ang = np.asarray(msg.arrays.get("roller_angles", self._fixed_angles), dtype=np.float64)
        ang = ang[-1] if ang.ndim == 2 else ang  # v2: per sample, the block's last; v1: the fixed angles
        if ang.shape != self._fixed_angles.shape:
            log.warning("state seq %d: roller_angles of shape %s ignored, drawing the fixed angles",
                        msg.seq, ang.shape)
            ang = self._fixed_angles
        self._keep(self._draw_state, key, (ang, np.asarray(msg["f_ext"][-1], dtype=np.float64)))
        self._draw_if_ready(key)
        if "ir_pos" in msg.arrays and "roller_angles" in msg.arrays:
            self._keep(self._sense_state, key, (msg["ir_pos"], msg["or_pos"], msg["roller_angles"]))

    @staticmethod
    def _keep(d: dict, key: tuple[str, int], value: Any) -> None:
        d[key] = value
        while len(d) > MAX_PENDING:  # a partner that never comes (e.g. no inference node): drop the oldest
            d.pop(next(iter(d)))

    def catch_up(self, on: bool, why: str = "") -> None:
        """Pause (``on``) or resume the drawing and the sensor panels, about 40 % of the recording's own work at
        10 kHz, while the node is behind its streams; the series, residuals, errors, pairing and health documents go
        on in full. Each change is a ``TextLog`` entry on ``recorder/log`` (``why`` says what decided it)."""
        if on == self.catching_up:
            return
        self.catching_up = on
        what = "behind: drawing and sensor panels paused" if on else "caught up: drawing and sensor panels resumed"
        self.rec.set_time(TIMELINE, duration=self._t_end)
        self.rec.log("recorder/log", rr.TextLog(f"t = {self._t_end:.2f} s: {what}{f' ({why})' if why else ''}",
                                                level="WARN" if on else "INFO"))

    def _draw_if_ready(self, key: tuple[str, int]) -> None:
        if key in self._draw_state and key in self._draw_loads:
            ang, f_ext = self._draw_state.pop(key)
            q, t = self._draw_loads.pop(key)
            if self.catching_up:
                return
            if self.draw_rate is not None and 0 <= t - self._last_drawing_t < 1.0 / self.draw_rate:
                return  # at most draw_rate drawings per stream second (a restart's earlier t draws at once)
            self._last_drawing_t = t
            self._drawing(ang, q, f_ext, t)

    def _drawing(self, ang: np.ndarray, q: np.ndarray, f_ext: np.ndarray, t: float) -> None:
        """Rollers at angles ``ang`` (rad) on the pitch circle (mm), coloured by the GNN load ``q`` (N) on the fixed
        scale, with the load zone, load labels on the loaded rollers and the external load ``f_ext`` (N)."""
        cfg, rec = self.cfg, self.rec
        mm = 1e3
        rp, ro, d = cfg.pitch_diameter / 2 * mm, cfg.outer_race_radius * mm, cfg.roller_diameter * mm
        e = np.stack([np.cos(ang), np.sin(ang)], -1)
        rec.set_time(TIMELINE, duration=t)
        # only what changes between frames; the rest is static (:meth:`_static_drawing`): half the cost of a frame
        rec.log(f"{DRAWING}/rollers", rr.Points2D.from_fields(positions=rp * e, colors=load_colors(q, self.q_range)))
        q_max = float(q.max())
        loaded = q > LOADED_FRACTION * q_max if q_max > 0 else np.zeros(len(q), dtype=bool)
        arc = load_zone_arc(ang, loaded, (d / 2 + 1.0) / rp)
        strips = [] if arc is None else [_circle(rp, arc[0], arc[1], max(8, int(np.degrees(arc[1] - arc[0]))))]
        rec.log(f"{DRAWING}/load_zone", rr.LineStrips2D.from_fields(strips=strips))
        # labels radially outside the outer ring, on the view's background (a label's text takes its point's
        # colour, which would not read on a roller of every colour; a label shows one line): every index just
        # outside the ring, the loads of the loaded rollers further out
        rec.log(f"{DRAWING}/labels", rr.Points2D.from_fields(positions=(ro + 0.85 * d) * e))
        rec.log(f"{DRAWING}/load_labels", rr.Points2D.from_fields(positions=(ro + 1.75 * d) * e[loaded],
                                                                  labels=[f"{v / 1e3:.1f} kN" for v in q[loaded]]))
        f = float(np.hypot(*f_ext))
        # length 0.9 r_i at the load whose largest roller load is q_range (Stribeck: Q_max = 4.08 F / Z)
        vec = f_ext * (0.9 * cfg.inner_race_radius * mm * 4.08 / (len(q) * self.q_range))
        rec.log(f"{DRAWING}/external_load", rr.Arrows2D.from_fields(vectors=[vec], labels=[f"F {f / 1e3:.1f} kN"]))
        self.drawings += 1

    def _pair(self, msg: wire.Message, key: tuple[str, int], t: np.ndarray, keep: np.ndarray | slice) -> None:
        pend = self._pending
        pend[msg.kind][key] = msg
        for kind, d in pend.items():
            while len(d) > MAX_PENDING:
                d.pop(next(iter(d)))
                self.unpaired += 1
                if self.unpaired <= REJECT_LOG_FIRST or self.unpaired % REJECT_LOG_EVERY == 0:  # no log flood
                    log.warning("a %s block found no partner within %d blocks (%d unpaired so far)", kind,
                                MAX_PENDING, self.unpaired)
        truth, loads, rings = (pend[k].get(key) for k in ("truth", "roller_loads", "ring_forces"))
        if truth is None or loads is None or rings is None:
            return
        for d in pend.values():
            del d[key]
        self.paired += 1
        self.paired_seqs.setdefault(key[0], SeqRanges()).add(key[1])
        self._errors(truth["roller_loads"][keep], loads["roller_loads"][keep], t[keep])
        self._series("residual/inner", t, truth["ir_force"] - rings["ir_force"])
        self._series("residual/outer", t, truth["or_force"] - rings["or_force"])
        measured = self._sense_state.pop(key, None)
        if self.catching_up:
            self.caught_up_blocks += 1
        elif measured is not None:
            self._sensors(measured, truth, loads, rings, t, keep)

    def _sensors(self, measured: tuple[np.ndarray, np.ndarray, np.ndarray], truth: wire.Message,
                 loads: wire.Message, rings: wire.Message, t: np.ndarray, keep: np.ndarray | slice) -> None:
        """Measured (state), estimated (ring_forces) and true (truth) ring positions, and the median loaded-roller
        error of the GNN on the estimate beside the baseline's: the contact law on the measured positions; at the
        kept samples ``keep`` (the series' decimation) of the block's times ``t``."""
        if "ir_pos" not in truth.arrays or "ir_pos" not in rings.arrays or len(measured[0]) != len(t):
            return
        ir_m, or_m, ang = (a[keep] for a in measured)
        t = t[keep]
        um = 1e6
        for part, ir, orr in (("measured", ir_m, or_m), ("estimated", rings["ir_pos"][keep], rings["or_pos"][keep]),
                              ("true", truth["ir_pos"][keep], truth["or_pos"][keep])):
            self._series(f"{SENSORS}/outer_y_um/{part}", t, orr[:, 1] * um)
            self._series(f"{SENSORS}/relative_y_um/{part}", t, (ir[:, 1] - orr[:, 1]) * um)
        rel = ir_m - or_m
        delta = rel[:, None, 0] * np.cos(ang) + rel[:, None, 1] * np.sin(ang) - self.cfg.clearance
        base = contact_load(delta, self.cfg.k_roller)
        qt = truth["roller_loads"][keep]
        for name, qp in (("estimator", loads["roller_loads"][keep]), ("baseline", base)):
            med = _median_loaded_error(qt, qp)
            ok = ~np.isnan(med)
            if ok.any():
                self._series(f"{SENSORS}/error_pct/{name}", t[ok], med[ok])
                if name == "baseline":
                    self.last_baseline_error_pct = float(med[ok][-1])

    def _errors(self, qt: np.ndarray, qp: np.ndarray, t: np.ndarray) -> None:
        """Median and largest percent error over the loaded rollers (truth > 1 % of the sample's largest load)."""
        err = _loaded_error_pct(qt, qp)
        rows = ~np.isnan(err).all(axis=1)
        if rows.any():
            masked = err[rows]
            med = row_nanmedian(masked)
            self._series("error/median_loaded_pct", t[rows], med)
            self._series("error/max_loaded_pct", t[rows], np.nanmax(masked, axis=1))
            self.last_error_pct = float(med[-1])

    # -- condition monitoring ---------------------------------------------------------
    def add_document(self, kind: str, doc: dict[str, Any]) -> None:
        """Log one validated health or alerts document of the monitor node (see the module)."""
        offset = next(reversed(self._epochs.values()), 0.0)  # the latest stream's epoch (the monitor restarts with it)
        self._advance_segment((doc["t1"] if kind == "health" else doc["t"]) + offset)
        if kind == "health":
            self._health(doc, doc["t1"] + offset)
        elif kind == "alerts":
            self.rec.set_time(TIMELINE, duration=doc["t"] + offset)
            self.rec.log("health/log", rr.TextLog(f"t = {doc['t']:.2f} s: {doc['event']}: {doc['reason']}",
                                                  level="WARN" if doc["active"] else "INFO"))
        else:
            raise ValueError(f"not a monitor document kind: {kind!r}")
        self.documents[kind] += 1

    def _health(self, doc: dict[str, Any], t: float) -> None:
        tt = np.array([t])
        self._series("health/pressure_mpa", tt, np.array([[doc["max_contact_pressure"] / 1e6, 4000.0]]))
        if doc["min_s0"] is not None:
            self._series("health/s0", tt, np.array([[doc["min_s0"], doc["s0_limit"]]]))
        found = ", ".join(f"{g['kind']} at {g['frequency']:.1f} Hz ({g['snr']:.0f} dB"
                          + (f", {math.degrees(g['angle']):.0f} deg)" if g["angle"] is not None else ")")
                          for g in doc["findings"]) or "none"
        kinds = f"{doc['detector']}: {sorted(g['kind'] for g in doc['findings'])}"
        if kinds != self._findings_text:  # each change of the findings (their kinds), not every second
            self.rec.set_time(TIMELINE, duration=t)
            self.rec.log("health/log", rr.TextLog(f"t = {doc['t1']:.2f} s: findings ({doc['detector']} spectrum): "
                                                  f"{found}", level="WARN" if doc["findings"] else "INFO"))
            self._findings_text = kinds
        self._spectrum(doc, t)

    def _spectrum(self, doc: dict[str, Any], t: float) -> None:
        """The window's spectrum as a line in plot units (x: 0..f_top, y: dB re 1 N over DB_RANGE), the marked
        characteristic lines, the detection threshold and the axis labels."""
        amp, df = np.asarray(doc["spectrum"], dtype=np.float64), float(doc["spectrum_df"])
        rec = self.rec
        rec.set_time(TIMELINE, duration=t)
        if len(amp) < 2 or df <= 0:
            for e in ("line", "markers", "marker_labels", "threshold", "ticks"):
                rec.log(f"{SPECTRUM}/{e}", rr.Clear(recursive=False))
            return
        f_top = df * (len(amp) - 1)
        lo, hi = DB_RANGE

        def y(a: np.ndarray) -> np.ndarray:
            db = 20 * np.log10(np.maximum(np.asarray(a, dtype=np.float64), 10 ** (lo / 20)))
            return (np.clip(db, lo, hi) - lo) / (hi - lo) * SPECTRUM_H

        x = np.arange(len(amp)) * df / f_top * SPECTRUM_W
        rec.log(f"{SPECTRUM}/line", rr.LineStrips2D([np.stack([x, y(amp)], -1)], colors=SPECTRUM_COLOR, radii=0.12,
                                                    draw_order=10.0))
        lines = [ln for ln in doc["spectrum_lines"] if ln["frequency"] <= f_top]
        xs = [ln["frequency"] / f_top * SPECTRUM_W for ln in lines]
        colors = [LINE_COLORS.get(ln["label"].split("x")[-1], LABEL_COLOR) for ln in lines]
        rec.log(f"{SPECTRUM}/markers", rr.LineStrips2D([[[xv, 0.0], [xv, SPECTRUM_H]] for xv in xs], colors=colors,
                                                       radii=0.1, draw_order=5.0))
        # labels staggered in height, so lines a few Hz apart stay readable
        rec.log(f"{SPECTRUM}/marker_labels",
                rr.Points2D([[xv, SPECTRUM_H + 2.0 + 2.5 * (i % 3)] for i, xv in enumerate(xs)], radii=0.01,
                            colors=colors, labels=[f"{ln['label']} {ln['frequency']:.0f} Hz" for ln in lines],
                            show_labels=True, draw_order=20.0))
        if doc["threshold"] is not None and doc["threshold"] > 0:
            yt = float(y(np.array([doc["threshold"]]))[0])
            rec.log(f"{SPECTRUM}/threshold", rr.LineStrips2D([[[0.0, yt], [SPECTRUM_W, yt]]], colors=THRESHOLD_COLOR,
                                                             radii=0.1, labels=[f"threshold {doc['threshold']:.3g} N"],
                                                             show_labels=True, draw_order=6.0))
        else:
            rec.log(f"{SPECTRUM}/threshold", rr.Clear(recursive=False))
        dbs = np.arange(lo, hi + 1e-9, 20.0)
        fx = np.linspace(0.0, f_top, 5)
        pos = [[-6.0, float(v)] for v in y(10 ** (dbs / 20))] + [[float(v), -4.0] for v in fx / f_top * SPECTRUM_W]
        labels = [_newtons(10 ** (d / 20)) for d in dbs] + [f"{v:.0f} Hz" for v in fx]
        rec.log(f"{SPECTRUM}/ticks", rr.Points2D(pos, radii=0.01, colors=LABEL_COLOR, labels=labels, show_labels=True,
                                                 draw_order=20.0))

    # -- bookkeeping ----------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters: blocks logged per kind, paired / unpaired / pending, missed, duplicates (and the sequence
        rejects per reason), drawings, catching up and the blocks paired so, last error %."""
        return {"blocks": dict(self.counts), "paired": self.paired, "unpaired": self.unpaired,
                "pending": {k: len(v) for k, v in self._pending.items()},
                "missed_blocks": {k: t.missed for k, t in self.trackers.items()},
                "duplicates": self.duplicates, "seq_rejected": dict(self.seq_rejects.counts),
                "restarts": self.trackers["state"].restarts, "streams": len(self._epochs),
                "drawings": self.drawings, "documents": dict(self.documents), "segments": list(self.segments),
                "column_batches": self.column_batches, "catching_up": self.catching_up,
                "caught_up_blocks": self.caught_up_blocks,
                "paired_seqs": {s: r.ranges for s, r in self.paired_seqs.items()},
                "error_median_loaded_pct": self.last_error_pct, "path": str(self.path) if self.path else None}

    def close(self) -> None:
        """Flush everything to the sinks and close the file (write its footer)."""
        waiting = sum(len(v) for v in self._pending.values())
        if waiting:
            log.warning("%d block(s) still waiting for a partner at shutdown", waiting)
        self.flush_columns()
        self.rec.flush()
        self.rec.disconnect()


def _loaded_error_pct(qt: np.ndarray, qp: np.ndarray) -> np.ndarray:
    """Abs % error of each sample's loaded rollers (truth > 1 % of the sample's largest), NaN for the others."""
    loaded = qt > LOADED_FRACTION * qt.max(axis=1, keepdims=True)
    return np.where(loaded, np.abs(qp - qt) / np.where(loaded, qt, 1.0) * 100.0, np.nan)


def _median_loaded_error(qt: np.ndarray, qp: np.ndarray) -> np.ndarray:
    """Median abs % error per sample over its loaded rollers (truth > 1 % of the sample's largest), NaN if none."""
    err = _loaded_error_pct(qt, qp)
    out = np.full(len(qt), np.nan)
    rows = ~np.isnan(err).all(axis=1)
    out[rows] = row_nanmedian(err[rows])
    return out


def row_nanmedian(x: np.ndarray) -> np.ndarray:
    """np.nanmedian(x, axis=1) of a 2-D array whose every row has a number, without np.nanmedian's masked-array path
    for short rows (a tenth of the recorder's CPU at 10 kHz): sorted rows put NaN last, the middle of the numbers
    is read off."""
    srt = np.sort(x, axis=1)
    k = np.count_nonzero(~np.isnan(x), axis=1)
    rows = np.arange(len(x))
    return 0.5 * (srt[rows, (k - 1) // 2] + srt[rows, k // 2])
