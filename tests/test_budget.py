"""The pre-flight budget (`moisac.budget`, `solvers.drl.budget`): its counts against the real objects, the
input it names, its units. The refusals themselves, exit 2 with nothing written, are rows of
tests/test_bad_input.py."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from moisac import budget
from moisac.scenario import ConfigError, Scenario
from solvers import api
from solvers.drl.agent import make_agent
from solvers.drl.budget import memory_parts, parameters
from solvers.drl.replay import ReplayBuffer, ReplayConfig
from solvers.drl.train import make_spec


def real_counts(agent) -> tuple[int, int]:
    """(all, trained) weights of a built agent, each storage once (targets and frozen views included once)."""
    seen: dict[int, tuple[int, bool]] = {}
    for v in vars(agent).values():
        ps = list(v.parameters()) if isinstance(v, torch.nn.Module) else [v] if isinstance(v, torch.nn.Parameter) else []
        for p in ps:
            k = p.untyped_storage().data_ptr()
            n, g = seen.get(k, (p.numel(), False))
            seen[k] = (n, g or p.requires_grad)
    return sum(n for n, _ in seen.values()), sum(n for n, g in seen.values() if g)


@pytest.mark.parametrize("method", ["ddpg", "sac", "gdmddpg", "gdm-ddpg", "hybrid-sac"])
@pytest.mark.parametrize("hidden", [8, 40])
def test_the_weight_count_is_exact_at_any_width(method, hidden):
    """The quadratic through widths 1, 2, 3 gives the real agent's count at other widths, other
    scenario shapes and other diffusion step counts (the weights do not depend on G)."""
    m = api.method(method)
    sc = Scenario().with_overrides({"bs.antennas": 6, "irs.lx": 3, "irs.ly": 2})
    hp = {"hidden": hidden, "diffusion_steps": 7}
    spec = make_spec(method, 1, [0, 1], scenario=sc, hp_overrides=hp, preset=m.preset())
    act = sc.action_dim if spec.action_mode == "full" else 2
    agent = make_agent(spec, sc.obs_dim, act, compiled=False)
    allw, trained = real_counts(agent)
    est_all, est_trained = parameters(method, spec.hp, sc, spec.action_mode)
    assert (est_all * 2, est_trained * 2) == (allw, trained)  # K = 2 agents built, the estimate is per agent
    assert 0 < trained < allw  # targets are counted, and not as trained


def test_the_replay_estimate_is_what_the_buffer_allocates():
    sc = Scenario()
    spec = make_spec("ddpg", 1, [0, 1, 2], hp_overrides={"buffer_size": 500, "hidden": 8})
    buf = ReplayBuffer(3, sc.obs_dim, sc.action_dim, ReplayConfig(scheme="rper", capacity=500), dtype=torch.float32)
    real = sum(t.nbytes for t in vars(buf).values() if isinstance(t, torch.Tensor))
    est = memory_parts("ddpg", spec.hp, sc, 3, 1)["replay buffers"]
    assert real <= est <= 1.1 * real  # the estimate counts three zeta entries a conditioned agent adds


def test_the_estimate_grows_with_each_input_as_its_term_says():
    sc, hp = Scenario(), make_spec("gdmddpg", 1, [0]).hp
    base = memory_parts("gdmddpg", hp, sc, 1, 10)
    assert memory_parts("gdmddpg", hp, sc, 4, 10)["replay buffers"] == pytest.approx(4 * base["replay buffers"])
    big = memory_parts("gdmddpg", dataclasses.replace(hp, buffer_size=2 * hp.buffer_size), sc, 1, 10)
    assert big["replay buffers"] == pytest.approx(2 * base["replay buffers"])
    assert memory_parts("gdmddpg", dataclasses.replace(hp, diffusion_steps=50), sc, 1, 10)["gradient-step batches"] \
        > 5 * base["gradient-step batches"]
    assert memory_parts("gdmddpg", hp, sc, 1, 1000)["episode rows"] == pytest.approx(100 * base["episode rows"])
    wide = Scenario().with_overrides({"bs.antennas": 64})
    assert memory_parts("gdmddpg", hp, wide, 1, 10)["environment"] > 10 * base["environment"]


def test_the_driver_is_the_input_whose_default_takes_most_off():
    est = budget.Estimate({"a": 10, "b": 3, "c": 5}, {"a": 1, "b": 1, "c": 5},
                          lambda v: {"x": 100.0 * v["a"], "y": 1000.0 * v["b"] + v["c"]})
    assert est.total() == 1000 + 3000 + 5 and est.driver() == "b"
    assert dataclasses.replace(est, inputs={"a": 100, "b": 3, "c": 5}).driver() == "a"
    assert dataclasses.replace(est, inputs={"a": 1, "b": 1, "c": 5}).driver() is None  # nothing set beyond defaults
    with pytest.raises(ConfigError) as e:
        budget.check(est, max_memory=1000)
    assert e.value.field == "b" and e.value.value == 3 and "3.9 KiB" in str(e.value)
    assert budget.check(est, max_memory=10 ** 6) == 4005


def test_a_default_run_is_far_below_this_machine_and_a_study_counts_runs():
    est = api.memory_estimate("gdmddpg", Scenario(), 16, 2000, {}, names={"K": "--seeds", "episodes": "--episodes"})
    assert 1e8 < est.total() < 8e9  # the converge-size job of 16 agents: replay buffers of 100,000 each
    assert budget.check_runs(6, {"methods": 2, "sweep": 1, "seeds": 3}) == 6
    with pytest.raises(ConfigError) as e:
        budget.check_runs(2_000_000, {"methods": 2, "sweep": 1, "seeds": 1_000_000})
    assert e.value.field == "seeds" and "2000000 runs" in str(e.value)


@pytest.mark.parametrize("text,n", [("16GiB", 16 * 2 ** 30), ("512MB", 512 * 10 ** 6), ("2e9", 2 * 10 ** 9),
                                    ("1.5 kib", 1536), ("100", 100)])
def test_sizes_parse(text, n):
    assert budget.parse_size(text) == n


@pytest.mark.parametrize("text", ["", "lots", "-1GB", "0", "1XB", "nan", "inf GB"])
def test_bad_sizes_are_refused_naming_the_flag(text):
    with pytest.raises(ConfigError, match="--max-memory"):
        budget.parse_size(text)
