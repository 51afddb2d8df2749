//! The `eskf` on the real PX4 octocopter flight (`shared/data/px4-octocopter-2015.csv`),
//! compared with the PX4 firmware's own onboard estimate recorded in the file (the file's
//! `truth` rows are **not** ground truth: see `shared/data/README.md`).
//!
//! Settings for this log: GNSS time stamps are arrival times (the firmware assumed a
//! 0.2 s receiver delay), multirotor vibration (PX4's default IMU noise,
//! `EKF2_GYR_NOISE` 0.015 rad/s, `EKF2_ACC_NOISE` 0.35 m/s²), declination of the site
//! (WMM-2015 at 40.47° N, 86.97° W: about −4.6°). The test is skipped when the file is
//! absent.
//!
//! Heading: the reference's heading is ~12° below the eskf's, and it is the reference
//! that disagrees with the GNSS accelerations (see the assertions at the end).

use common::geo::{deg2rad, euler_to_quat, quat_rotate};
use common::msg::SolutionStatus;
use common::replay::{read_all, ReplayRecord};
use ekf_worker::eskf::{Eskf, EskfParams};
use ekf_worker::estimator::Estimator;

const FILE: &str = "../../shared/data/px4-octocopter-2015.csv";

fn wrap_deg(a: f64) -> f64 {
    (a + 540.0).rem_euclid(360.0) - 180.0
}

/// Heading offset (deg) between an attitude history and the GNSS: the rotation about
/// down that best maps the horizontal specific force, resolved in NED with that
/// attitude and averaged over ±0.4 s, onto the horizontal acceleration from central
/// differences of the GNSS velocity (both are the horizontal acceleration; the least-
/// squares angle is `arg Σ a·conj(f)` with both as complex numbers N + iE). Positive:
/// the attitude's heading is smaller than the one the GNSS supports. Epochs with less
/// than 0.3 m/s² horizontal acceleration are left out.
fn gnss_heading_offset_deg(
    f_ned: &[(u64, [f64; 2])],
    gnss_vel: &[(u64, [f64; 2])],
) -> (f64, usize) {
    let (mut re, mut im, mut n) = (0.0, 0.0, 0);
    for w in gnss_vel.windows(5) {
        let (t0, v0) = w[0];
        let (t4, v4) = w[4];
        let dt = (t4 - t0) as f64 * 1e-6;
        let a = [(v4[0] - v0[0]) / dt, (v4[1] - v0[1]) / dt];
        if a[0].hypot(a[1]) < 0.3 {
            continue;
        }
        let (mut fs, mut k) = ([0.0; 2], 0);
        for (_, f) in f_ned.iter().filter(|(t, _)| *t >= t0 && *t < t4) {
            fs[0] += f[0];
            fs[1] += f[1];
            k += 1;
        }
        if k < 5 {
            continue;
        }
        let f = [fs[0] / k as f64, fs[1] / k as f64];
        // a · conj(f)
        re += a[0] * f[0] + a[1] * f[1];
        im += a[1] * f[0] - a[0] * f[1];
        n += 1;
    }
    (im.atan2(re).to_degrees(), n)
}

#[test]
fn eskf_on_the_px4_octocopter_log() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(FILE);
    let Ok(f) = std::fs::File::open(&path) else {
        eprintln!("{} not found: skipped", path.display());
        return;
    };
    let (recs, _, _) = read_all(std::io::BufReader::new(f)).unwrap();
    let mut e = Eskf::with_params(
        "eskf-px4log",
        EskfParams {
            gnss_delay_s: 0.2,
            gyro_noise: 0.015,
            accel_noise: 0.35,
            mag_declination_deg: -4.6,
            ..EskfParams::default()
        },
    );
    let (mut n, mut sr, mut sp, mut sy, mut sh, mut sv) = (0usize, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut my = 0.0;
    let mut t0 = None;
    let mut rejected = 0;
    // Horizontal specific force in NED by each attitude history, GNSS velocity (at its
    // time of validity, 0.2 s before arrival).
    let (mut f_eskf, mut f_px4, mut gvel) = (Vec::new(), Vec::new(), Vec::new());
    let mut last_f = None;
    for r in &recs {
        if let ReplayRecord::Gnss(g) = r {
            if let (Some(vn), Some(ve)) = (g.vel_n_mps, g.vel_e_mps) {
                gvel.push((g.t_us.saturating_sub(200_000), [vn, ve]));
            }
        }
        let res = match r {
            ReplayRecord::Imu(s) => {
                let res = e.feed_imu(s);
                let f = s.rate_and_force().1;
                last_f = Some(f);
                let st = e.state();
                if st.status != SolutionStatus::Invalid {
                    let fe = quat_rotate(st.quat_nb, f);
                    f_eskf.push((s.t_us, [fe[0], fe[1]]));
                }
                res
            }
            ReplayRecord::Mag(m) => e.feed_mag(m),
            ReplayRecord::Baro(b) => e.feed_baro(b),
            ReplayRecord::Gnss(g) => e.feed_gnss(g),
            ReplayRecord::Truth(tr) => {
                let t = *t0.get_or_insert(tr.t_us);
                let s = e.state();
                if let (Some(f), Some(r0), Some(p0), Some(y0)) =
                    (last_f, tr.roll_deg, tr.pitch_deg, tr.yaw_deg)
                {
                    let q = euler_to_quat(deg2rad(r0), deg2rad(p0), deg2rad(y0));
                    let fp = quat_rotate(q, f);
                    f_px4.push((tr.t_us, [fp[0], fp[1]]));
                }
                // Statistics from 15 s on (alignment and GNSS settling before).
                if s.status == SolutionStatus::Invalid || tr.t_us < t + 15_000_000 {
                    continue;
                }
                let (Some(r0), Some(p0), Some(y0), Some(la), Some(lo)) = (
                    tr.roll_deg,
                    tr.pitch_deg,
                    tr.yaw_deg,
                    tr.lat_deg,
                    tr.lon_deg,
                ) else {
                    continue;
                };
                let er = wrap_deg(s.roll_deg - r0);
                let ep = wrap_deg(s.pitch_deg - p0);
                let ey = wrap_deg(s.yaw_deg - y0);
                let en = (s.lat_deg - la).to_radians() * 6_369_000.0;
                let ee = (s.lon_deg - lo).to_radians() * 6_388_000.0 * la.to_radians().cos();
                let ev = [tr.vn, tr.ve, tr.vd]
                    .iter()
                    .zip(s.vel_ned_mps)
                    .map(|(t, v)| t.map_or(0.0, |t| (v - t).powi(2)))
                    .sum::<f64>();
                sr += er * er;
                sp += ep * ep;
                sy += ey * ey;
                my += ey;
                sh += en * en + ee * ee;
                sv += ev;
                n += 1;
                continue;
            }
            _ => continue,
        };
        if res.is_err() {
            rejected += 1;
        }
    }
    let rms = |s: f64| (s / n.max(1) as f64).sqrt();
    let s = e.state();
    let mean_y = my / n.max(1) as f64;
    let (off_eskf, k_e) = gnss_heading_offset_deg(&f_eskf, &gvel);
    let (off_px4, k_p) = gnss_heading_offset_deg(&f_px4, &gvel);
    let mn = s.mag_earth_ut.unwrap();
    eprintln!(
        "px4 log heading: eskf − PX4 mean {mean_y:.2}°, RMS about the mean {:.2}°; \
         heading offset against the GNSS accelerations: eskf {off_eskf:+.1}° ({k_e} epochs), \
         PX4 {off_px4:+.1}° ({k_p}); eskf field declination {:.1}°, body bias {:?} µT",
        (rms(sy).powi(2) - mean_y * mean_y).max(0.0).sqrt(),
        mn[1].atan2(mn[0]).to_degrees(),
        s.mag_bias_ut.unwrap()
    );
    eprintln!(
        "px4 log: {n} epochs; eskf − PX4 onboard estimate RMS: roll {:.2}° pitch {:.2}° \
         yaw {:.2}° horizontal {:.2} m velocity {:.3} m/s; rejected inputs {rejected}; \
         final status {:?}, resets {:?}, counters {:?}",
        rms(sr),
        rms(sp),
        rms(sy),
        rms(sh),
        rms(sv),
        s.status,
        s.resets,
        e.counters()
    );
    assert!(n > 3000, "{n} epochs compared");
    assert_eq!(s.status, SolutionStatus::Valid, "{:?}", s.flags);
    assert!(
        rms(sr) < 3.0 && rms(sp) < 3.0,
        "roll/pitch differ from PX4 by > 3°"
    );
    // Heading: the reference is the 2015 firmware's magnetometer-only heading
    // (tilt-compensated field + declination, no magnetometer bias state), and the logged
    // field still carries a hard-iron residual of about 4–5 µT: its horizontal strength is
    // 24–25 µT while the nose points north and 17–19 µT while it points east, which a
    // calibrated magnetometer cannot show. The eskf estimates the body bias and the
    // Earth field and is held by the GNSS accelerations: its heading agrees with them to
    // about 1°, the reference's is ~17° short of them, and the two differ by an almost
    // constant ~12° (measured: mean 11.7°, 4.7° RMS about it, 12.6° RMS). The difference
    // is the reference's, so the test pins the agreement with the GNSS instead.
    assert!(
        k_e > 150 && k_p > 150,
        "{k_e} {k_p} epochs with acceleration"
    );
    assert!(
        off_eskf.abs() < 5.0,
        "eskf heading {off_eskf:+.1}° from the GNSS accelerations"
    );
    assert!(
        off_px4 > 8.0,
        "the reference's heading offset {off_px4:+.1}° (documented above) changed"
    );
    assert!(
        (5.0..18.0).contains(&mean_y) && rms(sy) < 16.0,
        "eskf − PX4 heading mean {mean_y:.1}°, RMS {:.1}°",
        rms(sy)
    );
    assert!(
        rms(sh) < 5.0,
        "horizontal position differs from PX4 by > 5 m"
    );
}
