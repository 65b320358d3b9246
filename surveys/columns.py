"""Column names of the survey-folder tables and products (SURVEY_FORMAT.md, version 1).

One place for the names, so that the reader, the simulator and the product writers agree.
"""

from __future__ import annotations

T = "t"

IMU_INCREMENTS = ("t", "dtheta_x", "dtheta_y", "dtheta_z", "dvel_x", "dvel_y", "dvel_z")
IMU_RATES = ("t", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")


def imu_redundant(n_gyro: int, n_accel: int) -> tuple[str, ...]:
    """Columns of a ``redundant`` IMU table with ``n_gyro`` gyros and ``n_accel`` accelerometers."""
    return ("t", *(f"gyro_{i}" for i in range(1, n_gyro + 1)),
            *(f"accel_{i}" for i in range(1, n_accel + 1)))


DEPTH_DEPTH = ("t", "depth")
DEPTH_PRESSURE = ("t", "pressure")
DEPTH_OPTIONAL = ("sigma",)

DVL = ("t", "vx", "vy", "vz", "valid")
DVL_OPTIONAL = ("sigma",)

GNSS = ("t", "lat", "lon", "h", "sigma_east", "sigma_north", "sigma_up")
GNSS_OPTIONAL = ("v_east", "v_north", "sigma_v")

LINES = ("line_id", "t_start", "t_end", "kind")
LINE_KINDS = ("tack", "tie", "turn", "transit", "surface")

TRUTH_TRAJECTORY = ("t", "lat", "lon", "h", "v_east", "v_north", "v_up", "roll", "pitch", "heading")
TRUTH_TRACK_FIELD = ("t", "dg", "xi", "eta")
TRUTH_MAP = ("x", "y", "lon", "lat", "dg", "xi", "eta")

MAP = ("x", "y", "lon", "lat", "dg", "xi", "eta", "dg_sigma", "xi_sigma", "eta_sigma")
MAP_BANDS = ("dg", "xi", "eta", "dg_sigma", "xi_sigma", "eta_sigma")
#: map extension bands and map.csv columns (after MAP): each node's sigma relative to the
#: survey's level (the mean over the covered nodes)
MAP_RELATIVE = ("dg_rel_sigma", "xi_rel_sigma", "eta_rel_sigma")
#: map scalars (map.tif dataset tags, map.nc global attributes): the 1-sigma of that level
MAP_LEVEL = ("dg_level_sigma", "xi_level_sigma", "eta_level_sigma")
MAP_BAND_UNITS = {"dg": "mGal", "xi": "arcsec", "eta": "arcsec",
                  "dg_sigma": "mGal", "xi_sigma": "arcsec", "eta_sigma": "arcsec"}
TRACK = ("t", "line_id", "lat", "lon", "h", "depth", "v_east", "v_north", "v_up",
         "roll", "pitch", "heading", "dg", "xi", "eta", "sigma_east", "sigma_north", "sigma_up",
         "dg_sigma", "xi_sigma", "eta_sigma")
CROSSOVERS = ("line_a", "line_b", "t_a", "t_b", "lat", "lon", "dg_a", "dg_b",
              "coe_dg", "coe_xi", "coe_eta", "stage")
CROSSOVER_STAGES = ("raw", "adjusted")
