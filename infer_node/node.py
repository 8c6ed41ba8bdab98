"""The inference node: state blocks in, GNN roller loads and ring forces out, bad input counted.

One bearing (``bearing_id``, its configuration from the node's flags) or a fleet (``select``, a key-expression
selector such as ``twin/state/**``): then each bearing's configuration is learned from its simulator's
``twin/info/<id>`` (:class:`twin.service.fleet.ConfigDirectory`), the blocks of every bearing that are due at once
go through one model call, and each bearing is answered on its own keys. What the node keeps per bearing is one
:class:`BearingStream`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Iterable
from contextlib import ExitStack
from typing import Any, Protocol

import numpy as np
import zenoh

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.service import defaults, fleet, wire, zenoh_io
from twin.service.node import NodeRuntime, Ticker
from twin.service.stream import RESTART_SILENCE_S, SEQ_WINDOW, Rejects, SeqTracker

log = logging.getLogger("twin.infer")

#: most state blocks taken from the inbox into one model call (at most one per bearing: see InferNode.next_batch)
MAX_BATCH_BLOCKS = 256
#: a fleet node serves at most this many bearing ids (more is ``too_many_bearings``: ids cost memory)
MAX_BEARINGS = 1024
#: blocks of a bearing whose configuration is not known yet are held (at most HOLD_BLOCKS, for HOLD_S s) until its
#: simulator answers, then served; older or more are refused as ``unknown_config``
HOLD_BLOCKS = 32
HOLD_S = 2.0
#: the most payload bytes held over all bearings (ids cost nothing to invent): beyond it a block is refused at once
HOLD_BYTES = 64 * 1024 * 1024
#: latencies kept per bearing and per node for the percentiles (s)
LATENCY_WINDOW = 1000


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


@functools.lru_cache(maxsize=MAX_BEARINGS)
def model_key(cfg: BearingConfig) -> BearingConfig:
    """The configuration as an estimator sees it (the sample period and the integrator step do not change a
    prediction from ring states): bearings with equal keys share one model call."""
    return dataclasses.replace(cfg, sample_period=BearingConfig.sample_period,
                               integrator_step=BearingConfig.integrator_step)


class BearingStream:
    """What the inference node keeps per bearing: its configuration (None until learned), sequence tracker,
    rejects, counters, latencies and the blocks held while its configuration is unknown.

    :meth:`admit` is the per-message check (the wire contract against this bearing's configuration, then the
    stream's history); a per-stream hook (authentication, an estimator state) belongs here.
    """

    def __init__(self, bearing_id: str, cfg: BearingConfig | None, node_rejects: Rejects, *,
                 max_block: int = wire.NODE_MAX_BLOCK, seq_window: int = SEQ_WINDOW,
                 restart_silence: float = RESTART_SILENCE_S, sample_period: float | None = None):
        self.bearing_id, self.cfg = bearing_id, cfg
        self.max_block = max_block
        #: the configured sample period (s); else the configuration's once learned, else the stream's first block's
        self.sample_period = sample_period
        self.seq = SeqTracker(window=seq_window, restart_silence=restart_silence)
        self.counts: dict[str, int] = {}  # rejects of this bearing per reason (the node's Rejects counts them all)
        self._node_rejects = node_rejects
        self.blocks = 0
        self.samples = 0
        self.predict_s = 0.0  # this bearing's share of the model time (s)
        self.latency: deque[float] = deque(maxlen=LATENCY_WINDOW)  # s from state sent to predictions published
        self.held: deque[tuple[float, bytes]] = deque()  # (monotonic arrival, payload) while cfg is None
        self.started = time.time()

    def reject(self, reason: str, detail: str) -> None:
        """Count one reject of this bearing (one of :data:`twin.service.wire.REASONS`), also in the node's total."""
        self._node_rejects.add(reason, f"{self.bearing_id}: {detail}")
        self.counts[reason] = self.counts.get(reason, 0) + 1

    def admit(self, payload: bytes) -> wire.Message | None:
        """The decoded state block if it fits this bearing and its stream, else None (counted by reason)."""
        assert self.cfg is not None, "admit() needs the bearing's configuration"
        dt = self.sample_period
        try:
            # the roller count, the sample period, the block limit and roller angles = the configuration's turned
            # by the cage angle, checked here; seq and t0 against the stream's history by the tracker
            state = wire.decode(payload, kind="state", n_rollers=self.cfg.n_rollers, bearing_id=self.bearing_id,
                                dt=dt, max_n=self.max_block)
            restarts, suspect = self.seq.restarts, self.seq.suspect_restarts
            gap = self.seq.accept_message(state)
            if self.seq.suspect_restarts != suspect:
                self.reject("suspect_restart", f"seq {state.seq} continues the stream: the restart before it was "
                                               "forged and is taken back")
        except wire.WireError as exc:
            self.reject(exc.reason, str(exc))
            return None
        if gap:
            log.warning("%s: %d state block(s) missing before seq %d", self.bearing_id, gap, state.seq)
        if self.seq.restarts > restarts:
            log.warning("%s: state stream restarted (seq back to 0)", self.bearing_id)
        return state

    def hold(self, payload: bytes, now: float, room: int = HOLD_BYTES) -> None:
        """Keep a block until the configuration is known; refuse (``unknown_config``) what is too old or too many,
        and the block itself when it needs more than ``room`` bytes (what the node may still hold)."""
        if len(payload) > room:
            self.reject("unknown_config", f"no configuration from the simulator (twin/info/{self.bearing_id}) yet "
                                          "and no room to hold the block; refused")
            return
        self.held.append((now, payload))
        self.expire(now)

    @property
    def held_bytes(self) -> int:
        """Payload bytes held."""
        return sum(len(p) for _, p in self.held)

    def expire(self, now: float) -> None:
        """Refuse (``unknown_config``) the held blocks beyond :data:`HOLD_BLOCKS` or older than :data:`HOLD_S`."""
        while self.held and (len(self.held) > HOLD_BLOCKS or now - self.held[0][0] > HOLD_S):
            self.held.popleft()
            self.reject("unknown_config", f"no configuration from the simulator (twin/info/{self.bearing_id}) "
                                          f"within {HOLD_S:g} s / {HOLD_BLOCKS} blocks; block refused")

    def served(self, state: wire.Message, predict_s: float, now: float) -> None:
        """Count one answered block and its latency."""
        self.blocks += 1
        self.samples += state.n
        self.predict_s += predict_s
        if state.sent is not None:
            self.latency.append(now - state.sent)

    def stats(self) -> dict[str, Any]:
        """This bearing's counters (the single-bearing node's keys: blocks, samples, latency percentiles (s),
        rejects, missed blocks, restarts, uptime (s)) and whether its configuration is known."""
        lat = np.array(self.latency) if self.latency else np.zeros(1)
        return {"blocks": self.blocks, "samples": self.samples, "last_seq": self.seq.last,
                "graphs_per_s": self.samples / self.predict_s if self.predict_s > 0 else 0.0,
                "lag_p50_s": float(np.percentile(lat, 50)), "lag_p99_s": float(np.percentile(lat, 99)),
                "lag_last_s": float(lat[-1]), "rejected": dict(self.counts),
                "rejected_total": sum(self.counts.values()), "missed_blocks": self.seq.missed,
                "restarts": self.seq.restarts, "configured": self.cfg is not None, "held": len(self.held),
                "uptime_s": time.time() - self.started}


class InferNode:
    """Batch predictions for state blocks, answered on roller_loads and ring_forces with each block's seq.

    Single bearing (``select`` None): ``twin/state/<bearing_id>`` with the configuration ``cfg``. Fleet
    (``select``, e.g. ``twin/state/**``): every bearing the selector covers, each with the configuration its
    simulator states (held blocks see :class:`BearingStream`); the node announces itself as
    ``twin/alive/<bearing_id>/infer`` and, per bearing it serves, ``twin/alive/<id>/infer`` with a
    ``twin/info/<id>`` reply of that bearing's counters.

    One model call takes at most one block of each bearing (those waiting at once, concatenated per
    :func:`model_key`); each sample's graph is built at its own roller angles. The node never stops on bad
    input: every payload that breaks the wire contract, repeats or reorders ``seq``, or makes the model fail is
    counted by reason, logged, and skipped.
    """

    def __init__(self, session: zenoh.Session, cfg: BearingConfig | None, estimator: Estimator,
                 bearing_id: str = defaults.BEARING_ID, stats_period: float = 5.0,
                 max_block: int = wire.NODE_MAX_BLOCK, restart_silence: float = RESTART_SILENCE_S,
                 seq_window: int = SEQ_WINDOW, sample_period: float | None = None, select: str | None = None,
                 max_bearings: int = MAX_BEARINGS):
        if select is None and cfg is None:
            raise TwinError("a single-bearing inference node needs the bearing's configuration")
        self.session, self.cfg, self.est, self.bearing_id = session, cfg, estimator, bearing_id
        self.select = None if select is None else fleet.check_selector(select)
        self.stats_period = stats_period
        self.max_block, self.max_bearings = max_block, max_bearings
        #: the stream's sample period when configured (else each stream's first block sets it, see SeqTracker)
        self.sample_period = sample_period
        self._stream_args = {"max_block": max_block, "seq_window": seq_window, "restart_silence": restart_silence}
        self.rejects = Rejects(log)  # every reject of the node (each bearing's also in its BearingStream.counts)
        self.streams: dict[str, BearingStream] = {}
        self.directory = fleet.ConfigDirectory(session if select is not None else None, accept=self._covers)
        if select is None:
            self.streams[bearing_id] = BearingStream(bearing_id, cfg, self.rejects, sample_period=sample_period,
                                                     **self._stream_args)
        self.blocks = 0
        self.samples = 0
        self.calls = 0  # model calls
        self.predict_s = 0.0  # time inside the model
        self._latency: deque[float] = deque(maxlen=LATENCY_WINDOW)  # s from state sent to predictions published
        self._lock = threading.Lock()
        self._carry: deque[tuple[str, bytes]] = deque()  # a sample taken from the inbox for the next batch
        self.started = time.time()

    def _covers(self, bearing_id: str) -> bool:
        return self.select is not None and zenoh.KeyExpr(self.select).intersects(
            zenoh.KeyExpr(wire.key("state", bearing_id)))

    @property
    def seq(self) -> SeqTracker:
        """The single bearing's sequence tracker."""
        return self.streams[self.bearing_id].seq

    # -- statistics -----------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Live counters of the whole node: blocks, samples, model throughput (graphs/s), latency percentiles (s),
        rejects, missed blocks and restarts (summed over bearings), model calls, bearings served, uptime (s)."""
        with self._lock:
            lat = np.array(self._latency) if self._latency else np.zeros(1)
            streams = list(self.streams.values())
            return {"blocks": self.blocks, "samples": self.samples,
                    "last_seq": streams[0].seq.last if len(streams) == 1 else None,
                    "graphs_per_s": self.samples / self.predict_s if self.predict_s > 0 else 0.0,
                    "lag_p50_s": float(np.percentile(lat, 50)), "lag_p99_s": float(np.percentile(lat, 99)),
                    "lag_last_s": float(lat[-1]), "rejected": dict(self.rejects.counts),
                    "rejected_total": self.rejects.total, "missed_blocks": sum(s.seq.missed for s in streams),
                    "restarts": sum(s.seq.restarts for s in streams), "model_calls": self.calls,
                    "bearings": sorted(b for b, s in self.streams.items() if s.cfg is not None),
                    "uptime_s": time.time() - self.started}

    def bearing_stats(self, bearing_id: str) -> dict[str, Any]:
        """One bearing's counters (:meth:`BearingStream.stats`)."""
        with self._lock:
            return self.streams[bearing_id].stats()

    def _info(self) -> bytes:
        return wire.info_payload("infer", self.bearing_id, self.cfg or BearingConfig(), self.est.card, self.stats())

    def _bearing_info(self, bearing_id: str) -> bytes:
        st = self.streams[bearing_id]
        return wire.info_payload("infer", bearing_id, st.cfg or BearingConfig(), self.est.card,
                                 self.bearing_stats(bearing_id))

    # -- processing -----------------------------------------------------------------
    def handle(self, payload: bytes, key_expr: str | None = None) -> tuple[bytes, bytes] | None:
        """Encoded (roller_loads, ring_forces) answering one state payload (on ``key_expr``, default the single
        bearing's key), or None if rejected or held (any unexpected exception is counted as ``internal_error``)."""
        out = self.handle_batch([(key_expr or wire.key("state", self.bearing_id), payload)])
        return (out[0][1], out[0][2]) if out else None

    def handle_batch(self, items: Iterable[tuple[str, bytes]]) -> list[tuple[str, bytes, bytes]]:
        """(bearing id, roller_loads, ring_forces) payloads answering the admitted ones of ``items`` ((key,
        payload) pairs), in their order; one model call per :func:`model_key` group."""
        admitted: list[tuple[BearingStream, wire.Message]] = []
        now = time.monotonic()
        for key_expr, payload in items:
            try:
                got = self._admit(key_expr, payload, now)
            except Exception as exc:  # noqa: BLE001  # no message may stop the node
                with self._lock:
                    self.rejects.internal(exc, "the state handler")
                continue
            if got is not None:
                admitted.append(got)
        groups: dict[BearingConfig, list[int]] = {}
        for i, (stream, _) in enumerate(admitted):
            assert stream.cfg is not None
            groups.setdefault(model_key(stream.cfg), []).append(i)
        answers: dict[int, tuple[bytes, bytes]] = {}
        for idx in groups.values():
            answers.update(self._predict([admitted[i] for i in idx], idx))
        return [(admitted[i][0].bearing_id, *answers[i]) for i in sorted(answers)]

    def _admit(self, key_expr: str, payload: bytes, now: float) -> tuple[BearingStream, wire.Message] | None:
        if self.select is None:
            stream = self.streams[self.bearing_id]  # a message for another bearing is wrong_bearing in admit
        else:
            try:
                bid = fleet.bearing_of_key(key_expr)
            except wire.WireError as exc:
                with self._lock:
                    self.rejects.add(exc.reason, str(exc))
                return None
            stream = self.streams.get(bid)
            if stream is None:
                if len(self.streams) >= self.max_bearings:
                    with self._lock:
                        self.rejects.add("too_many_bearings", f"{bid}: this node serves {self.max_bearings} "
                                                              "bearings already")
                    return None
                stream = BearingStream(bid, None, self.rejects, sample_period=self.sample_period,
                                       **self._stream_args)  # the configuration is taken below
                with self._lock:
                    self.streams[bid] = stream
            cfg = self.directory.get(bid)  # a restarted simulator may state another configuration
            if cfg is None and stream.cfg is None:
                with self._lock:
                    room = HOLD_BYTES - sum(s.held_bytes for s in self.streams.values())
                    stream.hold(payload, now, room)
                self.directory.request(bid)
                return None
            if cfg is not None and cfg != stream.cfg:
                stream.cfg = cfg
                if self.sample_period is None:
                    stream.sample_period = cfg.sample_period  # the simulator's stated rate
        with self._lock:
            state = stream.admit(payload)
        return None if state is None else (stream, state)

    def _predict(self, group: list[tuple[BearingStream, wire.Message]],
                 idx: list[int]) -> dict[int, tuple[bytes, bytes]]:
        """One model call over the group's concatenated samples, split back per block; if it fails, each block of a
        larger group alone (so one bad block costs only itself)."""
        cfg = group[0][0].cfg
        assert cfg is not None
        t = time.perf_counter()
        try:
            cat = {k: np.concatenate([s[k] for _, s in group]) if len(group) > 1 else group[0][1][k]
                   for k in ("ir_pos", "ir_vel", "or_pos", "or_vel", "f_ext", "roller_angles")}
            pred = self.est.predict(cfg, cat["ir_pos"], cat["ir_vel"], cat["or_pos"], cat["or_vel"], cat["f_ext"],
                                    roller_angles=cat["roller_angles"])
            dt = time.perf_counter() - t
            out = {}
            lo = 0
            sent = time.time()
            for i, (_, state) in zip(idx, group, strict=True):
                part = _slice(pred, lo, lo + state.n)
                lo += state.n
                loads, rings = wire.prediction_messages(state, part, self.est.model_id, sent=sent)
                out[i] = (wire.encode(loads), wire.encode(rings))
        except (ValueError, RuntimeError) as exc:  # TwinError from the model or the encoder, torch errors
            if len(group) > 1:
                return {k: v for one, i in zip(group, idx, strict=True) for k, v in self._predict([one], [i]).items()}
            with self._lock:
                group[0][0].reject("model_error", str(exc))
            return {}
        except Exception as exc:  # noqa: BLE001  # no message may stop the node
            if len(group) > 1:
                return {k: v for one, i in zip(group, idx, strict=True) for k, v in self._predict([one], [i]).items()}
            with self._lock:
                group[0][0].counts["internal_error"] = group[0][0].counts.get("internal_error", 0) + 1
                self.rejects.internal(exc, "the state handler")
            return {}
        now = time.time()
        n_total = sum(s.n for _, s in group)
        with self._lock:
            self.calls += 1
            self.blocks += len(group)
            self.samples += n_total
            self.predict_s += dt
            for stream, state in group:
                stream.served(state, dt * state.n / n_total, now)
                if state.sent is not None:
                    self._latency.append(now - state.sent)
        return out

    def warm_up(self, n: int = 64) -> None:
        """One throw-away prediction (at the stationary roller angles), so the first live block does not pay for
        lazy initialisation; TwinError if the estimator takes no per-sample roller angles."""
        cfg = self.cfg or BearingConfig()
        z = np.zeros((n, 2))
        angles = np.tile(cfg.roller_angles(), (n, 1))
        try:
            self.est.predict(cfg, z, z, z, z, z, roller_angles=angles)
        except TypeError as exc:
            raise TwinError(f"the estimator cannot place the rollers of a turning bearing (predict(..., "
                            f"roller_angles=...) failed: {exc}); update twin.learn") from exc

    def next_batch(self, inbox: zenoh_io.Inbox, timeout: float = 0.1) -> list[tuple[str, bytes]]:
        """The (key, payload) samples waiting now, at most one per bearing and :data:`MAX_BATCH_BLOCKS` (a second
        block of a bearing starts the next batch, so each block is answered in its stream's order); waits up to
        ``timeout`` s for the first."""
        batch: list[tuple[str, bytes]] = []
        if self._carry:
            batch.append(self._carry.popleft())
        else:
            smp = inbox.get(timeout=timeout)
            if smp is None:
                return batch
            batch.append((str(smp.key_expr), smp.payload.to_bytes()))
        seen = {batch[0][0]}
        while len(batch) < MAX_BATCH_BLOCKS:
            smp = inbox.get(timeout=0)
            if smp is None:
                break
            item = (str(smp.key_expr), smp.payload.to_bytes())
            if item[0] in seen:
                self._carry.append(item)
                break
            seen.add(item[0])
            batch.append(item)
        return batch

    def _released(self) -> list[tuple[str, bytes]]:
        """The held blocks of bearings whose configuration has arrived, oldest first (fleet mode)."""
        out: list[tuple[str, bytes]] = []
        now = time.monotonic()
        with self._lock:
            waiting = [s for s in self.streams.values() if s.cfg is None]
        for s in waiting:
            cfg = self.directory.get(s.bearing_id)
            with self._lock:
                if cfg is None:
                    s.expire(now)
                    if s.held:
                        self.directory.request(s.bearing_id)  # again (rate-limited): a query may find no queryable yet
                    continue
                out += [(wire.key("state", s.bearing_id), p) for _, p in s.held]  # _admit takes the cfg
                s.held.clear()
        return out

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; keeps running while peers or the router come and go."""
        bid = self.bearing_id
        self.warm_up()
        selector = self.select or wire.key("state", bid)
        publishes = () if self.select is not None else ("roller_loads", "ring_forces")
        with ExitStack() as stack:
            rt = stack.enter_context(NodeRuntime(self.session, "infer", bid, self._info, subscribes=(selector,),
                                                 publishes=publishes))
            if self.select is not None:
                stack.enter_context(self.directory)
            pubs: dict[str, tuple[zenoh.Publisher, zenoh.Publisher]] = {}
            if self.select is None:
                pubs[bid] = (rt.publisher("roller_loads"), rt.publisher("ring_forces"))
            inbox = rt.inbox(selector)
            log.info("serving model %s on %s%s", self.est.model_id, selector,
                     "" if self.select else f" for Z = {self.cfg.n_rollers if self.cfg else '?'}")
            stats_tick = Ticker(self.stats_period)
            while not stop.is_set():
                batch = self.next_batch(inbox)
                if self.select is not None:
                    batch = self._released() + batch
                for b, loads, rings in self.handle_batch(batch):
                    if b not in pubs:
                        pubs[b] = self._declare_bearing(stack, b)
                    pubs[b][0].put(loads)
                    pubs[b][1].put(rings)
                if stats_tick.due():
                    st = self.stats()
                    log.info("%d blocks of %d bearing(s) in %d model calls, %d samples, %.0f graphs/s in the model, "
                             "lag p50 %.1f ms p99 %.1f ms, rejected %d %s", st["blocks"], len(st["bearings"]),
                             st["model_calls"], st["samples"], st["graphs_per_s"], st["lag_p50_s"] * 1e3,
                             st["lag_p99_s"] * 1e3, st["rejected_total"], st["rejected"])

    def _declare_bearing(self, stack: ExitStack, bearing_id: str) -> tuple[zenoh.Publisher, zenoh.Publisher]:
        """A fleet bearing's publishers, liveliness token and info queryable (undeclared when the node stops)."""
        pubs = tuple(zenoh_io.reliable_publisher(self.session, wire.key(k, bearing_id)) for k in wire.PREDICTION_KINDS)
        for p in pubs:
            stack.callback(p.undeclare)
        token = self.session.liveliness().declare_token(wire.liveliness_key("infer", bearing_id))
        stack.callback(token.undeclare)
        queryable = zenoh_io.serve_info(self.session, bearing_id, lambda: self._bearing_info(bearing_id))
        stack.callback(queryable.undeclare)
        log.info("serving bearing %s", bearing_id)
        return pubs[0], pubs[1]


def _slice(pred: Any, lo: int, hi: int) -> _Part:
    """Samples ``lo:hi`` of a prediction (its four arrays)."""
    return _Part(pred.roller_loads[lo:hi], pred.contact_forces[lo:hi], pred.ir_force[lo:hi], pred.or_force[lo:hi])


@dataclasses.dataclass
class _Part:
    """A prediction's samples (what :func:`twin.service.wire.prediction_messages` reads)."""

    roller_loads: np.ndarray
    contact_forces: np.ndarray
    ir_force: np.ndarray
    or_force: np.ndarray
