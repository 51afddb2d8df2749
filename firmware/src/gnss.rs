//! GNSS receiver on a UART: configuration messages for the receiver (u-blox UBX) and the
//! receive path: UBX NAV-PVT through `common::ubx`, or NMEA 0183 (GGA, RMC, GSA, VTG)
//! through `common::nmea`'s epoch assembler, into [`GnssFix`]. Both parsers see every
//! byte, so a receiver may send either protocol or both. A receiver that sends both
//! reports each epoch twice; NAV-PVT is preferred (it carries the vertical velocity and
//! the accuracies): while NAV-PVT fixes keep arriving (one within [`UBX_HOLD_US`]),
//! NMEA epochs are counted but not reported, so every epoch gives one fix.
//!
//! Time: the fix is stamped with the board time at which its last byte arrived
//! (`t_us`); the fix also carries the receiver's UTC. With the PPS edge (captured on the
//! board clock and sent as an IBL `Pps` frame) the computer maps board time to UTC: the
//! PPS marks the start of the UTC second that the next NAV-PVT with `nano ≈ 0` names.

use common::msg::GnssFix;
use common::nmea::{parse_sentence, NmeaFixAssembler, NmeaParser};
use common::ubx::{self, TimeRef, UbxMessage, UbxOut, UbxParser};

/// Largest UBX payload handled (NAV-PVT is 92 bytes).
pub const MAX_FRAME: usize = 128;

/// How long after the last NAV-PVT the NMEA epochs stay unreported, µs (two epochs at
/// the slowest 1 Hz rate): if the receiver stops sending UBX, NMEA takes over.
pub const UBX_HOLD_US: u64 = 2_000_000;

/// The messages that put a u-blox receiver into the mode the board expects: UBX only on
/// its UART1 at `baud`, navigation rate `rate_hz` (1–10 Hz) on GPS time, NAV-PVT every
/// epoch. Send them in order (each is acknowledged with ACK-ACK).
pub fn receiver_config(rate_hz: u8, baud: u32) -> [UbxOut; 3] {
    let rate = rate_hz.clamp(1, 10) as u16;
    [
        ubx::cfg_prt_uart(1, baud, ubx::PROTO_UBX, ubx::PROTO_UBX),
        ubx::cfg_rate(1000 / rate, 1, TimeRef::Gps),
        ubx::cfg_msg(ubx::class::NAV, ubx::msg_id::NAV_PVT, 1),
    ]
}

/// Counters of the receive path.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GnssCounters {
    /// NAV-PVT fixes decoded.
    pub fixes: u32,
    /// Fixes assembled from NMEA epochs and reported.
    pub nmea_fixes: u32,
    /// NMEA epochs not reported because NAV-PVT gives the same epochs.
    pub nmea_superseded: u32,
    /// ACK-ACK received.
    pub acks: u32,
    /// ACK-NAK received (a configuration message was refused).
    pub naks: u32,
    /// UBX frames that failed to decode (wrong length).
    pub bad_messages: u32,
}

/// The receive path.
pub struct Gnss {
    parser: UbxParser<MAX_FRAME>,
    nmea: NmeaParser,
    epochs: NmeaFixAssembler,
    counters: GnssCounters,
    last_pvt_us: Option<u64>,
}

impl Default for Gnss {
    fn default() -> Self {
        Self::new()
    }
}

impl Gnss {
    /// Idle receiver.
    pub fn new() -> Self {
        Self {
            parser: UbxParser::new(),
            nmea: NmeaParser::new(),
            epochs: NmeaFixAssembler::new(),
            counters: GnssCounters::default(),
            last_pvt_us: None,
        }
    }
    /// Counters.
    pub fn counters(&self) -> &GnssCounters {
        &self.counters
    }
    /// Checksum failures and other framing counters of the UBX parser.
    pub fn ubx_stats(&self) -> &ubx::UbxStats {
        self.parser.stats()
    }
    /// Feed bytes that arrived by board time `t_us`; `on_fix` gets every NAV-PVT and
    /// every completed NMEA epoch unless NAV-PVT arrived within [`UBX_HOLD_US`].
    pub fn feed(&mut self, t_us: u64, bytes: &[u8], mut on_fix: impl FnMut(GnssFix)) {
        for &b in bytes {
            let mut pvt = None;
            let c = &mut self.counters;
            self.parser.push(
                b,
                &mut |f: ubx::UbxFrame<'_>| match UbxMessage::from_frame(&f) {
                    Ok(UbxMessage::NavPvt(p)) => pvt = Some(p),
                    Ok(UbxMessage::Ack { .. }) => c.acks = c.acks.wrapping_add(1),
                    Ok(UbxMessage::Nak { .. }) => c.naks = c.naks.wrapping_add(1),
                    Ok(UbxMessage::Other { .. }) => {}
                    Err(_) => c.bad_messages = c.bad_messages.wrapping_add(1),
                },
            );
            if let Some(p) = pvt {
                self.counters.fixes = self.counters.fixes.wrapping_add(1);
                self.last_pvt_us = Some(t_us);
                on_fix(p.to_gnss_fix(t_us));
            }
            if let Some(body) = self.nmea.push(b) {
                if let Ok(s) = parse_sentence(body) {
                    if let Some(f) = self.epochs.push(&s, t_us) {
                        let ubx_live = self
                            .last_pvt_us
                            .is_some_and(|t| t_us.saturating_sub(t) <= UBX_HOLD_US);
                        if ubx_live {
                            self.counters.nmea_superseded =
                                self.counters.nmea_superseded.wrapping_add(1);
                        } else {
                            self.counters.nmea_fixes = self.counters.nmea_fixes.wrapping_add(1);
                            on_fix(f);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use common::ubx::NavPvt;

    /// A NAV-PVT frame of a 3-D fix near Příbram.
    pub fn pvt_frame() -> std::vec::Vec<u8> {
        let p = NavPvt {
            itow_ms: 345_600_000,
            year: 2016,
            month: 5,
            day: 20,
            hour: 10,
            minute: 30,
            second: 15,
            valid: ubx::VALID_DATE | ubx::VALID_TIME,
            fix_type: 3,
            flags: ubx::FLAG_GNSS_FIX_OK,
            num_sv: 11,
            lat_e7: 496_951_234,
            lon_e7: 139_431_234,
            height_mm: 512_000,
            h_msl_mm: 467_000,
            h_acc_mm: 1500,
            v_acc_mm: 3000,
            vel_n_mm_s: 45_000,
            g_speed_mm_s: 45_000,
            p_dop_e2: 150,
            long_form: true,
            ..Default::default()
        };
        let mut out = [0u8; 100];
        let n = ubx::write_frame(1, 7, &p.to_payload(), &mut out).unwrap();
        out[..n].to_vec()
    }

    #[test]
    fn nav_pvt_in_pieces_with_garbage() {
        let mut g = Gnss::new();
        let mut fixes = std::vec::Vec::new();
        let mut bytes = std::vec![0x00, 0xB5, 0x13];
        bytes.extend(pvt_frame());
        let ack = {
            let mut o = [0u8; 10];
            let n = ubx::write_frame(5, 1, &[6, 8], &mut o).unwrap();
            o[..n].to_vec()
        };
        bytes.extend(ack);
        for (i, c) in bytes.chunks(7).enumerate() {
            g.feed(1000 * i as u64, c, |f| fixes.push(f));
        }
        assert_eq!(fixes.len(), 1);
        let f = fixes[0];
        assert!((f.lat_deg - 49.6951234).abs() < 1e-9);
        assert!((f.lon_deg - 13.9431234).abs() < 1e-9);
        assert!(f.fix.is_3d());
        assert_eq!(f.num_sv, 11);
        assert_eq!(f.utc.unwrap().second, 15);
        // Stamped with the arrival time of the chunk holding the last byte.
        assert_eq!(f.t_us, 1000 * ((3 + 100 - 1) / 7) as u64);
        assert_eq!(g.counters().acks, 1);
    }

    fn sentence(body: &str) -> std::string::String {
        std::format!("${}*{:02X}\r\n", body, common::nmea::checksum(body))
    }

    #[test]
    fn nmea_epochs_become_fixes() {
        let mut g = Gnss::new();
        let mut fixes = std::vec::Vec::new();
        let mut s = std::string::String::new();
        for t in ["103015.00", "103016.00", "103017.00"] {
            s += &sentence(&std::format!(
                "GPGGA,{t},4941.70740,N,01356.58740,E,1,09,1.0,467.0,M,45.0,M,,"
            ));
            s += &sentence(&std::format!(
                "GPRMC,{t},A,4941.70740,N,01356.58740,E,87.5,0.0,200516,,,A"
            ));
        }
        g.feed(42, s.as_bytes(), |f| fixes.push(f));
        assert!(fixes.len() >= 2, "{}", fixes.len());
        let f = fixes[0];
        assert!((f.lat_deg - 49.695123).abs() < 1e-6, "{}", f.lat_deg);
        assert!((f.lon_deg - 13.943123).abs() < 1e-6);
        assert!((f.height_ellipsoid_m - 512.0).abs() < 1e-6);
        assert_eq!(f.utc.unwrap().second, 15);
        assert_eq!(g.counters().nmea_fixes as usize, fixes.len());
    }

    #[test]
    fn nav_pvt_supersedes_nmea_while_it_arrives() {
        let mut g = Gnss::new();
        let mut fixes = std::vec::Vec::new();
        let epoch = |t: &str| {
            sentence(&std::format!(
                "GPGGA,{t},4941.70740,N,01356.58740,E,1,09,1.0,467.0,M,45.0,M,,"
            )) + &sentence(&std::format!(
                "GPRMC,{t},A,4941.70740,N,01356.58740,E,87.5,0.0,200516,,,A"
            ))
        };
        // Each epoch as NAV-PVT then GGA + RMC, 200 ms apart: one fix per epoch.
        let times = ["103015.00", "103015.20", "103015.40", "103015.60"];
        for (k, t) in times.iter().enumerate() {
            let t_us = 200_000 * k as u64;
            g.feed(t_us, &pvt_frame(), |f| fixes.push(f));
            g.feed(t_us, epoch(t).as_bytes(), |f| fixes.push(f));
        }
        let n_nmea = g.counters().nmea_fixes + g.counters().nmea_superseded;
        assert!(n_nmea >= 3, "NMEA epochs assembled: {n_nmea}");
        assert_eq!(g.counters().nmea_fixes, 0);
        assert_eq!(fixes.len(), times.len());
        assert_eq!(g.counters().fixes as usize, times.len());
        // NAV-PVT stops: after the hold time NMEA epochs are reported again.
        let t_us = 600_000 + UBX_HOLD_US + 1;
        g.feed(t_us, epoch("103018.00").as_bytes(), |f| fixes.push(f));
        g.feed(t_us + 200_000, epoch("103018.20").as_bytes(), |f| {
            fixes.push(f)
        });
        assert!(g.counters().nmea_fixes >= 1);
        assert_eq!(fixes.len(), times.len() + g.counters().nmea_fixes as usize);
    }

    #[test]
    fn configuration_messages() {
        let [prt, rate, msg] = receiver_config(5, 115_200);
        // CFG-RATE: 200 ms, 1 cycle, GPS time.
        assert_eq!(&rate[..6], &[0xB5, 0x62, 0x06, 0x08, 6, 0]);
        assert_eq!(&rate[6..12], &[200, 0, 1, 0, 1, 0]);
        assert_eq!(&prt[2..4], &[0x06, 0x00]);
        assert_eq!(
            u32::from_le_bytes([prt[14], prt[15], prt[16], prt[17]]),
            115_200
        );
        assert_eq!(&msg[6..9], &[0x01, 0x07, 1]);
        for m in [&prt, &rate, &msg] {
            let n = m.len();
            assert_eq!(ubx::checksum(&m[2..n - 2]), [m[n - 2], m[n - 1]]);
        }
    }
}
