"""One number as a ``[1]`` tensor, built through numpy: what an env step writes a dozen times.

``torch.tensor([x])`` goes through torch's argument parsing and costs about 6 µs on this
project's reference machine; ``torch.from_numpy(np.array([x]))`` about 2 µs, with the same
value (a Python float rounds to float32 the same way in both).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["flag", "scalar"]


def scalar(value: float, dtype: type = np.float32) -> torch.Tensor:
    """``torch.tensor([value], dtype=torch.float32)``, a third of the cost.

    Examples:
        >>> scalar(0.25), scalar(1.5, np.float64).dtype
        (tensor([0.2500]), torch.float64)
    """
    return torch.from_numpy(np.array([value], dtype=dtype))


def flag(value: bool) -> torch.Tensor:
    """``torch.tensor([value])`` (bool), a third of the cost.

    Examples:
        >>> flag(True)
        tensor([True])
    """
    return torch.from_numpy(np.array([bool(value)]))
