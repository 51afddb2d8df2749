//! The Zenoh key space of uavnav.
//!
//! ```text
//! uavnav/<vehicle>/raw/imu | raw/imu_batch | raw/mag | raw/baro | raw/gnss | raw/vibration   sensor streams
//! uavnav/<vehicle>/status/<node>                                            link statistics, JSON
//! uavnav/<vehicle>/health/<node>                                            Heartbeat
//! uavnav/<vehicle>/alive/<node>                                             liveliness tokens
//! uavnav/<vehicle>/nav/<estimator-id>                                       NavState
//! uavnav/<vehicle>/nav/selected                                             SelectedNav
//! uavnav/<vehicle>/cmd/<node>/<verb>                                        queryables (JSON)
//! uavnav/<vehicle>/sim/truth                                                simulator truth (JSON)
//! uavnav/<vehicle>/ref/<source>                                             a flight controller's own estimate (JSON, reference only)
//! ```
//!
//! `selected` is reserved: no estimator may be called that. Names (vehicle, node,
//! estimator id) are 1–32 bytes of `[A-Za-z0-9_-]`, which keeps every key a valid Zenoh
//! key expression without wildcards (`*`, `$`, `?`, `#`, `/` are excluded).

/// Root of every key.
pub const ROOT: &str = "uavnav";
/// The reserved id of the selected navigation stream.
pub const SELECTED: &str = "selected";

/// Why a name is not acceptable in a key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    /// Empty name.
    #[error("name is empty")]
    Empty,
    /// Longer than 32 bytes.
    #[error("name is longer than 32 bytes")]
    TooLong,
    /// A character outside `[A-Za-z0-9_-]`.
    #[error("character {0:?} is not allowed in a name (use A-Z, a-z, 0-9, '_' and '-')")]
    BadChar(char),
    /// A reserved word.
    #[error("`{0}` is reserved")]
    Reserved(&'static str),
}

/// Check a vehicle, node or estimator name.
pub fn validate_name(s: &str) -> Result<(), NameError> {
    if s.is_empty() {
        return Err(NameError::Empty);
    }
    if s.len() > 32 {
        return Err(NameError::TooLong);
    }
    if let Some(c) = s
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        return Err(NameError::BadChar(c));
    }
    if s == SELECTED {
        return Err(NameError::Reserved(SELECTED));
    }
    Ok(())
}

/// Raw sensor streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawTopic {
    /// IMU.
    Imu,
    /// IMU samples in batches ([`crate::msg::ImuBatch`]; `sensor-publisher --imu-batch`).
    ImuBatch,
    /// Magnetometer.
    Mag,
    /// Barometer.
    Baro,
    /// GNSS fix.
    Gnss,
    /// Vibration metrics.
    Vibration,
}

impl RawTopic {
    /// Every raw stream.
    pub const ALL: [RawTopic; 6] = [
        Self::Imu,
        Self::ImuBatch,
        Self::Mag,
        Self::Baro,
        Self::Gnss,
        Self::Vibration,
    ];

    /// Last key segment.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Imu => "imu",
            Self::ImuBatch => "imu_batch",
            Self::Mag => "mag",
            Self::Baro => "baro",
            Self::Gnss => "gnss",
            Self::Vibration => "vibration",
        }
    }
}

#[cfg(feature = "std")]
pub use self::std_keys::*;

#[cfg(feature = "std")]
mod std_keys {
    use super::*;
    use std::string::String;

    /// Key builder for one vehicle.
    #[derive(Debug, Clone, PartialEq, Eq)]
    pub struct Keys {
        vehicle: String,
    }

    impl Keys {
        /// Keys of `vehicle` (validated).
        pub fn new(vehicle: &str) -> Result<Self, NameError> {
            validate_name(vehicle)?;
            Ok(Self {
                vehicle: vehicle.into(),
            })
        }
        /// The vehicle name.
        pub fn vehicle(&self) -> &str {
            &self.vehicle
        }
        /// What follows `uavnav/<v>/` in `key`.
        fn rest_of<'a>(&self, key: &'a str) -> Option<&'a str> {
            key.strip_prefix(ROOT)?
                .strip_prefix('/')?
                .strip_prefix(self.vehicle.as_str())?
                .strip_prefix('/')
        }
        fn k(&self, rest: &str) -> String {
            format!("{ROOT}/{}/{rest}", self.vehicle)
        }
        /// `uavnav/<v>/raw/<topic>`.
        pub fn raw(&self, t: RawTopic) -> String {
            self.k(&format!("raw/{}", t.as_str()))
        }
        /// `uavnav/<v>/raw/*`.
        pub fn raw_all(&self) -> String {
            self.k("raw/*")
        }
        /// `uavnav/<v>/nav/<id>` (id validated by the caller with [`validate_name`]).
        pub fn nav(&self, id: &str) -> String {
            self.k(&format!("nav/{id}"))
        }
        /// `uavnav/<v>/nav/*` — every estimator and the selected stream.
        pub fn nav_all(&self) -> String {
            self.k("nav/*")
        }
        /// `uavnav/<v>/nav/selected`.
        pub fn nav_selected(&self) -> String {
            self.k(&format!("nav/{SELECTED}"))
        }
        /// `uavnav/<v>/health/<node>`.
        pub fn health(&self, node: &str) -> String {
            self.k(&format!("health/{node}"))
        }
        /// `uavnav/<v>/health/*`.
        pub fn health_all(&self) -> String {
            self.k("health/*")
        }
        /// `uavnav/<v>/status/<node>`.
        pub fn status(&self, node: &str) -> String {
            self.k(&format!("status/{node}"))
        }
        /// `uavnav/<v>/alive/<node>`.
        pub fn alive(&self, node: &str) -> String {
            self.k(&format!("alive/{node}"))
        }
        /// `uavnav/<v>/alive/*`.
        pub fn alive_all(&self) -> String {
            self.k("alive/*")
        }
        /// `uavnav/<v>/cmd/<node>/<verb>`.
        pub fn cmd(&self, node: &str, verb: &str) -> String {
            self.k(&format!("cmd/{node}/{verb}"))
        }
        /// `uavnav/<v>/cmd/<node>/*`.
        pub fn cmd_all(&self, node: &str) -> String {
            self.k(&format!("cmd/{node}/*"))
        }
        /// `uavnav/<v>/sim/truth`: the simulator's ground truth (JSON), published only by
        /// simulated sources so monitors can score estimators live.
        pub fn sim_truth(&self) -> String {
            self.k("sim/truth")
        }
        /// `uavnav/<v>/ref/<source>`: another system's own estimate (JSON, like
        /// `sim/truth`), e.g. a MAVLink flight controller's — a reference to compare
        /// against, never an estimator input or a selector candidate.
        pub fn reference(&self, source: &str) -> String {
            self.k(&format!("ref/{source}"))
        }
        /// `uavnav/<v>/ref/*`.
        pub fn reference_all(&self) -> String {
            self.k("ref/*")
        }
        /// Estimator id from a `nav/<id>` key of this vehicle (not `selected`).
        /// Called for every solution the selector receives, so it parses the key in
        /// place (no prefix string is built).
        pub fn estimator_of<'a>(&self, key: &'a str) -> Option<&'a str> {
            let id = self.rest_of(key)?.strip_prefix("nav/")?;
            (validate_name(id).is_ok()).then_some(id)
        }
        /// Node name from an `alive/<node>` or `health/<node>` key of this vehicle.
        pub fn node_of<'a>(&self, key: &'a str) -> Option<&'a str> {
            let rest = self.rest_of(key)?;
            let node = rest
                .strip_prefix("alive/")
                .or_else(|| rest.strip_prefix("health/"))?;
            (validate_name(node).is_ok()).then_some(node)
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn keys_are_as_documented() {
            let k = Keys::new("ul-01").unwrap();
            assert_eq!(k.raw(RawTopic::Imu), "uavnav/ul-01/raw/imu");
            assert_eq!(k.nav("eskf-a"), "uavnav/ul-01/nav/eskf-a");
            assert_eq!(k.nav_selected(), "uavnav/ul-01/nav/selected");
            assert_eq!(k.alive("w1"), "uavnav/ul-01/alive/w1");
            assert_eq!(k.cmd("w1", "status"), "uavnav/ul-01/cmd/w1/status");
            assert_eq!(k.reference("sensors"), "uavnav/ul-01/ref/sensors");
            assert_eq!(k.estimator_of("uavnav/ul-01/nav/eskf-a"), Some("eskf-a"));
            assert_eq!(k.estimator_of("uavnav/ul-01/nav/selected"), None);
            assert_eq!(k.node_of("uavnav/ul-01/alive/w1"), Some("w1"));
        }

        #[test]
        fn keys_of_other_vehicles_and_topics_are_not_parsed() {
            let k = Keys::new("ul-01").unwrap();
            // Another vehicle whose name starts with this one's, or a truncated root.
            assert_eq!(k.estimator_of("uavnav/ul-012/nav/eskf"), None);
            assert_eq!(k.estimator_of("uavnav/ul-0/nav/eskf"), None);
            assert_eq!(k.estimator_of("uavnavx/ul-01/nav/eskf"), None);
            assert_eq!(k.estimator_of("uavnav/ul-01nav/eskf"), None);
            assert_eq!(k.estimator_of("uavnav/ul-01/health/eskf"), None);
            assert_eq!(k.estimator_of("uavnav/ul-01/nav/"), None);
            assert_eq!(k.estimator_of("uavnav/ul-01/nav/a/b"), None);
            assert_eq!(k.node_of("uavnav/ul-01/health/w1"), Some("w1"));
            assert_eq!(k.node_of("uavnav/ul-02/alive/w1"), None);
            assert_eq!(k.node_of("uavnav/ul-01/nav/w1"), None);
        }

        #[test]
        fn names_are_validated() {
            assert_eq!(Keys::new("").unwrap_err(), NameError::Empty);
            assert_eq!(Keys::new("a/b").unwrap_err(), NameError::BadChar('/'));
            assert_eq!(Keys::new("a*").unwrap_err(), NameError::BadChar('*'));
            assert_eq!(
                validate_name("selected"),
                Err(NameError::Reserved("selected"))
            );
            assert_eq!(validate_name(&"x".repeat(33)), Err(NameError::TooLong));
            assert!(validate_name("eskf_2-b").is_ok());
        }
    }
}
