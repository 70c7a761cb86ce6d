"""The pretraining stage of f_psi (``endocausal pretrain-pointmap``).

Objective (self-supervised, over the training split's packed clips): masked point-map
reconstruction. For each 4 x 16 x 112 x 112 clip, ``mask_ratio`` of the 16 views are
zeroed (all four channels) before the encoder; a linear decoder maps z_g to the XYZ of
every view on a ``target_size``-square grid, and the loss is the L1 error on the hidden
views only, at cells with valid points, against the validity-weighted mean of XYZ over
each cell (M weights the pooling). Recovering hidden views from the visible ones and one
256-d vector makes z_g summarise the clip's 3D shape. The decoder is discarded; the
encoder is frozen for StenoVLA-3D training.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from dvclive import Live
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

from pipeline.rules.point_map_pack import VIEWS
from training.config import TrainParams
from training.dataset import EndoCausalDataset
from training.device import resolve_device, seed_everything
from training.errors import TrainingError
from training.pointmap_encoder import PointMapEncoder, save_encoder


class MaskedViewDecoder(nn.Module):
    """The pretraining head: z_g -> XYZ of every view on a ``size``-square grid."""

    def __init__(self, embed_dim: int, size: int) -> None:
        super().__init__()
        self.size = size
        self.linear = nn.Linear(embed_dim, 3 * VIEWS * size * size)

    def forward(self, z: Tensor) -> Tensor:
        return self.linear(z).view(-1, 3, VIEWS, self.size, self.size)


def hidden_views(batch: int, ratio: float, generator: torch.Generator) -> Tensor:
    """(batch, 16) bool: exactly round(ratio * 16) hidden views per clip, at least one of each kind."""
    count = min(max(round(ratio * VIEWS), 1), VIEWS - 1)
    ranks = torch.rand(batch, VIEWS, generator=generator).argsort(dim=1).argsort(dim=1)
    return ranks < count


def masked_reconstruction_loss(
    encoder: PointMapEncoder, decoder: MaskedViewDecoder, clip: Tensor, hidden: Tensor
) -> Tensor:
    """L1 on the hidden views' valid cells between the decoded XYZ and the M-weighted cell means."""
    visible = clip * (~hidden)[:, None, :, None, None].to(clip.dtype)
    predicted = decoder(encoder(visible))
    grid = (VIEWS, decoder.size, decoder.size)
    validity = F.adaptive_avg_pool3d(clip[:, 3:4], grid)
    target = F.adaptive_avg_pool3d(clip[:, :3] * clip[:, 3:4], grid) / validity.clamp_min(1e-6)
    cells = ((validity > 0) & hidden[:, None, :, None, None]).expand_as(target)
    return (predicted - target).abs()[cells].mean() if cells.any() else predicted.sum() * 0


class _Clips(Dataset[Tensor]):
    def __init__(self, dataset: EndoCausalDataset) -> None:
        self.dataset = dataset
        self.decisions = [d for d in dataset.decisions if d.geometry_available]

    def __len__(self) -> int:
        return len(self.decisions)

    def __getitem__(self, index: int) -> Tensor:
        return torch.from_numpy(self.dataset.clip(self.decisions[index]))


def pretrain_pointmap(data: Path, out: Path, metrics: Path, params: TrainParams) -> dict[str, float]:
    """Pretrain f_psi on the training split's geometry clips; save it to ``out``; log to ``metrics`` (dvclive)."""
    seed_everything(params.seed)
    device = resolve_device(params.device)
    p = params.pointmap.pretrain
    clips = _Clips(EndoCausalDataset(data, "train", history=0))
    if not len(clips):
        raise TrainingError(f"{data}: the training split has no decision with geometry to pretrain f_psi on")
    encoder = PointMapEncoder(params.pointmap).to(device)
    decoder = MaskedViewDecoder(params.pointmap.embed_dim, p.target_size).to(device)
    optimiser = torch.optim.AdamW([*encoder.parameters(), *decoder.parameters()], lr=p.lr, weight_decay=p.weight_decay)
    generator = torch.Generator().manual_seed(params.seed)
    loader = DataLoader(
        clips, batch_size=p.batch_size, shuffle=True, generator=generator, num_workers=params.loader_workers
    )
    with Live(str(metrics), save_dvc_exp=False, dvcyaml=None) as live:
        for epoch in range(p.epochs):
            total, batches = 0.0, 0
            for clip in loader:
                hidden = hidden_views(len(clip), p.mask_ratio, generator)
                loss = masked_reconstruction_loss(encoder, decoder, clip.to(device), hidden.to(device))
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                live.log_metric("pretrain/reconstruction_l1", loss.item())
                live.next_step()
                total, batches = total + loss.item(), batches + 1
            live.summary["epoch_mean"] = {"reconstruction_l1": total / batches, "epoch": epoch + 1}
    save_encoder(encoder.cpu(), params.pointmap, out, total / batches)
    return {"clips": float(len(clips)), "reconstruction_l1": total / batches}
