"""Temporal and persistent lesion memory, the report network (SPEC §4 Training).

e_k = F_proj([mean of image-token H~; last prompt-token H~]), F_proj = LN, Linear, GELU, dropout;
h_k = GRU(e_k, h_{k-1});  d_k = W_d [e_k; h_k] + b_d;
per class j: s~_j = tanh(W_s,j [e; h] + b), w_j = W_w,j [e; h; s_{k-1,j}; p_{k-1,j}] + b,
gamma_j = sigmoid(d_j) sigmoid(w_j), s_j = (1 - gamma_j) s_{k-1,j} + gamma_j s~_j, p_j = max(p_{k-1,j}, gamma_j);
report: [h_K; vec(S_K); p_K] -> Linear, GELU (512) -> polyp/ulcer head (2) and stenosis head (1).

Ablations (``train.ablation``): without temporal memory there is no GRU and h_k stays zero,
so the lesion head, the slot updates and the report see zeros in its place (the prompt's
history frames are the observation H_k, not this memory, and stay); without persistent
memory there are no candidate or write layers, S and p stay zero and the report reads h_K.
The tensors keep their shapes (the report input is 2051 wide either way).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from schemas.vocab import LesionClass

LESIONS: tuple[LesionClass, ...] = tuple(LesionClass)  # polyp, ulcer, stenosis: the order of every (., 3) tensor


@dataclass(frozen=True)
class MemoryState:
    """M_k = (h_k, {s_k,j}, p_k): (B, m), (B, 3, m), (B, 3); all zero at the start of an episode."""

    h: Tensor
    slots: Tensor
    presence: Tensor

    @classmethod
    def zeros(cls, batch: int, dim: int, device: torch.device | None = None) -> MemoryState:
        return cls(
            torch.zeros(batch, dim, device=device),
            torch.zeros(batch, len(LESIONS), dim, device=device),
            torch.zeros(batch, len(LESIONS), device=device),
        )

    @classmethod
    def cat(cls, states: list[MemoryState]) -> MemoryState:
        """The states' rows as one batch, in order."""
        return cls(*(torch.cat([getattr(s, f) for s in states]) for f in ("h", "slots", "presence")))

    def row(self, index: int) -> MemoryState:
        """Row ``index`` as a batch of one."""
        rows = slice(index, index + 1)
        return MemoryState(self.h[rows], self.slots[rows], self.presence[rows])

    def take(self, rows: Tensor) -> MemoryState:
        """The ``rows`` (a long index) as a batch, in that order."""
        return MemoryState(self.h[rows], self.slots[rows], self.presence[rows])

    def put(self, rows: Tensor, other: MemoryState) -> MemoryState:
        """A copy with ``rows`` replaced by ``other``'s rows, in order (out of place: gradients flow to both)."""
        return MemoryState(
            *(getattr(self, f).index_copy(0, rows, getattr(other, f)) for f in ("h", "slots", "presence"))
        )

    def detach(self) -> MemoryState:
        """The same values cut from the graph (a chunk boundary)."""
        return MemoryState(self.h.detach(), self.slots.detach(), self.presence.detach())

    def report_input(self) -> Tensor:
        """r = [h; vec(S); p]: (B, m + 3m + 3), 2051 for m = 512."""
        return torch.cat([self.h, self.slots.flatten(1), self.presence], dim=-1)


@dataclass(frozen=True)
class MemoryStep:
    lesion_logits: Tensor  # d_k (B, 3)
    write_logits: Tensor | None  # w_k (B, 3); None without persistent memory
    gamma: Tensor | None  # (B, 3); None without persistent memory
    state: MemoryState


class LesionMemory(nn.Module):
    """F_proj, the lesion head and, when switched on, the GRU (``temporal``) and the slots (``persistent``)."""

    def __init__(self, hidden: int, dim: int, dropout: float, temporal: bool = True, persistent: bool = True) -> None:
        super().__init__()
        self.project = nn.Sequential(
            nn.LayerNorm(2 * hidden), nn.Linear(2 * hidden, dim), nn.GELU(), nn.Dropout(dropout)
        )
        self.gru = nn.GRUCell(dim, dim) if temporal else None
        self.lesion = nn.Linear(2 * dim, len(LESIONS))
        self.candidate = nn.ModuleList(nn.Linear(2 * dim, dim) for _ in LESIONS) if persistent else None
        self.write = nn.ModuleList(nn.Linear(3 * dim + 1, 1) for _ in LESIONS) if persistent else None

    def feature(self, image_tokens: Tensor, last_token: Tensor) -> Tensor:
        """e_k (B, m) from the mean image-token H~ (B, d) and the last prompt-token H~ (B, d)."""
        return self.project(torch.cat([image_tokens, last_token], dim=-1))

    def step(self, e: Tensor, state: MemoryState) -> MemoryStep:
        """One decision's update of (h, S, p) from e_k (B, m); an ablated part keeps its zeros."""
        h = self.gru(e, state.h) if self.gru is not None else torch.zeros_like(state.h)
        eh = torch.cat([e, h], dim=-1)
        d = self.lesion(eh)
        if self.candidate is None or self.write is None:
            return MemoryStep(d, None, None, MemoryState(h, state.slots, state.presence))
        candidate = torch.stack([torch.tanh(layer(eh)) for layer in self.candidate], dim=1)
        w = torch.cat(
            [
                layer(torch.cat([eh, state.slots[:, j], state.presence[:, j, None]], dim=-1))
                for j, layer in enumerate(self.write)
            ],
            dim=-1,
        )
        gamma = torch.sigmoid(d) * torch.sigmoid(w)
        slots = (1 - gamma)[..., None] * state.slots + gamma[..., None] * candidate
        presence = torch.maximum(state.presence, gamma)
        return MemoryStep(d, w, gamma, MemoryState(h, slots, presence))


class ReportNet(nn.Module):
    """r_K (2051) -> shared 512-d feature -> polyp/ulcer presence and stenosis presence logits."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(dim + len(LESIONS) * dim + len(LESIONS), hidden), nn.GELU())
        self.polyp_ulcer = nn.Linear(hidden, 2)
        self.stenosis = nn.Linear(hidden, 1)

    def forward(self, state: MemoryState) -> Tensor:
        """(B, 3) logits, in LESIONS order."""
        feature = self.trunk(state.report_input())
        return torch.cat([self.polyp_ulcer(feature), self.stenosis(feature)], dim=-1)
