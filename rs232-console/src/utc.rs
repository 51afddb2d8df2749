//! UTC with leap seconds, for the NMEA output's epoch grid.
//!
//! NMEA sentences carry UTC labels (`hhmmss.ss`, a positive leap second is `235960.xx`).
//! Arithmetic on labels runs on a *linear* time scale that counts every SI second, leap
//! seconds included: µs since 1970-01-01T00:00:00 UTC plus one second for each leap second
//! inserted since (the offset from TAI is constant). [`LeapSeconds`] converts between the
//! two with the IERS table of leap seconds (Bulletin C; the last one at the end of
//! 2016-12-31, none announced since up to this release) and with any day on which the
//! receiver itself reported a second 60.

use common::msg::{civil_from_days, days_from_civil, UtcTime};

const US_PER_S: i64 = 1_000_000;
const US_PER_DAY: i64 = 86_400 * US_PER_S;

/// Days (as `(year, month, day)`) whose last minute had 61 seconds: every positive leap
/// second since 1972 (IERS Bulletin C). No negative leap second has ever occurred.
const IERS_LEAP_DAYS: [(i64, i64, i64); 27] = [
    (1972, 6, 30),
    (1972, 12, 31),
    (1973, 12, 31),
    (1974, 12, 31),
    (1975, 12, 31),
    (1976, 12, 31),
    (1977, 12, 31),
    (1978, 12, 31),
    (1979, 12, 31),
    (1981, 6, 30),
    (1982, 6, 30),
    (1983, 6, 30),
    (1985, 6, 30),
    (1987, 12, 31),
    (1989, 12, 31),
    (1990, 12, 31),
    (1992, 6, 30),
    (1993, 6, 30),
    (1994, 6, 30),
    (1995, 12, 31),
    (1997, 6, 30),
    (1998, 12, 31),
    (2005, 12, 31),
    (2008, 12, 31),
    (2012, 6, 30),
    (2015, 6, 30),
    (2016, 12, 31),
];

/// The leap-second days known: the IERS table plus days a receiver showed a second 60 on.
#[derive(Debug, Clone)]
pub struct LeapSeconds {
    /// Day numbers since 1970-01-01, sorted.
    days: Vec<i64>,
}

impl Default for LeapSeconds {
    fn default() -> Self {
        Self {
            days: IERS_LEAP_DAYS
                .iter()
                .map(|&(y, m, d)| days_from_civil(y, m, d))
                .collect(),
        }
    }
}

impl LeapSeconds {
    /// Record that `day` (days since 1970-01-01) ends with a leap second.
    pub fn insert_day(&mut self, day: i64) {
        if let Err(i) = self.days.binary_search(&day) {
            self.days.insert(i, day);
        }
    }

    /// True if `day` ends with a leap second.
    pub fn is_leap_day(&self, day: i64) -> bool {
        self.days.binary_search(&day).is_ok()
    }

    fn before(&self, day: i64) -> i64 {
        self.days.partition_point(|d| *d < day) as i64
    }

    /// Linear µs of the start of `day`.
    pub fn day_start(&self, day: i64) -> i64 {
        day * US_PER_DAY + self.before(day) * US_PER_S
    }

    /// Length of `day`, µs (86 401 s on a leap-second day).
    pub fn day_len(&self, day: i64) -> i64 {
        US_PER_DAY + if self.is_leap_day(day) { US_PER_S } else { 0 }
    }

    /// The linear time of a UTC label (second 60 is the leap second). A label with second
    /// 60 teaches this table that its day ends with a leap second.
    pub fn to_linear(&mut self, u: &UtcTime) -> i64 {
        let day = days_from_civil(u.year.into(), u.month.into(), u.day.into());
        if u.second == 60 {
            self.insert_day(day);
        }
        let sod = i64::from(u.hour) * 3600 + i64::from(u.minute) * 60 + i64::from(u.second);
        self.day_start(day) + sod * US_PER_S + i64::from(u.nanos / 1000)
    }

    /// The UTC label of a linear time (µs resolution).
    pub fn to_utc(&self, linear_us: i64) -> UtcTime {
        let day = self.day_of(linear_us);
        let rem = linear_us - self.day_start(day);
        let (y, m, d) = civil_from_days(day);
        let (hour, minute, second) = if rem >= US_PER_DAY {
            (23, 59, 60)
        } else {
            let s = rem / US_PER_S;
            ((s / 3600) as u8, (s / 60 % 60) as u8, (s % 60) as u8)
        };
        UtcTime {
            year: y.clamp(0, i64::from(u16::MAX)) as u16,
            month: m,
            day: d,
            hour,
            minute,
            second,
            nanos: (rem % US_PER_S * 1000) as u32,
        }
    }

    /// The day a linear time falls in.
    pub fn day_of(&self, linear_us: i64) -> i64 {
        let mut day = linear_us.div_euclid(US_PER_DAY);
        while self.day_start(day) > linear_us {
            day -= 1;
        }
        while self.day_start(day) + self.day_len(day) <= linear_us {
            day += 1;
        }
        day
    }

    /// The first epoch of the output grid strictly after `linear_us`: the grid of rate
    /// `rate_hz` restarts at every UTC midnight, so at integer rates (and periods that
    /// divide a day) epochs fall on the same fractions of every UTC second, the leap second
    /// included.
    pub fn next_epoch(&self, linear_us: i64, rate_hz: f64) -> i64 {
        let day = self.day_of(linear_us);
        let start = self.day_start(day);
        let s = (linear_us - start) as f64;
        let period = 1e6 / rate_hz;
        let mut n = (s / period).floor() as i64;
        loop {
            n += 1;
            let t = start + (n as f64 * period).round() as i64;
            if t >= start + self.day_len(day) {
                return start + self.day_len(day);
            }
            if t > linear_us {
                return t;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn utc(y: u16, mo: u8, d: u8, h: u8, mi: u8, s: u8, ms: u32) -> UtcTime {
        UtcTime {
            year: y,
            month: mo,
            day: d,
            hour: h,
            minute: mi,
            second: s,
            nanos: ms * 1_000_000,
        }
    }

    #[test]
    fn leap_second_of_2016_is_counted() {
        let mut l = LeapSeconds::default();
        let a = l.to_linear(&utc(2016, 12, 31, 23, 59, 59, 800));
        let b = l.to_linear(&utc(2016, 12, 31, 23, 59, 60, 0));
        let c = l.to_linear(&utc(2017, 1, 1, 0, 0, 0, 0));
        assert_eq!(b - a, 200_000);
        assert_eq!(c - b, 1_000_000);
        assert_eq!(l.to_utc(a + 400_000), utc(2016, 12, 31, 23, 59, 60, 200));
        assert_eq!(l.to_utc(c), utc(2017, 1, 1, 0, 0, 0, 0));
        // 27 leap seconds between 1972 and 2017: the linear scale is 27 s ahead of Unix time.
        assert_eq!(c - utc(2017, 1, 1, 0, 0, 0, 0).unix_us(), 27_000_000);
    }

    #[test]
    fn a_receivers_second_60_adds_a_leap_day() {
        let mut l = LeapSeconds::default();
        let t = l.to_linear(&utc(2027, 6, 30, 23, 59, 60, 500));
        assert!(l.is_leap_day(days_from_civil(2027, 6, 30)));
        assert_eq!(l.to_utc(t), utc(2027, 6, 30, 23, 59, 60, 500));
        assert_eq!(l.to_utc(t + 500_000), utc(2027, 7, 1, 0, 0, 0, 0));
    }

    #[test]
    fn grid_is_on_utc_fractions_through_midnight_and_leap_second() {
        let mut l = LeapSeconds::default();
        let mut t = l.to_linear(&utc(2016, 12, 31, 23, 59, 59, 130));
        let mut labels = Vec::new();
        for _ in 0..12 {
            t = l.next_epoch(t, 5.0);
            let u = l.to_utc(t);
            labels.push((u.second, u.nanos / 1_000_000));
        }
        assert_eq!(
            labels,
            vec![
                (59, 200),
                (59, 400),
                (59, 600),
                (59, 800),
                (60, 0),
                (60, 200),
                (60, 400),
                (60, 600),
                (60, 800),
                (0, 0),
                (0, 200),
                (0, 400)
            ]
        );
        let jan1 = l.to_linear(&utc(2026, 1, 1, 0, 0, 0, 0));
        let t3 = l.next_epoch(jan1, 3.0);
        assert_eq!(l.to_utc(t3).nanos, 333_333_000);
    }
}
