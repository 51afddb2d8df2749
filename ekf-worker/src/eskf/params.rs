//! Tuning and configuration of the error-state filter.
//!
//! Noise defaults come from the data sheets of the thesis unit (`shared/docs/thesis.md`,
//! "Hardware"): ADXRS453 gyros (ARW 0.9 °/√h, bias stability 16 °/h), FXOS8700
//! accelerometer (99 µg/√Hz) and magnetometer (0.1 µT/LSB), HSCMAND015PA barometer
//! (8 Pa resolution). Gates and GNSS quality limits follow the PX4 EKF2 defaults
//! (`EKF2_*_GATE`, `EKF2_REQ_*`) unless noted.

use crate::estimator::{ParamError, ParamValue};

/// All parameters of [`super::Eskf`]. Field names are the parameter names of
/// [`crate::estimator::Estimator::set_param`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EskfParams {
    /// Period of the covariance prediction on the delayed horizon, s (PX4
    /// `EKF2_PREDICT_US`); IMU samples are accumulated to it.
    pub filter_dt_s: f64,
    /// Fusion horizon delay behind the newest IMU sample, s: measurements whose time of
    /// validity is up to this old when they arrive are still fused at their own time.
    pub fusion_delay_s: f64,
    /// Latency subtracted from a GNSS fix time stamp to get its time of validity, s
    /// (the starting value when `gnss_delay_auto` is set).
    pub gnss_delay_s: f64,
    /// Prior 1σ of the latency state (`gnss_delay_auto`, EQUATIONS.md §16), s: the
    /// receiver's stamping delay beyond `gnss_delay_s`, which the fixes then tell in any
    /// acceleration. 0.1 s: a 0.2 s prior let the first seconds of an accelerating start
    /// read pitch and accelerometer-bias errors as latency (a circuit without
    /// magnetometer 0.94 m against the receiver's 0.92 m); receivers 0.2 s late were
    /// found as well from either.
    pub gnss_delay_sd_s: f64,
    /// Gyro white noise (angle random walk), rad/s/√Hz. ADXRS453: 0.9 °/√h.
    pub gyro_noise: f64,
    /// Accelerometer white noise (velocity random walk), m/s²/√Hz. Default 0.03
    /// (≈ 3 mg/√Hz): thirty times the FXOS8700 data-sheet 99 µg/√Hz, which leaves out
    /// the engine vibration the sensor sees in flight (EQUATIONS.md §10, §12).
    pub accel_noise: f64,
    /// Gyro bias random walk, rad/s/√s. Default 2·10⁻⁵ (≈ 4 °/h per √s): five times
    /// the value that reaches the ADXRS453's 16 °/h bias stability in ≈ 400 s, because
    /// the bias also wanders with temperature and between the instability's time
    /// scales; chosen on held-out simulator flights for the 30 s outage error
    /// (EQUATIONS.md §12).
    pub gyro_bias_rw: f64,
    /// Accelerometer bias random walk, m/s²/√s.
    pub accel_bias_rw: f64,
    /// Barometer offset random walk, m/√s.
    pub baro_offset_rw: f64,
    /// Earth magnetic field random walk, µT/√s.
    pub mag_earth_rw: f64,
    /// Magnetometer body bias random walk, µT/√s.
    pub mag_bias_rw: f64,
    /// Noise multiplier applied to an IMU axis group while it clips.
    pub clip_noise_factor: f64,
    /// Lower bound of the GNSS horizontal position 1σ, m (PX4 `EKF2_GPS_P_NOISE`).
    pub gnss_pos_noise_min: f64,
    /// Lower bound of the GNSS vertical position 1σ, m.
    pub gnss_hgt_noise_min: f64,
    /// Lower bound of the GNSS velocity 1σ, m/s (PX4 `EKF2_GPS_V_NOISE`).
    pub gnss_vel_noise_min: f64,
    /// 1σ of the correlated (Gauss–Markov) horizontal GNSS position error, m; part of
    /// the reported `hacc`, the rest is treated as white. Default: the project's model of
    /// the thesis receiver (1.4 m, 2.8 m vertical, τ = 300 s).
    pub gnss_gm_h_sd: f64,
    /// 1σ of the correlated vertical GNSS position error, m.
    pub gnss_gm_v_sd: f64,
    /// Correlation time of the GNSS position error, s.
    pub gnss_gm_tau_s: f64,
    /// GNSS position gate, σ (PX4 `EKF2_GPS_P_GATE`).
    pub gnss_pos_gate: f64,
    /// GNSS velocity gate, σ (PX4 `EKF2_GPS_V_GATE`).
    pub gnss_vel_gate: f64,
    /// Minimum satellites (PX4 `EKF2_REQ_NSATS`).
    pub gnss_min_sats: f64,
    /// Maximum PDOP (HDOP if PDOP is absent) (PX4 `EKF2_REQ_PDOP`).
    pub gnss_max_dop: f64,
    /// Maximum reported horizontal accuracy, m (PX4 `EKF2_REQ_EPH`).
    pub gnss_max_hacc: f64,
    /// Maximum reported vertical accuracy, m (PX4 `EKF2_REQ_EPV`).
    pub gnss_max_vacc: f64,
    /// Maximum reported speed accuracy, m/s (PX4 `EKF2_REQ_SACC`).
    pub gnss_max_sacc: f64,
    /// Time the quality checks must pass before GNSS aiding starts, s.
    pub gnss_check_time_s: f64,
    /// Continuous GNSS position rejection after which position is reset to GNSS, s.
    pub gnss_reset_timeout_s: f64,
    /// Minimum ground speed for the course-over-ground yaw alignment, m/s.
    pub gnss_yaw_min_speed: f64,
    /// Time at that speed without a converged yaw estimator bank after which the
    /// heading is aligned to the course over ground (σ 20°), s.
    pub gnss_yaw_course_s: f64,
    /// Yaw estimator bank (EQUATIONS.md §14): the composite 1σ below which the heading
    /// is taken from it, degrees (PX4 `EKF2_GSF_TAS`-era `EKFGSF_yaw_err_max` 15°).
    pub gsf_yaw_max_sd_deg: f64,
    /// Horizontal GNSS speed below which the yaw estimator bank's heading is not taken,
    /// m/s (at rest its weights follow its references' tilt drift, not the heading).
    pub gsf_min_speed: f64,
    /// Initial 1σ of the gyro bias when the alignment is not at rest, rad/s (raw MEMS
    /// gyros: up to 5 °/s).
    pub gyro_bias_init_sd: f64,
    /// Initial 1σ of the accelerometer bias, m/s² (raw MEMS: up to 0.5 m/s²).
    pub accel_bias_init_sd: f64,
    /// Attitude is flagged valid only while GNSS velocity or position was fused within
    /// this time (or the vehicle is at rest), s.
    pub max_unaided_att_s: f64,
    /// Unmodelled attitude error floor, 1σ, deg: IMU-to-body alignment and the
    /// accelerometer cross-axis errors no state absorbs (a tilt offset the filter cannot
    /// observe; 1° covers an uncalibrated unit's accelerometer misalignment). Added to
    /// the reported roll/pitch/yaw σ, not to the filter's covariance (EQUATIONS.md §17).
    pub att_floor_deg: f64,
    /// Unmodelled gyro scale-factor and misalignment error, 1σ, fraction: adds
    /// `imu_scale_sd · |ω̄| · 10 s` to the reported attitude σ, `|ω̄|` the body rate
    /// low-passed over 10 s (the error a turn leaves before GNSS aiding removes it;
    /// EQUATIONS.md §17). 0.01 fits an uncalibrated MEMS unit.
    pub imu_scale_sd: f64,
    /// GNSS antenna position in body FRD, x, m.
    pub antenna_x: f64,
    /// GNSS antenna position in body FRD, y, m.
    pub antenna_y: f64,
    /// GNSS antenna position in body FRD, z, m.
    pub antenna_z: f64,
    /// Barometric altitude noise 1σ, m.
    pub baro_noise: f64,
    /// Barometer gate, σ (PX4 `EKF2_BARO_GATE`).
    pub baro_gate: f64,
    /// Magnetometer noise per axis 1σ, µT (PX4 `EKF2_MAG_NOISE` = 0.05 G): covers the
    /// sensor noise and the residual calibration and engine-interference errors.
    pub mag_noise: f64,
    /// 3-axis magnetometer gate, σ (PX4 `EKF2_MAG_GATE`).
    pub mag_gate: f64,
    /// Heading (magnetometer yaw) noise 1σ, rad.
    pub heading_noise: f64,
    /// Heading gate, σ (PX4 `EKF2_HDG_GATE`).
    pub heading_gate: f64,
    /// Largest deviation of the measured field strength from the World Magnetic Model's
    /// at the first fix before the magnetometer bias and heading σ are raised
    /// (`common::wmm`, EQUATIONS.md §18), fraction.
    pub mag_strength_frac: f64,
    /// Magnetic declination, degrees (east positive). Setting it (or giving a value
    /// other than 0 at construction) overrides the model of `mag_declination_auto`.
    pub mag_declination_deg: f64,
    /// Relative field-strength deviation above which only heading is fused.
    pub mag_disturb_frac: f64,
    /// Relative field-strength deviation above which the magnetometer is not used.
    pub mag_reject_frac: f64,
    /// Alignment averaging time, s.
    pub align_time_s: f64,
    /// IMU gap after which the filter re-initialises, s.
    pub imu_gap_reset_s: f64,
    /// Dead-reckoning time after which position is no longer vouched for, s.
    pub max_dead_reckon_s: f64,
    /// Use GNSS.
    pub use_gnss: bool,
    /// Use the barometer.
    pub use_baro: bool,
    /// Use the magnetometer.
    pub use_mag: bool,
    /// Let the 3-axis magnetometer correct roll and pitch as well as the heading, Earth
    /// field and bias (default). The field's direction in the body frame depends on the
    /// tilt, and that information holds the tilt of a 10 Hz telemetry IMU; but it is the
    /// inclination, which soft iron and local anomalies corrupt and no state models.
    /// Off, the inclination no longer reaches the tilt (EQUATIONS.md §5); a magnetometer
    /// far off the model is set aside until the GNSS heading anyway (`mag_wait_dev_ut`).
    pub mag_tilt: bool,
    /// Prior 1σ of the magnetometer's misalignment about body x, y and z, deg: the
    /// field's attitude information is relative to it (EQUATIONS.md §5); 0 (with
    /// `mag_align_rw_deg` 0) trusts the magnetometer's axes as the IMU's.
    pub mag_align_sd_deg: f64,
    /// Random walk of that misalignment, deg/√s (soft iron's direction error changes with
    /// the attitude).
    pub mag_align_rw_deg: f64,
    /// A field-strength deviation from the model (at the first fix) above which the
    /// magnetometer is set aside until the GNSS has given the heading (the yaw estimator
    /// bank in motion, as without a magnetometer) and then fused again from the model's
    /// Earth field, µT (PX4 `EKF2_MAG_CHK_STR` 0.2 G: beyond it EKF2 stops fusing the
    /// magnetometer). Its bias is separable from the heading only once the heading is
    /// known (EQUATIONS.md §18). 0: never set aside.
    pub mag_wait_dev_ut: f64,
    /// Compensate Earth rotation, transport rate and Coriolis.
    pub earth_rate: bool,
    /// Estimate the horizontal wind (fixed-wing): two wind states, random walk
    /// `wind_rw`, observed by a zero-sideslip pseudo-measurement in flight (PX4 EKF2
    /// `fuseSideslip`). Off by default.
    pub wind: bool,
    /// Measure the IMU's noise from its samples and use it where it exceeds
    /// `gyro_noise` / `accel_noise` (EQUATIONS.md §10: aliased vibration of a
    /// point-sampled telemetry stream).
    pub imu_noise_auto: bool,
    /// Estimate the GNSS latency on line — a state of the filter and the windowed fit of
    /// `crate::latency` (EQUATIONS.md §16) — and fuse the fixes at the estimate instead
    /// of `gnss_delay_s` once it is known to 30 ms (or the fit confirms one) and differs
    /// from the latency in use by 20 ms or more (clamped to 0…0.4 s).
    pub gnss_delay_auto: bool,
    /// Take the declination from the World Magnetic Model at the first GNSS fix
    /// (`common::wmm`, EQUATIONS.md §18) unless `mag_declination_deg` was given:
    /// a heading aligned on the magnetometer before is turned by the difference; the
    /// measured field strength is checked against the model's (`mag_strength_frac`).
    pub mag_declination_auto: bool,
    /// Wind random walk, m/s/√s (PX4 `EKF2_WIND_NSD`).
    pub wind_rw: f64,
    /// Sideslip pseudo-measurement noise 1σ, rad (PX4 `EKF2_BETA_NOISE`).
    pub sideslip_noise: f64,
    /// Sideslip gate, σ (PX4 `EKF2_BETA_GATE`).
    pub sideslip_gate: f64,
    /// Minimum forward air-relative speed for sideslip fusion, m/s.
    pub wind_min_speed: f64,
}

impl Default for EskfParams {
    fn default() -> Self {
        Self {
            filter_dt_s: 0.01,
            fusion_delay_s: 0.2,
            gnss_delay_s: 0.0,
            gnss_delay_sd_s: 0.1,
            // 0.9 °/√h = 0.015 °/√s.
            gyro_noise: 0.9_f64.to_radians() / 60.0,
            // FXOS8700 99 µg/√Hz plus vibration (EQUATIONS.md §10).
            accel_noise: 0.03,
            gyro_bias_rw: 2e-5,
            accel_bias_rw: 2e-4,
            baro_offset_rw: 0.05,
            // EQUATIONS.md §12: slower field states keep a GNSS outage's heading.
            mag_earth_rw: 0.002,
            mag_bias_rw: 0.002,
            clip_noise_factor: 10.0,
            gnss_pos_noise_min: 0.5,
            gnss_hgt_noise_min: 0.8,
            gnss_vel_noise_min: 0.1,
            gnss_gm_h_sd: 1.4,
            gnss_gm_v_sd: 2.8,
            gnss_gm_tau_s: 300.0,
            gnss_pos_gate: 5.0,
            gnss_vel_gate: 5.0,
            gnss_min_sats: 6.0,
            gnss_max_dop: 2.5,
            gnss_max_hacc: 5.0,
            gnss_max_vacc: 10.0,
            gnss_max_sacc: 1.0,
            gnss_check_time_s: 2.0,
            // PX4 EKF2 `reset_timeout_max` (7 s).
            gnss_reset_timeout_s: 7.0,
            gnss_yaw_min_speed: 5.0,
            gnss_yaw_course_s: 15.0,
            gsf_yaw_max_sd_deg: 15.0,
            gsf_min_speed: 2.0,
            gyro_bias_init_sd: 3f64.to_radians(),
            accel_bias_init_sd: 0.3,
            max_unaided_att_s: 10.0,
            att_floor_deg: 1.0,
            imu_scale_sd: 0.01,
            antenna_x: 0.0,
            antenna_y: 0.0,
            antenna_z: 0.0,
            baro_noise: 0.5,
            baro_gate: 5.0,
            mag_noise: 5.0,
            mag_gate: 3.0,
            heading_noise: 0.05,
            heading_gate: 3.0,
            mag_declination_deg: 0.0,
            mag_disturb_frac: 0.15,
            mag_reject_frac: 0.5,
            align_time_s: 1.0,
            imu_gap_reset_s: 0.5,
            max_dead_reckon_s: 60.0,
            use_gnss: true,
            use_baro: true,
            use_mag: true,
            mag_tilt: true,
            mag_align_sd_deg: 3.0,
            mag_align_rw_deg: 0.1,
            mag_wait_dev_ut: 20.0,
            earth_rate: true,
            wind: false,
            gnss_delay_auto: true,
            imu_noise_auto: true,
            mag_declination_auto: true,
            mag_strength_frac: 0.1,
            wind_rw: 0.05,
            sideslip_noise: 0.3,
            sideslip_gate: 5.0,
            wind_min_speed: 10.0,
        }
    }
}

macro_rules! param_table {
    ($( $name:ident : $lo:expr, $hi:expr ;)* | $( $bname:ident ;)*) => {
        impl EskfParams {
            /// All parameters as `(name, value)`.
            pub fn list(&self) -> Vec<(String, ParamValue)> {
                vec![
                    $( (stringify!($name).to_string(), ParamValue::F64(self.$name)), )*
                    $( (stringify!($bname).to_string(), ParamValue::Bool(self.$bname)), )*
                ]
            }
            /// Set one parameter by name, checking type and range.
            pub fn set(&mut self, name: &str, value: ParamValue) -> Result<(), ParamError> {
                match name {
                    $( stringify!($name) => match value {
                        ParamValue::F64(x) if ($lo..=$hi).contains(&x) => {
                            self.$name = x;
                            Ok(())
                        }
                        _ => Err(ParamError::Invalid(
                            name.to_string(),
                            format!("expected a number in [{}, {}]", $lo, $hi),
                        )),
                    }, )*
                    $( stringify!($bname) => match value {
                        ParamValue::Bool(b) => {
                            self.$bname = b;
                            Ok(())
                        }
                        _ => Err(ParamError::Invalid(name.to_string(), "expected a bool".into())),
                    }, )*
                    _ => Err(ParamError::Unknown(name.to_string())),
                }
            }
        }
    };
}

param_table! {
    filter_dt_s: 0.001, 0.05;
    fusion_delay_s: 0.0, 0.5;
    gnss_delay_s: 0.0, 0.5;
    gnss_delay_sd_s: 0.0, 0.5;
    gyro_noise: 1e-7, 1.0;
    accel_noise: 1e-6, 10.0;
    gyro_bias_rw: 0.0, 0.1;
    accel_bias_rw: 0.0, 1.0;
    baro_offset_rw: 0.0, 10.0;
    mag_earth_rw: 0.0, 10.0;
    mag_bias_rw: 0.0, 10.0;
    clip_noise_factor: 1.0, 1000.0;
    gnss_pos_noise_min: 0.01, 100.0;
    gnss_hgt_noise_min: 0.01, 100.0;
    gnss_vel_noise_min: 0.01, 10.0;
    gnss_gm_h_sd: 0.0, 100.0;
    gnss_gm_v_sd: 0.0, 100.0;
    gnss_gm_tau_s: 1.0, 100000.0;
    gnss_pos_gate: 1.0, 100.0;
    gnss_vel_gate: 1.0, 100.0;
    gnss_min_sats: 0.0, 64.0;
    gnss_max_dop: 0.5, 100.0;
    gnss_max_hacc: 0.1, 1000.0;
    gnss_max_vacc: 0.1, 1000.0;
    gnss_max_sacc: 0.05, 100.0;
    gnss_check_time_s: 0.0, 60.0;
    gnss_reset_timeout_s: 1.0, 600.0;
    gnss_yaw_min_speed: 0.5, 100.0;
    gnss_yaw_course_s: 0.0, 600.0;
    gsf_yaw_max_sd_deg: 1.0, 90.0;
    gsf_min_speed: 0.0, 100.0;
    gyro_bias_init_sd: 1e-4, 0.2;
    accel_bias_init_sd: 1e-3, 2.0;
    max_unaided_att_s: 0.5, 3600.0;
    att_floor_deg: 0.0, 10.0;
    imu_scale_sd: 0.0, 0.2;
    antenna_x: -50.0, 50.0;
    antenna_y: -50.0, 50.0;
    antenna_z: -50.0, 50.0;
    baro_noise: 0.01, 100.0;
    baro_gate: 1.0, 100.0;
    mag_noise: 0.01, 100.0;
    mag_gate: 1.0, 100.0;
    mag_align_sd_deg: 0.0, 30.0;
    mag_align_rw_deg: 0.0, 10.0;
    mag_wait_dev_ut: 0.0, 1000.0;
    heading_noise: 0.001, 1.0;
    heading_gate: 1.0, 100.0;
    mag_declination_deg: -180.0, 180.0;
    mag_strength_frac: 0.01, 10.0;
    mag_disturb_frac: 0.01, 1.0;
    mag_reject_frac: 0.01, 10.0;
    align_time_s: 0.05, 30.0;
    imu_gap_reset_s: 0.02, 10.0;
    max_dead_reckon_s: 1.0, 3600.0;
    wind_rw: 0.0, 10.0;
    sideslip_noise: 0.001, 1.0;
    sideslip_gate: 1.0, 100.0;
    wind_min_speed: 1.0, 100.0;
    | use_gnss; use_baro; use_mag; mag_tilt; earth_rate; wind; gnss_delay_auto; mag_declination_auto; imu_noise_auto;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_and_list() {
        let mut p = EskfParams::default();
        p.set("baro_noise", ParamValue::F64(2.0)).unwrap();
        assert_eq!(p.baro_noise, 2.0);
        assert!(matches!(
            p.set("baro_noise", ParamValue::F64(f64::NAN)),
            Err(ParamError::Invalid(..))
        ));
        assert!(matches!(
            p.set("baro_noise", ParamValue::Bool(true)),
            Err(ParamError::Invalid(..))
        ));
        assert!(matches!(
            p.set("nope", ParamValue::F64(1.0)),
            Err(ParamError::Unknown(..))
        ));
        p.set("use_mag", ParamValue::Bool(false)).unwrap();
        assert!(!p.use_mag);
        let l = p.list();
        assert!(l
            .iter()
            .any(|(n, v)| n == "use_mag" && *v == ParamValue::Bool(false)));
        assert_eq!(l.len(), 68);
    }
}
