"""A small Monte Carlo campaign of the fading-memory filter and its statistics table.

    python examples/campaign_table.py [CASES]

Runs in a temporary directory (pass ``out=...`` to keep the results), prints the Markdown
table of the terminal miss and the EDL statistics of the campaign.
"""

import sys

import rhoguide

cases = int(sys.argv[1]) if len(sys.argv) > 1 else 6
result = rhoguide.campaign(estimator="fading-memory", cases=cases, backend="serial")
print(result.table())
s = result.summary()
print(f"peak heat rate: mean {s['peak_heat_rate_w_cm2']['mean']:.1f} W/cm^2, "
      f"max {s['peak_heat_rate_w_cm2']['max']:.1f} W/cm^2; final Mach "
      f"{s['final_mach']['min']:.2f} .. {s['final_mach']['max']:.2f}")
