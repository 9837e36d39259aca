"""The build's jobs on Dask (docs/deploy-dask.md): scheduler addresses, bad ones refused
before anything is written, and SMF jobs on a LocalCluster — one of whose workers is killed
mid-job — giving exactly the sequential loop's MLPs."""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from nerfhub.cli import main
from nerfhub.errors import InputError
from nerfhub.offline.runtime import distributed
from nerfhub.offline.runtime.distributed import Jobs, check_address
from nerfhub.offline.scene.mlp import weights_as_dict
from nerfhub.offline.train.smf import SMFConfig, finetune_smf, smf_job, smf_jobs
from tests.offline.render.test_pixels import toy_scene


@pytest.mark.parametrize(
    ("given", "want"),
    [
        ("tcp://10.0.0.5:8786", "tcp://10.0.0.5:8786"),
        ("127.0.0.1:8786", "tcp://127.0.0.1:8786"),
        ("tls://sched.example:8786", "tls://sched.example:8786"),
        ("[::1]:8786", "tcp://[::1]:8786"),
    ],
)
def test_scheduler_addresses_are_normalized(given: str, want: str) -> None:
    assert check_address(given) == want


@pytest.mark.parametrize(
    "bad", ["", "sched", "http://sched:8786", "tcp://:8786", "sched:0", "sched:70000", "a b:1"]
)
def test_malformed_scheduler_addresses_are_input_errors(bad: str) -> None:
    with pytest.raises(InputError, match="not a Dask scheduler address"):
        check_address(bad)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("command", ["build", "profile"])
@pytest.mark.parametrize("kind", ["malformed", "unreachable"])
def test_a_bad_scheduler_exits_2_naming_it_and_writes_nothing(
    command: str,
    kind: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(distributed, "CONNECT_TIMEOUT_S", 1.0)
    addr = "no-port-here" if kind == "malformed" else f"tcp://127.0.0.1:{_closed_port()}"
    store = tmp_path / "store"
    args = [command, *([str(tmp_path / "data")] if command == "build" else [])]
    assert main([*args, "--store", str(store), "--name", "s", "--scheduler", addr]) == 2
    err = capsys.readouterr().err
    assert addr in err
    assert ("not a Dask scheduler address" if kind == "malformed" else "cannot reach") in err
    assert not store.exists()


# -- SMF jobs on a LocalCluster, one worker killed mid-job ----------------------------------
#: two long-enough jobs (1 bit, widths 8 and 16) that checkpoint every 100 steps
SMF = SMFConfig(max_bits=1, steps=1500, lr=3e-3, batch=256, checkpoint_every=100, log_every=100)


@pytest.mark.slow
def test_smf_jobs_survive_a_killed_worker_with_the_sequential_result(tmp_path: Path) -> None:
    scene = toy_scene()
    pixels, feats, alpha = scene.pixels(), scene.atlas.as_float().reshape(-1, 8), scene.alpha_flat
    widths = (8, 16)
    straight = finetune_smf(pixels, feats, scene.mlp, widths, alpha, SMF)
    inputs = {"pixels": pixels, "features": feats, "master": scene.mlp, "widths": widths}
    with Jobs.open(None, 2) as jobs:
        pids = jobs.client.run(os.getpid)
        shared = jobs.share({**inputs, "alpha": alpha})
        futures = {
            jobs.submit(smf_job, shared, w, d, SMF, str(tmp_path), key=f"smf-{w}-{d}"): (w, d)
            for w, d in smf_jobs(widths, SMF)
        }
        # the first job to checkpoint is mid-way: kill the worker that runs it
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob("smf-*.ckpt.npz")):
            assert time.monotonic() < deadline, "no SMF job checkpointed"
            time.sleep(0.05)
        ckpt = next(iter(tmp_path.glob("smf-*.ckpt.npz")))
        m = re.match(r"smf-w(\d+)_d(\d+)", ckpt.name)
        assert m is not None
        (victim,) = [
            addr
            for addr, keys in jobs.client.processing().items()
            if any(str(k).startswith(f"smf-{m[1]}-{m[2]}-") for k in keys)
        ]
        os.kill(pids[victim], signal.SIGKILL)
        got = dict(jobs.gather(futures))
        assert pids[victim] not in jobs.client.run(os.getpid).values()  # it really died
    assert set(got) == set(straight)
    for key, mlp in straight.items():
        for name, value in weights_as_dict(mlp).items():
            np.testing.assert_array_equal(got[key][name], value, err_msg=f"{key} {name}")


def test_smf_only_runs_the_named_jobs() -> None:
    scene = toy_scene()
    pixels, feats, alpha = scene.pixels(), scene.atlas.as_float().reshape(-1, 8), scene.alpha_flat
    cfg = dataclasses.replace(SMF, steps=20, max_bits=2)
    full = finetune_smf(pixels, feats, scene.mlp, (8, 16), alpha, cfg)
    one = finetune_smf(pixels, feats, scene.mlp, (8, 16), alpha, cfg, only=[(16, 2)])
    assert list(one) == [(16, 2)]
    for name, value in weights_as_dict(full[(16, 2)]).items():
        np.testing.assert_array_equal(getattr(one[(16, 2)], name), value)
    with pytest.raises(InputError, match="not among"):
        finetune_smf(pixels, feats, scene.mlp, (8, 16), alpha, cfg, only=[(32, 1)])


def test_profiling_uses_processes_only_where_cores_are_left_over(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from nerfhub.offline.profile import parallel as profile

    assert profile.auto_workers(4, cpus=1) == 1
    assert profile.auto_workers(4, cpus=2) == 1  # the threads already fill both cores
    assert profile.auto_workers(4, cpus=3) == 3
    assert profile.auto_workers(4, cpus=16) == 4  # one per width at most
    monkeypatch.setattr(profile.multiprocessing, "cpu_count", lambda: 8)
    assert profile.auto_workers(2) == 2
