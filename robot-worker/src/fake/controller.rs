//! Which controller the fake stands in for. Each profile is one named software version with
//! its arm, its clock and its dashboard's command set; everything version-dependent in the
//! fake reads it from here.
//!
//! - [`Controller::ESeries`] (the default): a UR5e on PolyScope 5.11.1.108318, 500 Hz.
//! - [`Controller::Cb3`]: a UR5 (the paper's arm) on CB3 software 3.15.7.106331, 125 Hz.
//!
//! Both carry a Robotiq 2F-85 with the Robotiq Grippers URCap 1.8 socket on port 63352.

use crate::ur::kinematics::ArmModel;
use crate::ur::rtde::ControllerVersion;
use crate::ur::rtde::fields::Series;

/// A named controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Controller {
    /// UR5 on CB3, software 3.15.7.106331.
    Cb3,
    /// UR5e on the e-Series, PolyScope 5.11.1.108318.
    ESeries,
}

impl Controller {
    /// The `v` (URControl version) answer.
    pub fn version(self) -> ControllerVersion {
        let (major, minor, bugfix, build) = match self {
            Controller::Cb3 => (3, 15, 7, 106_331),
            Controller::ESeries => (5, 11, 1, 108_318),
        };
        ControllerVersion {
            major,
            minor,
            bugfix,
            build,
        }
    }

    /// The dashboard's `PolyscopeVersion` answer.
    pub fn polyscope_version(self) -> String {
        let date = match self {
            Controller::Cb3 => "Dec 08 2021",
            Controller::ESeries => "Jun 24 2021",
        };
        format!("URSoftware {} ({date})", self.version())
    }

    /// The arm.
    pub fn arm(self) -> ArmModel {
        ArmModel::of(self.series())
    }

    /// The serial number the dashboard reports.
    pub fn serial_number(self) -> &'static str {
        match self {
            Controller::Cb3 => "2019301234",
            Controller::ESeries => "20215501234",
        }
    }

    /// The field set and clock of its RTDE server.
    pub fn series(self) -> Series {
        Series::of(&self.version())
    }

    /// One controller tick, seconds (2 ms on the e-Series, 8 ms on CB3).
    pub fn tick_s(self) -> f64 {
        1.0 / self.series().max_frequency_hz()
    }

    /// How its dashboard writes a boolean: `True` on CB3, `true` on the e-Series.
    pub fn truth(self, b: bool) -> &'static str {
        match (self, b) {
            (Controller::Cb3, true) => "True",
            (Controller::Cb3, false) => "False",
            (Controller::ESeries, true) => "true",
            (Controller::ESeries, false) => "false",
        }
    }

    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Controller::Cb3 => "cb3",
            Controller::ESeries => "e-series",
        }
    }

    /// The profile a command-line name picks.
    pub fn parse(name: &str) -> Option<Controller> {
        [Controller::Cb3, Controller::ESeries]
            .into_iter()
            .find(|c| c.name() == name)
    }
}
