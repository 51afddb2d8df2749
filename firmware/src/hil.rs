//! Hardware-in-the-loop replay: the simulator's raw device words travel to the board on
//! a UART as [`Record`]s, are loaded into device models that implement the same
//! embedded-hal bus traits as the real peripherals ([`GyroModel`], [`FxosModel`],
//! [`HscModel`]), and the real drivers read them from there.
//!
//! Record framing (host → board):
//! ```text
//! 0xA5 0x5A | type u8 | len u8 | payload[len] | ck_a ck_b
//! ```
//! `ck_a, ck_b`: 8-bit Fletcher checksum (as UBX) over type, len and payload. All
//! integers little-endian. Types:
//!
//! | type | payload |
//! |---|---|
//! | 1 IMU tick | `t_us u64`, 3 × ADXRS453 response word `u32` (x, y, z), FXOS8700 13-byte hybrid burst from `STATUS` |
//! | 2 baro | `t_us u64`, the 4 HSC I²C bytes |
//! | 3 GNSS | `t_us u64`, 1–64 bytes of the receiver's UART stream (UBX and/or NMEA) |
//! | 4 PPS | `t_us u64` of the PPS rising edge |
//! | 5 end | none: the host has no more data |
//! | 6 pace | `realtime u8`: 1 = hold each record until its `t_us` has come on the board's own clock (measured from the first timed record), 0 = as fast as records arrive (the default) |
//!
//! `t_us` is the sample time on the simulated board clock; in HIL mode it *is* the
//! board clock, so a run is deterministic and comparable with the host-only path.
//!
//! Board → host on the same line: [`READY`] every [`READY_PERIOD_US`] from boot until
//! the first record byte arrives. QEMU's UART model drops bytes that arrive before the
//! firmware has enabled the receiver (`UE` and `RE`), so a feeder waits for this byte
//! before it sends anything.

use embedded_hal::i2c::{self, I2c};
use embedded_hal::spi::{self, Operation, SpiDevice};

use crate::drivers::adxrs453::{
    self, read_response, SensorResponse, Status, CMD_SENSOR_DATA, CMD_SENSOR_DATA_CHK,
};
use crate::drivers::fxos8700::{self, BURST_LEN, WHO_AM_I_VALUE};

/// Sync bytes.
pub const SYNC: [u8; 2] = [0xA5, 0x5A];
/// Largest payload.
pub const MAX_PAYLOAD: usize = 8 + 64;
/// Largest encoded record.
pub const MAX_RECORD: usize = 4 + MAX_PAYLOAD + 2;
/// Largest GNSS chunk in one record.
pub const MAX_GNSS_CHUNK: usize = 64;
/// The board's "receiver enabled, send now" byte on the HIL line (ASCII ACK).
pub const READY: u8 = 0x06;
/// Period of the [`READY`] announcement until the first record byte arrives, µs of board
/// time (repeated because a feeder may connect after the first one went out unread).
pub const READY_PERIOD_US: u64 = 100_000;

/// One record of the HIL stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Record<'a> {
    /// One high-rate sensor tick.
    Imu {
        /// Sample time, µs.
        t_us: u64,
        /// ADXRS453 sensor-data responses x, y, z.
        gyro_words: [u32; 3],
        /// FXOS8700 hybrid burst.
        fxos_burst: [u8; BURST_LEN],
    },
    /// One HSC reading.
    Baro {
        /// Sample time, µs.
        t_us: u64,
        /// The 4 I²C bytes.
        bytes: [u8; 4],
    },
    /// A chunk of the GNSS receiver's byte stream.
    Gnss {
        /// Time the first byte arrived, µs.
        t_us: u64,
        /// The bytes (1–64).
        bytes: &'a [u8],
    },
    /// A PPS edge.
    Pps {
        /// Edge time, µs.
        t_us: u64,
    },
    /// End of the stream.
    End,
    /// Pacing: hold records until their time (`true`) or run as fast as they arrive.
    Pace {
        /// Hold each record until its `t_us` has come on the board clock.
        realtime: bool,
    },
}

fn fletcher(data: &[u8]) -> [u8; 2] {
    let (mut a, mut b) = (0u8, 0u8);
    for &x in data {
        a = a.wrapping_add(x);
        b = b.wrapping_add(a);
    }
    [a, b]
}

impl Record<'_> {
    /// The record's sample time, µs (`None` for end and pace records).
    pub fn t_us(&self) -> Option<u64> {
        match self {
            Record::Imu { t_us, .. }
            | Record::Baro { t_us, .. }
            | Record::Gnss { t_us, .. }
            | Record::Pps { t_us } => Some(*t_us),
            Record::End | Record::Pace { .. } => None,
        }
    }

    /// Encode into `out` (at least [`MAX_RECORD`] bytes); returns the length, or `None`
    /// if `out` is too small or a GNSS chunk is empty or longer than 64 bytes.
    pub fn encode(&self, out: &mut [u8]) -> Option<usize> {
        let mut p = [0u8; MAX_PAYLOAD];
        let (ty, n) = match self {
            Record::Imu {
                t_us,
                gyro_words,
                fxos_burst,
            } => {
                p[..8].copy_from_slice(&t_us.to_le_bytes());
                for (i, w) in gyro_words.iter().enumerate() {
                    p[8 + 4 * i..12 + 4 * i].copy_from_slice(&w.to_le_bytes());
                }
                p[20..33].copy_from_slice(fxos_burst);
                (1u8, 33usize)
            }
            Record::Baro { t_us, bytes } => {
                p[..8].copy_from_slice(&t_us.to_le_bytes());
                p[8..12].copy_from_slice(bytes);
                (2, 12)
            }
            Record::Gnss { t_us, bytes } => {
                if bytes.is_empty() || bytes.len() > MAX_GNSS_CHUNK {
                    return None;
                }
                p[..8].copy_from_slice(&t_us.to_le_bytes());
                p[8..8 + bytes.len()].copy_from_slice(bytes);
                (3, 8 + bytes.len())
            }
            Record::Pps { t_us } => {
                p[..8].copy_from_slice(&t_us.to_le_bytes());
                (4, 8)
            }
            Record::End => (5, 0),
            Record::Pace { realtime } => {
                p[0] = *realtime as u8;
                (6, 1)
            }
        };
        let total = 4 + n + 2;
        if out.len() < total {
            return None;
        }
        out[..2].copy_from_slice(&SYNC);
        out[2] = ty;
        out[3] = n as u8;
        out[4..4 + n].copy_from_slice(&p[..n]);
        let ck = fletcher(&out[2..4 + n]);
        out[4 + n..total].copy_from_slice(&ck);
        Some(total)
    }
}

/// Counters of the [`Decoder`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Records decoded.
    pub records: u32,
    /// Checksum failures.
    pub checksum_errors: u32,
    /// Bytes skipped while looking for a sync.
    pub skipped: u32,
    /// Records with an unknown type or a wrong length.
    pub malformed: u32,
}

/// Streaming decoder of the HIL records; resynchronises on garbage, never panics.
pub struct Decoder {
    buf: [u8; MAX_RECORD],
    len: usize,
    stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// Empty decoder.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_RECORD],
            len: 0,
            stats: DecoderStats {
                records: 0,
                checksum_errors: 0,
                skipped: 0,
                malformed: 0,
            },
        }
    }
    /// Counters.
    pub fn stats(&self) -> &DecoderStats {
        &self.stats
    }

    /// Feed one byte; returns a record when one completes. The record borrows the
    /// decoder's buffer until the next call.
    pub fn push(&mut self, b: u8) -> Option<Record<'_>> {
        match self.len {
            0 => {
                if b == SYNC[0] {
                    self.buf[0] = b;
                    self.len = 1;
                } else {
                    self.stats.skipped += 1;
                }
                return None;
            }
            1 => {
                if b == SYNC[1] {
                    self.buf[1] = b;
                    self.len = 2;
                } else if b == SYNC[0] {
                    self.stats.skipped += 1;
                } else {
                    self.stats.skipped += 2;
                    self.len = 0;
                }
                return None;
            }
            3 if b as usize > MAX_PAYLOAD => {
                self.stats.malformed += 1;
                self.len = 0;
                return None;
            }
            _ => {}
        }
        self.buf[self.len] = b;
        self.len += 1;
        if self.len < 4 {
            return None;
        }
        let n = self.buf[3] as usize;
        if self.len < 4 + n + 2 {
            return None;
        }
        self.len = 0;
        let ck = fletcher(&self.buf[2..4 + n]);
        if ck != [self.buf[4 + n], self.buf[5 + n]] {
            self.stats.checksum_errors += 1;
            return None;
        }
        let p = &self.buf[4..4 + n];
        let t = |p: &[u8]| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&p[..8]);
            u64::from_le_bytes(a)
        };
        let w = |o: usize| u32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
        let r = match (self.buf[2], n) {
            (1, 33) => {
                let mut fxos_burst = [0u8; BURST_LEN];
                fxos_burst.copy_from_slice(&p[20..33]);
                Record::Imu {
                    t_us: t(p),
                    gyro_words: [w(8), w(12), w(16)],
                    fxos_burst,
                }
            }
            (2, 12) => Record::Baro {
                t_us: t(p),
                bytes: [p[8], p[9], p[10], p[11]],
            },
            (3, 9..=72) => Record::Gnss {
                t_us: t(p),
                bytes: &p[8..],
            },
            (4, 8) => Record::Pps { t_us: t(p) },
            (5, 0) => Record::End,
            (6, 1) if p[0] <= 1 => Record::Pace {
                realtime: p[0] == 1,
            },
            _ => {
                self.stats.malformed += 1;
                return None;
            }
        };
        self.stats.records += 1;
        Some(r)
    }
}

/// Error of the device models: a transaction the real device would not understand.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelError;

impl spi::Error for ModelError {
    fn kind(&self) -> spi::ErrorKind {
        spi::ErrorKind::Other
    }
}
impl i2c::Error for ModelError {
    fn kind(&self) -> i2c::ErrorKind {
        i2c::ErrorKind::Other
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pending {
    Word(u32),
    Data,
}

/// ADXRS453 model: answers commands one frame late like the device, runs the fault-check
/// sequence after a `CHK` request, answers register reads (FAULT 0, PID 0x5201,
/// temperature), and clocks out the loaded sensor-data word for sensor-data requests.
#[derive(Debug, Clone)]
pub struct GyroModel {
    pending: Pending,
    chk_left: u8,
    loaded: u32,
    /// Value of the `TEM` register.
    pub tem: u16,
    /// Number of frames exchanged.
    pub frames: u32,
}

impl Default for GyroModel {
    fn default() -> Self {
        Self::new()
    }
}

impl GyroModel {
    /// Freshly powered device.
    pub fn new() -> Self {
        Self {
            pending: Pending::Word(0x0000_0001),
            chk_left: 0,
            loaded: SensorResponse {
                seq: 0,
                status: Status::Valid,
                rate_lsb: 0,
                faults: 0,
            }
            .encode(),
            tem: adxrs453::temperature_register(25.0),
            frames: 0,
        }
    }
    /// Set the word returned for the next sensor-data request(s).
    pub fn load(&mut self, word: u32) {
        self.loaded = word;
    }

    fn frame(&mut self, cmd: u32) -> u32 {
        self.frames = self.frames.wrapping_add(1);
        let out = match self.pending {
            Pending::Word(w) => w,
            Pending::Data => self.loaded,
        };
        let self_test = SensorResponse {
            seq: 0,
            status: Status::SelfTest,
            rate_lsb: 0,
            faults: adxrs453::fault::ALL,
        }
        .encode();
        self.pending = if !adxrs453::odd(cmd) {
            // Command parity error: the device answers with ST = 00.
            Pending::Word(adxrs453::response_with_parity(0))
        } else if cmd == CMD_SENSOR_DATA_CHK {
            self.chk_left = 2;
            Pending::Word(self_test)
        } else if self.chk_left > 0 {
            self.chk_left -= 1;
            Pending::Word(self_test)
        } else if cmd >> 29 == 0b100 {
            let reg = ((cmd >> 17) & 0x1FF) as u16;
            let v = match reg {
                adxrs453::reg::FAULT => 0,
                adxrs453::reg::PID => 0x5201,
                adxrs453::reg::TEM => self.tem,
                _ => 0,
            };
            Pending::Word(read_response(v))
        } else if cmd & !3 == CMD_SENSOR_DATA {
            Pending::Data
        } else {
            Pending::Word(read_response(0))
        };
        out
    }
}

impl spi::ErrorType for GyroModel {
    type Error = ModelError;
}

impl SpiDevice for GyroModel {
    fn transaction(&mut self, ops: &mut [Operation<'_, u8>]) -> Result<(), ModelError> {
        match ops {
            [Operation::TransferInPlace(b)] if b.len() == 4 => {
                let cmd = u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
                b.copy_from_slice(&self.frame(cmd).to_be_bytes());
                Ok(())
            }
            _ => Err(ModelError),
        }
    }
}

/// FXOS8700 model: a register file with `WHO_AM_I` = 0xC7; a 13-byte burst read from
/// `STATUS` returns the loaded burst.
#[derive(Debug, Clone)]
pub struct FxosModel {
    regs: [u8; 128],
    burst: [u8; BURST_LEN],
}

impl Default for FxosModel {
    fn default() -> Self {
        Self::new()
    }
}

impl FxosModel {
    /// Device after reset.
    pub fn new() -> Self {
        let mut regs = [0u8; 128];
        regs[fxos8700::reg::WHO_AM_I as usize] = WHO_AM_I_VALUE;
        Self {
            regs,
            burst: [0; BURST_LEN],
        }
    }
    /// Set the next burst.
    pub fn load(&mut self, burst: [u8; BURST_LEN]) {
        self.burst = burst;
    }
    /// A register value.
    pub fn register(&self, addr: u8) -> u8 {
        self.regs[(addr & 0x7F) as usize]
    }
}

impl spi::ErrorType for FxosModel {
    type Error = ModelError;
}

impl SpiDevice for FxosModel {
    fn transaction(&mut self, ops: &mut [Operation<'_, u8>]) -> Result<(), ModelError> {
        match ops {
            [Operation::Write(w)] if w.len() >= 3 && w[0] & 0x80 != 0 => {
                let a = (w[0] & 0x7F) as usize;
                for (i, v) in w[2..].iter().enumerate() {
                    if let Some(r) = self.regs.get_mut(a + i) {
                        *r = *v;
                    }
                }
                Ok(())
            }
            [Operation::Write(h), Operation::Read(r)] if h.len() == 2 && h[0] & 0x80 == 0 => {
                let a = h[0] as usize;
                if a == 0 && r.len() == BURST_LEN {
                    r.copy_from_slice(&self.burst);
                } else {
                    for (i, x) in r.iter_mut().enumerate() {
                        *x = self.regs.get(a + i).copied().unwrap_or(0);
                    }
                }
                Ok(())
            }
            _ => Err(ModelError),
        }
    }
}

/// HSC model: a 4-byte read returns the loaded bytes once, then the same data with the
/// "stale" status until new bytes are loaded.
#[derive(Debug, Clone, Default)]
pub struct HscModel {
    bytes: [u8; 4],
    fresh: bool,
}

impl HscModel {
    /// Set the next reading.
    pub fn load(&mut self, bytes: [u8; 4]) {
        self.bytes = bytes;
        self.fresh = true;
    }
}

impl i2c::ErrorType for HscModel {
    type Error = ModelError;
}

impl I2c for HscModel {
    fn transaction(
        &mut self,
        address: u8,
        ops: &mut [i2c::Operation<'_>],
    ) -> Result<(), ModelError> {
        if address != crate::drivers::hsc::DEFAULT_ADDRESS {
            return Err(ModelError);
        }
        for op in ops {
            match op {
                i2c::Operation::Read(b) if b.len() <= 4 => {
                    let mut v = self.bytes;
                    if !self.fresh && v[0] >> 6 == 0 {
                        v[0] |= 0x80;
                    }
                    self.fresh = false;
                    b.copy_from_slice(&v[..b.len()]);
                }
                _ => return Err(ModelError),
            }
        }
        Ok(())
    }
}

/// The application wired to the device models.
pub type HilApp = crate::app::App<GyroModel, FxosModel, HscModel>;

/// Build the HIL application (fresh device models).
pub fn hil_app(
    cfg: crate::app::AppConfig,
    flash_table: Option<&[u8]>,
) -> Result<HilApp, crate::pipeline::ConfigError> {
    let fxos = fxos8700::Config {
        range: cfg.pipeline.accel_range,
        ..fxos8700::Config::default()
    };
    let sensors = crate::app::sensors(
        [GyroModel::new(), GyroModel::new(), GyroModel::new()],
        FxosModel::new(),
        HscModel::default(),
        fxos,
    );
    crate::app::App::new(sensors, cfg, flash_table)
}

/// Counters of [`handle_record`] beyond what the application counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HilStats {
    /// IMU ticks.
    pub imu: u32,
    /// Baro readings.
    pub baro: u32,
    /// GNSS bytes received.
    pub gnss_bytes: u32,
    /// PPS edges.
    pub pps: u32,
}

/// Feed one record to the application: load the device models, then run the tick the
/// record stands for. Returns `false` for [`Record::End`].
pub fn handle_record(
    app: &mut HilApp,
    rec: &Record<'_>,
    stats: &mut HilStats,
    out: &mut impl crate::app::FrameSink,
) -> bool {
    match rec {
        Record::Imu {
            t_us,
            gyro_words,
            fxos_burst,
        } => {
            for (g, w) in app.sensors.gyro.iter_mut().zip(gyro_words) {
                g.bus_mut().load(*w);
            }
            app.sensors.accel_mag.bus_mut().load(*fxos_burst);
            app.imu_tick(*t_us, out);
            stats.imu += 1;
        }
        Record::Baro { t_us, bytes } => {
            app.sensors.baro.bus_mut().load(*bytes);
            app.baro_tick(*t_us, out);
            stats.baro += 1;
        }
        Record::Gnss { t_us, bytes } => {
            app.gnss_bytes(*t_us, bytes, out);
            stats.gnss_bytes += bytes.len() as u32;
        }
        Record::Pps { t_us } => {
            app.pps(*t_us, out);
            stats.pps += 1;
        }
        Record::End => return false,
        // Pacing is the board loop's business.
        Record::Pace { .. } => {}
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pace_record_round_trip() {
        let mut buf = [0u8; MAX_RECORD];
        for realtime in [true, false] {
            let n = Record::Pace { realtime }.encode(&mut buf).unwrap();
            assert_eq!(n, 7);
            let mut d = Decoder::new();
            let got: std::vec::Vec<_> = buf[..n]
                .iter()
                .filter_map(|b| d.push(*b).map(|r| r == Record::Pace { realtime }))
                .collect();
            assert_eq!(got, [true]);
        }
        // The bytes a shell script can send to switch real time on.
        let n = Record::Pace { realtime: true }.encode(&mut buf).unwrap();
        assert_eq!(&buf[..n], &[0xA5, 0x5A, 6, 1, 1, 0x08, 0x15]);
        assert_eq!(Record::Pace { realtime: true }.t_us(), None);
        assert_eq!(Record::Pps { t_us: 7 }.t_us(), Some(7));
        // A pace value other than 0 / 1 is malformed.
        buf[4] = 2;
        let ck = fletcher(&buf[2..5]);
        buf[5..7].copy_from_slice(&ck);
        let mut d = Decoder::new();
        assert!(buf[..7].iter().all(|b| d.push(*b).is_none()));
        assert_eq!(d.stats().malformed, 1);
    }
    use crate::drivers::adxrs453::Adxrs453;
    use crate::drivers::fxos8700::{Burst, Config, Fxos8700};
    use crate::drivers::hsc::{Hsc, HscError, HscRaw, HscStatus, Transfer};

    #[test]
    fn records_round_trip_with_garbage_and_corruption() {
        let gnss = *b"$GPGGA,123519,4807.038,N*47\r\n";
        let recs = [
            Record::Imu {
                t_us: 1_000_001,
                gyro_words: [1, 2, 0xFFFF_FFFF],
                fxos_burst: [7; BURST_LEN],
            },
            Record::Baro {
                t_us: 5,
                bytes: [1, 2, 3, 4],
            },
            Record::Gnss {
                t_us: 9,
                bytes: &gnss,
            },
            Record::Pps { t_us: 77 },
            Record::End,
        ];
        let mut stream = std::vec::Vec::new();
        stream.extend_from_slice(&[0x00, 0xA5, 0x13, 0x5A]);
        let mut buf = [0u8; MAX_RECORD];
        for r in &recs {
            let n = r.encode(&mut buf).unwrap();
            stream.extend_from_slice(&buf[..n]);
        }
        // A corrupted copy of the first record.
        let n = recs[0].encode(&mut buf).unwrap();
        buf[10] ^= 1;
        stream.extend_from_slice(&buf[..n]);
        let mut d = Decoder::new();
        let mut got = std::vec::Vec::new();
        for b in stream {
            if let Some(r) = d.push(b) {
                got.push(std::format!("{r:?}"));
            }
        }
        let want: std::vec::Vec<_> = recs.iter().map(|r| std::format!("{r:?}")).collect();
        assert_eq!(got, want);
        assert_eq!(d.stats().checksum_errors, 1);
        assert_eq!(d.stats().records, 5);
        assert!(d.stats().skipped >= 3);
        // Random bytes never panic.
        let mut x = 0x1234_5678u32;
        for _ in 0..100_000 {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            let _ = d.push(x as u8);
        }
        assert!(Record::Gnss {
            t_us: 0,
            bytes: &[]
        }
        .encode(&mut buf)
        .is_none());
    }

    #[test]
    fn real_drivers_start_up_and_read_through_the_models() {
        let mut g = Adxrs453::new(GyroModel::new());
        assert_eq!(g.start_up(|_| {}).unwrap(), 0x5201);
        for rate in [100i16, -2000, 24000] {
            g.bus_mut().load(
                SensorResponse {
                    seq: 0,
                    status: Status::Valid,
                    rate_lsb: rate,
                    faults: 0,
                }
                .encode(),
            );
            assert_eq!(g.read_rate().unwrap().rate_lsb, rate);
        }
        assert!((g.read_temperature_c().unwrap() - 25.0).abs() < 0.21);
        // A corrupted word loaded into the model is rejected by the driver.
        g.bus_mut().load(0x2400_0000);
        assert!(g.read_rate().is_err());
        assert_eq!(g.counters().parity_errors, 1);

        let mut a = Fxos8700::new(FxosModel::new(), Config::default());
        a.init().unwrap();
        assert_eq!(a.bus_mut().register(fxos8700::reg::M_CTRL_REG1), 0x1F);
        let b = Burst {
            status: 0xFF,
            accel_lsb: [1, -2, -2048],
            mag_lsb: [100, 200, -300],
        };
        a.bus_mut().load(b.encode());
        assert_eq!(a.read_burst().unwrap(), b);

        let mut h = Hsc::new(HscModel::default(), 0x28, Transfer::HSC_015PA);
        h.bus_mut().load(
            HscRaw {
                status: HscStatus::Normal,
                pressure_counts: 8000,
                temp_counts: 700,
            }
            .encode(),
        );
        assert!(h.read().is_ok());
        assert_eq!(h.read(), Err(HscError::Stale));
    }
}
