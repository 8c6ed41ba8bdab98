"""Figures and the model card of an evaluation: the one module of twin.learn that imports matplotlib.

:func:`plot_all` draws the paper's figures from a :class:`twin.learn.metrics.Evaluation`.
:func:`write_model_card` stores the metrics in a model's ``model.json`` card and writes
``MODEL_CARD.md`` from that JSON alone (:func:`model_card`): what training recorded (data, roller
counts, hyper-parameters, platform, notes) and what the evaluation measured.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure  # renders PNG with the Agg canvas, no pyplot/global backend state

from twin.config import BearingConfig
from twin.learn.checkpoint import resolve_dir
from twin.learn.estimator import FREE_FIELDS, model_path
from twin.learn.metrics import GOALS, UNLOADED_ROLLER, DiagnosisResult, Evaluation, residual_spectrum, windows
from twin.physics.contact import CONTACT_EXPONENT, LOADED_FRACTION


def _windows_plot(path: Path, title: str, rows: list[tuple[str, np.ndarray, np.ndarray | None]], t_ms: np.ndarray,
                  ylabel: str) -> None:
    """One row of panels per (label, truth, prediction or None), one column per window of :func:`windows`."""
    wins = windows(len(t_ms))
    fig = Figure(figsize=(11, 3.2 * len(rows)))
    axes = fig.subplots(len(rows), len(wins), squeeze=False)
    for r, (label, truth, pred) in enumerate(rows):
        for c, (lo, hi) in enumerate(wins):
            ax = axes[r][c]
            s = slice(lo, min(hi, len(t_ms)))
            if pred is None:
                ax.plot(t_ms[s], truth[s], color="C3", lw=1.2)
            else:
                ax.plot(t_ms[s], truth[s], color="k", lw=2.0, label="simulated")
                ax.plot(t_ms[s], pred[s], color="C1", lw=1.2, ls="--", label="GNN")
                ax.legend(loc="best", fontsize=8)
            ax.set_title(f"{label}, samples {lo}-{hi}", fontsize=9)
            ax.set_xlabel("time (ms)")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_rotating(path: Path, ev: Evaluation) -> None:
    """The turning bearings: the top roller's load (truth and GNN) and its percent error over time, one
    column per case; the roller passes through the loaded zone once per cage revolution."""
    cases = list(ev.rotating.items())
    fig = Figure(figsize=(5.5 * len(cases), 6.4))
    axes = fig.subplots(2, len(cases), squeeze=False)
    for c, (name, (traj, pred)) in enumerate(cases):
        top = traj.config.top_roller()
        t_ms = traj.t * 1e3
        q, qp = traj.roller_loads[:, top], pred.roller_loads[:, top]
        m = ev.metrics["rotating"][name]
        a1, a2 = axes[0][c], axes[1][c]
        a1.plot(t_ms, q, color="k", lw=2.0, label="simulated")
        a1.plot(t_ms, qp, color="C1", lw=1.0, ls="--", label="GNN")
        rpm = traj.shaft_speed / (2 * np.pi / 60)
        a1b = a1.twinx()
        a1b.plot(t_ms, rpm, color="C0", lw=0.8, alpha=0.6)
        a1b.set_ylim(0, 1.1 * max(float(rpm.max()), 1.0))
        a1b.set_ylabel("shaft speed (rpm)", color="C0")
        a1.set_title(f"{name}: roller {top} load", fontsize=9)
        a1.set_ylabel("load (N)")
        a1.legend(loc="upper left", fontsize=8)
        loaded = q > 0.01 * traj.roller_loads.max()
        err = np.where(loaded, 100 * (qp - q) / np.where(loaded, q, 1.0), np.nan)
        a2.plot(t_ms, err, color="C3", lw=0.8)
        a2.set_title(f"roller {top} error where loaded (all rollers: median {m['loaded_median_pct']:.3g} %, "
                     f"p99 {m['loaded_p99_pct']:.3g} %)", fontsize=9)
        a2.set_ylabel("error (%)")
        for ax in (a1, a2):
            ax.set_xlabel("time (ms)")
            ax.grid(alpha=0.3)
    fig.suptitle(f"Turning bearings never trained on (Z = 15, paper profile; {ev.metrics['model_id']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_diagnosis(path: Path, d: DiagnosisResult, model_id: str) -> None:
    """One diagnosis case: the outer and inner ring's vertical residual (true minus predicted net force)
    over time, with and without the dent, and its amplitude spectrum (log scale, so the healthy bearing's
    floor shows) with BPFO and BPFI and their harmonics marked."""
    c, fr = d.case, d.frequencies()
    lo = d.start
    t_ms = d.traj.t[lo:] * 1e3
    fig = Figure(figsize=(12, 7.6))
    axes = fig.subplots(2, 2)
    fmax = 4.5 * max(fr["bpfo_hz"], fr["bpfi_hz"])
    for col, (ring, label) in enumerate((("or", "outer ring"), ("ir", "inner ring"))):
        ax, sx = axes[0][col], axes[1][col]
        r, h = d.residual(ring)[lo:, 1], d.residual(ring, healthy=True)[lo:, 1]
        rms = (float(np.sqrt(np.mean(r ** 2))), float(np.sqrt(np.mean(h ** 2))))
        ax.plot(t_ms, r, color="C3", lw=0.8, label=f"{c.kind} race dent (RMS {rms[0]:.3g} N)")
        ax.plot(t_ms, h, color="k", lw=1.0, label=f"healthy bearing (RMS {rms[1]:.2g} N)")
        ax.set_title(f"{label}: residual F_y (true - GNN)", fontsize=9)
        ax.set_xlabel("time (ms)")
        ax.set_ylabel("residual (N)")
        ax.legend(loc="lower right" if ring == "or" else "upper right", fontsize=8)
        f, amp = residual_spectrum(r, d.traj.config.sample_period)
        _, amp_h = residual_spectrum(h, d.traj.config.sample_period)
        keep = (f > 0) & (f <= fmax)
        sx.semilogy(f[keep], amp[keep], color="C3", lw=1.0, label=f"{c.kind} race dent")
        sx.semilogy(f[keep], amp_h[keep], color="k", lw=0.8, label="healthy bearing")
        floor = max(float(np.percentile(amp_h[keep], 5)) * 0.3, 1e-4)
        top = float(amp[keep].max()) * 3
        sx.set_ylim(floor, top * 4)
        for name, key, color, y in (("BPFO", "bpfo_hz", "C0", top * 1.6), ("BPFI", "bpfi_hz", "C2", top * 0.8)):
            k = 1
            while k * fr[key] <= fmax:
                x = k * fr[key]
                sx.axvline(x, color=color, ls="--", lw=1.0 if k == 1 else 0.6, alpha=0.8)
                sx.text(x, y, name if k == 1 else f"{k}x", color=color, fontsize=7, ha="center", va="bottom")
                k += 1
        sx.set_xlim(0, fmax)
        sx.set_title(f"{label}: spectrum of the residual (Hann, {f[1] - f[0]:.1f} Hz resolution)", fontsize=9)
        sx.set_xlabel("frequency (Hz)")
        sx.set_ylabel("amplitude (N)")
        sx.legend(loc="lower right", fontsize=8)
        for a in (ax, sx):
            a.grid(alpha=0.3)
    where = f"at {np.degrees(c.angle):g} deg" + (" at t = 0, turning with the shaft" if c.kind == "inner" else "")
    fig.suptitle(f"Diagnosis residual: {c.kind} race dent, {c.length * 1e3:g} mm long, {c.depth * 1e6:g} um deep, "
                 f"{where}; Z = {c.n_rollers}, {c.load / 1000:g} kN, {c.rpm:g} rpm\n"
                 f"f_i = {fr['f_i_hz']:.1f} Hz, f_c = {fr['f_c_hz']:.2f} Hz, BPFO = Z f_c = {fr['bpfo_hz']:.1f} Hz, "
                 f"BPFI = Z (f_i - f_c) = {fr['bpfi_hz']:.1f} Hz\n"
                 f"the model ({model_id}) predicts the healthy bearing's forces from the measured ring motion; "
                 "the residual is what it cannot explain", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_all(out: str | Path, ev: Evaluation) -> list[Path]:
    """Write the paper's figures of the test case and the sweep, the turning bearings' and the diagnosis
    residuals' as PNG into ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    test, pred, sweep, model_id = ev.test, ev.pred, ev.sweep, ev.metrics["model_id"]
    t_ms = test.t * 1e3
    top, bottom = test.config.top_roller(), UNLOADED_ROLLER
    paths = [out / "roller_loads.png", out / f"roller{top}_error.png", out / "ring_forces.png",
             out / "displacement_sweep.png"]
    _windows_plot(paths[0], f"Roller loads, Z = {test.n_rollers}, test case ({model_id})",
                  [(f"roller {top} (top, loaded)", test.roller_loads[:, top], pred.roller_loads[:, top]),
                   (f"roller {bottom} (bottom, unloaded)", test.roller_loads[:, bottom],
                    pred.roller_loads[:, bottom])], t_ms, "load (N)")
    q = test.roller_loads[:, top]
    err = 100 * (pred.roller_loads[:, top] - q) / np.where(q > 0, q, np.nan)
    _windows_plot(paths[1], f"Percent error of roller {top} ({model_id})", [(f"roller {top}", err, None)], t_ms,
                  "error (%)")
    _windows_plot(paths[2], f"Net ring forces (y), test case ({model_id})",
                  [("inner ring", test.ir_force[:, 1], pred.ir_force[:, 1]),
                   ("outer ring", test.or_force[:, 1], pred.or_force[:, 1])], t_ms, "net force F_y (N)")
    fig = Figure(figsize=(11, 4))
    a1, a2 = fig.subplots(1, 2)
    c_mm = sweep.compression * 1e3
    a1.plot(c_mm, sweep.truth, color="k", lw=2, label="contact law")
    a1.plot(c_mm, sweep.pred, color="C1", ls="--", label="GNN")
    a1.set_xlabel("compression of the bottom roller (mm)")
    a1.set_ylabel(f"load of roller {bottom} (N)")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.plot(c_mm, 100 * (sweep.pred - sweep.truth) / sweep.truth.max(), color="C3")
    a2.set_xlabel("compression of the bottom roller (mm)")
    a2.set_ylabel("deviation (% of peak load)")
    a2.grid(alpha=0.3)
    fig.suptitle(f"Displacement sweep: outer ring fixed, inner ring moved along y ({model_id})", fontsize=10)
    fig.tight_layout()
    fig.savefig(paths[3], dpi=110)
    if ev.rotating:
        paths.append(out / "rotating.png")
        plot_rotating(paths[-1], ev)
    for d in ev.diagnosis:
        paths.append(out / f"residual_{d.case.name}.png")
        plot_diagnosis(paths[-1], d, model_id)
    return paths


def _fmt(v: float | None) -> str:
    """A table cell: three significant figures, ``-`` where the metrics lack the value."""
    return "-" if v is None else f"{v:.3g}"


def metrics_table(rows: dict[str, dict[str, Any]]) -> str:
    """Markdown table of :data:`GOALS` comparing models: ``rows`` maps a column label to a metrics dict."""
    t = next(iter(rows.values())).get("test", {})
    head = f"metric (test case Z = {t.get('n_rollers')}, {t.get('load_N', float('nan')) / 1000:g} kN unless noted)"
    lines = [f"| {head} | goal | " + " | ".join(rows) + " |", "|---|---|" + "---|" * len(rows)]
    for goal in GOALS:
        limit = "-" if goal.limit is None else f"< {goal.limit:g}"
        lines.append(f"| {goal.label} | {limit} | " + " | ".join(_fmt(goal.value(m)) for m in rows.values()) + " |")
    return "\n".join(lines) + "\n"


def _zs(values: list[int] | set[int]) -> str:
    """``Z = 13, 14, 16`` for the roller counts ``values``."""
    return "Z = " + ", ".join(str(z) for z in sorted(values))


def _bearing(base: dict[str, Any]) -> str:
    """One line on the training bearing of a model's ``base_config``, in mm and um."""
    default = BearingConfig().to_dict()
    same = all(base.get(f.name) == default[f.name] for f in fields(BearingConfig) if f.name not in FREE_FIELDS)
    return (f"pitch diameter {base['pitch_diameter'] * 1e3:g} mm, roller diameter {base['roller_diameter'] * 1e3:g} mm"
            f" and length {base['roller_length'] * 1e3:g} mm, clearance {base['clearance'] * 1e6:g} um"
            + (", the package's default bearing" if same else ""))


def _platform(plat: dict[str, Any]) -> str:
    """``CPU (torch X, numpy Y)`` from a recorded :func:`~twin.learn.checkpoint.platform_info` ('' if empty)."""
    versions = ", ".join(f"{k} {plat[k]}" for k in ("torch", "numpy", "python") if plat.get(k))
    return " ".join(part for part in (plat.get("cpu", ""), f"({versions})" if versions else "") if part)


def model_card(meta: dict[str, Any]) -> str:
    """MODEL_CARD.md of a model from its JSON sidecar ``meta`` alone (its card must hold ``metrics``)."""
    card = meta.get("card", {})
    metrics = card["metrics"]
    spec = meta.get("spec", card.get("model", {}))
    tc, td = card.get("train_config", {}), card.get("training_data", {})
    aug = td.get("augmentation", {})
    trained = {int(z) for z in td.get("samples_per_z", {})}
    evaluated = {int(metrics["test"]["n_rollers"])} | {
        int(v["n_rollers"]) for v in metrics.get("generalisation", {}).values() if isinstance(v, dict)
        and "n_rollers" in v}
    unseen = evaluated - trained
    each = [f"{td['profile']} profile"] if td.get("profile") else []
    each += [f"{td['trajectory_samples']} samples each"] if td.get("trajectory_samples") else []
    rows = {f"this model ({metrics['model_id']})": metrics}
    rows.update((c["label"], c["metrics"]) for c in card.get("compare", []))
    if aug.get("trajectories") or aug.get("static_states"):
        augmentation = (
            "- augmentation, training roller counts only" + (f" ({_zs(unseen)} never seen)" if unseen else "")
            + f": {aug.get('trajectories', 0)} simulated trajectories per Z ({aug.get('samples')} samples, random "
            f"profile, F0 up to {aug.get('max_load', 0):g} N, random load direction, seed {aug.get('seed')}) and "
            f"{aug.get('static_states', 0)} static states per Z (outer ring at the origin, inner ring displaced up "
            f"to {aug.get('static_range', 0) * 1e3:g} mm, at rest, truth from the contact law); "
            f"{td.get('augmentation_samples', 0)} augmented samples in all")
    else:
        augmentation = "- no augmentation" + (f"; {_zs(unseen)} never seen" if unseen else "")
    rot = td.get("rotating")
    if rot:
        rotating = (f"- turning bearings: {rot['trajectories']} trajectories of the data set's rotating set (split "
                    f"`{rot.get('split', 'train_rotating')}`, training roller counts only, healthy, the same profile, "
                    f"one constant shaft speed each, {rot['min_rpm']:.0f}-{rot['max_rpm']:.0f} rpm), the validation "
                    "loads' among them held out too")
    else:
        rotating = ("- no turning bearings in training (the stationary bearing only, roller angles psi_j0; "
                    "`twin dataset --no-rotating` makes its data set)")
    power = spec.get("decoder") == "power"
    lines = [
        f"# Bearing GNN `{metrics['model_id']}`",
        "",
        "Estimates every roller's contact load and both rings' net forces of a 2D cylindrical roller bearing",
        "(any roller count Z, stationary or turning) from the ring positions, velocities, the external load and",
        "the rollers' angles, one graph per sample (see `twin/learn/graph.py`, `twin/learn/model.py`). Units: SI",
        "(N, m, m/s, rad).",
        "",
        "## Architecture",
        "",
        f"- feature set `{spec.get('feature_set')}`, decoder `{spec.get('decoder')}`, latent {spec.get('latent')},"
        f" hidden {spec.get('hidden')}, {spec.get('mlp_layers')} hidden layers per MLP, {spec.get('blocks')}"
        f" processor block{'' if spec.get('blocks') == 1 else 's'}; {card.get('parameters')} parameters",
        *([f"- learned load exponent p = {metrics['exponent']:.4f} (the simulator's Palmgren line-contact "
           f"law has {CONTACT_EXPONENT:.4f})"]
          if "exponent" in metrics else []),
        "",
        "## Training data",
        "",
        f"- data set `{td.get('dataset')}` (`twin dataset`), train split only: {len(td.get('trajectories', []))} "
        f"trajectories of {_zs(trained)}" + (f" ({', '.join(each)})" if each else "")
        + f"; validation: {', '.join(td.get('validation', [])) or 'none'}",
        augmentation,
        rotating,
        "- samples per Z: " + ", ".join(f"Z = {z}: {n}" for z, n in sorted(
            (int(z), n) for z, n in td.get("samples_per_z", {}).items())),
        "",
        "## Hyper-parameters and training",
        "",
        f"- {card.get('steps')} Adam steps, batch {tc.get('batch_size')} graphs, lr {tc.get('lr')} -> "
        f"{tc.get('lr_final')} (exponential), seed {tc.get('seed')}, loss weights {tc.get('loss')}",
        f"- training time {card.get('train_seconds')} s on {card.get('threads')} CPU thread(s)"
        + (f" of {_platform(card['platform'])}" if _platform(card.get("platform", {})) else ""),
        "",
        "Reproduce (from the repository root):",
        "",
        "```bash",
        f"twin dataset --out {tc.get('data', 'data/paper')}" + ("" if rot else " --no-rotating"),
        card.get("train_command", "twin train ..."),
        f"twin evaluate --model {tc.get('out', 'RUN_DIR')}/model --data {tc.get('data', 'data/paper')} "
        f"--out reports/{Path(tc.get('out', 'RUN_DIR')).name}",
        "```",
        "",
        "## Measured accuracy (`twin evaluate`)",
        "",
        *([f"Measured on {_platform(metrics['platform'])}.", ""] if _platform(metrics.get("platform", {})) else []),
        metrics_table(rows),
        *[f"Column *{c['label']}*: {c['metrics']['source']}.\n" for c in card.get("compare", [])
          if c["metrics"].get("source")],
        "## Notes and limitations",
        "",
        f"- Trained for one bearing ({_bearing(meta['base_config'])});",
        "  `predict` refuses another one (any Z and time step is fine). Percent errors are absolute; a roller is",
        f"  loaded when its true load exceeds {100 * LOADED_FRACTION:g} % of the maximum roller load of that",
        "  trajectory.",
        *(["- The `power` decoder builds in two pieces of contact mechanics: no force without overlap, and a load",
           "  that is a power of the overlap (exponent and a log-space correction learned). That is what makes it",
           "  extrapolate across Z and load levels; the free `mlp` decoders are the data-driven comparison."]
          if power else []),
        "- A turning bearing's rollers move with the cage: `predict` takes each sample's roller angles",
        "  (`roller_angles`, psi_j0 + cage angle), which set the contact directions and overlaps. The model",
        "  estimates the healthy bearing: on a damaged one it predicts the healthy loads from the measured ring",
        "  motion, and the true minus predicted ring force is the diagnosis residual (`twin evaluate`'s",
        "  `residual_*.png`).",
        "- Training is seeded and runs deterministic kernels, so a resumed run equals an uninterrupted one (tested).",
        *(f"- {note}" for note in card.get("notes", [])),
        "",
    ]
    return "\n".join(lines)


def write_model_card(model: str | Path, metrics: dict[str, Any], others: dict[str, dict[str, Any]] | None = None
                     ) -> Path:
    """Store ``metrics`` (and ``others``, columns to compare with) in the model's model.json card and
    write MODEL_CARD.md beside it; returns the card's path.

    Without ``others`` the comparison columns already in the card are kept. The weights and their
    SHA-256 are untouched, so the model id stays the same.
    """
    d = resolve_dir(model_path(model))
    meta_path = d / "model.json"
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    card = meta.setdefault("card", {})
    card["metrics"] = metrics
    if others:  # a list keeps the columns in the order given (model.json's keys are sorted)
        card["compare"] = [{"label": label, "metrics": m} for label, m in others.items()]
    meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    path = d / "MODEL_CARD.md"
    path.write_text(model_card(meta), encoding="utf-8")
    return path


def plot_noise_sweep(path: str | Path, sweep: dict[str, Any]) -> Path:
    """The noise sweep's figure (:func:`twin.learn.sensing.noise_sweep`, as its ``to_dict``): loaded-roller
    median and p99 error against the probe noise, every estimator beside the raw-input baseline, through the
    GNN (solid) and the contact law (dashed)."""
    levels = np.asarray(sweep["levels_m"]) * 1e6
    fig = Figure(figsize=(11, 4.2))
    for ax, key, title in ((fig.add_subplot(1, 2, 1), "loaded_median_pct", "loaded rollers, median abs error"),
                           (fig.add_subplot(1, 2, 2), "loaded_p99_pct", "loaded rollers, p99 abs error")):
        for i, path_name in enumerate(sweep["results"][0]):
            colour = f"C{i}"
            for kind, style in (("gnn", "-"), ("contact_law", "--")):
                if kind not in sweep["results"][0][path_name]:
                    continue
                vals = [max(r[path_name][kind][key], 1e-9) for r in sweep["results"]]
                label = f"{'baseline (raw inputs)' if path_name == 'raw' else path_name + ' estimator'}, " \
                        f"{'GNN' if kind == 'gnn' else 'contact law'}"
                ax.plot(levels, vals, style, marker="o", color=colour, label=label)
        ax.set_yscale("log")
        ax.set_xlabel("probe noise per axis (um)")
        ax.set_ylabel("%")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    fig.axes[0].legend(fontsize=7)
    s = sweep["sensor"]
    fig.suptitle(f"Z = {sweep['case']['n_rollers']}, paper profile at {sweep['case']['load_N'] / 1000:g} kN, "
                 f"{sweep['case']['speed_rpm']:g} rpm; accelerometers {s['noise_acc']:g} m/s^2, load cell "
                 f"{s['noise_force']:g} N (0 um: every channel exact)", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out
