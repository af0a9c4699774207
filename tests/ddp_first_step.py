"""The first step's gradient of a tiny model, written by rank 0 (run directly or under torchrun):
`python tests/ddp_first_step.py SYNTH_DIR BATCH OUT.pt`. tests/test_dsec_train.py compares 2
gloo processes of batch B with one process of batch 2B."""

import sys

import torch

from evaedge.models import get_preset
from evaedge.models.data import index_windows
from evaedge.models.device import init_distributed
from evaedge.models.train import Trainer, TrainOptions


def main(data: str, batch: int, out: str) -> None:
    torch.set_num_threads(1)
    rank, _ = init_distributed(torch.device("cpu"))
    config = get_preset("tiny")
    index = index_windows([data], bins=config.bins, tau_us=config.tau_us, dense=True)
    opts = TrainOptions(steps=1, out=out + ".ckpt", batch=batch, crop=(32, 64), all_bins_loss=True)
    trainer = Trainer(config, index, opts, log=lambda s: None)
    trainer.net.train()
    trainer.loss(trainer.batch_at(0)).backward()  # DDP averages the ranks' gradients here
    if rank == 0:
        torch.save({n: p.grad for n, p in trainer.model.named_parameters()}, out)
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3])
