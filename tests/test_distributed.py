"""`gather_negatives` and the critic's cross-process negatives, in 2 CPU processes (gloo)."""

import os
import socket

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from lerobot_contrastive.policy.distributed import gather_negatives
from tests.policy_helpers import make_batch, make_policy

SIZES = (3, 2)  # unequal on purpose: a short last batch on one process


def local_rows(rank: int) -> torch.Tensor:
    """Process `rank`'s (B, 2, 2) rows: the global row index in every entry."""
    start = sum(SIZES[:rank])
    return torch.arange(start, start + SIZES[rank], dtype=torch.float).view(-1, 1, 1).expand(-1, 2, 2).clone()


def _worker(rank: int, world: int, port: int) -> None:
    # The critic of one process with B = 8, before torch.distributed is initialised ...
    policy = make_policy(mode="binary", contrastive={"contrast": "critic"})
    batch = make_batch(8)
    obs, quality = policy.model.observation(batch), policy.model.quality(batch)
    full_loss, full_accuracy = policy.model.critic_loss(obs, batch["action"], quality)

    os.environ |= {"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        x = local_rows(rank).requires_grad_()
        gathered, offset = gather_negatives(x)
        assert offset == sum(SIZES[:rank])
        assert torch.equal(gathered.detach(), torch.cat([local_rows(r) for r in range(world)]))
        weights = torch.arange(gathered.numel(), dtype=torch.float).view_as(gathered)
        (gathered * weights).sum().backward()
        assert torch.equal(x.grad, weights[offset : offset + SIZES[rank]])  # only the local slice back-propagates

        first, zero = gather_negatives(local_rows(rank), local_first=True)
        others = [local_rows(r) for r in range(world) if r != rank]
        assert zero == 0 and torch.equal(first, torch.cat([local_rows(rank), *others]))

        # ... is the critic of 2 processes with B = 4 each: every sample is contrasted with the same 8 chunks.
        mine = slice(4 * rank, 4 * rank + 4)
        loss, accuracy = policy.model.critic_loss(obs[mine], batch["action"][mine], quality[mine])
        torch.testing.assert_close(loss, full_loss[mine])
        assert torch.equal(accuracy, full_accuracy[mine])
    finally:
        dist.destroy_process_group()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_gather_negatives_is_the_identity_without_torch_distributed():
    x = torch.randn(4, 3, requires_grad=True)
    gathered, offset = gather_negatives(x)
    assert gathered is x and offset == 0


def test_two_gloo_processes_gather_every_row_and_keep_local_gradients():
    mp.spawn(_worker, args=(2, free_port()), nprocs=2, join=True)
