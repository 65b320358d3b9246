"""Level ellipsoids of revolution (PZ-90.11, WGS84, GRS80) and the unit constants.

A level ellipsoid is fixed by four defining constants: the equatorial radius ``a``, the geocentric
gravitational constant ``gm``, the rotation rate ``omega`` and either the flattening ``f`` or the
dynamical form factor ``J2``. Everything else (semi-minor axis, eccentricities, normal gravity at
the equator and the pole, J2 or f) follows in closed form from the Somigliana-Pizzetti theory
(Heiskanen & Moritz 1967, *Physical Geodesy*, sections 2-7 to 2-10; Moritz 1980, *Geodetic
Reference System 1980*, Bull. Geod. 54).

Which constants define each ellipsoid here:

- ``WGS84``: a = 6378137 m, 1/f = 298.257223563, GM = 3.986004418e14 m^3/s^2,
  omega = 7.292115e-5 rad/s (NIMA TR8350.2). Defined by f.
- ``GRS80``: a = 6378137 m, J2 = 108263e-8, GM = 3.986005e14 m^3/s^2, omega = 7.292115e-5 rad/s
  (Moritz 1980). Defined by J2; the flattening is derived (1/f = 298.257222101...).
- ``PZ-90.11``: a = 6378136 m, J2 = 1.08262575e-3, GM = 3.986004418e14 m^3/s^2,
  omega = 7.292115e-5 rad/s (Parametry Zemli 1990, 2014 edition). Defined by J2 as the
  standard does; the derived 1/f = 298.2578396 agrees with the published rounded 298.25784.
  This is the set that reproduces GeographicLib's PZ-90.11 normal gravity (equator
  9.7803283585, pole 9.8321880050 m/s^2) to the printed digits; defining it by the rounded
  1/f = 298.25784 instead shifts the equatorial value by 4e-11 m/s^2 (and b by 27 micrometres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

__all__ = [
    "ARCSEC",
    "ELLIPSOIDS",
    "G_NEWTON",
    "MGAL",
    "Ellipsoid",
    "get_ellipsoid",
]

#: One milligal in m/s^2.
MGAL = 1e-5
#: One arcsecond in radians.
ARCSEC = math.pi / 648000.0
#: Newtonian constant of gravitation, CODATA 2018, m^3 kg^-1 s^-2.
G_NEWTON = 6.67430e-11


def _q0_functions(ep: float) -> tuple[float, float]:
    """Return (q0, q0') of Heiskanen & Moritz eqs. (2-58), (2-64) for e' = E/b.

    q0 = ((1 + 3/e'^2) atan e' - 3/e') / 2 and q0' = 3 (1 + 1/e'^2)(1 - atan(e')/e') - 1.
    For the Earth (e' ~ 0.082) these closed forms cancel to about 1e-4 of their terms and would
    lose four digits (1e-12 in J2 and f), so they are summed as the power series

        q0  = sum_{k>=1} (-1)^(k+1) 2k / ((2k+1)(2k+3)) e'^(2k+1),
        q0' = sum_{k>=1} (-1)^(k+1) 6 / ((2k+1)(2k+3)) e'^(2k),

    which follow from the series of atan; the closed forms serve for e' >= 0.5.
    """
    if ep >= 0.5:
        at = math.atan(ep)
        q0 = 0.5 * ((1.0 + 3.0 / ep**2) * at - 3.0 / ep)
        q0p = 3.0 * (1.0 + 1.0 / ep**2) * (1.0 - at / ep) - 1.0
        return q0, q0p
    x2 = ep * ep
    q0 = 0.0
    q0p = 0.0
    for k in range(60, 0, -1):  # Horner from the top; 60 terms are exact to rounding at 0.5
        sign = 1.0 if k % 2 == 1 else -1.0
        den = (2.0 * k + 1.0) * (2.0 * k + 3.0)
        q0 = q0 * x2 + sign * 2.0 * k / den
        q0p = q0p * x2 + sign * 6.0 / den
    return q0 * ep * x2, q0p * x2


def _j2_from_flattening(a: float, f: float, gm: float, omega: float) -> float:
    """J2 of the level ellipsoid: e^2/3 (1 - 2 m e'/(15 q0)), Heiskanen & Moritz (2-92), (2-90)."""
    b = a * (1.0 - f)
    e2 = f * (2.0 - f)
    ep = math.sqrt(a * a - b * b) / b
    m = omega**2 * a * a * b / gm
    q0, _ = _q0_functions(ep)
    return e2 / 3.0 * (1.0 - 2.0 * m * ep / (15.0 * q0))


def _flattening_from_j2(a: float, j2: float, gm: float, omega: float) -> float:
    """Invert :func:`_j2_from_flattening` for f by the secant method (smooth, monotone in f)."""
    # Starting values: J2 ~ (2 f - m)/3 to first order (Clairaut), so f ~ (3 J2 + m)/2.
    m0 = omega**2 * a**3 / gm
    f0 = 0.5 * (3.0 * j2 + m0)
    f1 = f0 * (1.0 + 1e-3)
    r0 = _j2_from_flattening(a, f0, gm, omega) - j2
    for _ in range(50):
        r1 = _j2_from_flattening(a, f1, gm, omega) - j2
        if r1 == r0:
            break
        f0, f1, r0 = f1, f1 - r1 * (f1 - f0) / (r1 - r0), r1
        if abs(f1 - f0) <= 1e-17:
            break
    return f1


@dataclass(frozen=True)
class Ellipsoid:
    """A level ellipsoid of revolution with its normal gravity field.

    Parameters
    ----------
    name : str
        Identifier, e.g. ``"PZ-90.11"``.
    a : float
        Semi-major (equatorial) axis, m.
    f : float
        Flattening (a - b) / a, dimensionless.
    gm : float
        Geocentric gravitational constant GM (atmosphere included), m^3/s^2.
    omega : float
        Rotation rate, rad/s.

    Notes
    -----
    Derived quantities follow Heiskanen & Moritz (1967), chapter 2. Use :meth:`from_j2` for an
    ellipsoid defined by J2 instead of f.
    """

    name: str
    a: float
    f: float
    gm: float
    omega: float

    def __post_init__(self) -> None:
        problems = []
        if not (math.isfinite(self.a) and self.a > 0):
            problems.append(f"semi-major axis a must be positive and finite, got {self.a!r}")
        if not (math.isfinite(self.f) and 0 < self.f < 1):
            problems.append(f"flattening f must lie in (0, 1), got {self.f!r}")
        if not (math.isfinite(self.gm) and self.gm > 0):
            problems.append(f"GM must be positive and finite, got {self.gm!r}")
        if not (math.isfinite(self.omega) and self.omega >= 0):
            problems.append(f"omega must be non-negative and finite, got {self.omega!r}")
        if problems:
            raise ValueError(f"ellipsoid {self.name!r}: " + "; ".join(problems))

    @classmethod
    def from_j2(cls, name: str, a: float, j2: float, gm: float, omega: float) -> Ellipsoid:
        """Build the level ellipsoid defined by (a, J2, GM, omega); f is solved for."""
        return cls(name=name, a=a, f=_flattening_from_j2(a, j2, gm, omega), gm=gm, omega=omega)

    # --- geometry -------------------------------------------------------------------------------
    @property
    def inverse_flattening(self) -> float:
        """1 / f."""
        return 1.0 / self.f

    @property
    def b(self) -> float:
        """Semi-minor (polar) axis, m."""
        return self.a * (1.0 - self.f)

    @property
    def e2(self) -> float:
        """First eccentricity squared, (a^2 - b^2) / a^2 = f (2 - f)."""
        return self.f * (2.0 - self.f)

    @property
    def ep2(self) -> float:
        """Second eccentricity squared, (a^2 - b^2) / b^2."""
        return self.e2 / (1.0 - self.f) ** 2

    @property
    def linear_eccentricity(self) -> float:
        """E = sqrt(a^2 - b^2), m: half the distance between the foci."""
        return self.a * math.sqrt(self.e2)

    @property
    def mean_radius(self) -> float:
        """Arithmetic mean radius R1 = (2a + b) / 3, m."""
        return (2.0 * self.a + self.b) / 3.0

    # --- normal gravity field constants ---------------------------------------------------------
    @property
    def m(self) -> float:
        """m = omega^2 a^2 b / GM (Heiskanen & Moritz 2-70)."""
        return self.omega**2 * self.a**2 * self.b / self.gm

    @cached_property
    def _q0_q0p(self) -> tuple[float, float]:
        return _q0_functions(self.linear_eccentricity / self.b)

    @property
    def q0(self) -> float:
        """q0 = q(u = b), Heiskanen & Moritz (2-58)."""
        return self._q0_q0p[0]

    @property
    def q0p(self) -> float:
        """q0' = 3 (1 + 1/e'^2)(1 - atan(e')/e') - 1, Heiskanen & Moritz (2-64)."""
        return self._q0_q0p[1]

    @property
    def j2(self) -> float:
        """Dynamical form factor J2 (Heiskanen & Moritz 2-92)."""
        return _j2_from_flattening(self.a, self.f, self.gm, self.omega)

    @property
    def gamma_equator(self) -> float:
        """Normal gravity on the ellipsoid at the equator, m/s^2 (Heiskanen & Moritz 2-73)."""
        ep = self.linear_eccentricity / self.b
        m = self.m
        return self.gm / (self.a * self.b) * (1.0 - m - m * ep * self.q0p / (6.0 * self.q0))

    @property
    def gamma_pole(self) -> float:
        """Normal gravity on the ellipsoid at the poles, m/s^2 (Heiskanen & Moritz 2-73)."""
        ep = self.linear_eccentricity / self.b
        return self.gm / self.a**2 * (1.0 + self.m * ep * self.q0p / (3.0 * self.q0))

    @property
    def gravity_flattening(self) -> float:
        """f* = (gamma_pole - gamma_equator) / gamma_equator."""
        return (self.gamma_pole - self.gamma_equator) / self.gamma_equator

    @property
    def somigliana_k(self) -> float:
        """k = (b gamma_pole - a gamma_equator) / (a gamma_equator) of Somigliana's formula."""
        a_gamma_a = self.a * self.gamma_equator
        return (self.b * self.gamma_pole - a_gamma_a) / a_gamma_a

    @property
    def u0(self) -> float:
        """Normal potential on the ellipsoid U0 = GM/E atan(e') + omega^2 a^2 / 3, m^2/s^2."""
        big_e = self.linear_eccentricity
        return self.gm / big_e * math.atan(big_e / self.b) + self.omega**2 * self.a**2 / 3.0

    def proj4(self) -> str:
        """PROJ ellipsoid parameters, ``"+a=... +rf=..."`` (full precision)."""
        return f"+a={self.a!r} +rf={self.inverse_flattening!r}"

    def to_boule(self):
        """The same ellipsoid as a :class:`boule.Ellipsoid` (for cross-checks)."""
        import boule

        return boule.Ellipsoid(
            name=self.name,
            semimajor_axis=self.a,
            flattening=self.f,
            geocentric_grav_const=self.gm,
            angular_velocity=self.omega,
        )


ELLIPSOIDS: dict[str, Ellipsoid] = {
    "PZ-90.11": Ellipsoid.from_j2(
        "PZ-90.11", a=6378136.0, j2=1.08262575e-3, gm=3.986004418e14, omega=7.292115e-5
    ),
    "WGS84": Ellipsoid(
        "WGS84", a=6378137.0, f=1.0 / 298.257223563, gm=3.986004418e14, omega=7.292115e-5
    ),
    "GRS80": Ellipsoid.from_j2(
        "GRS80", a=6378137.0, j2=108263e-8, gm=3.986005e14, omega=7.292115e-5
    ),
}


def get_ellipsoid(name: str) -> Ellipsoid:
    """Return the named ellipsoid.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`ELLIPSOIDS` (the message lists the valid names).
    """
    try:
        return ELLIPSOIDS[name]
    except (KeyError, TypeError):
        valid = ", ".join(ELLIPSOIDS)
        raise ValueError(f"unknown ellipsoid {name!r}; valid names: {valid}") from None
