"""The command line a person expects: every row of docs/cli.md's table "Bad input and
CLI behaviour, as tested" is one test here, and the table names only tests that exist.

Each test runs `moisac` in-process through `moisac.cli.main` (exit status, stdout, stderr) except the
Ctrl-C one, which sends SIGINT to a `python -m moisac train` subprocess after its first checkpoint.
An error is one line on stderr, ``moisac: error: ...``, exit status 2, no traceback, nothing written.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from moisac.cli import main

ROOT = Path(__file__).resolve().parents[1]


def cli(capsys, *argv: str) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of `moisac ARGV`; --help and --version exit through SystemExit."""
    try:
        code = main(list(argv))
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


def one_error(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    assert err.startswith("moisac: error: ") and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, err


# -- --version, study list ----------------------------------------------------------------------------
def test_version(capsys):
    code, out, _ = cli(capsys, "--version")
    assert code == 0 and re.fullmatch(r"moisac \d+\.\d+\S*\n", out), out


def test_study_list(capsys):
    code, out, err = cli(capsys, "study", "list")
    assert code == 0 and not err
    names = {f.stem for f in (ROOT / "studies").glob("*.toml") if f.name != "profiles.toml"}
    assert names and all(re.search(rf"^  {re.escape(n)}\s", out, re.M) for n in names), out


# -- method and study names: case-insensitive, "did you mean" -----------------------------------------
def test_algo_is_case_insensitive(capsys):
    code, out, _ = cli(capsys, "train", "--algo", "DDPG", "--list-hp")
    assert code == 0 and out.startswith("hyperparameters of ddpg ")


def test_algo_typo_did_you_mean(capsys, tmp_path):
    code, _, err = cli(capsys, "train", "--algo", "ddgp", "--out", str(tmp_path / "run"))
    one_error(code, err, "--algo", "'ddgp'", "did you mean ddpg?")
    assert not any(tmp_path.iterdir())


def test_algo_unknown_lists_the_methods(capsys, tmp_path):
    code, _, err = cli(capsys, "train", "--algo", "td3", "--out", str(tmp_path / "run"))
    one_error(code, err, "--algo", "'td3'", "expected one of: ddpg, sac")
    assert "did you mean" not in err


TINY = """
title = "tiny"
methods = ["sensing-optimal"]
seeds = [0]
metrics = ["return", "rate"]
[scenario]
"horizon.slots" = 3
[plot]
kind = "bars"
[profiles.quick]
run = { eval_episodes = 1 }
"""


@pytest.fixture
def studies(tmp_path, monkeypatch):
    """A ./studies folder holding one tiny study, tiny.toml, in a fresh working directory."""
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "tiny.toml").write_text(TINY)
    monkeypatch.chdir(tmp_path)
    return tmp_path / "studies"


def test_study_run_typo_did_you_mean(capsys, tmp_path):
    code, _, err = cli(capsys, "study", "run", "fig6_powr", "--dry-run", "--cache", str(tmp_path / "c"))
    one_error(code, err, "FILE", "did you mean fig6_power?", "moisac study list")
    assert not any(tmp_path.iterdir())


def test_study_name_is_case_insensitive(capsys, studies):
    code, out, _ = cli(capsys, "study", "run", "Tiny", "--dry-run", "--cache", "c")
    assert code == 0 and out.startswith("tiny [quick]: 1 runs"), out


def test_reproduce_only_typo_did_you_mean(capsys, studies):
    code, _, err = cli(capsys, "reproduce", "--only", "tiyn", "--dry-run", "--cache", "c")
    one_error(code, err, "--only", "'tiyn'", "did you mean tiny?")
    code, _, err = cli(capsys, "reproduce", "--only", "fig3_metods", "--dry-run", "--studies", str(ROOT / "studies"))
    one_error(code, err, "--only", "did you mean fig3_methods?")


def test_study_run_methods_typo_did_you_mean(capsys, tmp_path):
    code, _, err = cli(capsys, "study", "run", "fig6_power", "--methods", "DDPG,gdmdpg", "--dry-run",
                       "--cache", str(tmp_path / "c"))
    one_error(code, err, "--methods", "did you mean gdmddpg?")


@pytest.mark.parametrize("argv,needles", [
    (["trian"], ["invalid choice: 'trian'", "did you mean train?", "(see moisac --help)"]),
    (["study", "rn", "x"], ["did you mean run?"]),
    (["train", "--algo", "ddpg", "--out", "{out}", "--epsiodes", "3"], ["--epsiodes", "did you mean --episodes?"]),
    (["train", "--out", "{out}"], ["required: --algo", "(see moisac train --help)"]),
    (["train", "--algo", "ddpg", "--out", "{out}", "--episodes", "x"], ["--episodes: invalid int value: 'x'"]),
], ids=["verb", "study-action", "flag", "required", "int"])
def test_usage_errors_are_one_line(argv, needles, capsys, tmp_path):
    code, _, err = cli(capsys, *[a.format(out=tmp_path / "run") for a in argv])
    one_error(code, err, *needles)
    assert not any(tmp_path.iterdir())


# -- one name for the cache flag ----------------------------------------------------------------------
def test_reproduce_cache_and_its_deprecated_alias(capsys, studies):
    args = ["reproduce", "--only", "TINY", "--dry-run"]
    code, out, err = cli(capsys, *args, "--cache", "c")
    assert code == 0 and out.startswith("tiny ") and not err
    code2, out2, err2 = cli(capsys, *args, "--results", "c")
    assert code2 == 0 and out2 == out
    assert err2 == "moisac: warning: --results is deprecated, use --cache\n"
    code, out, _ = cli(capsys, "reproduce", "--help")
    assert code == 0 and "--cache" in out and "--results" not in out


# -- a run that will take no gradient step ------------------------------------------------------------
def test_no_gradient_step_warns(capsys, tmp_path):
    code, out, err = cli(capsys, "train", "--algo", "ddpg", "--episodes", "5", "--out", str(tmp_path / "run"),
                         "--quiet", "--eval-episodes", "1", "--hp", "hidden=8")
    assert code == 0, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("moisac: warning: ddpg: 5 episodes x 100 slots = 500 slots"), err
    assert "learning_starts = 1000" in err and "no gradient step" in err and "--episodes 11 or more" in err


def test_a_budget_that_learns_has_no_warning():
    from moisac.runner.cli import gradient_steps_note
    from moisac.scenario import Scenario
    from solvers import api

    def note(episodes: int, method: str = "ddpg", **hp):
        return gradient_steps_note(api.Job(method, (Scenario(),), (0,), episodes=episodes, hp=hp))

    assert note(10) and not note(11)  # 1000 slots: none (the first step is slot 1000); 1100: 100 steps
    assert note(1, learning_starts=10)  # 100 slots: learning has started, but the replay never holds 128
    assert not note(2, learning_starts=10)
    assert not note(5, method="random")  # a method that does not learn: nothing to warn about


# -- Ctrl-C -------------------------------------------------------------------------------------------
CTRL_C = ["train", "--algo", "random", "--episodes", "600", "--set", "horizon.slots=3", "--eval-every", "0",
          "--eval-episodes", "1", "--checkpoint-every", "50", "--quiet"]


def test_ctrl_c_saves_and_says_how_to_resume(tmp_path, capsys):
    out = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    # SIGINT at its default in the child, whatever this process inherited (a background job ignores it)
    p = subprocess.Popen([sys.executable, "-m", "moisac", *CTRL_C, "--out", str(out)], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 120
        while not (out / "checkpoint.pt").exists():
            assert p.poll() is None and time.time() < deadline, p.communicate()
            time.sleep(0.02)
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130, stderr
    m = re.fullmatch(r"moisac: interrupted at episode (\d+); rerun the same command to resume\n", stderr)
    assert m, stderr
    n = int(m.group(1))
    assert 50 <= n < 600 and not stdout
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["episode"] == n and len(ck["episodes"]) == n  # saved where it stopped, not at episode 50
    assert (out / "episodes.csv").read_text().count("\n") == n + 1
    # the same command resumes there and ends with the files of a run never interrupted
    assert main([*CTRL_C, "--out", str(out)]) == 0
    assert main([*CTRL_C, "--out", str(tmp_path / "ref")]) == 0
    for f in ("episodes.csv", "eval.csv", "spec.json"):
        assert (out / f).read_bytes() == (tmp_path / "ref" / f).read_bytes(), f
    capsys.readouterr()


# -- --help that fits a screen ------------------------------------------------------------------------
def test_train_help_fits_a_screen(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    code, out, _ = cli(capsys, "train", "--help")
    assert code == 0 and len(out.splitlines()) <= 50, out
    assert "--list-hp" in out and "--list-methods" in out and "ddpg" in out
    assert "actor_lr " not in out.replace("actor_lr=", "")  # the hyperparameter table is behind --list-hp


def test_list_hp_shows_the_presets_values(capsys):
    code, out, _ = cli(capsys, "train", "--algo", "ddpg", "--list-hp")
    assert code == 0
    row = next(line for line in out.splitlines() if line.startswith("beam_head "))
    assert "'channel' *" in row, row  # the ddpg preset's value, marked as not HParams' default 'mlp'
    assert "beam_head='mlp'" in out.splitlines()[-1]
    code, out, _ = cli(capsys, "train", "--algo", "ao-hover", "--list-hp")
    assert code == 0 and "no options" in out


VERBS = [[], ["demo"], ["train"], ["diagnose"], ["study"], ["study", "list"], ["study", "run"], ["study", "status"],
         ["study", "plot"], ["study", "table"], ["reproduce"]]


def test_study_table_help_has_no_doubled_percent(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    for argv in (["study", "table"], ["study"]):
        code, out, _ = cli(capsys, *argv, "--help")
        assert code == 0 and "95% CI" in out, out
    for argv in VERBS:  # and no help of any verb is longer than a screen
        code, out, _ = cli(capsys, *argv, "--help")
        assert code == 0 and "%%" not in out and len(out.splitlines()) <= 50, (argv, out)


# -- the table of docs/cli.md -------------------------------------------------------------------------
def test_docs_table_names_these_tests():
    text = (ROOT / "docs" / "cli.md").read_text()
    section = text.split("## Bad input and CLI behaviour, as tested", 1)[1].split("\n## ", 1)[0]
    named = re.findall(r"`tests/(test_\w+)\.py::(test_\w+)", section)
    assert len(named) >= 15, named
    for module, test in named:
        src = (ROOT / "tests" / f"{module}.py").read_text()
        assert re.search(rf"^def {test}\(", src, re.M), f"{module}::{test}"
    here = set(re.findall(r"^def (test_\w+)\(", Path(__file__).read_text(), re.M))
    assert here <= {t for m, t in named if m == "test_cli_ux"} | {"test_docs_table_names_these_tests"}


def test_reproduce_draws_no_partial_figure_when_a_job_failed(capsys, studies, monkeypatch, tmp_path):
    """A study whose run had a failed job is not drawn (exit 1, one line saying so), as `study plot`
    refuses a partial study without --allow-partial."""
    from moisac.runner import cli as rcli
    from moisac.runner import plots

    drawn = []
    monkeypatch.setattr(rcli, "_run_one", lambda spec, cache, args, jobs=None: 1)
    monkeypatch.setattr(plots, "plot_study", lambda *a, **k: drawn.append(a) or [])
    code, out, err = cli(capsys, "reproduce", "--only", "tiny", "--cache", str(tmp_path / "c"),
                         "--out", str(tmp_path / "figs"), "--quiet")
    assert code == 1 and drawn == [] and "not drawn, a job failed" in err, (out, err)
