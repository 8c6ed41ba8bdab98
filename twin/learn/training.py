"""Training the learned bearing model: data loading, augmentation, loss, loop, checkpoint/resume.

Training samples are single time steps (ring states and roller angles -> contact and net forces),
drawn at random from the training splits of a ``twin dataset`` directory (train Z = 13, 14, 16: the
paper's stationary grid and, unless ``TrainConfig.rotating`` is off, the rotating set
``train_rotating``) plus an optional augmentation of the same roller counts only (Z = 15, 12, 18
stay unseen): extra simulated trajectories with random load levels and directions, and static states
with the outer ring at the origin and the inner ring displaced (the displacement-sweep regime),
whose truth comes from the physics contact law (:func:`twin.physics.simulator.observe`).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.learn.checkpoint import (
    load_checkpoint,
    optimizer_tensors,
    platform_info,
    resolve_dir,
    restore_optimizer,
    save_checkpoint,
)
from twin.learn.config import AugmentSpec, LossWeights, TrainConfig
from twin.learn.graph import GraphBatch, build_graph, edge_targets, node_targets
from twin.learn.metrics import load_metrics
from twin.learn.model import LearnedBearingModel, ModelOutput, fit_normalization, roller_outputs, save_model
from twin.physics.dataset import ROTATING_SPLIT, TRAIN_ROLLERS, read_manifest, select
from twin.physics.dynamics import STATE_SIZE
from twin.physics.profiles import LoadProfile
from twin.physics.simulator import observe, simulate
from twin.physics.trajectory import ARRAY_KEYS, load_state_arrays

#: arrays of a training sample: ring states (n, 2), roller angles (n, Z) rad, truth (N)
SAMPLE_KEYS = ("ir_pos", "ir_vel", "or_pos", "or_vel", "f_ext", "roller_angles", "contact_forces", "ir_force",
               "or_force")


@dataclass
class SampleSet:
    """Single-step samples of one bearing (float64 arrays, SI), see :data:`SAMPLE_KEYS`."""

    cfg: BearingConfig
    arrays: dict[str, np.ndarray]

    def __len__(self) -> int:
        """The number of samples."""
        return len(self.arrays["ir_pos"])

    def take(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The samples at ``idx`` (one array per key)."""
        return {k: v[idx] for k, v in self.arrays.items()}


def merge(sets: list[SampleSet]) -> dict[int, SampleSet]:
    """Concatenate sample sets per roller count."""
    by_z: dict[int, list[SampleSet]] = {}
    for s in sets:
        by_z.setdefault(s.cfg.n_rollers, []).append(s)
    out = {}
    for z, group in sorted(by_z.items()):
        out[z] = SampleSet(group[0].cfg, {k: np.concatenate([s.arrays[k] for s in group]) for k in SAMPLE_KEYS})
    return out


def load_trajectory_samples(path: Path) -> SampleSet:
    """Every sample of a trajectory .npz (states and truth)."""
    arrays, cfg = load_state_arrays(path, require=ARRAY_KEYS)
    return SampleSet(cfg, {k: arrays[k] for k in SAMPLE_KEYS})


def load_training_data(data: str | Path, val_loads: tuple[float, ...], rotating: bool = True
                       ) -> tuple[list[SampleSet], list[SampleSet], dict[str, Any]]:
    """Train and validation trajectories of the manifest's train split (Z = 13, 14, 16) and, with
    ``rotating``, its rotating set; trajectories at ``val_loads`` (N) are held out for validation. Also
    what was used: file names per split, the trajectories' profile and samples, and the rotating set's
    file count and speed range (for the model card)."""
    manifest = read_manifest(data)
    entries = select(manifest, ("train", ROTATING_SPLIT) if rotating else "train")
    if not select(manifest, "train"):
        raise TwinError(f"{data}: the manifest has no 'train' trajectories")
    profiles = sorted({str(e.get("profile", manifest.get("profile"))) for e in entries})
    lengths = sorted({int(e.get("samples", manifest.get("samples", 0))) for e in entries})
    train, val, used = [], [], {"train": [], "val": [], "profile": ", ".join(profiles),
                                "trajectory_samples": lengths[0] if len(lengths) == 1 else lengths}
    speeds = [float(e["speed_rpm"]) for e in entries if e["split"] == ROTATING_SPLIT]
    if speeds:
        used["rotating"] = {"split": ROTATING_SPLIT, "trajectories": len(speeds), "min_rpm": min(speeds),
                            "max_rpm": max(speeds)}
    for e in entries:
        s = load_trajectory_samples(Path(data) / e["file"])
        is_val = any(math.isclose(e["load"], v) for v in val_loads)
        (val if is_val else train).append(s)
        used["val" if is_val else "train"].append(e["file"])
    if not train:
        raise TwinError("every training trajectory is held out for validation; change --val-loads")
    return train, val, used


def make_augmentation(base: BearingConfig, spec: AugmentSpec, rollers: tuple[int, ...] = TRAIN_ROLLERS
                      ) -> list[SampleSet]:
    """Deterministic extra samples for the given roller counts (simulated and static states)."""
    rng = np.random.default_rng(spec.seed)
    out = []
    for z in rollers:
        cfg = base.replace(n_rollers=z)
        for _ in range(spec.trajectories):
            kind = str(rng.choice(["paper", "step", "ramp", "sine"]))
            f0 = float(rng.uniform(0.05, 1.0) * spec.max_load)
            prof = LoadProfile(kind, f0, period_samples=spec.samples, frequency=float(rng.uniform(50, 500)))
            f = prof.forces(0, spec.samples, cfg.sample_period)
            th = rng.uniform(0, 2 * np.pi)  # rotate the vertical profile to a random direction
            rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            traj = simulate(cfg, f @ rot.T)
            out.append(SampleSet(cfg, {k: getattr(traj, k) for k in SAMPLE_KEYS}))
        if spec.static_states:
            n = spec.static_states
            r = spec.static_range * np.sqrt(rng.uniform(0, 1, n))
            th = rng.uniform(0, 2 * np.pi, n)
            states = np.zeros((n, STATE_SIZE))
            states[:, 0], states[:, 1] = r * np.cos(th), r * np.sin(th)
            b = observe(cfg, states, np.zeros((n, 2)), np.zeros(n))
            out.append(SampleSet(cfg, {k: getattr(b, k) for k in SAMPLE_KEYS}))
    return out


def graph_and_targets(s: SampleSet, batch: dict[str, np.ndarray], feature_set: str
                      ) -> tuple[GraphBatch, torch.Tensor, torch.Tensor]:
    """Graphs of ``batch`` and their targets: edge forces (B, E, 2) and node forces (B, N, 2), N."""
    g = build_graph(s.cfg, batch["ir_pos"], batch["ir_vel"], batch["or_pos"], batch["or_vel"], batch["f_ext"],
                    feature_set, roller_angles=batch["roller_angles"])
    return g, edge_targets(g.topo, batch["contact_forces"]), node_targets(g.topo, batch["ir_force"],
                                                                          batch["or_force"])


def compute_loss(model: LearnedBearingModel, out: ModelOutput, g: GraphBatch, edge_t: torch.Tensor,
                 node_t: torch.Tensor, w: LossWeights) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted training loss (scalar tensor) and its parts; targets as from :func:`graph_and_targets`."""
    norm = model.norm
    edge_t, node_t = edge_t.float(), node_t.float()
    q_t = (edge_t * g.normals.float()).sum(-1)
    loaded = q_t > 1e-3 * norm.load_scale
    parts: dict[str, torch.Tensor] = {}
    if out.log_loads is not None:
        lo = loaded & (g.overlap > 0)
        parts["log_load"] = ((out.log_loads - torch.log(q_t.clamp_min(1e-30)))[lo] ** 2).mean() if lo.any() \
            else out.log_loads.sum() * 0
        err = ((out.edge_loads - q_t) / norm.load_scale) ** 2
        parts["edge"] = err[loaded].mean() if loaded.any() else err.mean()
    else:
        err = (((out.edge_forces - edge_t) / norm.edge_force_scale) ** 2).sum(-1)
        on = err[loaded].mean() if loaded.any() else err.new_zeros(())
        off = err[~loaded].mean() if (~loaded).any() else err.new_zeros(())
        parts["edge"] = on + off  # balanced: unloaded contacts are most edges
    scale = model.node_force_scale[torch.as_tensor(g.topo.node_type)][:, None]
    parts["node"] = (((out.node_forces - node_t) / scale) ** 2).sum(-1).mean()
    total = sum(getattr(w, k) * v for k, v in parts.items())
    return total, {k: float(v.detach()) for k, v in parts.items()}


class Trainer:
    """One training run of :class:`TrainConfig`: data, model, optimizer, validation and checkpoints."""

    def __init__(self, cfg: TrainConfig, progress: bool = True, command: str = ""):
        self.cfg = cfg
        self.command = command
        self.progress = progress
        self.out = Path(cfg.out)

    def _prepare(self) -> None:
        c = self.cfg
        torch.set_num_threads(c.threads)
        train, val, used = load_training_data(c.data, c.val_loads, c.rotating)
        base = train[0].cfg.replace(n_rollers=BearingConfig().n_rollers)
        aug = make_augmentation(base, c.augment) if (c.augment.trajectories or c.augment.static_states) else []
        self.base = base
        self.used = used
        self.train = merge(train + aug)
        self.val = merge(val) if val else {}
        self.n_train = {z: len(s) for z, s in self.train.items()}
        self.n_aug = sum(len(s) for s in aug)
        self.rng = np.random.default_rng(c.seed)
        torch.manual_seed(c.seed)
        stats = []
        for s in self.train.values():
            idx = self.rng.choice(len(s), size=min(len(s), 20000), replace=False)
            stats.append(graph_and_targets(s, s.take(idx), c.model.feature_set))
        self.norm = fit_normalization(stats)
        self.model = LearnedBearingModel(c.model, self.norm)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=c.lr)
        self.gamma = (c.lr_final / c.lr) ** (1.0 / max(c.steps, 1))
        self.sched = torch.optim.lr_scheduler.ExponentialLR(self.opt, self.gamma)
        vrng = np.random.default_rng(c.seed + 1)
        self.val_batches = []
        for s in self.val.values():
            idx = np.sort(vrng.choice(len(s), size=min(len(s), c.val_samples), replace=False))
            self.val_batches.append((s, s.take(idx)))
        self.step = 0
        self.best = float("inf")
        self.history: list[dict[str, Any]] = []

    def _batch(self):
        zs = list(self.train)
        p = np.array([self.n_train[z] for z in zs], dtype=float)
        z = zs[int(self.rng.choice(len(zs), p=p / p.sum()))]
        s = self.train[z]
        return graph_and_targets(s, s.take(self.rng.integers(0, len(s), self.cfg.batch_size)),
                                 self.cfg.model.feature_set)

    def validate(self) -> dict[str, float]:
        """Validation loss and roller-load errors (%) on the held-out trajectories; {} without any."""
        self.model.eval()
        losses, preds, truths = [], [], []
        with torch.inference_mode():
            for s, b in self.val_batches:
                g, et, nt = graph_and_targets(s, b, self.cfg.model.feature_set)
                out = self.model(g)
                loss, _ = compute_loss(self.model, out, g, et, nt, self.cfg.loss)
                losses.append(float(loss))
                preds.append(roller_outputs(g.topo, out, g.normals)[1].numpy().ravel())
                truths.append(np.linalg.norm(b["contact_forces"], axis=-1).ravel())
        self.model.train()
        if not losses:
            return {}
        m = load_metrics(np.concatenate(preds), np.concatenate(truths))
        return {"val_loss": float(np.mean(losses)),
                **{f"val_{k}": m[k] for k in ("loaded_median_pct", "loaded_p99_pct", "unloaded_max_pct")}}

    # -- checkpoints -------------------------------------------------------------------------
    def _meta(self) -> dict[str, Any]:
        return {"train_config": self.cfg.to_dict(), "step": self.step, "best": self.best,
                "normalization": asdict(self.norm), "history": self.history,
                "rng": self.rng.bit_generator.state}

    def save_state(self) -> None:
        """Write the resume checkpoint (weights, optimizer, scheduler, RNG states, history)."""
        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        opt_t, opt_meta = optimizer_tensors(self.opt)
        tensors.update(opt_t)
        tensors["torch_rng"] = torch.get_rng_state()
        save_checkpoint(self.out / "checkpoint", tensors, {**self._meta(), "optimizer": opt_meta,
                                                            "scheduler": self.sched.state_dict()}, stem="state")

    def load_state(self) -> None:
        """Restore the resume checkpoint; TwinError if its hyper-parameters differ from this run's."""
        tensors, meta = load_checkpoint(self.out / "checkpoint", stem="state")
        saved = TrainConfig.from_dict(meta["train_config"])
        mine = {k: v for k, v in self.cfg.to_dict().items() if k not in ("steps", "data", "out")}
        theirs = {k: v for k, v in saved.to_dict().items() if k not in ("steps", "data", "out")}
        if mine != theirs:
            diff = sorted(k for k in mine if mine[k] != theirs.get(k))
            raise TwinError(f"cannot resume: hyper-parameters differ from the checkpoint in {diff}")
        self.model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
        restore_optimizer(self.opt, tensors, meta["optimizer"])
        self.sched.load_state_dict(meta["scheduler"])
        torch.set_rng_state(tensors["torch_rng"])
        self.rng.bit_generator.state = meta["rng"]
        self.step, self.best, self.history = int(meta["step"]), float(meta["best"]), list(meta["history"])

    def card(self, wall: float) -> dict[str, Any]:
        """The model card stored in model.json: run, data, platform and last validation (``wall`` in s)."""
        return {"model": asdict(self.cfg.model), "train_config": self.cfg.to_dict(), "train_command": self.command,
                "training_data": {"dataset": str(self.cfg.data), "trajectories": self.used["train"],
                                  "validation": self.used["val"], "augmentation": asdict(self.cfg.augment),
                                  "profile": self.used["profile"],
                                  "trajectory_samples": self.used["trajectory_samples"],
                                  **({"rotating": self.used["rotating"]} if "rotating" in self.used else {}),
                                  "augmentation_samples": self.n_aug,
                                  "samples_per_z": {str(k): v for k, v in self.n_train.items()}},
                "steps": self.step, "train_seconds": round(wall, 1), "threads": self.cfg.threads,
                "platform": platform_info(),
                "parameters": sum(p.numel() for p in self.model.parameters()),
                "validation": self.history[-1] if self.history else {}}

    def run(self, resume: bool = False, until: int | None = None) -> dict[str, Any]:
        """Train to ``cfg.steps`` (from the checkpoint if ``resume``); ``until`` stops early at that
        step with a resumable checkpoint, as an interruption would.

        Deterministic kernels are on while training (the gradient of the gather otherwise accumulates
        in a varying order), so a seed reproduces a run and a resumed run equals an uninterrupted one.
        """
        previous = torch.are_deterministic_algorithms_enabled()
        torch.use_deterministic_algorithms(True)
        try:
            return self._run(resume, until)
        finally:
            torch.use_deterministic_algorithms(previous)

    def _run(self, resume: bool, until: int | None) -> dict[str, Any]:
        c = self.cfg
        if resume:
            resolve_dir(self.out / "checkpoint", stem="state")  # fail before the data is loaded
        self._prepare()
        if resume:
            self.load_state()
        stop = c.steps if until is None else min(until, c.steps)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(c.to_dict(), indent=2) + "\n", encoding="utf-8")
        t_start = time.perf_counter()
        wall0 = sum(h.get("seconds", 0.0) for h in self.history[-1:])
        bar = tqdm(total=c.steps, initial=self.step, desc="training", unit="step", disable=not self.progress)
        t_last, seen, ema = time.perf_counter(), 0, None
        if self.step == 0:  # the untrained baseline, so the log shows what training achieved
            self.history.append({"step": 0, **self.validate(), "seconds": 0.0})
        self.model.train()
        while self.step < stop:
            g, et, nt = self._batch()
            out = self.model(g)
            loss, parts = compute_loss(self.model, out, g, et, nt, c.loss)
            if not torch.isfinite(loss):
                raise TwinError(f"training diverged at step {self.step} (loss {float(loss)}); lower --lr")
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            self.sched.step()
            self.step += 1
            seen += c.batch_size
            lv = float(loss.detach())
            ema = lv if ema is None else 0.98 * ema + 0.02 * lv
            now = time.perf_counter()
            if now - t_last > 1.0 or self.step == c.steps:
                bar.set_postfix(loss=f"{ema:.3g}", lr=f"{self.sched.get_last_lr()[0]:.2e}",
                                samples_s=f"{seen / (now - t_last):.0f}")
                t_last, seen = now, 0
            bar.update(1)
            if self.step % c.val_every == 0 or self.step == c.steps:
                v = self.validate()
                rec = {"step": self.step, "train_loss": ema, **parts, **v,
                       "seconds": wall0 + time.perf_counter() - t_start}
                self.history.append(rec)
                with (self.out / "log.jsonl").open("a", encoding="utf-8") as fh:
                    fh.write(json.dumps(rec) + "\n")
                key = v.get("val_loss", ema)
                if key < self.best:
                    self.best = key
                    save_model(self.model, self.out / "model", self.base, self.card(rec["seconds"]))
            if self.step % c.checkpoint_every == 0 or self.step == stop:
                self.save_state()
        bar.close()
        wall = wall0 + time.perf_counter() - t_start
        if not (self.out / "model" / "model.json").exists():
            save_model(self.model, self.out / "model", self.base, self.card(wall))
        return {"steps": self.step, "seconds": wall, "best": self.best, "last": self.history[-1]}
