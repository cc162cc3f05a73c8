//! Receiving a robot's frames: on the calling thread ([`FrameSubscriber`])
//! or on a thread of its own that hands them to the async runtime
//! ([`FrameReceiver`]).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use bestshot_proto::sensor::{Depth, FrameError, Layout, Points};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use tokio::sync::Notify;

use super::decode::{points_to_frame, BeamDecoder, SensorFrame};
use super::{node, open_services, shm_err, EventService, FrameService, SensorConfig, ShmError};

impl<L: Layout> std::fmt::Debug for FrameSubscriber<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSubscriber").finish_non_exhaustive()
    }
}

/// A subscriber that waits on the calling thread (not `Send`): the
/// building block of [`FrameReceiver`], and for a driver-side tool that
/// wants no extra thread.
pub struct FrameSubscriber<L: Layout = Depth> {
    sub: Subscription<L>,
}

impl<L: Layout> FrameSubscriber<L> {
    /// Opens `service` as a subscriber.
    pub fn open(node_name: &str, service: &str, limits: &SensorConfig) -> Result<Self, ShmError> {
        Ok(FrameSubscriber { sub: subscribe::<L>(node_name, service, limits)? })
    }

    /// Waits up to `timeout` for the publisher's notification (zero: does
    /// not wait), then hands every frame there is to `f`, in place;
    /// returns how many.
    pub fn wait_and_take(&self, timeout: Duration, mut f: impl FnMut(&L::Header, &[L::Item])) -> usize {
        let _ = if timeout.is_zero() {
            self.sub.listener.try_wait(|_| {})
        } else {
            self.sub.listener.timed_wait(|_| {}, timeout)
        };
        let mut n = 0;
        while let Ok(Some(sample)) = self.sub.subscriber.receive() {
            f(sample.user_header(), sample.payload());
            n += 1;
        }
        n
    }
}

/// A raw file descriptor that tokio may watch (the iceoryx2 listener owns
/// it, and outlives the watch: both live in one [`FrameStream`]).
struct WatchedFd(std::os::fd::RawFd);

impl std::os::fd::AsRawFd for WatchedFd {
    fn as_raw_fd(&self) -> std::os::fd::RawFd {
        self.0
    }
}

/// Consumes a listener's notifications and takes every sample there is.
type Drain<T> = Box<dyn FnMut(&mut Vec<T>)>;

/// One robot's frames, received on the async runtime itself: the task that
/// awaits [`FrameStream::recv`] is woken by epoll on the iceoryx2
/// listener's file descriptor and takes the frames itself, so a frame costs
/// one wake-up, of the task that uses it (a [`FrameReceiver`] costs two: its
/// thread's, then the task's). Not `Send`: await it where it was opened (the
/// agent's loop runs in its runtime's `block_on`). Frames wait in the
/// iceoryx2 subscriber's buffer (`limits.buffer`) until taken; when the
/// agent is slower than the sensor the oldest are overwritten there, and
/// counted as superseded (see [`FrameStats::superseded`]).
pub struct FrameStream<T> {
    // Declared first: dropped (deregistered) before the listener it watches.
    fd: tokio::io::unix::AsyncFd<WatchedFd>,
    drain: Drain<T>,
    stats: Arc<FrameStats>,
    service: String,
}

impl<T> std::fmt::Debug for FrameStream<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameStream").field("service", &self.service).finish_non_exhaustive()
    }
}

impl<const D: usize> FrameStream<SensorFrame<D>> {
    /// Opens `service` (depth images) for the calling task, as beams of a
    /// `D`-dimensional world; must run inside a tokio runtime.
    pub fn open(node_name: &str, service: &str, limits: &SensorConfig) -> Result<Self, ShmError> {
        let mut decoder = BeamDecoder::<D>::default();
        Self::open_with::<Depth>(node_name, service, limits, move |h, d| decoder.decode(h, d))
    }

    /// [`Self::open`] for a point cloud service.
    pub fn open_points(node_name: &str, service: &str, limits: &SensorConfig) -> Result<Self, ShmError> {
        Self::open_with::<Points>(node_name, service, limits, points_to_frame::<D>)
    }
}

impl<T: 'static> FrameStream<T> {
    /// [`FrameStream::open`] with another conversion of each frame, run on
    /// the sample in shared memory (see [`FrameReceiver::spawn_with`]).
    pub fn open_with<L: Layout + 'static>(
        node_name: &str,
        service: &str,
        limits: &SensorConfig,
        mut convert: impl FnMut(&L::Header, &[L::Item]) -> Result<T, FrameError> + 'static,
    ) -> Result<Self, ShmError> {
        let sub = subscribe::<L>(node_name, service, limits)?;
        // SAFETY (both): the descriptor is the listener's, open as long as
        // the listener lives; the listener lives in `drain`, beside the
        // watch, and is dropped after it (field order), and its descriptor
        // never changes during its life (iceoryx2's `FileDescriptorBased`).
        #[allow(unsafe_code)]
        let raw = unsafe { sub.listener.file_descriptor().native_handle() };
        #[allow(unsafe_code)]
        let fd =
            unsafe { tokio::io::unix::AsyncFd::register_with_interest(WatchedFd(raw), tokio::io::Interest::READABLE) }
                .map_err(|e| shm_err(service, format!("cannot watch the listener's file descriptor: {e}")))?;
        let stats = Arc::new(FrameStats::default());
        let (counted, name, buffer) = (stats.clone(), service.to_string(), limits.buffer);
        let mut last = None;
        let drain = Box::new(move |out: &mut Vec<T>| {
            // The notifications first, then every sample there is (a
            // frame may have come before its notification).
            let _ = sub.listener.try_wait(|_| {});
            take_samples::<L, T>(&sub, &mut convert, &mut last, &counted, (&name, buffer), |frame| out.push(frame));
        });
        Ok(FrameStream { fd, drain, stats, service: service.to_string() })
    }

    /// Waits for frames and takes every one there is, oldest first.
    pub async fn recv(&mut self) -> Result<Vec<T>, ShmError> {
        let mut frames = Vec::new();
        loop {
            (self.drain)(&mut frames);
            if !frames.is_empty() {
                return Ok(frames);
            }
            let mut guard = self
                .fd
                .readable()
                .await
                .map_err(|e| shm_err(&self.service, format!("waiting on the listener failed: {e}")))?;
            // Cleared before the drain: a notification after it sets the
            // readiness again, so none is slept through.
            guard.clear_ready();
        }
    }

    /// What it counted so far.
    pub fn stats(&self) -> &FrameStats {
        &self.stats
    }

    /// The service's name.
    pub fn service(&self) -> &str {
        &self.service
    }
}

/// Takes every sample `sub` holds: checks its layout and sequence, converts
/// it, counts it, and hands the valid ones to `out`.
///
/// A gap before the first sample of a drain that finds the subscriber's
/// buffer full (`buffer` samples or more) is the oldest frames overwritten
/// in shared memory while nobody took them: superseded, as a
/// [`FrameQueue`] counts what its consumer was too slow for. Any other gap
/// (the driver skipped, or frames were lost on the way) is missed, and
/// logged.
fn take_samples<L: Layout, T>(
    sub: &Subscription<L>,
    convert: &mut impl FnMut(&L::Header, &[L::Item]) -> Result<T, FrameError>,
    last: &mut Option<u64>,
    stats: &FrameStats,
    (service, buffer): (&str, usize),
    mut out: impl FnMut(T),
) {
    let mut taken = 0usize;
    // The gap before this drain's first sample, and that sample.
    let mut first_gap = None;
    loop {
        let sample = match sub.subscriber.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => {
                tracing::warn!("{service}: receive failed: {e:?}");
                break;
            }
        };
        let started = Instant::now();
        let header = *sample.user_header();
        // The layout first, whatever the conversion checks.
        let decoded = L::check(&header).and_then(|()| convert(&header, sample.payload()));
        drop(sample);
        // Sequence numbers count on every frame of the publisher, the
        // rejected ones too: a rejected frame is not also a gap.
        let seq = L::sequence(&header);
        match *last {
            Some(l) if seq > l + 1 && taken == 0 => first_gap = Some((seq - l - 1, seq)),
            Some(l) if seq > l + 1 => missed(stats, service, seq - l - 1, seq),
            Some(l) if seq < l => tracing::info!(
                "{service}: the sequence started again (frame {seq} after {l}): a restarted driver or a \
                 new publisher; its frames are taken as they come"
            ),
            _ => {}
        }
        *last = Some(seq);
        taken += 1;
        match decoded {
            Ok(frame) => {
                stats.received.fetch_add(1, Ordering::Relaxed);
                stats.receive_ns.fetch_add(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
                out(frame);
            }
            Err(e) => {
                stats.rejected.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("{service}: rejected frame {seq}: {e}");
            }
        }
    }
    match first_gap {
        Some((gap, _)) if taken >= buffer => {
            stats.superseded.fetch_add(gap, Ordering::Relaxed);
        }
        Some((gap, seq)) => missed(stats, service, gap, seq),
        None => {}
    }
}

/// Counts and logs `gap` frames missing before frame `seq`.
fn missed(stats: &FrameStats, service: &str, gap: u64, seq: u64) {
    stats.missed.fetch_add(gap, Ordering::Relaxed);
    tracing::warn!("{service}: {gap} frame(s) missed before frame {seq}");
}

/// What a receiver counted.
#[derive(Debug, Default)]
pub struct FrameStats {
    /// Frames accepted.
    pub received: AtomicU64,
    /// Frames rejected (bad header or payload).
    pub rejected: AtomicU64,
    /// Frames that never reached the receiver (gaps in the sequence
    /// numbers that are not [`Self::superseded`]: the driver skipped, or
    /// frames were lost on the way).
    pub missed: AtomicU64,
    /// Frames dropped because `buffer` newer ones arrived before the
    /// consumer took them: from a [`FrameQueue`], or (a [`FrameStream`])
    /// overwritten in the subscriber's buffer in shared memory.
    pub superseded: AtomicU64,
    /// Time spent receiving: validating and turning depths into beams, ns.
    pub receive_ns: AtomicU64,
}

/// [`FrameStats`] at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameCounts {
    /// Frames accepted.
    pub received: u64,
    /// Frames rejected.
    pub rejected: u64,
    /// Frames missing from the sequence.
    pub missed: u64,
    /// Frames accepted but superseded before the consumer took them.
    pub superseded: u64,
    /// Time spent receiving.
    pub receiving: Duration,
}

impl FrameStats {
    /// The counts now.
    pub fn snapshot(&self) -> FrameCounts {
        FrameCounts {
            received: self.received.load(Ordering::Relaxed),
            rejected: self.rejected.load(Ordering::Relaxed),
            missed: self.missed.load(Ordering::Relaxed),
            superseded: self.superseded.load(Ordering::Relaxed),
            receiving: Duration::from_nanos(self.receive_ns.load(Ordering::Relaxed)),
        }
    }
}

struct QueueShared<T> {
    frames: Mutex<VecDeque<T>>,
    ready: Condvar,
    notify: Notify,
    capacity: usize,
    /// The receiving thread ended.
    closed: AtomicBool,
    /// The consumer dropped its end.
    dropped: AtomicBool,
}

/// The consumer's end of a [`FrameReceiver`]: the newest `buffer` frames,
/// taken all at once. When the consumer is slower than the sensor, the
/// oldest frames are dropped here (counted as
/// [`FrameStats::superseded`]), never the newest, and the receiving thread
/// never waits, so the shared-memory buffer does not overflow.
pub struct FrameQueue<T> {
    shared: Arc<QueueShared<T>>,
}

impl<T> std::fmt::Debug for FrameQueue<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameQueue").field("capacity", &self.shared.capacity).finish_non_exhaustive()
    }
}

impl<T> FrameQueue<T> {
    fn take(&self) -> Vec<T> {
        self.shared.frames.lock().unwrap_or_else(|e| e.into_inner()).drain(..).collect()
    }

    /// Waits for frames and takes every one there is, oldest first; `None`
    /// once the receiving thread has ended and nothing is left.
    pub async fn recv(&mut self) -> Option<Vec<T>> {
        loop {
            let got = self.take();
            if !got.is_empty() {
                return Some(got);
            }
            if self.shared.closed.load(Ordering::Acquire) {
                return None;
            }
            self.shared.notify.notified().await;
        }
    }

    /// [`Self::recv`], blocking the calling thread.
    pub fn blocking_recv(&mut self) -> Option<Vec<T>> {
        let mut frames = self.shared.frames.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if !frames.is_empty() {
                return Some(frames.drain(..).collect());
            }
            if self.shared.closed.load(Ordering::Acquire) {
                return None;
            }
            frames = self.shared.ready.wait(frames).unwrap_or_else(|e| e.into_inner());
        }
    }

    /// Every frame there is now, without waiting (possibly none).
    pub fn try_recv(&mut self) -> Vec<T> {
        self.take()
    }
}

impl<T> Drop for FrameQueue<T> {
    fn drop(&mut self) {
        self.shared.dropped.store(true, Ordering::Release);
    }
}

impl<T> QueueShared<T> {
    /// Adds a frame; the oldest goes when `capacity` are waiting.
    fn push(&self, item: T, stats: &FrameStats) {
        {
            let mut frames = self.frames.lock().unwrap_or_else(|e| e.into_inner());
            frames.push_back(item);
            while frames.len() > self.capacity {
                frames.pop_front();
                stats.superseded.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.ready.notify_all();
        self.notify.notify_one();
    }

    fn close(&self) {
        self.closed.store(true, Ordering::Release);
        let _guard = self.frames.lock().unwrap_or_else(|e| e.into_inner());
        self.ready.notify_all();
        self.notify.notify_one();
    }
}

/// Receives one robot's depth frames on a dedicated thread; dropping it
/// stops the thread.
#[derive(Debug)]
pub struct FrameReceiver {
    service: String,
    stats: Arc<FrameStats>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// How often the receiving thread wakes without a frame (to notice a stop).
const WAKE_INTERVAL: Duration = Duration::from_millis(100);

impl FrameReceiver {
    /// Opens `service` as a subscriber on a new thread and forwards every
    /// valid frame, in order and as beams of a `D`-dimensional world, into
    /// the returned queue (the newest `limits.buffer` frames). Returns once
    /// the subscription is up.
    pub fn spawn<const D: usize>(
        node_name: &str,
        service: &str,
        limits: &SensorConfig,
    ) -> Result<(Self, FrameQueue<SensorFrame<D>>), ShmError> {
        let mut decoder = BeamDecoder::<D>::default();
        Self::spawn_with::<Depth, _>(node_name, service, limits, move |h, d| decoder.decode(h, d))
    }

    /// [`Self::spawn`] for a point cloud service.
    pub fn spawn_points<const D: usize>(
        node_name: &str,
        service: &str,
        limits: &SensorConfig,
    ) -> Result<(Self, FrameQueue<SensorFrame<D>>), ShmError> {
        Self::spawn_with::<Points, _>(node_name, service, limits, points_to_frame::<D>)
    }

    /// [`Self::spawn`] with another conversion of each frame, run on the
    /// receiving thread on the sample in shared memory (e.g. a copy of the
    /// raw depths: `|h, d| Ok((*h, d.to_vec()))`); a conversion error
    /// rejects the frame. Sequence numbers are checked on the header alone.
    pub fn spawn_with<L: Layout, T: Send + 'static>(
        node_name: &str,
        service: &str,
        limits: &SensorConfig,
        convert: impl FnMut(&L::Header, &[L::Item]) -> Result<T, FrameError> + Send + 'static,
    ) -> Result<(Self, FrameQueue<T>), ShmError> {
        let queue = Arc::new(QueueShared {
            frames: Mutex::new(VecDeque::new()),
            ready: Condvar::new(),
            notify: Notify::new(),
            capacity: limits.buffer.max(1),
            closed: AtomicBool::new(false),
            dropped: AtomicBool::new(false),
        });
        let (tx, rx) = (queue.clone(), FrameQueue { shared: queue });
        let stats = Arc::new(FrameStats::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), ShmError>>();
        let thread = {
            let (node, name, limits) = (node_name.to_string(), service.to_string(), *limits);
            let (stats, stop) = (stats.clone(), stop.clone());
            std::thread::Builder::new()
                .name(format!("frames {service}"))
                .spawn(move || {
                    receive_loop::<L, T>(&node, &name, &limits, convert, &tx, &stats, &stop, ready_tx);
                    tx.close();
                })
                .map_err(|e| shm_err(service, format!("cannot start the receiving thread: {e}")))?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => return Err(shm_err(service, "the receiving thread ended before it subscribed")),
        }
        Ok((FrameReceiver { service: service.to_string(), stats, stop, thread: Some(thread) }, rx))
    }

    /// What it counted so far.
    pub fn stats(&self) -> &FrameStats {
        &self.stats
    }

    /// The service's name.
    pub fn service(&self) -> &str {
        &self.service
    }
}

impl Drop for FrameReceiver {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Subscription<L: Layout> {
    subscriber: Subscriber<ipc::Service, [L::Item], L::Header>,
    listener: Listener<ipc::Service>,
    _events: EventService,
    _frames: FrameService<L>,
    _node: Node<ipc::Service>,
}

fn subscribe<L: Layout>(node_name: &str, service: &str, limits: &SensorConfig) -> Result<Subscription<L>, ShmError> {
    let node = node(node_name)?;
    let (frames, events) = open_services::<L>(&node, service, limits)?;
    let subscriber = frames
        .subscriber_builder()
        .buffer_size(limits.buffer)
        .create()
        .map_err(|e| shm_err(service, format!("cannot create a subscriber: {e:?}")))?;
    let listener =
        events.listener_builder().create().map_err(|e| shm_err(service, format!("cannot create a listener: {e:?}")))?;
    Ok(Subscription { subscriber, listener, _events: events, _frames: frames, _node: node })
}

#[allow(clippy::too_many_arguments)]
fn receive_loop<L: Layout, T>(
    node_name: &str,
    service: &str,
    limits: &SensorConfig,
    mut convert: impl FnMut(&L::Header, &[L::Item]) -> Result<T, FrameError>,
    tx: &QueueShared<T>,
    stats: &FrameStats,
    stop: &AtomicBool,
    ready: std::sync::mpsc::Sender<Result<(), ShmError>>,
) {
    let setup = subscribe::<L>(node_name, service, limits).and_then(|s| {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| shm_err(service, format!("cannot create a WaitSet: {e:?}")))?;
        Ok((s, waitset))
    });
    let (sub, waitset) = match setup {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let guards =
        waitset.attach_notification(&sub.listener).and_then(|n| waitset.attach_interval(WAKE_INTERVAL).map(|i| (n, i)));
    let _guards = match guards {
        Ok(g) => g,
        Err(e) => {
            let _ = ready.send(Err(shm_err(service, format!("cannot attach to the WaitSet: {e:?}"))));
            return;
        }
    };
    let _ = ready.send(Ok(()));
    let mut last: Option<u64> = None;
    while !stop.load(Ordering::Relaxed) && !tx.dropped.load(Ordering::Acquire) {
        let waited = waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, WAKE_INTERVAL);
        if let Err(e) = waited {
            tracing::error!("{service}: the WaitSet failed ({e:?}); no more frames");
            return;
        }
        // Consume the notifications, then every sample there is (a frame
        // may have come before its notification, or with a dropped one).
        let _ = sub.listener.try_wait(|_| {});
        take_samples::<L, T>(&sub, &mut convert, &mut last, stats, (service, limits.buffer), |frame| {
            tx.push(frame, stats)
        });
    }
}
