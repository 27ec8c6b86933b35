"""Policy-only exports (`moisac export`, solvers/drl/export.py) and `moisac rollout`: small files that
replay a trained agent's greedy evaluation exactly, and clean refusals of bad input."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from moisac.cli import main
from solvers import api
from solvers.drl.spec import make_spec
from solvers.drl.train import train

SMALL = {"horizon.slots": 5, "bs.antennas": 2, "irs.lx": 1, "irs.ly": 2, "users.positions": [[180, 190, 0]]}
HP = {"hidden": 16, "batch_size": 8, "learning_starts": 5, "f_min": 5, "buffer_size": 20_000}


@pytest.fixture(scope="module", params=["ddpg", "gdmddpg", "sac"])
def trained(request, tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp(request.param)
    spec = make_spec(request.param, 4, [0, 1], scenario_overrides=SMALL, hp_overrides=HP, eval_every=0, eval_episodes=2)
    train(spec, out / "run", progress=False)
    return request.param, out


def _last_eval(run: Path) -> list[dict]:
    with open(run / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    last = max(int(r["episode"]) for r in rows)
    return [r for r in rows if int(r["episode"]) == last]


def test_an_export_holds_the_actors_only_and_replays_the_final_evaluation_exactly(trained):
    method, out = trained
    h = api.export_policy(out / "run", out / "policy.pt")
    assert h["method"] == method and h["K"] == 2 and h["seeds"] == [0, 1] and h["episodes"] == 4
    d = torch.load(out / "policy.pt", weights_only=True)
    assert set(d) == {"format", "spec", "actor", "checkpoint_episode"}  # no critics, optimisers or replay
    assert h["bytes"] < (out / "run" / "checkpoint.pt").stat().st_size / 20
    spec, agent = api.load_policy(out / "policy.pt")
    rows = api.evaluate_policy(spec, agent)
    for got, want in zip(rows, _last_eval(out / "run"), strict=True):
        for k in ("return", "rate", "gain_db", "energy", "penalties"):
            assert got[k] == float(want[k]), (method, k)  # the same episodes and noise: exactly


def test_rollout_from_the_cli_on_a_file_and_on_a_run_directory(trained, capsys):
    method, out = trained
    assert main(["export", str(out / "run"), str(out / "cli.pt")]) == 0
    assert "kB" in capsys.readouterr().out
    want = _last_eval(out / "run")
    for src in (out / "cli.pt", out / "run"):
        assert main(["rollout", str(src), "--json", str(out / "r.json")]) == 0
        text = capsys.readouterr().out
        for r in want:
            assert f"{float(r['return']):>10.1f}{float(r['rate']):>8.3f}" in text, src


def test_a_weight_changes_the_score_not_the_actions_of_an_unconditioned_agent(trained):
    method, out = trained
    spec, agent = api.load_policy(out / "run")
    base = api.evaluate_policy(spec, agent)
    comm = api.evaluate_policy(spec, agent, zeta=(1.0, 0.0, 0.0))
    for b, c in zip(base, comm, strict=True):
        assert (b["rate"], b["gain_db"], b["energy"], b["penalties"]) == pytest.approx(
            (c["rate"], c["gain_db"], c["energy"], c["penalties"]), rel=1e-12)
    assert any(b["return"] != c["return"] for b, c in zip(base, comm))


def test_bad_policies_and_weights_exit_2_in_one_line(tmp_path, trained, capsys):
    _, out = trained
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file")
    wrong = tmp_path / "wrong.pt"
    torch.save({"format": "something-else"}, wrong)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((out / "policy.pt").read_bytes()[:200] if (out / "policy.pt").exists() else b"PK\x03\x04")
    cases = [(["rollout", str(garbage)], "garbage.pt: not a readable policy file"),
             (["rollout", str(wrong)], "wrong.pt: format: expected 'moisac-policy/1'"),
             (["rollout", str(truncated)], "truncated.pt: not a readable policy file"),
             (["rollout", str(tmp_path / "missing.pt")], "missing.pt"),
             (["rollout", str(out / "run"), "--zeta", "1,2"], "--zeta"),
             (["rollout", str(out / "run"), "--zeta", "0,0,0"], "--zeta"),
             (["rollout", str(out / "run"), "--episodes", "0"], "--episodes"),
             (["export", str(tmp_path / "no_run"), str(tmp_path / "p.pt")], "no_run: not a readable run directory")]
    # a run directory whose checkpoint is corrupt: named, in one short line (not torch's paragraph)
    bad = tmp_path / "bad_run"
    bad.mkdir()
    (bad / "spec.json").write_text((out / "run" / "spec.json").read_text())
    (bad / "checkpoint.pt").write_bytes(b"garbage")
    cases += [(["diagnose", str(bad), "--episodes", "1"], "checkpoint.pt: not a readable checkpoint"),
              (["export", str(bad), str(tmp_path / "p.pt")], "checkpoint.pt: not a readable checkpoint")]
    for argv, needle in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1 and "Traceback" not in err, (argv, err)
        assert len(err) < 300 and "weights_only" not in err, (argv, err)
    assert not (tmp_path / "p.pt").exists()


def test_the_random_method_has_no_policy_to_export(tmp_path, capsys):
    spec = make_spec("random", 1, [0], scenario_overrides=SMALL, eval_every=0, eval_episodes=1)
    train(spec, tmp_path / "run", progress=False)
    assert main(["export", str(tmp_path / "run"), str(tmp_path / "p.pt")]) == 2
    assert "has no networks" in capsys.readouterr().err and not (tmp_path / "p.pt").exists()
