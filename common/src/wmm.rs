//! The geomagnetic field and its declination at a place and date: the World Magnetic
//! Model (the `eskf`'s declination, the simulator's field).
//!
//! A magnetometer measures magnetic north; the navigation frame is true north. The
//! difference, the declination, is −15…+20° over the populated world, so a filter that
//! assumes none is off by that much wherever a user flies. PX4 EKF2 looks it up from a
//! table of the WMM at the first GNSS fix (`EKF2_DECL_TYPE`); here the WMM itself is
//! evaluated (NOAA/BGS WMM2020 and WMM2025, degree-12 spherical-harmonic models, through
//! the `world_magnetic_model` crate, which embeds their coefficients and the published
//! error model).
//!
//! Dates outside the models' span (2020-01-01…2029-12-31) are evaluated at the nearest end
//! with [`DRIFT_DEG_PER_YEAR`] of extra 1σ per year beyond it; without a UTC date the
//! middle of the span is used with five years of that drift. Inside the magnetic pole's
//! blackout zone (horizontal field < 2000 nT) there is no usable declination: `None`.

use crate::msg::UtcTime;
use world_magnetic_model::time::{Date, Month};
use world_magnetic_model::uom::si::angle::degree;
use world_magnetic_model::uom::si::f32::{Angle, Length, MagneticFluxDensity};
use world_magnetic_model::uom::si::length::meter;
use world_magnetic_model::uom::si::magnetic_flux_density::nanotesla;
use world_magnetic_model::GeomagneticField;

/// Secular change of the declination assumed beyond the models' span, 1σ deg/year (the
/// WMM's own secular variation reaches 0.2°/year at mid latitudes).
pub const DRIFT_DEG_PER_YEAR: f64 = 0.2;
/// First and last year (inclusive) the embedded models cover.
const FIRST_YEAR: i32 = 2020;
const LAST_YEAR: i32 = 2029;

/// A declination from the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Declination {
    /// Declination, degrees east of true north.
    pub deg: f64,
    /// 1σ: the WMM error model plus the drift beyond its span, degrees.
    pub sd_deg: f64,
    /// Decimal year the model was evaluated at.
    pub epoch_year: f64,
}

/// The declination at a WGS-84 position and UTC date (module docs); `None` for an
/// invalid position or inside the blackout zone around the magnetic poles.
pub fn declination(
    lat_deg: f64,
    lon_deg: f64,
    h_ellipsoid_m: f64,
    utc: Option<&UtcTime>,
) -> Option<Declination> {
    let (f, beyond_years, year, month) = field(lat_deg, lon_deg, h_ellipsoid_m, utc)?;
    if f.h().get::<nanotesla>() < 2000.0 {
        return None;
    }
    let deg = f64::from(f.declination().get::<degree>());
    let model_sd = f64::from(f.declination_uncertainty().get::<degree>());
    let drift = DRIFT_DEG_PER_YEAR * beyond_years.max(0.0);
    Some(Declination {
        deg,
        sd_deg: model_sd.hypot(drift),
        epoch_year: f64::from(year) + (f64::from(u8::from(month)) - 1.0) / 12.0,
    })
}

/// The Earth field in NED, µT, at a WGS-84 position and UTC date (dates as for
/// [`declination`]); `None` for an invalid position.
pub fn field_ned_ut(
    lat_deg: f64,
    lon_deg: f64,
    h_ellipsoid_m: f64,
    utc: Option<&UtcTime>,
) -> Option<[f64; 3]> {
    let (f, ..) = field(lat_deg, lon_deg, h_ellipsoid_m, utc)?;
    let ut = |b: MagneticFluxDensity| f64::from(b.get::<nanotesla>()) * 1e-3;
    Some([ut(f.x()), ut(f.y()), ut(f.z())])
}

/// The model field and the years the date lies beyond the models' span.
fn field(
    lat_deg: f64,
    lon_deg: f64,
    h_ellipsoid_m: f64,
    utc: Option<&UtcTime>,
) -> Option<(GeomagneticField, f64, i32, Month)> {
    if !(lat_deg.is_finite() && lon_deg.is_finite() && h_ellipsoid_m.is_finite()) {
        return None;
    }
    if !(-90.0..=90.0).contains(&lat_deg) {
        return None;
    }
    let lon = (lon_deg + 180.0).rem_euclid(360.0) - 180.0;
    let h = h_ellipsoid_m.clamp(-900.0, 849_000.0);
    // The date to evaluate and the years beyond the models' span.
    let (year, month, day, beyond_years) = match utc {
        Some(u) => {
            let y = i32::from(u.year);
            let frac = (f64::from(u.month.clamp(1, 12)) - 1.0) / 12.0;
            if y < FIRST_YEAR {
                (FIRST_YEAR, 1, 1, f64::from(FIRST_YEAR - y) - frac)
            } else if y > LAST_YEAR {
                (LAST_YEAR, 12, 31, f64::from(y - LAST_YEAR) + frac)
            } else {
                (y, u.month.clamp(1, 12), u.day.clamp(1, 28), 0.0)
            }
        }
        None => (2025, 1, 1, 5.0),
    };
    let month = Month::try_from(month).ok()?;
    let date = Date::from_calendar_date(year, month, day).ok()?;
    let f = GeomagneticField::new(
        Length::new::<meter>(h as f32),
        Angle::new::<degree>(lat_deg as f32),
        Angle::new::<degree>(lon as f32),
        date,
    )
    .ok()?;
    Some((f, beyond_years, year, month))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn utc(year: u16, month: u8, day: u8) -> UtcTime {
        UtcTime {
            year,
            month,
            day,
            hour: 12,
            minute: 0,
            second: 0,
            nanos: 0,
        }
    }

    #[test]
    fn declination_at_known_places() {
        // The crate's documented WMM2025 value (37.03 N, 7.91 W, 100 m, 2029-01-15):
        // −0.17°; NOAA's calculator for Prague (50.08 N, 14.42 E) in 2026: ≈ +5.4°;
        // Seattle (47.6 N, 122.3 W): ≈ +15°; West Lafayette, IN (40.47 N, 86.97 W): ≈ −4.6°.
        let d = declination(37.03, -7.91, 100.0, Some(&utc(2029, 1, 15))).unwrap();
        assert!((d.deg + 0.17).abs() < 0.05, "{d:?}");
        assert!(d.sd_deg > 0.2 && d.sd_deg < 0.6, "{d:?}");
        let p = declination(50.08, 14.42, 300.0, Some(&utc(2026, 6, 1))).unwrap();
        assert!((p.deg - 5.4).abs() < 0.7, "{p:?}");
        let s = declination(47.6, -122.3, 50.0, Some(&utc(2026, 6, 1))).unwrap();
        assert!((s.deg - 15.0).abs() < 1.0, "{s:?}");
        let w = declination(40.47, -86.97, 200.0, Some(&utc(2022, 6, 1))).unwrap();
        assert!((w.deg + 4.6).abs() < 0.8, "{w:?}");
    }

    #[test]
    fn outside_the_span_and_without_a_date_the_uncertainty_grows() {
        let inside = declination(40.47, -86.97, 200.0, Some(&utc(2021, 1, 1))).unwrap();
        let old = declination(40.47, -86.97, 200.0, Some(&utc(2015, 6, 11))).unwrap();
        let none = declination(40.47, -86.97, 200.0, None).unwrap();
        assert!(old.sd_deg > inside.sd_deg + 0.5, "{old:?} {inside:?}");
        assert!(none.sd_deg >= 1.0, "{none:?}");
        assert_eq!(old.epoch_year, 2020.0);
        // Close to the 2020 value: the declination changes slowly.
        assert!((old.deg - inside.deg).abs() < 0.5);
    }

    #[test]
    fn field_is_the_declination_and_plausible() {
        // Central Europe: ≈ 49 µT total, ≈ 66° dip.
        let f = field_ned_ut(49.7, 14.0, 500.0, Some(&utc(2026, 1, 1))).unwrap();
        let d = declination(49.7, 14.0, 500.0, Some(&utc(2026, 1, 1))).unwrap();
        assert!((f[1].atan2(f[0]).to_degrees() - d.deg).abs() < 1e-3);
        let total = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
        assert!((47.0..52.0).contains(&total), "{f:?}");
        let dip = f[2].atan2(f[0].hypot(f[1])).to_degrees();
        assert!((63.0..69.0).contains(&dip), "{dip}");
    }

    #[test]
    fn invalid_places_and_the_pole_give_nothing() {
        assert_eq!(declination(f64::NAN, 0.0, 0.0, None), None);
        assert_eq!(declination(91.0, 0.0, 0.0, None), None);
        // Near the north magnetic pole (≈ 86 N, 140 E in 2025): blackout zone.
        assert_eq!(declination(86.0, 140.0, 0.0, Some(&utc(2025, 6, 1))), None);
        // Longitudes beyond ±180 wrap.
        let a = declination(50.0, 190.0, 0.0, None).unwrap();
        let b = declination(50.0, -170.0, 0.0, None).unwrap();
        assert_eq!(a, b);
    }
}
