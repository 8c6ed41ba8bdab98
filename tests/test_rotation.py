"""The rotating bearing with localized defects, against the stationary kernel, the static solution, an
independent scipy integrator, the characteristic frequencies and step halving.

Characteristic frequencies (zero contact angle, stationary outer ring): f_c = f_i (1 - D/d_m) / 2,
BPFO = Z f_c (a roller passes a point of the outer race), BPFI = Z (f_i - f_c) (of the inner race).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import detrend, find_peaks

from twin.config import BearingConfig, Defect
from twin.errors import ConfigError, StabilityError, TwinError
from twin.physics.contact import RPM, contact_load, dent_depths
from twin.physics.dynamics import integrate_kernel
from twin.physics.simulator import Simulator, simulate
from twin.physics.static import static_solution
from twin.physics.trajectory import Trajectory

F0 = 13000.0
GOLDEN = "tests/data/stationary_kernel_golden.npz"


def constant(n: int, load: float = F0) -> np.ndarray:
    """The force (0, -load) on the outer ring for n samples."""
    return np.tile([0.0, -load], (n, 1))


def frequencies(cfg: BearingConfig, rpm: float) -> tuple[float, float, float, float]:
    """f_i, f_c, BPFO, BPFI in Hz, written out from the geometry."""
    f_i = rpm / 60.0
    f_c = f_i * (1 - cfg.roller_diameter / cfg.pitch_diameter) / 2
    return f_i, f_c, cfg.n_rollers * f_c, cfg.n_rollers * (f_i - f_c)


def peak_frequency(signal: np.ndarray, dt: float) -> float:
    """Frequency (Hz) of the largest spectral peak of a detrended signal, interpolated between bins."""
    spec = np.abs(np.fft.rfft(detrend(signal)))
    k = int(np.argmax(spec[1:])) + 1
    a, b, c = np.log(spec[k - 1:k + 2])
    return (k + 0.5 * (a - c) / (a - 2 * b + c)) / (len(signal) * dt)


# -- 0 rpm is the stationary bearing ------------------------------------------------------------
def test_zero_rpm_reproduces_the_stationary_kernel():
    """The kernel's states at 0 rpm without defects equal those of the kernel before rotation: bit for bit on the CPU
    that wrote the golden file, and to 1e-12 of each vector's largest value on another (LLVM compiles the kernel for
    the CPU it runs on; on an AMD EPYC Zen 3 the y components differed by 2e-14 relative, the x components, zero
    but for rounding, by 1e-17 of the y ones)."""
    cfg = BearingConfig()
    g = np.load(GOLDEN)
    n = len(g["f_ext"])
    state, angles = np.zeros(8), np.zeros(2)
    out, angles_out = np.empty((n, 8)), np.empty((n, 2))
    params = np.append(g["params"], cfg.cage_ratio)
    bad = integrate_kernel(state, angles, np.ascontiguousarray(g["f_ext"]), np.zeros(n), g["cos"], g["sin"],
                           cfg.roller_angles(), params, np.zeros((0, 4)), float(g["step"]), int(g["substeps"]), out,
                           angles_out)
    assert bad == -1
    pairs = np.abs(g["states"]).max(axis=0).reshape(4, 2).max(axis=1)  # each (x, y) vector's largest component
    atol = 1e-12 * np.repeat(pairs, 2)
    assert np.all(np.abs(out - g["states"]) <= atol), np.abs(out - g["states"]).max(axis=0) / atol
    assert np.all(np.abs(state - g["final"]) <= atol)
    assert not angles_out.any()


def test_zero_rpm_trajectory_is_the_stationary_one():
    cfg = BearingConfig(n_rollers=14)
    f = constant(500)
    a, b = simulate(cfg, f), simulate(cfg, f, np.zeros(500))
    for k in ("ir_pos", "or_pos", "roller_loads", "contact_forces", "ir_force", "or_force"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    np.testing.assert_array_equal(a.roller_angles, np.tile(cfg.roller_angles(), (500, 1)))
    assert not (a.cage_angle.any() or a.inner_angle.any() or a.shaft_speed.any())


# -- kinematics ------------------------------------------------------------------------------------
def test_angles_are_piecewise_linear_and_continue_across_blocks():
    """theta_c and theta_i integrate the held speed exactly; blocks reproduce one run bit for bit."""
    cfg = BearingConfig()
    w = np.concatenate([np.full(300, 1000 * RPM), np.linspace(1000, 4000, 300) * RPM])
    whole = simulate(cfg, constant(600), w)
    dt = cfg.sample_period
    expect_i = np.concatenate([[0.0], np.cumsum(w * dt)[:-1]])
    np.testing.assert_allclose(whole.inner_angle, expect_i, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(whole.cage_angle, cfg.cage_ratio * expect_i, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(whole.roller_angles, cfg.roller_angles() + whole.cage_angle[:, None], rtol=0,
                               atol=1e-12)
    sim = Simulator(cfg)
    blocks = [sim.advance(constant(150), w[s:s + 150]) for s in range(0, 600, 150)]
    for k in ("roller_loads", "cage_angle", "inner_angle", "ir_pos"):
        np.testing.assert_array_equal(np.concatenate([getattr(b, k) for b in blocks]), getattr(whole, k))


def test_trajectory_file_round_trip_and_old_format(tmp_path):
    cfg = BearingConfig(defects=(Defect("outer", 1e-6, angle=1.0, length=1e-3),))
    traj = simulate(cfg, constant(50), 2000 * RPM)
    back = Trajectory.load(traj.save(tmp_path / "r.npz"))
    assert back.config == cfg
    for k in ("shaft_speed", "cage_angle", "inner_angle", "roller_angles", "roller_loads"):
        np.testing.assert_array_equal(getattr(back, k), getattr(traj, k))
    # roller angles inconsistent with the cage angle are refused
    arrays = traj.arrays()
    arrays["roller_angles"] = arrays["roller_angles"] + 1e-3
    np.savez(tmp_path / "bad.npz", config=np.array(cfg.to_json()), **arrays)
    with pytest.raises(TwinError, match="roller_angles differ from psi_j0 \\+ cage_angle"):
        Trajectory.load(tmp_path / "bad.npz")


# -- quasi-static rotation -------------------------------------------------------------------------
def test_quasi_static_rotation_between_the_two_static_configurations():
    """300 rpm, 13 kN, Z = 15: over one cage revolution the largest roller load moves between twin static at
    cage angle 0 (two rollers straddle the load line: 3459 N) and half a pitch on (one roller on it: 3536 N),
    and the bearing's deflection x_IR - x_OR oscillates at BPFO = Z f_c (varying compliance)."""
    cfg = BearingConfig()
    _, f_c, bpfo, _ = frequencies(cfg, 300.0)
    settle, rev = 5000, int(round(1 / f_c / cfg.sample_period))
    traj = simulate(cfg, constant(settle + rev), 300 * RPM)
    q_max = traj.roller_loads[settle:].max(axis=1)
    low = static_solution(cfg, F0).roller_loads.max()
    high = static_solution(cfg, F0, cage_angle=math.pi / cfg.n_rollers).roller_loads.max()
    assert low == pytest.approx(3459, abs=1) and high == pytest.approx(3536, abs=1)
    assert q_max.min() == pytest.approx(low, rel=1e-3)
    assert q_max.max() == pytest.approx(high, rel=1e-3)
    deflection = traj.ir_pos[settle:, 1] - traj.or_pos[settle:, 1]
    assert peak_frequency(deflection, cfg.sample_period) == pytest.approx(bpfo, rel=5e-3)
    assert bpfo == pytest.approx(31.20, abs=0.01)


# -- an independent integrator ---------------------------------------------------------------------
def hand_rhs(cfg: BearingConfig, w_i: float, dents: list[tuple[str, float, float, float]]):
    """The issue's rotating equations with half-cosine dents, written out again from its text."""
    z = cfg.n_rollers
    kn = 8.06e4 * (cfg.roller_length * 1e3) ** (8 / 9) * 1e3 ** (10 / 9) / 2 ** (10 / 9)
    r_i, r_o = (cfg.pitch_diameter - cfg.roller_diameter) / 2, (cfg.pitch_diameter + cfg.roller_diameter) / 2
    w_c = w_i * (1 - cfg.roller_diameter / cfg.pitch_diameter) / 2

    def geometry(t, s):
        psi = np.array([-math.pi / 2 + 2 * math.pi * j / z for j in range(z)]) + w_c * t
        e = np.stack([np.cos(psi), np.sin(psi)], axis=1)
        delta = e @ (s[0:2] - s[4:6]) - cfg.clearance
        for kind, angle, length, depth in dents:
            phi, a = (angle, length / (2 * r_o)) if kind == "outer" else (angle + w_i * t, length / (2 * r_i))
            dist = np.angle(np.exp(1j * (psi - phi)))  # wrapped into (-pi, pi]
            delta = delta - np.where(np.abs(dist) < a, depth * np.cos(math.pi * dist / (2 * a)), 0.0)
        return e, kn * np.clip(delta, 0, None) ** (10 / 9)

    def rhs(t, s, fext):
        e, q = geometry(t, s)
        fq = q @ e
        a_ir = (-fq - 5e6 * s[0:2] - 5e4 * s[2:4]) / 0.135
        a_or = (fq - 1e4 * s[6:8] + fext) / 0.161
        return np.concatenate([s[2:4], a_ir, s[6:8], a_or])

    return rhs, geometry


def test_matches_scipy_dop853_with_rotation_and_two_dents():
    """3000 rpm, 13 kN, an outer dent the top rollers cross and an inner dent, from the static equilibrium."""
    rpm, n = 3000.0, 200
    dents = [("outer", math.pi / 2 + 0.1, 1.5e-3, 3e-6), ("inner", math.pi / 2 - 0.05, 1.0e-3, 2e-6)]
    cfg = BearingConfig(defects=tuple(Defect(k, d, angle=a, length=length) for k, a, length, d in dents))
    sol = static_solution(cfg.replace(defects=()), F0)
    state0 = np.zeros(8)
    state0[0:2], state0[4:6] = sol.ir_pos, sol.or_pos
    traj = simulate(cfg, constant(n), rpm * RPM, state0=state0)
    rhs, geometry = hand_rhs(cfg, rpm * RPM, dents)
    dt = cfg.sample_period
    ivp = solve_ivp(rhs, (0, n * dt), state0, method="DOP853", rtol=1e-10, atol=1e-15, args=(np.array([0, -F0]),),
                    t_eval=np.arange(n) * dt, max_step=5e-6)
    q_ref = np.array([geometry(t, s)[1] for t, s in zip(ivp.t, ivp.y.T, strict=True)])
    loaded = q_ref > 0.01 * q_ref.max()
    rel = np.abs(traj.roller_loads - q_ref)[loaded] / q_ref[loaded]
    assert rel.max() < 1e-4
    # both dents were crossed inside the window
    assert (dent_depths(cfg, traj.roller_angles, traj.inner_angle).max(axis=0) > 0).sum() >= 2


# -- each defect kind: the drop and its repetition ---------------------------------------------
def drops(cfg: BearingConfig, rpm: float, n: int) -> tuple[Trajectory, np.ndarray]:
    """A run with cfg's defects and the healthy load minus the dented one per roller, N."""
    w = rpm * RPM
    healthy = simulate(cfg.replace(defects=()), constant(n), w)
    dented = simulate(cfg, constant(n), w)
    return dented, healthy.roller_loads - dented.roller_loads


@pytest.mark.parametrize("kind", ["outer", "inner"])
def test_race_dent_drop_and_its_frequency(kind):
    """A 2 um dent at the top of the race, 300 rpm (quasi-static): the crossing roller's load drops as the
    static equilibrium with the dent says (less than the dent alone would take, since the load shifts to the
    neighbours), and the drops repeat at BPFO (outer) or BPFI (inner, while the dent is in the load zone)."""
    base = BearingConfig(integrator_step=2e-6)
    cfg = base.replace(defects=(Defect(kind, 2e-6, angle=math.pi / 2, length=1e-3),))
    _, _, bpfo, bpfi = frequencies(cfg, 300.0)
    settle, n = 5000, 25000
    traj, drop = drops(cfg, 300.0, n)
    signal = drop[settle:].max(axis=1)
    peaks, _ = find_peaks(signal, height=0.5 * signal.max(), distance=50)
    assert len(peaks) >= 6
    k = settle + int(peaks[np.argmax(signal[peaks])])
    j = int(np.argmax(drop[k]))
    q_dent = static_solution(cfg, F0, cage_angle=traj.cage_angle[k], inner_angle=traj.inner_angle[k]).roller_loads
    q_healthy = static_solution(base, F0, cage_angle=traj.cage_angle[k]).roller_loads
    assert traj.roller_loads[k, j] == pytest.approx(q_dent[j], rel=1e-4)
    assert drop[k, j] == pytest.approx(q_healthy[j] - q_dent[j], rel=1e-3)
    alone = q_healthy[j] - contact_load((q_healthy[j] / base.k_roller) ** 0.9 - 2e-6, base.k_roller)
    assert 0.5 * alone < drop[k, j] < alone  # 347 N of the 475 N the dent takes from a rigidly held roller
    interval = np.diff(peaks) * cfg.sample_period
    expected = 1 / (bpfo if kind == "outer" else bpfi)
    assert np.median(interval) == pytest.approx(expected, rel=5e-3)
    if kind == "inner":  # the dent leaves the load zone once per shaft revolution: longer gaps, whole multiples
        ratio = interval / expected
        np.testing.assert_allclose(ratio, np.round(ratio), atol=0.02)
        assert ratio.max() >= 2


def test_roller_defect_drop_once_per_cage_revolution():
    """A roller 2 um smaller: its load is lower whenever it is loaded, most at the top, once per cage turn."""
    base = BearingConfig(integrator_step=2e-6)
    top = base.top_roller()
    cfg = base.replace(defects=(Defect("roller", 2e-6, roller=top),))
    _, f_c, _, _ = frequencies(cfg, 600.0)
    settle = 5000
    traj, drop = drops(cfg, 600.0, 30000)
    mine, others = drop[settle:, top], np.delete(drop[settle:], top, axis=1)
    assert np.abs(others).max() < 0.5 * mine.max()  # the neighbours take load, the roller loses it
    peaks, _ = find_peaks(mine, height=0.9 * mine.max(), distance=int(0.5 / f_c / cfg.sample_period))
    assert len(peaks) >= 2
    np.testing.assert_allclose(np.diff(peaks) * cfg.sample_period, 1 / f_c, rtol=5e-3)
    k = settle + int(peaks[-1])
    q_dent = static_solution(cfg, F0, cage_angle=traj.cage_angle[k]).roller_loads[top]
    assert traj.roller_loads[k, top] == pytest.approx(q_dent, rel=1e-4)


# -- step halving ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("dented", "limit"), [(False, 1e-6), (True, 1e-5)])
def test_halving_the_step_with_rotation(dented, limit):
    """3000 rpm from the static equilibrium, 2000 samples: 1 us -> 0.5 us changes loaded-roller loads by less
    than 1e-6 relative without defects (measured 9.6e-8) and 1e-5 with a 1 um deep, 1 mm long outer and inner
    dent (measured 9.0e-6: the worst is a roller at the edge of the load zone, 41 N, that the inner dent
    unloads; a 3 um deep inner dent gives 2.7e-5 there, an outer one 9e-7)."""
    defects = (Defect("outer", 1e-6, angle=math.pi / 2, length=1e-3),
               Defect("inner", 1e-6, angle=0.0, length=1e-3)) if dented else ()
    cfg = BearingConfig(defects=defects)
    sol = static_solution(cfg.replace(defects=()), F0)
    state0 = np.zeros(8)
    state0[0:2], state0[4:6] = sol.ir_pos, sol.or_pos
    a = simulate(cfg, constant(2000), 3000 * RPM, state0=state0).roller_loads
    b = simulate(cfg.replace(integrator_step=0.5e-6), constant(2000), 3000 * RPM, state0=state0).roller_loads
    loaded = b > 0.01 * b.max()
    assert (np.abs(a - b)[loaded] / b[loaded]).max() < limit


# -- bad input -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", [-1.0, float("nan"), float("inf")])
def test_bad_speeds_are_refused(speed):
    with pytest.raises(TwinError, match="shaft speed"):
        simulate(BearingConfig(), constant(10), speed)


def test_a_step_too_coarse_for_a_dent_is_refused_with_the_step_it_needs():
    """At 6000 rpm a roller crosses a 0.05 mm inner dent in 5 us: a 1 us step gives fewer than 10 steps."""
    cfg = BearingConfig(defects=(Defect("inner", 2e-6, angle=0.0, length=0.05e-3),))
    with pytest.raises(StabilityError, match=r"inner dent .* needs a step below (\S+) s") as info:
        simulate(cfg, constant(10), 6000 * RPM)
    need = float(str(info.value).split("needs a step below ")[1].split(" s")[0])
    w_rel = 6000 * RPM * (1 - cfg.cage_ratio)
    assert need == pytest.approx(0.05e-3 / cfg.inner_race_radius / w_rel / 10, rel=1e-2)
    simulate(cfg.replace(integrator_step=0.9 * need), constant(10), 6000 * RPM)  # accepted
    simulate(cfg, constant(10), 600 * RPM)  # slow enough for the default step


@pytest.mark.parametrize(("defect", "message"), [
    ({"kind": "outer", "angle": 0.0, "length": 1e-3, "depth": -1e-6}, "depth must be >= 0"),
    ({"kind": "outer", "angle": 0.0, "length": 0.02, "depth": 1e-6}, "narrower than the roller pitch"),
    ({"kind": "roller", "roller": 15, "depth": 1e-6}, "roller must be an index in 0..14"),
    ({"kind": "outer", "angle": 0.0, "length": 1e-3, "depth": 1e-6, "width": 2}, "unknown defect key"),
    ({"kind": "cage", "depth": 1e-6}, "defect kind must be one of"),
    ({"kind": "inner", "roller": 2, "length": 1e-3, "depth": 1e-6}, "not 'roller'"),
    ({"kind": "outer", "angle": float("nan"), "length": 1e-3, "depth": 1e-6}, "angle must be a finite number"),
])
def test_malformed_defects_are_refused(defect, message):
    with pytest.raises(ConfigError, match=message):
        BearingConfig.from_dict({"defects": [defect]})


def test_defects_from_toml(tmp_path):
    path = tmp_path / "dented.toml"
    path.write_text('n_rollers = 15\n\n[[defect]]\nkind = "outer"\nangle = 1.5708\nlength = 1e-3\ndepth = 2e-6\n\n'
                    '[[defect]]\nkind = "roller"\nroller = 3\ndepth = 1e-6\n', encoding="utf-8")
    cfg = BearingConfig.from_toml(path)
    assert cfg.defects == (Defect("outer", 2e-6, angle=1.5708, length=1e-3), Defect("roller", 1e-6, roller=3))
    assert BearingConfig.from_json(cfg.to_json()) == cfg
    assert "defects" not in BearingConfig().to_dict()  # a healthy bearing's JSON is unchanged
