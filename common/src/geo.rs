//! WGS-84 geodesy: LLH ↔ ECEF ↔ local NED (tangent and curvilinear), normal gravity, Earth
//! radii, Earth and transport rate, attitude helpers.
//!
//! Sources:
//! - NIMA TR8350.2, *Department of Defense World Geodetic System 1984*, 3rd ed. (2000):
//!   defining constants (Table 3.1), Somigliana normal gravity (Eq. 4-1) and its height
//!   expansion (Eq. 4-3).
//! - J. Zhu, "Conversion of Earth-centered Earth-fixed coordinates to geodetic
//!   coordinates", IEEE Trans. AES 30(3), 1994 (closed-form ECEF → LLH; the Heikkinen form).
//! - P. D. Groves, *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
//!   Systems*, 2nd ed., 2013: Earth rate (eq. 5.41), transport rate (eq. 5.44), curvilinear
//!   position (eqs. 2.119, 5.56).
//! - Euler angles are the aerospace Z-Y-X sequence (yaw ψ, pitch θ, roll φ), quaternion
//!   `[w, x, y, z]` rotating body FRD vectors into NED (Titterton & Weston, *Strapdown
//!   Inertial Navigation Technology*, 2nd ed., §3.6).
//!
//! All functions are `no_std` (they use `libm`) and never panic.

use libm::{atan2, cos, sin, sqrt};

/// WGS-84 semi-major axis a, m.
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS-84 flattening f.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// WGS-84 semi-minor axis b = a(1 − f), m.
pub const WGS84_B: f64 = WGS84_A * (1.0 - WGS84_F);
/// First eccentricity squared e² = f(2 − f).
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// Earth rotation rate ω_ie, rad/s.
pub const EARTH_RATE_RAD_S: f64 = 7.292_115e-5;
/// Geocentric gravitational constant GM, m³/s².
pub const WGS84_GM: f64 = 3.986_004_418e14;
/// Normal gravity at the equator γ_e, m/s² (TR8350.2 Table 3.4).
pub const GAMMA_EQUATOR: f64 = 9.780_325_335_9;
/// Somigliana constant k = (b γ_p − a γ_e) / (a γ_e).
pub const SOMIGLIANA_K: f64 = 0.001_931_852_652_41;
/// m = ω² a² b / GM.
pub const WGS84_M: f64 = 0.003_449_786_506_84;
/// Standard gravity g₀ (for units of g), m/s².
pub const STANDARD_GRAVITY: f64 = 9.806_65;

/// Degrees to radians.
pub fn deg2rad(d: f64) -> f64 {
    d * (core::f64::consts::PI / 180.0)
}

/// Radians to degrees.
pub fn rad2deg(r: f64) -> f64 {
    r * (180.0 / core::f64::consts::PI)
}

/// Wrap an angle in radians to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    use core::f64::consts::{PI, TAU};
    if !a.is_finite() {
        return a;
    }
    let mut x = libm::fmod(a + PI, TAU);
    if x < 0.0 {
        x += TAU;
    }
    let r = x - PI;
    if r <= -PI {
        r + TAU
    } else {
        r
    }
}

/// Wrap an angle in degrees to [0, 360).
pub fn wrap_360(d: f64) -> f64 {
    if !d.is_finite() {
        return d;
    }
    let x = libm::fmod(d, 360.0);
    let x = if x < 0.0 { x + 360.0 } else { x };
    if x >= 360.0 {
        0.0
    } else {
        x
    }
}

/// Wrap an angle in degrees to (−180, 180].
pub fn wrap_180(d: f64) -> f64 {
    let x = wrap_360(d);
    if x > 180.0 {
        x - 360.0
    } else {
        x
    }
}

/// Meridian radius of curvature R_M(φ), m.
pub fn meridian_radius(lat_rad: f64) -> f64 {
    let s = sin(lat_rad);
    let d = 1.0 - WGS84_E2 * s * s;
    WGS84_A * (1.0 - WGS84_E2) / (d * sqrt(d))
}

/// Prime-vertical (transverse) radius of curvature R_N(φ), m.
pub fn prime_vertical_radius(lat_rad: f64) -> f64 {
    let s = sin(lat_rad);
    WGS84_A / sqrt(1.0 - WGS84_E2 * s * s)
}

/// Normal gravity magnitude at geodetic latitude `lat_rad` and ellipsoidal height `h_m`,
/// m/s². Somigliana's closed formula (TR8350.2 Eq. 4-1) with the second-order height
/// expansion (Eq. 4-3); accurate to a few µm/s² below 20 km.
pub fn normal_gravity(lat_rad: f64, h_m: f64) -> f64 {
    let s2 = {
        let s = sin(lat_rad);
        s * s
    };
    let g0 = GAMMA_EQUATOR * (1.0 + SOMIGLIANA_K * s2) / sqrt(1.0 - WGS84_E2 * s2);
    g0 * (1.0 - 2.0 / WGS84_A * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h_m
        + 3.0 / (WGS84_A * WGS84_A) * h_m * h_m)
}

/// Earth rotation rate resolved in local NED at geodetic latitude `lat_rad`, rad/s:
/// `ω_ie^n = ω_ie [cos φ, 0, −sin φ]` (Groves 2013, *Principles of GNSS, Inertial, and
/// Multisensor Integrated Navigation Systems*, 2nd ed., eq. 5.41).
pub fn earth_rate_ned(lat_rad: f64) -> [f64; 3] {
    [
        EARTH_RATE_RAD_S * cos(lat_rad),
        0.0,
        -EARTH_RATE_RAD_S * sin(lat_rad),
    ]
}

/// Transport rate of the local NED frame over the ellipsoid at latitude `lat_rad`,
/// ellipsoidal height `h_m` and NED velocity `v_ned_mps`, rad/s:
/// `ω_en^n = [v_E/(R_E+h), −v_N/(R_N+h), −v_E tan φ/(R_E+h)]` with `R_N` the meridian
/// and `R_E` the prime-vertical radius (Groves 2013, eq. 5.44).
pub fn transport_rate_ned(lat_rad: f64, h_m: f64, v_ned_mps: [f64; 3]) -> [f64; 3] {
    let re = prime_vertical_radius(lat_rad) + h_m;
    let rn = meridian_radius(lat_rad) + h_m;
    [
        v_ned_mps[1] / re,
        -v_ned_mps[0] / rn,
        -v_ned_mps[1] * libm::tan(lat_rad) / re,
    ]
}

/// Curvilinear local NED coordinates about an origin, the position frame of a
/// local-level navigation filter: `N = Δφ (R_N + h₀)`, `E = Δλ (R_E + h₀) cos φ₀`,
/// `D = −Δh` (Groves 2013, eq. 2.119, with the radii frozen at the origin). Unlike
/// [`LocalNed`] (a tangent plane) the down axis follows the local vertical everywhere,
/// so gravity stays along D; the forward and inverse maps are exact inverses of each
/// other and only the metric is approximated (scale error below 0.1 % within 10 km —
/// [`CurvilinearNed::ne_scale`] gives the exact scale for position integration).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CurvilinearNed {
    lat0_rad: f64,
    lon0_rad: f64,
    h0_m: f64,
    /// R_N(φ₀) + h₀, m.
    rn: f64,
    /// (R_E(φ₀) + h₀) cos φ₀, m (at least 1 m, so the poles do not divide by zero).
    re_cos: f64,
}

impl CurvilinearNed {
    /// Frame with origin at (`lat_deg`, `lon_deg`, ellipsoidal `h_m`).
    pub fn new(lat_deg: f64, lon_deg: f64, h_m: f64) -> Self {
        let lat = deg2rad(lat_deg);
        let re_cos = (prime_vertical_radius(lat) + h_m) * cos(lat);
        Self {
            lat0_rad: lat,
            lon0_rad: deg2rad(lon_deg),
            h0_m: h_m,
            rn: meridian_radius(lat) + h_m,
            re_cos: if re_cos > 1.0 { re_cos } else { 1.0 },
        }
    }
    /// Origin latitude, rad.
    pub fn lat0_rad(&self) -> f64 {
        self.lat0_rad
    }
    /// Origin longitude, rad.
    pub fn lon0_rad(&self) -> f64 {
        self.lon0_rad
    }
    /// Origin ellipsoidal height, m.
    pub fn h0_m(&self) -> f64 {
        self.h0_m
    }
    /// LLH (degrees, m) → curvilinear NED (m); the longitude difference is wrapped.
    pub fn to_ned(&self, lat_deg: f64, lon_deg: f64, h_m: f64) -> [f64; 3] {
        use core::f64::consts::{PI, TAU};
        let mut dlon = deg2rad(lon_deg) - self.lon0_rad;
        if dlon > PI {
            dlon -= TAU;
        } else if dlon < -PI {
            dlon += TAU;
        }
        [
            (deg2rad(lat_deg) - self.lat0_rad) * self.rn,
            dlon * self.re_cos,
            -(h_m - self.h0_m),
        ]
    }
    /// Curvilinear NED (m) → (lat_deg, lon_deg in (−180, 180], h_m).
    pub fn to_llh(&self, ned: [f64; 3]) -> (f64, f64, f64) {
        let lat = rad2deg(self.lat0_rad + ned[0] / self.rn).clamp(-90.0, 90.0);
        let mut lon = rad2deg(self.lon0_rad + ned[1] / self.re_cos);
        if lon > 180.0 {
            lon -= 360.0;
        } else if lon < -180.0 {
            lon += 360.0;
        }
        (lat, lon, self.h0_m - ned[2])
    }
    /// Geodetic latitude at a local north coordinate, rad.
    pub fn lat_at(&self, north_m: f64) -> f64 {
        self.lat0_rad + north_m / self.rn
    }
    /// Local N and E coordinate change per metre travelled north and east at a local
    /// position (the curvilinear position rate of Groves 2013, eq. 5.56,
    /// `φ̇ = v_N/(R_N + h)`, `λ̇ = v_E/((R_E + h) cos φ)`, in the origin's scaled metres).
    pub fn ne_scale(&self, ned: [f64; 3]) -> (f64, f64) {
        let lat = self.lat_at(ned[0]);
        let h = self.h0_m - ned[2];
        let s = sin(lat);
        let d = 1.0 - WGS84_E2 * s * s;
        let sd = sqrt(d);
        let rn = WGS84_A * (1.0 - WGS84_E2) / (d * sd) + h;
        let re_cos = (WGS84_A / sd + h) * cos(lat);
        let re_cos = if re_cos > 1.0 { re_cos } else { 1.0 };
        (self.rn / rn, self.re_cos / re_cos)
    }
}

/// Geodetic (latitude rad, longitude rad, height m) to ECEF, m.
pub fn llh_to_ecef(lat_rad: f64, lon_rad: f64, h_m: f64) -> [f64; 3] {
    let n = prime_vertical_radius(lat_rad);
    let (sl, cl) = (sin(lat_rad), cos(lat_rad));
    let (so, co) = (sin(lon_rad), cos(lon_rad));
    [
        (n + h_m) * cl * co,
        (n + h_m) * cl * so,
        (n * (1.0 - WGS84_E2) + h_m) * sl,
    ]
}

/// ECEF (m) to geodetic (latitude rad, longitude rad, height m), closed form of
/// Zhu (1994) / Heikkinen (1982); sub-millimetre everywhere outside the Earth's core.
pub fn ecef_to_llh(ecef: [f64; 3]) -> (f64, f64, f64) {
    let [x, y, z] = ecef;
    let a = WGS84_A;
    let b = WGS84_B;
    let e2 = WGS84_E2;
    let ep2 = (a * a - b * b) / (b * b);
    let p = sqrt(x * x + y * y);
    let lon = atan2(y, x);
    if p < 1e-9 {
        // On the polar axis.
        let lat = if z >= 0.0 {
            core::f64::consts::FRAC_PI_2
        } else {
            -core::f64::consts::FRAC_PI_2
        };
        return (lat, 0.0, libm::fabs(z) - b);
    }
    let f = 54.0 * b * b * z * z;
    let g = p * p + (1.0 - e2) * z * z - e2 * (a * a - b * b);
    let c = e2 * e2 * f * p * p / (g * g * g);
    let s = libm::cbrt(1.0 + c + sqrt(c * c + 2.0 * c));
    let k = s + 1.0 + 1.0 / s;
    let pp = f / (3.0 * k * k * g * g);
    let q = sqrt(1.0 + 2.0 * e2 * e2 * pp);
    let r0 = -(pp * e2 * p) / (1.0 + q)
        + sqrt(
            (0.5 * a * a * (1.0 + 1.0 / q)
                - pp * (1.0 - e2) * z * z / (q * (1.0 + q))
                - 0.5 * pp * p * p)
                .max(0.0),
        );
    let t = p - e2 * r0;
    let u = sqrt(t * t + z * z);
    let v = sqrt(t * t + (1.0 - e2) * z * z);
    let z0 = b * b * z / (a * v);
    let h = u * (1.0 - b * b / (a * v));
    let lat = atan2(z + ep2 * z0, p);
    (lat, lon, h)
}

/// A local NED frame tangent to the ellipsoid at an origin; converts LLH (degrees) to and
/// from NED metres exactly (through ECEF), valid at any distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalNed {
    origin_ecef: [f64; 3],
    /// Rotation ECEF → NED, row-major.
    r: [[f64; 3]; 3],
    lat0_deg: f64,
    lon0_deg: f64,
    h0_m: f64,
}

impl LocalNed {
    /// Frame with origin at (`lat_deg`, `lon_deg`, `h_m`).
    pub fn new(lat_deg: f64, lon_deg: f64, h_m: f64) -> Self {
        let (la, lo) = (deg2rad(lat_deg), deg2rad(lon_deg));
        let (sl, cl, so, co) = (sin(la), cos(la), sin(lo), cos(lo));
        Self {
            origin_ecef: llh_to_ecef(la, lo, h_m),
            r: [
                [-sl * co, -sl * so, cl],
                [-so, co, 0.0],
                [-cl * co, -cl * so, -sl],
            ],
            lat0_deg: lat_deg,
            lon0_deg: lon_deg,
            h0_m: h_m,
        }
    }
    /// Origin (lat_deg, lon_deg, h_m).
    pub fn origin(&self) -> (f64, f64, f64) {
        (self.lat0_deg, self.lon0_deg, self.h0_m)
    }
    /// LLH (degrees, m) → NED (m).
    pub fn to_ned(&self, lat_deg: f64, lon_deg: f64, h_m: f64) -> [f64; 3] {
        let e = llh_to_ecef(deg2rad(lat_deg), deg2rad(lon_deg), h_m);
        let d = [
            e[0] - self.origin_ecef[0],
            e[1] - self.origin_ecef[1],
            e[2] - self.origin_ecef[2],
        ];
        let r = &self.r;
        [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ]
    }
    /// NED (m) → LLH (lat_deg, lon_deg, h_m).
    pub fn to_llh(&self, ned: [f64; 3]) -> (f64, f64, f64) {
        let r = &self.r;
        // ECEF = origin + Rᵀ · ned
        let e = [
            self.origin_ecef[0] + r[0][0] * ned[0] + r[1][0] * ned[1] + r[2][0] * ned[2],
            self.origin_ecef[1] + r[0][1] * ned[0] + r[1][1] * ned[1] + r[2][1] * ned[2],
            self.origin_ecef[2] + r[0][2] * ned[0] + r[1][2] * ned[1] + r[2][2] * ned[2],
        ];
        let (la, lo, h) = ecef_to_llh(e);
        (rad2deg(la), rad2deg(lo), h)
    }
}

/// Quaternion `[w, x, y, z]` (body FRD → NED) from Z-Y-X Euler angles in radians.
pub fn euler_to_quat(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (sin(roll * 0.5), cos(roll * 0.5));
    let (sp, cp) = (sin(pitch * 0.5), cos(pitch * 0.5));
    let (sy, cy) = (sin(yaw * 0.5), cos(yaw * 0.5));
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// Z-Y-X Euler angles (roll, pitch, yaw) in radians from a unit quaternion `[w, x, y, z]`;
/// yaw in (−π, π]. Pitch is clamped to ±π/2 at the singularity.
pub fn quat_to_euler(q: [f64; 4]) -> (f64, f64, f64) {
    let [w, x, y, z] = q;
    let roll = atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y));
    let sp = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0);
    let pitch = libm::asin(sp);
    let yaw = atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z));
    (roll, pitch, yaw)
}

/// Direction-cosine matrix (body FRD → NED, row-major) of a unit quaternion `[w, x, y, z]`
/// (Titterton & Weston Eq. 3.63).
pub fn quat_to_dcm(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Rotate a body-FRD vector into NED with quaternion `q` (`v_n = q ⊗ v_b ⊗ q*`).
pub fn quat_rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let r = quat_to_dcm(q);
    [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]
}

/// Rotate a NED vector into body FRD (inverse of [`quat_rotate`]).
pub fn quat_rotate_inv(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    quat_rotate([q[0], -q[1], -q[2], -q[3]], v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn normal_gravity_published_values() {
        // TR8350.2 Table 3.4: γ_e and γ_p.
        assert!(close(normal_gravity(0.0, 0.0), 9.780_325_335_9, 1e-9));
        assert!(close(
            normal_gravity(deg2rad(90.0), 0.0),
            9.832_184_937_8,
            1e-8
        ));
        // 45°: 9.806 197 77 m/s² (WGS-84 Somigliana; GRS-80's 9.806 199 2 differs by 1.4 µm/s²).
        assert!(close(
            normal_gravity(deg2rad(45.0), 0.0),
            9.806_197_77,
            1e-7
        ));
        // Free-air gradient ≈ −3.086 µm/s² per m.
        let d = normal_gravity(deg2rad(50.0), 1000.0) - normal_gravity(deg2rad(50.0), 0.0);
        assert!(close(d, -3.086e-3, 0.01e-3), "{d}");
    }

    #[test]
    fn ecef_known_points_and_round_trip() {
        let e = llh_to_ecef(0.0, 0.0, 0.0);
        assert!(close(e[0], WGS84_A, 1e-6) && close(e[1], 0.0, 1e-6) && close(e[2], 0.0, 1e-6));
        let p = llh_to_ecef(deg2rad(90.0), 0.0, 0.0);
        assert!(close(p[2], 6_356_752.314_245, 1e-5));
        for &(la, lo, h) in &[
            (50.1, 14.26, 380.0),
            (-33.9, 151.2, 10.0),
            (89.9, -170.0, 5000.0),
            (0.0, 180.0, -50.0),
            (-89.99, 0.5, 35_786_000.0),
        ] {
            let (la2, lo2, h2) = ecef_to_llh(llh_to_ecef(deg2rad(la), deg2rad(lo), h));
            assert!(close(rad2deg(la2), la, 1e-9), "{la} {la2}");
            assert!(close(wrap_180(rad2deg(lo2) - lo), 0.0, 1e-9));
            assert!(close(h2, h, 1e-3), "{h} {h2}");
        }
        let (la, _, h) = ecef_to_llh([0.0, 0.0, -WGS84_B - 10.0]);
        assert!(close(rad2deg(la), -90.0, 1e-12) && close(h, 10.0, 1e-6));
    }

    #[test]
    fn local_ned() {
        let f = LocalNed::new(50.0, 14.0, 300.0);
        let n = f.to_ned(50.0, 14.0, 300.0);
        assert!(n.iter().all(|x| x.abs() < 1e-6));
        // 1e-3° of latitude north at 50° is R_M·1e-3·π/180 ≈ 111.23 m.
        let n = f.to_ned(50.001, 14.0, 300.0);
        let expect = meridian_radius(deg2rad(50.0005)) * deg2rad(0.001);
        assert!(close(n[0], expect, 0.01), "{n:?}");
        assert!(n[1].abs() < 1e-6);
        // Up is −D.
        let n = f.to_ned(50.0, 14.0, 310.0);
        assert!(close(n[2], -10.0, 1e-6));
        let (la, lo, h) = f.to_llh([1234.5, -987.6, -55.0]);
        let back = f.to_ned(la, lo, h);
        assert!(close(back[0], 1234.5, 1e-6) && close(back[1], -987.6, 1e-6));
        assert!(close(back[2], -55.0, 1e-6));
    }

    #[test]
    fn earth_and_transport_rate() {
        let w = earth_rate_ned(deg2rad(50.0));
        assert!(close(w[0], 7.292_115e-5 * 0.642_787_609_686_539_3, 1e-15));
        assert!(w[1] == 0.0 && close(w[2], -7.292_115e-5 * 0.766_044_443_118_978, 1e-15));
        // Eastward 100 m/s at 50° N, h = 0: ω_N = v_E/(R_E), ω_D = −v_E tan φ / R_E.
        let lat = deg2rad(50.0);
        let t = transport_rate_ned(lat, 0.0, [0.0, 100.0, 0.0]);
        let re = prime_vertical_radius(lat);
        assert!(close(t[0], 100.0 / re, 1e-18) && t[1] == 0.0);
        assert!(close(t[2], -100.0 * libm::tan(lat) / re, 1e-18));
        let t = transport_rate_ned(lat, 1000.0, [50.0, 0.0, 0.0]);
        assert!(close(t[1], -50.0 / (meridian_radius(lat) + 1000.0), 1e-18));
    }

    #[test]
    fn curvilinear_ned() {
        let o = CurvilinearNed::new(50.0, 14.0, 400.0);
        let p = o.to_ned(50.01, 14.02, 450.0);
        // 0.01° of latitude ≈ 1112 m, 0.02° of longitude at 50° ≈ 1433 m.
        assert!(
            close(p[0], 1112.0, 5.0) && close(p[1], 1433.0, 5.0),
            "{p:?}"
        );
        assert!(close(p[2], -50.0, 1e-9));
        let (la, lo, h) = o.to_llh(p);
        assert!(close(la, 50.01, 1e-12) && close(lo, 14.02, 1e-12) && close(h, 450.0, 1e-9));
        // Near the origin the metric agrees with the exact tangent frame.
        let t = LocalNed::new(50.0, 14.0, 400.0).to_ned(50.001, 14.001, 400.0);
        let c = o.to_ned(50.001, 14.001, 400.0);
        assert!(
            close(t[0], c[0], 0.01) && close(t[1], c[1], 0.01),
            "{t:?} {c:?}"
        );
        // Scale is 1 at the origin and drops with height (larger radius).
        let (sn, se) = o.ne_scale([0.0, 0.0, 0.0]);
        assert!(close(sn, 1.0, 1e-12) && close(se, 1.0, 1e-12));
        let (sn, _) = o.ne_scale([0.0, 0.0, -1000.0]);
        let rn0 = meridian_radius(deg2rad(50.0)) + 400.0;
        assert!(close(sn, rn0 / (rn0 + 1000.0), 1e-12));
        // Longitude wraps across the antimeridian.
        let o = CurvilinearNed::new(0.0, 179.999, 0.0);
        let p = o.to_ned(0.0, -179.999, 0.0);
        assert!(p[1] > 0.0 && p[1] < 300.0, "{p:?}");
        assert!(close(o.to_llh(p).1, -179.999, 1e-9));
    }

    #[test]
    fn euler_quat_round_trip_and_rotation() {
        for &(r, p, y) in &[(10.0, -5.0, 170.0), (-30.0, 20.0, -45.0), (0.0, 0.0, 0.0)] {
            let q = euler_to_quat(deg2rad(r), deg2rad(p), deg2rad(y));
            let (r2, p2, y2) = quat_to_euler(q);
            assert!(close(rad2deg(r2), r, 1e-9));
            assert!(close(rad2deg(p2), p, 1e-9));
            assert!(close(wrap_180(rad2deg(y2) - y), 0.0, 1e-9));
        }
        // Yaw 90°: body x (forward) points east.
        let q = euler_to_quat(0.0, 0.0, deg2rad(90.0));
        let v = quat_rotate(q, [1.0, 0.0, 0.0]);
        assert!(close(v[0], 0.0, 1e-12) && close(v[1], 1.0, 1e-12));
        let b = quat_rotate_inv(q, v);
        assert!(close(b[0], 1.0, 1e-12));
        // Pitch up 10°: body x has negative down component.
        let q = euler_to_quat(0.0, deg2rad(10.0), 0.0);
        assert!(quat_rotate(q, [1.0, 0.0, 0.0])[2] < 0.0);
    }

    #[test]
    fn wrapping() {
        assert_eq!(wrap_360(-10.0), 350.0);
        assert_eq!(wrap_360(720.0), 0.0);
        assert_eq!(wrap_180(190.0), -170.0);
        assert_eq!(wrap_180(180.0), 180.0);
        assert!(close(
            wrap_pi(3.0 * core::f64::consts::PI),
            core::f64::consts::PI,
            1e-12
        ));
        assert!(close(wrap_pi(-0.5), -0.5, 1e-15));
    }
}
