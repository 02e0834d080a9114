"""Masked uniform random policy for warm-up and collectors.

TorchRL's default random policy of collectors samples from the action spec and ignores action masks; this one draws
uniformly among the legal actions of every agent.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from drs_torchrl.contract import Keys

__all__ = ["MaskedRandomPolicy"]


class MaskedRandomPolicy(TensorDictModuleBase):
    """Uniform random choice among the legal actions of each agent (a TensorDict module).

    Reads the boolean mask ``action_mask_key`` (``[..., n_actions]``) and writes ``action_key`` (``[...]``
    int64). Works on any batch shape (single env, ``ParallelEnv``, collector batches).

    Args:
        action_mask_key: key of the legal-action mask (default ``("agents", "action_mask")``).
        action_key: key the sampled actions are written to (default ``("agents", "action")``).
        seed: seed of the policy's own ``torch.Generator`` (reproducible draws); ``None`` uses torch's global RNG.
            Copies sent to collector workers carry the generator state (the same stream in every worker); for
            distinct streams give a multi-process collector ``policy_factory=[partial(MaskedRandomPolicy, seed=s)
            for s in seeds]``.

    Raises:
        ValueError: when some row of the mask allows no action (an env bug: finished agents still allow 0).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.envs import MaskedRandomPolicy
        >>> mask = torch.zeros(2, 23, dtype=torch.bool)
        >>> mask[0, [3, 7]] = True
        >>> mask[1, 0] = True
        >>> td = MaskedRandomPolicy(seed=0)(TensorDict({"agents": {"action_mask": mask}}, batch_size=[]))
        >>> td["agents", "action"][1].item(), td["agents", "action"][0].item() in (3, 7)
        (0, True)
    """

    def __init__(
        self,
        action_mask_key: tuple[str, ...] | str = Keys.action_mask,
        action_key: tuple[str, ...] | str = Keys.action,
        *,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        self.action_mask_key = action_mask_key
        self.action_key = action_key
        self.in_keys = [action_mask_key]
        self.out_keys = [action_key]
        self.seed = seed
        self.generator = None if seed is None else torch.Generator().manual_seed(int(seed))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get(self.action_mask_key, None)
        if mask is None:
            raise KeyError(
                f"MaskedRandomPolicy needs the action mask at {self.action_mask_key!r}; the input has keys "
                f"{sorted(map(str, tensordict.keys(True, True)))}. Pass action_mask_key=... to match your env."
            )
        mask = mask.bool()
        if not bool(mask.any(-1).all()):
            raise ValueError(
                f"{self.action_mask_key!r} has a row with no legal action; every agent (finished ones too) must allow "
                "at least one action."
            )
        # uniform scores on legal actions, -1 on masked ones: the argmax is a uniform draw among legal actions
        scores = torch.rand(mask.shape, generator=self.generator).to(mask.device)
        action = scores.masked_fill_(~mask, -1.0).argmax(-1)
        tensordict.set(self.action_key, action)
        return tensordict

    # The generator travels as plain bytes: torch's multiprocessing pickler would ship its state tensor through
    # shared memory, which fails for worker processes of multi-process collectors.
    def __getstate__(self) -> dict:
        state = super().__getstate__() if hasattr(super(), "__getstate__") else self.__dict__
        state = dict(state)
        gen = state.pop("generator", None)
        state["_generator_state"] = None if gen is None else bytes(gen.get_state().numpy().tobytes())
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        raw = state.pop("_generator_state", None)
        self.__dict__.update(state)
        gen = None
        if raw is not None:
            gen = torch.Generator()
            gen.set_state(torch.frombuffer(bytearray(raw), dtype=torch.uint8))
        self.__dict__["generator"] = gen

    def __repr__(self) -> str:
        return f"{type(self).__name__}(action_mask_key={self.action_mask_key!r}, action_key={self.action_key!r}, seed={self.seed})"
