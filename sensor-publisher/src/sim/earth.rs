//! Earth models of the simulator: WGS-84 ellipsoid, normal gravity, Earth rate, the
//! geomagnetic field and the standard atmosphere.
//!
//! - WGS-84 (NIMA TR8350.2): a = 6 378 137 m, f = 1/298.257 223 563; radii of curvature,
//!   ECEF conversion and normal gravity are those of [`common::geo`].
//! - Normal gravity: Somigliana's closed formula on the ellipsoid with the second-order
//!   free-air height correction of TR8350.2 eq. 4-3 ([`common::geo::normal_gravity`]);
//!   the deflection of the vertical is ignored (gravity along NED down).
//! - Geomagnetic field: by default the World Magnetic Model (WMM2020/WMM2025, degree 12,
//!   [`common::wmm`]) at the vehicle position and the run's UTC date — the field a real
//!   magnetometer sees there, and the model the `eskf` takes its declination from; or a
//!   centred tilted dipole with the IGRF-13 (epoch 2020.0) first-degree Gauss
//!   coefficients g₁⁰ = −29 404.8 nT, g₁¹ = −1 450.9 nT, h₁¹ = 4 652.5 nT, evaluated at
//!   the geocentric position; or a fixed field given by declination, inclination and
//!   intensity for the site (see [`MagFieldModel`]).
//! - Atmosphere: ISA troposphere, `p = p₀ (1 − L H / T₀)^(g₀ M / (R L))` with
//!   p₀ = 101 325 Pa (or the current sea-level pressure), T₀ = 288.15 K,
//!   L = 0.0065 K/m, exponent 5.255 88, H the geopotential height above MSL.

use super::math::V3;

/// WGS-84 semi-major axis, m.
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS-84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// WGS-84 first eccentricity squared.
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// Earth rotation rate, rad/s (WGS-84).
pub const OMEGA_IE: f64 = 7.292_115e-5;
/// Standard gravity, m/s².
pub const G0: f64 = 9.806_65;

/// Meridian (M) and prime-vertical (N) radii of curvature at latitude `lat` (rad), m.
pub fn radii(lat: f64) -> (f64, f64) {
    (
        common::geo::meridian_radius(lat),
        common::geo::prime_vertical_radius(lat),
    )
}

/// Normal gravity magnitude at geodetic latitude `lat` (rad) and ellipsoidal height `h`
/// (m), m/s² ([`common::geo::normal_gravity`]).
pub fn normal_gravity(lat: f64, h: f64) -> f64 {
    common::geo::normal_gravity(lat, h)
}

/// Earth rate in NED at latitude `lat` (rad), rad/s.
pub fn earth_rate_ned(lat: f64) -> V3 {
    [OMEGA_IE * lat.cos(), 0.0, -OMEGA_IE * lat.sin()]
}

/// Transport rate ω_en in NED for NED velocity `v` at `lat` (rad), `h` (m), rad/s.
pub fn transport_rate_ned(lat: f64, h: f64, v: V3) -> V3 {
    let (m, n) = radii(lat);
    [v[1] / (n + h), -v[0] / (m + h), -v[1] * lat.tan() / (n + h)]
}

/// ECEF position of geodetic `lat`, `lon` (rad), `h` (m).
pub fn llh_to_ecef(lat: f64, lon: f64, h: f64) -> V3 {
    common::geo::llh_to_ecef(lat, lon, h)
}

/// Geomagnetic field model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MagFieldModel {
    /// The World Magnetic Model at the vehicle position on a UTC date
    /// (`[year, month, day]`; the simulation sets it to its start date).
    Wmm {
        /// UTC date the model is evaluated at.
        date: [u16; 3],
    },
    /// IGRF-13 (2020.0) centred tilted dipole at the vehicle position.
    Dipole,
    /// A constant field for the site.
    Fixed {
        /// Declination, degrees east of true north.
        declination_deg: f64,
        /// Inclination (dip), degrees, positive down.
        inclination_deg: f64,
        /// Total intensity, µT.
        intensity_ut: f64,
    },
}

impl MagFieldModel {
    /// The Earth field in NED, µT, at geodetic `lat`, `lon` (rad), `h` (m).
    pub fn field_ned_ut(&self, lat: f64, lon: f64, h: f64) -> V3 {
        match *self {
            MagFieldModel::Fixed {
                declination_deg,
                inclination_deg,
                intensity_ut,
            } => {
                let (sd, cd) = declination_deg.to_radians().sin_cos();
                let (si, ci) = inclination_deg.to_radians().sin_cos();
                [
                    intensity_ut * ci * cd,
                    intensity_ut * ci * sd,
                    intensity_ut * si,
                ]
            }
            MagFieldModel::Dipole => dipole_ned_ut(lat, lon, h),
            MagFieldModel::Wmm { date } => {
                let utc = common::msg::UtcTime {
                    year: date[0],
                    month: date[1].clamp(1, 12) as u8,
                    day: date[2].clamp(1, 31) as u8,
                    hour: 0,
                    minute: 0,
                    second: 0,
                    nanos: 0,
                };
                // Outside the model (invalid position): the dipole.
                common::wmm::field_ned_ut(lat.to_degrees(), lon.to_degrees(), h, Some(&utc))
                    .unwrap_or_else(|| dipole_ned_ut(lat, lon, h))
            }
        }
    }
}

/// IGRF-13 2020.0 dipole field in NED (µT).
fn dipole_ned_ut(lat: f64, lon: f64, h: f64) -> V3 {
    const G10: f64 = -29_404.8;
    const G11: f64 = -1_450.9;
    const H11: f64 = 4_652.5;
    const RE: f64 = 6_371_200.0;
    let p = llh_to_ecef(lat, lon, h);
    let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    let lat_c = (p[2] / r).asin(); // geocentric latitude
    let theta = std::f64::consts::FRAC_PI_2 - lat_c; // colatitude
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = lon.sin_cos();
    let k = (RE / r).powi(3);
    // Spherical components (Langel 1987): B_r, B_θ, B_φ.
    let br = 2.0 * k * (G10 * ct + (G11 * cp + H11 * sp) * st);
    let bt = k * (G10 * st - (G11 * cp + H11 * sp) * ct);
    let bp = k * (G11 * sp - H11 * cp);
    // Geocentric north, east, down; then rotate by (geodetic − geocentric) latitude.
    let (xn, ye, zd) = (-bt, bp, -br);
    let psi = lat - lat_c;
    let (s, c) = psi.sin_cos();
    let n = xn * c - zd * s;
    let d = xn * s + zd * c;
    [n * 1e-3, ye * 1e-3, d * 1e-3]
}

/// ISA sea-level temperature, K.
pub const ISA_T0_K: f64 = 288.15;
/// ISA sea-level pressure, Pa.
pub const ISA_P0_PA: f64 = 101_325.0;
const ISA_L: f64 = 0.0065;
const ISA_EXP: f64 = 5.255_88;
const R_AIR: f64 = 287.052_87;

/// Geopotential height (m) of geometric height `z` above MSL.
pub fn geopotential_m(z: f64) -> f64 {
    6_356_766.0 * z / (6_356_766.0 + z)
}

/// Static pressure (Pa) at geometric height `z_msl` above MSL for sea-level pressure
/// `p0_pa` (ISA troposphere).
pub fn pressure_pa(z_msl: f64, p0_pa: f64) -> f64 {
    let hgp = geopotential_m(z_msl);
    p0_pa * (1.0 - ISA_L * hgp / ISA_T0_K).max(1e-6).powf(ISA_EXP)
}

/// ISA temperature (K) at geometric height `z_msl`.
pub fn temperature_k(z_msl: f64) -> f64 {
    ISA_T0_K - ISA_L * geopotential_m(z_msl)
}

/// Air density (kg/m³) at `z_msl` for sea-level pressure `p0_pa`.
pub fn density(z_msl: f64, p0_pa: f64) -> f64 {
    pressure_pa(z_msl, p0_pa) / (R_AIR * temperature_k(z_msl))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_and_radii() {
        // Equator and pole values of WGS-84 normal gravity.
        assert!((normal_gravity(0.0, 0.0) - 9.780_325_3).abs() < 1e-6);
        assert!((normal_gravity(std::f64::consts::FRAC_PI_2, 0.0) - 9.832_184_9).abs() < 1e-6);
        // Free-air gradient ≈ −3.086e-6 /s² per m.
        let dg = normal_gravity(0.8, 1000.0) - normal_gravity(0.8, 0.0);
        assert!((dg + 3.086e-3).abs() < 2e-5, "{dg}");
        let (m, n) = radii(0.0);
        assert!((n - WGS84_A).abs() < 1e-6 && m < n);
    }

    #[test]
    fn dipole_is_plausible_in_central_europe() {
        let b =
            MagFieldModel::Dipole.field_ned_ut(49.7f64.to_radians(), 14.0f64.to_radians(), 500.0);
        let f = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
        let incl = b[2].atan2(b[0].hypot(b[1])).to_degrees();
        assert!((40.0..55.0).contains(&f), "{f}");
        assert!((60.0..72.0).contains(&incl), "{incl}");
    }

    #[test]
    fn wmm_field_is_the_model_at_the_date() {
        let m = MagFieldModel::Wmm {
            date: [2026, 6, 15],
        };
        let b = m.field_ned_ut(49.7f64.to_radians(), 14.0f64.to_radians(), 500.0);
        let d = b[1].atan2(b[0]).to_degrees();
        // Central Europe 2026: ≈ +5° declination (the dipole says ≈ −15°).
        assert!((3.5..6.5).contains(&d), "{d}");
        let f = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
        assert!((47.0..52.0).contains(&f), "{f}");
    }

    #[test]
    fn isa() {
        assert!((pressure_pa(0.0, ISA_P0_PA) - ISA_P0_PA).abs() < 1e-9);
        // 1000 m geopotential ≈ 89 874.6 Pa.
        assert!((pressure_pa(1000.157, ISA_P0_PA) - 89_874.6).abs() < 2.0);
        assert!((density(0.0, ISA_P0_PA) - 1.225).abs() < 1e-3);
    }
}
