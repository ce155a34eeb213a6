"""The configuration that fully describes a π0.5 policy (saved as ``config.json`` beside the weights).

Every width, depth, head count and vocabulary size is a field, so the tiny models of the tests and the real
3.3B-parameter π0.5 are the same code. The defaults are the published π0.5 architecture (PaliGemma 3B-class
prefix: SigLIP So400m/14 at 224 px + Gemma 2B; Gemma 300M action expert; 32-dim action / state padding;
50-step action chunks; 10 Euler steps).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from more_framework.plugin_api import PolicyConfig

#: Gemma sizes used by openpi (``openpi.models.gemma.get_config``): width, depth, mlp_dim, heads, kv heads,
#: head dim. ``dummy`` is openpi's own test-sized variant.
GEMMA_VARIANTS: dict[str, dict[str, int]] = {
    "gemma_2b": dict(width=2048, depth=18, mlp_dim=16384, num_heads=8, num_kv_heads=1, head_dim=256),
    "gemma_300m": dict(width=1024, depth=18, mlp_dim=4096, num_heads=8, num_kv_heads=1, head_dim=256),
    "dummy": dict(width=64, depth=4, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=16),
}

#: SigLIP So400m/14 (the PaliGemma vision tower).
SIGLIP_SO400M = dict(vision_width=1152, vision_depth=27, vision_heads=16, vision_mlp_dim=4304, patch_size=14)

#: The PaliGemma vocabulary (SentencePiece model ``paligemma_tokenizer.model``).
PALIGEMMA_VOCAB_SIZE = 257152

#: ``quantiles`` maps [q01, q99] to [-1, 1], ``quantile10`` maps [q10, q90] (LeRobot's ``QUANTILE10``)
NORMALIZATION_MODES = ("min_max", "mean_std", "quantiles", "quantile10", "identity")

#: ``tokenizer_path`` value that asks for the built-in byte tokenizer explicitly (any vocabulary size)
BYTE_TOKENIZER = "byte"


@dataclass
class Pi05Config(PolicyConfig):
    """Architecture, flow-matching recipe, tokenisation and I/O layout of a π0.5 policy.

    I/O: ``image_keys`` are the camera observations (uint8 ``(H, W, 3)``), ``state_key`` the proprioceptive
    vector of size ``state_dim``, ``instruction_key`` the zero-padded UTF-8 instruction. Actions have
    ``action_dim`` components, zero-padded to ``max_action_dim`` inside the model (openpi pads to 32).
    """

    action_dim: int
    state_dim: int
    image_keys: tuple[str, ...] = ("image",)
    state_key: str = "state"
    instruction_key: str = "instruction"
    #: prompt used when the observation carries no instruction
    default_prompt: str = ""
    # ------------------------------------------------------------------ chunking
    n_obs_steps: int = 1
    chunk_size: int = 50
    n_action_steps: int = 50
    max_action_dim: int = 32
    #: the normalised state is zero-padded to this many entries before it is written into the prompt
    #: (LeRobot before its 2026 transformers-v5 update pads to 32); ``None`` writes exactly ``state_dim`` bins
    #: (openpi's tokenizer, newer LeRobot)
    max_state_dim: int | None = 32
    #: write the discretised state into the prompt (π0.5's recipe); ``False``: openpi's ``discrete_state_input=False``
    #: prompt, ``<instruction>`` then ``"\n"`` with no state (openpi's ``pi05_libero`` was trained so)
    discrete_state_input: bool = True
    #: a normalised state below -1 goes to bin 0 (our recipe: the checkpoints this framework trained); ``False``:
    #: openpi's and LeRobot's ``digitize(...) - 1`` as they are, which writes ``-1`` for it (set by their loaders)
    state_bins_clip: bool = True
    #: per action dimension, whether the model predicts it relative to the current (raw) state, ``action - state``
    #: (LeRobot's ``use_relative_actions``); ``None``: absolute actions
    relative_action_mask: tuple[bool, ...] | None = None
    # ------------------------------------------------------------------ SigLIP vision tower
    image_size: int = 224
    patch_size: int = 14
    vision_width: int = 1152
    vision_depth: int = 27
    vision_heads: int = 16
    vision_mlp_dim: int = 4304
    vision_layer_norm_eps: float = 1e-6
    freeze_vision: bool = True
    #: resize keeping the aspect ratio and pad with black (openpi); ``False`` stretches
    resize_with_pad: bool = True
    # ------------------------------------------------------------------ PaliGemma's Gemma decoder
    vocab_size: int = PALIGEMMA_VOCAB_SIZE
    width: int = 2048
    depth: int = 18
    mlp_dim: int = 16384
    num_heads: int = 8
    num_kv_heads: int = 1
    head_dim: int = 256
    # ------------------------------------------------------------------ action expert (Gemma 300M)
    expert_width: int = 1024
    expert_depth: int = 18
    expert_mlp_dim: int = 4096
    expert_num_heads: int = 8
    expert_num_kv_heads: int = 1
    expert_head_dim: int = 256
    rms_norm_eps: float = 1e-6
    rope_theta: float = 10000.0
    # ------------------------------------------------------------------ flow matching
    num_inference_steps: int = 10
    time_beta_alpha: float = 1.5
    time_beta_beta: float = 1.0
    time_scale: float = 0.999
    time_offset: float = 0.001
    min_period: float = 4e-3
    max_period: float = 4.0
    # ------------------------------------------------------------------ tokenizer
    #: a SentencePiece model file (the PaliGemma tokenizer for real checkpoints); ``None``: the built-in
    #: byte tokenizer (ids 0 pad, 1 bos, 2 eos, 3 + byte) when ``vocab_size`` is byte-sized (<= 259), an error
    #: otherwise (no silent fallback); ``"byte"``: the byte tokenizer whatever the vocabulary size
    tokenizer_path: str | None = None
    tokenizer_max_length: int = 200
    # ------------------------------------------------------------------ normalisation
    state_normalization: str = "min_max"
    action_normalization: str = "min_max"
    type: str = field(default="pi05")

    def __post_init__(self):
        self.image_keys = tuple(self.image_keys)
        if self.relative_action_mask is not None:
            self.relative_action_mask = tuple(bool(m) for m in self.relative_action_mask)
        if self.type != "pi05":
            raise ValueError(f"a Pi05Config has type 'pi05', not {self.type!r}")
        if not self.image_keys:
            raise ValueError("π0.5 needs at least one camera in image_keys")
        if self.n_obs_steps != 1:
            raise ValueError("π0.5 conditions on the current observation only (n_obs_steps must be 1)")
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) must be in [1, chunk_size={self.chunk_size}]")
        if not 1 <= self.action_dim <= self.max_action_dim:
            raise ValueError(f"action_dim ({self.action_dim}) must be in [1, max_action_dim={self.max_action_dim}]")
        if self.max_state_dim is not None and self.state_dim > self.max_state_dim:
            raise ValueError(f"state_dim ({self.state_dim}) exceeds max_state_dim ({self.max_state_dim})")
        self._check_relative_actions()
        if self.image_size % self.patch_size:
            raise ValueError(f"image_size {self.image_size} is not a multiple of patch_size {self.patch_size}")
        if self.vision_width % self.vision_heads:
            raise ValueError(f"vision_width {self.vision_width} is not divisible by vision_heads {self.vision_heads}")
        if self.num_heads % self.num_kv_heads:
            raise ValueError("num_heads must be a multiple of num_kv_heads")
        # prefix and suffix tokens share one attention per layer: same depth and same head layout
        if self.expert_depth != self.depth:
            raise ValueError(f"expert_depth ({self.expert_depth}) must equal depth ({self.depth}): every expert "
                             "layer attends jointly with one PaliGemma layer")
        for a, b in (("num_heads", "expert_num_heads"), ("num_kv_heads", "expert_num_kv_heads"),
                     ("head_dim", "expert_head_dim")):
            if getattr(self, a) != getattr(self, b):
                raise ValueError(f"{b} ({getattr(self, b)}) must equal {a} ({getattr(self, a)}) for joint attention")
        if self.head_dim % 2 or self.expert_width % 2:
            raise ValueError("head_dim and expert_width must be even (RoPE / sinusoidal time embedding)")
        for name in ("state_normalization", "action_normalization"):
            if getattr(self, name) not in NORMALIZATION_MODES:
                raise ValueError(f"{name} must be one of {NORMALIZATION_MODES}, not {getattr(self, name)!r}")
        if self.num_inference_steps < 1:
            raise ValueError("num_inference_steps must be >= 1")

    def _check_relative_actions(self) -> None:
        mask = self.relative_action_mask
        if mask is None:
            return
        if len(mask) != self.action_dim:
            raise ValueError(f"relative_action_mask has {len(mask)} entries, action_dim is {self.action_dim}")
        if any(mask) and self.state_dim < len(mask):
            raise ValueError(f"relative actions subtract the state's first {len(mask)} entries, but state_dim is "
                             f"{self.state_dim}")

    # ------------------------------------------------------------------ derived sizes
    @property
    def num_patches(self) -> int:
        return (self.image_size // self.patch_size) ** 2

    @property
    def prefix_length(self) -> int:
        """Tokens in the prefix: image tokens of every camera, then the (padded) prompt."""
        return len(self.image_keys) * self.num_patches + self.tokenizer_max_length

    # ------------------------------------------------------------------ (de)serialisation
    @classmethod
    def tiny(cls, **overrides) -> Pi05Config:
        """A few-hundred-thousand-parameter π0.5 for tests: the same architecture at toy sizes."""
        d = dict(
            action_dim=2, state_dim=3, chunk_size=4, n_action_steps=4, max_action_dim=4, max_state_dim=None,
            image_size=16, patch_size=8, vision_width=32, vision_depth=2, vision_heads=2, vision_mlp_dim=64,
            vocab_size=300, width=48, depth=2, mlp_dim=96, num_heads=2, num_kv_heads=1, head_dim=16,
            expert_width=32, expert_depth=2, expert_mlp_dim=64, expert_num_heads=2, expert_num_kv_heads=1,
            expert_head_dim=16, num_inference_steps=10, tokenizer_max_length=64, tokenizer_path=BYTE_TOKENIZER,
        )
        d.update(overrides)
        return cls(**d)
