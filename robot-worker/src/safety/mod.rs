//! What keeps the arm and the lab safe: the workspace box and wrist-3 limit every target
//! passes through, the recovery from protective stops (and only those), the start-up checklist
//! and the self-test against an in-process fake.

pub mod check;
pub mod limits;
pub mod recovery;
pub mod selftest;
