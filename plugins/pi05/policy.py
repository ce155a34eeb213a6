"""The π0.5 policy as the framework sees it: observation windows in, action chunks out.

Wraps :class:`~.model.Pi05Model` with the input pipeline (camera preprocessing, state normalisation and
discretisation into the prompt, tokenisation), action normalisation and padding, the flow-matching training
loss and the cached Euler sampler. Windows are ``batch["obs"][key]`` ``(B, n_obs_steps=1, ...)`` and
``batch["action"]`` ``(B, chunk_size, action_dim)``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from more_framework.plugin_api import Policy, decode_instruction

from .config import Pi05Config
from .flow import sample_time
from .model import Pi05Model
from .normalizer import AffineNormalizer
from .preprocess import preprocess_images
from .tokenizer import clean_instruction, discretize_state, make_tokenizer, pad_token_ids, pi05_prompt, prompt_token_ids

#: the parameter groups of :meth:`Pi05Policy.trainable_group`
TRAINABLE_GROUPS = ("vision", "projector", "llm", "action_expert")


class Pi05Policy(Policy):
    """π0.5 behind the framework's :class:`Policy` interface (one observation step, ``chunk_size`` actions)."""

    def __init__(self, config: Pi05Config):
        super().__init__()
        self.config = config
        self.tokenizer = make_tokenizer(config.tokenizer_path, config.vocab_size)  # first: fails fast, uses no RNG
        self.model = Pi05Model(config)
        self.state_normalizer = AffineNormalizer(config.state_dim, config.state_normalization)
        self.action_normalizer = AffineNormalizer(config.action_dim, config.action_normalization)

    # --------------------------------------------------------------------------------------------- shapes
    # n_obs_steps and n_action_steps come from the config (Policy); the horizon is π0.5's chunk size
    @property
    def horizon(self) -> int:
        return self.config.chunk_size

    @property
    def device(self) -> torch.device:
        return self.model.action_in_proj.weight.device

    # ---------------------------------------------------------------------------------------------- inputs
    @staticmethod
    def _current(x: torch.Tensor) -> torch.Tensor:
        """The latest step of an observation history ``(B, n_obs, ...)``."""
        return x[:, -1]

    def _batch_size(self, obs: dict) -> int:
        """The batch size of an observation window: its state's, else any observation's (a model trained
        without the state in its prompt, ``discrete_state_input=False``, does not need it)."""
        if self.config.state_key in obs:
            return int(obs[self.config.state_key].shape[0])
        if self.config.discrete_state_input or not obs:
            raise KeyError(f"π0.5 writes the robot state into its prompt: observation {self.config.state_key!r} "
                           f"is missing (have {sorted(obs)})")
        return int(next(iter(obs.values())).shape[0])

    def instructions(self, obs: dict) -> list[str]:
        """The decoded instruction of every sample (``default_prompt`` when the task has none)."""
        key = self.config.instruction_key
        if key not in obs:
            return [self.config.default_prompt] * self._batch_size(obs)
        arr = self._current(obs[key]).detach().cpu().numpy()
        return [decode_instruction(a) or self.config.default_prompt for a in arr]

    def state_bins(self, obs: dict):
        """The discretised normalised state written into each prompt (zero-padded to ``max_state_dim``), or
        ``None`` per sample when the model was trained without it (``discrete_state_input=False``)."""
        b = self._batch_size(obs)  # a clear error when the state is needed and missing
        if not self.config.discrete_state_input:
            return [None] * b
        state = self.state_normalizer.normalize(self._current(obs[self.config.state_key]).float().to(self.device))
        if self.config.max_state_dim is not None:
            state = F.pad(state, (0, self.config.max_state_dim - state.shape[-1]))
        return discretize_state(state.detach().cpu().numpy(), clip=self.config.state_bins_clip)

    def prompts(self, obs: dict) -> list[str]:
        """``"Task: ..., State: <256-bin state>;\\nAction: "`` per sample (state normalised first); the cleaned
        instruction and ``"\\n"`` when the state is not part of the prompt."""
        bins = self.state_bins(obs)
        return [pi05_prompt(text, row) if row is not None else clean_instruction(text) + "\n"
                for text, row in zip(self.instructions(obs), bins)]

    def prompt_tokens(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Token ids and validity mask ``(B, tokenizer_max_length)`` of the prompts."""
        ids = [prompt_token_ids(self.tokenizer, text, row) for text, row in zip(self.instructions(obs),
                                                                                self.state_bins(obs))]
        return pad_token_ids(self.tokenizer, ids, self.config.tokenizer_max_length, self.device)

    def encode_observation(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Prefix embeddings and validity mask of an observation window (cameras missing from ``obs`` become
        masked black images, as LeRobot does for absent cameras)."""
        c, dev = self.config, self.device
        b = self._batch_size(obs)
        if not any(k in obs for k in c.image_keys):
            raise KeyError(f"none of the π0.5 cameras {list(c.image_keys)} is in the observation "
                           f"(have {sorted(obs)}); map them with the config's image_keys")
        images, masks = [], []
        for key in c.image_keys:
            if key in obs:
                images.append(preprocess_images(self._current(obs[key]).to(dev), c.image_size, c.resize_with_pad))
                masks.append(torch.ones(b, dtype=torch.bool, device=dev))
            else:
                images.append(-torch.ones(b, 3, c.image_size, c.image_size, device=dev))
                masks.append(torch.zeros(b, dtype=torch.bool, device=dev))
        tokens, token_mask = self.prompt_tokens(obs)
        return self.model.embed_prefix(images, masks, tokens, token_mask)

    def _relative_offset(self, obs: dict | None) -> torch.Tensor:
        """``(B, 1, action_dim)``: the current raw state on the relative dimensions, 0 on the absolute ones."""
        mask = self.config.relative_action_mask
        if obs is None or self.config.state_key not in obs:
            raise ValueError(f"this π0.5 policy predicts actions relative to the state (relative_action_mask "
                             f"{list(mask)}): the observation with {self.config.state_key!r} is needed to convert them")
        state = self._current(obs[self.config.state_key]).float().to(self.device)[..., : len(mask)]
        return (state * torch.tensor(mask, dtype=state.dtype, device=state.device))[:, None]

    def normalized_actions(self, action: torch.Tensor, obs: dict | None = None) -> torch.Tensor:
        """Normalised action chunk zero-padded to ``max_action_dim``: ``(B, chunk_size, max_action_dim)``; made
        relative to the current state of ``obs`` first where the config says so (LeRobot's order: relative, then
        normalise)."""
        a = action[:, : self.horizon].float().to(self.device)
        if self.config.relative_action_mask is not None:
            a = a - self._relative_offset(obs)
        a = self.action_normalizer.normalize(a)
        return F.pad(a, (0, self.config.max_action_dim - a.shape[-1]))

    # -------------------------------------------------------------------------------------------- training
    def fit_normalizers(self, obs: dict[str, torch.Tensor], action: torch.Tensor) -> None:
        """State and action statistics of the training windows (mode from the config)."""
        self.state_normalizer.fit(obs[self.config.state_key].to(self.state_normalizer.offset.device))
        self.action_normalizer.fit(action.to(self.action_normalizer.offset.device))

    def draw_noise_and_time(self, b: int, generator: torch.Generator | None = None):
        """Flow noise ``(B, chunk, max_action_dim)`` then times ``(B,)``, both from ``generator``."""
        c = self.config
        noise = self.draw_noise((b, c.chunk_size, c.max_action_dim), generator)
        gdev = generator.device if generator is not None else self.device
        t = sample_time(b, c.time_beta_alpha, c.time_beta_beta, c.time_scale, c.time_offset, generator, gdev)
        return noise, t.to(self.device)

    def bc_loss(self, batch: dict, generator: torch.Generator | None = None, time: torch.Tensor | None = None,
                noise: torch.Tensor | None = None) -> torch.Tensor:
        """Per-sample flow-matching loss ``mean((v_theta(x_t, t) - (noise - a))^2)`` over the chunk and the real
        action dimensions, ``x_t = t noise + (1 - t) a`` in normalised action space; shape ``(B,)``."""
        actions = self.normalized_actions(batch["action"], batch["obs"])
        b = actions.shape[0]
        if noise is None or time is None:
            drawn_noise, drawn_time = self.draw_noise_and_time(b, generator)
            noise = drawn_noise if noise is None else noise
            time = drawn_time if time is None else time
        noise, time = noise.to(self.device).float(), time.to(self.device).float()
        tt = time[:, None, None]
        x_t = tt * noise + (1 - tt) * actions
        target = noise - actions
        prefix_embs, prefix_pad = self.encode_observation(batch["obs"])
        v_t = self.model.velocity(prefix_embs, prefix_pad, x_t, time).float()
        err = (v_t - target)[..., : self.config.action_dim]
        return err.pow(2).mean(dim=(1, 2))

    def editable_parameters(self) -> list[nn.Parameter]:
        """Everything downstream of the vision tower (frozen for editing unless ``freeze_vision`` is off):
        projector, Gemma decoder (embedding included), action expert, action and time projections."""
        if not self.config.freeze_vision:
            return list(self.model.parameters())
        vision = {id(p) for p in self.model.vision.parameters()}
        return [p for p in self.model.parameters() if id(p) not in vision]

    def parameter_groups(self) -> dict[str, list[nn.Module]]:
        """The modules of each group a spec's ``runtime.trainable`` may name (:data:`TRAINABLE_GROUPS`)."""
        m = self.model
        return {"vision": [m.vision], "projector": [m.projector], "llm": [m.llm],
                "action_expert": [m.expert, m.action_in_proj, m.action_out_proj, m.time_mlp_in, m.time_mlp_out]}

    def trainable_group(self, name: str) -> list[nn.Parameter]:
        """``vision`` (SigLIP), ``projector``, ``llm`` (PaliGemma's Gemma decoder, its token embedding included) or
        ``action_expert`` (the Gemma expert with the action and time projections)."""
        return [p for module in self.parameter_groups()[name] for p in module.parameters()]

    def set_gradient_checkpointing(self, enabled: bool) -> None:
        """Recompute every Gemma layer (both stacks) and SigLIP layer in the backward pass."""
        self.model.gradient_checkpointing = bool(enabled)
        self.model.vision.encoder.gradient_checkpointing = bool(enabled)

    # ------------------------------------------------------------------------------------------- inference
    @torch.no_grad()
    def sample_actions(self, obs: dict, generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
                       use_cache: bool = True) -> torch.Tensor:
        """A full action chunk ``(B, chunk_size, action_dim)`` in the task's units (10 Euler steps by default)."""
        prefix_embs, prefix_pad = self.encode_observation(obs)
        b = prefix_embs.shape[0]
        if noise is None:
            noise = self.draw_noise((b, self.config.chunk_size, self.config.max_action_dim), generator)
        x0 = self.model.sample(prefix_embs, prefix_pad, noise.to(self.device).float(),
                               self.config.num_inference_steps, use_cache=use_cache)
        return self.task_actions(x0, obs)

    def task_actions(self, x: torch.Tensor, obs: dict | None = None) -> torch.Tensor:
        """Model-space actions ``(B, chunk, >= action_dim)`` -> the task's units: unnormalised, then (relative
        actions) the current state of ``obs`` added back. Samplers outside this class should call this."""
        actions = self.action_normalizer.unnormalize(x[..., : self.config.action_dim].float())
        if self.config.relative_action_mask is not None:
            actions = actions + self._relative_offset(obs)
        return actions

    @torch.no_grad()
    def predict_action_chunk(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None):
        """The actions to execute, ``(B, n_action_steps, action_dim)``, from the current observation."""
        return self.sample_actions(obs, generator=generator)[:, : self.n_action_steps]

    # -------------------------------------------------------------------------------------------- features
    def prefix_features(self, obs: dict) -> torch.Tensor:
        """Mean over the valid image and prompt tokens of PaliGemma's last-layer hidden states after the final
        RMSNorm, ``(B, width)``; differentiable into the decoder and projector (not the frozen tower)."""
        prefix_embs, prefix_pad = self.encode_observation(obs)
        hidden, _ = self.model.prefix_forward(prefix_embs, prefix_pad)
        w = prefix_pad.to(hidden.dtype)[..., None]
        return (hidden * w).sum(1) / w.sum(1).clamp_min(1.0)
