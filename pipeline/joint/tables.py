"""The product tables of the joint solution: track, sensors, residuals.

The map and the field along the track come from :mod:`vgrav.pipeline.joint.field_products`;
this module assembles the keyframe table (track.csv), the sensor errors over the bias epochs
(sensors.csv, SI units as truth/sensors.csv) and the per-measurement residuals.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pandas as pd

from vgrav.factors.bias_model import TRIAD_ERROR_INDEX, physical_bias
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned
from vgrav.pipeline.preprocess.prepared import rejection_summary

__all__ = ["residual_table", "sensor_table", "track_table"]

#: residuals.csv rows per factor family: the components' names (sensor column ``family_axis``)
_RESIDUAL_AXES = {"depth": ("",), "dvl": ("x", "y", "z"), "gnss": ("east", "north", "up")}


def track_table(prep, ellipsoid, est, pos_cov: np.ndarray, field: dict, ssh: np.ndarray
                ) -> pd.DataFrame:
    """track.csv: one row per keyframe (field columns from ``field``)."""
    lat, lon, h = ecef_to_geodetic(est.pos_e, ellipsoid)
    rot_en = enu_to_ecef_matrix(lat, lon)
    vel_enu = np.einsum("nji,nj->ni", rot_en, est.vel_e)
    rot_nb = np.einsum("nji,njk->nik", rot_e_ned(lat, lon), est.rot_eb)
    roll, pitch, heading = euler_from_rot_nb(rot_nb)
    pos_cov_enu = np.einsum("nji,njk,nkl->nil", rot_en, pos_cov, rot_en)
    return pd.DataFrame({
        "t": prep.t_key, "line_id": prep.key_line, "lat": lat, "lon": lon, "h": h,
        "depth": ssh - h, "v_east": vel_enu[:, 0], "v_north": vel_enu[:, 1],
        "v_up": vel_enu[:, 2], "roll": roll, "pitch": pitch, "heading": heading,
        "dg": field["dg"], "xi": field["xi"], "eta": field["eta"],
        "sigma_east": np.sqrt(pos_cov_enu[:, 0, 0]), "sigma_north": np.sqrt(pos_cov_enu[:, 1, 1]),
        "sigma_up": np.sqrt(pos_cov_enu[:, 2, 2]), "dg_sigma": field["dg_sigma"],
        "xi_sigma": field["xi_sigma"], "eta_sigma": field["eta_sigma"]})


def sensor_table(graph, est, cov: dict) -> pd.DataFrame:
    """sensors.csv: the bias epochs' physical biases, the triads' scale and misalignment
    errors, the DVL's terms.

    Parameters
    ----------
    cov : dict
        ``bias`` (n_bias, 6, 6) marginals of the physical biases, ``accel_error`` (9, 9) or
        None, ``gyro_error`` (9, 9) or None, ``dvl_scale`` (float sigma), ``dvl_misalignment``
        (3,) sigmas.
    """
    n = graph.t_bias.size
    bias = physical_bias(est.bias, graph.force_epoch_b, est.accel_error, graph.rate_epoch_b,
                         est.gyro_error)
    bsig = np.sqrt(np.diagonal(cov["bias"], axis1=1, axis2=2))
    sensors = {"t": graph.t_bias}
    # SI units, as truth/sensors.csv: m/s^2, rad/s; scale factors as K = 1 + error
    for i, ax in enumerate("xyz"):
        sensors[f"accel_bias_{ax}"] = bias[:, i]
        sensors[f"accel_bias_{ax}_sigma"] = bsig[:, i]
    for i, ax in enumerate("xyz"):
        sensors[f"gyro_bias_{ax}"] = bias[:, 3 + i]
        sensors[f"gyro_bias_{ax}_sigma"] = bsig[:, 3 + i]
    for triad in ("accel", "gyro"):
        # scale factors as K = 1 + error; the misalignment of axis a towards b in rad
        if cov.get(f"{triad}_error") is not None:
            value = getattr(est, f"{triad}_error")
            sigma = np.sqrt(np.diag(cov[f"{triad}_error"]))
            for k, (row, col) in enumerate(TRIAD_ERROR_INDEX):
                a, b = "xyz"[row], "xyz"[col]
                name = f"{triad}_scale_{a}" if row == col else f"{triad}_misalignment_{a}{b}"
                sensors[name] = np.full(n, (1.0 if row == col else 0.0) + value[k])
                sensors[f"{name}_sigma"] = np.full(n, sigma[k])
    sensors["dvl_scale"] = np.full(n, 1.0 + est.dvl_scale)
    sensors["dvl_scale_sigma"] = np.full(n, cov["dvl_scale"])
    for i, ax in enumerate("xyz"):  # small rotation of the DVL frame, rad
        sensors[f"dvl_misalignment_{ax}"] = np.full(n, est.dvl_misalignment[i])
        sensors[f"dvl_misalignment_{ax}_sigma"] = np.full(n, cov["dvl_misalignment"][i])
    return pd.DataFrame(sensors)


def residual_table(prep, graph) -> tuple[pd.DataFrame, dict]:
    """residuals.csv rows and the rejection summary of the aiding families."""
    rows, rejected = [], {}
    for fam in graph.families:
        if fam.name not in _RESIDUAL_AXES:
            continue
        rej = fam.rejected()
        keys = fam.keys[:, 0]
        k_idx = np.array([gtsam.Symbol(int(k)).index() for k in keys])
        line = prep.key_line[k_idx]
        times = fam.times if fam.times is not None else prep.t_key[k_idx]
        # one row per component, signed: the factors whiten prediction minus measurement, the
        # product is measurement minus prediction in the sensor's unit
        white = -fam.residuals()
        sigma = fam.sigma if fam.sigma is not None else np.ones_like(white)
        for c, axis in enumerate(_RESIDUAL_AXES[fam.name]):
            name = fam.name if axis == "" else f"{fam.name}_{axis}"
            rows.append(pd.DataFrame({"t": times, "sensor": name, "line_id": line,
                                      "residual": white[:, c] * sigma[:, c],
                                      "normalized": white[:, c], "rejected": rej.astype(int)}))
        rejected[fam.name] = rejection_summary(prep, fam.name, fam.size, rej, line)
    residuals = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
    return residuals, rejected
