"""Fly one guided entry of the paper's mission with perfect density knowledge and plot it.

    python examples/fly_and_plot.py [OUT_DIR]

Writes OUT_DIR/flight.png (default: the current directory) and prints the summary: the miss,
and the EDL quantities (peak heat rate, heat load, peak dynamic pressure, final Mach number).
"""

import sys
from pathlib import Path

import rhoguide

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(".")
flight = rhoguide.fly(estimator="oracle", atmosphere="mars")
s = flight.summary()
print(f"{s['status']}: miss {s['miss_km']:.3f} km, peak heat rate "
      f"{s['peak_heat_rate_w_cm2']:.1f} W/cm^2, heat load {s['heat_load_j_cm2']:.0f} J/cm^2, "
      f"peak dynamic pressure {s['peak_dynamic_pressure_pa'] / 1e3:.1f} kPa, "
      f"final Mach {s['final_mach']:.2f}")
flight.plot(out / "flight.png")
print(f"wrote {out / 'flight.png'}")
