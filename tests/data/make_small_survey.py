"""Write tests/data/small_survey/: a small, hand-shaped survey folder (SURVEY_FORMAT.md v1).

60 s of a level AUV on heading 45 deg in the Gulf of Finland: 10 s at the surface (GNSS fixes,
a gravity tie), a dive to 15 m, a tack, an ascent and 7 s at the surface again. 10 Hz
increments IMU (Earth rate and gravity, with noise), 2 Hz depth with a 2 s gap, 1 Hz DVL with
a bottom-lock dropout (valid = 0, empty velocity fields), GNSS fixes in two spans, lines.csv and
calibration.toml. Run it to regenerate the folder (deterministic):

    .venv/bin/python tests/data/make_small_survey.py
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "small_survey"
OMEGA = 7.292115e-5
G = 9.8195  # about normal gravity at 59.95 N
LAT0, LON0 = 59.95, 29.5
HEADING = math.radians(45.0)

SURVEY_TOML = """\
[survey]
name = "small-gulf-of-finland"
time_origin = "2026-06-01T06:00:00Z"
ellipsoid = "PZ-90.11"
water_density = 1005.0            # brackish Gulf of Finland
sea_surface_height = 18.5         # m above the ellipsoid
reference_depth = "mean"

[imu]
file = "imu.csv"
kind = "increments"
gyro_arw = 0.002
gyro_bias_sigma = 0.01
gyro_bias_instability = 0.003
gyro_bias_time = 3600.0
accel_vrw = 0.5
accel_bias_sigma = 100.0
accel_bias_instability = 10.0
accel_bias_time = 3600.0
accel_scale_sigma = 50.0

[depth]
file = "depth.csv"
quantity = "depth"
lever_arm = [0.5, 0.0, 0.1]
sigma = 0.01

[dvl]
file = "dvl.csv"
lever_arm = [1.0, 0.0, 0.3]
rotation = [0.0, 0.0, 45.0]
sigma = 0.003
scale_sigma = 0.002

[gnss]
file = "gnss.csv"
lever_arm = [-0.5, 0.0, -0.6]

[[gravity_tie]]
t_start = 0.0
t_end = 8.0
gravity = 981921.37
sigma = 0.05
lat = 59.95
lon = 29.5
h = 18.0

[products]
grid_spacing = 250.0
crs = "auto"
"""

CALIBRATION_TOML = """\
# IMU calibration: axes in the body frame (FRD), scale output per input unit,
# bias in m/s^2 (accel) or rad/s (gyro), nonlinearity per input unit.
[accel]
axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
scale = [1.000012, 0.999987, 1.000031]
bias = [2.0e-4, -1.5e-4, 3.1e-4]
nonlinearity = [0.0, 0.0, 0.0]

[gyro]
axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
scale = [1.00002, 0.99998, 1.00001]
bias = [4.8e-8, -2.4e-8, 1.0e-8]
nonlinearity = [0.0, 0.0, 0.0]
"""


def depth_of(t: np.ndarray) -> np.ndarray:
    return np.interp(t, [0, 10, 25, 45, 53, 60], [0.3, 0.3, 15.0, 15.0, 0.3, 0.3])


def main() -> None:
    rng = np.random.default_rng(7)
    OUT.mkdir(exist_ok=True)
    (OUT / "survey.toml").write_text(SURVEY_TOML)
    (OUT / "calibration.toml").write_text(CALIBRATION_TOML)

    # IMU: level, heading 45 deg; body = R_bn n with R_bn the heading rotation
    t = np.round(np.arange(0, 601) * 0.1, 3)
    dt = 0.1
    phi = math.radians(LAT0)
    w_n = np.array([OMEGA * math.cos(phi), 0.0, -OMEGA * math.sin(phi)])
    c, s = math.cos(HEADING), math.sin(HEADING)
    r_bn = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    f_b = r_bn @ np.array([0.0, 0.0, -G])
    dtheta = np.tile(r_bn @ w_n * dt, (len(t), 1)) + rng.normal(0, 2e-7, (len(t), 3))
    dvel = np.tile(f_b * dt, (len(t), 1)) + rng.normal(0, 2e-5, (len(t), 3))
    dtheta[0] = dvel[0] = 0.0
    with open(OUT / "imu.csv", "w") as f:
        f.write("t,dtheta_x,dtheta_y,dtheta_z,dvel_x,dvel_y,dvel_z\n")
        for k in range(len(t)):
            f.write(f"{t[k]:.3f}," + ",".join(f"{v:.9e}" for v in (*dtheta[k], *dvel[k]))
                    + "\n")

    # depth at 2 Hz with a gap (40.0 .. 42.0 s)
    td = np.arange(0, 121) * 0.5
    td = td[(td <= 40.0) | (td >= 42.0)]
    d = depth_of(td) + rng.normal(0, 0.01, len(td))
    with open(OUT / "depth.csv", "w") as f:
        f.write("t,depth\n")
        for a, b in zip(td, d, strict=True):
            f.write(f"{a:.2f},{b:.3f}\n")

    # DVL at 1 Hz, rotated 45 deg in yaw; bottom lock lost from 30 to 35 s
    tv = np.arange(0, 60) + 0.25
    with open(OUT / "dvl.csv", "w") as f:
        f.write("t,vx,vy,vz,valid,sigma\n")
        r_bd = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # DVL -> body, yaw 45 deg
        for a in tv:
            if 30.0 <= a <= 35.0:
                f.write(f"{a:.2f},,,,0,\n")
                continue
            speed = 1.0 if a < 10 or a > 53 else 1.5
            vz = float(np.gradient(depth_of(np.array([a - 0.5, a + 0.5])))[0])
            v_b = np.array([speed, 0.0, vz]) + rng.normal(0, 0.003, 3)
            v_d = r_bd.T @ v_b
            f.write(f"{a:.2f},{v_d[0]:.4f},{v_d[1]:.4f},{v_d[2]:.4f},1,0.003\n")

    # GNSS fixes at the surface: 0..9 s and 53..60 s, velocity in some rows
    tg = np.concatenate([np.arange(0, 10), np.arange(53, 61)]).astype(float)
    m_per_deg_lat = 111_400.0
    m_per_deg_lon = m_per_deg_lat * math.cos(phi)
    dist = np.interp(tg, [0, 10, 53, 60], [0, 10, 10 + 43 * 1.5, 10 + 43 * 1.5 + 7])
    with open(OUT / "gnss.csv", "w") as f:
        f.write("t,lat,lon,h,sigma_east,sigma_north,sigma_up,v_east,v_north,sigma_v\n")
        for k, a in enumerate(tg):
            lat = LAT0 + dist[k] * math.cos(HEADING) / m_per_deg_lat + rng.normal(0, 1e-5)
            lon = LON0 + dist[k] * math.sin(HEADING) / m_per_deg_lon + rng.normal(0, 2e-5)
            h = 18.5 + 0.6 + rng.normal(0, 1.0)
            vel = ",," if k % 3 == 2 else f"{0.7071 + rng.normal(0, .05):.3f}," \
                f"{0.7071 + rng.normal(0, .05):.3f},0.1"
            f.write(f"{a:.1f},{lat:.8f},{lon:.8f},{h:.3f},1.5,1.5,3.0,{vel}\n")

    with open(OUT / "lines.csv", "w") as f:
        f.write("line_id,t_start,t_end,kind\n"
                "S1,0.0,10.0,surface\nD1,10.0,25.0,transit\nL1,25.0,45.0,tack\n"
                "A1,45.0,53.0,transit\nS2,53.0,60.0,surface\n")


if __name__ == "__main__":
    main()
