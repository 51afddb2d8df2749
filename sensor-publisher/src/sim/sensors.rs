//! Sensor models of the thesis hardware. Units of configuration fields are in their
//! names; defaults are the datasheet / thesis values.

use super::earth::{density, pressure_pa, MagFieldModel, G0};
use super::math::*;
use super::noise::{gauss, BiasInstability, GaussMarkov};
use super::trajectory::Kinematics;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Gyro triad: three ADXRS453.
///
/// Measurement model (thesis ch. 4, after Šipoš & Roháč 2010): `y = S T M u + b`, with
/// `u` the true inertial rate in body axes, `M` the mounting rotation, `T` lower
/// triangular `[[1,0,0],[α,1,0],[β,γ,1]]`, `S = diag(scale)`, `b` the turn-on bias plus
/// bias instability; then g-sensitivity (`k_g · f/g₀`, each gyro to the specific force
/// along its own axis), white noise, engine vibration, saturation at ±range and
/// quantisation to 1/`lsb_per_dps` °/s.
#[derive(Debug, Clone, PartialEq)]
pub struct GyroConfig {
    /// Measurement range, °/s (saturation and clip flag beyond).
    pub range_dps: f64,
    /// Quantisation, LSB per °/s.
    pub lsb_per_dps: f64,
    /// White noise density (angle random walk), °/s/√Hz.
    pub arw_dps_rthz: f64,
    /// Bias instability (Allan floor / 0.664), °/h.
    pub bias_instability_dph: f64,
    /// Turn-on bias, °/s (thesis Table 10).
    pub bias_dps: V3,
    /// Scale factors S_gx, S_gy, S_gz (Table 10).
    pub scale: V3,
    /// Non-orthogonality α_g, β_g, γ_g (Table 10).
    pub nonorth: V3,
    /// Mounting rotation M_g (Table 10).
    pub mounting: M3,
    /// Bandwidth (first-order), Hz — applied to the vibration harmonics.
    pub bandwidth_hz: f64,
    /// g-sensitivity, °/s per g.
    pub g_sensitivity_dps_per_g: f64,
}

impl Default for GyroConfig {
    fn default() -> Self {
        Self {
            range_dps: 300.0,
            lsb_per_dps: 80.0,
            arw_dps_rthz: 0.015,
            bias_instability_dph: 16.0,
            bias_dps: [-0.30543, -0.58905, 0.73215],
            scale: [1.00432, 1.00405, 0.99113],
            nonorth: [-0.02245, -0.00114, -0.0056],
            mounting: [
                [0.99994, 0.00851, -0.00713],
                [-0.00847, 0.99994, 0.00732],
                [0.00717, -0.00733, 0.99995],
            ],
            bandwidth_hz: 77.5,
            g_sensitivity_dps_per_g: 0.01,
        }
    }
}

impl GyroConfig {
    /// The combined matrix `S T M`.
    pub fn stm(&self) -> M3 {
        let [a, b, c] = self.nonorth;
        let t = [[1.0, 0.0, 0.0], [a, 1.0, 0.0], [b, c, 1.0]];
        let s = [
            [self.scale[0], 0.0, 0.0],
            [0.0, self.scale[1], 0.0],
            [0.0, 0.0, self.scale[2]],
        ];
        mm(&mm(&s, &t), &self.mounting)
    }
}

/// FXOS8700 accelerometer.
///
/// Measurement model (thesis ch. 4, after Šipoš et al. 2012): the compensation is
/// `a_p = T S (a_m − b)`, so the true miscalibration applied is
/// `a_m = S⁻¹ T⁻¹ f + b (+ bias instability + temperature drift)`, with
/// `T = [[1,0,0],[α_yx,1,0],[α_zx,α_zy,1]]`; then vibration, white noise, saturation at
/// ±range (clip flag) and quantisation (range/8192 g per count, 14 bits).
#[derive(Debug, Clone, PartialEq)]
pub struct AccelConfig {
    /// Range, g (2, 4 or 8).
    pub range_g: f64,
    /// White noise density, µg/√Hz.
    pub noise_ug_rthz: f64,
    /// Bias instability, µg.
    pub bias_instability_ug: f64,
    /// Bias b_x, b_y, b_z, g (thesis Table 9).
    pub bias_g: V3,
    /// Scale S_ax, S_ay, S_az (Table 9).
    pub scale: V3,
    /// Non-orthogonality α_yx, α_zx, α_zy (Table 9).
    pub nonorth: V3,
    /// Bias temperature coefficient, mg/°C per axis (0 = off).
    pub temp_coeff_mg_per_c: V3,
    /// Bandwidth (first-order), Hz — applied to the vibration harmonics.
    pub bandwidth_hz: f64,
}

impl Default for AccelConfig {
    fn default() -> Self {
        Self {
            range_g: 4.0,
            noise_ug_rthz: 99.0,
            bias_instability_ug: 50.0,
            bias_g: [-0.00688, 0.00555, 0.00881],
            scale: [1.00191, 0.98395, 1.00652],
            nonorth: [-0.003, -0.00785, 0.00455],
            temp_coeff_mg_per_c: [0.0; 3],
            bandwidth_hz: 200.0,
        }
    }
}

impl AccelConfig {
    /// The matrix `T S` of the thesis compensation `a_p = T S (a_m − b)`.
    pub fn ts(&self) -> M3 {
        let [a, b, c] = self.nonorth;
        let t = [[1.0, 0.0, 0.0], [a, 1.0, 0.0], [b, c, 1.0]];
        let s = [
            [self.scale[0], 0.0, 0.0],
            [0.0, self.scale[1], 0.0],
            [0.0, 0.0, self.scale[2]],
        ];
        mm(&t, &s)
    }
    /// Counts per g of the configured range.
    pub fn counts_per_g(&self) -> f64 {
        8192.0 / self.range_g
    }
}

/// FXOS8700 magnetometer: `m = W (C_bn B_ned + interference) + hard_iron + noise`,
/// quantised to 0.1 µT, saturating at ±1200 µT.
#[derive(Debug, Clone, PartialEq)]
pub struct MagConfig {
    /// Earth field model.
    pub field: MagFieldModel,
    /// White noise σ per axis, µT.
    pub noise_ut: f64,
    /// Quantisation, µT per count.
    pub lsb_ut: f64,
    /// Hard-iron offset, body FRD, µT.
    pub hard_iron_ut: V3,
    /// Soft-iron matrix W (identity = none).
    pub soft_iron: M3,
    /// Interference at full engine speed (scaled by rpm / max rpm), body FRD, µT.
    pub engine_interference_ut: V3,
    /// Range, µT.
    pub range_ut: f64,
}

impl Default for MagConfig {
    fn default() -> Self {
        Self {
            field: MagFieldModel::Wmm {
                date: [2026, 6, 15],
            },
            noise_ut: 0.4,
            lsb_ut: 0.1,
            hard_iron_ut: [14.0, -9.0, 6.5],
            soft_iron: [
                [1.04, 0.025, -0.015],
                [0.025, 0.97, 0.02],
                [-0.015, 0.02, 1.01],
            ],
            engine_interference_ut: [0.8, 0.3, -1.2],
            range_ut: 1200.0,
        }
    }
}

/// Honeywell HSCMAND015PA barometer: true static pressure (ISA with a drifting
/// sea-level pressure, optional static-port error `k·q`), plus a fixed offset within
/// ±0.25 % FS and white noise, through the 14-bit transfer function.
#[derive(Debug, Clone, PartialEq)]
pub struct BaroConfig {
    /// Full scale, Pa (15 psi).
    pub full_scale_pa: f64,
    /// Total error band as a fraction of full scale (the offset is drawn uniformly in ±).
    pub error_band_fs: f64,
    /// White noise σ, Pa.
    pub noise_pa: f64,
    /// Sea-level pressure at the start, Pa.
    pub sea_level_pa: f64,
    /// Weather drift of the sea-level pressure (Gauss-Markov) σ, Pa.
    pub weather_sigma_pa: f64,
    /// Weather drift correlation time, s.
    pub weather_tau_s: f64,
    /// Static-port error coefficient (Δp = k · dynamic pressure; 0 = off).
    pub static_port_coeff: f64,
}

impl Default for BaroConfig {
    fn default() -> Self {
        Self {
            full_scale_pa: 103_421.4,
            error_band_fs: 0.0025,
            noise_pa: 4.0,
            sea_level_pa: 101_325.0,
            weather_sigma_pa: 150.0,
            weather_tau_s: 10_800.0,
            static_port_coeff: 0.0,
        }
    }
}

/// GNSS receiver: position error = Gauss-Markov + white per axis, velocity white,
/// delivery `latency_s` after the time of validity.
#[derive(Debug, Clone, PartialEq)]
pub struct GnssConfig {
    /// Correlated position error σ, north/east, m.
    pub pos_gm_ne_m: f64,
    /// Correlated position error σ, down, m.
    pub pos_gm_d_m: f64,
    /// Correlation time of the position error, s.
    pub pos_gm_tau_s: f64,
    /// White position error σ, north/east, m.
    pub pos_white_ne_m: f64,
    /// White position error σ, down, m.
    pub pos_white_d_m: f64,
    /// Velocity error σ, north/east, m/s.
    pub vel_ne_mps: f64,
    /// Velocity error σ, down, m/s.
    pub vel_d_mps: f64,
    /// Latency (delivery after validity), s.
    pub latency_s: f64,
    /// Mean number of satellites used.
    pub num_sv: u8,
    /// Geoid undulation (ellipsoid − MSL), m.
    pub geoid_undulation_m: f64,
    /// UTC at t = 0 (`[year, month, day, hour, minute, second]`). The default is a fixed
    /// date after 2017 (consumers such as gpsd take a GPS date before 2017 for a week
    /// rollover and move it 1024 weeks on); the live `sim:` source starts at the current
    /// UTC instead (`sensor-publisher --utc-start`).
    pub utc_start: [u16; 6],
}

impl Default for GnssConfig {
    fn default() -> Self {
        Self {
            pos_gm_ne_m: 1.4,
            pos_gm_d_m: 2.8,
            pos_gm_tau_s: 300.0,
            pos_white_ne_m: 0.54,
            pos_white_d_m: 1.08,
            vel_ne_mps: 0.1,
            vel_d_mps: 0.15,
            latency_s: 0.1,
            num_sv: 11,
            geoid_undulation_m: 45.0,
            utc_start: [2026, 6, 15, 9, 0, 0],
        }
    }
}

impl GnssConfig {
    /// Total horizontal per-axis σ, m.
    pub fn sigma_ne_m(&self) -> f64 {
        self.pos_gm_ne_m.hypot(self.pos_white_ne_m)
    }
    /// Total vertical σ, m.
    pub fn sigma_d_m(&self) -> f64 {
        self.pos_gm_d_m.hypot(self.pos_white_d_m)
    }
}

/// One engine harmonic: frequency `order × rpm / 60`.
#[derive(Debug, Clone, PartialEq)]
pub struct Harmonic {
    /// Multiple of the crank frequency (1 = crank, 2 = two-blade propeller, …).
    pub order: f64,
    /// Acceleration amplitude per axis at the reference rpm, g.
    pub accel_g: V3,
    /// Angular-rate amplitude per axis at the reference rpm, °/s.
    pub gyro_dps: V3,
}

/// Engine vibration: harmonics whose amplitude scales with `(rpm / ref_rpm)²`.
#[derive(Debug, Clone, PartialEq)]
pub struct VibrationConfig {
    /// Harmonics.
    pub harmonics: Vec<Harmonic>,
    /// rpm at which the amplitudes apply.
    pub ref_rpm: f64,
    /// Maximum engine speed (for the magnetometer interference scaling), rpm.
    pub max_rpm: f64,
}

impl VibrationConfig {
    /// A piston engine with a two-blade propeller (crank 40 Hz at 2400 rpm).
    pub fn piston_engine() -> Self {
        Self {
            harmonics: vec![
                Harmonic {
                    order: 1.0,
                    accel_g: [0.15, 0.1, 0.4],
                    gyro_dps: [0.3, 0.2, 0.1],
                },
                Harmonic {
                    order: 2.0,
                    accel_g: [0.3, 0.2, 0.9],
                    gyro_dps: [0.4, 0.3, 0.15],
                },
                Harmonic {
                    order: 3.0,
                    accel_g: [0.05, 0.05, 0.25],
                    gyro_dps: [0.1, 0.1, 0.05],
                },
            ],
            ref_rpm: 2400.0,
            max_rpm: 2700.0,
        }
    }
    /// Electric motors of a small fixed-wing UAV or multirotor (~100 Hz, small).
    pub fn electric() -> Self {
        Self {
            harmonics: vec![Harmonic {
                order: 1.0,
                accel_g: [0.05, 0.05, 0.1],
                gyro_dps: [0.1, 0.1, 0.05],
            }],
            ref_rpm: 6000.0,
            max_rpm: 9000.0,
        }
    }
    /// A car's four-cylinder engine (second order dominant), small at the mounting.
    pub fn car() -> Self {
        Self {
            harmonics: vec![
                Harmonic {
                    order: 1.0,
                    accel_g: [0.005, 0.005, 0.01],
                    gyro_dps: [0.02, 0.02, 0.01],
                },
                Harmonic {
                    order: 2.0,
                    accel_g: [0.02, 0.015, 0.04],
                    gyro_dps: [0.05, 0.04, 0.02],
                },
            ],
            ref_rpm: 2500.0,
            max_rpm: 6000.0,
        }
    }
    /// No vibration.
    pub fn none() -> Self {
        Self {
            harmonics: Vec::new(),
            ref_rpm: 1.0,
            max_rpm: 1.0,
        }
    }
}

/// Which optional fields the GNSS receiver reports (replay CSV v1 allows each to be
/// empty; many receivers and telemetry links give none of them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GnssReport {
    /// `hacc_m`, `vacc_m`, `sacc_mps` (and DOPs).
    pub accuracies: bool,
    /// Vertical velocity.
    pub vel_d: bool,
    /// Number of satellites (0 = unknown when off).
    pub num_sv: bool,
}

impl Default for GnssReport {
    fn default() -> Self {
        Self {
            accuracies: true,
            vel_d: true,
            num_sv: true,
        }
    }
}

impl GnssReport {
    /// Blank the fields this receiver does not report.
    pub fn apply(&self, mut f: common::msg::GnssFix) -> common::msg::GnssFix {
        if !self.accuracies {
            f.hacc_m = None;
            f.vacc_m = None;
            f.sacc_mps = None;
            f.hdop = None;
            f.vdop = None;
            f.pdop = None;
        }
        if !self.vel_d {
            f.vel_d_mps = None;
        }
        if !self.num_sv {
            f.num_sv = 0;
        }
        f
    }
}

/// Grade of the simulated inertial and magnetic sensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SensorGrade {
    /// The thesis unit (ADXRS453 gyros, FXOS8700, HSC barometer): the defaults.
    #[default]
    Thesis,
    /// A consumer-grade MEMS IMU (phone or hobby autopilot), uncalibrated: see
    /// [`SensorConfig::consumer_mems`].
    Consumer,
}

impl SensorGrade {
    /// Look a grade up by name (`thesis`, `consumer`).
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "thesis" => Some(Self::Thesis),
            "consumer" => Some(Self::Consumer),
            _ => None,
        }
    }
    /// The grade's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Thesis => "thesis",
            Self::Consumer => "consumer",
        }
    }
}

/// All sensor configurations.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorConfig {
    /// Gyros.
    pub gyro: GyroConfig,
    /// Accelerometer.
    pub accel: AccelConfig,
    /// Magnetometer.
    pub mag: MagConfig,
    /// Barometer.
    pub baro: BaroConfig,
    /// GNSS.
    pub gnss: GnssConfig,
    /// Engine vibration.
    pub vibration: VibrationConfig,
    /// Board temperature at start, °C; it warms by `warmup_c` with a 10-minute time
    /// constant.
    pub temp_start_c: f64,
    /// Board warm-up, °C.
    pub warmup_c: f64,
    /// Optional GNSS fields the receiver reports.
    pub gnss_report: GnssReport,
    /// The inertial part decimates: each IMU output is the mean of its internal samples
    /// over the output interval (a boxcar decimation filter, nulls at the output rate and
    /// its multiples), so vibration at a multiple of the output rate does not alias to a
    /// constant. `false`: point samples of the part's analogue bandwidth (a stream sampled
    /// far above the vibration, or an autopilot's telemetry).
    pub imu_output_average: bool,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            gyro: GyroConfig::default(),
            accel: AccelConfig::default(),
            mag: MagConfig::default(),
            baro: BaroConfig::default(),
            gnss: GnssConfig::default(),
            vibration: VibrationConfig::piston_engine(),
            temp_start_c: 18.0,
            warmup_c: 8.0,
            gnss_report: GnssReport::default(),
            imu_output_average: false,
        }
    }
}

impl SensorConfig {
    /// Replace the inertial and magnetic sensors by an uncalibrated consumer-grade MEMS
    /// unit (a phone or hobby-autopilot IMU such as the MPU-6000/ICM-20602 class, raw
    /// registers with no factory or user calibration applied); vibration, barometer and
    /// GNSS stay as they are.
    ///
    /// | | thesis unit | consumer |
    /// |---|---|---|
    /// | gyro turn-on bias | 0.3–0.73 °/s | 2.9, −3.6, 4.0 °/s (≈ 0.07 rad/s) |
    /// | gyro noise / bias instability | 0.015 °/s/√Hz, 16 °/h | 0.05 °/s/√Hz, 40 °/h |
    /// | gyro scale / non-orthogonality | ≤ 0.9 % / ≤ 2.2 % | ≤ 2 % / ≤ 1.5 % |
    /// | gyro range, resolution | 300 °/s, 1/80 °/s | 2000 °/s, 1/16.4 °/s |
    /// | g-sensitivity | 0.01 °/s/g | 0.1 °/s/g |
    /// | accel bias | ≤ 0.09 m/s² | 0.35, −0.5, 0.45 m/s² |
    /// | accel noise / bias instability | 99 µg/√Hz, 50 µg | 300 µg/√Hz, 200 µg |
    /// | accel scale | ≤ 1.6 % | ≤ 3 % |
    /// | accel range | 4 g | 8 g |
    /// | mag hard iron / noise | ≈ 18 µT / 0.4 µT | ≈ 45 µT / 1.0 µT |
    pub fn consumer_mems(mut self) -> Self {
        let b = 1.0 / G0;
        self.gyro = GyroConfig {
            range_dps: 2000.0,
            lsb_per_dps: 16.4,
            arw_dps_rthz: 0.05,
            bias_instability_dph: 40.0,
            bias_dps: [2.9, -3.6, 4.0],
            scale: [1.012, 0.985, 1.02],
            nonorth: [0.011, -0.015, 0.008],
            mounting: GyroConfig::default().mounting,
            bandwidth_hz: 98.0,
            g_sensitivity_dps_per_g: 0.1,
        };
        self.accel = AccelConfig {
            range_g: 8.0,
            noise_ug_rthz: 300.0,
            bias_instability_ug: 200.0,
            bias_g: [0.35 * b, -0.5 * b, 0.45 * b],
            scale: [1.021, 0.975, 1.03],
            nonorth: [0.008, -0.012, 0.01],
            temp_coeff_mg_per_c: [0.0; 3],
            bandwidth_hz: 218.0,
        };
        self.mag.hard_iron_ut = [32.0, -25.0, 20.0];
        self.mag.noise_ut = 1.0;
        self.mag.soft_iron = [[1.08, 0.04, -0.03], [0.04, 0.94, 0.03], [-0.03, 0.03, 1.02]];
        self
    }

    /// The configuration of `grade` built on this one (thesis: unchanged).
    pub fn with_grade(self, grade: SensorGrade) -> Self {
        match grade {
            SensorGrade::Thesis => self,
            SensorGrade::Consumer => self.consumer_mems(),
        }
    }

    /// Board temperature at `t_s`, °C.
    pub fn board_temp_c(&self, t_s: f64) -> f64 {
        self.temp_start_c + self.warmup_c * (1.0 - (-t_s / 600.0).exp())
    }
}

/// Raw counts of one IMU sample (what the device registers hold).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImuCounts {
    /// ADXRS453 rate counts, 80 LSB/(°/s).
    pub gyro: [i16; 3],
    /// FXOS8700 accelerometer 14-bit counts.
    pub accel: [i16; 3],
    /// Saturated gyro axes.
    pub gyro_clip: [bool; 3],
    /// Saturated accelerometer axes.
    pub accel_clip: [bool; 3],
}

/// Per-run state of the inertial sensors.
pub(crate) struct ImuModel {
    rng: ChaCha8Rng,
    gyro_bi: [BiasInstability; 3],
    accel_bi: [BiasInstability; 3],
    gyro_sigma_dps: f64,
    accel_sigma_g: f64,
    stm: M3,
    ts_inv: M3,
    phases: Vec<[f64; 6]>,
    vib_gain: Vec<(f64, f64)>,
    /// Output interval when the part averages over it (`imu_output_average`), s.
    avg_dt: Option<f64>,
}

fn lp_gain(f: f64, fc: f64) -> f64 {
    1.0 / (1.0 + (f / fc).powi(2)).sqrt()
}

impl ImuModel {
    pub(crate) fn new(cfg: &SensorConfig, rate_hz: f64, mut rng: ChaCha8Rng) -> Self {
        let dt = 1.0 / rate_hz;
        let g = &cfg.gyro;
        let a = &cfg.accel;
        let gw = g.arw_dps_rthz;
        let gb = g.bias_instability_dph / 3600.0;
        let aw = a.noise_ug_rthz;
        let ab = a.bias_instability_ug;
        let gyro_bi = [0, 1, 2].map(|_| BiasInstability::new(gw, gb, dt, &mut rng));
        let accel_bi = [0, 1, 2].map(|_| BiasInstability::new(aw, ab, dt, &mut rng));
        let phases = cfg
            .vibration
            .harmonics
            .iter()
            .map(|_| [0; 6].map(|_| rng.random::<f64>() * std::f64::consts::TAU))
            .collect();
        let ts_inv = inv3(&a.ts()).unwrap_or(I3);
        Self {
            rng,
            gyro_bi,
            accel_bi,
            gyro_sigma_dps: gw * rate_hz.sqrt(),
            accel_sigma_g: aw * 1e-6 * rate_hz.sqrt(),
            stm: g.stm(),
            ts_inv,
            phases,
            vib_gain: cfg
                .vibration
                .harmonics
                .iter()
                .map(|_| (g.bandwidth_hz, a.bandwidth_hz))
                .collect(),
            avg_dt: cfg.imu_output_average.then_some(dt),
        }
    }

    /// One IMU sample: (gyro rad/s, accel m/s², counts).
    pub(crate) fn sample(
        &mut self,
        cfg: &SensorConfig,
        k: &Kinematics,
        vib_factor: f64,
    ) -> ([f64; 3], [f64; 3], ImuCounts) {
        let g = &cfg.gyro;
        let a = &cfg.accel;
        let f_b = k.specific_force_body_mps2;
        let w_dps = scale(k.rate_ib_body_rad_s, 180.0 / std::f64::consts::PI);
        // Vibration (sum of harmonics through each sensor's first-order bandwidth; the
        // phase lag of the filter is a constant per harmonic and folds into its phase).
        let mut vib_g = [0.0; 3];
        let mut vib_w = [0.0; 3];
        let vib = &cfg.vibration;
        if vib_factor > 0.0 && !vib.harmonics.is_empty() {
            let r = k.engine_rpm / vib.ref_rpm;
            let amp = r * r * vib_factor;
            for (i, h) in vib.harmonics.iter().enumerate() {
                let f = h.order * k.engine_rpm / 60.0;
                let (bw_g, bw_a) = self.vib_gain[i];
                let (mut kg, mut ka) = (lp_gain(f, bw_g), lp_gain(f, bw_a));
                let mut th = h.order * k.engine_phase_rad;
                if let Some(dt) = self.avg_dt {
                    // Mean of sin(ωt + φ) over [t − T, t]: sinc(fT) · sin(ωt + φ − ωT/2).
                    let x = std::f64::consts::PI * f * dt;
                    let sinc = if x.abs() < 1e-9 { 1.0 } else { x.sin() / x };
                    kg *= sinc;
                    ka *= sinc;
                    th -= x;
                }
                for ax in 0..3 {
                    vib_g[ax] += amp * ka * h.accel_g[ax] * (th + self.phases[i][ax]).sin();
                    vib_w[ax] += amp * kg * h.gyro_dps[ax] * (th + self.phases[i][3 + ax]).sin();
                }
            }
        }
        // Gyros.
        let u = mv(&self.stm, w_dps);
        let mut counts = ImuCounts::default();
        let mut gyro = [0.0; 3];
        for i in 0..3 {
            let bi = self.gyro_bi[i].step(&mut self.rng);
            let y = u[i]
                + g.bias_dps[i]
                + bi
                + g.g_sensitivity_dps_per_g * (f_b[i] / G0 + vib_g[i])
                + vib_w[i]
                + self.gyro_sigma_dps * gauss(&mut self.rng);
            let clip = y.abs() > g.range_dps;
            let y = y.clamp(-g.range_dps, g.range_dps);
            let c = (y * g.lsb_per_dps).round().clamp(-32768.0, 32767.0) as i16;
            counts.gyro[i] = c;
            counts.gyro_clip[i] = clip;
            gyro[i] = (c as f64 / g.lsb_per_dps).to_radians();
        }
        // Accelerometer.
        let temp = cfg.board_temp_c(k.t_s);
        let fa = mv(&self.ts_inv, scale(f_b, 1.0 / G0));
        let cpg = a.counts_per_g();
        let mut accel = [0.0; 3];
        for i in 0..3 {
            let bi = self.accel_bi[i].step(&mut self.rng) * 1e-6;
            let y = fa[i]
                + a.bias_g[i]
                + bi
                + a.temp_coeff_mg_per_c[i] * 1e-3 * (temp - 25.0)
                + vib_g[i]
                + self.accel_sigma_g * gauss(&mut self.rng);
            let lim = a.range_g;
            let clip = y.abs() >= lim;
            let c = (y * cpg).round().clamp(-8192.0, 8191.0) as i16;
            counts.accel[i] = c;
            counts.accel_clip[i] = clip;
            accel[i] = c as f64 / cpg * G0;
        }
        (gyro, accel, counts)
    }
}

/// Per-run magnetometer state.
pub(crate) struct MagModel {
    rng: ChaCha8Rng,
    /// The last World Magnetic Model evaluation: `(lat rad, lon rad, h m, field NED µT)`.
    wmm_at: Option<(f64, f64, f64, V3)>,
}

/// The World Magnetic Model is evaluated again once the vehicle has moved this far, m:
/// its field changes by a few nT per km (under 0.05 nT here, against the 0.1 µT
/// quantisation), and one evaluation costs ~20 µs — per sample, more than the rest of
/// the simulation.
const WMM_REEVAL_M: f64 = 10.0;

impl MagModel {
    pub(crate) fn new(rng: ChaCha8Rng) -> Self {
        Self { rng, wmm_at: None }
    }

    /// The Earth field at the vehicle, NED µT (the World Magnetic Model's only
    /// re-evaluated after [`WMM_REEVAL_M`] of motion).
    fn earth_field(&mut self, field: &MagFieldModel, k: &Kinematics) -> V3 {
        if !matches!(field, MagFieldModel::Wmm { .. }) {
            return field.field_ned_ut(k.lat_rad, k.lon_rad, k.h_m);
        }
        if let Some((lat, lon, h, b)) = self.wmm_at {
            let r = super::earth::WGS84_A;
            let dn = (k.lat_rad - lat) * r;
            let de = (k.lon_rad - lon) * r * lat.cos();
            let dd = k.h_m - h;
            if dn * dn + de * de + dd * dd < WMM_REEVAL_M * WMM_REEVAL_M {
                return b;
            }
        }
        let b = field.field_ned_ut(k.lat_rad, k.lon_rad, k.h_m);
        self.wmm_at = Some((k.lat_rad, k.lon_rad, k.h_m, b));
        b
    }
    /// (field µT, counts, Earth field NED µT).
    pub(crate) fn sample(
        &mut self,
        cfg: &SensorConfig,
        k: &Kinematics,
    ) -> ([f64; 3], [i16; 3], V3) {
        let m = &cfg.mag;
        let b_ned = self.earth_field(&m.field, k);
        let mut b = mtv(&k.c_nb, b_ned);
        let p = (k.engine_rpm / cfg.vibration.max_rpm.max(1.0)).clamp(0.0, 1.5);
        b = add(b, scale(m.engine_interference_ut, p));
        let y = add(mv(&m.soft_iron, b), m.hard_iron_ut);
        let mut out = [0.0; 3];
        let mut counts = [0i16; 3];
        for i in 0..3 {
            let v = (y[i] + m.noise_ut * gauss(&mut self.rng)).clamp(-m.range_ut, m.range_ut);
            let c = (v / m.lsb_ut).round().clamp(-32768.0, 32767.0) as i16;
            counts[i] = c;
            // Divide by counts per µT (exact for 0.1 µT/LSB) so values print cleanly.
            out[i] = c as f64 / (1.0 / m.lsb_ut);
        }
        (out, counts, b_ned)
    }
}

/// Per-run barometer state.
pub(crate) struct BaroModel {
    rng: ChaCha8Rng,
    weather: GaussMarkov,
    offset_pa: f64,
}

impl BaroModel {
    pub(crate) fn new(cfg: &BaroConfig, rate_hz: f64, mut rng: ChaCha8Rng) -> Self {
        let mut weather = GaussMarkov::new(
            cfg.weather_sigma_pa,
            cfg.weather_tau_s,
            1.0 / rate_hz,
            &mut rng,
        );
        weather.x = 0.0; // start at the configured sea-level pressure
        let eb = cfg.error_band_fs * cfg.full_scale_pa;
        let offset_pa = (rng.random::<f64>() * 2.0 - 1.0) * eb;
        Self {
            rng,
            weather,
            offset_pa,
        }
    }
    /// The fixed offset drawn for this run, Pa.
    pub(crate) fn offset_pa(&self) -> f64 {
        self.offset_pa
    }
    /// (pressure Pa, temperature °C, bridge counts, temperature counts, true static
    /// pressure Pa, sea-level pressure Pa).
    pub(crate) fn sample(
        &mut self,
        cfg: &SensorConfig,
        k: &Kinematics,
    ) -> (f64, f64, u16, u16, f64, f64) {
        let b = &cfg.baro;
        let p0 = b.sea_level_pa + self.weather.step(&mut self.rng);
        let z_msl = k.h_m - cfg.gnss.geoid_undulation_m;
        let p_true = pressure_pa(z_msl, p0);
        let q = 0.5 * density(z_msl, p0) * k.airspeed_mps * k.airspeed_mps;
        let p =
            p_true + b.static_port_coeff * q + self.offset_pa + b.noise_pa * gauss(&mut self.rng);
        let counts = super::raw::hsc_pa_to_counts(p, b.full_scale_pa);
        let t = cfg.board_temp_c(k.t_s);
        let tc = super::raw::hsc_c_to_counts(t);
        (
            super::raw::hsc_counts_to_pa(counts, b.full_scale_pa),
            super::raw::hsc_counts_to_c(tc),
            counts,
            tc,
            p_true,
            p0,
        )
    }
}

/// Per-run GNSS state.
pub(crate) struct GnssModel {
    rng: ChaCha8Rng,
    gm: [GaussMarkov; 3],
    num_sv: f64,
}

impl GnssModel {
    pub(crate) fn new(cfg: &GnssConfig, rate_hz: f64, mut rng: ChaCha8Rng) -> Self {
        let dt = 1.0 / rate_hz;
        let gm = [
            GaussMarkov::new(cfg.pos_gm_ne_m, cfg.pos_gm_tau_s, dt, &mut rng),
            GaussMarkov::new(cfg.pos_gm_ne_m, cfg.pos_gm_tau_s, dt, &mut rng),
            GaussMarkov::new(cfg.pos_gm_d_m, cfg.pos_gm_tau_s, dt, &mut rng),
        ];
        Self {
            rng,
            gm,
            num_sv: cfg.num_sv as f64,
        }
    }
    /// Position error NED (m), velocity error NED (m/s), satellites, HDOP, VDOP.
    pub(crate) fn errors(&mut self, cfg: &GnssConfig) -> (V3, V3, u8, f64, f64) {
        let mut e = [0.0; 3];
        let w = [cfg.pos_white_ne_m, cfg.pos_white_ne_m, cfg.pos_white_d_m];
        for i in 0..3 {
            e[i] = self.gm[i].step(&mut self.rng) + w[i] * gauss(&mut self.rng);
        }
        let v = [
            cfg.vel_ne_mps * gauss(&mut self.rng),
            cfg.vel_ne_mps * gauss(&mut self.rng),
            cfg.vel_d_mps * gauss(&mut self.rng),
        ];
        // Satellite count: slow bounded random walk around the mean.
        let mean = cfg.num_sv as f64;
        self.num_sv += 0.02 * (mean - self.num_sv) + 0.08 * gauss(&mut self.rng);
        self.num_sv = self.num_sv.clamp(4.0, 24.0);
        let nsv = self.num_sv.round() as u8;
        let hdop = 0.45 + 5.5 / self.num_sv;
        (e, v, nsv, hdop, 1.6 * hdop)
    }
}
