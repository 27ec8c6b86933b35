"""The command line: verbs run, bad input is one line naming the field with exit status 2."""

import subprocess
import sys

import pytest

from moisac.cli import main, parse_overrides


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "moisac", *args], capture_output=True, text=True, timeout=300)


def test_help_lists_the_verbs():
    r = run_cli("--help")
    assert r.returncode == 0 and "demo" in r.stdout and "train" in r.stdout
    r = run_cli("train", "--help")
    assert r.returncode == 0 and "--algo" in r.stdout and "convex" in r.stdout


def test_parse_overrides_reads_toml_literals():
    assert parse_overrides(["bs.power_dbm=35", "reward.zeta=[0.5, 0.5, 0]", "users.mobility=random_walk",
                            "mdp.evaluate_at=\"before_move\""]) == {
        "bs.power_dbm": 35, "reward.zeta": [0.5, 0.5, 0], "users.mobility": "random_walk",
        "mdp.evaluate_at": "before_move"}


@pytest.mark.parametrize("args,needle", [
    (["demo", "--set", "bs.antenas=8"], "bs.antenas"),
    (["demo", "--set", "uav.start=[400, 0]"], "uav.start"),
    (["demo", "--set", "oops"], "KEY=VALUE"),
    (["train", "--algo", "gdmdpg", "--out", "x"], "--algo"),
    (["train", "--algo", "sac", "--out", "x", "--hp", "actr_lr=1"], "hp.actr_lr"),
    (["train", "--algo", "sac", "--out", "x", "--hp", "gamma=2"], "hp.gamma"),
    (["train", "--algo", "ao-hover", "--out", "x", "--hp", "actor_lr=1"], "--hp"),
])
def test_bad_input_exits_2_naming_the_field(args, needle, tmp_path, capsys):
    args = [str(tmp_path / a) if a == "x" else a for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())  # nothing half-written


def test_corrupt_checkpoint_exits_2(tmp_path, capsys):
    (tmp_path / "checkpoint.pt").write_bytes(b"\x00garbage")
    assert main(["train", "--algo", "ddpg", "--episodes", "1", "--out", str(tmp_path), "--quiet",
                 "--set", "horizon.slots=3"]) == 2
    assert "checkpoint.pt" in capsys.readouterr().err


def test_demo_and_every_kind_of_method_run(tmp_path):
    r = run_cli("demo", "--episodes", "1", "--set", "horizon.slots=5")
    assert r.returncode == 0 and "sensing-optimal" in r.stdout, r.stderr
    for algo in ("gdmddpg", "ao-hover", "ao-greedy", "sensing-optimal"):
        out = tmp_path / algo
        assert main(["train", "--algo", algo, "--episodes", "2", "--out", str(out), "--quiet", "--eval-episodes", "1",
                     "--set", "horizon.slots=4", "--hp" if algo == "gdmddpg" else "--set",
                     "learning_starts=2" if algo == "gdmddpg" else "horizon.slots=4"]) == 0
        assert (out / "eval.csv").read_text().count("\n") == 2
