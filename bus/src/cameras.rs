//! Camera frames: the camera bridge → the robot worker, one service per stream, history 1.
//! The service overwrites, so a slow reader never holds the bridge up: the worker only ever
//! wants the newest frame.

use std::mem::MaybeUninit;
use std::rc::Rc;

use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use schemas::camera::DepthFrameHeader;

use crate::error::BusError;
use crate::node::{Bus, Shared};
use crate::service::{Settings, check_stamp, open_slice};
use crate::wire::Wire;

const SETTINGS: Settings = Settings {
    // A restarted bridge may overlap its previous life for a moment.
    max_publishers: 2,
    max_subscribers: 4,
    history: 1,
    buffer: 2,
    borrowed: 2,
    safe_overflow: true,
};
const ALIGNMENT: usize = 64;

type Factory = PortFactory<ipc::Service, [f32], Wire<DepthFrameHeader>>;

/// The bridge's sender for one stream.
pub struct CameraPublisher {
    shared: Rc<Shared>,
    port: IoxPublisher<ipc::Service, [f32], Wire<DepthFrameHeader>>,
    service: String,
    _factory: Factory,
}

impl Bus {
    /// A publisher of the depth frames of `stream`, for images of about `pixels` pixels (larger
    /// ones still fit: the shared memory grows in powers of two).
    pub fn camera_publisher(
        &self,
        stream: &str,
        pixels: usize,
    ) -> Result<CameraPublisher, BusError> {
        let service = self.shared.names.camera(stream);
        let factory =
            open_slice::<f32, Wire<DepthFrameHeader>>(&self.shared, &service, SETTINGS, ALIGNMENT)?;
        let port = factory
            .publisher_builder()
            .initial_max_slice_len(pixels.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(BusError::port(&service, "publisher"))?;
        Ok(CameraPublisher {
            shared: self.shared.clone(),
            port,
            service,
            _factory: factory,
        })
    }

    /// A subscriber of the depth frames of `stream`.
    pub fn camera_subscriber(&self, stream: &str) -> Result<CameraSubscriber, BusError> {
        let service = self.shared.names.camera(stream);
        let factory =
            open_slice::<f32, Wire<DepthFrameHeader>>(&self.shared, &service, SETTINGS, ALIGNMENT)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(SETTINGS.buffer)
            .create()
            .map_err(BusError::port(&service, "subscriber"))?;
        Ok(CameraSubscriber {
            shared: self.shared.clone(),
            port,
            service,
            rejected: 0,
            _factory: factory,
        })
    }
}

impl CameraPublisher {
    /// Publishes one frame; the stamp is filled in. Returns the subscribers reached.
    pub fn publish(
        &mut self,
        mut header: DepthFrameHeader,
        depth: &[f32],
    ) -> Result<usize, BusError> {
        header.stamp = schemas::Stamp::now(self.shared.run_id);
        header.stamp.schema_version = self.shared.schema_version;
        self.shared.maybe_cleanup();
        let mut sample = self
            .port
            .loan_slice_uninit(depth.len())
            .map_err(BusError::transfer(&self.service, "loan"))?;
        *sample.user_header_mut() = Wire(header);
        for (d, s) in sample.payload_mut().iter_mut().zip(depth) {
            MaybeUninit::write(d, *s);
        }
        // SAFETY: the loop initialised all depth.len() elements of the loaned slice.
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(BusError::transfer(&self.service, "send"))
    }
}

/// A received frame, still in shared memory.
pub struct CameraSample {
    sample: Sample<ipc::Service, [f32], Wire<DepthFrameHeader>>,
}

impl CameraSample {
    pub fn header(&self) -> &DepthFrameHeader {
        &self.sample.user_header().0
    }

    /// Depths, metres, row-major.
    pub fn depth(&self) -> &[f32] {
        self.sample.payload()
    }
}

/// The robot worker's receiver for one stream.
pub struct CameraSubscriber {
    shared: Rc<Shared>,
    port: IoxSubscriber<ipc::Service, [f32], Wire<DepthFrameHeader>>,
    service: String,
    rejected: u64,
    _factory: Factory,
}

impl CameraSubscriber {
    /// The newest frame that arrived since the last call, if any; never blocks. Frames of
    /// another run or schema are dropped and counted.
    pub fn newest(&mut self) -> Result<Option<CameraSample>, BusError> {
        let mut found = None;
        while let Some(sample) = self
            .port
            .receive()
            .map_err(BusError::transfer(&self.service, "receive"))?
        {
            let s = CameraSample { sample };
            match check_stamp(&s.header().stamp, &self.shared) {
                Ok(()) => found = Some(s),
                Err(why) => {
                    self.rejected += 1;
                    tracing::warn!(service = %self.service, %why, "bus: dropped a depth frame");
                }
            }
        }
        Ok(found)
    }

    /// Frames dropped for another run or schema.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}
