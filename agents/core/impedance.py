"""The iteration-varying desired impedance and its Lambda/Gamma split
(ALGORITHM.md section 3, paper eqs. 3 and 7-9). Diagonal matrices are stored as
their diagonals, one entry per joint."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ConfigError


@dataclass(frozen=True)
class ImpedanceGains:
    """The gains of one iteration, per joint: Lambda + Gamma = K_D, Gamma Lambda = K_P."""

    lam: tuple[float, ...]  # Lambda (n,) 1/s, the larger root
    gam: tuple[float, ...]  # Gamma (n,) 1/s, the smaller root
    kf: tuple[float, ...]  # K_F = M_d^-1 (n,) 1/(kg m^2)


def split(md: list[float], cd: list[float], kd: list[float]) -> ImpedanceGains:
    """Lambda, Gamma and K_F of one iteration from the diagonals of M_d, C_d, K_d.

    Per joint, Lambda and Gamma are the two roots of s^2 - K_D s + K_P = 0 with
    K_D = C_d / M_d and K_P = K_d / M_d; Lambda takes the larger root. Complex roots
    raise :class:`ConfigError`.
    """
    lam, gam, kf = [], [], []
    for j, (m, c, k) in enumerate(zip(md, cd, kd)):
        if not m > 0:
            raise ConfigError(f"impedance.M_d: joint {j + 1} has M_d = {m}; it must be > 0")
        kdj, kpj = c / m, k / m
        disc = kdj * kdj - 4.0 * kpj
        if disc < 0:
            raise ConfigError(
                f"impedance: joint {j + 1} has complex Lambda/Gamma roots "
                f"(C_d = {c}, K_d = {k}, M_d = {m}: (C_d/M_d)^2 < 4 K_d/M_d); "
                "C_d is too small for K_d: raise C_d or lower K_d"
            )
        root = math.sqrt(disc)
        lam.append(0.5 * (kdj + root))
        gam.append(0.5 * (kdj - root))
        kf.append(1.0 / m)
    return ImpedanceGains(lam=tuple(lam), gam=tuple(gam), kf=tuple(kf))
