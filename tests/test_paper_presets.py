"""The paper-configuration presets (`ddpg-paper`, `gdmddpg-paper`; issue 39, docs/drl.md) and the
claim test of `scripts/compare_runs.py`."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from solvers import api
from solvers.drl import nets
from solvers.drl.agent import make_agent
from solvers.drl.learn_bench import CONVERGE_HP, _method_hp
from solvers.drl.spec import make_spec
from solvers.drl.train import train

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"horizon.slots": 5, "bs.antennas": 2, "irs.lx": 1, "irs.ly": 2, "users.positions": [[180, 190, 0]]}


def test_the_paper_presets_are_the_papers_forms_and_sizes():
    """Section V-A and Table I: one critic on the raw action, the box (tanh / clip) actor, Eq. 39's
    tanh(eps) and the literal chain for the diffusion actor, 256 wide, batch 128, buffer 100,000, lr 5e-4,
    gamma 0.99, epsilon 0.005; none of the project's fixes."""
    d, g = make_spec("ddpg-paper", 1, [0]).hp, make_spec("gdmddpg-paper", 1, [0]).hp
    for hp in (d, g):
        assert (hp.critic, hp.critic_input, hp.actor_out) == ("mlp", "raw", "box")
        assert (hp.hidden, hp.batch_size, hp.buffer_size) == (256, 128, 100_000)
        assert (hp.actor_lr, hp.critic_lr, hp.gamma, hp.tau, hp.updates_per_step) == (5e-4, 5e-4, 0.99, 0.005, 1)
        assert not hp.twin_critic and hp.n_step == 1 and hp.exploration_noise
    assert (d.actor, d.replay) == ("mlp", "uniform")
    assert (g.actor, g.replay, g.eps_squash, g.clip_denoised) == ("diffusion", "rper", "tanh", False)
    # the project's presets differ from them exactly in the fixes (and the sizes they leave to HParams)
    assert make_spec("gdmddpg", 1, [0]).hp.critic == "split" and make_spec("ddpg", 1, [0]).hp.actor_out == "structured"


def test_bench_learn_keeps_the_paper_sizes_and_an_explicit_hp_beats_them():
    assert _method_hp("ddpg-paper", {}) == {}  # its own 256 / 128 stay
    assert _method_hp("ddpg", {}) == CONVERGE_HP
    assert _method_hp("gdmddpg-paper", {"hidden": 32}) == {"hidden": 32}
    assert make_spec("ddpg-paper", 1, [0], hp_overrides=_method_hp("ddpg-paper", {})).hp.hidden == 256


@pytest.mark.parametrize("method", ["ddpg-paper", "gdmddpg-paper"])
def test_the_paper_presets_train_with_one_critic_on_the_raw_action(method, tmp_path):
    """They run through the product's loop: the critic is the paper's one MLP (no split, no decoded
    features), and a few updates leave finite, changed weights."""
    torch.set_num_threads(1)
    spec = make_spec(method, 3, [0, 1], scenario_overrides=SMALL,
                     hp_overrides={"hidden": 16, "batch_size": 8, "learning_starts": 5, "f_min": 5}, eval_every=0, eval_episodes=1)
    assert api.method(method).learns and api.method(method).family == "drl"
    res = train(spec, tmp_path, progress=False)
    assert len(res["eval"]) == 2 and all(np.isfinite(r["return"]) for r in res["eval"])
    from solvers.drl.train import load_agent

    loaded, agent = load_agent(tmp_path)
    # the paper's one critic Q(s, a) on the raw action: no split, no decoded features
    assert type(agent.critic) is nets.Critic and agent.critic.feats is None and not agent.split
    init = make_agent(loaded, agent.obs_dim, agent.act_dim, compiled=False)  # the same seeds: the start weights
    trained, start = list(agent.critic.parameters()), list(init.critic.parameters())
    assert all(torch.isfinite(p).all() for p in trained)
    assert any(not torch.equal(p, p0) for p, p0 in zip(trained, start))


def _compare():
    spec = importlib.util.spec_from_file_location("compare_runs", ROOT / "scripts" / "compare_runs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _frame(rate, gain_db, energy):
    n = len(rate)
    return pd.DataFrame({"rate": rate, "gain_db": gain_db, "energy": energy, "penalties": [0.0] * n,
                         "return": [0.0] * n})


def test_claim_verdicts_follow_the_welch_interval():
    """Hand-made seeds: A clearly better on rate, clearly worse on energy, no different on G."""
    cmp = _compare()
    a = _frame([4.0, 4.1, 3.9, 4.0, 4.05], [-44.0, -45.0, -43.0, -44.5, -43.5], [170.0, 171.0, 169.0, 170.5, 169.5])
    b = _frame([2.0, 2.1, 1.9, 2.0, 1.95], [-44.2, -43.1, -45.0, -44.0, -43.7], [150.0, 151.0, 149.0, 150.5, 149.5])
    lines = cmp.versus(a, b)
    assert lines[0].startswith("- rate: +101.") and lines[0].endswith("**holds**")
    assert "outside it" in lines[0]  # +50% is not inside [+9x%, +10x%]
    assert lines[1].startswith("- gain:") and lines[1].endswith("**inside the CIs**")
    assert lines[2].startswith("- energy: +13.") and lines[2].endswith("**does not hold**")


def test_the_committed_paper_config_table_is_the_committed_runs():
    """docs/results/paper_config.md's 50,000-slot rows are what `scripts/compare_runs.py` makes of the
    committed runs (paper_figs/paper_config_runs/*_50k: spec.json and eval.csv)."""
    cmp = _compare()
    runs = ROOT / "paper_figs" / "paper_config_runs"
    page = (ROOT / "docs" / "results" / "paper_config.md").read_text()
    for name in ("ddpg-paper_50k", "gdmddpg-paper_50k", "ddpg_50k", "gdmddpg_50k"):
        df = cmp.final(runs / name)
        assert len(df) == 5 and df["slots"].iloc[0] == 50_000
        assert cmp.row(df) + " " in page, name  # the page adds the saturation column after it
    for name in ("ddpg-paper_200k", "gdmddpg-paper_200k"):
        df = cmp.final(runs / name)
        assert len(df) == 5 and df["slots"].iloc[0] == 200_000
        assert cmp.row(df) + " " in page, name
    for budget in ("50k", "200k"):  # each relative difference of the claims is on the page
        lines = cmp.versus(cmp.final(runs / f"gdmddpg-paper_{budget}"), cmp.final(runs / f"ddpg-paper_{budget}"))
        for line in lines:
            claim, rest = line[2:].split(": ", 1)
            assert rest.split(",")[0].split(" (")[0] in page, (budget, line)


@pytest.mark.parametrize("name", ["ddpg-paper_50k", "gdmddpg_50k", "ddpg-paper_200k", "gdmddpg-paper_200k"])
def test_a_committed_policy_rolls_out_to_its_committed_evaluation(name):
    """paper_figs/paper_config_runs/<run>/policy.pt (`moisac export`) evaluated on the runner's
    evaluation episodes gives the run's last eval.csv rows: to float tolerance (the committed runs were
    made on one machine's CPU kernels; a penalty slot must match exactly)."""
    torch.set_num_threads(1)
    run = ROOT / "paper_figs" / "paper_config_runs" / name
    spec, agent = api.load_policy(run / "policy.pt")
    assert spec.seeds == (0, 1, 2, 3, 4) and spec.episodes == (2000 if name.endswith("_200k") else 500)
    rows = api.evaluate_policy(spec, agent)
    want = _compare().final(run)
    for r, (_, w) in zip(rows, want.iterrows(), strict=True):
        assert r["penalties"] == w["penalties"], (name, r["seed"])
        for k in ("return", "rate", "gain_db", "energy"):
            assert r[k] == pytest.approx(w[k], rel=1e-4, abs=1e-3), (name, r["seed"], k)
