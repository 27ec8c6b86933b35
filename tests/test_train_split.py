"""The training code split into loop, agent, evaluation and checkpoint: the agent protocol
and the random agent, the random method's pinned numbers, the checkpoint format, the one home of
the evaluation seed, and the hyperparameters' docs."""

import ast
import dataclasses
import typing
from pathlib import Path

import numpy as np
import pytest
import torch

from moisac.scenario import ConfigError
from solvers.conventions import EPISODE_FIELDS, EVAL_FIELDS, eval_seed
from solvers.drl import train as train_mod
from solvers.drl.agent import Agent, RandomAgent, make_agent
from solvers.drl.common import HParams, format_hp_help, hp_docs, make_generators
from solvers.drl.evaluation import evaluate, rollout
from solvers.drl.gdmddpg import GDMDDPG
from solvers.drl.sac import SAC
from solvers.drl.train import load_agent, make_spec, train
from solvers.heuristic import RandomPolicy

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(scenario_overrides={"horizon.slots": 5}, hp_overrides={"learning_starts": 10, "hidden": 16,
                                                                     "batch_size": 8}, eval_every=2)


def test_every_agent_meets_the_protocol():
    hp = HParams(hidden=8)
    for agent in (RandomAgent([0, 1], 6), GDMDDPG(5, 6, hp, [0, 1]), SAC(5, 6, hp, [0, 1])):
        assert isinstance(agent, Agent)
    assert not RandomAgent([0], 6).learns and GDMDDPG.learns and SAC.learns
    with pytest.raises(TypeError, match="does not learn"):
        RandomAgent([0], 6).update(None)


def test_random_agent_draws_the_streams_of_the_original_code():
    K, A = 3, 7
    obs = torch.zeros(K, 4)
    agent = RandomAgent([0, 1, 5], A)
    # training (and every learner's warm-up): agent k's own torch stream, 2 U(0, 1) - 1
    gens = make_generators([s + 32452843 for s in (0, 1, 5)])
    want = 2 * torch.stack([torch.rand(A, generator=g) for g in gens]) - 1
    assert torch.equal(agent.act(obs, explore=True), want)
    # evaluation: one numpy generator seeded 0 for the batch, restarted by begin_evaluation
    rng = np.random.default_rng(0)
    agent.begin_evaluation()
    first = [agent.act(obs, explore=False).numpy() for _ in range(2)]
    for a in first:
        assert a.dtype == np.float64 and np.array_equal(a, rng.uniform(-1, 1, size=(K, A)))
    agent.begin_evaluation()
    assert np.array_equal(agent.act(obs, explore=False).numpy(), first[0])
    assert np.array_equal(RandomPolicy(A, seed=0)(np.zeros((K, 4))), first[0])  # one home: RandomPolicy


def test_random_method_numbers_are_pinned(tmp_path):
    """The numbers of the code before the split (tiny run: 5 slots, 4 episodes, seeds 0 and 1)."""
    res = train(make_spec("random", 4, [0, 1], **SMALL), tmp_path, progress=False)
    ep0 = [r["return"] for r in res["episodes"] if r["episode"] == 0]
    assert ep0 == pytest.approx([-273.87628093929857, -175.92324568064956], rel=1e-12)
    assert [r["episode"] for r in res["eval"]] == [2, 2, 4, 4]  # every evaluation restarts the stream
    assert [r["return"] for r in res["eval"]] == pytest.approx(
        [-140.92571038126903, -122.09781535732532] * 2, rel=1e-12)
    assert all(r["critic_loss"] == 0.0 and r["actor_loss"] == 0.0 for r in res["episodes"])
    # a learner's warm-up slots are the random method's actions
    ddpg = train(make_spec("ddpg", 1, [0, 1], **SMALL), tmp_path / "ddpg", progress=False)
    assert [r["return"] for r in ddpg["episodes"]] == ep0
    # the random method's run directory gives a random agent back; its rollout restarts the stream
    spec, agent = load_agent(tmp_path)
    assert isinstance(agent, RandomAgent)
    a, b = rollout(agent, spec), rollout(agent, spec)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert evaluate(agent, spec, 1) == evaluate(agent, spec, 1)


def test_checkpoint_format_is_unchanged(tmp_path):
    # elapsed_s (the training time over every resume) was added later; a checkpoint without it loads
    base = {"key", "episode", "steps", "episodes", "eval", "sample_gens", "warm_gens", "env_rngs", "elapsed_s"}
    for method, extra in (("random", set()), ("ddpg", {"agent", "buffer"})):
        train(make_spec(method, 2, [0], **SMALL), tmp_path / method, progress=False)
        ck = torch.load(tmp_path / method / "checkpoint.pt", weights_only=True)
        assert set(ck) == base | extra
        assert all(isinstance(s, str) for s in ck["env_rngs"])
        header = (tmp_path / method / "eval.csv").read_text().splitlines()[0]
        assert header.split(",") == list(EVAL_FIELDS)
        assert (tmp_path / method / "episodes.csv").read_text().splitlines()[0].split(",") == list(EPISODE_FIELDS)


def test_the_old_names_stay_importable_from_train():
    for name in ("TrainSpec", "train", "make_spec", "make_env", "load_agent", "rollout", "evaluate",
                 "evaluate_weights", "TrainingDiverged", "CheckpointError", "CONDITIONING", "EVAL_FIELDS",
                 "EPISODE_FIELDS", "_write_csv"):
        assert hasattr(train_mod, name), name
    assert train_mod.EVAL_FIELDS == list(EVAL_FIELDS) and train_mod.EPISODE_FIELDS == list(EPISODE_FIELDS)


def test_rollout_defaults_to_the_first_evaluation_episode(tmp_path):
    spec = make_spec("random", 1, [3, 4], **SMALL)
    agent = make_agent(spec, 1, spec.scenarios[0].action_dim)
    a = rollout(agent, spec)
    b = rollout(agent, spec, seeds=[eval_seed(3, 0), eval_seed(4, 0)])
    assert all(np.array_equal(a[k], b[k]) for k in a)


def _sources(*names):
    return {n: (ROOT / n).read_text() for n in names}


def test_one_home_for_the_evaluation_seed_and_no_none_agent():
    drl = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "solvers" / "drl").glob("*.py"))
    for name, text in _sources(*drl).items():
        assert "1_000_003" not in text and "1000003" not in text, name
    for name, text in _sources("solvers/drl/train.py", "solvers/drl/evaluation.py",
                               "solvers/drl/checkpoint.py").items():
        assert "agent is None" not in text and "agent is not None" not in text, name
        tree = ast.parse(text)
        n_lines = len(text.splitlines())
        assert n_lines < 200, f"{name}: {n_lines} lines"
        assert ast.get_docstring(tree), name


# -- hyperparameter docs ----------------------------------------------------------------------------
def test_every_hyperparameter_has_a_doc_and_the_fields_are_unchanged():
    docs = hp_docs()
    assert list(docs) == [f.name for f in dataclasses.fields(HParams)]
    assert all(len(d) > 10 for d in docs.values()), [k for k, d in docs.items() if len(d) <= 10]
    assert docs["learning_starts"].startswith("(choice) Transitions collected with uniform random actions")
    hints = typing.get_type_hints(HParams)
    assert (hints["algo"], HParams().algo, hints["buffer_size"], HParams().buffer_size) == (
        typing.Literal["gdmddpg", "sac"], "gdmddpg", int, 100_000)
    # the spec keys (the cache keys of every DRL run) of the code before the docs: the keys that
    # checkpoints written before checkpoint_every left the key hold (`key(legacy=True)`), and the keys now
    # (with beam_head = "mlp", the HParams default: the presets' channel head came later, see below)
    methods = ("random", "ddpg", "sac", "gdmddpg", "gdmddpg-cond", "hybrid-sac")
    specs = [make_spec(m, 3, [0, 1], hp_overrides={"beam_head": "mlp"}) for m in methods]
    assert [s.key(legacy=True) for s in specs] == ["b3a55640546f393b", "37391030505084d6", "89024f99d3657e25",
                                                   "5700e7b7b2978f1b", "2ccdf363d0cb396c", "038384227e7437d0"]
    assert [s.key() for s in specs] == ["b710284cc70e0dda", "5baf8f25f00c38c2", "18d19e69aedc7f4a",
                                        "cd4ef797c29b866c", "9eb5c124aac11180", "2196d98ae13b2447"]
    # the presets as they are: beam_head = "channel" (DDPG, SAC, GDMDDPG, the conditioned one) gives them
    # new keys; random and the flight-only hybrid keep theirs
    specs = [make_spec(m, 3, [0, 1]) for m in methods]
    assert [s.key() for s in specs] == ["b710284cc70e0dda", "bcf2cdfe96c8d9f0", "cb2b961552817f11",
                                        "faaf8b8185dcee02", "27f077b6ae759d08", "2196d98ae13b2447"]


def test_hp_help_table_lists_name_type_default_doc():
    text = format_hp_help()
    lines = text.splitlines()
    assert lines[0].split()[:4] == ["name", "type", "default", "meaning"]
    for f in dataclasses.fields(HParams):
        row = next(line for line in lines if line.split()[:1] == [f.name])
        assert repr(f.default) in row, f.name
    assert any(line.split()[:3] == ["replay", "uniform|per|ere|rper", "'rper'"] for line in lines)
    assert max(len(line) for line in lines) <= 100


def test_unknown_hp_names_get_a_suggestion_or_the_list():
    with pytest.raises(ConfigError, match=r"did you mean learning_starts \(Transitions collected") as e:
        HParams().with_overrides({"learnig_starts": 5})
    assert "--list-hp" in str(e.value) and e.value.field == "hp.learnig_starts"
    with pytest.raises(ConfigError, match="one of the hyperparameters algo, actor, ") as e:
        HParams().with_overrides({"zzz": 1}, prefix="study.hp")
    assert "--list-hp" in str(e.value) and e.value.field == "study.hp.zzz"
