//! The UR controller as our worker speaks to it: RTDE (port 30004), the dashboard (29999),
//! the URScript control program uploaded over the secondary interface (30002), the arm built
//! on them, the controller's modes and stops, and the UR5/UR5e kinematics.

pub mod arm;
pub mod dashboard;
pub mod kinematics;
pub mod reply;
pub mod rtde;
pub mod script;
pub mod status;
