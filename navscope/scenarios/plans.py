"""What each scenario is: its motion, environment timeline, disturbances and default settings.

Times in a plan are fractions of the scenario duration (so ``--duration`` scales the whole
storyline) unless a name says ``_s``. The models and their settings live in ``estimators.sim``;
the plan only chooses among them. Documented in docs/scenarios.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Plan:
    """One scenario's storyline."""

    kind: str  # "walk", "drive" or "static"
    duration_s: float
    description: str
    placement: str = "pocket"
    # (start_fraction, end_fraction, environment) with environment open | urban | indoor
    environment: tuple[tuple[float, float, str], ...] = ((0.0, 1.0, "open"),)
    # magnetic disturbances: (start_fraction, end_fraction, count, kinds)
    disturbances: tuple[tuple[float, float, int, tuple[str, ...]], ...] = ()
    second_receiver: bool = False  # HSGPS-like /gps2/...
    stairs_floors: int = 0
    visibility: str = "sky"  # "sky" (all above the mask) or "urban-drive" (thesis distribution)
    with_if: bool = False
    overrides: dict[str, dict] = field(default_factory=dict)  # section -> key -> value


PLANS: dict[str, Plan] = {
    "static": Plan(
        "static", 60.0,
        "60 s at rest, level, open sky: INS error growth and sensor characterisation."),
    "pocket-walk": Plan(
        "walk", 780.0,
        "13 min (~1 km) walk, MTi in a trouser pocket with a random fixed attitude (pitch near "
        "±90° in about half of the seeds), open sky then a car park with magnetic disturbances "
        "(magnitude/dip and rotation-only). Variants: --set placement.kind=belt, "
        "--set walk.walker=B, --set walk.rate_hz=50.",
        environment=((0.0, 0.6, "open"), (0.6, 1.0, "urban")),
        disturbances=((0.62, 0.98, 8, ("magnitude", "rotation")),)),
    "handheld-walk": Plan(
        "walk", 240.0,
        "4 min on a ~250 m track, the device moved 13 times between pocket, hand and ear.",
        placement="handheld",
        overrides={"walk": {"speed_mean_mps": 1.2, "stop_probability": 0.0}}),
    "indoor-walk": Plan(
        "walk", 600.0,
        "outdoor → indoor → outdoor → indoor → outdoor: two ≈ 2 min GPS outages, urban "
        "multipath near the buildings, one floor up and back down the stairs; AGPS-like primary "
        "/gps, HSGPS-like /gps2.",
        environment=((0.0, 0.25, "open"), (0.25, 0.28, "urban"), (0.28, 0.48, "indoor"),
                     (0.48, 0.51, "urban"), (0.51, 0.62, "open"), (0.62, 0.65, "urban"),
                     (0.65, 0.85, "indoor"), (0.85, 0.88, "urban"), (0.88, 1.0, "open")),
        disturbances=((0.3, 0.45, 2, ("magnitude",)), (0.66, 0.83, 2, ("magnitude", "rotation"))),
        second_receiver=True, stairs_floors=2),
    "urban-drive": Plan(
        "drive", 900.0,
        "15 min (~4.5 km) urban drive at 40–60 km/h, IMU misaligned to the car, car hard iron "
        "and dashboard disturbances, satellite visibility as the thesis's drive (0–1 sats 7 %, "
        "2: 12 %, 3: 14 %, ≥ 4: 66.5 % of the time). Variant: --set drive.terrain=hilly.",
        environment=((0.0, 1.0, "urban"),), visibility="urban-drive",
        overrides={"drive": {"speed_min_kmh": 30.0, "speed_max_kmh": 50.0}}),
    "acquisition": Plan(
        "walk", 60.0,
        "1 min pocket walk in open sky with 2 s of L1 C/A IF (4 Msps, complex int8) for the "
        "visible satellites at C/N0 from 45 down to 17 dB-Hz; the two satellites with the closest "
        "Dopplers get 45 and 22 dB-Hz (cross-correlation case).",
        with_if=True),
}

# C/N0 of the IF satellites, strongest first (dB-Hz); the weakest pair member is set separately.
IF_CN0_DBHZ = (45.0, 40.0, 35.0, 30.0, 27.0, 24.0, 20.0, 17.0, 33.0, 38.0)
IF_CROSS_WEAK_DBHZ = 22.0

# The thesis's urban drive (§6.2.3): fraction of time with 0-1, 2, 3 and >= 4 satellites.
URBAN_DRIVE_VISIBILITY = ((1, 0.07), (2, 0.12), (3, 0.14), (99, 0.665))
