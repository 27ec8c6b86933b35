"""The Pareto study end to end: the das-dennis sweep in a study file, the NSGA reference and
the weight-conditioned agent in the runner, `fronts` / `pareto_table` / `costs`, the fronts figure."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from moisac.cli import main
from moisac.runner.expand import expand, group
from moisac.runner.results import costs, fronts, load, pareto_table
from moisac.runner.schema import load_study
from solvers.pareto import DEFAULT_NORM, hypervolume, weights
from solvers.pareto.indicators import best_for_weight

STUDY = """
title = "tiny pareto"
methods = ["ddpg", "gdmddpg-cond", "ao-hover", "nsga2"]
seeds = [0, 1]
metrics = ["rate", "gain_db", "energy"]
[scenario]
"horizon.slots" = 3
[run]
episodes = 2
eval_episodes = 1
[sweep.simplex]
"scenario.reward.zeta" = 1
[reference]
pop_size = 6
generations = 2
[plot]
kind = "pareto"
[profiles.quick]
hp = { hidden = 8, learning_starts = 4, batch_size = 4, buffer_size = 200, f_min = 4, diffusion_steps = 2 }
[profiles.paper]
sweep.simplex = { "scenario.reward.zeta" = 4 }
"""


def write(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "tiny.toml"
    f.write_text(textwrap.dedent(text))
    return f


def test_simplex_sweep_is_das_dennis(tmp_path):
    st = load_study(write(tmp_path, STUDY))
    for profile, p in (("quick", 1), ("paper", 4)):
        pts = [tuple(x["scenario.reward.zeta"]) for x in st.spec(profile).points()]
        assert len(pts) == (p + 1) * (p + 2) // 2
        np.testing.assert_allclose(sorted(pts), sorted(map(tuple, weights(p))), atol=1e-12)
        assert all(abs(sum(z) - 1) < 1e-12 and min(z) >= 0 for z in pts)


@pytest.mark.parametrize("old,new,key", [
    ('"scenario.reward.zeta" = 1', '"scenario.reward.zeta" = 0', "sweep.simplex.scenario.reward.zeta"),
    ('"scenario.reward.zeta" = 1', '"scenario.bs.power_dbm" = 2', "sweep.simplex.scenario.bs.power_dbm"),
    ("pop_size = 6", "pop_sise = 6", "reference.pop_sise"),
    ("generations = 2", "generations = 0", "reference.generations"),
    ('methods = ["ddpg"', 'methods = ["nsga4"', "methods[0]"),
])
def test_bad_pareto_study_exits_2_naming_the_field(old, new, key, tmp_path, capsys):
    assert old in STUDY
    f = write(tmp_path, STUDY.replace(old, new, 1))
    assert main(["study", "run", str(f), "--cache", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert key in err and str(f) in err and "Traceback" not in err
    assert not (tmp_path / "c").exists()


def test_grouping_one_search_per_seed_and_one_conditioned_job(tmp_path):
    spec = load_study(write(tmp_path, STUDY)).spec("quick")
    plans = group(expand(spec), 0, 2)
    ref = [p for p in plans if p.method == "nsga2"]
    assert len(ref) == 2 and all(len({r.seed for r in p.runs}) == 1 and len(p.runs) == 3 for p in ref)
    assert ref[0].job().hp["pop_size"] == 6 and ref[0].job().hp["generations"] == 2
    cond = [p for p in plans if p.method == "gdmddpg-cond"]
    assert len(cond) == 1 and len(cond[0].runs) == 6  # 3 weights x 2 seeds in one job: 2 agents trained


def test_max_agents_cuts_a_conditioned_method_by_trained_agent_never_through_one(tmp_path):
    """run.max_agents counts the agents a job trains: a weight-conditioned agent answers every weight of
    its seed, so its runs stay in one job (a cut through them would train that agent twice), while a
    per-weight method is cut run by run."""
    spec = load_study(write(tmp_path, STUDY.replace("seeds = [0, 1]", "seeds = [0, 1, 2]"))).spec("quick")
    runs = expand(spec)
    for max_agents in (1, 2):
        cond = [p for p in group(runs, max_agents, 1) if p.method == "gdmddpg-cond"]
        seeds = [sorted({r.seed for r in p.runs}) for p in cond]
        assert seeds == ([[0], [1], [2]] if max_agents == 1 else [[0, 1], [2]])
        assert all(len(p.runs) == 3 * len(s) for p, s in zip(cond, seeds))  # every weight of each seed
        assert sorted(r.key for p in cond for r in p.runs) == sorted(r.key for r in runs if r.method == "gdmddpg-cond")
        ddpg = [p for p in group(runs, max_agents, 1) if p.method == "ddpg"]
        assert [len(p.runs) for p in ddpg] == [max_agents] * (9 // max_agents) + ([9 % max_agents] if 9 % max_agents else [])


@pytest.fixture(scope="module")
def done_study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pareto")
    f = write(tmp, STUDY)
    cache = tmp / "cache"
    assert main(["study", "run", str(f), "--cache", str(cache), "--quiet"]) == 0
    return f, cache, tmp


def test_fronts_reference_points_and_picks(done_study):
    f, cache, _ = done_study
    pts = fronts(f, cache=cache)
    runs = pts[pts["source"] == "run"]
    assert sorted(runs["method"].unique()) == ["ao-hover", "ddpg", "gdmddpg-cond"]
    assert len(runs) == 3 * 3 * 2  # methods x weights x seeds
    ref = pts[pts["source"] == "front"]
    assert set(ref["method"]) == {"nsga2"} and set(ref["seed"]) == {0, 1}
    df = load(f, cache=cache)
    for s in (0, 1):
        F = ref[ref["seed"] == s][["rate", "gain_db", "energy"]].to_numpy(float)
        assert 1 <= len(F) <= 6  # at most the population, listed once though three runs carry it
        for _, row in df[(df["method"] == "nsga2") & (df["seed"] == s)].iterrows():
            pick = F[best_for_weight(F, row["scenario.reward.zeta"])]
            np.testing.assert_allclose(row[["rate", "gain_db", "energy"]].to_numpy(float), pick)


def test_pareto_table_by_hand_and_costs(done_study):
    f, cache, _ = done_study
    pts = fronts(f, cache=cache)
    tab = pareto_table(f, cache=cache).set_index("method")
    assert set(tab.index) == {"ddpg", "gdmddpg-cond", "ao-hover", "nsga2"}
    for m in tab.index:
        hv = [hypervolume(g[["rate", "gain_db", "energy"]].to_numpy(float), DEFAULT_NORM)
              for _, g in pts[pts["method"] == m].groupby("seed")]
        assert tab.loc[m, "hypervolume"] == pytest.approx(np.mean(hv), abs=1e-12)
        assert tab.loc[m, "n_seeds"] == 2
    hvs = pareto_table(f, cache=cache)["hypervolume"].to_numpy()
    assert np.all(np.diff(hvs) <= 0)  # best first
    c = costs(f, cache=cache).set_index("method")
    assert c.loc["ddpg", "trained_agents"] == 6  # one agent per (weight, seed)
    assert c.loc["gdmddpg-cond", "trained_agents"] == 2  # one agent per seed covers every weight
    assert c.loc["ao-hover", "trained_agents"] == 0
    assert (c["wall_s"] > 0).all()


def test_conditioned_rows_come_from_one_agent_per_seed(done_study):
    """Every weight of one seed is the same trained agent: its training curve is identical across weights,
    while its evaluations differ with the weight."""
    f, cache, _ = done_study
    from moisac.runner.results import curves

    cv = curves(f, cache=cache)
    cv = cv[cv["method"] == "gdmddpg-cond"]
    for s in (0, 1):
        per_w = [g.sort_values("episode")["return"].to_numpy() for _, g in
                 cv[cv["seed"] == s].groupby(cv["scenario.reward.zeta"].astype(str))]
        assert len(per_w) == 3 and all(np.array_equal(per_w[0], p) for p in per_w[1:])
    df = load(f, cache=cache)
    ev = df[df["method"] == "gdmddpg-cond"]
    assert ev.groupby("seed")["return"].nunique().min() > 1


def test_table_and_fronts_figure(done_study, capsys):
    f, cache, tmp = done_study
    assert main(["study", "table", str(f), "--cache", str(cache)]) == 0
    out = capsys.readouterr().out
    assert "Pareto analysis" in out and "hypervolume" in out and "nsga2" in out
    assert main(["study", "plot", str(f), "--cache", str(cache), "--out", str(tmp / "figs")]) == 0
    for ext in ("png", "pdf"):
        p = tmp / "figs" / f"tiny.{ext}"
        assert p.is_file() and p.stat().st_size > 1000


def test_second_run_computes_nothing(done_study, capsys):
    f, cache, _ = done_study
    assert main(["study", "run", str(f), "--cache", str(cache)]) == 0
    assert "24 cached, 0 recovered, 0 computed" in capsys.readouterr().out


def test_train_cli_runs_the_reference_and_writes_its_front(tmp_path, capsys):
    out = tmp_path / "nsga"
    assert main(["train", "--algo", "nsga2", "--set", "horizon.slots=2", "--eval-episodes", "1", "--out", str(out),
                 "--quiet"]) == 0
    import pandas as pd

    front = pd.read_csv(out / "front.csv")
    assert len(front) >= 1 and list(front.columns) == ["seed", "rate", "gain_db", "energy"]
    ev = pd.read_csv(out / "eval.csv")
    # the eval row is the front point picked for the scenario's zeta
    F = front[["rate", "gain_db", "energy"]].to_numpy(float)
    np.testing.assert_allclose(ev[["rate", "gain_db", "energy"]].to_numpy(float)[0],
                               F[best_for_weight(F, (1.0, 1.0, 1.0))], rtol=1e-12)
