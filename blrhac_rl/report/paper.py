"""The paper's own numbers, set beside ours in the report (BLR-HAC, AAMAS 2024).

Table 1 is test accuracy, zero-shot, as (no-prior, prior) per env and backbone; the authors' zero-shot
evaluator scores the decisions with at least two vacant locations, so ours sit beside it as
``accuracy_choice``. The compute statements are the paper's text: the BLR-HAC update is 2 O L FLOPs, the Online
Transformer's about 400 M FLOPs, and inference about O x L FLOPs for both.
"""

from __future__ import annotations

#: (env, backbone) -> (no_prior, prior) test accuracy, zero-shot (paper Table 1)
TABLE1: dict[tuple[str, str], tuple[float, float]] = {
    ("small", "shallow_linear"): (0.413, 0.665), ("medium", "shallow_linear"): (0.215, 0.518),
    ("large", "shallow_linear"): (0.096, 0.289),
    ("small", "deep_linear"): (0.425, 0.680), ("medium", "deep_linear"): (0.199, 0.504),
    ("large", "deep_linear"): (0.101, 0.303),
    ("small", "mlp"): (0.605, 0.759), ("medium", "mlp"): (0.361, 0.653), ("large", "mlp"): (0.120, 0.358),
    ("small", "transformer"): (0.729, 0.771), ("medium", "transformer"): (0.603, 0.673),
    ("large", "transformer"): (0.160, 0.412),
}

#: the paper's Online Transformer update cost (its text: "~400 M FLOPs")
OT_UPDATE_FLOPS = 400e6


def table1(env: str, backbone: str, head: str) -> float | None:
    """The paper's Table 1 cell, or None where the paper has none (other envs, reference rows)."""
    pair = TABLE1.get((env, backbone))
    if pair is None or head not in ("no_prior", "prior"):
        return None
    return pair[0] if head == "no_prior" else pair[1]


def compute(method: str, num_objects: int, num_locations: int) -> dict[str, float]:
    """The paper's stated FLOPs per decision and per update (nan where it states none)."""
    ol = float(num_objects * num_locations)
    nan = float("nan")
    if method.startswith("blrhac"):
        return {"paper_flops_decision": ol, "paper_flops_update": 2 * ol}
    if method == "online_transformer":
        return {"paper_flops_decision": ol, "paper_flops_update": OT_UPDATE_FLOPS}
    return {"paper_flops_decision": nan, "paper_flops_update": nan}
