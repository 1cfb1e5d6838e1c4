"""Trial lengths T_k (ALGORITHM.md section 7), drawn by the coordinator.

Each iteration's draw comes from its own generator seeded by (seed, k), so T_k
does not depend on how many draws came before it (a resumed run draws the same).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class _Dist(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Mixture(_Dist):
    """With probability p_full the whole T, else T_k ~ U[T_min, T) (the paper's)."""

    kind: Literal["mixture"] = "mixture"
    p_full: float = Field(default=0.5, ge=0.0, le=1.0)  # probability of a full-length trial
    T_min: float = Field(default=6.0, gt=0.0)  # shortest trial [s]


class Fixed(_Dist):
    """Every trial runs ``length`` seconds (default: the whole T)."""

    kind: Literal["fixed"] = "fixed"
    length: float | None = Field(default=None, gt=0.0)  # [s]; omitted = T


class Uniform(_Dist):
    """T_k ~ U[low, high)."""

    kind: Literal["uniform"] = "uniform"
    low: float = Field(gt=0.0)  # [s]
    high: float = Field(gt=0.0)  # [s], <= T


class TruncNormal(_Dist):
    """T_k ~ N(mean, std^2) truncated to [low, high] (by rejection)."""

    kind: Literal["truncnormal"] = "truncnormal"
    mean: float  # [s]
    std: float = Field(gt=0.0)  # [s]
    low: float = Field(gt=0.0)  # [s]
    high: float = Field(gt=0.0)  # [s], <= T


TrialLength = Annotated[Union[Mixture, Fixed, Uniform, TruncNormal], Field(discriminator="kind")]


def check(dist: TrialLength, T: float) -> str | None:
    """Why ``dist`` cannot be used with nominal length T, or None."""
    if isinstance(dist, Mixture) and not dist.T_min <= T:
        return f"T_min = {dist.T_min} is longer than T = {T}; give T_min <= T"
    if isinstance(dist, Fixed) and dist.length is not None and dist.length > T:
        return f"length = {dist.length} is longer than T = {T}; give length <= T"
    if isinstance(dist, (Uniform, TruncNormal)):
        if not dist.low < dist.high:
            return f"low = {dist.low} is not below high = {dist.high}"
        if dist.high > T:
            return f"high = {dist.high} is longer than T = {T}; give high <= T"
    if isinstance(dist, TruncNormal) and not dist.low <= dist.mean <= dist.high:
        return f"mean = {dist.mean} is outside [low, high] = [{dist.low}, {dist.high}]"
    return None


def draw_length(dist: TrialLength, *, T: float, seed: int, iteration: int) -> float:
    """T_k in seconds for iteration k (from 1)."""
    rng = np.random.default_rng([seed, iteration])
    if isinstance(dist, Mixture):
        if rng.random() < dist.p_full:
            return T
        return float(rng.uniform(dist.T_min, T))
    if isinstance(dist, Fixed):
        return T if dist.length is None else dist.length
    if isinstance(dist, Uniform):
        return float(rng.uniform(dist.low, dist.high))
    for _ in range(10_000):
        x = float(rng.normal(dist.mean, dist.std))
        if dist.low <= x <= dist.high:
            return x
    return min(max(dist.mean, dist.low), dist.high)  # unreachable in practice: mean is inside


def samples_of(length: float, dt: float, samples: int) -> int:
    """S_k = floor(T_k / dt + 1e-9), kept within [1, S]."""
    return max(1, min(samples, math.floor(length / dt + 1e-9)))
