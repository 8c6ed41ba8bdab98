"""Defect diagnosis from the twin's residual: envelope analysis at the characteristic frequencies.

The twin estimates a healthy bearing. Where a raceway is dented, the roller crossing the dent carries
less than the healthy-bearing estimate from the same ring motion, so the residual

    r(t) = measured ring net force (m a) - the twin's estimate of it       (N, 2 components)

pulses once per roller passage: at BPFO for an outer-race dent (fixed in the load zone), at BPFI for
an inner-race dent (amplitude-modulated at the shaft frequency as the dent turns through the load
zone), once per cage revolution (FTF) for a roller whose diameter is short (this model's roller
defect; a spall on a roller would show at 2 BSF). The classic envelope analysis (Randall and
Antoni, "Rolling element bearing diagnostics - a tutorial", MSSP 25 (2011) 485) finds them: band-pass
the residual above the twin's own smooth model error, take the Hilbert envelope, and look for lines
of the envelope spectrum at the characteristic frequencies, against the spectrum's local background.
The outer-race dent is then localised from the residual's direction at the pulses: the missing
contact force points along e(phi) of the dent, refined to the roller positions of the cage angle.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import signal

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.monitor.indicators import characteristic_frequencies

#: finding kinds and the characteristic frequency (name of a Frequencies field, multiple) each pulses at
SIGNATURES = {"outer": ("bpfo", 1.0), "inner": ("bpfi", 1.0), "roller": ("ftf", 1.0)}
#: analysis modes of :attr:`DiagnosisSettings.mode`
MODES = ("envelope", "raw", "auto")


@dataclass(frozen=True)
class DiagnosisSettings:
    """How the residual is analysed (SI units)."""

    #: band-pass of the residual before the envelope (Hz); the upper edge is capped at 0.45 f_s
    band: tuple[float, float] = (2000.0, 20000.0)
    #: a line is searched within this fraction of its expected frequency (speed variation, slip)
    tolerance: float = 0.02
    #: the background is the median of the spectrum within this many expected-frequency widths around a line
    background: float = 0.5
    #: a finding needs its fundamental this many dB above the local background ...
    threshold_db: float = 12.0
    #: ... and its second harmonic at least this many (the pulse train of a dent has harmonics)
    harmonic_db: float = 6.0
    #: ... and its envelope line an amplitude of at least this fraction of the radial load: the twin's own error
    #: is periodic with the roller passage too (its lines stand high over the background), but small. Set from
    #: benchmarks/eval_diagnosis.py: healthy lines reach 3.7e-6 of the load, the weakest 1 mm x 10 um dent's
    #: 1.7e-3; 1e-4 sits between them with a factor of about 20 either side
    min_amplitude: float = 1e-4
    #: the run must hold at least this many periods of the slowest characteristic frequency analysed
    min_periods: int = 20
    #: which spectrum is searched (one of :data:`MODES`): ``envelope`` (the band-pass, Hilbert envelope path above);
    #: ``raw``, the residual's own spectrum, with every line at its frequency folded into 0..fs/2 (for streams too
    #: slow for the band: :func:`diagnose_raw`); ``auto``, envelope where the band holds an octave below 0.45 fs,
    #: else raw (:func:`analysis_mode`)
    mode: str = "envelope"
    #: raw mode: a line is searched within this fraction of its unfolded frequency m f, and at least one frequency
    #: resolution 1/T of the run: the aliases of one defect's harmonics fall within a few Hz of another kind's line
    #: at some sample rates (at 1 kHz and 3000 rpm, 5 BPFO folds to 439.9 Hz, 1.9 Hz from BPFI), so the live
    #: detector relies on the speed the state stream carries rather than on a slip allowance
    raw_tolerance: float = 1e-3
    #: raw mode: a finding's line must reach this fraction of the radial load (the sampled pulse train spreads a
    #: dent over many folded harmonics). Measured on 1 kHz streams through the shipped GNN (3 s windows, 1200 rpm
    #: 5 kN, 3000 rpm 13/26 kN, 6000 rpm 25 kN): the twin's own lines reach 3.9e-5 of the load, the weakest 1 mm
    #: dent's line (10 um inner, 6000 rpm) 4.3e-3; 4e-4 leaves a factor of about 10 either side
    raw_min_amplitude: float = 4e-4
    #: raw mode: aliases of the stronger finding's harmonics up to this order explain a weaker finding away
    raw_harmonics: int = 20


@dataclass
class Finding:
    """A defect found in the residual: kind, measured and expected line (Hz), its SNR (dB), the outer dent's angle."""

    kind: str
    frequency: float
    expected_frequency: float
    snr: float
    harmonic_snr: float
    severity: float  # N: the residual's pulse amplitude (the load the dent takes away at the pulses)
    angle: float | None = None  # rad, outer-race dents only

    def as_dict(self) -> dict:
        """The finding as a JSON-ready dict (SI units)."""
        return asdict(self)


@dataclass
class Diagnosis:
    """The envelope analysis of one run: frequencies (Hz), line SNRs (dB) and findings."""

    frequencies: dict[str, float]
    snr: dict[str, float]
    amplitude: dict[str, float]  # N, of the envelope line at each kind's frequency
    findings: list[Finding] = field(default_factory=list)
    envelope_freqs: np.ndarray | None = None
    envelope_spectrum: np.ndarray | None = None
    #: the spectrum analysed: "envelope" (envelope_* hold the envelope spectrum) or "raw" (they hold the residual's
    #: own spectrum, 0..fs/2, with the characteristic lines folded into it)
    mode: str = "envelope"


def min_duration(cfg: BearingConfig, shaft_hz: float, settings: DiagnosisSettings | None = None,
                 kinds: tuple[str, ...] = ("outer", "inner")) -> float:
    """Shortest run (s) that resolves the lines of ``kinds``: ``min_periods`` periods of the slowest of them
    (a roller defect, at the cage frequency, needs Z times longer than an outer-race dent)."""
    s = settings or DiagnosisSettings()
    f = characteristic_frequencies(cfg, shaft_hz).as_dict()
    slowest = min(f[SIGNATURES[k][0]] * SIGNATURES[k][1] for k in kinds)
    return s.min_periods / slowest if slowest > 0 else math.inf


def residual_signal(residual: np.ndarray) -> np.ndarray:
    """The scalar the envelope analysis uses: the residual's magnitude (N), (T, 2) -> (T,)."""
    r = np.asarray(residual, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 2:
        raise TwinError(f"a residual must have shape (T, 2), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise TwinError("the residual contains NaN or inf")
    return np.hypot(r[:, 0], r[:, 1])


@functools.lru_cache(maxsize=64)
def band_pass(lo: float, hi: float, fs: float) -> np.ndarray:
    """The 4th-order Butterworth band-pass from ``lo`` to ``hi`` Hz at ``fs`` Hz as second-order sections, designed
    once per band and rate (scipy's design takes 2 ms, a fifth of a live health evaluation's spectrum); callers get
    the cached array: copy it before changing it."""
    return signal.butter(4, [lo, hi], btype="bandpass", fs=fs, output="sos")


def envelope_spectrum(x: np.ndarray, fs: float, band: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Band-pass (4th-order Butterworth, zero phase), Hilbert envelope, and the envelope's power spectrum
    (Hann window): returns (frequencies Hz, power, envelope)."""
    lo, hi = band[0], min(band[1], 0.45 * fs)
    if not 0 < lo < hi:
        raise TwinError(f"band-pass {band} Hz does not fit a sample rate of {fs:g} Hz")
    filtered = signal.sosfiltfilt(band_pass(lo, hi, fs).copy(), x - np.mean(x))  # scipy wants it writable
    env = np.abs(signal.hilbert(filtered))
    nfft = 1 << int(math.ceil(math.log2(4 * len(env))))  # zero padding: interpolated lines
    freqs, power = signal.periodogram(env - env.mean(), fs=fs, window="hann", nfft=nfft, scaling="spectrum")
    return freqs, power, env


def line_snr(freqs: np.ndarray, power: np.ndarray, expected: float, settings: DiagnosisSettings
             ) -> tuple[float, float, float]:
    """The strongest line within ``tolerance`` of ``expected`` (Hz): its frequency (Hz), its height over the
    median background around it (dB) and its amplitude (N, sqrt(2 power) of the envelope's line)."""
    tol = settings.tolerance * expected
    near = (freqs >= expected - tol) & (freqs <= expected + tol)
    if not near.any():
        return math.nan, -math.inf, 0.0
    k = np.flatnonzero(near)[np.argmax(power[near])]
    width = settings.background * expected
    around = (np.abs(freqs - expected) <= width) & ~near
    background = float(np.median(power[around])) if around.any() else float(np.median(power))
    snr = 10 * math.log10(max(float(power[k]), 1e-300) / max(background, 1e-300))
    return float(freqs[k]), snr, math.sqrt(2 * float(power[k]))


def outer_dent_angle(cfg: BearingConfig, residual: np.ndarray, cage_angle: np.ndarray, fs: float,
                     bpfo: float) -> float:
    """Angle (rad, ground frame) of an outer-race dent from the outer ring's residual at its pulses: the force the
    dent takes away points along -e(phi); the roller positions at the pulses (psi_0 + theta_c, modulo the pitch)
    refine it."""
    r = np.asarray(residual, dtype=np.float64)
    mag = np.hypot(r[:, 0], r[:, 1])
    peaks, _ = signal.find_peaks(mag, height=0.5 * mag.max(), distance=max(1, int(0.5 * fs / bpfo)))
    if len(peaks) == 0:
        return math.nan
    direction = np.arctan2(-r[peaks, 1], -r[peaks, 0])
    rough = float(np.angle(np.mean(np.exp(1j * direction))))
    pitch = 2 * math.pi / cfg.n_rollers
    roller = cfg.roller_angles()[0] + np.asarray(cage_angle, dtype=np.float64)[peaks]
    # every pulse has some roller exactly on the dent: phi = roller + m pitch; take m nearest the direction
    m = np.round((rough - roller) / pitch)
    exact = roller + m * pitch
    return float(np.angle(np.mean(np.exp(1j * exact))))


def _checked_signal(cfg: BearingConfig, residual: np.ndarray, fs: float, shaft_hz: float,
                    s: DiagnosisSettings) -> tuple[np.ndarray, float]:
    """The residual's scalar signal and its duration (s); TwinError at 0 rpm or for a run too short."""
    if not shaft_hz > 0:
        raise TwinError("the shaft does not turn (0 rpm): the characteristic frequencies are undefined")
    x = residual_signal(residual)
    need = min_duration(cfg, shaft_hz, s)
    have = len(x) / fs
    if have < need:
        raise TwinError(f"a run of {have:.3g} s is too short to resolve the characteristic frequencies at "
                        f"{shaft_hz * 60:.0f} rpm: it needs at least {need:.3g} s ({math.ceil(need * fs)} samples)")
    return x, have


def diagnose(cfg: BearingConfig, residual: np.ndarray, fs: float, shaft_hz: float, radial_load: float,
             cage_angle: np.ndarray | None = None, settings: DiagnosisSettings | None = None) -> Diagnosis:
    """Envelope analysis of the outer ring's residual ``residual`` (T, 2) N sampled at ``fs`` Hz, the shaft turning
    at ``shaft_hz`` Hz and the bearing carrying ``radial_load`` N on average; ``cage_angle`` (T,) rad localises
    an outer-race dent."""
    s = settings or DiagnosisSettings()
    if analysis_mode(fs, s) == "raw":
        return diagnose_raw(cfg, residual, fs, shaft_hz, radial_load, cage_angle, s)
    x, have = _checked_signal(cfg, residual, fs, shaft_hz, s)
    f = characteristic_frequencies(cfg, shaft_hz)
    freqs, power, _ = envelope_spectrum(x, fs, s.band)
    fd = f.as_dict()
    snr: dict[str, float] = {}
    amplitude: dict[str, float] = {}
    findings: list[Finding] = []
    for kind, (name, mult) in SIGNATURES.items():
        expected = fd[name] * mult
        if 2 * expected * (1 + s.tolerance) >= fs / 2 or have < s.min_periods / expected:
            continue  # above Nyquist, or too few periods in the run (the roller line in a short run)
        measured, db, amp = line_snr(freqs, power, expected, s)
        _, db2, _ = line_snr(freqs, power, 2 * expected, s)
        snr[kind] = db
        amplitude[kind] = amp
        if db >= s.threshold_db and db2 >= s.harmonic_db and amp >= s.min_amplitude * radial_load:
            findings.append(Finding(kind=kind, frequency=measured, expected_frequency=expected, snr=db,
                                    harmonic_snr=db2, severity=float(np.percentile(x, 99.9) - np.median(x))))
    # one defect drives harmonics of others' lines too: keep the kind whose line stands out most, plus any other
    # whose frequency is not a harmonic of a stronger finding's
    findings.sort(key=lambda g: -g.snr)
    kept: list[Finding] = []
    for g in findings:
        if any(abs(g.frequency / k.frequency - round(g.frequency / k.frequency)) < s.tolerance and
               round(g.frequency / k.frequency) >= 1 for k in kept):
            continue
        kept.append(g)
    for g in kept:
        if g.kind == "outer" and cage_angle is not None:
            g.angle = outer_dent_angle(cfg, residual, cage_angle, fs, g.frequency)
    return Diagnosis(frequencies=fd, snr=snr, amplitude=amplitude, findings=kept, envelope_freqs=freqs,
                     envelope_spectrum=power)


# -- low sample rates: the raw residual's spectrum with folded lines ------------------------------------------------
def folded_frequency(f: float | np.ndarray, fs: float) -> float | np.ndarray:
    """Where a line at ``f`` (Hz) appears in the spectrum of a signal sampled at ``fs`` (Hz): folded into 0..fs/2."""
    f = np.asarray(f, dtype=np.float64)
    out = np.abs(f - fs * np.round(f / fs))
    return float(out) if out.ndim == 0 else out


def unfolded_frequency(measured: float, expected: float, fs: float) -> float:
    """The line near ``expected`` (Hz) that appears at the folded frequency ``measured`` (Hz) when sampled at
    ``fs``: ``expected`` moved by the measured offset from its fold, with the fold's sign."""
    k = round(expected / fs)
    return k * fs + measured if expected >= k * fs else k * fs - measured


def analysis_mode(fs: float, settings: DiagnosisSettings | None = None) -> str:
    """The mode :func:`diagnose` runs at ``fs`` (Hz): the settings' own, or for ``auto`` envelope when the band
    holds at least an octave below 0.45 fs (its upper cap), else raw."""
    s = settings or DiagnosisSettings()
    if s.mode not in MODES:
        raise TwinError(f"diagnosis mode must be one of {', '.join(MODES)}, got {s.mode!r}")
    if s.mode != "auto":
        return s.mode
    return "envelope" if min(s.band[1], 0.45 * fs) >= 2 * s.band[0] else "raw"


def raw_spectrum(x: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Power spectrum (Hann window, mean removed, zero padded 4x) of ``x`` sampled at ``fs`` Hz: (Hz, N^2)."""
    x = np.asarray(x, dtype=np.float64)
    nfft = 1 << int(math.ceil(math.log2(4 * len(x))))
    return signal.periodogram(x - x.mean(), fs=fs, window="hann", nfft=nfft, scaling="spectrum")


def folded_line(freqs: np.ndarray, power: np.ndarray, expected: float, fs: float, tol: float, width: float
                ) -> tuple[float, float, float]:
    """The strongest raw-spectrum line within ``tol`` Hz of the fold of ``expected`` (Hz): its folded frequency
    (Hz), its height over the median background within ``width`` Hz around it (dB), its amplitude (N)."""
    folded = folded_frequency(expected, fs)
    near = np.abs(freqs - folded) <= tol
    if not near.any():
        return math.nan, -math.inf, 0.0
    k = np.flatnonzero(near)[np.argmax(power[near])]
    around = (np.abs(freqs - folded) <= width) & ~near
    background = float(np.median(power[around])) if around.any() else float(np.median(power))
    snr = 10 * math.log10(max(float(power[k]), 1e-300) / max(background, 1e-300))
    return float(freqs[k]), snr, math.sqrt(2 * float(power[k]))


def raw_line_usable(expected: float, fs: float, duration: float) -> bool:
    """False when the line at ``expected`` (Hz) folds within two frequency resolutions of 0 Hz or fs/2 (a sample rate
    near a multiple of it: the mean, or Nyquist, swallows it), True otherwise."""
    folded = folded_frequency(expected, fs)
    return 2.0 / duration < folded < fs / 2 - 2.0 / duration


def diagnose_raw(cfg: BearingConfig, residual: np.ndarray, fs: float, shaft_hz: float, radial_load: float,
                 cage_angle: np.ndarray | None = None, settings: DiagnosisSettings | None = None) -> Diagnosis:
    """The low-rate diagnosis: the raw residual's spectrum at the characteristic frequencies and their second
    harmonics, each folded into 0..fs/2, with the envelope path's criteria (SNR over the local background, the
    harmonic, an amplitude over ``raw_min_amplitude`` of the radial load).

    A dent's load drop is far shorter than the sample period of a slow stream: the samples that happen to land on
    it form a sampled pulse train whose spectrum keeps lines at BPFO (or BPFI, FTF) and every harmonic, folded
    (:func:`folded_frequency`). A weaker finding whose line is an alias of a stronger finding's harmonic (up to
    ``raw_harmonics``) is dropped, and so is an outer finding beside a stronger inner one (its BPFO line is a
    shaft sideband of BPFI: two such defects at once show as the inner one). Findings report the unfolded
    frequency.
    """
    s = settings or DiagnosisSettings()
    x, have = _checked_signal(cfg, residual, fs, shaft_hz, s)
    fd = characteristic_frequencies(cfg, shaft_hz).as_dict()
    freqs, power = raw_spectrum(x, fs)
    resolution = 1.0 / have
    snr: dict[str, float] = {}
    amplitude: dict[str, float] = {}
    findings: list[Finding] = []
    for kind, (name, mult) in SIGNATURES.items():
        expected = fd[name] * mult
        if have < s.min_periods / expected or not raw_line_usable(expected, fs, have):
            continue
        width = s.background * expected
        measured, db, amp = folded_line(freqs, power, expected, fs,
                                        max(s.raw_tolerance * expected, resolution), width)
        _, db2, _ = folded_line(freqs, power, 2 * expected, fs, max(s.raw_tolerance * 2 * expected, resolution),
                                width)
        snr[kind] = db
        amplitude[kind] = amp
        if db >= s.threshold_db and db2 >= s.harmonic_db and amp >= s.raw_min_amplitude * radial_load:
            findings.append(Finding(kind=kind, frequency=unfolded_frequency(measured, expected, fs),
                                    expected_frequency=expected, snr=db, harmonic_snr=db2,
                                    severity=float(np.percentile(x, 99.9) - np.median(x))))
    findings.sort(key=lambda g: -amplitude[g.kind])
    kept: list[Finding] = []
    for g in findings:
        line = folded_frequency(g.frequency, fs)
        if any(abs(line - folded_frequency(m * k.frequency, fs)) <= max(s.raw_tolerance * m * k.frequency,
                                                                        2 * resolution)
               for k in kept for m in range(1, s.raw_harmonics + 1)):
            continue  # an alias of a stronger finding's harmonic
        if g.kind == "outer" and any(k.kind == "inner" for k in kept):
            # BPFO + BPFI = Z f_shaft: the pulses of an inner dent, modulated as it turns through the load zone, have
            # a sideband BPFI - Z f_shaft at BPFO (measured: 5e-4 of the load next to a 10 um inner dent's 7e-3)
            continue
        kept.append(g)
    for g in kept:
        if g.kind == "outer" and cage_angle is not None:
            g.angle = outer_dent_angle(cfg, residual, cage_angle, fs, g.expected_frequency)
    return Diagnosis(frequencies=fd, snr=snr, amplitude=amplitude, findings=kept, envelope_freqs=freqs,
                     envelope_spectrum=power, mode="raw")
