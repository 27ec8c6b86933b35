"""The Python API for notebooks (`moisac.make_env`, `moisac.train`, `moisac.load_results`): the example
of docs/api.md, run as it is written, and what it promises beyond the example."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import pandas as pd
import pytest

import moisac

ROOT = Path(__file__).resolve().parents[1]


def _first_python_block(path: Path) -> str:
    m = re.search(r"^```python\n(.*?)^```", path.read_text(), re.S | re.M)
    assert m, f"{path} has no ```python block"
    return m.group(1)


def test_the_example_of_docs_api_runs(monkeypatch, capsys, tmp_path):
    import tempfile

    monkeypatch.chdir(ROOT)  # the example reads the committed runs by a path relative to the repository
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # train's run folder (out=None): a temporary one here
    ns: dict = {}
    exec(compile(_first_python_block(ROOT / "docs" / "api.md"), "docs/api.md", "exec"), ns)
    res, df, curve = ns["res"], ns["df"], ns["curve"]
    assert isinstance(res, moisac.TrainResult)
    assert list(res.eval["seed"]) == [0, 1] and set(res.eval["method"]) == {"ddpg"}
    assert len(res.curves) == 3 * 2 and len(curve) == 3  # 3 episodes of 2 agents
    assert (res.out / "checkpoint.pt").is_file() and res.out.parent == tmp_path
    assert isinstance(df, pd.DataFrame) and len(df) > 0 and {"gdmddpg", "ao-hover"} <= set(df["method"])
    assert "ao-hover" in capsys.readouterr().out


def test_environments_are_registered_by_import_of_any_moisac_module():
    assert "moisac/IRSISAC-v0" in gym.registry and "moisac/IRSISAC-MO-v0" in gym.registry
    env = gym.make("moisac:moisac/IRSISAC-v0")  # the module:id form imports moisac first
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_make_env_takes_a_scenario_or_overrides():
    from moisac.vec import BatchedIRSISACEnv

    sc = moisac.Scenario().with_overrides({"bs.antennas": 4})
    assert moisac.make_env(sc).unwrapped.scenario == moisac.make_env({"bs.antennas": 4}).unwrapped.scenario == sc
    mo = moisac.make_env(vector_reward=True)
    assert mo.unwrapped.reward_dim == 4
    venv = moisac.make_env({"horizon.slots": 3}, num_envs=3)
    assert isinstance(venv, BatchedIRSISACEnv) and venv.num_envs == 3
    with pytest.raises(moisac.ConfigError, match="bs.antenas"):
        moisac.make_env({"bs.antenas": 4})


def test_train_runs_a_baseline_and_checks_its_options(tmp_path):
    res = moisac.train("sensing-optimal", seeds=[3], scenario={"horizon.slots": 3}, eval_episodes=1,
                       out=tmp_path / "s", trajectory=True)
    assert list(res.eval["seed"]) == [3] and res.curves.empty and res.eval["rate"].notna().all()
    assert len(res.trajectories) == 1 and len(res.trajectories[0]) == 4
    with pytest.raises(moisac.ConfigError, match=r"hp\.gama"):
        moisac.train("ddpg", episodes=1, hp={"gama": 0.9}, out=tmp_path / "d")
    with pytest.raises(moisac.ConfigError, match="hp"):
        moisac.train("ao-hover", hp={"x": 1}, out=tmp_path / "a")
    with pytest.raises(KeyError, match="unknown method"):
        moisac.train("td3")


def test_load_results_refuses_a_folder_that_holds_no_study(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # another folder: no results/fig3_methods here
    with pytest.raises(moisac.NoResults, match=r"no results of study 'fig3_methods' \[quick\] in .*results/fig3_methods"):
        moisac.load_results("fig3_methods", "quick")
    (tmp_path / "empty" / "runs").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="moisac study run fig3_methods"):
        moisac.load_results("fig3_methods", cache=tmp_path / "empty")
    from moisac.runner import results

    with pytest.raises(results.NoResults):  # the results API's own load refuses it too
        results.load("fig3_methods", cache=tmp_path / "empty")
    pending = results.load("fig3_methods", cache=tmp_path / "empty", include_pending=True)
    assert len(pending) > 0 and not pending["done"].any()  # asked for: the runs to do


def test_import_moisac_stays_light():
    import subprocess
    import sys

    code = "import sys, moisac; print(int('torch' in sys.modules), int('pandas' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "0"]
