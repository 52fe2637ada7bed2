"""Comparing trained parameters across ways of computing the same gradient (DDP, torch.compile)."""

import torch


def comparable(name: str, value: torch.Tensor) -> torch.Tensor:
    """The parameter without the attention's key bias: softmax ignores a shift shared by every key, so that
    bias's gradient is exactly zero in exact arithmetic; in floats it is rounding noise (~1e-9) that AdamW's
    m / sqrt(v) scales up to lr-sized steps of random sign, whichever way the gradient is computed. Everything
    else is compared."""
    if name.endswith("attn.qkv.bias"):
        q, _, v = value.chunk(3)
        return torch.cat([q, v])
    return value


def assert_same_parameters(have: dict, want: dict, rtol: float = 1e-5, atol: float = 1e-6) -> None:
    assert have.keys() == want.keys()
    for name, value in want.items():
        torch.testing.assert_close(comparable(name, have[name]), comparable(name, value), rtol=rtol, atol=atol, msg=name)
