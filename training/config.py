"""Typed view of the ``train:`` section of params.yaml: StenoVLA-3D's architecture, losses and stages."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from pipeline.config_base import Section


class ArchitectureParams(Section):
    """A Qwen3-VL architecture built from a config with random weights (the tiny default, the 2B benchmark)."""

    vocab_size: int = Field(ge=16, description="text vocabulary (the tiny backbone: BPE merges trained up to this)")
    hidden_size: int = Field(ge=8, description="d, the text hidden size")
    intermediate_size: int = Field(ge=8)
    layers: int = Field(ge=1)
    heads: int = Field(ge=1)
    kv_heads: int = Field(ge=1)
    head_dim: int = Field(ge=2)
    mrope_section: tuple[int, int, int] = Field(description="temporal/height/width split of head_dim / 2")
    vision_depth: int = Field(ge=1)
    vision_hidden: int = Field(ge=8)
    vision_intermediate: int = Field(ge=8)
    vision_heads: int = Field(ge=1)
    deepstack_layers: tuple[int, ...] = Field(description="vision layers whose features are added to early LM layers")
    rope_theta: float = Field(gt=0)
    max_positions: int = Field(ge=1)

    def model_post_init(self, context: object, /) -> None:
        if sum(self.mrope_section) != self.head_dim // 2:
            raise ValueError(f"mrope_section must sum to head_dim / 2 = {self.head_dim // 2}, got {self.mrope_section}")


class BackboneParams(Section):
    checkpoint: str = Field("models/qwen3vl-tiny", description="Qwen3-VL conditional-generation directory")
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"


class LoraParams(Section):
    rank: int = Field(16, ge=1)
    alpha: float = Field(32.0, gt=0)
    dropout: float = Field(0.05, ge=0, lt=1)


class PromptParams(Section):
    image_size: tuple[int, int] = Field((64, 96), description="(height, width) frames are resized to")
    history: int = Field(4, ge=0, description="previous decision frames shown before the current one")

    def model_post_init(self, context: object, /) -> None:
        if any(side <= 0 or side % 32 for side in self.image_size):
            raise ValueError(f"image_size sides must be positive multiples of 32 (patch x merge): {self.image_size}")


class PointMapPretrainParams(Section):
    """f_psi's own stage: masked point-map reconstruction (training/pointmap_pretrain.py)."""

    epochs: int = Field(1, ge=1)
    batch_size: int = Field(8, ge=1)
    lr: float = Field(1e-3, gt=0)
    weight_decay: float = Field(0.01, ge=0)
    mask_ratio: float = Field(0.5, gt=0, lt=1, description="fraction of the 16 views hidden from the encoder")
    target_size: int = Field(14, ge=1, description="side of the pooled XYZ grid the decoder reconstructs")


class PointMapEncoderParams(Section):
    embed_dim: int = Field(256, ge=1, description="z_g")
    channels: tuple[int, ...] = Field((4, 8, 16, 32), min_length=1, description="3D-conv widths, one per block")
    pretrain: PointMapPretrainParams = PointMapPretrainParams()


class HeadParams(Section):
    memory_dim: int = Field(512, ge=1, description="e_k, h_k and each lesion slot")
    report_hidden: int = Field(512, ge=1, description="the report network's shared feature")
    dropout: float = Field(0.1, ge=0, lt=1, description="F_proj's dropout")


class LossWeightParams(Section):
    lm: float = Field(1.0, ge=0)
    report: float = Field(1.0, ge=0)
    lesion: float = Field(0.5, ge=0)
    write: float = Field(0.25, ge=0)
    shape: float = Field(0.1, ge=0)
    review: float = Field(0.5, ge=0, description="needs-review samples' weight in the LM, lesion and write losses")


class OptimizerParams(Section):
    """AdamW, the same in every recipe."""

    weight_decay: float = Field(0.01, ge=0)
    grad_clip: float = Field(1.0, gt=0)


class RecipeParams(Section):
    """How the backbone learns, per recipe; the new modules, losses, memory and two stages are
    the same in every recipe. The learning rate warms up linearly over ``warmup_steps``, then
    follows ``schedule`` to the stage's last step."""

    backbone_trainable: bool = Field(description="every backbone weight trained (random init) or frozen (LoRA only)")
    lr_backbone: float = Field(ge=0, description="the backbone's own weights (used when backbone_trainable)")
    lr_lora: float = Field(gt=0)
    lr_other: float = Field(gt=0, description="phi, gate, F_proj, GRU, lesion memory and heads, report, shape head")
    warmup_steps: int = Field(0, ge=0)
    schedule: Literal["constant", "cosine"] = "constant"
    stage1_epochs: int = Field(ge=1)
    stage2_epochs: int = Field(ge=1)
    open_episodes: int = Field(
        64,
        ge=1,
        description="episode visits under way at most (they open at the rate they end), each step drawing from them",
    )
    episodes_per_step: int = Field(
        4,
        ge=1,
        description="episodes drawn for each optimiser step, which takes the next chunk of each: "
        "a batch of up to episodes_per_step x train.chunk_length decisions",
    )
    memory_trains_backbone: bool = Field(
        True,
        description="the lesion, write and report losses reach the backbone through e_k's inputs (H~); "
        "false stops their gradient at F_proj, so the backbone learns from the LM loss alone",
    )

    stage2_lr_scale: float = Field(
        1.0,
        gt=0,
        description="stage 2's learning rates are stage 1's times this (1: the same rates, as SPEC 4 has them)",
    )

    def epochs(self, stage: int) -> int:
        return self.stage1_epochs if stage == 1 else self.stage2_epochs

    def rates(self, stage: int) -> dict[str, float]:
        """The learning rate of each parameter group (backbone, lora, other) in ``stage``."""
        scale = 1.0 if stage == 1 else self.stage2_lr_scale
        return {"backbone": self.lr_backbone * scale, "lora": self.lr_lora * scale, "other": self.lr_other * scale}


RecipeName = Literal["paper", "scratch"]


class RecipesParams(Section):
    paper: RecipeParams = RecipeParams(
        backbone_trainable=False,
        lr_backbone=0.0,
        lr_lora=5e-6,
        lr_other=5e-5,
        stage1_epochs=3,
        stage2_epochs=1,
    )
    scratch: RecipeParams = RecipeParams(
        backbone_trainable=True,
        lr_backbone=1e-3,
        lr_lora=1e-3,
        lr_other=1e-3,
        warmup_steps=20,
        schedule="constant",
        stage1_epochs=1,
        stage2_epochs=1,
        memory_trains_backbone=False,
        stage2_lr_scale=0.1,
    )


class TokenWeightParams(Section):
    motion: float = Field(1.0, gt=0, description="tokens of the motion_action value")
    activate: float = Field(1.0, gt=0, description="tokens of an activate_3d / deactivate_3d value")
    no_change: float = Field(1.0, gt=0, description="tokens of a no_change value")
    lesion: float = Field(
        1.0,
        gt=0,
        description="tokens of the reasoning's lesion clauses: the polyps and ulcers it names in view, or none",
    )


class StageParams(Section):
    transitions: bool = Field(description="add the off-stride reconstruction-transition samples")
    controller_state: bool = Field(description="the prompt carries the previous target controller state")
    token_weights: TokenWeightParams = TokenWeightParams()
    state_flip: float = Field(
        0.0,
        ge=0,
        lt=1,
        description="with controller_state: the share of stride decisions whose prompt shows the other "
        "executed state, the command target read against it (SPEC rule 8), so the policy learns to leave "
        "a state it entered wrongly (0: every prompt shows the recorded state, as SPEC 4 has it)",
    )


class DecodeParams(Section):
    max_new_tokens: int = Field(192, ge=1)
    use_cache: bool = Field(True, description="KV cache: the same greedy text, faster (the paper timed without)")
    constrained: bool = Field(
        True, description="only well-formed six-field outputs within max_new_tokens (false: the paper's free decoding)"
    )


class LatencyParams(Section):
    decisions: int = Field(3, ge=1, description="timed decisions per setting (after one warm-up)")
    full_size_image_size: tuple[int, int] = Field((256, 320), description="frames of the --full-size benchmark")


class AblationParams(Section):
    """The paper's ablation table: each switch false removes one component; all true is the full model.

    Stored in the checkpoint's ModelSpec, so evaluation and robot trials rebuild the same model.
    """

    reasoning: bool = Field(True, description="false: the LM target's reasoning is empty, so no trace is emitted")
    temporal_memory: bool = Field(
        True, description="false: no GRU, h_k = 0 (history frames stay in the prompt: that is the observation)"
    )
    persistent_memory: bool = Field(
        True, description="false: no lesion slots or write head; s = p = 0, the report reads h_K alone"
    )
    geometry_fusion: bool = Field(
        True, description="false: v_g = 0 always (no residual, no shape head), o_k target `not observable`"
    )


class ContinuousParams(Section):
    """The continuous-action baseline (the paper's treatment of pi0.5; training/continuous.py): a small
    CNN regressing the four-motor command from the same frames StenoVLA-3D sees (train.prompt)."""

    channels: tuple[int, ...] = Field((16, 32, 64), min_length=1, description="widths of its stride-2 3x3 convs")
    epochs: int = Field(8, ge=1)
    lr: float = Field(1e-3, gt=0)
    batch_size: int = Field(32, ge=1)
    deadbands: tuple[float, ...] = Field(
        tuple(round(0.05 * i, 2) for i in range(1, 21)),
        min_length=1,
        description="deadband tau candidates (command length below it: stop), chosen on the validation split",
    )


class TrainParams(Section):
    """StenoVLA-3D (SPEC §4 Training; training/)."""

    seed: int = Field(20261212, ge=0)
    device: str = Field("auto", pattern="^(auto|cpu|cuda(:[0-9]+)?)$")
    backbone: BackboneParams = BackboneParams()
    tiny: ArchitectureParams = ArchitectureParams(
        vocab_size=1024,
        hidden_size=64,
        intermediate_size=128,
        layers=2,
        heads=4,
        kv_heads=2,
        head_dim=16,
        mrope_section=(4, 2, 2),
        vision_depth=2,
        vision_hidden=32,
        vision_intermediate=64,
        vision_heads=2,
        deepstack_layers=(0,),
        rope_theta=5e6,
        max_positions=32768,
    )
    full_size: ArchitectureParams = ArchitectureParams(
        vocab_size=151936,
        hidden_size=2048,
        intermediate_size=6144,
        layers=28,
        heads=16,
        kv_heads=8,
        head_dim=128,
        mrope_section=(24, 20, 20),
        vision_depth=24,
        vision_hidden=1024,
        vision_intermediate=4096,
        vision_heads=16,
        deepstack_layers=(5, 11, 17),
        rope_theta=5e6,
        max_positions=262144,
    )
    lora: LoraParams = LoraParams()
    prompt: PromptParams = PromptParams()
    pointmap: PointMapEncoderParams = PointMapEncoderParams()
    heads: HeadParams = HeadParams()
    loss: LossWeightParams = LossWeightParams()
    geometry_dropout: float = Field(0.5, ge=0, le=1)
    recipe: Literal["auto"] | RecipeName = Field(
        "auto", description="auto: scratch for a backbone build_backbone made (random weights), paper otherwise"
    )
    recipes: RecipesParams = RecipesParams()
    optimizer: OptimizerParams = OptimizerParams()
    chunk_length: int = Field(
        4, ge=1, description="consecutive decisions of one episode per step (its memory detached between chunks)"
    )
    loader_workers: int = Field(1, ge=0, description="DataLoader processes preparing chunks")
    stage1: StageParams = StageParams(transitions=False, controller_state=False)
    stage2: StageParams = StageParams(
        transitions=True,
        controller_state=True,
        token_weights=TokenWeightParams(motion=3.0, activate=20.0, no_change=1.0),
    )
    decode: DecodeParams = DecodeParams()
    latency: LatencyParams = LatencyParams()
    ablation: AblationParams = AblationParams()
    endovla: AblationParams = Field(
        AblationParams(temporal_memory=False, persistent_memory=False, geometry_fusion=False),
        description="the EndoVLA* baseline (train --model endovla): the same backbone, frames, instruction and "
        "actions, without geometry fusion or memory",
    )
    continuous: ContinuousParams = ContinuousParams()
