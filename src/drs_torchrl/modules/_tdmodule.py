"""A :class:`~tensordict.nn.TensorDictModule` that writes plain tensor outputs without ``TensorDict.from_any``.

tensordict 0.14.3's ``TensorDictModule._write_to_tensordict`` passes every output through ``TensorDict.from_any``,
which for a plain tensor ends in ``importlib.util.find_spec("pandas")``: a file-system search on every call when
pandas is not installed (the DRS actor's forward on one env's two agents: 1.50 ms with it, 1.10 ms without; see
docs/performance.md). For a tensor ``from_any`` returns the object itself, so writing it directly is the same
result without the search. Non-tensor outputs keep the library's path.
"""

from __future__ import annotations

from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import Tensor

__all__ = ["TensorOutModule"]


class TensorOutModule(TensorDictModule):
    """``TensorDictModule`` with the same behaviour, minus the per-output ``from_any`` conversion of tensors.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> m = TensorOutModule(torch.nn.Linear(3, 2), in_keys=["x"], out_keys=["y"])
        >>> m(TensorDict({"x": torch.ones(4, 3)}, [4]))["y"].shape
        torch.Size([4, 2])
    """

    def _write_to_tensordict(self, tensordict, tensors, tensordict_out=None, out_keys=None):
        if out_keys is None:
            out_keys = self.out_keys_source
        if tensordict_out is None:
            if self.inplace is not True:
                tensordict_out = tensordict.empty() if self.inplace == "empty" else TensorDict()
            else:
                tensordict_out = tensordict
        if len(tensors) != len(out_keys):
            return super()._write_to_tensordict(tensordict, tensors, tensordict_out, out_keys)  # its error message
        for key, value in zip(out_keys, tensors):
            if key != "_":
                tensordict_out.set(key, value if isinstance(value, Tensor) else TensorDict.from_any(value))
        return tensordict_out
