"""An orderly end of multi-process training: every process group is torn down while all ranks are still in step.

LeRobot's `train()` ends with `accelerator.wait_for_everyone()` and `accelerator.end_training()`, which calls
`torch.distributed.destroy_process_group()`. That call only unregisters the default group: the gloo backend itself
(its worker threads and TCP pairs) lives on, referenced by the DistributedDataParallel wrapper's C++ `Reducer` and
`Logger`, until `train()` returns and its locals are freed in whatever order the interpreter picks, each rank on
its own, with no peer in step any more. A rank can then block in that native teardown for ever (its Python stack
shows only the frame that called `train()`, see docs/upstream.md).

`install()` wraps `Accelerator.end_training` so that, with more than one process: all ranks meet at a barrier,
the prepared DDP models drop their `Reducer` and `Logger` (the last owners of the process group besides
torch's registry), the group is destroyed, and a garbage collection runs the backend's destructor there and then,
in a known Python frame and while the peers do the same. The gloo barrier carries a timeout
(`LEROBOT_CONTRASTIVE_EXIT_TIMEOUT_S`, default 120 s): a peer that never arrives is an error that says so, not a
hang. `LEROBOT_CONTRASTIVE_CLEAN_EXIT=0` keeps accelerate's own `end_training`.
"""

from __future__ import annotations

import datetime
import gc
import logging
import os

ENV_SWITCH = "LEROBOT_CONTRASTIVE_CLEAN_EXIT"
ENV_TIMEOUT = "LEROBOT_CONTRASTIVE_EXIT_TIMEOUT_S"
DEFAULT_TIMEOUT_S = 120.0


def release_process_groups(models) -> None:
    """Barrier, drop the DDP wrappers' hold on the group, destroy every process group, collect (a no-op without
    torch.distributed or with one process). `models`: the prepared models (`accelerator._models`)."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()):
        return
    if dist.get_world_size() > 1:
        timeout = float(os.environ.get(ENV_TIMEOUT, DEFAULT_TIMEOUT_S))
        try:
            if dist.get_backend() == "gloo":
                dist.monitored_barrier(timeout=datetime.timedelta(seconds=timeout))
            else:
                dist.barrier()
        except RuntimeError as err:
            raise RuntimeError(
                f"rank {dist.get_rank()}: not every training process reached the end of training within {timeout:.0f} s "
                f"({ENV_TIMEOUT}); the other ranks' logs say where they stopped: {err}"
            ) from err
    for model in models:
        # DistributedDataParallel keeps the group alive through its C++ Reducer and Logger.
        for name in ("logger", "reducer"):
            if hasattr(model, name):
                delattr(model, name)
    dist.destroy_process_group()
    gc.collect()


def install() -> None:
    """Makes `accelerate.Accelerator.end_training` end distributed training as above (idempotent)."""
    if os.environ.get(ENV_SWITCH, "1") == "0":
        return
    from accelerate import Accelerator

    original = Accelerator.end_training
    if getattr(original, "_clean_exit", False):
        return

    def end_training(self) -> None:
        if self.state.fork_launched:  # a notebook launcher's forked processes: accelerate leaves the group alone
            return original(self)
        for tracker in self.trackers:
            tracker.finish()
        release_process_groups(self._models)
        logging.debug("process groups released")
        return None

    end_training._clean_exit = True
    end_training.__doc__ = original.__doc__
    Accelerator.end_training = end_training
