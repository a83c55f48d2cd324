"""A mission of your own from a mission file: faster entry, another target, a heavier vehicle.

    python examples/mission_file.py [OUT_DIR]

The same steps as the command line

    rhoguide config > m.toml          # the paper's mission, commented
    (edit entry_speed_mps, target_latitude_deg, target_longitude_deg,
     ballistic_coefficient_kg_m2)
    rhoguide trim --config m.toml     # writes the trimmed entry flight-path angle into m.toml
    rhoguide fly --config m.toml --estimator oracle --json

through the Python API. Writes OUT_DIR/m.toml (default: the current directory) and prints the
trimmed angle and the flight's miss.
"""

import re
import sys
from pathlib import Path

import rhoguide
from rhoguide.constants import DEG
from rhoguide.missionfile import default_toml, load_config, write_gamma0
from rhoguide.trim import trim_gamma0

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(".")
out.mkdir(parents=True, exist_ok=True)
path = out / "m.toml"

# start from the defaults and change four keys (a text edit, as a user would)
text = default_toml()
for key, value in (("entry_speed_mps", 4100.0), ("target_latitude_deg", 47.4),
                   ("target_longitude_deg", 101.3), ("ballistic_coefficient_kg_m2", 165.0)):
    text = re.sub(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.M)
path.write_text(text)

# trim the entry angle on the file's nominal atmosphere, then write it into the file
cfg = load_config(path)
truth = rhoguide.nominal_atmosphere(cfg.dispersions, cfg.mission)
trimmed = trim_gamma0(truth, cfg.mission, cfg.vehicle, cfg.guidance)
write_gamma0(path, trimmed.gamma0)
print(f"trimmed entry flight-path angle {trimmed.gamma0 / DEG:.4f} deg, written to {path}")

flight = rhoguide.fly(estimator="oracle", config=path)
s = flight.summary()
print(f"{s['status']}: miss {s['miss_km']:.3f} km from the new target "
      f"({cfg.mission.target_latitude / DEG:.3f} N, {cfg.mission.target_longitude / DEG:.3f} E)")
