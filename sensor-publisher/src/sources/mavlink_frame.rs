//! MAVLink frame splitting with counters, on top of the `mavlink` crate.
//!
//! The crate's own readers skip frames with a bad checksum silently; a sensor source must
//! report them (link quality), so this module finds frame boundaries itself and leaves
//! the checksum (with the dialect's CRC-extra byte, [`mavlink::calculate_crc`]) and the
//! payload decoding ([`::mavlink::Message::parse`], `ardupilotmega` dialect, which includes
//! `common`) to the crate.
//!
//! Accepted: MAVLink 1 (`0xFE`) and MAVLink 2 (`0xFD`) frames, MAVLink 2 with the
//! signature flag (the 13-byte signature is skipped and counted, not verified: no key is
//! configured on the receiving side, and the checksum still protects the payload). Other
//! incompatibility flags are refused (the frame cannot be read safely). A frame whose
//! message id the dialect does not know is skipped whole and counted (its checksum cannot
//! be verified without its CRC-extra); a frame with a bad checksum is counted and the
//! search restarts one byte after its start, so a frame marker inside garbage is not lost.

use std::collections::HashMap;

use ::mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavlinkVersion, Message};
use serde::Serialize;

/// MAVLink 1 start byte.
pub const STX_V1: u8 = 0xFE;
/// MAVLink 2 start byte.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame is signed.
pub const IFLAG_SIGNED: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;

/// One decoded frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Protocol version of the frame.
    pub version: MavlinkVersion,
    /// Sender system id.
    pub system_id: u8,
    /// Sender component id.
    pub component_id: u8,
    /// Sequence number.
    pub seq: u8,
    /// The frame carried a (skipped) MAVLink 2 signature.
    pub signed: bool,
    /// The message.
    pub msg: MavMessage,
}

/// Counters of a [`FrameDecoder`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FrameStats {
    /// Bytes fed.
    pub bytes: u64,
    /// Frames with a good checksum that decoded.
    pub frames_ok: u64,
    /// MAVLink 1 frames among them.
    pub frames_v1: u64,
    /// MAVLink 2 frames among them.
    pub frames_v2: u64,
    /// Signed MAVLink 2 frames among them.
    pub signed: u64,
    /// Frames with a bad checksum.
    pub crc_errors: u64,
    /// Frames of message ids the dialect does not know (skipped).
    pub unknown_ids: u64,
    /// Frames with a good checksum whose payload did not decode (bad enum value…).
    pub parse_errors: u64,
    /// MAVLink 2 frames with unsupported incompatibility flags.
    pub bad_flags: u64,
    /// Frames missing according to the senders' sequence numbers.
    pub seq_lost: u64,
    /// Times bytes had to be skipped to find a frame start.
    pub resyncs: u64,
}

/// Splits a byte stream into MAVLink frames.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    last_seq: HashMap<(u8, u8), u8>,
    stats: FrameStats,
    in_garbage: bool,
}

/// Header length after the start byte.
fn header_len(v: MavlinkVersion) -> usize {
    match v {
        MavlinkVersion::V1 => 5,
        MavlinkVersion::V2 => 9,
    }
}

impl FrameDecoder {
    /// A decoder with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// The counters.
    pub fn stats(&self) -> &FrameStats {
        &self.stats
    }

    /// Forget a partial frame and the senders' sequence numbers (a new connection).
    pub fn reset_link(&mut self) {
        self.buf.clear();
        self.last_seq.clear();
        self.in_garbage = false;
    }

    /// Drop a partial frame left in the buffer (records of a log are whole frames).
    pub fn discard_partial(&mut self) {
        self.buf.clear();
        self.in_garbage = false;
    }

    fn skip(&mut self, n: usize) {
        if !self.in_garbage {
            self.stats.resyncs += 1;
            self.in_garbage = true;
        }
        self.buf.drain(..n);
    }

    /// Feed bytes; `out` gets every complete, valid frame in order.
    pub fn push(&mut self, bytes: &[u8], mut out: impl FnMut(Frame)) {
        self.stats.bytes += bytes.len() as u64;
        self.buf.extend_from_slice(bytes);
        loop {
            let Some(start) = self.buf.iter().position(|b| *b == STX_V1 || *b == STX_V2) else {
                if !self.buf.is_empty() {
                    let n = self.buf.len();
                    self.skip(n);
                }
                return;
            };
            if start > 0 {
                self.skip(start);
            }
            match self.try_frame() {
                Step::NeedMore => return,
                Step::Skip(n) => self.skip(n),
                Step::Frame(f, n) => {
                    self.buf.drain(..n);
                    self.in_garbage = false;
                    out(*f);
                }
                Step::Consumed(n) => {
                    self.buf.drain(..n);
                    self.in_garbage = false;
                }
            }
        }
    }

    fn try_frame(&mut self) -> Step {
        let b = &self.buf;
        let version = if b[0] == STX_V2 {
            MavlinkVersion::V2
        } else {
            MavlinkVersion::V1
        };
        let hl = header_len(version);
        if b.len() < 1 + hl {
            return Step::NeedMore;
        }
        let len = usize::from(b[1]);
        let (signed, msg_id, sys, comp, seq) = match version {
            MavlinkVersion::V1 => (false, u32::from(b[5]), b[3], b[4], b[2]),
            MavlinkVersion::V2 => {
                let incompat = b[2];
                if incompat & !IFLAG_SIGNED != 0 {
                    self.stats.bad_flags += 1;
                    return Step::Skip(1);
                }
                (
                    incompat & IFLAG_SIGNED != 0,
                    u32::from_le_bytes([b[7], b[8], b[9], 0]),
                    b[5],
                    b[6],
                    b[4],
                )
            }
        };
        let crc_end = 1 + hl + len;
        let total = crc_end + 2 + if signed { SIGNATURE_LEN } else { 0 };
        if b.len() < total {
            return Step::NeedMore;
        }
        if MavMessage::default_message_from_id(msg_id).is_none() {
            self.stats.unknown_ids += 1;
            self.count_seq(sys, comp, seq);
            return Step::Consumed(total);
        }
        let crc = mavlink::calculate_crc(&b[1..crc_end], MavMessage::extra_crc(msg_id));
        if crc != u16::from_le_bytes([b[crc_end], b[crc_end + 1]]) {
            self.stats.crc_errors += 1;
            return Step::Skip(1);
        }
        let payload = &b[1 + hl..crc_end];
        match MavMessage::parse(version, msg_id, payload) {
            Ok(msg) => {
                self.stats.frames_ok += 1;
                match version {
                    MavlinkVersion::V1 => self.stats.frames_v1 += 1,
                    MavlinkVersion::V2 => self.stats.frames_v2 += 1,
                }
                if signed {
                    self.stats.signed += 1;
                }
                self.count_seq(sys, comp, seq);
                Step::Frame(
                    Box::new(Frame {
                        version,
                        system_id: sys,
                        component_id: comp,
                        seq,
                        signed,
                        msg,
                    }),
                    total,
                )
            }
            Err(_) => {
                self.stats.parse_errors += 1;
                self.count_seq(sys, comp, seq);
                Step::Consumed(total)
            }
        }
    }

    fn count_seq(&mut self, sys: u8, comp: u8, seq: u8) {
        if let Some(last) = self.last_seq.insert((sys, comp), seq) {
            let gap = seq.wrapping_sub(last).wrapping_sub(1);
            // A gap of 255 is a repeated number (a duplicate), not 255 lost frames.
            if gap != u8::MAX {
                self.stats.seq_lost += u64::from(gap);
            }
        }
    }
}

enum Step {
    NeedMore,
    Skip(usize),
    Consumed(usize),
    Frame(Box<Frame>, usize),
}

/// Encode `msg` as one MAVLink 2 frame (unsigned).
pub fn encode_v2(system_id: u8, component_id: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut v = Vec::with_capacity(280);
    let header = mavlink::MavHeader {
        system_id: system_id.into(),
        component_id,
        sequence: seq,
    };
    // Writing to a Vec cannot fail.
    let _ = mavlink::write_v2_msg(&mut v, header, msg);
    v
}

/// Encode `msg` as one MAVLink 1 frame (messages with ids above 255 cannot be: `None`).
pub fn encode_v1(system_id: u8, component_id: u8, seq: u8, msg: &MavMessage) -> Option<Vec<u8>> {
    if msg.message_id() > 255 {
        return None;
    }
    let mut v = Vec::with_capacity(280);
    let header = mavlink::MavHeader {
        system_id: system_id.into(),
        component_id,
        sequence: seq,
    };
    mavlink::write_v1_msg(&mut v, header, msg).ok()?;
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::mavlink::dialects::ardupilotmega::{
        MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
    };

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_FIXED_WING,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    #[test]
    fn splits_v1_v2_counts_crc_errors_gaps_and_garbage() {
        let mut bytes = vec![0x00, 0x11];
        bytes.extend(encode_v2(1, 1, 0, &hb()));
        bytes.extend(encode_v1(1, 1, 1, &hb()).unwrap());
        let mut bad = encode_v2(1, 1, 2, &hb());
        bad[12] ^= 0x40;
        bytes.extend(bad);
        // Sequence 3 lost.
        bytes.extend(encode_v2(1, 1, 4, &hb()));
        let mut d = FrameDecoder::new();
        let mut got = Vec::new();
        // Byte by byte: boundaries do not matter.
        for b in &bytes {
            d.push(std::slice::from_ref(b), |f| got.push(f));
        }
        assert_eq!(got.len(), 3);
        assert_eq!(got[0].version, MavlinkVersion::V2);
        assert_eq!(got[1].version, MavlinkVersion::V1);
        assert_eq!(got[2].seq, 4);
        let s = d.stats();
        assert_eq!(s.crc_errors, 1);
        // 2 (seq 2 had a bad checksum, seq 3 never came).
        assert_eq!(s.seq_lost, 2);
        assert!(s.resyncs >= 1);
        assert_eq!(s.bytes, bytes.len() as u64);
    }

    #[test]
    fn signed_frames_are_accepted_and_unknown_flags_refused() {
        let mut f = encode_v2(1, 1, 0, &hb());
        f[2] |= IFLAG_SIGNED;
        let end = f.len() - 2;
        let crc = mavlink::calculate_crc(&f[1..end], MavMessage::extra_crc(0));
        f[end..].copy_from_slice(&crc.to_le_bytes());
        f.extend([1u8; 13]);
        let mut g = encode_v2(1, 1, 1, &hb());
        g[2] |= 0x80;
        let mut d = FrameDecoder::new();
        let mut n = 0;
        d.push(&f, |_| n += 1);
        d.push(&g, |_| n += 1);
        assert_eq!(n, 1);
        assert_eq!(d.stats().signed, 1);
        assert_eq!(d.stats().bad_flags, 1);
    }
}
