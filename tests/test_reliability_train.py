"""Fault injection for training (docs/reliability.md): the process is killed (SIGKILL) at each named point of a save
(`moisac.atomic.fault_point`), then rerun; its files must be those of an uninterrupted run, byte for byte.
Also: orphaned temporary files, the umask, and storage errors with the path and the cause.

Each run is `moisac.cli.main` with the argv of ``moisac train`` in a child process. The children fork from
a forkserver that has imported the toolkit once (a fresh interpreter per run would spend ~4 s importing
torch); the uninterrupted ddpg reference also runs as the installed ``moisac`` command, and the children's
files must equal its files too.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from moisac import atomic
from moisac.atomic import KILL_ENV, StorageError, atomic_write, clean_orphans

from _killable import forkserver_context, run_cli

TINY = ["--episodes", "4", "--seeds", "2", "--set", "horizon.slots=5", "--eval-every", "2",
        "--checkpoint-every", "2", "--quiet"]
ARGS = {
    "ddpg": ["train", "--algo", "ddpg", *TINY, "--hp", "hidden=16", "--hp", "batch_size=8", "--hp",
             "learning_starts=10", "--hp", "buffer_size=64"],
    "random": ["train", "--algo", "random", *TINY],
}
FILES = ("episodes.csv", "eval.csv", "spec.json")
MOISAC = Path(sys.executable).with_name("moisac")

# Hits per point in these runs (4 episodes, a save every 2): each point of a save twice, at episodes 2 and 4.
# atomic.before_replace counts every atomic write: spec.json, episodes.csv, eval.csv at start-up (1-3),
# then episodes.csv, eval.csv, checkpoint.pt per save (4-6, 7-9).
KILLS = [
    ("ddpg", "train.before_csv.episodes:2"),
    ("ddpg", "train.after_csv.episodes:2"),
    ("ddpg", "train.before_csv.eval:2"),
    ("ddpg", "train.after_csv.eval:2"),
    ("ddpg", "train.before_checkpoint:2"),  # the final CSVs are written, the checkpoint is not
    ("ddpg", "train.after_checkpoint:2"),  # everything is written, the process dies before it exits
    ("ddpg", "train.before_checkpoint"),  # the first save: CSVs and no checkpoint at all
    ("ddpg", "atomic.before_replace:9"),  # the final checkpoint's temporary file is complete, not renamed
    ("random", "train.after_csv.episodes"),
    ("random", "train.after_checkpoint"),
    ("random", "atomic.before_replace:5"),  # eval.csv of the first save
]


@pytest.fixture(scope="module")
def forkserver():
    return forkserver_context()


def run(ctx, algo: str, out: Path, kill_at: str | None = None) -> int:
    """`moisac train` of `algo` into `out` in a child; its exit code (-9: killed by SIGKILL)."""
    log = str(out) + f".{(kill_at or 'run').replace(':', '_')}.log"
    code = run_cli(ctx, ARGS[algo] + ["--out", str(out)], log, kill_at, timeout=120)
    if code not in (0, -signal.SIGKILL):
        pytest.fail(f"{algo} {kill_at}: exit {code}\n{Path(log).read_text()}")
    return code


@pytest.fixture(scope="module")
def reference(tmp_path_factory, forkserver):
    """The uninterrupted runs: {algo: run directory}."""
    root = tmp_path_factory.mktemp("reference")
    refs = {}
    for algo in ARGS:
        refs[algo] = root / algo
        assert run(forkserver, algo, refs[algo]) == 0
    # The installed command gives the same files as the children.
    cli = root / "cli"
    r = subprocess.run([str(MOISAC), *ARGS["ddpg"], "--out", str(cli)], capture_output=True, text=True,
                       env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    assert r.returncode == 0, r.stderr
    assert all((cli / f).read_bytes() == (refs["ddpg"] / f).read_bytes() for f in FILES)
    return refs


def assert_same_run(out: Path, ref: Path) -> None:
    for f in FILES:
        assert (out / f).read_bytes() == (ref / f).read_bytes(), f
    ck, ck_ref = (torch.load(d / "checkpoint.pt", weights_only=True) for d in (out, ref))
    assert ck["episode"] == 4 and ck["episodes"] == ck_ref["episodes"] and ck["eval"] == ck_ref["eval"]
    assert not list(out.glob("*.tmp"))


@pytest.mark.parametrize("algo,kill_at", KILLS, ids=[f"{a}-{k}" for a, k in KILLS])
def test_killed_at_a_point_then_rerun_equals_uninterrupted(algo, kill_at, reference, forkserver, tmp_path):
    out = tmp_path / "run"
    assert run(forkserver, algo, out, kill_at) == -signal.SIGKILL
    if kill_at.startswith("atomic.before_replace"):
        assert list(out.glob("*.tmp"))  # the kill left a temporary file; the rerun removes it
    assert run(forkserver, algo, out) == 0
    assert_same_run(out, reference[algo])
    assert run(forkserver, algo, out) == 0  # and a run of the finished job changes nothing
    assert_same_run(out, reference[algo])


def test_short_csvs_of_a_finished_run_are_rewritten(reference, forkserver, tmp_path):
    """The state the old save order left: the final checkpoint, the CSVs of an earlier one."""
    out = tmp_path / "run"
    assert run(forkserver, "random", out) == 0
    for f in ("episodes.csv", "eval.csv"):
        lines = (out / f).read_text().splitlines(keepends=True)
        (out / f).write_text("".join(lines[:len(lines) // 2]))
    assert run(forkserver, "random", out) == 0
    assert_same_run(out, reference["random"])


# -- orphans, permissions, storage errors --------------------------------------------------------------
def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_clean_orphans_removes_only_temporaries_of_dead_writers(tmp_path):
    dead = _dead_pid()
    orphans = [tmp_path / f"checkpoint.pt.{dead}.ab_cd123.tmp", tmp_path / "eval.csv.k2j4h5g6.tmp"]  # + old naming
    kept = [tmp_path / f"result.json.{os.getpid()}.zzzzzzzz.tmp",  # its writer (this process) is alive
            tmp_path / "notes.tmp", tmp_path / "eval.csv"]
    for p in orphans + kept:
        p.write_bytes(b"x")
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / f"done.{dead}.abcdefgh.tmp").write_bytes(b"")
    assert sorted(clean_orphans(tmp_path)) == sorted(orphans)
    assert all(p.exists() for p in kept) and (sub / f"done.{dead}.abcdefgh.tmp").exists()
    assert clean_orphans(tmp_path, recursive=True) == [sub / f"done.{dead}.abcdefgh.tmp"]
    assert clean_orphans(tmp_path / "missing") == []


def test_atomic_files_respect_the_umask(tmp_path):
    atomic_write(tmp_path / "a", b"x")
    assert (tmp_path / "a").stat().st_mode & 0o777 == atomic.FILE_MODE  # not mkstemp's 0600
    old = os.umask(0)
    os.umask(old)
    assert atomic.FILE_MODE == 0o666 & ~old
    code = ("import os, sys; os.umask(0o007); from moisac.atomic import atomic_write; "
            "atomic_write(sys.argv[1], b'x')")
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "g")], check=True, timeout=60)
    assert (tmp_path / "g").stat().st_mode & 0o777 == 0o660  # group-shared cache: readable by the group
    assert not list(tmp_path.glob("*.tmp"))


def test_full_storage_names_the_path_and_the_cause(tmp_path):
    """RLIMIT_FSIZE makes writes past the limit fail with EFBIG (File too large), as a full disk does."""
    import resource

    from solvers.drl.train import make_spec, train

    spec = make_spec("ddpg", 2, [0], scenario_overrides={"horizon.slots": 3},
                     hp_overrides={"hidden": 16, "batch_size": 4, "learning_starts": 2, "buffer_size": 64},
                     eval_episodes=1, checkpoint_every=1)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old_handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, hard))
    try:
        with pytest.raises(StorageError) as e:
            train(spec, tmp_path, progress=False)
        with pytest.raises(StorageError, match="File too large"):
            atomic_write(tmp_path / "big.bin", b"x" * 30_000)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old_handler)
    assert str(e.value) == f"{tmp_path / 'checkpoint.pt'}: cannot write (File too large)"
    assert "\n" not in str(e.value) and isinstance(e.value, OSError)
    assert not list(tmp_path.glob("*.tmp")) and not (tmp_path / "checkpoint.pt").exists()


def test_read_only_and_missing_storage_name_the_path(tmp_path, monkeypatch):
    # (the tests may run as root, who can write anywhere: read-only storage is simulated at the rename)
    def denied(src, dst):
        raise PermissionError(13, "Permission denied")

    with monkeypatch.context() as m:
        m.setattr(os, "replace", denied)
        with pytest.raises(StorageError, match=r"x\.json: cannot write \(Permission denied\)"):
            atomic_write(tmp_path / "x.json", b"{}")
    assert not list(tmp_path.iterdir())
    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(StorageError, match="file/sub/y: cannot write"):
        atomic_write(tmp_path / "file" / "sub" / "y", b"")

    from solvers.drl.checkpoint import RunDir

    with pytest.raises(StorageError, match="cannot create the run directory") as e:
        RunDir(tmp_path / "file" / "run", None)
    import pickle

    assert str(pickle.loads(pickle.dumps(e.value))) == str(e.value)  # it crosses a process pool intact


def test_fault_point_is_off_without_the_variable(monkeypatch):
    monkeypatch.delenv(KILL_ENV, raising=False)
    monkeypatch.setattr(atomic, "_hits", {})
    atomic.fault_point("train.before_checkpoint")
    monkeypatch.setenv(KILL_ENV, "train.before_checkpoint:3")
    atomic.fault_point("train.before_checkpoint")  # hit 1 of 3
    atomic.fault_point("train.after_checkpoint")  # another point
