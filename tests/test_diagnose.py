"""`moisac diagnose`: Monte-Carlo returns against a hand recomputation, saturation of known actions,
every agent kind diagnosed to JSON-ready numbers, and the CLI's report and its one-line errors."""

import json

import numpy as np
import pytest
import torch

from moisac.cli import main
from solvers.drl.diagnose import (_rollouts, action_groups, action_stats, diagnose, format_report, mc_returns,
                                  saturation)
from solvers.drl.train import load_agent, make_spec, rollout, train

TINY_HP = {"learning_starts": 16, "batch_size": 8, "f_min": 10, "buffer_size": 400, "hidden": 16}
TINY_SC = {"horizon.slots": 8}


def _run(tmp_path_factory, method, episodes, seeds, name):
    out = tmp_path_factory.mktemp(name)
    spec = make_spec(method, episodes, seeds, scenario_overrides=TINY_SC, hp_overrides=TINY_HP, eval_every=0,
                     eval_episodes=1)
    train(spec, out, progress=False)
    return out


@pytest.fixture(scope="module")
def ddpg_run(tmp_path_factory):
    return _run(tmp_path_factory, "ddpg", 30, [0, 1], "ddpg")  # 240 slots, 224 updates per agent


def test_mc_returns_closed_form():
    rng = np.random.default_rng(3)
    r, gamma = rng.normal(size=(7, 2)), 0.9
    G = mc_returns(r, gamma)
    hand = np.array([[sum(gamma ** (j - t) * r[j, k] for j in range(t, 7)) for k in range(2)] for t in range(7)])
    np.testing.assert_allclose(G, hand, rtol=1e-12)
    np.testing.assert_allclose(G[-1], r[-1])


def test_diagnose_mc_returns_equal_a_hand_recomputation(ddpg_run):
    spec, agent = load_agent(ddpg_run)
    d = diagnose(spec, agent, episodes=2)
    g, T = spec.hp.gamma, spec.scenarios[0].horizon.slots
    # train.rollout of the same held-out episodes (the MLP actor is deterministic: the same actions)
    eps = [rollout(agent, spec, seeds=seeds)["reward"] for seeds in d["env_seeds"]]  # each (T, K)
    for k in range(spec.K):
        G = [[sum(g ** (j - t) * r[j, k] for j in range(t, T)) for t in range(T)] for r in eps]
        a = d["agents"][k]
        assert a["q"]["all"]["mc"] == pytest.approx(np.mean(G), rel=1e-9)
        assert a["q"]["t0"]["mc"] == pytest.approx(np.mean([x[0] for x in G]), rel=1e-9)
        assert a["q"]["all"]["n"] == 2 * T and a["q"]["t0"]["n"] == 2
        assert a["q"]["all"]["bias"] == pytest.approx(a["q"]["all"]["q"] - a["q"]["all"]["mc"], rel=1e-9, abs=1e-9)
        assert a["q"]["all"]["rmse"] >= abs(a["q"]["all"]["bias"]) - 1e-9
        assert a["behaviour"]["return"] == pytest.approx(np.mean([r[:, k].sum() for r in eps]), rel=1e-9)
    assert d["mean"]["q"]["all"]["mc"] == pytest.approx(np.mean([a["q"]["all"]["mc"] for a in d["agents"]]))
    # the split critic's heads are reported, the mean column has no seed
    assert d["critic"] == "split" and d["agents"][0]["split"]["beam_rmse"] >= 0 and d["mean"]["seed"] is None


def test_saturation_of_known_actions(ddpg_run):
    spec, _ = load_agent(ddpg_run)
    groups = action_groups(spec)
    s0 = spec.scenarios[0]
    A = 2 * s0.M * s0.N + s0.L + 2
    assert sum(sl.stop - sl.start for sl in groups.values()) == A and groups["yaw"].stop == A
    size = {g: sl.stop - sl.start for g, sl in groups.items()}
    assert size == {"W": 2 * s0.M * s0.N, "theta": s0.L, "speed": 1, "yaw": 1}
    a = np.zeros((2, 5, A))  # two "agents", five slots
    a[..., groups["W"]] = 0.3
    a[0, :, groups["W"].start] = 1.0  # one W entry at +1 in agent 0's slots: 5 of 2*5*2MN
    a[:, :2, groups["theta"]] = -0.9995  # every phase at -1 in 2 of 5 slots
    a[..., groups["speed"]] = -1.0  # hovering: every speed entry at the bound
    a[..., groups["yaw"]] = 0.998  # just inside
    sat = saturation(a, groups)
    mn2 = 2 * s0.M * s0.N
    assert sat["W"] == pytest.approx(5 / (10 * mn2))
    assert sat["theta"] == pytest.approx(0.4) and sat["speed"] == 1.0 and sat["yaw"] == 0.0
    assert sat["overall"] == pytest.approx((5 + 4 * s0.L + 10) / (10 * A))
    flight = {"W": slice(0, 0), "theta": slice(0, 0), "speed": slice(0, 1), "yaw": slice(1, 2)}
    assert saturation(np.array([[1.0, 0.0]]), flight) == {"overall": 0.5, "W": None, "theta": None,
                                                          "speed": 1.0, "yaw": 0.0}


def test_action_stats_signature(ddpg_run):
    spec, agent = load_agent(ddpg_run)
    st = action_stats(spec, agent, episodes=2)
    assert set(st) == {"saturated", "saturated_by_group"}
    assert set(st["saturated_by_group"]) == {"W", "theta", "speed", "yaw"}
    assert all(0 <= v <= 1 for v in [st["saturated"], *st["saturated_by_group"].values()])
    held_out = [[2_000_003 + 1000 * s + e for s in spec.seeds] for e in range(2)]
    assert action_stats(spec, agent, seeds=held_out) == st
    d = diagnose(spec, agent, episodes=2)
    assert st["saturated"] == pytest.approx(np.mean([a["saturation"]["overall"] for a in d["agents"]]))
    assert 0 <= action_stats(spec, None, seeds=[5])["saturated"] <= 1  # random actions


@pytest.mark.parametrize("method", ["sac", "gdmddpg"])
def test_every_agent_kind_is_diagnosed(method, tmp_path_factory):
    out = _run(tmp_path_factory, method, 3, [0, 1], method)
    spec, agent = load_agent(out)
    d = diagnose(spec, agent, episodes=2)
    json.dumps(d, allow_nan=False)
    for a in d["agents"]:
        assert all(0 <= v <= 1 for v in a["saturation"].values())
        assert all(g["rms"] >= 0 and g["std"] >= 0 for g in a["grad"].values())
        assert a["pre_squash"] is not None
    if method == "sac":
        assert d["agents"][0]["alpha"] > 0 and any("entropy" in n for n in d["notes"])
        assert d["agents"][0]["pre_squash"]["kind"] == "mu"
    else:  # the recorded x_0 is the one behind the action taken: the head maps it to that action
        ro = _rollouts(spec, agent, d["env_seeds"], pre_squash=True)
        a = agent.actor.head(torch.as_tensor(ro["raw"], dtype=torch.float32)).numpy()
        np.testing.assert_allclose(a, ro["act"], atol=1e-6)
        assert d["agents"][0]["pre_squash"]["kind"] == "x0"
        assert 0 <= d["agents"][0]["pre_squash"]["frac_at_clip"]["overall"] <= 1
    assert "behaviour" in format_report(d)


def test_cli_prints_a_report_and_writes_json(ddpg_run, tmp_path, capsys):
    js = tmp_path / "d.json"
    assert main(["diagnose", str(ddpg_run), "--episodes", "2", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    for needle in ("Q(s, a) vs Monte-Carlo return", "dQ/da", "saturation", "pre-squash u", "seed 0", "seed 1",
                   "mean", "rate bit/s/Hz"):
        assert needle in out
    d = json.loads(js.read_text())
    assert d["run_dir"] == str(ddpg_run) and d["K"] == 2 and d["episodes"] == 2 and len(d["agents"]) == 2


def _one_line_error(capsys, needle):
    err = capsys.readouterr().err
    assert err.startswith("moisac: error:") and needle in err and "Traceback" not in err and err.count("\n") == 1


def test_cli_errors_are_one_line(ddpg_run, tmp_path, tmp_path_factory, capsys):
    assert main(["diagnose", str(tmp_path / "missing")]) == 2
    _one_line_error(capsys, "missing")
    bad = tmp_path / "corrupt"
    bad.mkdir()
    (bad / "spec.json").write_text((ddpg_run / "spec.json").read_text())
    (bad / "checkpoint.pt").write_bytes(b"\x00garbage")
    assert main(["diagnose", str(bad)]) == 2
    _one_line_error(capsys, "corrupt")
    rnd = _run(tmp_path_factory, "random", 1, [0], "random")
    assert main(["diagnose", str(rnd)]) == 2
    _one_line_error(capsys, "nothing to diagnose")
    assert main(["diagnose", str(ddpg_run), "--episodes", "0"]) == 2
    _one_line_error(capsys, "--episodes")
    assert main(["diagnose", str(ddpg_run), "--beam-gap", "-1"]) == 2
    _one_line_error(capsys, "--beam-gap")


def test_beam_gap_rebuilds_the_environments_slots_and_the_solver_beats_a_barely_trained_beam(ddpg_run, tmp_path,
                                                                                              capsys):
    """--beam-gap: each sampled slot is rebuilt from the episode's draws at the scored position, so the
    agent's own beam scores exactly what the environment reported (a misaligned draw or the position
    before the move would not); the per-slot LoS solver's beam there beats a 30-episode DDPG's beam."""
    js = tmp_path / "gap.json"
    assert main(["diagnose", str(ddpg_run), "--episodes", "1", "--beam-gap", "4", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "beam gap (every 4th slot, 2 slots)" in out and "LoS solver @ hover" in out
    d = json.loads(js.read_text())
    for a in d["agents"]:
        g = a["beam_gap"]
        assert g["slots"] == 2 and len(g["hover_point"]) == 1
        assert g["check_err"] < 1e-9
        assert g["beam_loss"] == pytest.approx(g["at_agent"]["r_beam"] - g["agent"]["r_beam"], abs=1e-12)
        assert g["position_loss"] == pytest.approx(g["at_hover"]["r_beam"] - g["at_agent"]["r_beam"], abs=1e-12)
        assert g["at_agent"]["rate"] > g["agent"]["rate"] + 1.0 and g["beam_loss"] > 0.5
        c = g["critic"]  # the critic's view of the two beams (same states, same flight entries)
        assert c["solver_minus_agent"] == pytest.approx(c["solver"] - c["agent"], abs=1e-9)
        assert 0 <= c["prefers_solver"] <= 1
    spec, agent = load_agent(ddpg_run)
    assert all(a["beam_gap"] is None for a in diagnose(spec, agent, episodes=1)["agents"])  # off by default
