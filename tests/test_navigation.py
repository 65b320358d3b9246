"""The source's navigation-output algorithms (40)-(53) against independent routes.

Independent references: Karney's exact ECEF <-> geodetic conversion and geodesics
(pygeodesy's EcefKarney and geographiclib), pygeodesy's spherical trigonometry, and rotations
built from known angles with scipy.
"""

import warnings

import numpy as np
import pytest
from geographiclib.geodesic import Geodesic
from pygeodesy import EcefKarney, Ellipsoid
from pygeodesy import sphericalTrigonometry as sph
from scipy.spatial.transform import Rotation

from vgrav.factors.earth.navigation import (
    body_velocity_angles,
    enu_axes_from_up,
    euler_from_rot_be,
    geodetic_from_ecef_source,
    guidance_to_target,
    track_angles,
    vel_enu_from_ecef,
)
from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned, rot_nb_from_euler

# PZ-90.11 (SURVEY_FORMAT.md).
A = 6378136.0
INV_F = 298.25784
F = 1.0 / INV_F
E2 = F * (2.0 - F)
B = A * (1.0 - F)
R3 = A * (1.0 - F / 3.0)  # the module's default R3: mean radius (2a + b) / 3
# Largest angle between the ellipsoid normal and the geocentric radius (geodetic minus
# geocentric latitude): max of x - y with tan y = (1 - e^2) tan x.
DELTA_MAX = np.arctan(E2 / (2.0 * np.sqrt(1.0 - E2)))

ECEF = EcefKarney(Ellipsoid(A, f_=INV_F))
GEOD = Geodesic(A, F)


def _ecef(lat, lon, h):
    return np.array(
        [ECEF.forward(la, lo, hh)[:3] for la, lo, hh in np.broadcast(lat, lon, h)], dtype=float
    )


def _geodetic(pos_e):
    out = np.array([ECEF.reverse(*p, M=False)[3:6] for p in np.atleast_2d(pos_e)], dtype=float)
    return out[:, 0], out[:, 1], out[:, 2]


def _angle_diff(a, b):
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def _geocentric_lat(pos_e):
    return np.degrees(np.arctan2(pos_e[..., 2], np.hypot(pos_e[..., 0], pos_e[..., 1])))


# ---------------------------------------------------------------- (40), (41), (52) geodetic


def _geodetic_grid():
    rng = np.random.default_rng(21)
    lat = np.linspace(-90.0, 90.0, 361)
    heights = np.array([-6000.0, -300.0, 0.0, 10000.0])
    lat, h = np.meshgrid(lat, heights)
    lon = rng.uniform(-180.0, 180.0, lat.shape)
    return lat.ravel(), lon.ravel(), h.ravel()


def test_geodetic_source_longitude_exact_latitude_height_first_order():
    lat, lon, h = _geodetic_grid()
    pos = _ecef(lat, lon, h)
    lat_s, lon_s, h_s = geodetic_from_ecef_source(pos, a=A, f=F)
    assert np.abs(_angle_diff(lon_s, lon))[np.abs(lat) < 90].max() < 1e-12

    # Exact: phi - psi = m sin 2psi + m^2/2 sin 4psi + ..., m = e^2 / (2 - e^2) (series of
    # tan(phi) = tan(psi) / (1 - e^2)); (40) keeps e^2/2 sin 2psi, so its error is
    # (e^2/2 - m) sin 2psi - m^2/2 sin 4psi + O(e^6, e^4 h/a).
    psi = np.radians(_geocentric_lat(pos))
    m = E2 / (2.0 - E2)
    predicted = (E2 / 2.0 - m) * np.sin(2 * psi) - m**2 / 2.0 * np.sin(4 * psi)
    err_lat = np.radians(lat_s - lat)
    assert np.abs(err_lat - predicted).max() < 2e-7  # e^4 h/a ~ 7e-8, e^6 ~ 3e-7 / 3
    # Bound: |e^2/2 - m| + m^2/2 = 3/8 e^4 + O(e^6).
    assert np.abs(err_lat).max() < 3.0 / 8.0 * E2**2
    assert np.abs(err_lat).max() * A > 90.0  # the first-order formula is really ~93 m off

    # Height: the surface radius a (1 - e^2/2 sin^2 phi) of (52) is off by O(a e^4); at the
    # pole exactly b - a (1 - e^2 / 2) (= -a e^4/8 + ...), the largest value.
    err_h = h_s - h
    pole_error = B - A * (1.0 - E2 / 2.0)
    assert np.abs(err_h).max() <= abs(pole_error) + 0.5
    at_pole = np.abs(lat) == 90.0
    np.testing.assert_allclose(err_h[at_pole], pole_error, atol=1e-6)
    np.testing.assert_allclose(lat_s[at_pole], lat[at_pole], atol=0)


def test_geodetic_source_exact_on_equator_and_centre_is_nan():
    pos = _ecef(0.0, [0.0, 45.0, -120.0], [-3000.0, 0.0, 500.0])
    lat_s, lon_s, h_s = geodetic_from_ecef_source(pos, a=A, f=F)
    np.testing.assert_array_equal(lat_s, 0.0)
    np.testing.assert_allclose(lon_s, [0.0, 45.0, -120.0], atol=1e-12)
    np.testing.assert_allclose(h_s, [-3000.0, 0.0, 500.0], atol=1e-8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        centre = geodetic_from_ecef_source([0.0, 0.0, 0.0], a=A, f=F)
    assert all(np.isnan(v) for v in centre)


def test_geodetic_source_shapes_and_bad_shape():
    pos = np.broadcast_to(_ecef(10.0, 20.0, 0.0), (2, 5, 3))
    lat_s, _, h_s = geodetic_from_ecef_source(pos, a=A, f=F)
    assert lat_s.shape == h_s.shape == (2, 5)
    with pytest.raises(ValueError, match="pos_e must have shape"):
        geodetic_from_ecef_source(np.zeros((4, 2)), a=A, f=F)


# ---------------------------------------------------------------- (42), (43) local velocity


def test_vel_enu_matches_karney_rotation():
    rng = np.random.default_rng(22)
    n = 400
    lat = np.r_[rng.uniform(-90, 90, n), 90.0, -90.0]
    lon = np.r_[rng.uniform(-180, 180, n), 33.0, -150.0]
    vel_e = rng.normal(0.0, 2.0, (lat.size, 3))
    got = vel_enu_from_ecef(vel_e, lat, lon)
    for k in range(lat.size):
        m = np.array(ECEF.forward(lat[k], lon[k], 0.0, M=True).M).reshape(3, 3)
        np.testing.assert_allclose(got[k], m.T @ vel_e[k], atol=1e-14)


def test_enu_axes_from_up_is_the_ned_triad_and_handles_pole():
    rng = np.random.default_rng(23)
    lat = rng.uniform(-89.999, 89.999, 300)
    lon = rng.uniform(-180, 180, 300)
    rot = rot_e_ned(lat, lon)
    axes = enu_axes_from_up(-rot[..., :, 2])
    np.testing.assert_allclose(axes[..., :, 0], rot[..., :, 1], atol=1e-15)
    np.testing.assert_allclose(axes[..., :, 1], rot[..., :, 0], atol=1e-14)
    # E = Z x r / |Z x r|, the source's (43), away from the pole.
    z_cross_r = np.cross([0.0, 0.0, 1.0], axes[..., :, 2])
    z_cross_r /= np.linalg.norm(z_cross_r, axis=-1, keepdims=True)
    np.testing.assert_allclose(axes[..., :, 0], z_cross_r, atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pole = enu_axes_from_up([[0.0, 0.0, 1.0], [0.0, 0.0, -2.0]])
    np.testing.assert_array_equal(pole[0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_array_equal(pole[1][:, 2], [0, 0, -1])
    np.testing.assert_allclose(pole[1] @ pole[1].T, np.eye(3), atol=0)


def test_track_angles_against_geodesic_finite_difference():
    # Independent route: move +-dt along the ECEF velocity, convert both points with Karney's
    # exact reverse, and read course and flight path from the geodesic between them. Central
    # differences cancel the first-order curvature terms (error O((d/R)^2), d ~ 100 m).
    rng = np.random.default_rng(24)
    n = 150
    lat = rng.uniform(-85, 85, n)
    lon = rng.uniform(-180, 180, n)
    h = rng.uniform(-6000, 10000, n)
    vel_ned = np.c_[rng.normal(0, 1.5, (n, 2)), rng.normal(0, 0.5, n)]
    vel_e = np.einsum("nij,nj->ni", rot_e_ned(lat, lon), vel_ned)
    angles = track_angles(vel_enu_from_ecef(vel_e, lat, lon))
    pos = _ecef(lat, lon, h)
    dt = 50.0
    worst = 0.0
    lat_m, lon_m, h_m = _geodetic(pos - vel_e * dt)
    lat_p, lon_p, h_p = _geodetic(pos + vel_e * dt)
    for k in range(n):
        line = GEOD.InverseLine(lat_m[k], lon_m[k], lat_p[k], lon_p[k])
        mid = line.Position(line.s13 / 2.0)
        # At height h the north and east displacements are (M + h) / M and (N + h) / N times
        # those of the foot point on the ellipsoid, which the geodesic measures.
        s_lat = np.sin(np.radians(lat[k]))
        w = np.sqrt(1.0 - E2 * s_lat**2)
        m_rad, n_rad = A * (1 - E2) / w**3, A / w
        az = np.radians(mid["azi2"])
        d_north = line.s13 * np.cos(az) * (m_rad + h[k]) / m_rad
        d_east = line.s13 * np.sin(az) * (n_rad + h[k]) / n_rad
        course_ref = np.degrees(np.arctan2(d_east, d_north))
        fp_ref = np.degrees(np.arctan2(h_p[k] - h_m[k], np.hypot(d_north, d_east)))
        assert abs(_angle_diff(angles.course[k], course_ref)) < 1e-6, (k, course_ref)
        assert abs(angles.flight_path[k] - fp_ref) < 1e-6, (k, fp_ref)
        worst = max(
            worst,
            abs(_angle_diff(angles.course[k], course_ref)),
            abs(angles.flight_path[k] - fp_ref),
        )
    print(f"course / flight path vs geodesic finite difference: {worst:.1e} deg")
    np.testing.assert_allclose(angles.speed, np.linalg.norm(vel_e, axis=-1), rtol=1e-14)
    np.testing.assert_allclose(
        angles.horizontal_speed, np.hypot(vel_ned[:, 0], vel_ned[:, 1]), rtol=1e-13
    )


def test_track_angles_singular_cases():
    vel = np.array(
        [
            [0.0, 0.0, 1.5],
            [0.0, 0.0, -0.2],
            [0.0, 0.0, 0.0],
            [1e-9, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = track_angles(vel)
    np.testing.assert_array_equal(np.isnan(out.course), [True, True, True, True, False, False])
    np.testing.assert_array_equal(out.flight_path[:2], [90.0, -90.0])
    assert np.isnan(out.flight_path[2]) and np.isnan(out.flight_path[3])
    np.testing.assert_array_equal(out.course[4:], [270.0, 180.0])
    assert track_angles(vel, speed_tol=1e-12).course[3] == 90.0


# ---------------------------------------------------------------- (44), (45) attitude


def test_euler_from_rot_be_recovers_known_angles():
    rng = np.random.default_rng(25)
    n = 2000
    lat = np.r_[rng.uniform(-90, 90, n - 4), 90.0, -90.0, 90.0, 0.0]
    lon = rng.uniform(-180, 180, n)
    roll = rng.uniform(-180, 180, n)
    pitch = rng.uniform(-89.5, 89.5, n)
    heading = rng.uniform(0, 360, n)
    rot_nb = Rotation.from_euler("ZYX", np.c_[heading, pitch, roll], degrees=True).as_matrix()
    rot_be = np.swapaxes(rot_e_ned(lat, lon) @ rot_nb, -1, -2)  # the source's A_{o/E}
    r, p, h = euler_from_rot_be(rot_be, lat, lon)
    assert np.abs(_angle_diff(r, roll)).max() < 1e-9
    assert np.abs(p - pitch).max() < 1e-9
    assert np.abs(_angle_diff(h, heading)).max() < 1e-9
    assert np.all((h >= 0) & (h < 360))
    # The same formulas in NED coordinates give the same angles.
    r2, p2, h2 = euler_from_rot_nb(rot_nb)
    assert np.abs(_angle_diff(r2, r)).max() < 1e-9
    assert np.abs(_angle_diff(h2, h)).max() < 1e-9
    assert np.abs(p2 - p).max() < 1e-9


@pytest.mark.parametrize("pitch", [90.0, -90.0])
def test_euler_from_rot_be_singular_pitch(pitch):
    rng = np.random.default_rng(26)
    n = 100
    lat = np.r_[rng.uniform(-90, 90, n - 1), 90.0]
    lon = rng.uniform(-180, 180, n)
    rot_nb = rot_nb_from_euler(rng.uniform(-180, 180, n), pitch, rng.uniform(0, 360, n))
    rot_be = np.swapaxes(rot_e_ned(lat, lon) @ rot_nb, -1, -2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r, p, h = euler_from_rot_be(rot_be, lat, lon)
    np.testing.assert_array_equal(r, 0.0)
    np.testing.assert_allclose(p, pitch, atol=1e-6)
    np.testing.assert_allclose(rot_nb_from_euler(r, p, h), rot_nb, atol=1e-12)


# ---------------------------------------------------------------- (46), (47) control angles


def _wind_frame_attitude(rng, n, *, attack, sideslip):
    """Body-to-NED rotations and NED velocities from known course, flight path, speed roll
    (bank about the velocity), attack and sideslip: R_nb = R_nw R_wb with
    R_nw = Rz(course) Ry(flight path) Rx(bank) and R_bw = Ry(-attack) Rz(sideslip), so that the
    body velocity is V (cos a cos b, sin b, sin a cos b)."""
    course = rng.uniform(0, 360, n)
    flight_path = rng.uniform(-60, 60, n)
    bank = rng.uniform(-170, 170, n)
    speed = rng.uniform(0.3, 3.0, n)
    r_nw = Rotation.from_euler("ZYX", np.c_[course, flight_path, bank], degrees=True)
    r_bw = Rotation.from_euler("YZ", np.c_[-attack, sideslip], degrees=True)
    rot_nb = (r_nw * r_bw.inv()).as_matrix()
    vel_n = r_nw.apply(np.c_[speed, np.zeros(n), np.zeros(n)])
    vel_enu = np.c_[vel_n[:, 1], vel_n[:, 0], -vel_n[:, 2]]
    return rot_nb, vel_enu, course, flight_path, bank


def test_attack_and_sideslip_from_known_angles():
    rng = np.random.default_rng(27)
    n = 1000
    attack = rng.uniform(-80, 80, n)
    sideslip = rng.uniform(-80, 80, n)
    rot_nb, vel_enu, course, flight_path, _ = _wind_frame_attitude(
        rng, n, attack=attack, sideslip=sideslip
    )
    out = body_velocity_angles(vel_enu, rot_nb)
    assert np.abs(out.attack - attack).max() < 1e-9
    assert np.abs(out.sideslip - sideslip).max() < 1e-9
    track = track_angles(vel_enu)
    assert np.abs(_angle_diff(track.course, course)).max() < 1e-9
    assert np.abs(track.flight_path - flight_path).max() < 1e-9


@pytest.mark.parametrize("which", ["attack", "sideslip"])
def test_speed_roll_is_bank_about_velocity(which):
    # With one of attack, sideslip zero, body -z stays in the wind x-z plane rotated by the
    # bank, so the source's speed roll is exactly the bank angle.
    rng = np.random.default_rng(28)
    n = 1000
    angle = rng.uniform(-80, 80, n)
    zero = np.zeros(n)
    kwargs = (
        {"attack": angle, "sideslip": zero}
        if which == "attack"
        else {"attack": zero, "sideslip": angle}
    )
    rot_nb, vel_enu, _, _, bank = _wind_frame_attitude(rng, n, **kwargs)
    out = body_velocity_angles(vel_enu, rot_nb)
    assert np.abs(_angle_diff(out.speed_roll, bank)).max() < 1e-9


def test_velocity_along_body_axis_and_level_drift():
    rng = np.random.default_rng(29)
    n = 500
    roll = rng.uniform(-170, 170, n)
    pitch = rng.uniform(-80, 80, n)
    heading = rng.uniform(0, 360, n)
    rot_nb = rot_nb_from_euler(roll, pitch, heading)
    vel_n = 1.7 * rot_nb[..., :, 0]
    vel_enu = np.c_[vel_n[:, 1], vel_n[:, 0], -vel_n[:, 2]]
    out = body_velocity_angles(vel_enu, rot_nb)
    assert np.abs(out.attack).max() < 1e-9 and np.abs(out.sideslip).max() < 1e-9
    assert np.abs(_angle_diff(out.speed_roll, roll)).max() < 1e-9
    assert np.abs(out.drift).max() < 1e-9
    assert np.abs(track_angles(vel_enu).flight_path - pitch).max() < 1e-9

    # Level vehicle, horizontal velocity: sideslip is the drift angle course - heading.
    drift = rng.uniform(-85, 85, n)
    rot_level = rot_nb_from_euler(0.0, 0.0, heading)
    course = np.radians(heading + drift)
    vel_level = np.c_[np.sin(course), np.cos(course), np.zeros(n)]
    out = body_velocity_angles(vel_level, rot_level)
    assert np.abs(out.drift - drift).max() < 1e-9
    assert np.abs(out.sideslip - drift).max() < 1e-9
    assert np.all((out.drift >= -180) & (out.drift < 180))


def test_body_velocity_angles_singular_cases():
    rot = rot_nb_from_euler(
        [0.0, 10.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 90.0, 0.0], [30.0, 40.0, 50.0, 60.0, 0.0]
    )
    vel = np.array(
        [
            [0.0, 0.0, 0.0],  # rest: everything NaN
            [0.0, 0.0, 1.0],  # vertical: course, drift, speed roll NaN
            [0.0, 0.0, -1.0],  # vertical, along body +z (level vehicle)
            [0.0, 0.0, 1.0],  # vertical along body x (pitch 90)
            [1.0, 0.0, 0.0],
        ]
    )  # east, along body y of a level vehicle heading north
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = body_velocity_angles(vel, rot)
    assert np.all(np.isnan(out.speed_roll[:4])) and np.all(np.isnan(out.drift[:4]))
    assert np.isnan(out.attack[0]) and np.isnan(out.sideslip[0])
    assert np.isfinite(out.attack[1])
    # Along body z: attack +90 (velocity straight "down" in the body), no sideslip.
    np.testing.assert_allclose([out.attack[2], out.sideslip[2]], [90.0, 0.0], atol=1e-12)
    np.testing.assert_allclose([out.attack[3], out.sideslip[3]], 0.0, atol=1e-12)
    # Along body y: sideslip 90, attack undefined; the speed roll is 0 and drift 90.
    assert np.isnan(out.attack[4])
    np.testing.assert_allclose(
        [out.sideslip[4], out.speed_roll[4], out.drift[4]], [90, 0, 90], atol=1e-12
    )


# ---------------------------------------------------------------- (48)-(53) guidance


def _random_pairs(rng, n, *, h_range=(0.0, 0.0)):
    lat1, lat2 = rng.uniform(-89, 89, (2, n))
    lon1, lon2 = rng.uniform(-180, 180, (2, n))
    h1, h2 = rng.uniform(*h_range, (2, n))
    return lat1, lon1, h1, lat2, lon2, h2


def test_guidance_matches_spherical_trigonometry():
    # Exact on the sphere: the same geocentric directions in pygeodesy's spherical formulas.
    rng = np.random.default_rng(30)
    n = 400
    lat1, lon1, h1, lat2, lon2, h2 = _random_pairs(rng, n, h_range=(-6000.0, 100.0))
    pos = _ecef(lat1, lon1, h1)
    pos_t = _ecef(lat2, lon2, h2)
    vel_e = rng.normal(0, 1, (n, 3))
    out = guidance_to_target(pos, vel_e, lat2, lon2, h2, a=A, f=F)
    gc1, gc2 = _geocentric_lat(pos), _geocentric_lat(pos_t)
    far = 0
    for k in range(n):
        p = sph.LatLon(gc1[k], lon1[k])
        q = sph.LatLon(gc2[k], lon2[k])
        s_ref = p.distanceTo(q, radius=R3)
        assert abs(out.range[k] - s_ref) < 1e-6 + 1e-12 * s_ref
        if s_ref < 0.999 * np.pi * R3:
            assert abs(_angle_diff(out.bearing[k], p.initialBearingTo(q))) < 1e-8
        far += s_ref > 0.5 * np.pi * R3
    assert far > 50  # central angles beyond 90 deg, where the source's plain arctg fails


def test_guidance_range_within_derived_sphere_ellipsoid_bounds():
    # The radial map ellipsoid -> sphere of radius R3 scales any surface element by
    # R3 sin(angle to the radius) / |P| in [R3 cos(delta_max) / a, R3 / b]; the great circle
    # and the geodesic are the shortest paths, so k_min d <= s <= k_max d.
    rng = np.random.default_rng(31)
    n = 400
    lat1, lon1, h1, lat2, lon2, h2 = _random_pairs(rng, n)
    out = guidance_to_target(_ecef(lat1, lon1, h1), np.ones((n, 3)), lat2, lon2, h2, a=A, f=F)
    d = np.array([GEOD.Inverse(lat1[k], lon1[k], lat2[k], lon2[k])["s12"] for k in range(n)])
    ratio = out.range / d
    k_min, k_max = R3 * np.cos(DELTA_MAX) / A, R3 / B
    assert np.all(ratio >= k_min) and np.all(ratio <= k_max)
    # The bound is nearly attained: east-west near the equator, north-south near the poles.
    assert ratio.min() < 0.9990 and ratio.max() > 1.0015


def test_guidance_bearing_and_turn_against_ellipsoidal_geodesic():
    # Bearing: the radial map is conformal up to delta^2 / 4 (tan chi' = tan chi / cos delta),
    # and the geocentric great circle's image bends away from the geodesic at a relative
    # curvature O(e^2 / R), which turns the initial azimuth by about e^2 d / (4 R) (measured);
    # tolerance delta_max^2 / 4 + e^2 d / (2 R) for d <= 1000 km.
    rng = np.random.default_rng(32)
    n = 300
    lat1 = rng.uniform(-88, 88, n)
    lon1 = rng.uniform(-180, 180, n)
    azi = rng.uniform(0, 360, n)
    dist = 10.0 ** rng.uniform(2, 6, n)
    lat2, lon2 = np.array(
        [
            [(r := GEOD.Direct(la, lo, az, s))["lat2"], r["lon2"]]
            for la, lo, az, s in zip(lat1, lon1, azi, dist, strict=True)
        ]
    ).T
    # Horizontal (geodetic) velocity with a random course chi.
    chi = rng.uniform(0, 360, n)
    vel_n = np.c_[np.cos(np.radians(chi)), np.sin(np.radians(chi)), np.zeros(n)]
    vel_e = np.einsum("nij,nj->ni", rot_e_ned(lat1, lon1), vel_n)
    out = guidance_to_target(_ecef(lat1, lon1, 0.0), vel_e, lat2, lon2, a=A, f=F)
    tol = DELTA_MAX**2 / 4.0 + E2 * dist / (2.0 * R3)
    assert np.all(np.abs(np.radians(_angle_diff(out.bearing, azi))) <= tol)
    # Turn angle: Phi = (course of the velocity projected on the geocentric horizontal) -
    # bearing, and that projection moves the course by at most delta^2 / 4.
    err_turn = np.radians(_angle_diff(out.turn, _angle_diff(chi, out.bearing)))
    assert np.abs(err_turn).max() <= DELTA_MAX**2 / 4.0 * 1.001
    assert np.all((out.turn >= -180) & (out.turn < 180))


def test_guidance_singular_cases():
    lat0, lon0 = 35.0, 140.0
    pos = _ecef(lat0, lon0, -300.0)[0]
    vel = rot_e_ned(lat0, lon0) @ np.array([1.0, 0.0, 0.0])
    # Geocentric antipode of the vehicle's direction, as a geodetic point.
    anti_lat, anti_lon, anti_h = _geodetic(-pos / np.linalg.norm(pos) * A)
    targets_lat = np.array([lat0, anti_lat[0], lat0 + 1.0, lat0])
    targets_lon = np.array([lon0, anti_lon[0], lon0, lon0 + 180.0])
    targets_h = np.array([-300.0, anti_h[0], 0.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = guidance_to_target(pos, vel, targets_lat, targets_lon, targets_h, a=A, f=F)
        still = guidance_to_target(pos, np.zeros(3), lat0 + 1.0, lon0, a=A, f=F)
        vertical = guidance_to_target(pos, pos, lat0 + 1.0, lon0, a=A, f=F)
    # Same point: range 0 and no direction.
    assert out.range[0] < 1e-6 and np.isnan(out.turn[0]) and np.isnan(out.bearing[0])
    # Antipode: range pi R3 and no unique plane of travel.
    assert abs(out.range[1] - np.pi * R3) < 1e-3 and np.isnan(out.turn[1])
    # Target due north, velocity north: no turn.
    assert abs(out.turn[2]) < 1e-9 and abs(out.bearing[2]) < 1e-9
    # Across the pole (lon + 180): beyond 90 deg of central angle, bearing 0 (over the pole).
    assert out.range[3] > 0.5 * np.pi * R3 and abs(_angle_diff(out.bearing[3], 0.0)) < 1e-9
    # No velocity, or purely vertical velocity: no turn angle, range still defined.
    assert np.isnan(still.turn) and np.isnan(vertical.turn)
    assert still.range == pytest.approx(out.range[2]) and np.isfinite(vertical.bearing)


def test_guidance_from_the_pole():
    pos = _ecef(90.0, 0.0, -100.0)[0]
    vel = np.array([1.0, 0.0, 0.0])  # along +x: south along the meridian lon = 0 ... and beyond
    out = guidance_to_target(pos, vel, [80.0, 80.0], [0.0, 90.0], a=A, f=F)
    # At the pole the axes are those of the meridian atan2(+0, +0) = 0: "north" points along
    # lon = 180, so the target on lon 0 bears 180 and the one on lon 90 bears 90.
    np.testing.assert_allclose(out.bearing, [180.0, 90.0], atol=1e-9)
    np.testing.assert_allclose(out.turn, [0.0, 90.0], atol=1e-9)


def test_inputs_not_modified():
    rng = np.random.default_rng(33)
    pos = _ecef(rng.uniform(-80, 80, 5), rng.uniform(-180, 180, 5), 0.0)
    vel = rng.normal(size=(5, 3))
    rot = rot_nb_from_euler(*rng.uniform(-80, 80, (3, 5)))
    copies = [pos.copy(), vel.copy(), rot.copy()]
    geodetic_from_ecef_source(pos, a=A, f=F)
    guidance_to_target(pos, vel, 10.0, 20.0, a=A, f=F)
    body_velocity_angles(vel, rot)
    euler_from_rot_be(rot, 10.0, 20.0)
    for original, copy in zip([pos, vel, rot], copies, strict=True):
        np.testing.assert_array_equal(original, copy)


def test_consistent_with_project_geodesy():
    # The project's exact conversion and ENU rotation (vgrav.factors.earth.geodesy) as a second
    # reference: the same first-order errors as against Karney, identical local velocity.
    from vgrav.factors.earth.ellipsoids import get_ellipsoid
    from vgrav.factors.earth.geodesy import ecef_to_enu, ecef_to_geodetic, enu_to_ecef_matrix

    ell = get_ellipsoid("PZ-90.11")
    rng = np.random.default_rng(34)
    n = 500
    lat = rng.uniform(-90, 90, n)
    lon = rng.uniform(-180, 180, n)
    pos = _ecef(lat, lon, rng.uniform(-6000, 10000, n))
    lat_x, lon_x, h_x = ecef_to_geodetic(pos, ell)
    lat_s, lon_s, h_s = geodetic_from_ecef_source(pos, a=ell.a, f=ell.f)
    assert np.abs(np.radians(lat_s - lat_x)).max() < 3.0 / 8.0 * ell.e2**2
    assert np.abs(h_s - h_x).max() < ell.a * ell.e2**2 / 8.0 + 0.5
    assert np.abs(_angle_diff(lon_s, lon_x)).max() < 1e-12
    vel_e = rng.normal(size=(n, 3))
    np.testing.assert_allclose(
        vel_enu_from_ecef(vel_e, lat, lon), ecef_to_enu(vel_e, lat, lon), atol=1e-14
    )
    rot_en = enu_to_ecef_matrix(lat, lon)
    rot = rot_e_ned(lat, lon)
    np.testing.assert_allclose(rot[..., :, 0], rot_en[..., :, 1], atol=1e-15)
    np.testing.assert_allclose(rot[..., :, 1], rot_en[..., :, 0], atol=1e-15)
    np.testing.assert_allclose(rot[..., :, 2], -rot_en[..., :, 2], atol=1e-15)
