//! The versioned calibration file (TOML) and its application in software.
//!
//! Schema, version 1 (every section is optional; units in the key names):
//!
//! ```toml
//! schema = "uavnav-calibration"
//! version = 1
//! device = "unit serial or name"        # optional
//! created = "2026-12-12T01:00:00Z"      # optional, free text
//! source = "accel-cal.csv"              # optional, free text
//!
//! [accel]                               # a_p = T S (a_m − b)   (thesis eq. 17)
//! bias_mps2 = [bx, by, bz]
//! scale = [Sx, Sy, Sz]
//! misalignment = [a_yx, a_zx, a_zy]     # below-diagonal elements of T
//! bias_sigma_mps2 = [..]                # optional 1σ uncertainties
//! scale_sigma = [..]
//! misalignment_sigma = [..]
//! gravity_mps2 = 9.81                   # optional: g used for the fit
//! rms_residual_mps2 = 0.001             # optional
//!
//! [gyro]                                # y − b = S T M u       (thesis eq. 18)
//! method = "known-angles"               # or "gravity"
//! bias_rad_s = [..]
//! scale = [..]
//! nonorthogonality = [alpha, beta, gamma]
//! mounting = [[..], [..], [..]]         # M, row-major
//! rms_residual_deg = 0.01               # optional
//!
//! [mag]                                 # m_c = W (m − h)
//! hard_iron_ut = [..]
//! soft_iron = [[..], [..], [..]]        # W, symmetric, row-major
//! field_ut = 49.0                       # field magnitude after correction
//! rms_residual_ut = 0.1                 # optional
//! coverage = 0.95                       # optional
//!
//! [noise.gyro]                          # Allan-variance coefficients, SI units
//! sample_rate_hz = 500.0
//! [noise.gyro.x]                        # also .y, .z; every key optional
//! random_walk = 2.6e-4                  # N, (rad/s)/√Hz
//! bias_instability = 7.8e-5             # B, rad/s
//! bias_instability_tau_s = 50.0         # τ at the Allan minimum
//! rate_random_walk = 1e-6               # K, (rad/s)·√Hz
//! quantization = 1e-6                   # Q, rad
//! ramp = 1e-8                           # R, rad/s²
//! # [noise.accel] (m/s² based), [noise.mag] (µT based) likewise
//! ```
//!
//! [`Corrector`] applies a validated file to `ImuSample` and `MagSample`.

use std::path::Path;

use common::msg::{ImuData, ImuSample, MagSample};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::accel::AccelModel;
use super::allan::NoiseFit;
use super::gyro::GyroModel;
use super::mag::MagModel;
use super::{CalibError, Result};

/// Value of the `schema` key.
pub const SCHEMA: &str = "uavnav-calibration";
/// The schema version written by this code.
pub const VERSION: u32 = 1;

/// Accelerometer section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccelSection {
    /// Bias `b`, m/s².
    pub bias_mps2: [f64; 3],
    /// `[S_x, S_y, S_z]`.
    pub scale: [f64; 3],
    /// `[α_yx, α_zx, α_zy]`.
    pub misalignment: [f64; 3],
    /// 1σ of the bias, m/s².
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bias_sigma_mps2: Option<[f64; 3]>,
    /// 1σ of the scale.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale_sigma: Option<[f64; 3]>,
    /// 1σ of the misalignment.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub misalignment_sigma: Option<[f64; 3]>,
    /// Gravity used for the fit, m/s².
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity_mps2: Option<f64>,
    /// RMS of `|a_p| − g` over the positions, m/s².
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_residual_mps2: Option<f64>,
}

impl AccelSection {
    /// The model.
    pub fn model(&self) -> AccelModel {
        AccelModel {
            misalignment: self.misalignment,
            scale: self.scale,
            bias_mps2: self.bias_mps2,
        }
    }
    /// A section from a model (no uncertainties).
    pub fn from_model(m: &AccelModel) -> Self {
        Self {
            bias_mps2: m.bias_mps2,
            scale: m.scale,
            misalignment: m.misalignment,
            bias_sigma_mps2: None,
            scale_sigma: None,
            misalignment_sigma: None,
            gravity_mps2: None,
            rms_residual_mps2: None,
        }
    }
}

/// Gyro section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroSection {
    /// `known-angles` or `gravity`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<String>,
    /// Bias, rad/s.
    pub bias_rad_s: [f64; 3],
    /// `[S_x, S_y, S_z]`.
    pub scale: [f64; 3],
    /// `[α, β, γ]`.
    pub nonorthogonality: [f64; 3],
    /// Mounting rotation `M`, row-major.
    pub mounting: [[f64; 3]; 3],
    /// RMS residual of the calibration rotations, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_residual_deg: Option<f64>,
}

impl GyroSection {
    /// The model.
    pub fn model(&self) -> GyroModel {
        GyroModel {
            bias_rad_s: self.bias_rad_s,
            scale: self.scale,
            nonorthogonality: self.nonorthogonality,
            mounting: self.mounting,
        }
    }
    /// A section from a model.
    pub fn from_model(m: &GyroModel, method: &str) -> Self {
        Self {
            method: Some(method.to_string()),
            bias_rad_s: m.bias_rad_s,
            scale: m.scale,
            nonorthogonality: m.nonorthogonality,
            mounting: m.mounting,
            rms_residual_deg: None,
        }
    }
}

/// Magnetometer section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MagSection {
    /// Hard-iron offset, µT.
    pub hard_iron_ut: [f64; 3],
    /// Soft-iron correction `W`, row-major.
    pub soft_iron: [[f64; 3]; 3],
    /// Field magnitude after correction, µT.
    pub field_ut: f64,
    /// RMS residual, µT.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_residual_ut: Option<f64>,
    /// Coverage fraction of the calibration data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coverage: Option<f64>,
}

impl MagSection {
    /// The model.
    pub fn model(&self) -> MagModel {
        MagModel {
            hard_iron_ut: self.hard_iron_ut,
            soft_iron: self.soft_iron,
        }
    }
}

/// Allan-variance coefficients of one axis, SI units of the signal (see module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseAxis {
    /// N (random walk; white-noise density), units/√Hz.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random_walk: Option<f64>,
    /// B (bias instability), units.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bias_instability: Option<f64>,
    /// τ of the Allan minimum, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bias_instability_tau_s: Option<f64>,
    /// K (rate random walk), units·√Hz.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_random_walk: Option<f64>,
    /// Q (quantisation), units·s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantization: Option<f64>,
    /// R (ramp), units/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ramp: Option<f64>,
}

impl From<&NoiseFit> for NoiseAxis {
    fn from(f: &NoiseFit) -> Self {
        Self {
            random_walk: f.random_walk.map(|t| t.value),
            bias_instability: f.bias_instability.map(|b| b.value),
            bias_instability_tau_s: f.bias_instability.map(|b| b.tau_s),
            rate_random_walk: f.rate_random_walk.map(|t| t.value),
            quantization: f.quantization.map(|t| t.value),
            ramp: f.ramp.map(|t| t.value),
        }
    }
}

/// Noise coefficients of one sensor triad.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSensor {
    /// Sample rate of the analysed data, Hz.
    pub sample_rate_hz: f64,
    /// x axis.
    #[serde(default)]
    pub x: NoiseAxis,
    /// y axis.
    #[serde(default)]
    pub y: NoiseAxis,
    /// z axis.
    #[serde(default)]
    pub z: NoiseAxis,
}

/// Noise section.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSection {
    /// Gyro (rad/s based).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro: Option<NoiseSensor>,
    /// Accelerometer (m/s² based).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel: Option<NoiseSensor>,
    /// Magnetometer (µT based).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mag: Option<NoiseSensor>,
}

/// A calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// Always [`SCHEMA`].
    pub schema: String,
    /// Schema version ([`VERSION`]).
    pub version: u32,
    /// Device name or serial.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    /// Creation time, free text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub created: Option<String>,
    /// Data source, free text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Accelerometer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel: Option<AccelSection>,
    /// Gyros.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro: Option<GyroSection>,
    /// Magnetometer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mag: Option<MagSection>,
    /// Noise coefficients.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseSection>,
}

impl Default for CalibrationFile {
    fn default() -> Self {
        Self {
            schema: SCHEMA.to_string(),
            version: VERSION,
            device: None,
            created: None,
            source: None,
            accel: None,
            gyro: None,
            mag: None,
            noise: None,
        }
    }
}

fn fin(name: &str, v: &[f64]) -> Result<()> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(CalibError::File(format!("{name}: non-finite value")))
    }
}

fn rng(name: &str, v: &[f64], lo: f64, hi: f64) -> Result<()> {
    fin(name, v)?;
    match v.iter().find(|x| !(lo..=hi).contains(*x)) {
        Some(x) => Err(CalibError::File(format!(
            "{name}: {x} outside [{lo}, {hi}]"
        ))),
        None => Ok(()),
    }
}

fn flat(m: &[[f64; 3]; 3]) -> [f64; 9] {
    [
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    ]
}

impl CalibrationFile {
    /// Checks schema, version and the plausibility of every value: finite, scales within
    /// 0.5..2, misalignments below 0.2, accelerometer bias below 2 g, gyro bias below
    /// 0.5 rad/s, mounting a rotation to 0.05 (Frobenius), soft iron symmetric positive
    /// definite with eigenvalues 0.2..5 (relative to their geometric mean), hard iron
    /// below 2000 µT, noise coefficients finite and non-negative.
    pub fn validate(&self) -> Result<()> {
        if self.schema != SCHEMA {
            return Err(CalibError::File(format!(
                "schema `{}`, expected `{SCHEMA}`",
                self.schema
            )));
        }
        if self.version != VERSION {
            return Err(CalibError::File(format!(
                "version {} is not supported (this build reads version {VERSION})",
                self.version
            )));
        }
        if let Some(a) = &self.accel {
            rng("accel.bias_mps2", &a.bias_mps2, -20.0, 20.0)?;
            rng("accel.scale", &a.scale, 0.5, 2.0)?;
            rng("accel.misalignment", &a.misalignment, -0.2, 0.2)?;
            for s in [&a.bias_sigma_mps2, &a.scale_sigma, &a.misalignment_sigma]
                .into_iter()
                .flatten()
            {
                rng("accel sigma", s, 0.0, f64::MAX)?;
            }
        }
        if let Some(g) = &self.gyro {
            rng("gyro.bias_rad_s", &g.bias_rad_s, -0.5, 0.5)?;
            rng("gyro.scale", &g.scale, 0.5, 2.0)?;
            rng("gyro.nonorthogonality", &g.nonorthogonality, -0.2, 0.2)?;
            fin("gyro.mounting", &flat(&g.mounting))?;
            let e = g.model().mounting_orthogonality_error();
            if e > 0.05 {
                return Err(CalibError::File(format!(
                    "gyro.mounting is not a rotation (‖MMᵀ−I‖ = {e:.3})"
                )));
            }
            if let Some(m) = &g.method {
                if m != "known-angles" && m != "gravity" {
                    return Err(CalibError::File(format!("gyro.method `{m}`")));
                }
            }
        }
        if let Some(m) = &self.mag {
            rng("mag.hard_iron_ut", &m.hard_iron_ut, -2000.0, 2000.0)?;
            rng("mag.field_ut", &[m.field_ut], 1.0, 2000.0)?;
            let w = &m.soft_iron;
            fin("mag.soft_iron", &flat(w))?;
            for (i, j) in [(0, 1), (0, 2), (1, 2)] {
                if (w[i][j] - w[j][i]).abs() > 1e-9 * (1.0 + w[i][j].abs()) {
                    return Err(CalibError::File("mag.soft_iron is not symmetric".into()));
                }
            }
            let eig = m.model().w().symmetric_eigen().eigenvalues;
            if eig.min() <= 0.0 {
                return Err(CalibError::File(
                    "mag.soft_iron is not positive definite".into(),
                ));
            }
            let gm = eig.product().cbrt();
            if eig.min() / gm < 0.2 || eig.max() / gm > 5.0 {
                return Err(CalibError::File(
                    "mag.soft_iron scale factors outside 0.2..5".into(),
                ));
            }
        }
        if let Some(n) = &self.noise {
            for (name, s) in [("gyro", &n.gyro), ("accel", &n.accel), ("mag", &n.mag)] {
                if let Some(s) = s {
                    rng(
                        &format!("noise.{name}.sample_rate_hz"),
                        &[s.sample_rate_hz],
                        1e-6,
                        1e7,
                    )?;
                    for ax in [&s.x, &s.y, &s.z] {
                        let v: Vec<f64> = [
                            ax.random_walk,
                            ax.bias_instability,
                            ax.bias_instability_tau_s,
                            ax.rate_random_walk,
                            ax.quantization,
                            ax.ramp,
                        ]
                        .into_iter()
                        .flatten()
                        .collect();
                        rng(&format!("noise.{name}"), &v, 0.0, f64::MAX)?;
                    }
                }
            }
        }
        Ok(())
    }

    /// Parses and validates TOML text.
    pub fn from_toml(s: &str) -> Result<Self> {
        let f: Self = toml::from_str(s).map_err(|e| CalibError::File(e.to_string()))?;
        f.validate()?;
        Ok(f)
    }

    /// Validates and serialises to TOML.
    pub fn to_toml(&self) -> Result<String> {
        self.validate()?;
        toml::to_string_pretty(self).map_err(|e| CalibError::File(e.to_string()))
    }

    /// Loads and validates a file.
    pub fn load(path: &Path) -> Result<Self> {
        let s = std::fs::read_to_string(path)?;
        Self::from_toml(&s).map_err(|e| CalibError::File(format!("{}: {e}", path.display())))
    }

    /// Validates and writes a file (atomically: a temporary file is renamed).
    pub fn save(&self, path: &Path) -> Result<()> {
        let s = self.to_toml()?;
        let tmp = path.with_extension("toml.tmp");
        std::fs::write(&tmp, s)?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    /// Loads `path` if it exists (to add a section to it), otherwise a new empty file.
    pub fn load_or_default(path: &Path) -> Result<Self> {
        if path.exists() {
            Self::load(path)
        } else {
            Ok(Self::default())
        }
    }
}

use common::ibl::crc32;

/// Length of the firmware's binary calibration table (`firmware::calib`, format 1).
pub const FIRMWARE_TABLE_LEN: usize = 8 + 4 * 39 + 4;

impl CalibrationFile {
    /// The binary table the sensor-board firmware receives over IBL (`firmware::calib`
    /// format 1: `"UCAL"`, format u16 = 1, `version` u16, 39 little-endian f32 — accel
    /// α_yx α_zx α_zy, `S_a[3]`, `b_a[3]` m/s² | gyro `S_g[3]`, α_g β_g γ_g, `M_g[9]`, `b_g[3]` rad/s |
    /// mag `h[3]` µT, `W[9]` — then the CRC-32/ISO-HDLC of the preceding bytes). Missing
    /// sections are sent as the identity calibration. Upload it with the IBL
    /// calibration frames (`CalBegin`, `CalChunk`…, `CalCommit`).
    pub fn firmware_table(&self, version: u16) -> Result<Vec<u8>> {
        self.validate()?;
        let a = self.accel.as_ref().map(|a| a.model()).unwrap_or_default();
        let g = self.gyro.as_ref().map(|g| g.model()).unwrap_or_default();
        let m = self.mag.as_ref().map(|m| m.model()).unwrap_or_default();
        let mut v: Vec<f64> = Vec::with_capacity(39);
        v.extend(a.misalignment);
        v.extend(a.scale);
        v.extend(a.bias_mps2);
        v.extend(g.scale);
        v.extend(g.nonorthogonality);
        v.extend(flat(&g.mounting));
        v.extend(g.bias_rad_s);
        v.extend(m.hard_iron_ut);
        v.extend(flat(&m.soft_iron));
        let mut b = Vec::with_capacity(FIRMWARE_TABLE_LEN);
        b.extend_from_slice(b"UCAL");
        b.extend_from_slice(&1u16.to_le_bytes());
        b.extend_from_slice(&version.to_le_bytes());
        for x in v {
            let f = x as f32;
            if !f.is_finite() {
                return Err(CalibError::File(format!("value {x} does not fit an f32")));
            }
            b.extend_from_slice(&f.to_le_bytes());
        }
        let crc = crc32(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        debug_assert_eq!(b.len(), FIRMWARE_TABLE_LEN);
        Ok(b)
    }
}

/// A validated calibration ready to apply (matrices precomputed).
#[derive(Debug, Clone)]
pub struct Corrector {
    accel: Option<(Matrix3<f64>, Vector3<f64>)>,
    gyro: Option<(Matrix3<f64>, Vector3<f64>)>,
    mag: Option<(Matrix3<f64>, Vector3<f64>)>,
}

impl Corrector {
    /// Builds a corrector from a file (validated first).
    pub fn new(f: &CalibrationFile) -> Result<Self> {
        f.validate()?;
        let gyro = match &f.gyro {
            Some(g) => {
                let m = g.model();
                let kinv = m
                    .k()
                    .try_inverse()
                    .ok_or_else(|| CalibError::File("gyro S T M is singular".into()))?;
                Some((kinv, Vector3::from(m.bias_rad_s)))
            }
            None => None,
        };
        Ok(Self {
            accel: f.accel.as_ref().map(|a| {
                let m = a.model();
                (m.ts(), Vector3::from(m.bias_mps2))
            }),
            gyro,
            mag: f.mag.as_ref().map(|m| {
                let mm = m.model();
                (mm.w(), Vector3::from(mm.hard_iron_ut))
            }),
        })
    }

    fn lin(c: &Option<(Matrix3<f64>, Vector3<f64>)>, v: [f64; 3], k: f64) -> [f64; 3] {
        match c {
            Some((m, b)) => {
                let r = m * (Vector3::from(v) - b * k);
                [r.x, r.y, r.z]
            }
            None => v,
        }
    }

    /// Corrects an IMU sample (rates or increments; for increments the biases are scaled
    /// by the interval). Time stamp, temperature and clip flags are kept.
    pub fn imu(&self, s: &ImuSample) -> ImuSample {
        let data = match s.data {
            ImuData::Rate {
                gyro_rad_s,
                accel_mps2,
            } => ImuData::Rate {
                gyro_rad_s: Self::lin(&self.gyro, gyro_rad_s, 1.0),
                accel_mps2: Self::lin(&self.accel, accel_mps2, 1.0),
            },
            ImuData::Delta {
                dt_s,
                dtheta_rad,
                dvel_mps,
            } => ImuData::Delta {
                dt_s,
                dtheta_rad: Self::lin(&self.gyro, dtheta_rad, dt_s),
                dvel_mps: Self::lin(&self.accel, dvel_mps, dt_s),
            },
        };
        ImuSample { data, ..*s }
    }

    /// Corrects a magnetometer sample.
    pub fn mag(&self, s: &MagSample) -> MagSample {
        MagSample {
            t_us: s.t_us,
            field_ut: Self::lin(&self.mag, s.field_ut, 1.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> CalibrationFile {
        let a = super::super::accel::thesis_table9();
        let mut g = super::super::gyro::thesis_table10();
        // Table 10's M is orthogonal to ~1e-4: fine for validation.
        g.bias_rad_s = [0.01, -0.01, 0.005];
        CalibrationFile {
            device: Some("unit 1".into()),
            accel: Some(AccelSection::from_model(&a)),
            gyro: Some(GyroSection::from_model(&g, "known-angles")),
            mag: Some(MagSection {
                hard_iron_ut: [10.0, -5.0, 20.0],
                soft_iron: [[1.02, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.0]],
                field_ut: 49.0,
                rms_residual_ut: Some(0.1),
                coverage: Some(0.9),
            }),
            noise: Some(NoiseSection {
                gyro: Some(NoiseSensor {
                    sample_rate_hz: 500.0,
                    x: NoiseAxis {
                        random_walk: Some(2.6e-4),
                        ..Default::default()
                    },
                    ..Default::default()
                }),
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    #[test]
    fn toml_round_trip() {
        let f = sample();
        let s = f.to_toml().unwrap();
        assert!(s.contains("schema = \"uavnav-calibration\""));
        let g = CalibrationFile::from_toml(&s).unwrap();
        assert_eq!(f, g);
    }

    #[test]
    fn rejects_bad_files() {
        let mut f = sample();
        f.version = 2;
        assert!(f.validate().unwrap_err().to_string().contains("version 2"));
        let mut f = sample();
        f.accel.as_mut().unwrap().scale[1] = f64::NAN;
        assert!(f.validate().is_err());
        let mut f = sample();
        f.mag.as_mut().unwrap().soft_iron[0][1] = 0.3;
        assert!(f.validate().unwrap_err().to_string().contains("symmetric"));
        assert!(CalibrationFile::from_toml("schema = \"x\"\nversion = 1\n").is_err());
        assert!(CalibrationFile::from_toml(
            "schema = \"uavnav-calibration\"\nversion = 1\nfoo = 1\n"
        )
        .is_err());
    }

    #[test]
    fn apply_inverts_the_error_models() {
        let f = sample();
        let c = Corrector::new(&f).unwrap();
        let am = f.accel.as_ref().unwrap().model();
        let gm = f.gyro.as_ref().unwrap().model();
        let truth_a = [1.0, -2.0, -9.5];
        let truth_g = [0.1, 0.2, -0.3];
        let s = ImuSample {
            t_us: 7,
            data: ImuData::Rate {
                gyro_rad_s: gm.distort(truth_g),
                accel_mps2: am.distort(truth_a).unwrap(),
            },
            temp_c: None,
            clip: Default::default(),
        };
        let (g, a) = c.imu(&s).rate_and_force();
        for k in 0..3 {
            assert!((g[k] - truth_g[k]).abs() < 1e-12);
            assert!((a[k] - truth_a[k]).abs() < 1e-12);
        }
        // Increments: same result after dividing by dt.
        let dt = 0.002;
        let ga = gm.distort(truth_g);
        let aa = am.distort(truth_a).unwrap();
        let d = ImuSample {
            data: ImuData::Delta {
                dt_s: dt,
                dtheta_rad: ga.map(|v| v * dt),
                dvel_mps: aa.map(|v| v * dt),
            },
            ..s
        };
        let (g2, a2) = c.imu(&d).rate_and_force();
        for k in 0..3 {
            assert!((g2[k] - truth_g[k]).abs() < 1e-9);
            assert!((a2[k] - truth_a[k]).abs() < 1e-9);
        }
        let m = c.mag(&MagSample {
            t_us: 1,
            field_ut: [10.0, -5.0, 20.0],
        });
        assert_eq!(m.field_ut, [0.0, 0.0, 0.0]);
    }
}
