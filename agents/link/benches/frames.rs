//! Handing a 640 x 480 depth frame (f32, 1.2 MB) from one process to
//! another: iceoryx2 shared memory (`bestshot_link::shm`) against a Zenoh
//! put/subscribe of the same bytes on loopback. This bench runs itself
//! again as the echo process: it receives each frame and answers with a
//! small acknowledgement over the same transport, so one clock measures the
//! round trip (frame there, ack back). Making the frame is not timed: for
//! iceoryx2 it is written into a loaned shared-memory sample (as a driver
//! renders into it), for Zenoh into a buffer that `put` takes over; the
//! clock runs from `send`/`put` until the ack is in. Both receivers wait on
//! the thread that reads the frame (iceoryx2: the event listener; Zenoh:
//! its callback thread, then a channel). Also timed: the agent's own path,
//! `FrameReceiver` (WaitSet thread, then a tokio channel). Besides
//! criterion's estimate, 500 round trips per transport print the p50 and
//! p99 of the round trip and of the one-way latency (send to frame in the
//! receiver's hands; both processes read the same system clock, and the
//! echo returns what it measured in its ack), and a stream of 300 frames
//! the throughput.
//!
//! Two references measured in the same run say where the time goes: the
//! machine's own cost of waking a sleeping thread on another core and on
//! the same core (two threads, `park`/`unpark`, which is a futex), and the
//! event listener and Zenoh rows again with both processes on one core (a
//! child bench process pinned to CPU 0 before it starts any thread, so
//! Zenoh's runtime threads and both echo processes are pinned too).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bestshot_link::fleet::ZenohParams;
use bestshot_link::shm::{self, FramePublisher, FrameReceiver, FrameSubscriber, SensorConfig};
use bestshot_proto::keys::Name;
use bestshot_proto::sensor::{self, DepthFrameHeader, SensorKind};
use criterion::{criterion_group, Criterion};
use zenoh::Wait;

const W: u32 = 640;
const H: u32 = 480;
const ROLE: &str = "BESTSHOT_BENCH_ECHO";

/// The system clock, ns: one clock for every process on the host.
fn now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}

fn limits() -> SensorConfig {
    SensorConfig { buffer: 4, ..SensorConfig::default() }
}

fn header(sequence: u64, width: u32, height: u32) -> DepthFrameHeader {
    DepthFrameHeader {
        magic: sensor::MAGIC,
        layout_version: sensor::LAYOUT_VERSION,
        width,
        height,
        dimension: 3,
        flags: 0,
        sequence,
        timestamp_ns: 0,
        tick: sequence,
        position: [0.0; 3],
        forward: [0.0, 1.0, 0.0],
        heading: 0.0,
        fov: [1.2, 0.9],
        max_range: 20.0,
    }
}

fn names() -> (String, String) {
    let tag = std::env::var("BESTSHOT_BENCH_TAG").unwrap_or_else(|_| std::process::id().to_string());
    let fleet = Name::new("fleet", &format!("bench{tag}")).expect("a valid fleet name");
    let robot = |id| Name::new("robot", id).expect("a valid robot id");
    (
        sensor::service_name(&fleet, &robot("ping"), SensorKind::Depth),
        sensor::service_name(&fleet, &robot("pong"), SensorKind::Depth),
    )
}

/// How the iceoryx2 echo waits for a frame.
#[derive(Clone, Copy, PartialEq)]
enum Wake {
    /// The event listener, on the thread that reads the frame.
    Event,
    /// The agent's `FrameReceiver`: WaitSet thread, then a tokio channel.
    Receiver,
    /// Spinning on the subscriber (no wake-up at all; not what the agent
    /// does: it shows what the event wake-up costs).
    Spin,
    /// The agent's whole path before issue 16: `FrameReceiver`, the async
    /// `FrameQueue::recv` in a task of a multi-thread tokio runtime (as
    /// `bestshot agent` runs), then `spawn_blocking` to the thread that
    /// steps the agent: a second cross-thread hop.
    AgentHop,
    /// The same task, which steps the agent where it woke
    /// (`block_in_place`), the frames still from the `FrameReceiver`'s
    /// thread.
    AgentInPlace,
    /// The agent's path now: its loop on a thread of its own in a
    /// one-thread runtime, awaiting a `FrameStream` (epoll on the iceoryx2
    /// listener's file descriptor, polled by that thread) beside the
    /// fleet's events, and stepping where it woke.
    AgentStream,
}

/// The echo process (iceoryx2): a frame in on `ping`, its sequence back on
/// `pong`.
fn echo_iceoryx2(wait: Wake) {
    let (ping, pong) = names();
    let open_out = move || {
        FramePublisher::<sensor::Depth>::open(&format!("bench-echo-out-{}", std::process::id()), &pong, &limits())
            .unwrap()
    };
    let node = format!("bench-echo-in-{}", std::process::id());
    if wait == Wake::AgentStream {
        // Built as `bestshot agent` is: the process's multi-thread runtime
        // (Zenoh's), and the loop on a thread of its own, in a one-thread
        // runtime that polls epoll itself, selecting the stop, the fleet's
        // events and the frames.
        let main = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
        let (_events_tx, mut events) = tokio::sync::mpsc::channel::<u64>(64);
        let (_stop_tx, mut stop) = tokio::sync::oneshot::channel::<()>();
        let agent = std::thread::spawn(move || {
            let mut out = open_out();
            let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
            runtime.block_on(async move {
                let mut rx =
                    bestshot_link::shm::FrameStream::open_with::<sensor::Depth>(&node, &ping, &limits(), |h, d| {
                        std::hint::black_box(d[d.len() - 1]);
                        Ok((h.sequence, h.timestamp_ns))
                    })
                    .unwrap();
                println!("ready");
                loop {
                    let batch = tokio::select! {
                        biased;
                        _ = &mut stop => break,
                        _ = events.recv() => continue,
                        f = rx.recv() => match f { Ok(b) => b, Err(_) => break },
                    };
                    let acks: Vec<(u64, u64)> =
                        batch.into_iter().map(|(seq, sent)| (seq, now_ns().saturating_sub(sent))).collect();
                    for (seq, one_way) in acks {
                        let mut ack = header(seq, 2, 2);
                        ack.tick = one_way;
                        out.publish(&ack, &[0.0; 4]).unwrap();
                    }
                }
            });
        });
        main.block_on(async { tokio::task::spawn_blocking(move || agent.join()).await }).unwrap().unwrap();
        return;
    }
    let mut out = open_out();
    if matches!(wait, Wake::AgentHop | Wake::AgentInPlace) {
        let (_rx_handle, mut rx) = FrameReceiver::spawn_with::<sensor::Depth, _>(&node, &ping, &limits(), |h, d| {
            std::hint::black_box(d[d.len() - 1]);
            Ok((h.sequence, h.timestamp_ns))
        })
        .unwrap();
        let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
        println!("ready");
        runtime.block_on(async move {
            while let Some(batch) = rx.recv().await {
                // In the hands of the code that steps the agent.
                let arrived = move || -> Vec<(u64, u64)> {
                    batch.into_iter().map(|(seq, sent)| (seq, now_ns().saturating_sub(sent))).collect()
                };
                let acks = if wait == Wake::AgentHop {
                    tokio::task::spawn_blocking(arrived).await.unwrap()
                } else {
                    tokio::task::block_in_place(arrived)
                };
                for (seq, one_way) in acks {
                    let mut ack = header(seq, 2, 2);
                    ack.tick = one_way;
                    out.publish(&ack, &[0.0; 4]).unwrap();
                }
            }
        });
    } else if wait == Wake::Receiver {
        let (_rx_handle, mut rx) = FrameReceiver::spawn_with::<sensor::Depth, _>(&node, &ping, &limits(), |h, d| {
            std::hint::black_box(d[d.len() - 1]);
            Ok((h.sequence, h.timestamp_ns))
        })
        .unwrap();
        println!("ready");
        while let Some(batch) = rx.blocking_recv() {
            // In the agent's hands: through the thread and the queue.
            for (seq, sent) in batch {
                let mut ack = header(seq, 2, 2);
                ack.tick = now_ns().saturating_sub(sent);
                out.publish(&ack, &[0.0; 4]).unwrap();
            }
        }
    } else {
        let sub = FrameSubscriber::<sensor::Depth>::open(&node, &ping, &limits()).unwrap();
        println!("ready");
        let timeout = if wait == Wake::Spin { Duration::ZERO } else { Duration::from_secs(1) };
        loop {
            let mut seqs = Vec::new();
            sub.wait_and_take(timeout, |h, d| {
                std::hint::black_box(d[d.len() - 1]);
                seqs.push((h.sequence, now_ns().saturating_sub(h.timestamp_ns)));
            });
            for (seq, one_way) in seqs {
                let mut ack = header(seq, 2, 2);
                ack.tick = one_way;
                out.publish(&ack, &[0.0; 4]).unwrap();
            }
        }
    }
}

/// The echo process (Zenoh): a frame in on `bench/ping`, 8 bytes back on `bench/pong`.
fn echo_zenoh(listen: &str) {
    let params = ZenohParams { listen: vec![listen.to_string()], ..ZenohParams::default() };
    let session = zenoh::open(params.to_config().unwrap()).wait().unwrap();
    let publisher = session.declare_publisher("bench/pong").wait().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<(u64, u64)>();
    let _sub = session
        .declare_subscriber("bench/ping")
        .callback(move |s| {
            let bytes = s.payload().to_bytes();
            std::hint::black_box(bytes[bytes.len() - 1]);
            let word = |k: usize| u64::from_le_bytes(bytes[8 * k..8 * k + 8].try_into().unwrap());
            let _ = tx.send((word(0), now_ns().saturating_sub(word(1))));
        })
        .wait()
        .unwrap();
    println!("ready");
    while let Ok((seq, one_way)) = rx.recv() {
        let mut ack = seq.to_le_bytes().to_vec();
        ack.extend_from_slice(&one_way.to_le_bytes());
        publisher.put(ack).wait().unwrap();
    }
}

fn spawn_echo(role: &str) -> Child {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .env(ROLE, role)
        .env("BESTSHOT_BENCH_TAG", std::process::id().to_string())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "ready");
    child
}

trait Transport {
    /// Makes frame `seq` ready to send (not timed).
    fn prepare(&mut self, seq: u64);
    /// Sends the prepared frame.
    fn send(&mut self);
    /// The next ack: (sequence, one-way latency the echo measured, ns).
    fn wait_ack(&mut self) -> (u64, u64);
}

struct Iceoryx {
    out: FramePublisher,
    acks: FrameSubscriber,
    ready: Option<(shm::LoanedFrame, DepthFrameHeader)>,
    got: std::collections::VecDeque<(u64, u64)>,
}

impl Transport for Iceoryx {
    fn prepare(&mut self, seq: u64) {
        let mut frame = self.out.loan((W * H) as usize).unwrap();
        for (i, d) in frame.depths_mut().iter_mut().enumerate() {
            *d = i as f32 * 1e-3;
        }
        self.ready = Some((frame, header(seq, W, H)));
    }
    fn send(&mut self) {
        let (frame, mut h) = self.ready.take().expect("prepared");
        h.timestamp_ns = now_ns();
        self.out.send(frame, &h).unwrap();
    }
    fn wait_ack(&mut self) -> (u64, u64) {
        while self.got.is_empty() {
            let got = &mut self.got;
            self.acks.wait_and_take(Duration::from_secs(5), |h, _| got.push_back((h.sequence, h.tick)));
        }
        self.got.pop_front().unwrap()
    }
}

struct Zenoh {
    publisher: zenoh::pubsub::Publisher<'static>,
    acks: std::sync::mpsc::Receiver<(u64, u64)>,
    _session: zenoh::Session,
    bytes: Vec<u8>,
    ready: Option<Vec<u8>>,
}

impl Transport for Zenoh {
    fn prepare(&mut self, seq: u64) {
        let mut bytes = self.bytes.clone();
        bytes[..8].copy_from_slice(&seq.to_le_bytes());
        self.ready = Some(bytes);
    }
    fn send(&mut self) {
        let mut bytes = self.ready.take().expect("prepared");
        bytes[8..16].copy_from_slice(&now_ns().to_le_bytes());
        self.publisher.put(bytes).wait().unwrap();
    }
    fn wait_ack(&mut self) -> (u64, u64) {
        self.acks.recv().unwrap()
    }
}

fn iceoryx(wait: Wake) -> (Iceoryx, Child) {
    let (ping, pong) = names();
    let acks =
        FrameSubscriber::<sensor::Depth>::open(&format!("bench-main-in-{}", std::process::id()), &pong, &limits())
            .unwrap();
    let out =
        FramePublisher::<sensor::Depth>::open(&format!("bench-main-out-{}", std::process::id()), &ping, &limits())
            .unwrap();
    let child = spawn_echo(match wait {
        Wake::Event => "iceoryx2",
        Wake::Receiver => "iceoryx2-receiver",
        Wake::Spin => "iceoryx2-spin",
        Wake::AgentHop => "iceoryx2-agent-hop",
        Wake::AgentInPlace => "iceoryx2-agent-in-place",
        Wake::AgentStream => "iceoryx2-agent",
    });
    (Iceoryx { out, acks, ready: None, got: Default::default() }, child)
}

fn zenoh_pair() -> (Zenoh, Child) {
    let port = 24000 + (std::process::id() % 20000) as u16;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let child = spawn_echo(&format!("zenoh {endpoint}"));
    let params = ZenohParams { listen: Vec::new(), connect: vec![endpoint], ..ZenohParams::default() };
    let session = zenoh::open(params.to_config().unwrap()).wait().unwrap();
    let publisher = session
        .declare_publisher("bench/ping")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .unwrap();
    let (tx, acks) = std::sync::mpsc::channel();
    session
        .declare_subscriber("bench/pong")
        .callback(move |s| {
            let b = s.payload().to_bytes();
            let word = |k: usize| u64::from_le_bytes(b[8 * k..8 * k + 8].try_into().unwrap());
            let _ = tx.send((word(0), word(1)));
        })
        .background()
        .wait()
        .unwrap();
    let bytes: Vec<u8> = (0..W * H).flat_map(|i| (i as f32 * 1e-3).to_le_bytes()).collect();
    let mut z = Zenoh { publisher, acks, _session: session, bytes, ready: None };
    // The echo's subscription must be known here before the first put.
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        z.prepare(0);
        z.send();
        if let Ok((0, _)) = z.acks.recv_timeout(Duration::from_millis(200)) {
            break;
        }
        assert!(Instant::now() < until, "the Zenoh echo never answered");
    }
    while z.acks.try_recv().is_ok() {}
    (z, child)
}

thread_local! {
    static SEND: std::cell::RefCell<Vec<Duration>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// (round trip, one way).
fn round_trip(t: &mut dyn Transport, seq: u64) -> (Duration, Duration) {
    t.prepare(seq);
    let start = Instant::now();
    t.send();
    SEND.with(|s| s.borrow_mut().push(start.elapsed()));
    loop {
        let (s, one_way) = t.wait_ack();
        if s == seq {
            return (start.elapsed(), Duration::from_nanos(one_way));
        }
    }
}

fn p50_p99(mut v: Vec<Duration>) -> (Duration, Duration) {
    v.sort();
    (v[v.len() / 2], v[v.len() * 99 / 100])
}

/// `n` round trips: their times, and the frames' one-way times.
fn trips(t: &mut dyn Transport, seq: &mut u64, n: usize) -> (Vec<Duration>, Vec<Duration>) {
    (0..n)
        .map(|_| {
            *seq += 1;
            round_trip(t, *seq)
        })
        .unzip()
}

/// The agent's frame path against the bare event listener, paired: each
/// round runs one echo process of each, one after the other, so both see
/// the same machine (one run's rows, minutes apart, moved up to 1.5x).
/// Prints each round's one-way p50s and ratio, and the median ratio.
fn paired(label: &str, seq: &mut u64, rounds: usize) {
    let mut ratios = Vec::new();
    for round in 1..=rounds {
        let mut p50 = |wait| {
            let (mut ice, mut child) = iceoryx(wait);
            let (_, one_way) = trips(&mut ice, seq, 500);
            let _ = child.kill();
            let _ = child.wait();
            p50_p99(one_way).0.as_secs_f64() * 1e6
        };
        let (listener, agent) = (p50(Wake::Event), p50(Wake::AgentStream));
        ratios.push(agent / listener);
        eprintln!(
            "{label}paired round {round}: one way p50, event listener {listener:.1} us, the agent's path {agent:.1} us: {:.2}x",
            agent / listener
        );
    }
    ratios.sort_by(f64::total_cmp);
    eprintln!(
        "{label}paired: the agent's path / the event listener, median of {rounds} rounds: {:.2}x",
        ratios[rounds / 2]
    );
}

/// Prints the round trip and one-way percentiles and the throughput;
/// returns the one-way p50.
fn percentiles(name: &str, t: &mut dyn Transport, seq: &mut u64) -> Duration {
    let (trips, one_way) = trips(t, seq, 500);
    let (p50, p99) = p50_p99(trips);
    let (s50, _) = p50_p99(SEND.with(|s| std::mem::take(&mut *s.borrow_mut())));
    eprintln!("{name}: the send call itself p50 {:.1} us", s50.as_secs_f64() * 1e6);
    let (o50, o99) = p50_p99(one_way);
    // Throughput: 300 frames back to back, then the last one's ack.
    let start = Instant::now();
    let mut last = 0;
    for _ in 0..300 {
        *seq += 1;
        t.prepare(*seq);
        t.send();
        last = *seq;
    }
    while t.wait_ack().0 != last {}
    let per_s = 300.0 / start.elapsed().as_secs_f64();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    eprintln!(
        "{name}: 640x480 f32 frame one way p50 {:.1} us, p99 {:.1} us; round trip p50 {:.1} us, p99 {:.1} us; \
         stream {per_s:.0} frames/s ({:.2} GB/s)",
        us(o50),
        us(o99),
        us(p50),
        us(p99),
        per_s * f64::from(W * H * 4) / 1e9
    );
    o50
}

/// Pins the calling thread (and what it spawns from now on) to one CPU.
fn pin_to(cpu: usize) {
    // SAFETY: `cpu_set_t` is plain data; the set is initialised by CPU_ZERO
    // before use, and pid 0 is the calling thread.
    #[allow(unsafe_code)]
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        libc::CPU_SET(cpu, &mut set);
        assert_eq!(libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set), 0, "pin to CPU {cpu}");
    }
}

/// The machine's cost of waking a sleeping thread: one-way p50 from
/// `unpark` until the parked thread runs, with the two threads on `cpus`.
fn wake_p50(cpus: (usize, usize)) -> Duration {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Arc;
    let sent = Arc::new(AtomicU64::new(0));
    let (tx, rx) = std::sync::mpsc::sync_channel::<u64>(1);
    let waker = std::thread::current();
    let s = Arc::clone(&sent);
    let sleeper = std::thread::spawn(move || {
        pin_to(cpus.1);
        for _ in 0..1000 {
            // Wait for a new stamp (park can return spuriously).
            let stamp = loop {
                let t = s.swap(0, Ordering::AcqRel);
                if t != 0 {
                    break t;
                }
                std::thread::park();
            };
            let _ = tx.send(now_ns().saturating_sub(stamp));
            waker.unpark();
        }
    });
    pin_to(cpus.0);
    let mut one_way = Vec::new();
    for _ in 0..1000 {
        // Let the sleeper go to sleep (and its core idle) first.
        std::thread::sleep(Duration::from_micros(200));
        sent.store(now_ns(), Ordering::Release);
        sleeper.thread().unpark();
        let ns = loop {
            if let Ok(ns) = rx.try_recv() {
                break ns;
            }
            std::thread::park();
        };
        one_way.push(Duration::from_nanos(ns));
    }
    sleeper.join().unwrap();
    p50_p99(one_way).0
}

/// The child bench process: both transports again, with every process on
/// CPU 0 (pinned before any thread starts, so all inherit it).
fn one_core() {
    pin_to(0);
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let wake = wake_p50((0, 0));
    eprintln!("one core: waking a sleeping thread on the same core p50 {:.1} us", us(wake));
    let mut seq = 1_000u64;
    paired("one core: ", &mut seq, 5);
    let (mut ice, mut ice_child) = iceoryx(Wake::Event);
    let ice_p50 = percentiles("one core: iceoryx2, event listener", &mut ice, &mut seq);
    let (mut zen, mut zen_child) = zenoh_pair();
    let zen_p50 = percentiles("one core: zenoh", &mut zen, &mut seq);
    eprintln!("one core: one-way p50: zenoh / iceoryx2 = {:.1}", zen_p50.as_secs_f64() / ice_p50.as_secs_f64());
    for child in [&mut ice_child, &mut zen_child] {
        let _ = child.kill();
        let _ = child.wait();
    }
}

fn bench(c: &mut Criterion) {
    // The references first, each in a process of its own.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let roles: &[&str] = if cores > 1 { &["one-core", "wake-across"] } else { &["one-core"] };
    for role in roles {
        let status = Command::new(std::env::current_exe().unwrap()).env(ROLE, role).status().unwrap();
        assert!(status.success(), "the {role} bench process failed: {status}");
    }
    let mut seq = 1_000u64;
    for (name, wait) in [
        ("iceoryx2, agent's FrameReceiver", Wake::Receiver),
        ("iceoryx2, agent's path: tokio task, then spawn_blocking (first)", Wake::AgentHop),
        ("iceoryx2, agent's path: tokio task, block_in_place (before)", Wake::AgentInPlace),
        ("iceoryx2, agent's path: its loop's thread, one-thread runtime, FrameStream (now)", Wake::AgentStream),
        ("iceoryx2, spinning receiver", Wake::Spin),
    ] {
        let (mut ice, mut child) = iceoryx(wait);
        percentiles(name, &mut ice, &mut seq);
        let _ = child.kill();
        let _ = child.wait();
    }
    paired("", &mut seq, 5);
    let (mut ice, mut ice_child) = iceoryx(Wake::Event);
    let ice_p50 = percentiles("iceoryx2, event listener", &mut ice, &mut seq);
    let (mut zen, mut zen_child) = zenoh_pair();
    let zen_p50 = percentiles("zenoh", &mut zen, &mut seq);
    eprintln!("one-way p50: zenoh / iceoryx2 = {:.1}", zen_p50.as_secs_f64() / ice_p50.as_secs_f64());
    let mut g = c.benchmark_group("frame_640x480_round_trip");
    g.sample_size(30).measurement_time(Duration::from_secs(5));
    g.bench_function("iceoryx2", |b| {
        b.iter_custom(|n| {
            (0..n)
                .map(|_| {
                    seq += 1;
                    round_trip(&mut ice, seq).0
                })
                .sum()
        })
    });
    g.bench_function("zenoh", |b| {
        b.iter_custom(|n| {
            (0..n)
                .map(|_| {
                    seq += 1;
                    round_trip(&mut zen, seq).0
                })
                .sum()
        })
    });
    g.finish();
    for child in [&mut ice_child, &mut zen_child] {
        let _ = child.kill();
        let _ = child.wait();
    }
}

criterion_group!(benches, bench);

fn main() {
    match std::env::var(ROLE).ok().as_deref() {
        Some("iceoryx2") => echo_iceoryx2(Wake::Event),
        Some("iceoryx2-receiver") => echo_iceoryx2(Wake::Receiver),
        Some("iceoryx2-spin") => echo_iceoryx2(Wake::Spin),
        Some("iceoryx2-agent-hop") => echo_iceoryx2(Wake::AgentHop),
        Some("iceoryx2-agent-in-place") => echo_iceoryx2(Wake::AgentInPlace),
        Some("iceoryx2-agent") => echo_iceoryx2(Wake::AgentStream),
        Some("one-core") => one_core(),
        Some("wake-across") => {
            let p50 = wake_p50((0, 1));
            eprintln!("across cores: waking a sleeping thread on another core p50 {:.1} us", p50.as_secs_f64() * 1e6);
        }
        Some(z) if z.starts_with("zenoh ") => echo_zenoh(&z["zenoh ".len()..]),
        _ => {
            benches();
            Criterion::default().configure_from_args().final_summary();
        }
    }
}
