"""Physical constants, SI units. Every value carries its source.

Plain floats only; nothing in this module imports from the rest of the package.
"""

from __future__ import annotations

import math

#: Mars gravitational parameter [m^3/s^2]. JPL planetary constants (Konopliv et al. 2016,
#: via JPL SSD "Planetary physical parameters"); the paper's 4.305e13 is 0.5 % high (docs/design.md
#: s.1).
MU_MARS: float = 4.2828e13
#: Mars equatorial radius [m]. IAU WGCCRE 2015 (Archinal et al. 2018): 3396.19 km.
R_MARS: float = 3396.19e3
#: Mars rotation rate [rad/s]. IAU WGCCRE 2015: 350.891982443297 deg/day -> 7.088218e-5 rad/s.
OMEGA_MARS: float = 7.088218e-5
#: Mars J2 [-]. Konopliv et al. 2016 (MRO120D gravity field), unnormalised: 1.96045e-3.
#: Recorded for completeness; the paper's dynamics (and ours) use a point-mass field.
J2_MARS: float = 1.96045e-3
#: Surface gravity used for non-dimensionalisation, mu / R^2 [m/s^2] (Lu 2014, FNPEG).
G0_MARS: float = MU_MARS / R_MARS**2
#: Standard Earth gravity [m/s^2] (CGPM 1901, exact): the unit of "g" in load factors.
G_EARTH: float = 9.80665
#: Sensed aerodynamic load at which guidance (and the estimators that adapt in flight) start
#: [m/s^2]: 0.15 g_Earth. The paper calls guidance "if loading <= 0.15 g" and explains in its
#: next sentence that below it the dynamic pressure is too low; the threshold is read as >=.
ACTIVATION_LOAD: float = 0.15 * G_EARTH
#: Specific gas constant of the Martian atmosphere (CO2-dominated) [J/(kg K)] (docs/design.md s.3).
R_GAS_MARS: float = 188.9
#: Ratio of specific heats used for the normal-shock relation (paper, eq. for P02).
GAMMA_MARS: float = 1.28
#: Sutton-Graves convective stagnation-point heating constant for the Martian (CO2/N2)
#: atmosphere [kg^0.5/m], in q = k sqrt(rho / r_n) V^3 [W/m^2]: 1.9027e-4 (Sutton & Graves,
#: "A General Stagnation-Point Convective-Heating Equation for Arbitrary Gas Mixtures",
#: NASA TR R-376, 1971; the Mars value as tabulated for 97 % CO2 / 3 % N2; Earth: 1.7415e-4).
SUTTON_GRAVES_K_MARS: float = 1.9027e-4

#: Length scale of FNPEG's non-dimensionalisation [m] (Lu 2014).
LENGTH_SCALE: float = R_MARS
#: Velocity scale sqrt(g0 R) [m/s] (Lu 2014).
VELOCITY_SCALE: float = math.sqrt(G0_MARS * R_MARS)
#: Time scale sqrt(R / g0) [s] (Lu 2014).
TIME_SCALE: float = math.sqrt(R_MARS / G0_MARS)

DEG: float = math.pi / 180.0
KM: float = 1000.0
