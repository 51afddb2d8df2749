//! The wire envelope of every Zenoh payload: a fixed 12-byte header followed by the
//! postcard encoding of the message.
//!
//! ```text
//! byte 0..2  magic "UN"
//! byte 2..4  schema version, u16 little-endian (SCHEMA_VERSION)
//! byte 4     message kind (MsgKind)
//! byte 5..8  reserved, zero
//! byte 8..12 per-source sequence number, u32 little-endian
//! byte 12..  postcard body
//! ```
//!
//! The header is fixed-size and read *before* postcard is asked to decode anything, so a
//! payload of another schema version or another kind is reported as such
//! ([`WireError::Version`], [`WireError::Kind`]) instead of being misread. Trailing bytes
//! after the body are an error too. [`SeqTracker`] turns the sequence numbers into loss,
//! duplicate, reorder and restart events.

use serde::{de::DeserializeOwned, Serialize};

#[cfg(feature = "std")]
pub mod schema;

use crate::msg::{
    BaroSample, GnssFix, Heartbeat, ImuBatch, ImuSample, MagSample, NavState, SelectedNav,
    VibrationMetrics,
};

/// Schema version of every message in [`crate::msg`]. Bump on any incompatible change.
pub const SCHEMA_VERSION: u16 = 1;
/// Magic bytes at the start of every payload.
pub const MAGIC: [u8; 2] = *b"UN";
/// Length of the fixed header.
pub const HEADER_LEN: usize = 12;

/// Kind of message carried by a payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum MsgKind {
    /// [`ImuSample`].
    Imu = 1,
    /// [`MagSample`].
    Mag = 2,
    /// [`BaroSample`].
    Baro = 3,
    /// [`GnssFix`].
    Gnss = 4,
    /// [`NavState`].
    Nav = 5,
    /// [`SelectedNav`].
    SelectedNav = 6,
    /// [`Heartbeat`].
    Heartbeat = 7,
    /// [`VibrationMetrics`].
    Vibration = 8,
    /// A JSON-encoded command, query or reply (std only, see `keys`).
    Json = 9,
    /// [`ImuBatch`].
    ImuBatch = 10,
}

impl MsgKind {
    /// From the header byte.
    pub fn from_u8(b: u8) -> Option<Self> {
        Some(match b {
            1 => Self::Imu,
            2 => Self::Mag,
            3 => Self::Baro,
            4 => Self::Gnss,
            5 => Self::Nav,
            6 => Self::SelectedNav,
            7 => Self::Heartbeat,
            8 => Self::Vibration,
            9 => Self::Json,
            10 => Self::ImuBatch,
            _ => return None,
        })
    }

    /// Every kind, in header-byte order.
    pub const ALL: [MsgKind; 10] = [
        Self::Imu,
        Self::Mag,
        Self::Baro,
        Self::Gnss,
        Self::Nav,
        Self::SelectedNav,
        Self::Heartbeat,
        Self::Vibration,
        Self::Json,
        Self::ImuBatch,
    ];

    /// The name of the message type (`NavState`), as in the published schema's `$defs`
    /// and in the Zenoh encoding ([`postcard_encoding`]).
    pub fn name(self) -> &'static str {
        match self {
            Self::Imu => "ImuSample",
            Self::Mag => "MagSample",
            Self::Baro => "BaroSample",
            Self::Gnss => "GnssFix",
            Self::Nav => "NavState",
            Self::SelectedNav => "SelectedNav",
            Self::Heartbeat => "Heartbeat",
            Self::Vibration => "VibrationMetrics",
            Self::Json => "Json",
            Self::ImuBatch => "ImuBatch",
        }
    }
}

/// MIME type of the Zenoh encoding of envelopes: [`postcard_encoding`] adds the message
/// kind and the schema version as parameters.
pub const POSTCARD_MIME: &str = "application/x-uavnav-postcard";

/// The Zenoh encoding every envelope of `kind` is published with, e.g.
/// `application/x-uavnav-postcard;kind=NavState;v=1` (the kind is the type's name in the
/// published schema `schema/uavnav-v<v>.json`).
#[cfg(feature = "std")]
pub fn postcard_encoding(kind: MsgKind) -> String {
    format!("{POSTCARD_MIME};kind={};v={SCHEMA_VERSION}", kind.name())
}

/// The `(kind, schema version)` named by an encoding string of [`postcard_encoding`]'s
/// form; `None` for any other encoding (parameters in any order, unknown ones ignored).
pub fn parse_postcard_encoding(enc: &str) -> Option<(&str, u16)> {
    let mut parts = enc.split(';').map(str::trim);
    if parts.next()? != POSTCARD_MIME {
        return None;
    }
    let (mut kind, mut v) = (None, None);
    for p in parts {
        match p.split_once('=') {
            Some(("kind", k)) => kind = Some(k),
            Some(("v", n)) => v = n.parse().ok(),
            _ => {}
        }
    }
    Some((kind?, v?))
}

/// A message type that can travel in the envelope.
pub trait Message: Serialize + DeserializeOwned {
    /// Its kind byte.
    const KIND: MsgKind;
    /// Initial capacity of [`encode`]'s vector: the largest envelope of this type, so that
    /// encoding takes one allocation. The default fits the largest `NavState` (every
    /// option set, 32-byte names: 526 bytes) and a `SelectedNav` a few bytes more.
    #[cfg(feature = "std")]
    const ENCODE_CAPACITY: usize = 576;
}

impl Message for ImuSample {
    const KIND: MsgKind = MsgKind::Imu;
}
impl Message for MagSample {
    const KIND: MsgKind = MsgKind::Mag;
}
impl Message for BaroSample {
    const KIND: MsgKind = MsgKind::Baro;
}
impl Message for GnssFix {
    const KIND: MsgKind = MsgKind::Gnss;
}
impl Message for NavState {
    const KIND: MsgKind = MsgKind::Nav;
}
impl Message for SelectedNav {
    const KIND: MsgKind = MsgKind::SelectedNav;
}
impl Message for Heartbeat {
    const KIND: MsgKind = MsgKind::Heartbeat;
}
impl Message for VibrationMetrics {
    const KIND: MsgKind = MsgKind::Vibration;
}
impl Message for ImuBatch {
    const KIND: MsgKind = MsgKind::ImuBatch;
    // 32 samples of at most 77 bytes each (a `Delta` with temperature) and the length.
    #[cfg(feature = "std")]
    const ENCODE_CAPACITY: usize = HEADER_LEN + 1 + crate::msg::IMU_BATCH_MAX * 77;
}

/// Errors of encoding or decoding an envelope.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Fewer bytes than a header.
    #[error("payload of {0} bytes is shorter than the {HEADER_LEN}-byte header")]
    Short(usize),
    /// Not a uavnav payload.
    #[error("payload does not start with the uavnav magic bytes")]
    Magic,
    /// Another schema version.
    #[error("schema version {found}, this build understands {expected}")]
    Version {
        /// Version in the payload.
        found: u16,
        /// Version this build speaks.
        expected: u16,
    },
    /// Another message kind than the one expected on this key.
    #[error("message kind {found} on a key that carries kind {expected}")]
    Kind {
        /// Kind byte found.
        found: u8,
        /// Kind byte expected.
        expected: u8,
    },
    /// The body does not decode.
    #[error("corrupt message body")]
    Corrupt,
    /// Bytes left over after the body.
    #[error("{0} unexpected bytes after the message body")]
    Trailing(usize),
    /// The output buffer is too small.
    #[error("output buffer too small")]
    BufferFull,
}

/// The decoded header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Schema version.
    pub schema: u16,
    /// Message kind.
    pub kind: u8,
    /// Per-source sequence number.
    pub seq: u32,
}

fn write_header(kind: MsgKind, seq: u32, out: &mut [u8]) -> Result<(), WireError> {
    if out.len() < HEADER_LEN {
        return Err(WireError::BufferFull);
    }
    out[0..2].copy_from_slice(&MAGIC);
    out[2..4].copy_from_slice(&SCHEMA_VERSION.to_le_bytes());
    out[4] = kind as u8;
    out[5..8].fill(0);
    out[8..12].copy_from_slice(&seq.to_le_bytes());
    Ok(())
}

/// Read and check the header of a payload (magic and version only).
pub fn read_header(bytes: &[u8]) -> Result<Header, WireError> {
    if bytes.len() < HEADER_LEN {
        return Err(WireError::Short(bytes.len()));
    }
    if bytes[0..2] != MAGIC {
        return Err(WireError::Magic);
    }
    let schema = u16::from_le_bytes([bytes[2], bytes[3]]);
    if schema != SCHEMA_VERSION {
        return Err(WireError::Version {
            found: schema,
            expected: SCHEMA_VERSION,
        });
    }
    Ok(Header {
        schema,
        kind: bytes[4],
        seq: u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]),
    })
}

/// Encode `msg` with sequence number `seq` into `out`; returns the used prefix.
pub fn encode_into<'a, T: Message>(
    msg: &T,
    seq: u32,
    out: &'a mut [u8],
) -> Result<&'a mut [u8], WireError> {
    write_header(T::KIND, seq, out)?;
    let n = postcard::to_slice(msg, &mut out[HEADER_LEN..])
        .map_err(|_| WireError::BufferFull)?
        .len();
    Ok(&mut out[..HEADER_LEN + n])
}

/// Encode `msg` with sequence number `seq` into a new vector.
#[cfg(feature = "std")]
pub fn encode<T: Message>(msg: &T, seq: u32) -> Vec<u8> {
    // One allocation per message (every published sample goes through here): the header
    // and the body go into one vector sized for the largest message of the type.
    let mut v = Vec::with_capacity(T::ENCODE_CAPACITY);
    v.resize(HEADER_LEN, 0);
    // write_header cannot fail on a HEADER_LEN buffer.
    let _ = write_header(T::KIND, seq, &mut v);
    // postcard to a Vec only fails on types serde cannot represent; ours are all plain.
    match postcard::to_extend(msg, v) {
        Ok(v) => v,
        Err(_) => {
            let mut v = vec![0u8; HEADER_LEN];
            let _ = write_header(T::KIND, seq, &mut v);
            v
        }
    }
}

/// Decode a payload that must carry a `T`.
pub fn decode<T: Message>(bytes: &[u8]) -> Result<(Header, T), WireError> {
    let h = read_header(bytes)?;
    if h.kind != T::KIND as u8 {
        return Err(WireError::Kind {
            found: h.kind,
            expected: T::KIND as u8,
        });
    }
    let (msg, rest) =
        postcard::take_from_bytes::<T>(&bytes[HEADER_LEN..]).map_err(|_| WireError::Corrupt)?;
    if !rest.is_empty() {
        return Err(WireError::Trailing(rest.len()));
    }
    Ok((h, msg))
}

/// What a sequence number says about the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqEvent {
    /// The first message seen.
    First,
    /// The next one in order.
    InOrder,
    /// `n` messages were lost before this one.
    Lost(u32),
    /// Same number as the previous one.
    Duplicate,
    /// Older than the last one (arrived out of order); ignore it for state.
    Reordered,
    /// The source restarted (sequence went back far), counters restart.
    Restarted,
}

/// Per-source sequence tracker with counters.
#[derive(Debug, Clone, Copy, Default)]
pub struct SeqTracker {
    last: Option<u32>,
    /// Messages received.
    pub received: u64,
    /// Messages lost (gaps).
    pub lost: u64,
    /// Duplicates.
    pub duplicates: u64,
    /// Out-of-order arrivals.
    pub reordered: u64,
    /// Source restarts.
    pub restarts: u64,
}

/// A jump back by more than this (or back to 0, where every source starts) is a restart
/// rather than reordering.
const REORDER_WINDOW: u32 = 1024;

impl SeqTracker {
    /// Classify `seq` and update the counters.
    pub fn observe(&mut self, seq: u32) -> SeqEvent {
        self.received += 1;
        let Some(last) = self.last else {
            self.last = Some(seq);
            return SeqEvent::First;
        };
        let d = seq.wrapping_sub(last);
        let ev = if d == 1 {
            SeqEvent::InOrder
        } else if d == 0 {
            self.duplicates += 1;
            return SeqEvent::Duplicate;
        } else if d < u32::MAX / 2 {
            self.lost += u64::from(d - 1);
            SeqEvent::Lost(d - 1)
        } else if seq != 0 && last.wrapping_sub(seq) <= REORDER_WINDOW {
            self.reordered += 1;
            return SeqEvent::Reordered;
        } else {
            self.restarts += 1;
            SeqEvent::Restarted
        };
        self.last = Some(seq);
        ev
    }

    /// Whether a message with this event should update consumer state.
    pub fn accept(ev: SeqEvent) -> bool {
        !matches!(ev, SeqEvent::Duplicate | SeqEvent::Reordered)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::*;

    fn imu() -> ImuSample {
        ImuSample {
            t_us: 123,
            data: ImuData::Rate {
                gyro_rad_s: [0.1, 0.2, 0.3],
                accel_mps2: [0.0, 0.0, -9.81],
            },
            temp_c: Some(25.0),
            clip: ClipFlags(0),
        }
    }

    #[test]
    fn round_trip_and_kind_check() {
        let b = encode(&imu(), 7);
        let (h, m) = decode::<ImuSample>(&b).unwrap();
        assert_eq!(h.seq, 7);
        assert_eq!(m, imu());
        assert_eq!(
            decode::<MagSample>(&b).unwrap_err(),
            WireError::Kind {
                found: 1,
                expected: 2
            }
        );
    }

    #[test]
    fn wrong_version_is_reported_not_misread() {
        let mut b = encode(&imu(), 7);
        b[2] = 2;
        assert_eq!(
            decode::<ImuSample>(&b).unwrap_err(),
            WireError::Version {
                found: 2,
                expected: 1
            }
        );
        assert_eq!(
            decode::<ImuSample>(&b[..5]).unwrap_err(),
            WireError::Short(5)
        );
        let mut c = encode(&imu(), 7);
        c[0] = b'X';
        assert_eq!(decode::<ImuSample>(&c).unwrap_err(), WireError::Magic);
    }

    #[test]
    fn trailing_and_truncated() {
        let mut b = encode(&imu(), 1);
        b.push(0);
        assert_eq!(decode::<ImuSample>(&b).unwrap_err(), WireError::Trailing(1));
        let b = encode(&imu(), 1);
        assert_eq!(
            decode::<ImuSample>(&b[..b.len() - 3]).unwrap_err(),
            WireError::Corrupt
        );
    }

    #[test]
    fn encode_into_matches_encode() {
        let mut buf = [0u8; 256];
        let n = encode_into(&imu(), 9, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &encode(&imu(), 9)[..]);
        let mut small = [0u8; 14];
        assert_eq!(
            encode_into(&imu(), 9, &mut small).unwrap_err(),
            WireError::BufferFull
        );
    }

    #[test]
    fn largest_nav_state_fits_the_encode_capacity() {
        // `encode` sizes its vector once; the largest message must not make it grow.
        let long = name(&"x".repeat(32)).unwrap();
        let n = NavState {
            t_us: u64::MAX,
            estimator_id: long.clone(),
            variant: long,
            rejected_inputs: u32::MAX,
            mag_earth_ut: Some([1.5; 3]),
            mag_bias_ut: Some([1.5; 3]),
            wind_ne_mps: Some([1.5; 2]),
            ..Default::default()
        };
        let b = encode(&n, u32::MAX);
        assert!(b.len() <= NavState::ENCODE_CAPACITY, "{} bytes", b.len());
        assert_eq!(decode::<NavState>(&b).unwrap().1, n);
        let s = SelectedNav {
            nav: n,
            ..Default::default()
        };
        let b = encode(&s, 1);
        assert!(b.len() <= SelectedNav::ENCODE_CAPACITY, "{} bytes", b.len());
        assert_eq!(decode::<SelectedNav>(&b).unwrap().1, s);
    }

    #[test]
    fn largest_imu_batch_fits_its_encode_capacity() {
        let big = ImuSample {
            t_us: u64::MAX,
            data: ImuData::Delta {
                dt_s: 0.001,
                dtheta_rad: [1e-3; 3],
                dvel_mps: [1e-2; 3],
            },
            temp_c: Some(25.0),
            clip: crate::msg::ClipFlags(0xff),
        };
        let mut b = ImuBatch::default();
        for i in 0..IMU_BATCH_MAX {
            let mut s = big;
            s.t_us -= (IMU_BATCH_MAX - i) as u64;
            b.samples.push(s).unwrap();
        }
        let e = encode(&b, u32::MAX);
        assert!(e.len() <= ImuBatch::ENCODE_CAPACITY, "{} bytes", e.len());
        assert!(
            e.len() + 64 > ImuBatch::ENCODE_CAPACITY,
            "{} bytes: too generous",
            e.len()
        );
        assert_eq!(decode::<ImuBatch>(&e).unwrap().1, b);
        // One sample more does not fit the type.
        assert!(b.samples.push(big).is_err());
    }

    #[test]
    fn encoding_names_kind_and_version() {
        let e = postcard_encoding(MsgKind::Nav);
        assert_eq!(e, "application/x-uavnav-postcard;kind=NavState;v=1");
        assert_eq!(parse_postcard_encoding(&e), Some(("NavState", 1)));
        assert_eq!(
            parse_postcard_encoding("application/x-uavnav-postcard;v=3;x=y;kind=GnssFix"),
            Some(("GnssFix", 3))
        );
        assert_eq!(parse_postcard_encoding("application/json"), None);
        assert_eq!(
            parse_postcard_encoding("application/x-uavnav-postcard"),
            None
        );
        for k in MsgKind::ALL {
            assert_eq!(MsgKind::from_u8(k as u8), Some(k));
        }
    }

    #[test]
    fn seq_tracker() {
        let mut t = SeqTracker::default();
        assert_eq!(t.observe(10), SeqEvent::First);
        assert_eq!(t.observe(11), SeqEvent::InOrder);
        assert_eq!(t.observe(14), SeqEvent::Lost(2));
        assert_eq!(t.observe(14), SeqEvent::Duplicate);
        assert_eq!(t.observe(12), SeqEvent::Reordered);
        assert_eq!(t.observe(15), SeqEvent::InOrder);
        assert_eq!(t.observe(0), SeqEvent::Restarted);
        assert_eq!(t.observe(1), SeqEvent::InOrder);
        assert_eq!(t.lost, 2);
        assert_eq!(t.duplicates, 1);
        assert_eq!(t.reordered, 1);
        assert_eq!(t.restarts, 1);
        let mut w = SeqTracker::default();
        w.observe(u32::MAX);
        assert_eq!(w.observe(0), SeqEvent::InOrder);
    }

    proptest::proptest! {
        #[test]
        fn random_bytes_never_panic(b in proptest::collection::vec(proptest::num::u8::ANY, 0..200)) {
            let _ = decode::<NavState>(&b);
            let _ = decode::<GnssFix>(&b);
            let _ = decode::<ImuSample>(&b);
        }

        #[test]
        fn gnss_round_trip(lat in -90.0f64..90.0, lon in -180.0f64..180.0, h in -100.0f64..10000.0, seq in 0u32..u32::MAX) {
            let g = GnssFix { lat_deg: lat, lon_deg: lon, height_ellipsoid_m: h, vel_n_mps: Some(1.0), ..Default::default() };
            let (hd, back) = decode::<GnssFix>(&encode(&g, seq)).unwrap();
            proptest::prop_assert_eq!(hd.seq, seq);
            proptest::prop_assert_eq!(back, g);
        }
    }
}
