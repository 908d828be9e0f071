//! # learner
//!
//! Owns Equivariant SAC and its variants, the replay buffer and its SO(2) augmentation,
//! checkpoints and the `learner` binary; it keeps the update-to-data ratio with
//! [`bus::rate::RateLimiter`].
//!
//! Must not know: environments (it sees only transitions from the bus).
//!
//! Parts: a checkpointable Adam ([`adam`]), the replay buffer with its SO(2) augmentation and
//! optional prioritized sampling ([`buffer`], [`augment`], [`priority`]), drawing mini-batches
//! one update ahead ([`draw`]), the SAC update ([`sac`]) and FERM's contrastive loss
//! ([`curl`]), the process loop over the bus ([`run`]),
//! checksummed run files ([`checkpoint`]), when to write them ([`durability`]) and noticing
//! a run that stopped moving ([`stall`]).

pub mod adam;
pub mod augment;
pub mod buffer;
pub mod checkpoint;
pub mod curl;
pub mod draw;
pub mod durability;
pub mod frames;
pub mod intake;
pub mod priority;
pub mod run;
pub mod sac;
pub mod segments;
pub mod stall;
pub mod state;

use equi::device::{Device, DeviceError, DeviceRequest};

/// How the learner process uses the machine.
#[derive(Clone, Debug, PartialEq)]
pub struct Compute {
    pub device: Device,
    /// Intra-op threads for libtorch on the CPU.
    pub threads: usize,
}

impl Compute {
    /// Resolves `request`; `threads = 0` means every core: under the update-to-data limit
    /// the simulated workers wait while SGD runs, so the learner is what needs the cores.
    /// Freed CPU tensor memory is kept for reuse ([`equi::device::keep_freed_cpu_memory`]).
    pub fn new(request: DeviceRequest, threads: usize) -> Result<Self, DeviceError> {
        if !equi::device::keep_freed_cpu_memory() {
            tracing::info!(
                "the C allocator kept its defaults (not glibc?): freed tensor memory goes back to the system, CPU updates are slower"
            );
        }
        let device = Device::resolve(request)?;
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = if threads == 0 { cores } else { threads };
        tch::set_num_threads(i32::try_from(threads).unwrap_or(i32::MAX));
        Ok(Compute { device, threads })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_threads_reach_libtorch() {
        let c = Compute::new(DeviceRequest::Cpu, 1).unwrap();
        assert_eq!(c.threads, 1);
        assert_eq!(tch::get_num_threads(), 1);
        assert_eq!(c.device.tch(), tch::Device::Cpu);
    }
}
