"""In-batch candidates across processes (multi-process `accelerate launch` training).

Under data parallelism each process holds B of the world * B samples of a step. A contrastive loss whose
negatives are "the other chunks of the batch" would see only its own B; `gather_negatives` gives every process
all world * B, the usual pattern of multi-GPU contrastive learning (SimCLR, CLIP): the other processes' rows are
detached copies and only the local slice carries gradients, so each process back-propagates its own samples and
DDP's gradient average combines them.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch import Tensor


def gather_negatives(x: Tensor, local_first: bool = False) -> tuple[Tensor, int]:
    """(B, ...) local tensor -> (sum of every process's B, ...) and the row offset of the local slice in it.

    Rows are in rank order (offset = the sizes of the lower ranks), or with `local_first` the local rows come
    first (offset 0) and the others follow in rank order, so a loss whose positive for row i is candidate i
    needs no re-indexing. The local slice is `x` itself (gradients flow); the other rows carry none. Processes
    may hold different B (a short last batch). The identity (x, 0) when torch.distributed is not initialised
    or has one process. Every process must call it at the same point of its step (it is a collective).
    """
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return x, 0
    world, rank = dist.get_world_size(), dist.get_rank()
    size = torch.tensor([x.shape[0]], device=x.device)
    sizes = [torch.zeros_like(size) for _ in range(world)]
    dist.all_gather(sizes, size)
    sizes = [int(s.item()) for s in sizes]
    # all_gather needs one shape on every process: pad to the largest B, cut the padding off afterwards.
    padded = x.detach().new_zeros((max(sizes), *x.shape[1:]))
    padded[: x.shape[0]] = x.detach()
    parts = [torch.empty_like(padded) for _ in range(world)]
    dist.all_gather(parts, padded)
    parts = [part[:n] for part, n in zip(parts, sizes, strict=True)]
    parts[rank] = x
    if local_first:
        return torch.cat([x, *parts[:rank], *parts[rank + 1 :]]), 0
    return torch.cat(parts), sum(sizes[:rank])
