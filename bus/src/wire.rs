//! Declares the `schemas` wire structs shareable over iceoryx2.
//!
//! `schemas` stays free of iceoryx2, so the `ZeroCopySend` promise is made here, on a
//! `#[repr(transparent)]` wrapper (a foreign trait cannot be implemented on a foreign type).

use std::ops::{Deref, DerefMut};

use iceoryx2::prelude::ZeroCopySend;

/// A `schemas` message as it lies in shared memory: the same bytes as `T`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[repr(transparent)]
pub struct Wire<T>(pub T);

impl<T> Deref for Wire<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.0
    }
}

impl<T> DerefMut for Wire<T> {
    fn deref_mut(&mut self) -> &mut T {
        &mut self.0
    }
}

macro_rules! shareable {
    ($($t:ty => $name:literal),+ $(,)?) => {$(
        // SAFETY: every schemas wire type is #[repr(C)] (or transparent) over plain numbers
        // and fixed arrays, without pointers, references or implicit padding, and every bit
        // pattern is a valid value; so its bytes mean the same in every process of this build.
        // The type name carries the schema version's meaning through the service attributes.
        unsafe impl ZeroCopySend for Wire<$t> {
            unsafe fn type_name() -> &'static str {
                $name
            }
        }
    )+};
}

shareable! {
    schemas::TransitionHeader => "equiloop.TransitionHeader",
    schemas::WeightsHeader => "equiloop.WeightsHeader",
    schemas::EpisodeStats => "equiloop.EpisodeStats",
    schemas::LearnerStats => "equiloop.LearnerStats",
    schemas::WorkerStatus => "equiloop.WorkerStatus",
    schemas::Control => "equiloop.Control",
    schemas::Ack => "equiloop.Ack",
    schemas::camera::DepthFrameHeader => "equiloop.DepthFrameHeader",
}

/// A fixed-size message: it carries a stamp the bus fills in on send and checks on receipt.
pub trait Stamped: Copy + std::fmt::Debug + 'static {
    /// Short name, for errors and logs.
    const NAME: &'static str;
    fn stamp(&self) -> &schemas::Stamp;
    fn stamp_mut(&mut self) -> &mut schemas::Stamp;
}

macro_rules! stamped {
    ($($t:ident),+) => {$(
        impl Stamped for schemas::$t {
            const NAME: &'static str = stringify!($t);
            fn stamp(&self) -> &schemas::Stamp {
                &self.stamp
            }
            fn stamp_mut(&mut self) -> &mut schemas::Stamp {
                &mut self.stamp
            }
        }
    )+};
}

stamped!(
    TransitionHeader,
    WeightsHeader,
    EpisodeStats,
    LearnerStats,
    WorkerStatus,
    Control,
    Ack
);
