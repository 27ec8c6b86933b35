"""Validation at the boundary: a training job (`make_spec` / `TrainSpec`) and the scenario refuse
values without physical or practical sense with one `ConfigError` naming the field, before anything runs."""

from __future__ import annotations

import math

import pytest
import torch

from moisac import ConfigError, Scenario
from solvers.drl.spec import MAX_SEED, check_device, make_spec

SC = {"horizon.slots": 3}


@pytest.mark.parametrize("kw,field", [
    ({"episodes": 0}, "episodes"),
    ({"episodes": -2}, "episodes"),
    ({"episodes": 2.5}, "episodes"),
    ({"seeds": []}, "seeds"),
    ({"seeds": [-5]}, "seeds[0]"),
    ({"seeds": [0, 1.5]}, "seeds[1]"),
    ({"seeds": [MAX_SEED + 1]}, "seeds[0]"),
    ({"eval_episodes": 0}, "eval_episodes"),
    ({"eval_every": -1}, "eval_every"),
    ({"eval_every": 1.5}, "eval_every"),
    ({"checkpoint_every": 0}, "checkpoint_every"),
    ({"device": "tpu"}, "device"),
    ({"device": "cuda:x"}, "device"),
    ({"device": 0}, "device"),
    ({"dtype": "float16"}, "dtype"),
    ({"knowledge": "psychic"}, "knowledge"),
    ({"conditioning": "weights"}, "conditioning"),
])
def test_bad_training_jobs_are_refused_naming_the_field(kw, field):
    args = {"method": "ddpg", "episodes": 2, "seeds": [0], "scenario_overrides": SC, **kw}
    with pytest.raises(ConfigError) as e:
        make_spec(args.pop("method"), args.pop("episodes"), args.pop("seeds"), **args)
    assert e.value.field == field and "\n" not in str(e.value)


def test_good_jobs_pass_and_integral_numbers_are_taken():
    spec = make_spec("ddpg", 2.0, [0, 3], scenario_overrides=SC, eval_every=0, eval_episodes=1, checkpoint_every=1)
    assert spec.episodes == 2 and spec.seeds == (0, 3) and isinstance(spec.episodes, int)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_without_a_gpu_is_refused():
    for dev in ("cuda", "cuda:0"):
        with pytest.raises(ConfigError, match="no CUDA device"):
            check_device(dev, "--device")
    assert check_device("cpu") == "cpu"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_devices_beyond_the_count_are_refused():  # pragma: no cover - GPU machines
    n = torch.cuda.device_count()
    assert check_device("cuda") == "cuda" and check_device(f"cuda:{n - 1}") == f"cuda:{n - 1}"
    with pytest.raises(ConfigError, match="CUDA device"):
        check_device(f"cuda:{n}")


@pytest.mark.parametrize("field,value", [
    ("bs.power_dbm", 1e308), ("bs.power_dbm", 400), ("bs.power_dbm", -100), ("bs.power_dbm", math.nan),
    ("bs.power_dbm", math.inf),
    ("horizon.slots", 10 ** 12), ("horizon.slots", 0), ("horizon.slots", 1e12),
    ("horizon.slot_duration", 0), ("horizon.slot_duration", math.inf),
    ("bs.antennas", 0), ("bs.antennas", 10 ** 6), ("irs.lx", 0), ("irs.ly", 10 ** 4),
    ("bs.position", [math.nan, 0, 10]), ("bs.position", [0, 0, -1]),
    ("uav.start", [400, 0]), ("uav.start", [math.inf, 0]), ("uav.altitude", 0), ("uav.altitude", -5),
    ("uav.altitude", math.inf), ("uav.v_max", 0), ("uav.v_max", math.inf), ("uav.v_max", 1e9), ("users.walk_speed", -1),
    ("users.walk_speed", 1e9),
    ("users.positions", [[500, 0, 0]]), ("users.positions", [[math.nan, 0, 0]]), ("users.positions", []),
    ("geometry.target", [0, 400, 0]), ("geometry.x_max", 0), ("geometry.x_max", math.inf),
    ("channel.noise_dbm", math.nan), ("channel.noise_dbm", 1e308), ("channel.L0", 0),
    ("reward.penalty", -1), ("reward.eta", [1, math.nan, 1]), ("reward.zeta", [0, 0, 0]),
])
def test_bad_scenario_fields_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError) as e:
        Scenario().with_overrides({field: value})
    assert e.value.field.startswith(field) and "\n" not in str(e.value)


def test_physical_ranges_keep_the_paper_and_the_studies():
    for over in ({"bs.power_dbm": p} for p in (-30, 20, 40, 60)):
        Scenario().with_overrides(over)
    Scenario().with_overrides({"horizon.slots": 100_000, "bs.antennas": 8, "uav.altitude": 100, "irs.lx": 16})
    assert Scenario().bs.p_max == 1.0
