"""Every bad input refused cleanly: exit 2, the flag, field or path named, no traceback, and
nothing stored before changed (every file of the workspace hashed before and after).

Each row is the argv of `moisac` (run in-process through `moisac.cli.main`); ``{run}`` is a finished
`moisac train` run directory, ``{study}``/``{cache}`` a tiny study and its filled cache, ``{typo}`` a
study file with a misspelt key, ``{file}`` a regular file (a path under it cannot be written: we may run
as root, where chmod blocks nothing).
"""

from __future__ import annotations

import hashlib
import textwrap
from pathlib import Path

import pytest

from moisac.cli import main

STUDY = """
title = "tiny"
methods = ["sensing-optimal"]
seeds = [0, 1]
metrics = ["return", "rate", "gain_db", "energy"]
[scenario]
"horizon.slots" = 3
[run]
eval_episodes = 1
[plot]
kind = "bars"
[profiles.quick]
run = { eval_episodes = 1 }
"""
TRAIN = ["train", "--algo", "ddpg", "--episodes", "1", "--set", "horizon.slots=3", "--eval-episodes", "1",
         "--hp", "hidden=8", "--hp", "batch_size=4", "--hp", "learning_starts=2", "--hp", "buffer_size=32", "--quiet"]
DDPG = ["train", "--algo", "ddpg", "--episodes", "1", "--set", "horizon.slots=3", "--out", "{run}", "--quiet"]
HOVER = ["train", "--algo", "ao-hover", "--set", "horizon.slots=3", "--out", "{run}", "--quiet"]

ROWS = [
    # Inputs that once gave tracebacks instead of errors
    (["demo", "--episodes", "0"], "--episodes"),
    (["demo", "--episodes", "-2"], "--episodes"),
    (["demo", "--seed", "-5"], "--seed"),
    ([*DDPG, "--checkpoint-every", "0"], "--checkpoint-every"),
    ([*DDPG, "--device", "tpu"], "--device"),
    (["demo", "--set", "bs.power_dbm=1e308"], "bs.power_dbm"),
    (["study", "plot", "{study}", "--cache", "{cache}", "--out", "{file}/figs"], "{file}/figs"),
    (["study", "table", "{study}", "--cache", "{cache}", "--csv", "{file}/t.csv"], "{file}/t.csv"),
    (["diagnose", "{run}", "--episodes", "1", "--json", "{file}/d.json"], "{file}/d.json"),
    # Inputs once accepted although wrong
    ([*DDPG, "--eval-episodes", "0"], "--eval-episodes"),
    ([*HOVER, "--eval-episodes", "0"], "--eval-episodes"),
    ([*HOVER, "--seed", "-5"], "--seed"),
    ([*DDPG, "--seed", "-5"], "--seed"),
    ([*DDPG, "--eval-every", "-1"], "--eval-every"),
    (["demo", "--set", "horizon.slots=1e12"], "horizon.slots"),
    (["demo", "--set", "bs.power_dbm=400"], "bs.power_dbm"),
    # other flags
    ([*DDPG, "--set", "bs.powr_dbm=30"], "bs.powr_dbm"),
    ([*DDPG, "--hp", "hiden=8"], "hiden"),
    ([*DDPG, "--seeds", "0"], "--seeds"),
    ([*DDPG, "--episodes", "0"], "--episodes"),
    (["train", "--algo", "td3", "--out", "{run}"], "--algo"),
    ([*HOVER, "--hp", "hidden=8"], "--hp"),
    (["diagnose", "{run}", "--episodes", "0"], "--episodes"),
    (["diagnose", "{file}"], "{file}"),
    (["study", "run", "{typo}", "--cache", "{cache}"], "metods"),
    (["study", "run", "{study}", "--cache", "{cache}", "--workers", "0"], "--workers"),
    (["study", "run", "{study}", "--cache", "{cache}", "--device", "tpu"], "--device"),
    (["study", "run", "{study}", "--cache", "{file}/cache", "--quiet"], "{file}/cache"),
    (["study", "table", "{study}", "--cache", "{cache}", "--profile", "quik"], "quik"),
]
# scenario fields: --set FIELD=VALUE refused by demo, naming FIELD
FIELDS = ["uav.altitude=-5", "uav.v_max=0", "bs.antennas=0", "irs.lx=0", "horizon.slots=0", "horizon.slot_duration=0",
          "geometry.x_max=-1", "channel.noise_dbm=nan", "uav.start=[0,1e9]", "bs.position=[1e9,0,10]",
          "users.walk_speed=-1", "reward.zeta=[1,1]", "reward.penalty=-1", "users.placement=foo", "bs.power_dbm=-100",
          "horizon.slots=3.5"]
ROWS += [(["demo", "--set", s], s.split("=")[0]) for s in FIELDS]
# misleading messages (issue 38): the message says what is wrong (a file where a folder must be, a key that
# is unknown), not "File exists" or the value
ROWS += [
    (["study", "table", "{study}", "--cache", "{cache}", "--csv", "{file}/t.csv"], "{file} is not a directory"),
    (["study", "table", "{study}", "--cache", "{cache}", "--csv", "{file}/sub/t.csv"], "{file} is not a directory"),
    (["diagnose", "{run}", "--episodes", "1", "--json", "{file}/d.json"], "{file} is not a directory"),
    (["demo", "--set", "bs.nosuch=1"], "unknown scenario field 'bs.nosuch'"),
    ([*DDPG, "--set", "bs.nosuch=1"], "unknown scenario field 'bs.nosuch'"),
    ([*DDPG, "--set", "bs.powr_dbm=30"], "did you mean bs.power_dbm?"),
    (["demo", "--set", "bss.antennas=4"], "did you mean bs.antennas?"),
]

# sizes (issue 38): a run or study too large for the machine is refused before anything is built or written
# (`moisac.budget`), naming the input that drives the estimate; {fresh} is an --out that must stay absent
NEW = ["train", "--algo", "ddpg", "--episodes", "1", "--set", "horizon.slots=3", "--out", "{fresh}", "--quiet"]
GDM = [*NEW[:2], "gdmddpg", *NEW[3:]]
SAC = [*NEW[:2], "sac", *NEW[3:]]
USERS = "users.positions=[" + ",".join(f"[{i % 200}.0,{i // 200}.0,0.0]" for i in range(256)) + "]"
ROWS += [
    ([*NEW, "--seeds", "100000000000"], "--seeds"),
    ([*NEW, "--seeds", "1000000"], "--seeds"),
    ([*NEW, "--hp", "hidden=100000000"], "hp.hidden"),
    ([*SAC, "--hp", "hidden=100000000"], "hp.hidden"),
    ([*NEW, "--hp", "buffer_size=10**12"], "buffer_size"),
    ([*NEW, "--hp", "buffer_size=1000000000000"], "hp.buffer_size"),
    ([*NEW, "--hp", "batch_size=100000000"], "hp.batch_size"),
    ([*GDM, "--hp", "diffusion_steps=1000000"], "hp.diffusion_steps"),
    ([*NEW, "--episodes", "1000000000000"], "--episodes"),
    ([*NEW, "--set", "irs.lx=1000000"], "irs.lx"),
    ([*NEW, "--set", "bs.antennas=1024", "--set", USERS], "bs.antennas"),
    ([*NEW, "--max-memory", "1MB"], "--max-memory"),
    ([*NEW, "--max-memory", "lots"], "--max-memory"),
    ([*NEW, "--max-memory", "0"], "--max-memory"),
    (["train", "--algo", "ao-hover", "--set", "horizon.slots=3", "--out", "{fresh}", "--seeds", "100000000000"], "--seeds"),
    (["train", "--algo", "hybrid-sac", "--set", "horizon.slots=3", "--out", "{fresh}", "--hp", "buffer_size=1000000000000"],
     "hp.buffer_size"),
    (["study", "run", "{million}", "--cache", "{fresh}", "--dry-run"], "seeds"),
    (["study", "run", "{million}", "--cache", "{fresh}"], "seeds"),
    (["study", "run", "{wide}", "--cache", "{fresh}", "--dry-run"], "hp.hidden"),
    (["study", "run", "{antennas}", "--cache", "{fresh}"], "scenario.bs.antennas"),
    (["study", "run", "{long}", "--cache", "{fresh}"], "run.episodes"),
    (["study", "run", "{sweep}", "--cache", "{fresh}"], "hp.hidden"),
    (["study", "run", "{study}", "--cache", "{fresh}", "--max-runs", "1"], "seeds"),
    (["study", "run", "{study}", "--cache", "{fresh}", "--max-runs", "0"], "--max-runs"),
    (["study", "run", "{study}", "--cache", "{fresh}", "--max-memory", "1KB"], "--max-memory"),
    (["reproduce", "--studies", "{huge}", "--cache", "{fresh}", "--out", "{fresh}"], "hp.hidden"),
]
DRL_STUDY = STUDY.replace('methods = ["sensing-optimal"]', 'methods = ["sensing-optimal", "ddpg"]')
SIZES = {"million": DRL_STUDY.replace("seeds = [0, 1]", f"seeds = {list(range(1_000_000))}"),
         "wide": DRL_STUDY + "[hp]\nhidden = 100000000\n",
         "antennas": DRL_STUDY.replace("[scenario]", "[scenario]\n\"bs.antennas\" = 1024\n\"users.positions\" = "
                                       + USERS.split("=", 1)[1]),
         "long": DRL_STUDY.replace("eval_episodes = 1\n[plot]", "eval_episodes = 1\nepisodes = 1000000000000\n[plot]"),
         "sweep": DRL_STUDY + "[sweep.grid]\n\"hp.hidden\" = [8, 100000000]\n"}


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    root = tmp_path_factory.mktemp("ws")
    study, typo = root / "tiny.toml", root / "typo.toml"
    study.write_text(textwrap.dedent(STUDY))
    typo.write_text(textwrap.dedent(STUDY).replace('methods = ', 'metods = '))
    assert main(["study", "run", str(study), "--cache", str(root / "cache"), "--quiet"]) == 0
    assert main([*TRAIN, "--out", str(root / "run")]) == 0
    (root / "file").write_text("a regular file\n")
    sizes = {}
    for name, text in SIZES.items():
        (root / f"{name}.toml").write_text(text)
        sizes[name] = str(root / f"{name}.toml")
    (root / "huge").mkdir()
    (root / "huge" / "wide.toml").write_text(SIZES["wide"])
    return {"run": str(root / "run"), "study": str(study), "cache": str(root / "cache"), "typo": str(typo),
            "file": str(root / "file"), "root": root, "fresh": str(root / "fresh"), "huge": str(root / "huge"),
            **sizes}


def digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() + oct(p.stat().st_mode)
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("argv,name", ROWS, ids=[" ".join(a[:2] + a[-2:]) for a, _ in ROWS])
def test_bad_input_exits_2_naming_it_and_changes_nothing(argv, name, ws, capsys):
    argv = [a.format(**ws) for a in argv]
    name = name.format(**ws)
    before = digest(ws["root"])
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.startswith("moisac: error: ") and name in err, err
    assert "Traceback" not in err + out
    assert len(err.strip().splitlines()) == 1, err
    assert digest(ws["root"]) == before
    assert not Path(ws["fresh"]).exists()  # not even an empty folder


# misleading messages (issue 38), the ones that need their own set-up
def refused(argv: list[str], root: Path, capsys) -> str:
    """The one stderr line of `moisac argv` under the house rule (exit 2, no traceback, `root` unchanged)."""
    before = digest(root)
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.startswith("moisac: error: ") and "Traceback" not in err + out, err
    assert len(err.strip().splitlines()) == 1, err
    assert digest(root) == before
    return err


def test_jobs_names_only_the_flags_given(ws, capsys):
    run = ["study", "run", ws["study"], "--cache", ws["cache"], "--jobs", "nosuch"]
    err = refused(run, ws["root"], capsys).replace(ws["study"], "FILE")
    assert "--jobs" in err and "FILE [quick] (`study run --dry-run` with the same flags lists them)" in err, err
    assert "max_agents" not in err and "--workers" not in err and "--max-agents" not in err, err
    err = refused([*run, "--max-agents", "3", "--workers", "2"], ws["root"], capsys)
    assert "--max-agents 3" in err and "--workers 2" in err and "max_agents 0" not in err, err


def test_a_study_file_with_a_utf8_bom_is_refused_naming_the_bom(ws, tmp_path, capsys):
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + textwrap.dedent(STUDY).encode())
    for verb in ("run", "status"):
        err = refused(["study", verb, str(bom), "--cache", str(tmp_path / "cache")], tmp_path, capsys)
        assert str(bom) in err and "UTF-8 byte-order mark" in err and "Invalid statement" not in err, err
    assert not (tmp_path / "cache").exists()


def test_a_corrupt_checkpoint_suggests_no_resume(ws, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(ws["run"], run)
    # two episodes: the run is long enough to learn, so no warning line comes before the error
    argv = [*TRAIN, "--episodes", "2", "--out", str(run)]
    for garbage in (b"garbage\n", (run / "checkpoint.pt").read_bytes()[:64]):  # foreign, truncated
        (run / "checkpoint.pt").write_bytes(garbage)
        err = refused(argv, tmp_path, capsys)
        assert f"{run / 'checkpoint.pt'}: cannot be read" in err and "--no-resume" in err, err


@pytest.mark.parametrize("argv", [["study", "table", "{study}", "--cache", "{cache}", "--csv", "{file}/t.csv"],
                                  ["diagnose", "{run}", "--episodes", "1", "--json", "{file}/d.json"]])
def test_an_output_path_that_cannot_be_written_is_refused_before_any_output(argv, ws, capsys):
    """The table or the diagnosis is not printed first and then refused: the path is checked up front."""
    code = main([a.format(**ws) for a in argv])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and "is not a directory" in err, (out, err)
