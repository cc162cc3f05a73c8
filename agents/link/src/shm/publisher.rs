//! Publishing a robot's frames: a driver, a replay, the simulator.

use bestshot_proto::sensor::{Depth, Layout};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;

use super::{node, open_services, shm_err, EventService, FrameService, SensorConfig, ShmError};

/// Publishes one robot's frames (a driver, a replay, the simulator): depth
/// images by default, point clouds as `FramePublisher<Points>`. Not `Send`:
/// keep it on the thread that made it.
pub struct FramePublisher<L: Layout = Depth> {
    service: String,
    publisher: Publisher<ipc::Service, [L::Item], L::Header>,
    notifier: Notifier<ipc::Service>,
    _events: EventService,
    _frames: FrameService<L>,
    _node: Node<ipc::Service>,
    sent: u64,
}

impl<L: Layout> std::fmt::Debug for FramePublisher<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FramePublisher").field("service", &self.service).field("sent", &self.sent).finish()
    }
}

impl<L: Layout> FramePublisher<L> {
    /// Opens (or creates) `service` as a publisher; `node_name` names this
    /// process's node (unique per process and service).
    pub fn open(node_name: &str, service: &str, limits: &SensorConfig) -> Result<Self, ShmError> {
        let node = node(node_name)?;
        let (frames, events) = open_services::<L>(&node, service, limits)?;
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(limits.max_rays.min(4096))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| shm_err(service, format!("cannot create a publisher: {e:?}")))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| shm_err(service, format!("cannot create a notifier: {e:?}")))?;
        Ok(FramePublisher {
            service: service.to_string(),
            publisher,
            notifier,
            _events: events,
            _frames: frames,
            _node: node,
            sent: 0,
        })
    }

    /// Writes `depths` (or points) straight into a loaned shared-memory
    /// sample, sends it and wakes the subscribers.
    pub fn publish(&mut self, header: &L::Header, depths: &[L::Item]) -> Result<(), ShmError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(depths.len())
            .map_err(|e| shm_err(&self.service, format!("cannot loan a sample: {e:?}")))?;
        *sample.user_header_mut() = *header;
        let sample = sample.write_from_slice(depths);
        sample.send().map_err(|e| shm_err(&self.service, format!("cannot send: {e:?}")))?;
        self.notifier.notify().map_err(|e| shm_err(&self.service, format!("cannot notify: {e:?}")))?;
        self.sent += 1;
        Ok(())
    }

    /// Loans a frame of `len` depths in shared memory, to be filled in
    /// place (a driver renders straight into it: zero copies) and sent
    /// with [`Self::send`].
    pub fn loan(&mut self, len: usize) -> Result<LoanedFrame<L>, ShmError> {
        let sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| shm_err(&self.service, format!("cannot loan a sample: {e:?}")))?;
        Ok(LoanedFrame { sample: sample.write_from_fn(|_| L::Item::default()) })
    }

    /// Sends a loaned frame with `header` and wakes the subscribers.
    pub fn send(&mut self, mut frame: LoanedFrame<L>, header: &L::Header) -> Result<(), ShmError> {
        *frame.sample.user_header_mut() = *header;
        frame.sample.send().map_err(|e| shm_err(&self.service, format!("cannot send: {e:?}")))?;
        self.notifier.notify().map_err(|e| shm_err(&self.service, format!("cannot notify: {e:?}")))?;
        self.sent += 1;
        Ok(())
    }

    /// Frames sent.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// The service's name.
    pub fn service(&self) -> &str {
        &self.service
    }
}

/// A frame in shared memory, loaned from a [`FramePublisher`].
pub struct LoanedFrame<L: Layout = Depth> {
    sample: iceoryx2::sample_mut::SampleMut<ipc::Service, [L::Item], L::Header>,
}

impl<L: Layout> std::fmt::Debug for LoanedFrame<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoanedFrame").field("len", &self.sample.payload().len()).finish()
    }
}

impl<L: Layout> LoanedFrame<L> {
    /// The depths (or points), to fill in place (their default until written).
    pub fn depths_mut(&mut self) -> &mut [L::Item] {
        self.sample.payload_mut()
    }
}
