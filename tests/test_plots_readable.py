"""Figures that read at a glance (moisac.runner.plots), checked on the matplotlib Figure objects drawn
from small synthetic result tables: the Pareto figure's panels, long-tailed CIs clipped, Fig. 5's
greedy-evaluation default and its label, and the 'partial: n of m runs' mark."""

from __future__ import annotations

import dataclasses

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from moisac.runner import plots  # noqa: E402
from moisac.runner.schema import load_study  # noqa: E402
from solvers import api  # noqa: E402

METRICS = list(api.METRICS)


def _spec(name: str, profile: str = "quick"):
    return load_study(f"studies/{name}.toml").spec(profile)


def _runs(spec, rows) -> pd.DataFrame:
    """A `results.load` table: rows of (method, {sweep key: value}, seed, {metric: value})."""
    out = []
    for meth, point, seed, vals in rows:
        out.append({"method": meth, "family": api.method(meth).family, **point, "seed": seed,
                    "key": f"{meth}-{point}-{seed}", "stale": False, "done": True, "episodes": 10,
                    **{m: vals.get(m, 0.0) for m in METRICS}})
    return pd.DataFrame(out, columns=["method", "family", *spec.sweep_keys, "seed", "key", "stale", "done",
                                      "episodes", *METRICS])


@pytest.fixture
def complete(monkeypatch):
    """Every run of the study drawn (no partial mark) unless a test says otherwise."""
    monkeypatch.setattr(plots, "run_counts", lambda spec, cache=None, stale=False: (9, 9, 0))


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def _texts(fig) -> list[str]:
    return [t.get_text() for t in fig.texts] + [t.get_text() for ax in fig.axes for t in ax.texts]


# ----------------------------------------------------------------------------------------------- Pareto


def _pareto_tables(spec):
    key = spec.sweep_keys[0]
    W = [(1.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
    rows = []
    rng = np.random.default_rng(0)
    for meth, shift in (("gdmddpg", 0.0), ("ddpg", -1.0), ("ao-greedy", 0.5)):
        for w in W:
            for seed in (0, 1):
                f = (2 + 3 * w[0] + shift + 0.1 * rng.standard_normal(), -60 + 20 * w[1] + 5 * shift,
                     180 - 40 * w[2] - 5 * shift)
                rows.append({"method": meth, "family": api.method(meth).family, key: w, "seed": seed,
                             "key": f"{meth}{w}{seed}", "stale": False, "source": "run",
                             "rate": f[0], "gain_db": f[1], "energy": f[2]})
    for seed in (0, 1):
        for t in np.linspace(0, 1, 6):
            rows.append({"method": "nsga2", "family": "reference", key: None, "seed": seed, "key": f"n{seed}",
                         "stale": False, "source": "front", "rate": 1 + 5 * t, "gain_db": -30 - 20 * t,
                         "energy": 130 + 10 * t})
    pts = pd.DataFrame(rows)
    table = pd.DataFrame({"method": ["nsga2", "ao-greedy", "gdmddpg", "ddpg"], "n_seeds": [2] * 4,
                          "hypervolume": [0.64, 0.6, 0.5, 0.4], "hypervolume_ci": [0.01, 0.02, 0.05, np.nan]})
    return pts, table


def test_pareto_three_pair_panels_and_hv_bars_with_units(monkeypatch, complete):
    spec = _spec("pareto")
    pts, table = _pareto_tables(spec)
    monkeypatch.setattr(plots, "fronts", lambda *a, **k: pts)
    monkeypatch.setattr(plots, "pareto_table", lambda *a, **k: table)
    monkeypatch.setattr(plots, "load", lambda *a, **k: _runs(spec, [("gdmddpg", {spec.sweep_keys[0]: (1.0, 0.0, 0.0)},
                                                                    0, {})]))
    fig = plots.figure(spec)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 4 and not any(ax.name == "3d" for ax in axes)
    units = {"rate": "bit/s/Hz", "gain_db": "dB", "energy": "J/slot"}
    for ax, (a, b) in zip(axes[:3], [("rate", "gain_db"), ("rate", "energy"), ("gain_db", "energy")]):
        assert units[a] in ax.get_xlabel() and units[b] in ax.get_ylabel()
        fronts = [ln for ln in ax.get_lines() if ln.get_gid() == "front"]
        assert {ln.get_label() for ln in fronts} == {api.method(m).label for m in table["method"]}
        sense = (plots._SENSE[a], plots._SENSE[b])
        for ln in fronts:  # each drawn front is non-dominated in the panel's pair of objectives
            P = np.c_[ln.get_xdata(), ln.get_ydata()]
            assert api.non_dominated(P, sense).all()
    hv = axes[3]
    assert "Hypervolume" in hv.get_xlabel()
    bars = [p for p in hv.patches if p.get_width() > 0]
    assert sorted(round(p.get_width(), 6) for p in bars) == sorted(table["hypervolume"])
    assert [t.get_text() for t in hv.get_yticklabels()] == [api.method(m).label for m in table["method"][::-1]]
    # one legend, at the figure, names every method's marker and line
    (leg,) = fig.legends
    assert {t.get_text() for t in leg.get_texts()} == {api.method(m).label for m in table["method"]}
    # the markers are distinct: no two methods share (marker, colour)
    h = [(ln.get_marker(), ln.get_color()) for ln in leg.legend_handles]
    assert len(set(h)) == len(h)
    assert not any("partial" in t for t in _texts(fig))


# ----------------------------------------------------------------------------------------------- long tails


def test_long_tailed_ci_is_clipped_in_a_lines_panel(monkeypatch, complete):
    spec = _spec("fig6_power")
    key = spec.sweep_keys[0]
    rows = []
    for p in (20, 30, 40):
        for seed, e_tail in zip((0, 1, 2), (25.0, 300.0, 565.0)):  # DDPG's energy: a CI of 25..565 J
            rows.append(("ddpg", {key: p}, seed, {"rate": 1 + p / 20 + 0.1 * seed, "gain_db": -60 + p / 4,
                                                  "energy": e_tail}))
            rows.append(("ao-hover", {key: p}, seed, {"rate": 2 + p / 10 + 0.1 * seed, "gain_db": -50 + p / 4,
                                                      "energy": 130 + seed}))
            rows.append(("gdmddpg", {key: p}, seed, {"rate": 1 + p / 30, "gain_db": -65 + p / 4 + seed,
                                                     "energy": 350 + seed}))
    df = _runs(spec, rows)
    monkeypatch.setattr(plots, "load", lambda *a, **k: df)
    fig = plots.figure(spec)
    energy = fig.axes[2]
    assert "J/slot" in energy.get_ylabel()
    s = df[(df["method"] == "ddpg") & (df[key] == 20)]["energy"]  # one sweep point's 3 seeds
    from moisac.runner.results import ci95

    top = s.mean() + ci95(list(s))
    lo, hi = energy.get_ylim()
    assert hi < top and hi >= 351  # clipped above the tail, every mean still inside
    assert lo > s.mean() - ci95(list(s))
    assert any("clipped" in t.get_text() for t in energy.texts)
    tri = [ln for ln in energy.get_lines() if ln.get_marker() in ("^", "v") and not ln.get_clip_on()]
    assert len(tri) >= 3  # one triangle per clipped error bar end
    # a panel without a tail is not clipped: its limits hold every CI
    rate = fig.axes[0]
    assert not any("clipped" in t.get_text() for t in rate.texts)


def test_long_tailed_ci_is_clipped_in_a_bars_panel(monkeypatch, complete):
    spec = _spec("fig3_methods")
    rows = []
    for seed, e in zip((0, 1, 2), (20.0, 300.0, 600.0)):
        rows.append(("ddpg", {}, seed, {"energy": e, "rate": 2.0 + seed, "gain_db": -50.0, "return": 1.0}))
        rows.append(("ao-hover", {}, seed, {"energy": 130.0 + seed, "rate": 4.0, "gain_db": -45.0, "return": 2.0}))
        rows.append(("gdmddpg", {}, seed, {"energy": 150.0 + seed, "rate": 3.0, "gain_db": -48.0, "return": 1.5}))
    df = _runs(spec, rows)
    monkeypatch.setattr(plots, "load", lambda *a, **k: df)
    spec = dataclasses.replace(spec, plot={**spec.plot, "panels": ["energy", "rate"]})
    fig = plots.figure(spec)
    energy = fig.axes[0]
    assert energy.get_ylim()[1] < 900 and energy.get_ylim()[0] == 0  # bars still rise from 0
    assert any("clipped" in t.get_text() for t in energy.texts)


# ----------------------------------------------------------------------------------------------- Fig. 5


def _curve_table(spec, episodes, dip: float | None = None) -> pd.DataFrame:
    rows = []
    for meth in ("gdmddpg", "ddpg"):
        for seed in (0, 1, 2):
            for e in episodes:
                r = -300 + 500 * (1 - np.exp(-e / 500)) + 10 * seed
                if dip is not None and e <= episodes[1]:
                    r = dip
                rows.append({"method": meth, "family": "drl", "seed": seed, "key": f"{meth}{seed}", "stale": False,
                             "episode": int(e), "return": r, "rate": 2 + e / 1000, "gain_db": -60 + e / 100,
                             "energy": 150.0, "penalties": 0.0})
    return pd.DataFrame(rows)


def _fig5_runs(spec):
    rows = [(m, {}, s, {"return": 200.0, "rate": 4.0, "gain_db": -45.0, "energy": 150.0})
            for m in ("gdmddpg", "ddpg", "ao-hover") for s in (0, 1, 2)]
    return _runs(spec, rows)


def test_fig5_draws_the_greedy_evaluations_by_default_and_says_so(monkeypatch, complete):
    spec = _spec("fig5_convergence", "converge")
    assert "source" not in spec.plot and spec.run["eval_every"] == 100
    ev = _curve_table(spec, range(100, 2001, 100))
    monkeypatch.setattr(plots, "eval_curves", lambda *a, **k: ev)
    monkeypatch.setattr(plots, "curves", lambda *a, **k: pytest.fail("drew the training curves"))
    monkeypatch.setattr(plots, "load", lambda *a, **k: _fig5_runs(spec))
    assert plots.curve_source(spec) == "eval"
    fig = plots.figure(spec)
    (leg,) = fig.legends
    title = leg.get_title().get_text()
    assert "greedy evaluation" in title and "no exploration noise" in title and "every 100" in title
    curves = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == "curve:eval"]
    assert curves and all(list(ln.get_xdata()) == list(range(100, 2001, 100)) for ln in curves)
    assert {t.get_text() for t in leg.get_texts()} >= {"GDMDDPG", "DDPG", "AO-hover (reference)"}


def test_fig5_training_curves_are_labelled_and_an_early_dip_is_clipped(monkeypatch, complete):
    spec = _spec("fig5_convergence", "converge")
    spec = dataclasses.replace(spec, plot={**spec.plot, "source": "train"})
    tr = _curve_table(spec, range(0, 2000, 1), dip=-3700.0)
    monkeypatch.setattr(plots, "curves", lambda *a, **k: tr)
    monkeypatch.setattr(plots, "eval_curves", lambda *a, **k: pytest.fail("drew the evaluations"))
    monkeypatch.setattr(plots, "load", lambda *a, **k: _fig5_runs(spec))
    fig = plots.figure(spec)
    title = fig.legends[0].get_title().get_text()
    assert "training episodes" in title and "exploration noise" in title and "greedy" not in title
    ret = fig.axes[0]
    lo, hi = ret.get_ylim()
    assert -3700 < lo < -300 + 10 and hi >= 200  # the range starts from the bulk, the references inside
    assert any("clipped" in t.get_text() and "curve to -3,700" in t.get_text() for t in ret.texts)
    # without a profile's eval_every the default is the training episodes
    assert plots.curve_source(_spec("fig5_convergence")) == "train"


# ----------------------------------------------------------------------------------------------- partial


def test_a_partial_study_is_marked(monkeypatch):
    spec = _spec("fig5_convergence", "converge")
    monkeypatch.setattr(plots, "eval_curves", lambda *a, **k: _curve_table(spec, range(100, 2001, 100)))
    monkeypatch.setattr(plots, "load", lambda *a, **k: _fig5_runs(spec))
    monkeypatch.setattr(plots, "run_counts", lambda *a, **k: (9, 24, 0))
    fig = plots.figure(spec)
    assert "partial: 9 of 24 runs" in _texts(fig)
    plt.close(fig)
    monkeypatch.setattr(plots, "run_counts", lambda *a, **k: (24, 24, 3))  # complete (3 from --stale)
    fig = plots.figure(spec)
    assert not any("partial" in t for t in _texts(fig))


def test_run_counts_of_an_empty_cache(tmp_path):
    spec = _spec("fig5_convergence")
    n, m, old = plots.run_counts(spec, tmp_path)
    assert (n, old) == (0, 0) and m == len(spec.methods) * len(spec.seeds)


def test_plot_study_writes_the_partial_mark_into_the_files(monkeypatch, tmp_path):
    spec = _spec("fig6_power")
    rows = [(m, {spec.sweep_keys[0]: p}, s, {"rate": 1.0 + p / 10, "gain_db": -50.0, "energy": 150.0 + s})
            for m in ("ddpg", "ao-hover") for p in (20, 30) for s in (0, 1)]
    monkeypatch.setattr(plots, "load", lambda *a, **k: _runs(spec, rows))
    monkeypatch.setattr(plots, "run_counts", lambda *a, **k: (8, 90, 0))
    seen = {}
    real = plots.figure

    def spy(*a, **k):
        seen["fig"] = real(*a, **k)
        return seen["fig"]

    monkeypatch.setattr(plots, "figure", spy)
    paths = plots.plot_study(spec, out_dir=tmp_path)
    assert all(p.stat().st_size > 0 for p in paths)
    assert "partial: 8 of 90 runs" in _texts(seen["fig"])
