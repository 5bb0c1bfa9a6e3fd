"""Plume statistics against analytic cases: a steady Gaussian plume, a rigidly meandering one, a Poisson puff train."""

import math

import numpy as np
import pytest

from plume_rl.analysis import MeanFlowFrame, measure, runs
from plume_rl.analysis.statistics import integral_time
from plume_rl.physics import Recording


def _recording(c, *, spacing, speed=(1.0, 0.0), dt=1.0, source, origin=(0.0, 0.0)):
    u = np.broadcast_to(np.float32(speed[0]), c.shape)  # uniform flow: views, no memory
    v = np.broadcast_to(np.float32(speed[1]), c.shape)
    return Recording(c=c.astype(np.float32), u=u, v=v, origin=origin, spacing=spacing, dt=dt, source=source)


# --------------------------------------------------------------------------- a steady Gaussian plume, uniform flow
SIGMA0, K, U, Q = 0.5, 0.2, 1.0, 1.0  # initial width (m), eddy diffusivity (m^2/s), flow (m/s), release (1/s)
THETA = math.radians(30.0)  # flow direction
SOURCE = (20.0, 30.0)


def _sigma(s):
    return np.sqrt(SIGMA0**2 + 2 * K * np.maximum(s, 0) / U)


def _gaussian(s, n):
    """Eq. 1's steady plume: the depth-integrated Gaussian plume in frame coordinates; zero upwind of the source."""
    sig = _sigma(s)
    return np.where(s > 0, Q / (np.sqrt(2 * np.pi) * sig * U) * np.exp(-(n**2) / (2 * sig**2)), 0.0)


@pytest.fixture(scope="module")
def steady():
    h = 0.5
    x, y = np.meshgrid(np.arange(0, 80 + h / 2, h), np.arange(0, 80 + h / 2, h))
    d = np.array([math.cos(THETA), math.sin(THETA)])
    s = (x - SOURCE[0]) * d[0] + (y - SOURCE[1]) * d[1]
    n = -(x - SOURCE[0]) * d[1] + (y - SOURCE[1]) * d[0]
    c = np.repeat(_gaussian(s, n)[None], 8, axis=0)
    return _recording(c, spacing=(h, h), speed=(U * d[0], U * d[1]), source=SOURCE)


def test_the_frame_follows_the_mean_flow(steady):
    f = MeanFlowFrame.of(steady)
    np.testing.assert_allclose(f.direction, (math.cos(THETA), math.sin(THETA)), atol=1e-6)
    np.testing.assert_allclose(f.to_world(10.0, 0.0), np.add(SOURCE, 10 * np.array(f.direction)), atol=1e-9)
    no_flow = _recording(np.ones((2, 3, 3)), spacing=(1.0, 1.0), speed=(0.0, 0.0), source=(1.0, 1.0))
    with pytest.raises(ValueError, match="time-mean flow is zero"):
        MeanFlowFrame.of(no_flow)


def test_a_steady_gaussian_plume_has_its_analytic_width_and_an_intermittency_of_1_inside_the_contour(steady):
    threshold = 0.05
    st = measure(
        [steady], threshold=threshold, downstream=(10, 20, 30), start_downstream=(20, 40), start_crosswind=(-7, 7)
    )
    for d, x in zip(st.downstream, st.sections, strict=True):
        sig = float(_sigma(d))
        assert x.centre == pytest.approx(0.0, abs=0.02)
        assert x.width == pytest.approx(sig, rel=0.02)  # bilinear reading on a 0.5 m grid
        assert x.peak == pytest.approx(float(_gaussian(d, 0.0)), rel=0.02)
        edge = sig * math.sqrt(2 * math.log(float(_gaussian(d, 0.0)) / threshold))  # the threshold contour
        inside, outside = np.abs(x.crosswind) < edge - 0.1, np.abs(x.crosswind) > edge + 0.1
        assert inside.any() and outside.any()
        assert (x.intermittency[inside] == 1).all() and (x.intermittency[outside] == 0).all()
        assert x.axis_intermittency == 1.0 and x.intensity == pytest.approx(0.0, abs=1e-6)
        assert x.meander == pytest.approx(0.0, abs=1e-4)
        assert x.whiffs.size == 0 and x.blanks.size == 0  # never a start or an end of a detection
    # paths upflow (1 m per 1 s frame): a path detects iff the analytic plume is above threshold somewhere on its way
    s0, n0 = np.meshgrid(np.linspace(20, 40, 11), np.linspace(-7, 7, 11))
    way = s0.reshape(-1, 1) - np.arange(41)[None, :]
    best = (_gaussian(way, n0.reshape(-1, 1)) / threshold).max(axis=1)  # each path's highest reading / threshold
    grazing = np.abs(best - 1) < 0.05  # paths that only graze the contour: the 0.5 m grid's reading may flip them
    assert grazing.sum() <= 11
    assert abs(st.paths.detected - (best > 1).mean()) <= grazing.mean() + 1e-9
    assert st.paths.paths == 121 * 5 and (st.paths.first_detection >= 0).all()


# --------------------------------------------------------------------------- a rigidly meandering Gaussian plume
def test_a_rigid_sinusoidal_meander_has_its_analytic_amplitude_time_scale_and_widths():
    amp, period, sigma, dt = 3.0, 20.0, 1.0, 0.5
    t = np.arange(800) * dt  # 20 periods
    ys = np.arange(0.0, 40.5, 0.5)
    xs = np.arange(0.0, 65.0, 5.0)
    yc = 20.0 + amp * np.sin(2 * np.pi * t / period)
    c = np.exp(-((ys[None, :] - yc[:, None]) ** 2) / (2 * sigma**2))[:, :, None].repeat(xs.size, axis=2)
    rec = _recording(c, spacing=(5.0, 0.5), dt=dt, source=(0.0, 20.0))
    x = measure([rec], threshold=0.5, downstream=(20.0,)).sections[0]
    assert x.meander == pytest.approx(amp / math.sqrt(2), rel=0.01)
    assert x.meander_time == pytest.approx(period / (2 * math.pi), rel=0.03)
    # the bilinear reading between 0.5 m nodes widens a profile by about h^2 / 8 of variance: 1.6 % here
    assert x.instantaneous_width == pytest.approx(sigma, rel=0.02)
    assert x.width == pytest.approx(math.sqrt(sigma**2 + amp**2 / 2), rel=0.02)
    # the centreline is crossed by the plume twice a period: whiffs and blanks alternate at known times
    assert x.whiffs.size > 30 and x.blanks.size > 30


# --------------------------------------------------------------------------- a Poisson puff train
LAM, L, A = 0.25, 4.0, 1.0  # puff rate (1/s), puff length along the flow (m), puff concentration


@pytest.fixture(scope="module")
def puffs():
    """Puffs of length L released at Poisson times, carried at U = 1 m/s; overlapping puffs add."""
    dt, frames, h = 0.1, 120_000, 0.25
    rng = np.random.default_rng(0)
    arrivals = np.cumsum(rng.exponential(1 / LAM, size=int(LAM * frames * dt * 1.5))) - 100.0  # spun up 100 s
    xs = np.arange(0.0, 50.0 + h / 2, h)
    r = xs - 5.0  # downstream of the source at x = 5
    c = np.zeros((frames, 2, xs.size), np.float32)  # uniform across y (2 rows)
    for i in range(0, frames, 10_000):  # in chunks: the index arrays stay small
        t = np.arange(i, min(i + 10_000, frames))[:, None] * dt
        # puff k covers distance r at time t iff t_k is in [t - (r + L) / U, t - r / U]
        count = np.searchsorted(arrivals, t - r / U, side="right") - np.searchsorted(arrivals, t - (r + L) / U)
        c[i : i + t.shape[0]] = np.where(r >= 0, A * count, 0.0)[:, None, :]
    return _recording(c, spacing=(h, 1.0), dt=dt, source=(5.0, 0.0))


def test_a_poisson_puff_train_has_its_closed_form_whiff_statistics(puffs):
    """A fixed sensor sees an M/D/inf queue: intermittency 1 - e^-ld, blanks of mean 1/l, whiffs (e^ld - 1)/l."""
    st = measure(
        [puffs],
        threshold=0.5 * A,
        downstream=(20.0,),
        start_downstream=(30, 40),
        start_crosswind=(0, 0),
        start_frames=60,
    )
    x = st.sections[0]
    ld = LAM * L / U
    assert x.axis_intermittency == pytest.approx(1 - math.exp(-ld), abs=0.03)
    assert x.blanks.mean() == pytest.approx(1 / LAM, rel=0.08)
    assert x.whiffs.mean() == pytest.approx((math.exp(ld) - 1) / LAM, rel=0.08)
    # the puffs overlapping at a point are Poisson(ld): the PDF and the fluctuation intensity 1 / sqrt(ld)
    k = np.rint(x.axis_samples / A).astype(int)
    for j in range(3):
        assert np.mean(k == j) == pytest.approx(math.exp(-ld) * ld**j / math.factorial(j), abs=0.02)
    assert x.intensity == pytest.approx(1 / math.sqrt(ld), rel=0.05)
    # a sensor moving upflow at s meets puffs at l (U + s) / U, each for L / (U + s)
    s = st.speed
    lam2, d2 = LAM * (U + s) / U, L / (U + s)
    p = st.paths
    assert p.fraction == pytest.approx(1 - math.exp(-lam2 * d2), abs=0.03)
    # a path lasts only T ~ 35 s and runs cut by its ends are left out, which favours short runs: an exponential
    # blank of mean m is kept with probability ~ 1 - l / T, so the kept ones average (m - 2 m^2 / T) / (1 - m / T)
    m, path_s = 1 / lam2, 35.0 / s
    assert p.blanks.mean() == pytest.approx((m - 2 * m**2 / path_s) / (1 - m / path_s), rel=0.08)
    assert p.whiffs.mean() == pytest.approx((math.exp(lam2 * d2) - 1) / lam2, rel=0.08)
    assert p.detected == 1.0


# --------------------------------------------------------------------------- the building blocks
def test_runs_count_only_complete_runs():
    on, off = runs(np.array([1, 1, 0, 0, 0, 1, 0, 1, 1, 1, 0, 0], bool))
    assert on.tolist() == [1, 3] and off.tolist() == [3, 1]
    assert [a.size for a in runs(np.ones(5, bool))] == [0, 0]


def test_integral_time_of_a_sine_and_of_a_constant():
    """A sine of period P has the integral time P / 2 pi (its autocorrelation up to P / 4); a constant has none."""
    t = np.arange(4000) * 0.1
    assert integral_time(np.sin(2 * np.pi * t / 10.0), 0.1) == pytest.approx(10.0 / (2 * np.pi), rel=0.02)
    assert math.isnan(integral_time(np.ones(10), 1.0))


def test_bad_input_is_refused_naming_it(steady):
    with pytest.raises(ValueError, match="threshold must be"):
        measure([steady], threshold=-1.0)
    with pytest.raises(ValueError, match="speed must be"):
        measure([steady], threshold=0.1, speed=0.0)
    with pytest.raises(ValueError, match="at least one recording"):
        measure([], threshold=0.1)
    flow_only = Recording(c=None, u=steady.u, v=steady.v, origin=(0, 0), spacing=(0.5, 0.5), dt=1.0, source=None)
    with pytest.raises(ValueError, match="need a recording with a concentration"):
        measure([flow_only], threshold=0.1)


# --------------------------------------------------------------------------- plume-rl stats
def test_stats_runs_on_a_scenario_and_on_a_recording_and_refuses_bad_input(tmp_path, capsys):
    from plume_rl.cli import main
    from plume_rl.physics import save_recording

    quick = ["--steps", "20", "--grid", "41", "41", "--set", "plume.spin_up=40.0"]
    assert main(["stats", "steady", *quick, "--out", str(tmp_path / "steady")]) == 0
    out = capsys.readouterr().out
    assert "# Plume statistics: steady (seed 0)" in out and "Intermittency on the centreline" in out
    assert {p.name for p in (tmp_path / "steady").iterdir()} == {
        "stats.md",
        "profiles.png",
        "downstream.png",
        "pdf.png",
    }
    assert (tmp_path / "steady" / "stats.md").read_text() in out
    # the same folder again is refused, and left as it was
    assert main(["stats", "steady", *quick, "--out", str(tmp_path / "steady")]) == 2
    assert "exists and is not an empty folder" in capsys.readouterr().err
    # a recording: the threshold must be given
    rec = tmp_path / "plume.npz"
    save_recording(rec, _recording(np.ones((4, 3, 3)), spacing=(1.0, 1.0), source=(0.0, 1.0)))
    assert main(["stats", str(rec)]) == 2
    assert "give --threshold" in capsys.readouterr().err
    assert main(["stats", str(rec), "--threshold", "0.5", "--downstream", "1"]) == 0
    assert f"- {rec}" in capsys.readouterr().out
    assert main(["stats", str(tmp_path / "missing.npz"), "--threshold", "0.5"]) == 2
    assert "no recording" in capsys.readouterr().err
    assert main(["stats", "steady", str(rec), "--threshold", "0.5"]) == 2
    assert "not both" in capsys.readouterr().err
