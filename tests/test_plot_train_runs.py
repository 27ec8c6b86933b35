"""scripts/plot_train_runs.py: the converge-budget learning curves from `moisac train` run directories."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "paper_figs" / "converge_runs"


def _script():
    spec = importlib.util.spec_from_file_location("plot_train_runs", ROOT / "scripts" / "plot_train_runs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_per_seed_means_and_slots(tmp_path):
    mod = _script()
    method, T, df = mod._load(RUNS / "sac_chan")
    assert (method, T) == ("sac", 100)
    raw = pd.read_csv(RUNS / "sac_chan" / "eval.csv")
    last = raw[raw["episode"] == raw["episode"].max()]
    # one row per (episode, seed); each the mean of that seed's evaluation episodes
    assert len(df) == raw.groupby(["episode", "seed"]).ngroups
    got = df[df["episode"] == raw["episode"].max()].set_index("seed")["rate"]
    want = last.groupby("seed")["rate"].mean()
    assert (got - want).abs().max() < 1e-12
    m, _, _ = mod._load(RUNS / "ao-hover-los")
    assert m == "ao-hover-los"  # `--algo ao-hover --knowledge los` is drawn as the registered LoS method


def test_draws_png_and_pdf_and_refuses_a_run_without_eval(tmp_path, capsys):
    mod = _script()
    out = tmp_path / "fig"
    assert mod.main([str(RUNS / "gdm-ddpg_chan"), "--ref", str(RUNS / "random"), "--out", str(out)]) == 0
    assert out.with_suffix(".png").stat().st_size > 0 and out.with_suffix(".pdf").stat().st_size > 0
    bad = tmp_path / "bad"
    shutil.copytree(RUNS / "random", bad)
    (bad / "eval.csv").unlink()
    assert mod.main([str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "no eval.csv" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
