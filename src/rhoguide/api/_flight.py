"""``rhoguide.fly``: one guided entry, and its :class:`Flight`."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rhoguide._io import dumps_strict
from rhoguide.api._common import (
    estimator_name,
    finite_or_none,
    model_option,
    resolve_atmosphere,
)
from rhoguide.errors import ConfigError

if TYPE_CHECKING:
    import xarray as xr
    from matplotlib.figure import Figure

    from rhoguide.atmosphere.base import AtmosphereTable
    from rhoguide.campaign.summary import DeployBox
    from rhoguide.guidance.fnpeg import GuidanceConfig
    from rhoguide.mission import Mission
    from rhoguide.missionfile import MissionConfig
    from rhoguide.simulation import SimulationResult
    from rhoguide.vehicle import Vehicle


@dataclass
class Flight:
    """One flown entry: its inputs, the simulation result (SI) and what the CLI reports.

    Attributes:
        result: the :class:`~rhoguide.simulation.SimulationResult` (one case, recorded).
        mission, vehicle, guidance: what was flown.
        truth: the truth atmosphere table.
        estimator: the estimator's name.
        described: the atmosphere's description (the keys it adds to :meth:`summary`).
        noise: whether the paper's measurement noise was on.
        deploy_box: the end-condition box checked, if any.
    """

    result: SimulationResult
    mission: Mission
    vehicle: Vehicle
    guidance: GuidanceConfig
    truth: AtmosphereTable
    estimator: str
    described: dict[str, Any]
    noise: bool = False
    deploy_box: DeployBox | None = None
    #: the mission file the flight was configured from, if any (its dispersions are kept in
    #: :meth:`mission_config`)
    mission_file: MissionConfig | None = None
    _trajectory: Any = field(default=None, repr=False)

    @property
    def status(self) -> str:
        """Status name (``simulation.Status.names``): landed, skip_out, crashed, ..."""
        from rhoguide.simulation import Status

        return Status.names()[int(self.result.status[0])]

    @property
    def miss_km(self) -> float:
        """Terminal miss distance [km]."""
        return float(self.result.miss[0]) / 1e3

    @property
    def in_deploy_box(self) -> bool | None:
        """Whether the flight landed inside :attr:`deploy_box` (None without a box)."""
        if self.deploy_box is None:
            return None
        return bool(self.deploy_box.inside(self.cases)[0])

    @property
    def reached_end_condition(self) -> bool:
        """Landed (reached the target energy) and, with a deploy box, inside it: what the
        CLI's exit code 0 means."""
        return self.status == "landed" and self.in_deploy_box is not False

    @property
    def cases(self) -> xr.Dataset:
        """The flight as a one-case Dataset of the campaign schema (``cases.nc``)."""
        from rhoguide.campaign.dispersions import CaseParams
        from rhoguide.campaign.schema import result_to_dataset

        params = CaseParams(0, float("nan"), float("nan"), -1, float("nan"), -1, 0)
        return result_to_dataset([params], self.result)

    @property
    def trajectory(self) -> xr.Dataset:
        """The 1 Hz trajectory (``simulation.trajectory_dataset``: SI, units in attrs)."""
        if self._trajectory is None:
            from rhoguide.simulation import trajectory_dataset

            self._trajectory = trajectory_dataset(self.result, self.mission,
                                                  vehicle=self.vehicle)
            self._trajectory.attrs["summary"] = dumps_strict(self.summary())
        return self._trajectory

    def summary(self) -> dict[str, Any]:
        """The dict that ``rhoguide fly --json`` prints (strict JSON: NaN is None).

        Sign convention: ``range_to_go_km`` > 0 is an undershoot (short of the target),
        ``crossrange_km`` > 0 right of the entry-to-target great circle."""
        from rhoguide.constants import DEG, KM

        r = self.result
        out: dict[str, Any] = {
            "estimator": self.estimator,
            **self.described,
            "gamma0_deg": self.mission.entry_flight_path_angle / DEG,
            "lateral": self.guidance.lateral,
            "noise": bool(self.noise),
            "status": self.status,
            "miss_km": float(r.miss[0] / KM),
            "range_to_go_km": float(r.range_to_go[0] / KM),
            "crossrange_km": float(r.crossrange[0] / KM),
            "final_altitude_km": float(r.final_altitude[0] / KM),
            "final_speed_mps": float(r.final_speed[0]),
            "final_mach": float(r.final_mach[0]),
            "final_dynamic_pressure_pa": float(r.final_dynamic_pressure[0]),
            "peak_load_g": float(r.peak_load_g[0]),
            "peak_heat_rate_w_cm2": float(r.peak_heat_rate[0]) * 1e-4,
            "heat_load_j_cm2": float(r.heat_load[0]) * 1e-4,
            "peak_dynamic_pressure_pa": float(r.peak_dynamic_pressure[0]),
            "nose_radius_m": float(self.vehicle.nose_radius),
            "guidance_calls": int(r.guidance_calls[0]),
            "reversals": int(r.reversals[0]),
            "time_of_flight_s": float(r.time_of_flight[0]),
            "first_sigma0_deg": float(r.first_sigma0[0] / DEG),
            "guidance_start_s": float(r.guidance_start[0]),
        }
        if self.deploy_box is not None:
            out["deploy_box"] = {"box": self.deploy_box.to_dict(),
                                 "inside": self.in_deploy_box}
        return {k: finite_or_none(v) if isinstance(v, float) else v for k, v in out.items()}

    def config(self) -> dict[str, Any]:
        """What was flown (mission, vehicle, guidance SI; truth description; estimator)."""
        return {"mission": asdict(self.mission), "vehicle": asdict(self.vehicle),
                "guidance": asdict(self.guidance), "truth": self.described,
                "estimator": self.estimator, "noise": self.noise}

    def mission_config(self) -> MissionConfig:
        """What was flown as a mission file's content (``config.toml`` beside a saved
        flight; its ``[atmosphere] flight`` is the atmosphere's name where it has one)."""
        from dataclasses import replace

        from rhoguide.missionfile import MissionConfig

        d = self.described
        flight = (f"gram:{d['path']}" if d.get("atmosphere") == "gram" else
                  str(d.get("atmosphere")) if d.get("atmosphere") in ("exponential", "mars")
                  else "mars")
        if self.mission_file is not None:
            return replace(self.mission_file, mission=self.mission, vehicle=self.vehicle,
                           guidance=self.guidance, atmosphere=flight, gamma0_auto=False)
        return MissionConfig(self.mission, self.vehicle, self.guidance, atmosphere=flight)

    def plot(self, path: str | os.PathLike[str] | None = None) -> Figure:
        """The flight on one Figure (``evaluation.figures.flight_figure``); written as PNG
        to ``path`` when given."""
        from rhoguide.evaluation.figures import flight_figure

        fig = flight_figure(self.trajectory)
        if path is not None:
            from rhoguide._io import atomic_path

            with atomic_path(path) as tmp:
                fig.savefig(tmp, dpi=150, format="png")
        return fig

    def save(self, out: str | os.PathLike[str]) -> list[Path]:
        """Write ``trajectory.nc``, ``config.json``, ``summary.json``, ``environment.json``
        and the four flight figures into ``out``; return the figure paths."""
        from rhoguide._environment import ENVIRONMENT_FILE, write_environment
        from rhoguide._io import atomic_path, write_json_atomic
        from rhoguide.evaluation.figures import plot_flight

        out_dir = Path(out)
        out_dir.mkdir(parents=True, exist_ok=True)
        with atomic_path(out_dir / "trajectory.nc") as tmp:
            self.trajectory.to_netcdf(tmp, engine="h5netcdf")
        write_json_atomic(out_dir / "config.json", self.config())
        self.mission_config().write(out_dir / "config.toml")
        write_json_atomic(out_dir / "summary.json", self.summary())
        write_environment(out_dir / ENVIRONMENT_FILE)
        return plot_flight(self.trajectory, out_dir)


def fly(
    estimator: Any = "oracle",
    atmosphere: Any = None,
    seed: int | None = None,
    case: int = 0,
    gamma0_deg: float | str | None = None,
    noise: bool = False,
    model: str | os.PathLike[str] | Sequence[str | os.PathLike[str]] | None = None,
    mission: Mission | None = None,
    vehicle: Vehicle | None = None,
    guidance: GuidanceConfig | None = None,
    *,
    lateral: str | None = None,
    deploy_box: str | DeployBox | None = None,
    estimator_options: dict[str, Any] | None = None,
    config: MissionConfig | str | os.PathLike[str] | None = None,
) -> Flight:
    """Fly one guided entry and return its :class:`Flight`.

    Args:
        estimator: a registered name (``exponential``, ``fading-memory``, ``ideal``,
            ``oracle``, ``lstm``, ``ekf``, one given to ``register_estimator``, or a
            ``MODULE:ATTR`` / ``FILE.py:ATTR`` spec), an Estimator instance or subclass.
        atmosphere: ``"exponential"``, ``"mars"`` (nominal, or with ``seed`` case ``case`` of
            the paper's dispersions), ``"gram:PATH"`` (profile ``seed``, else ``case``), or an
            Atmosphere / AtmosphereTable. None: the config's ``[atmosphere] flight``, else
            ``"mars"``.
        seed, case: which dispersed atmosphere (and noise stream) to fly: case ``case`` of
            a campaign with seed ``seed`` (with a ``config``: of its dispersions, its entry
            and vehicle dispersions included, so the flight re-flies that campaign case).
        gamma0_deg: entry flight-path angle [deg], ``"auto"`` (trim against the truth with
            perfect density knowledge), or None (the mission's).
        noise: the paper's Table 4 measurement noise, on the stream of campaign case
            ``(seed, case)``.
        model: LSTM checkpoint (estimator ``lstm`` only); a list of them, or one string of
            comma-separated paths, flies their ensemble.
        mission, vehicle, guidance: defaults: the paper's (``Mission()``, ``Vehicle()``,
            ``GuidanceConfig()``).
        lateral: guidance lateral channel (``deadband`` | ``predictive``), overriding
            ``guidance.lateral``.
        deploy_box: an end-condition box (``"mach=1.1..2.2,q_pa=250..850"`` or a
            ``DeployBox``) that :attr:`Flight.reached_end_condition` also checks.
        estimator_options: keyword options for the estimator's factory.
        config: a mission file (path) or a ``missionfile.MissionConfig``: its mission,
            vehicle, guidance and flight atmosphere (and ``"auto"`` entry angle) are used
            where the arguments above are not given; given arguments override it.

    Same inputs, same numbers as ``rhoguide fly`` (``Flight.summary()`` is its JSON).
    """
    from dataclasses import replace

    from rhoguide.campaign.dispersions import DispersionSpec, draw, parse_dispersions
    from rhoguide.campaign.summary import DeployBox
    from rhoguide.constants import DEG
    from rhoguide.errors import check_range
    from rhoguide.estimators.registry import make_estimator
    from rhoguide.guidance.fnpeg import LATERAL_MODES, GuidanceConfig
    from rhoguide.mission import Mission
    from rhoguide.missionfile import resolve_config
    from rhoguide.sensors import NoiseModel
    from rhoguide.simulation import simulate
    from rhoguide.vehicle import Vehicle

    name = estimator_name(estimator, model)
    file = resolve_config(config) if config is not None else None
    if file is not None:
        mission = mission if mission is not None else file.mission
        vehicle = vehicle if vehicle is not None else file.vehicle
        guidance = guidance if guidance is not None else file.guidance
        atmosphere = atmosphere if atmosphere is not None else file.atmosphere
        if gamma0_deg is None and file.gamma0_auto:
            gamma0_deg = "auto"
    atmosphere = atmosphere if atmosphere is not None else "mars"
    mission = mission if mission is not None else Mission()
    vehicle = vehicle if vehicle is not None else Vehicle()
    guidance = guidance if guidance is not None else GuidanceConfig()
    if lateral is not None:
        if lateral not in LATERAL_MODES:
            raise ConfigError(f"lateral = {lateral!r}: allowed {', '.join(LATERAL_MODES)}")
        guidance = replace(guidance, lateral=lateral)
    box = DeployBox.parse(deploy_box) if isinstance(deploy_box, str) else deploy_box
    dispersions = file.dispersions if file is not None else "paper"
    truth, described = resolve_atmosphere(atmosphere, seed, case, mission, dispersions)
    if isinstance(gamma0_deg, str):
        if gamma0_deg.strip().lower() != "auto":
            raise ConfigError(f"gamma0_deg = {gamma0_deg!r}: give degrees in [-60, 0] or 'auto'")
        from rhoguide.trim import trim_gamma0

        mission = mission.with_gamma0(trim_gamma0(truth, mission, vehicle, guidance).gamma0)
    elif gamma0_deg is not None:
        mission = mission.with_gamma0(check_range("gamma0_deg", gamma0_deg, -60.0, 0.0, "deg")
                                      * DEG)
    options = dict(estimator_options or {})
    if model is not None:
        options["checkpoint"] = model_option(model)
    est = make_estimator(name, **options)
    # the noise stream of the campaign case this flight re-flies (draw(spec, seed, case))
    noise_seed = draw(DispersionSpec.paper(), seed or 0, case).noise_seed
    entry = file.entry_dispersions if file is not None else None
    states = vehicles = None
    if entry is not None and entry.active and seed is not None:
        # campaign case (seed, case) of the file: its entry state and truth vehicle too
        offsets = draw(parse_dispersions(dispersions), seed, case, entry).entry_offsets
        flown_m, flown_v = entry.case_mission(mission, offsets), entry.case_vehicle(vehicle,
                                                                                  offsets)
        states = flown_m.entry_cartesian()[None, :]
        vehicles = [flown_v]
        described = {**described, "flown": {
            "entry_flight_path_angle_deg": flown_m.entry_flight_path_angle / DEG,
            "entry_speed_mps": flown_m.entry_speed, "entry_heading_deg": flown_m.heading / DEG,
            "entry_latitude_deg": flown_m.entry_latitude / DEG,
            "entry_longitude_deg": flown_m.entry_longitude / DEG,
            "ballistic_coefficient_kg_m2": flown_v.ballistic_coefficient,
            "lift_to_drag": flown_v.lift_to_drag}}
    res = simulate(mission, vehicle, guidance, [truth], est,
                   noise=NoiseModel() if noise else None, noise_seeds=[noise_seed], record=True,
                   entry_states=states, vehicles=vehicles)
    return Flight(res, mission, vehicle, guidance, truth, name, described, bool(noise), box,
                  file)
