"""Time-step advice: the Rayleigh time of the materials and the contact time of the contact model
(:meth:`warpdem.engine.contact_model.ContactModel.advise` computes both for a model)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from warpdem.errors import ParameterError, check_range

DEFAULT_RAYLEIGH_FRACTION = 0.2
MAX_RAYLEIGH_FRACTION = 0.4
MAX_HERTZ_FRACTION = 0.1
DEFAULT_IMPACT_SPEED = 5.0  # m/s; a bound on relative speeds in agricultural machinery (paper: particles < 2.1 m/s)


def rayleigh_time(radius: float, density: float, shear_modulus: float, poisson_ratio: float) -> float:
    """T_R = π R sqrt(ρ / G) / (0.1631 ν + 0.8766) [s] (Rayleigh surface-wave time; Li et al. 2005)."""
    return math.pi * radius * math.sqrt(density / shear_modulus) / (0.1631 * poisson_ratio + 0.8766)


@dataclass
class TimeStepAdvice:
    rayleigh_time: float
    """Smallest Rayleigh time over the particles [s]."""
    contact_time: float
    """Shortest contact time of the contact model's normal law among particle–particle and particle–wall contacts
    at ``impact_speed`` [s] (the Hertz time for Hertz–Mindlin)."""
    impact_speed: float
    """Relative speed used for the contact time [m/s]."""

    @property
    def hertz_time(self) -> float:
        """The name :attr:`contact_time` had while Hertz was the only normal law [s]."""
        return self.contact_time

    @property
    def default_dt(self) -> float:
        """0.2 T_R, or 1/10 of the contact time if that is shorter [s]."""
        return min(DEFAULT_RAYLEIGH_FRACTION * self.rayleigh_time, MAX_HERTZ_FRACTION * self.contact_time)

    def check(self, dt: float, force: bool = False) -> float:
        """Return ``dt`` if it is safe; refuse (ParameterError) a dt above 0.4 T_R or above 1/10 of the contact
        time unless ``force`` is set."""
        check_range("dt", dt, 0.0, None, lo_open=True)
        if force:
            return float(dt)
        limit = min(MAX_RAYLEIGH_FRACTION * self.rayleigh_time, MAX_HERTZ_FRACTION * self.contact_time)
        if dt > limit:
            raise ParameterError(
                "dt",
                dt,
                f"at most {limit:.3g} s = min(0.4 T_R = {MAX_RAYLEIGH_FRACTION * self.rayleigh_time:.3g} s, "
                f"t_contact/10 = {MAX_HERTZ_FRACTION * self.contact_time:.3g} s at {self.impact_speed:g} m/s)",
                "a larger step makes the contacts unstable; pass force=True (--force-dt) to run anyway",
            )
        return float(dt)
