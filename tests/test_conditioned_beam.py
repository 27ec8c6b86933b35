"""HParams.beam_weights = "zeta" (issue 37): a weight-conditioned agent's channel beam head is given the
reward's weights from the state instead of learning them."""

from __future__ import annotations

import pytest
import torch

from moisac.cli import main
from moisac.scenario import ConfigError
from solvers.drl import nets
from solvers.drl.common import make_generators
from solvers.drl.spec import make_spec
from solvers.drl.train import train

SMALL = {"horizon.slots": 5, "bs.antennas": 2, "irs.lx": 1, "irs.ly": 2, "users.positions": [[180, 190, 0]]}


def test_the_shown_weights_scale_the_learned_ones_and_nothing_else():
    K, obs_dim, layout = 2, 9, (2, 1, 2)
    plain = nets.ChannelBeamHead(K, obs_dim, layout, make_generators([0, 1]), hidden=8)
    given = nets.ChannelBeamHead(K, obs_dim, layout, make_generators([5, 6]), hidden=8, zeta_weights=True)
    given.load_state_dict(plain.state_dict())
    s = torch.rand(K, 4, obs_dim)
    s[..., -3:] = torch.tensor([0.2, 0.5, 0.3])
    a = torch.rand(K, 4, 2 * 2 * 1 + 2 + 2) * 2 - 1
    R0, G0, ar0, ag0, b0 = plain.terms(s, a)
    R1, G1, ar1, ag1, b1 = given.terms(s, a)
    assert torch.equal(R0, R1) and torch.equal(G0, G1) and torch.equal(b0, b1)
    assert torch.allclose(ar1, 0.2 * ar0) and torch.allclose(ag1, 0.5 * ag0)
    # the forward is the reward's form with those weights
    want = 0.2 * ar0 * R0 + 0.5 * ag0 * 10 * torch.log10(G0 + 1e-6) + b0
    assert torch.allclose(given(s, a), want, rtol=1e-5, atol=1e-6)


def test_only_a_conditioned_agent_with_the_channel_head_takes_it(tmp_path, capsys):
    with pytest.raises(ConfigError, match="hp.beam_weights"):
        make_spec("gdmddpg", 1, [0], hp_overrides={"beam_weights": "zeta"})
    with pytest.raises(ConfigError, match="hp.beam_weights"):
        make_spec("gdmddpg-cond", 1, [0], hp_overrides={"beam_weights": "zeta", "beam_head": "mlp"})
    assert main(["train", "--algo", "ddpg", "--hp", "beam_weights=zeta", "--out", str(tmp_path / "r"), "--quiet"]) == 2
    assert "hp.beam_weights" in capsys.readouterr().err and not (tmp_path / "r").exists()
    # the default leaves every existing key as it was (the field is not hashed at its default): these are
    # the keys computed on the code before the field existed
    spec = make_spec("gdmddpg-cond", 1, [0], hp_overrides={"hidden": 16})
    assert make_spec("gdmddpg", 1, [0]).key() == "3cc091b5696bfffe" and spec.key() == "4492260d35942ab5"
    assert make_spec("gdmddpg-cond", 1, [0], hp_overrides={"hidden": 16, "beam_weights": "zeta"}).key() != spec.key()


def test_a_conditioned_agent_trains_with_the_given_weights(tmp_path):
    torch.set_num_threads(1)
    spec = make_spec("gdmddpg-cond", 3, [0, 1], scenario_overrides=SMALL, eval_every=0, eval_episodes=1,
                     hp_overrides={"hidden": 16, "batch_size": 8, "learning_starts": 5, "f_min": 5,
                                   "beam_weights": "zeta"})
    res = train(spec, tmp_path, progress=False)
    assert len(res["eval"]) == 2 and all(r["return"] == r["return"] for r in res["eval"])
