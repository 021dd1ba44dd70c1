"""Data-parallel training under ``torchrun`` (torch DDP): the hooks :func:`nerfpose.regress.train.train` calls.

``torchrun --nproc-per-node N -m nerfpose.app.cli train ...`` starts N processes with ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT`` set; :func:`from_env` joins them into
one process group (``gloo`` on CPU, ``nccl`` on CUDA, each rank on ``cuda:LOCAL_RANK``). Without
those variables (or with ``WORLD_SIZE=1``) every hook is a no-op and training is the one-process code.

What is shared and what is split:

- the network starts equal on every rank (same seed; DDP also broadcasts rank 0's weights) and stays
  equal: DDP averages the gradients in ``backward``, and the learning rate, which follows the progress
  (steps or elapsed time), is computed from rank 0's clock (:meth:`Dist.sync_elapsed`), so every rank
  steps with the same rate and all stop at the same step;
- the batch of ``batch_size`` is split across ranks (:meth:`Dist.shard`: ``B // N``, the first
  ``B % N`` ranks one more), each rank drawing and augmenting its own samples with its own generator
  (seed + rank), so the ranks see different samples;
- only rank 0 writes files (checkpoints, log, loss curve, report); the checkpoint format is the
  one-process format (the plain module's state dict, not DDP's ``module.`` keys).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch

from nerfpose.errors import InputError

log = logging.getLogger(__name__)


@dataclass
class Dist:
    """This process's place in the process group (``world == 1``: not distributed)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that writes files."""
        return self.rank == 0

    def device(self, device: torch.device) -> torch.device:
        """This rank's device: ``cuda:LOCAL_RANK`` when training on CUDA, else ``device``."""
        if self.enabled and device.type == "cuda":
            torch.cuda.set_device(self.local_rank)
            return torch.device("cuda", self.local_rank)
        return device

    def init(self, device: torch.device) -> None:
        """Join the process group (gloo on CPU, nccl on CUDA); no-op when not distributed."""
        import torch.distributed as dist

        if not self.enabled or dist.is_initialized():
            return
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, rank=self.rank, world_size=self.world)
        log.info("rank %d of %d joined the %s process group", self.rank, self.world, backend)

    def wrap(self, net: torch.nn.Module, device: torch.device) -> torch.nn.Module:
        """The module to call for the forward pass (DDP around ``net`` when distributed; ``net``
        itself holds the parameters, for the optimizer and the checkpoints)."""
        if not self.enabled:
            return net
        from torch.nn.parallel import DistributedDataParallel

        ids = [device.index] if device.type == "cuda" else None
        return DistributedDataParallel(net, device_ids=ids)

    def shard(self, batch_size: int) -> int:
        """This rank's share of a global batch of ``batch_size`` samples."""
        if batch_size < self.world:
            raise InputError(f"batch size {batch_size} is smaller than the {self.world} processes", field="--batch-size")
        return batch_size // self.world + int(self.rank < batch_size % self.world)

    def seed(self, seed: int) -> int:
        """The seed of this rank's sampling generators (``seed`` on rank 0)."""
        return seed + 1_000_003 * self.rank

    def sync_elapsed(self, elapsed: float) -> float:
        """Rank 0's elapsed seconds on every rank (the progress, hence the learning rate and the
        stopping step, must agree across ranks)."""
        if not self.enabled:
            return elapsed
        import torch.distributed as dist

        t = torch.tensor([elapsed], dtype=torch.float64, device=self._comm_device())
        dist.broadcast(t, src=0)
        return float(t.item())

    def mean(self, values: dict[str, float]) -> dict[str, float]:
        """The mean over ranks of each value (the logged losses of the whole batch)."""
        if not self.enabled or not values:
            return values
        import torch.distributed as dist

        keys = sorted(values)
        t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=self._comm_device())
        dist.all_reduce(t)
        return {k: float(v) / self.world for k, v in zip(keys, t.tolist())}

    def barrier(self) -> None:
        if self.enabled:
            import torch.distributed as dist

            dist.barrier()

    def close(self) -> None:
        """Leave the process group (after the last collective)."""
        if self.enabled:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()

    def _comm_device(self) -> torch.device:
        import torch.distributed as dist

        return torch.device("cuda", self.local_rank) if dist.get_backend() == "nccl" else torch.device("cpu")


def from_env() -> Dist:
    """The :class:`Dist` of this process from torchrun's variables (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``)."""
    try:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", str(rank)))
    except ValueError as e:
        raise InputError(f"bad torchrun environment: {e}", field="WORLD_SIZE/RANK/LOCAL_RANK") from None
    if world < 1 or not 0 <= rank < world:
        raise InputError(f"bad torchrun environment: RANK={rank}, WORLD_SIZE={world}", field="RANK")
    return Dist(rank=rank, world=world, local_rank=local)
