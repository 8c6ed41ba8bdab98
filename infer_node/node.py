"""The inference node: state blocks in, GNN roller loads and ring forces out, bad input counted."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import zenoh

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.physics.sensors import DEFAULT_METHOD, Measurements
from twin.service import defaults, wire, zenoh_io
from twin.service.auth import Authenticator, attachment_of
from twin.service.node import NodeRuntime, Ticker
from twin.service.stream import SEQ_WINDOW, Rejects, SeqTracker

if TYPE_CHECKING:
    from twin.physics.state_estimation import EstimatorSettings, StateEstimator

log = logging.getLogger("twin.infer")


class Estimator(Protocol):
    """What the node needs of :class:`twin.learn.estimator.BearingEstimator`."""

    model_id: str
    card: dict[str, Any]

    def predict(self, cfg: BearingConfig, ir_pos: np.ndarray, ir_vel: np.ndarray, or_pos: np.ndarray,
                or_vel: np.ndarray, f_ext: np.ndarray, roller_angles: np.ndarray | None = None) -> Any:
        """Per-sample roller_loads (n x Z), contact_forces (n x Z x 2), ir_force and or_force (n x 2), N;
        ``roller_angles`` (n x Z, rad) places each sample's rollers (None: the stationary cfg.roller_angles())."""
        ...


def load_estimator(spec: str) -> Estimator:
    """The shipped model (``default``) or a model path; TwinError if missing or corrupt."""
    from twin.learn.estimator import BearingEstimator  # torch import only where inference runs

    return BearingEstimator.load(spec)


class InferNode:
    """One batch prediction per state block, answered on roller_loads and ring_forces with its seq.

    Each sample's graph is built at the block's own roller angles (the turning bearing), from the ring states a
    causal state estimator (:mod:`twin.physics.state_estimation`, ``estimator_settings``; one per stream, reset
    by :meth:`reset_stream` when the stream restarts) makes of the block's measured channels. The node
    never stops on bad input: every payload that breaks the wire contract, repeats or
    reorders ``seq``, or makes the model fail is counted by reason, logged, and skipped.
    """

    def __init__(self, session: zenoh.Session, cfg: BearingConfig, estimator: Estimator,
                 bearing_id: str = defaults.BEARING_ID, stats_period: float = 5.0,
                 max_block: int = wire.NODE_MAX_BLOCK, seq_window: int = SEQ_WINDOW,
                 sample_period: float | None = None, auth: Authenticator | None = None,
                 cache_blocks: int = defaults.CACHE_BLOCKS, resume: tuple[str, int] | None = None,
                 estimator_settings: EstimatorSettings | None = None, method: str = DEFAULT_METHOD,
                 payload: str = defaults.PAYLOAD):
        self.session, self.cfg, self.est, self.bearing_id = session, cfg, estimator, bearing_id
        #: format of the published predictions (twin.service.wire.PAYLOAD_FORMATS); state blocks are read in either
        self.encoding = zenoh_io.payload_encoding(payload)
        self.binary = payload == "binary"
        #: the run's key: state blocks must carry its HMAC, predictions are signed with it (no-op without one)
        self.auth = auth or Authenticator()
        self._state_key = wire.key("state", bearing_id)
        self.cache_blocks = cache_blocks
        #: (stream id, seq): the last block an earlier process of this node answered; the blocks up to it that the
        #: publisher's cache delivers again are skipped (counted in ``skipped``), so a restart resumes at the next one
        self.resume = resume
        self.skipped = 0
        self.stats_period = stats_period
        self.max_block = max_block
        #: the stream's sample period when configured (else each stream's first block sets it, see SeqTracker)
        self.sample_period = sample_period
        from twin.physics.state_estimation import EstimatorSettings  # numba: only where the node runs

        self.estimator_settings = estimator_settings or EstimatorSettings(method=method)
        #: the stream's state estimator (made at its first block, at that block's dt)
        self.state_estimator: StateEstimator | None = None
        self.rejects = Rejects(log)
        self.seq = SeqTracker(window=seq_window)
        self.blocks = 0
        self.samples = 0
        self.predict_s = 0.0  # time inside the model
        self._latency: deque[float] = deque(maxlen=1000)  # s from state sent to predictions published
        self._lock = threading.Lock()
        self.started = time.time()

    # -- statistics -----------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Live counters: blocks, samples, model throughput (graphs/s), latency percentiles (s), rejects, uptime (s)."""
        with self._lock:
            lat = np.array(self._latency) if self._latency else np.zeros(1)
            return {"blocks": self.blocks, "samples": self.samples, "last_seq": self.seq.last,
                    "graphs_per_s": self.samples / self.predict_s if self.predict_s > 0 else 0.0,
                    "lag_p50_s": float(np.percentile(lat, 50)), "lag_p99_s": float(np.percentile(lat, 99)),
                    "lag_last_s": float(lat[-1]), "rejected": dict(self.rejects.counts),
                    "rejected_total": self.rejects.total, "missed_blocks": self.seq.missed,
                    "restarts": self.seq.restarts, "stream": self.seq.stream,
                    "authenticated": self.auth.enabled,
                    "skipped": self.skipped, "uptime_s": time.time() - self.started}

    def _info(self) -> bytes:
        return wire.info_payload("infer", self.bearing_id, self.cfg, self.est.card, self.stats())

    # -- processing -----------------------------------------------------------------
    def handle(self, payload: bytes, attachment: bytes | None = None) -> tuple[bytes, bytes] | None:
        """Encoded (roller_loads, ring_forces) answering one state payload (``attachment``: its HMAC, checked when
        the node holds a key), or None if rejected (any unexpected exception is counted as ``internal_error`` and
        survived)."""
        try:
            return self._handle(payload, attachment)
        except Exception as exc:  # noqa: BLE001  # no message may stop the node
            self.rejects.internal(exc, "the state handler")
            return None

    def _handle(self, payload: bytes, attachment: bytes | None) -> tuple[bytes, bytes] | None:
        try:
            self.auth.check(self._state_key, payload, attachment)  # before parsing: forged blocks cost no decoding
            # the roller count, the sample period, the block limit and roller angles = the configuration's turned
            # by the cage angle, checked here; seq and t0 against the stream's history by the tracker
            state = wire.decode(payload, kind="state", n_rollers=self.cfg.n_rollers, bearing_id=self.bearing_id,
                                dt=self.sample_period, max_n=self.max_block)
            if self.resume is not None and state.stream == self.resume[0] and self.seq.stream is None:
                if state.seq <= self.resume[1]:
                    with self._lock:
                        self.skipped += 1  # answered by the process before this one
                    return None
            if self.seq.is_new(state.stream):
                self.new_stream(state.stream)
            gap = self.seq.accept_message(state)
        except wire.WireError as exc:
            self.rejects.add(exc.reason, str(exc))
            return None
        if gap:
            log.warning("%d state block(s) missing before seq %d", gap, state.seq)
        t = time.perf_counter()
        try:
            se = self._stream_estimator(state.dt)
            meas = Measurements(*(state[k] for k in ("ir_pos", "or_pos", "ir_acc", "or_acc", "f_ext")))
            s = se.update(meas, state["roller_angles"])
            pred = self.est.predict(se.cfg, s.ir_pos, s.ir_vel, s.or_pos, s.or_vel, s.f_ext,
                                    roller_angles=state["roller_angles"])
            loads, rings = wire.prediction_messages(state, pred, self.est.model_id, sent=time.time(), estimate=s)
            out = wire.encode(loads, binary=self.binary), wire.encode(rings, binary=self.binary)
        except (ValueError, RuntimeError) as exc:  # TwinError from the model or the encoder, torch errors
            self.rejects.add("model_error", str(exc))
            return None
        dt = time.perf_counter() - t
        with self._lock:
            self.blocks += 1
            self.samples += state.n
            self.predict_s += dt
            if state.sent is not None:
                self._latency.append(time.time() - state.sent)
        return out

    def reset_stream(self) -> None:
        """Forget the stream's estimator state (called by :meth:`new_stream` for a new stream id)."""
        if self.state_estimator is not None:
            self.state_estimator.reset()

    def _stream_estimator(self, dt: float) -> StateEstimator:
        """The stream's state estimator at sample period ``dt`` (s): made at the first block, anew if dt changes."""
        from twin.physics.state_estimation import StateEstimator

        se = self.state_estimator
        if se is None or se.cfg.sample_period != dt:
            se = self.state_estimator = StateEstimator(self.cfg.replace(sample_period=dt), self.estimator_settings)
        return se

    def new_stream(self, stream: str) -> None:
        """Start serving stream id ``stream`` (the simulator's run): every per-stream state is reset here."""
        if self.seq.stream is not None:
            log.warning("state stream restarted: stream id %s after %s", stream, self.seq.stream)
        self.seq.reset(stream)
        self.reset_stream()

    def warm_up(self, n: int = 64) -> None:
        """One throw-away prediction (at the stationary roller angles), so the first live block does not pay for
        lazy initialisation; TwinError if the estimator takes no per-sample roller angles."""
        z = np.zeros((n, 2))
        angles = np.tile(self.cfg.roller_angles(), (n, 1))
        try:
            self.est.predict(self.cfg, z, z, z, z, z, roller_angles=angles)
            from twin.physics.state_estimation import StateEstimator

            probe = StateEstimator(self.cfg, self.estimator_settings)  # compile / load the estimator's kernels
            probe.update(Measurements(z, z, z, z, z), angles)
        except TypeError as exc:
            raise TwinError(f"the estimator cannot place the rollers of a turning bearing (predict(..., "
                            f"roller_angles=...) failed: {exc}); update twin.learn") from exc

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; keeps running while peers or the router come and go."""
        bid = self.bearing_id
        self.warm_up()
        with NodeRuntime(self.session, "infer", bid, self._info, subscribes=(wire.key("state", bid),),
                         publishes=("roller_loads", "ring_forces"), auth=self.auth,
                         cache_blocks=self.cache_blocks) as rt:
            inbox = rt.inbox(wire.key("state", bid))
            pub_loads, pub_rings = rt.publisher("roller_loads"), rt.publisher("ring_forces")
            log.info("serving model %s for Z = %d on %s", self.est.model_id, self.cfg.n_rollers,
                     wire.key("state", bid))
            stats_tick = Ticker(self.stats_period)
            while not stop.is_set():
                sample = inbox.get(timeout=0.1)
                if sample is not None:
                    out = self.handle(sample.payload.to_bytes(), attachment_of(sample))
                    if out is not None:
                        pub_loads.put(out[0], encoding=self.encoding)
                        pub_rings.put(out[1], encoding=self.encoding)
                if stats_tick.due():
                    st = self.stats()
                    log.info("%d blocks, %d samples, %.0f graphs/s in the model, lag p50 %.1f ms p99 %.1f ms, "
                             "rejected %d %s", st["blocks"], st["samples"], st["graphs_per_s"],
                             st["lag_p50_s"] * 1e3, st["lag_p99_s"] * 1e3, st["rejected_total"], st["rejected"])
