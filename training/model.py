"""StenoVLA-3D: Qwen3-VL with LoRA (its own weights frozen or trained, by the recipe), f_psi, fusion, memory, heads.

One ``decision_pass`` runs the backbone over a batch of decisions (the prompts, with their
targets while training) and returns what the memory and the losses need: the geometry
residual v_g (g * q), the memory features e_k and, with targets, each row's token-weighted
LM loss on the conditioned tokens H~. Memory steps run per decision afterwards (they
never feed back into the text). ``generate`` decodes greedily with the same residual
added to the final-layer tokens before the LM head.

``spec.ablation`` removes components (the paper's ablation table): without geometry fusion
there are no phi, gate or shape head and the residual is zero; without temporal or
persistent memory ``LesionMemory`` has no GRU or slots (training/memory.py). Absent modules
have no parameters, so they are neither trained nor saved.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from peft import LoraConfig, PeftModel, get_peft_model
from torch import Tensor, nn
from transformers import AutoProcessor, LogitsProcessorList, ProcessorMixin, Qwen3VLForConditionalGeneration

from schemas.vocab import OPENING_SHAPE_CLASSES
from training.config import DecodeParams
from training.constrained import SixFieldConstraint, tokenizer_data
from training.device import DTYPES
from training.fusion import GeometryFusion
from training.memory import LesionMemory, ReportNet
from training.pointmap_encoder import PointMapEncoder, freeze
from training.prompting import IGNORE, Encoded
from training.spec import ModelSpec

LORA_TARGETS = r".*language_model.*\.(q_proj|k_proj|v_proj|o_proj)"


@dataclass(frozen=True)
class PassOutput:
    residual: Tensor  # v_g (g * q), (B, d), float32
    features: Tensor  # e_k, (B, m)
    lm_loss: Tensor | None  # (B,) token-weighted mean cross-entropy of each row's target


class StenoVLA3D(nn.Module):
    def __init__(
        self, backbone: PeftModel, processor: ProcessorMixin, encoder: PointMapEncoder, spec: ModelSpec
    ) -> None:
        super().__init__()
        self.backbone = backbone
        self.processor = processor
        self.encoder = freeze(encoder)
        self.spec = spec
        hidden = self.causal_lm.config.text_config.hidden_size
        ablation = spec.ablation
        geometry = ablation.geometry_fusion
        self.fusion = GeometryFusion(spec.pointmap.embed_dim, hidden) if geometry else None
        self.memory = LesionMemory(
            hidden, spec.heads.memory_dim, spec.heads.dropout, ablation.temporal_memory, ablation.persistent_memory
        )
        self.report = ReportNet(spec.heads.memory_dim, spec.heads.report_hidden)
        self.shape = nn.Linear(spec.pointmap.embed_dim, len(OPENING_SHAPE_CLASSES)) if geometry else None
        self._constraint_data = None  # the tokenizer's FormatTokens for constrained decoding, built on first use

    @classmethod
    def wrap(
        cls,
        base: Qwen3VLForConditionalGeneration,
        processor: ProcessorMixin,
        encoder: PointMapEncoder,
        spec: ModelSpec,
        adapter: Path | None = None,
        trainable: bool = True,
    ) -> StenoVLA3D:
        """Add LoRA to ``base`` (new adapters, or those saved in ``adapter``); its own weights stay
        frozen unless ``spec.backbone_trained`` (the scratch recipe) and ``trainable``."""
        base.requires_grad_(False)
        if adapter is not None:
            backbone = PeftModel.from_pretrained(base, adapter, is_trainable=trainable)
        else:
            config = LoraConfig(
                r=spec.lora.rank,
                lora_alpha=spec.lora.alpha,
                lora_dropout=spec.lora.dropout,
                target_modules=LORA_TARGETS,
            )
            backbone = get_peft_model(base, config)
        if spec.backbone_trained and trainable:
            for name, parameter in backbone.named_parameters():
                if "lora_" not in name:
                    parameter.requires_grad_(True)
        return cls(backbone, processor, encoder, spec)

    @classmethod
    def build(
        cls,
        spec: ModelSpec,
        encoder: PointMapEncoder,
        adapter: Path | None = None,
        trainable: bool = True,
        weights: dict[str, Tensor] | None = None,
    ) -> StenoVLA3D:
        """Load the backbone and its processor from ``spec.backbone.checkpoint`` (a local directory),
        with its own ``weights`` replaced by trained ones where given."""
        path = spec.backbone.checkpoint
        base = Qwen3VLForConditionalGeneration.from_pretrained(path, dtype=DTYPES[spec.backbone.dtype])
        if weights is not None:
            base.load_state_dict(weights)
        return cls.wrap(base, AutoProcessor.from_pretrained(path), encoder, spec, adapter, trainable)

    @property
    def merged(self) -> bool:
        """LoRA folded into the backbone's weights (:meth:`merge_lora`): an inference-only model."""
        return not isinstance(self.backbone, PeftModel)

    @property
    def causal_lm(self) -> Qwen3VLForConditionalGeneration:
        return self.backbone if self.merged else self.backbone.base_model.model

    def merge_lora(self) -> StenoVLA3D:
        """Fold the LoRA adapters into the weights they adapt (peft's ``merge_and_unload``) for
        inference: the same outputs up to float rounding without the adapters' extra matmuls
        and wrappers per layer (about 15 % of a decision of the tiny model). A merged model is
        for inference: ``save_checkpoint`` refuses it, as its adapters are gone into the weights."""
        if not self.merged:
            self.backbone = self.backbone.merge_and_unload()
        return self

    def new_modules(self) -> dict[str, nn.Module]:
        """The modules trained at ``lr_other`` (LoRA aside), those the ablation keeps: saved in every checkpoint."""
        modules = {"fusion": self.fusion, "memory": self.memory, "report": self.report, "shape": self.shape}
        return {name: module for name, module in modules.items() if module is not None}

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Everything that gets gradients: the backbone's own weights (the scratch recipe; else
        none), its LoRA adapters and the new modules, each group with its learning rate."""
        named = [(name, p) for name, p in self.backbone.named_parameters() if p.requires_grad]
        return {
            "backbone": [p for name, p in named if "lora_" not in name],
            "lora": [p for name, p in named if "lora_" in name],
            "other": [p for module in self.new_modules().values() for p in module.parameters()],
        }

    def backbone_weights(self) -> dict[str, Tensor]:
        """The backbone's own weights under their ``from_pretrained`` names (LoRA left out)."""
        return {
            name.replace(".base_layer.", "."): value.detach().cpu().clone()
            for name, value in self.causal_lm.state_dict().items()
            if "lora_" not in name
        }

    def train(self, mode: bool = True) -> StenoVLA3D:
        super().train(mode)
        self.encoder.eval()
        return self

    def geometry(self, clips: Tensor, available: Tensor) -> Tensor:
        """z_g (B, embed_dim): f_psi of ``clips`` (one per available row, in order); zeros elsewhere."""
        z = torch.zeros(len(available), self.spec.pointmap.embed_dim, device=available.device)
        if available.any():
            with torch.no_grad():
                z[available] = self.encoder(clips.to(available.device))
        return z

    def decision_pass(
        self, encoded: Encoded, z_g: Tensor, available: Tensor, memory_trains_backbone: bool = True
    ) -> PassOutput:
        """Backbone over the batch, H~ = H + v_g (g * q), memory features and (with labels) the LM loss.

        ``memory_trains_backbone=False`` detaches e_k's inputs: the same values, but the memory
        losses then train F_proj and what follows it only."""
        inputs = encoded.inputs
        hidden = self.causal_lm.model(**inputs).last_hidden_state.float()
        if self.fusion is not None:
            residual = self.fusion.residual(hidden[:, 0], z_g, available)
        else:
            residual = torch.zeros_like(hidden[:, 0])
        conditioned = hidden + residual[:, None]
        rows = torch.arange(len(hidden), device=hidden.device)
        images = (inputs["input_ids"] == self.causal_lm.config.image_token_id).unsqueeze(-1).float()
        image_mean = (conditioned * images).sum(1) / images.sum(1).clamp_min(1)
        last_prompt = conditioned[rows, encoded.prompt_lengths - 1]
        if not memory_trains_backbone:
            image_mean, last_prompt = image_mean.detach(), last_prompt.detach()
        features = self.memory.feature(image_mean, last_prompt)
        lm_loss = None
        if encoded.labels is not None and encoded.token_weights is not None:
            lm_loss = self._lm_loss(conditioned, encoded.labels, encoded.token_weights)
        return PassOutput(residual, features, lm_loss)

    def _lm_loss(self, conditioned: Tensor, labels: Tensor, weights: Tensor) -> Tensor:
        """Per row: sum_t w_t CE(t) / sum_t w_t over target tokens (position t predicts token t + 1)."""
        targets, weights = labels[:, 1:], weights[:, 1:]
        chosen = targets != IGNORE
        head = self.causal_lm.lm_head
        logits = head(conditioned[:, :-1][chosen].to(head.weight.dtype)).float()
        nll = torch.zeros_like(weights)
        nll[chosen] = F.cross_entropy(logits, targets[chosen], reduction="none")
        return (nll * weights).sum(1) / weights.sum(1).clamp_min(1e-9)

    @torch.no_grad()
    def generate(self, encoded: Encoded, residual: Tensor, decode: DecodeParams, min_new_tokens: int = 0) -> Tensor:
        """Greedy new token ids (B, <= max_new_tokens; a row that ended early is padded after its
        end-of-turn token) with the residual added before the LM head; the batch's prompts are
        decoded left-padded. ``decode.constrained``: only well-formed outputs
        (training/constrained.py). A forced length (``min_new_tokens`` > 0, for timing) decodes
        unconstrained."""
        head = self.causal_lm.lm_head

        def condition(module: nn.Module, args: tuple[Tensor, ...]) -> tuple[Tensor, ...]:
            return (args[0] + residual[:, None].to(args[0].dtype), *args[1:])

        tokenizer = self.processor.tokenizer
        processors = LogitsProcessorList()
        if decode.constrained and not min_new_tokens:
            if self._constraint_data is None:
                self._constraint_data = tokenizer_data(tokenizer)
            processors.append(SixFieldConstraint(tokenizer, self._constraint_data, decode.max_new_tokens))
        inputs = encoded.left_padded().inputs
        handle = head.register_forward_pre_hook(condition)
        try:
            out = self.backbone.generate(
                **inputs,
                max_new_tokens=decode.max_new_tokens,
                min_new_tokens=min_new_tokens,
                do_sample=False,
                use_cache=decode.use_cache,
                eos_token_id=tokenizer.eos_token_id,
                pad_token_id=tokenizer.pad_token_id,
                logits_processor=processors,
            )
        finally:
            handle.remove()
        return out[:, inputs["input_ids"].shape[1] :]
