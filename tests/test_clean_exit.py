"""The orderly end of multi-process training (`clean_exit`): two gloo CPU processes with a DDP model."""

import os
import socket
import time

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from lerobot_contrastive import clean_exit


def free_port() -> int:  # not tests.test_distributed's: the spawned ranks re-import this module, so it stays light
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _train_then_end(rank: int, world: int, port: int, arrive: bool, result) -> None:
    os.environ |= {"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), clean_exit.ENV_TIMEOUT: "5"}
    dist.init_process_group("gloo", rank=rank, world_size=world)
    model = torch.nn.parallel.DistributedDataParallel(torch.nn.Linear(3, 1), find_unused_parameters=True)
    model(torch.randn(4, 3)).sum().backward()  # a step, so the Reducer has run its allreduce
    if not arrive:  # a rank that never reaches the end of training: it waits past its peer's timeout, then leaves
        time.sleep(8)
        result.put((rank, "absent"))
        return
    start = time.monotonic()
    try:
        clean_exit.release_process_groups([model])
    except RuntimeError as err:
        result.put((rank, str(err)))
        return
    result.put((rank, (dist.is_initialized(), hasattr(model, "reducer"), hasattr(model, "logger"),
                       time.monotonic() - start)))  # fmt: skip


def _run(arrive: tuple[bool, bool]) -> dict:
    ctx = mp.get_context("spawn")
    result = ctx.Queue()
    port = free_port()
    procs = [ctx.Process(target=_train_then_end, args=(r, 2, port, arrive[r], result)) for r in range(2)]
    for p in procs:
        p.start()
    out = dict(result.get(timeout=120) for _ in procs)
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0, f"a rank exited with {p.exitcode}"
    return out


def test_both_ranks_release_every_process_group_and_their_ddp_hold_on_it():
    out = _run((True, True))
    for rank in (0, 1):
        initialised, has_reducer, has_logger, seconds = out[rank]
        assert not initialised and not has_reducer and not has_logger
        assert seconds < 5


def test_a_rank_that_never_arrives_is_an_error_naming_the_timeout_not_a_hang():
    out = _run((True, False))
    assert out[1] == "absent"
    assert "not every training process reached the end of training within 5 s" in out[0]
    assert clean_exit.ENV_TIMEOUT in out[0]


def test_install_replaces_accelerates_end_training_once_and_can_be_switched_off(monkeypatch):
    from accelerate import Accelerator

    monkeypatch.setattr(Accelerator, "end_training", Accelerator.end_training)  # restored after the test
    clean_exit.install()
    installed = Accelerator.end_training
    assert getattr(installed, "_clean_exit", False)
    clean_exit.install()
    assert Accelerator.end_training is installed  # idempotent: not wrapped twice

    def stock(self):
        return "stock"

    monkeypatch.setattr(Accelerator, "end_training", stock)
    monkeypatch.setenv(clean_exit.ENV_SWITCH, "0")
    clean_exit.install()
    assert Accelerator.end_training is stock


@pytest.mark.parametrize("world", [None, 1])
def test_release_is_a_no_op_without_torch_distributed_or_with_one_process(world, tmp_path):
    if world is None:
        clean_exit.release_process_groups([])  # nothing initialised: nothing to do, no error
        return
    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'store'}", rank=0, world_size=1)
    clean_exit.release_process_groups([torch.nn.Linear(1, 1)])
    assert not dist.is_initialized()
