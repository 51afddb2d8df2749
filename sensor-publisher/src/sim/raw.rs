//! Raw device words: what the sensor-board firmware's drivers receive from the thesis
//! hardware. Every encoder here has a matching decoder so tests (and hardware-in-the-loop
//! runs) can check the round trip.
//!
//! # ADXRS453 sensor-data response (32 bits, sent MSB first on SPI)
//!
//! | bits | field |
//! |---|---|
//! | 31:29 | SQ2:SQ0, the sequence bits echoed from the command |
//! | 28 | P0: makes bits 31:16 odd parity |
//! | 27:26 | ST1:ST0 status: `00` invalid data, `01` valid sensor data, `10` self-test data, `11` read/write response |
//! | 25:10 | rate, 16-bit two's complement, 80 LSB/(°/s) |
//! | 9:8 | 0 |
//! | 7:1 | fault bits PLL (7), Q (6), NVM (5), POR (4), PWR (3), CST (2), CHK (1) |
//! | 0 | P1: makes the whole 32-bit word odd parity |
//!
//! # FXOS8700 hybrid-mode burst (13 bytes from register 0x00 with auto-increment)
//!
//! `STATUS` (0x0F: ZYXDR|ZDR|YDR|XDR, bit 7 ZYXOW on overrun), then accelerometer X, Y,
//! Z as MSB, LSB pairs holding the **14-bit two's complement value left-justified** in
//! 16 bits (value << 2), then magnetometer X, Y, Z as MSB, LSB pairs of 16-bit two's
//! complement. Sensitivity: 4096 / 2048 / 1024 counts per g for ±2 / ±4 / ±8 g;
//! 0.1 µT per count for the magnetometer.
//!
//! # Honeywell HSC I²C read (4 bytes)
//!
//! byte 0 = status (bits 7:6: `00` normal, `01` command mode, `10` stale data,
//! `11` diagnostic) | bridge counts `[13:8]`; byte 1 = bridge counts `[7:0]`; byte 2 =
//! temperature counts `[10:3]`; byte 3 bits 7:5 = temperature counts `[2:0]`, bits 4:0 = 0.
//! Transfer function (10 %–90 % calibration, "A"): `counts = 0.8·16383·(P − Pmin)/(Pmax
//! − Pmin) + 0.1·16383`; temperature `T = counts/2047·200 − 50` °C.
//!
//! # GNSS
//!
//! UBX NAV-PVT (class 0x01, id 0x07, 92-byte payload, u-blox 8 / M8 layout, Fletcher
//! checksum) and NMEA 0183 `$GNGGA` + `$GNRMC` sentences (XOR checksum), both encoded by
//! `common::ubx` / `common::nmea`, whose parsers the firmware uses.

use common::msg::GnssFix;

/// Odd-parity helper: true if `x` has an even number of set bits.
fn even_bits(x: u32) -> bool {
    x.count_ones() % 2 == 0
}

/// ADXRS453 fault bits (low byte of the sensor-data response).
pub mod adxrs453_fault {
    /// PLL failure.
    pub const PLL: u8 = 1 << 7;
    /// Quadrature error.
    pub const Q: u8 = 1 << 6;
    /// NVM error.
    pub const NVM: u8 = 1 << 5;
    /// Power-on reset.
    pub const POR: u8 = 1 << 4;
    /// Power regulation failure.
    pub const PWR: u8 = 1 << 3;
    /// Continuous self-test failure.
    pub const CST: u8 = 1 << 2;
    /// Check (fault-generation) bit.
    pub const CHK: u8 = 1 << 1;
}

/// Encode an ADXRS453 sensor-data response.
pub fn adxrs453_response(seq: u8, status: u8, rate_counts: i16, faults: u8) -> u32 {
    let mut w: u32 = ((seq as u32 & 7) << 29)
        | ((status as u32 & 3) << 26)
        | ((rate_counts as u16 as u32) << 10)
        | ((faults as u32) & 0xFE);
    if even_bits(w >> 16) {
        w |= 1 << 28;
    }
    if even_bits(w) {
        w |= 1;
    }
    w
}

/// A decoded ADXRS453 sensor-data response.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Adxrs453Response {
    /// Sequence bits.
    pub seq: u8,
    /// Status ST1:ST0.
    pub status: u8,
    /// Rate counts (80 LSB per °/s).
    pub rate_counts: i16,
    /// Fault bits 7:1.
    pub faults: u8,
}

/// Decode an ADXRS453 response; `None` if either parity bit is wrong.
pub fn adxrs453_decode(w: u32) -> Option<Adxrs453Response> {
    if even_bits(w >> 16) || even_bits(w) {
        return None;
    }
    Some(Adxrs453Response {
        seq: (w >> 29) as u8 & 7,
        status: (w >> 26) as u8 & 3,
        rate_counts: ((w >> 10) & 0xFFFF) as u16 as i16,
        faults: (w & 0xFE) as u8,
    })
}

/// Encode a 13-byte FXOS8700 hybrid burst.
pub fn fxos8700_burst(status: u8, accel_counts: [i16; 3], mag_counts: [i16; 3]) -> [u8; 13] {
    let mut b = [0u8; 13];
    b[0] = status;
    for i in 0..3 {
        let a = ((accel_counts[i].clamp(-8192, 8191) as u16) << 2).to_be_bytes();
        b[1 + 2 * i] = a[0];
        b[2 + 2 * i] = a[1];
        let m = (mag_counts[i] as u16).to_be_bytes();
        b[7 + 2 * i] = m[0];
        b[8 + 2 * i] = m[1];
    }
    b
}

/// Decode a 13-byte FXOS8700 burst into (status, 14-bit accel counts, mag counts).
pub fn fxos8700_decode(b: &[u8; 13]) -> (u8, [i16; 3], [i16; 3]) {
    let mut a = [0i16; 3];
    let mut m = [0i16; 3];
    for i in 0..3 {
        a[i] = i16::from_be_bytes([b[1 + 2 * i], b[2 + 2 * i]]) >> 2;
        m[i] = i16::from_be_bytes([b[7 + 2 * i], b[8 + 2 * i]]);
    }
    (b[0], a, m)
}

/// Encode a 4-byte HSC read.
pub fn hsc_read(status: u8, bridge_counts: u16, temp_counts: u16) -> [u8; 4] {
    let p = bridge_counts & 0x3FFF;
    let t = temp_counts & 0x7FF;
    [
        ((status & 3) << 6) | (p >> 8) as u8,
        (p & 0xFF) as u8,
        (t >> 3) as u8,
        ((t & 7) << 5) as u8,
    ]
}

/// Decode a 4-byte HSC read into (status, bridge counts, temperature counts).
pub fn hsc_decode(b: &[u8; 4]) -> (u8, u16, u16) {
    (
        b[0] >> 6,
        (((b[0] & 0x3F) as u16) << 8) | b[1] as u16,
        ((b[2] as u16) << 3) | (b[3] >> 5) as u16,
    )
}

/// UBX NAV-PVT frame (100 bytes) of a fix; `itow_ms` is the GPS time of week. Encoded
/// with [`common::ubx::NavPvt`], so [`common::ubx::UbxParser`] decodes it.
pub fn ubx_nav_pvt(fix: &GnssFix, itow_ms: u32) -> Vec<u8> {
    common::ubx::NavPvt::from_gnss_fix(fix, itow_ms)
        .to_frame()
        .to_vec()
}

/// NMEA `$GNGGA` + `$GNRMC` sentences of a fix, written with [`common::nmea`]'s
/// checksummed writers (geoid separation from the fix's ellipsoidal and MSL heights).
pub fn nmea_gga_rmc(fix: &GnssFix) -> String {
    use common::nmea::{write_gga, write_rmc, Gga, Rmc};
    let mut s = String::with_capacity(160);
    // Writing into a String cannot fail except for an over-long body, which these two
    // sentences never reach; a failure leaves the sentences written so far.
    let _ = write_gga(&mut s, &Gga::from_fix(*b"GN", fix));
    let _ = write_rmc(&mut s, &Rmc::from_fix(*b"GN", fix));
    s
}

/// Convert HSC bridge counts to pressure (Pa) for a sensor spanning [0, `fs_pa`].
pub fn hsc_counts_to_pa(counts: u16, fs_pa: f64) -> f64 {
    (counts as f64 - 0.1 * 16383.0) * fs_pa / (0.8 * 16383.0)
}
/// Convert pressure (Pa) to HSC bridge counts (rounded, clamped to 14 bits).
pub fn hsc_pa_to_counts(p_pa: f64, fs_pa: f64) -> u16 {
    (0.8 * 16383.0 * p_pa / fs_pa + 0.1 * 16383.0)
        .round()
        .clamp(0.0, 16383.0) as u16
}
/// Convert HSC temperature counts to °C.
pub fn hsc_counts_to_c(counts: u16) -> f64 {
    counts as f64 / 2047.0 * 200.0 - 50.0
}
/// Convert °C to HSC temperature counts (rounded, clamped to 11 bits).
pub fn hsc_c_to_counts(t_c: f64) -> u16 {
    ((t_c + 50.0) / 200.0 * 2047.0).round().clamp(0.0, 2047.0) as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adxrs453_round_trip_and_parity() {
        for (seq, r, f) in [
            (0u8, 0i16, 0u8),
            (5, -24000, adxrs453_fault::CHK),
            (7, 32767, 0xFE),
        ] {
            let w = adxrs453_response(seq, 1, r, f);
            assert_eq!(w.count_ones() % 2, 1);
            assert_eq!((w >> 16).count_ones() % 2, 1);
            let d = adxrs453_decode(w).unwrap();
            assert_eq!((d.seq, d.status, d.rate_counts, d.faults), (seq, 1, r, f));
            assert!(adxrs453_decode(w ^ (1 << 12)).is_none());
        }
    }

    #[test]
    fn fxos_hsc_round_trip() {
        let b = fxos8700_burst(0x0F, [-8192, 0, 8191], [-12000, 1, 32767]);
        assert_eq!(
            fxos8700_decode(&b),
            (0x0F, [-8192, 0, 8191], [-12000, 1, 32767])
        );
        assert_eq!(b[6] & 0x03, 0, "left-justified: two low bits zero");
        let h = hsc_read(2, 9000, 1234);
        assert_eq!(hsc_decode(&h), (2, 9000, 1234));
        let c = hsc_pa_to_counts(97_000.0, 103_421.0);
        assert!((hsc_counts_to_pa(c, 103_421.0) - 97_000.0).abs() < 4.0);
    }

    #[test]
    fn ubx_and_nmea_decode_with_common() {
        use common::msg::FixType;
        let fix = GnssFix {
            fix: FixType::Fix3D,
            num_sv: 9,
            lat_deg: 49.7,
            lon_deg: 14.1,
            height_ellipsoid_m: 500.0,
            height_msl_m: Some(455.0),
            vel_n_mps: Some(30.0),
            vel_e_mps: Some(-40.0),
            vel_d_mps: Some(1.0),
            ground_speed_mps: Some(50.0),
            course_deg: Some(306.87),
            ..Default::default()
        };
        let f = ubx_nav_pvt(&fix, 1000);
        assert_eq!(f.len(), 100);
        let mut p = common::ubx::UbxParser::<128>::new();
        let mut got = None;
        p.feed(&f, |fr| {
            if let Ok(common::ubx::UbxMessage::NavPvt(n)) = common::ubx::UbxMessage::from_frame(&fr)
            {
                got = Some(n.to_gnss_fix(0));
            }
        });
        let g = got.expect("NAV-PVT decoded");
        assert!((g.lat_deg - 49.7).abs() < 1e-7 && (g.lon_deg - 14.1).abs() < 1e-7);
        assert!((g.height_ellipsoid_m - 500.0).abs() < 1e-3);
        assert!((g.vel_e_mps.unwrap() + 40.0).abs() < 1e-3);
        let s = nmea_gga_rmc(&fix);
        let mut n = 0;
        for line in s.lines() {
            let body = &line[1..line.find('*').unwrap()];
            match common::nmea::parse_sentence(body).unwrap() {
                common::nmea::Sentence::Gga(g) => {
                    assert!((g.lat_deg.unwrap() - 49.7).abs() < 1e-6);
                    n += 1;
                }
                common::nmea::Sentence::Rmc(r) => {
                    assert!((r.course_deg.unwrap() - 306.87).abs() < 0.1);
                    n += 1;
                }
                o => panic!("{o:?}"),
            }
        }
        assert_eq!(n, 2);
    }
}

/// Record types of the firmware's hardware-in-the-loop stream (`firmware::hil`).
pub mod hil {
    /// One IMU tick: `t_us u64`, 3 × ADXRS453 response `u32` (x, y, z), 13-byte FXOS8700
    /// burst.
    pub const IMU: u8 = 1;
    /// One HSC reading: `t_us u64`, 4 bytes.
    pub const BARO: u8 = 2;
    /// A chunk (1–64 bytes) of the GNSS receiver's UART stream: `t_us u64`, bytes.
    pub const GNSS: u8 = 3;
    /// A PPS edge: `t_us u64`.
    pub const PPS: u8 = 4;
    /// End of stream.
    pub const END: u8 = 5;
    /// Largest GNSS chunk.
    pub const MAX_GNSS_CHUNK: usize = 64;

    /// Frame a record: `0xA5 0x5A | type | len | payload | ck_a ck_b`, the 8-bit
    /// Fletcher checksum over type, len and payload; integers in payloads little-endian.
    pub fn record(kind: u8, payload: &[u8]) -> Vec<u8> {
        let len = payload.len().min(255);
        let mut f = Vec::with_capacity(len + 6);
        f.extend_from_slice(&[0xA5, 0x5A, kind, len as u8]);
        f.extend_from_slice(&payload[..len]);
        let (mut a, mut b) = (0u8, 0u8);
        for &x in &f[2..] {
            a = a.wrapping_add(x);
            b = b.wrapping_add(a);
        }
        f.push(a);
        f.push(b);
        f
    }

    /// An IMU-tick record.
    pub fn imu(t_us: u64, gyro_words: [u32; 3], fxos_burst: &[u8; 13]) -> Vec<u8> {
        let mut p = Vec::with_capacity(33);
        p.extend_from_slice(&t_us.to_le_bytes());
        for w in gyro_words {
            p.extend_from_slice(&w.to_le_bytes());
        }
        p.extend_from_slice(fxos_burst);
        record(IMU, &p)
    }

    /// A barometer record.
    pub fn baro(t_us: u64, bytes: &[u8; 4]) -> Vec<u8> {
        let mut p = t_us.to_le_bytes().to_vec();
        p.extend_from_slice(bytes);
        record(BARO, &p)
    }

    /// GNSS records: the byte stream cut into chunks of at most 64 bytes.
    pub fn gnss(t_us: u64, bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        for c in bytes.chunks(MAX_GNSS_CHUNK) {
            let mut p = t_us.to_le_bytes().to_vec();
            p.extend_from_slice(c);
            out.extend_from_slice(&record(GNSS, &p));
        }
        out
    }

    /// The end record.
    pub fn end() -> Vec<u8> {
        record(END, &[])
    }
}
