//! `bestshot dashboard`: a live web page of one fleet, served from Zenoh.
//!
//! A small HTTP server (axum, on the tokio runtime the fleet's link runs
//! on) with a Zenoh session of its own, read-only. Two sources feed it:
//!
//! - **queries**, every [`PERIOD`]: the coordinator's `status/fleet` and
//!   `status/coverage` (so the page shows exactly what `bestshot status`
//!   shows), and `status/target` once (the target, regions, world box and
//!   camera the rest is drawn on);
//! - **subscriptions**, through a [`FleetLink`] observer: every agent's
//!   states (tracks, headings, the age of its last message), map deltas
//!   (the fused occupancy map, rendered to PNG when it changes), coverage
//!   samples and photo records (the gallery; what each photo achieved).
//!   Like every recorder, it drops stale states and asks for snapshots on
//!   gaps, so a dashboard opened late shows the whole mission.
//!
//! Every period it encodes one frame (JSON) and hands it to every client
//! over Server-Sent Events: the work per frame does not grow with the
//! number of clients, and a client that disconnects frees its stream (see
//! `/api/health`). Photos come from the agents' queryables
//! (`agent/<id>/photo/<n>/image`), cached.
//!
//! | path | what |
//! |---|---|
//! | `/` | the page (assets built in: no CDN) |
//! | `/api/events` | SSE: one frame per period |
//! | `/api/frame` | the newest frame, JSON |
//! | `/api/target` | the `status/target` reply |
//! | `/api/status/<topic>` | the coordinator's `status/<topic>` reply, verbatim |
//! | `/api/map.png` | the fused occupancy map, top-down (`?v=N`: a cache-buster) |
//! | `/api/photo/<agent>/<n>` | photo `n`'s image, from the agent (`?size=thumb`: 264 px wide) |
//! | `/api/health` | clients connected, frames sent |

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use axum::body::Body;
use axum::extract::{Path, RawQuery, State};
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use bestshot_link::fleet::{FleetEvent, FleetEvents, FleetLink, Role, ZenohParams};
use bestshot_link::fusion::PeerMaps;
use bestshot_proto::dashboard::{from_json, CoverageReply, FleetStatus, TargetReply};
use bestshot_proto::keys::{self, Name, StatusTopic};
use bestshot_proto::{Message, PhotoRecord};
use serde::Serialize;
use tokio::sync::watch;
use tracing::{info, warn};

use crate::viz::Canvas;

/// How often the page's data is refreshed and sent.
pub const PERIOD: Duration = Duration::from_millis(500);
/// How long a Zenoh query of the dashboard waits.
const QUERY_TIMEOUT: Duration = Duration::from_secs(3);
/// Points kept of each robot's track (older ones thinned out).
const MAX_TRACK: usize = 400;
/// Points kept of the coverage history (thinned out likewise).
const MAX_HISTORY: usize = 600;
/// Photo images kept in memory.
const MAX_CACHED_PHOTOS: usize = 256;
/// The map image's longest side, pixels.
const MAP_PIXELS: usize = 900;

const PAGE: &str = include_str!("page.html");

/// What `bestshot dashboard` serves.
#[derive(Debug, Clone)]
pub struct DashboardOptions {
    /// The fleet.
    pub fleet: Name,
    /// How to join it (a client of its router; a viewer's TLS identity on
    /// a secured fleet).
    pub zenoh: ZenohParams,
    /// Where to listen for browsers.
    pub listen: SocketAddr,
}

/// A running dashboard: stops when dropped.
#[derive(Debug)]
pub struct Dashboard {
    /// The address it listens on.
    pub addr: SocketAddr,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    hub: Arc<Hub>,
}

impl Dashboard {
    /// The page's address.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }

    /// Clients on the event stream now.
    pub fn clients(&self) -> usize {
        self.hub.clients.load(Ordering::Relaxed)
    }
}

impl Drop for Dashboard {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Shared by the HTTP handlers and the feeding tasks.
#[derive(Debug)]
struct Hub {
    fleet: Name,
    session: zenoh::Session,
    frame: watch::Sender<Arc<str>>,
    view: Mutex<View>,
    target: Mutex<Option<(TargetReply, Arc<Vec<u8>>)>>,
    map_png: Mutex<MapImage>,
    photos: Mutex<PhotoCache>,
    clients: AtomicUsize,
    frames: AtomicU64,
}

/// Photos' images by (agent, photo number, thumbnail or not).
type PhotoCache = BTreeMap<(Name, u32, bool), Arc<Vec<u8>>>;

#[derive(Debug, Default)]
struct MapImage {
    /// The map version drawn.
    version: u64,
    png: Arc<Vec<u8>>,
    /// The image's extent in the world: `[x0, y0, x1, y1]`.
    extent: [f64; 4],
}

/// What the subscriptions told.
#[derive(Debug, Default)]
struct View {
    maps: PeerMaps,
    map_version: u64,
    robots: BTreeMap<Name, Seen>,
    photos: BTreeMap<(Name, u32), PhotoView>,
    /// Target points some photo's samples covered.
    covered: std::collections::BTreeSet<u32>,
    history: Vec<[f64; 2]>,
}

#[derive(Debug)]
struct Seen {
    track: Vec<[f64; 2]>,
    heading: f64,
    time_s: f64,
    last: Instant,
}

/// One photo on the page.
#[derive(Debug, Clone, Serialize)]
struct PhotoView {
    #[serde(flatten)]
    record: PhotoRecord,
    /// Target points its samples covered.
    covered_points: usize,
    /// Of those, points no photo heard of before had covered.
    new_points: usize,
}

/// One frame of the page's data.
#[derive(Debug, Serialize)]
struct Frame<'a> {
    /// When it was made, ms since the Unix epoch (this host's clock).
    t_ms: u64,
    fleet: &'a str,
    /// The coordinator's `status/fleet`, or why there is none.
    status: Option<FleetStatus>,
    error: Option<String>,
    /// `1` per target point the fleet believes covered (`status/coverage`).
    coverage_bits: String,
    /// Whether `/api/target` has the coordinator's answer.
    target_ready: bool,
    map_version: u64,
    map_extent: [f64; 4],
    robots: Vec<RobotView<'a>>,
    photos: Vec<&'a PhotoView>,
    /// `[mission time s, coverage]`.
    history: &'a [[f64; 2]],
    clients: usize,
}

#[derive(Debug, Serialize)]
struct RobotView<'a> {
    id: &'a str,
    track: &'a [[f64; 2]],
    heading: f64,
    time_s: f64,
    /// How long ago this dashboard heard from it, ms.
    age_ms: u64,
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// Keeps at most `max` points, thinning out the older half.
fn thin(points: &mut Vec<[f64; 2]>, max: usize) {
    if points.len() > max {
        let half = points.len() / 2;
        let mut k = 0;
        points.retain(|_| {
            k += 1;
            k > half || k % 2 == 0
        });
    }
}

impl View {
    fn absorb(&mut self, event: &FleetEvent) {
        match event {
            FleetEvent::Message(Message::State(s)) => {
                let p = [s.position.first().copied().unwrap_or(0.0), s.position.get(1).copied().unwrap_or(0.0)];
                let seen = self.robots.entry(s.agent.clone()).or_insert_with(|| Seen {
                    track: Vec::new(),
                    heading: 0.0,
                    time_s: 0.0,
                    last: Instant::now(),
                });
                let moved = seen.track.last().is_none_or(|q| (q[0] - p[0]).hypot(q[1] - p[1]) > 0.05);
                if moved {
                    seen.track.push([(p[0] * 100.0).round() / 100.0, (p[1] * 100.0).round() / 100.0]);
                    thin(&mut seen.track, MAX_TRACK);
                }
                seen.heading = s.heading;
                seen.time_s = s.time_s;
                seen.last = Instant::now();
            }
            FleetEvent::Message(Message::Map(d)) => self.map(d),
            FleetEvent::Message(Message::Coverage(c)) => self.coverage(c),
            FleetEvent::Message(Message::Photo(p)) => self.photo(p),
            FleetEvent::Message(Message::Snapshot(s)) => {
                self.map(&s.map);
                for c in &s.coverage {
                    self.coverage(c);
                }
                for p in &s.photos {
                    self.photo(p);
                }
            }
            _ => {}
        }
    }

    fn map(&mut self, d: &bestshot_proto::MapDelta) {
        if !self.maps.apply(d).is_empty() {
            self.map_version += 1;
        }
    }

    fn photo(&mut self, p: &PhotoRecord) {
        let v = self.photos.entry((p.source.clone(), p.photo)).or_insert_with(|| PhotoView {
            record: p.clone(),
            covered_points: 0,
            new_points: 0,
        });
        v.record = p.clone();
    }

    fn coverage(&mut self, c: &bestshot_proto::CoverageSamples) {
        let sites: std::collections::BTreeSet<u32> =
            c.samples.iter().filter(|s| s.value > 0.5).filter_map(|s| s.site).collect();
        let key = (c.source.clone(), c.photo);
        if self.photos.get(&key).is_some_and(|v| v.covered_points > 0) {
            return; // heard already (a snapshot repeats it)
        }
        let new = sites.iter().filter(|s| !self.covered.contains(s)).count();
        self.covered.extend(sites.iter().copied());
        // The samples may come before the record: keep the counts until it does.
        let v = self.photos.entry(key).or_insert_with(|| PhotoView {
            record: PhotoRecord {
                source: c.source.clone(),
                photo: c.photo,
                time_s: 0.0,
                position: Vec::new(),
                look_at: Vec::new(),
                gamma_d: 0.0,
                gamma_s: 0.0,
                predicted_gain: 0.0,
                region: None,
                image: String::new(),
            },
            covered_points: 0,
            new_points: 0,
        });
        v.covered_points = sites.len();
        v.new_points = new;
    }
}

/// Renders the fused map top-down over the mission's world box: white
/// free, dark occupied (in 3D, a column with any occupied cell above the
/// ground layer), grey unknown.
fn render_map(maps: &PeerMaps, target: &TargetReply) -> anyhow::Result<(Vec<u8>, [f64; 4])> {
    let (canvas, extent) = map_canvas(maps, target)?;
    Ok((canvas.png_bytes()?, extent))
}

fn map_canvas(maps: &PeerMaps, target: &TargetReply) -> anyhow::Result<(Canvas, [f64; 4])> {
    let r = target.map_resolution;
    anyhow::ensure!(r > 0.0 && target.world_min.len() >= 2 && target.world_max.len() >= 2, "no world box");
    let (i0, j0) = ((target.world_min[0] / r).floor() as i64, (target.world_min[1] / r).floor() as i64);
    let (i1, j1) = ((target.world_max[0] / r).ceil() as i64, (target.world_max[1] / r).ceil() as i64);
    let (w, h) = ((i1 - i0).max(1) as usize, (j1 - j0).max(1) as usize);
    let scale = (MAP_PIXELS / w.max(h)).max(1);
    anyhow::ensure!(w * h <= 4 << 20, "a map of {w} x {h} cells is too large to draw");
    // In 3D, the lowest layer is the ground the sensors see: a column is
    // occupied by what stands above it.
    let ground = match (target.dimension, target.world_min.get(2)) {
        (3, Some(z)) => Some((z / r).floor() as i32),
        _ => None,
    };
    // 0 unknown, 1 free, 2 occupied.
    let mut state = vec![0u8; w * h];
    for key in maps.cells() {
        if ground.is_some_and(|g| key[2] <= g) {
            continue;
        }
        let (i, j) = (key[0] as i64 - i0, key[1] as i64 - j0);
        if i < 0 || j < 0 || i >= w as i64 || j >= h as i64 {
            continue;
        }
        let s = if maps.sum(&key) > 0.0 { 2 } else { 1 };
        let idx = (h - 1 - j as usize) * w + i as usize;
        state[idx] = state[idx].max(s);
    }
    let mut c = Canvas::new(w * scale, h * scale, [206, 210, 216]);
    for (idx, s) in state.iter().enumerate() {
        let colour = match s {
            1 => [250, 250, 250],
            2 => [52, 56, 64],
            _ => continue,
        };
        let (x, y) = ((idx % w * scale) as i64, (idx / w * scale) as i64);
        c.fill_rect(x, y, x + scale as i64, y + scale as i64, colour);
    }
    let extent = [i0 as f64 * r, j0 as f64 * r, i1 as f64 * r, j1 as f64 * r];
    Ok((c, extent))
}

/// Starts a dashboard; it serves until dropped.
pub async fn start(options: DashboardOptions) -> anyhow::Result<Dashboard> {
    let listener = tokio::net::TcpListener::bind(options.listen)
        .await
        .with_context(|| format!("the dashboard cannot listen on {}", options.listen))?;
    let addr = listener.local_addr()?;
    let id = Name::new("id", &format!("dashboard-{}-{}", std::process::id(), addr.port()))?;
    let (link, events) = FleetLink::open(&options.zenoh, options.fleet.clone(), id, Role::Observer).await?;
    let hub = Arc::new(Hub {
        fleet: options.fleet.clone(),
        session: link.session().clone(),
        frame: watch::channel(Arc::from("{}")).0,
        view: Mutex::default(),
        target: Mutex::default(),
        map_png: Mutex::default(),
        photos: Mutex::default(),
        clients: AtomicUsize::new(0),
        frames: AtomicU64::new(0),
    });
    let mut tasks = Vec::new();
    tasks.push(tokio::spawn(absorb(hub.clone(), link, events)));
    tasks.push(tokio::spawn(refresh(hub.clone())));
    let app = router(hub.clone());
    tasks.push(tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            warn!("the dashboard's server stopped: {e}");
        }
    }));
    info!("dashboard of fleet {} on http://{addr}/", options.fleet);
    Ok(Dashboard { addr, tasks, hub })
}

/// Feeds the view from the fleet's messages; keeps the link open.
async fn absorb(hub: Arc<Hub>, link: FleetLink, mut events: FleetEvents) {
    while let Some(e) = events.recv().await {
        hub.view.lock().expect("view lock").absorb(&e);
    }
    drop(link);
}

/// Asks `key` and returns the first good reply's bytes.
async fn ask(session: &zenoh::Session, key: &str) -> Result<Vec<u8>, Reply> {
    let replies = session
        .get(key)
        .timeout(QUERY_TIMEOUT)
        .await
        .map_err(|e| Reply::error(StatusCode::BAD_GATEWAY, format!("{key}: {e}")))?;
    let mut refused = None;
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => return Ok(sample.payload().to_bytes().into_owned()),
            Err(e) => {
                refused = Some(e.payload().try_to_string().map_or_else(|_| "an error".into(), |s| s.into_owned()))
            }
        }
    }
    Err(match refused {
        Some(why) => Reply::error(StatusCode::NOT_FOUND, format!("{key}: {why}")),
        None => Reply::error(StatusCode::GATEWAY_TIMEOUT, format!("nobody answered {key} within {QUERY_TIMEOUT:?}")),
    })
}

/// Every period: the coordinator's status, the map image if the map
/// changed, and one frame for every client.
async fn refresh(hub: Arc<Hub>) {
    let mut clock = tokio::time::interval(PERIOD);
    clock.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        clock.tick().await;
        if hub.target.lock().expect("target lock").is_none() {
            match ask(&hub.session, &keys::status(&hub.fleet, StatusTopic::Target)).await {
                Ok(bytes) => match from_json::<TargetReply>(&bytes) {
                    Ok(t) => *hub.target.lock().expect("target lock") = Some((t, Arc::new(bytes))),
                    Err(e) => warn!("status/target: {e}"),
                },
                Err(e) => tracing::debug!("status/target: {}", e.message),
            }
        }
        // Both at once: a coordinator that does not answer costs one
        // timeout per frame, not two.
        let (fleet_key, coverage_key) =
            (keys::status(&hub.fleet, StatusTopic::Fleet), keys::status(&hub.fleet, StatusTopic::Coverage));
        let (fleet_reply, coverage_reply) =
            tokio::join!(ask(&hub.session, &fleet_key), ask(&hub.session, &coverage_key));
        let (status, error) = match fleet_reply {
            Ok(bytes) => match from_json::<FleetStatus>(&bytes) {
                Ok(s) => (Some(s), None),
                Err(e) => (None, Some(format!("status/fleet: {e}"))),
            },
            Err(e) => (None, Some(e.message)),
        };
        let coverage_bits = match coverage_reply {
            Ok(bytes) => match from_json::<CoverageReply>(&bytes) {
                Ok(c) => c.coverage.iter().map(|&v| if v > 0.5 { '1' } else { '0' }).collect(),
                Err(e) => {
                    warn!("status/coverage: {e}");
                    String::new()
                }
            },
            Err(_) => String::new(),
        };
        // The map image, drawn once per change, outside the view's lock.
        let redraw = {
            let view = hub.view.lock().expect("view lock");
            let drawn = hub.map_png.lock().expect("map lock").version;
            let target = hub.target.lock().expect("target lock");
            match target.as_ref() {
                Some((t, _)) if view.map_version != drawn => Some((view.maps.clone(), view.map_version, t.clone())),
                _ => None,
            }
        };
        if let Some((maps, version, target)) = redraw {
            match tokio::task::spawn_blocking(move || render_map(&maps, &target)).await {
                Ok(Ok((png, extent))) => {
                    *hub.map_png.lock().expect("map lock") = MapImage { version, png: Arc::new(png), extent }
                }
                Ok(Err(e)) => warn!("cannot draw the map: {e}"),
                Err(e) => warn!("cannot draw the map: {e}"),
            }
        }
        let (map_version, map_extent) = {
            let m = hub.map_png.lock().expect("map lock");
            (m.version, m.extent)
        };
        let json = {
            let mut view = hub.view.lock().expect("view lock");
            if let Some(s) = &status {
                let t = view.robots.values().map(|r| r.time_s).fold(0.0, f64::max);
                let point = [(t * 10.0).round() / 10.0, s.coverage];
                if view.history.last().is_none_or(|last| last[1] != point[1]) {
                    view.history.push(point);
                    thin(&mut view.history, MAX_HISTORY);
                }
            }
            let now = Instant::now();
            let frame = Frame {
                t_ms: unix_ms(),
                fleet: hub.fleet.as_str(),
                status,
                error,
                coverage_bits,
                target_ready: hub.target.lock().expect("target lock").is_some(),
                map_version,
                map_extent,
                robots: view
                    .robots
                    .iter()
                    .map(|(id, r)| RobotView {
                        id: id.as_str(),
                        track: &r.track,
                        heading: r.heading,
                        time_s: r.time_s,
                        age_ms: now.duration_since(r.last).as_millis() as u64,
                    })
                    .collect(),
                photos: view.photos.values().filter(|p| !p.record.position.is_empty()).collect(),
                history: &view.history,
                clients: hub.clients.load(Ordering::Relaxed),
            };
            serde_json::to_string(&frame).expect("a frame serializes: plain data")
        };
        hub.frame.send_replace(Arc::from(json));
        hub.frames.fetch_add(1, Ordering::Relaxed);
    }
}

/// An HTTP reply with a status and a message (JSON errors for scripts).
#[derive(Debug)]
struct Reply {
    status: StatusCode,
    message: String,
}

impl Reply {
    fn error(status: StatusCode, message: impl Into<String>) -> Self {
        Reply { status, message: message.into() }
    }
}

impl IntoResponse for Reply {
    fn into_response(self) -> Response {
        let body = serde_json::json!({ "error": self.message, "status": self.status.as_u16() }).to_string();
        (self.status, [(header::CONTENT_TYPE, "application/json")], body).into_response()
    }
}

/// The query string's `key=value` pairs, each key one of `allowed`.
fn query_pairs(path: &str, raw: Option<&str>, allowed: &[&str]) -> Result<BTreeMap<String, String>, Reply> {
    let mut out = BTreeMap::new();
    for pair in raw.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
        if !allowed.contains(&k) {
            let takes = if allowed.is_empty() { "no parameters".to_string() } else { allowed.join(", ") };
            return Err(Reply::error(
                StatusCode::BAD_REQUEST,
                format!("query string: {path} has no parameter {k:?} (it takes {takes})"),
            ));
        }
        if out.insert(k.to_string(), v.to_string()).is_some() {
            return Err(Reply::error(StatusCode::BAD_REQUEST, format!("query string: {k:?} is given twice")));
        }
    }
    Ok(out)
}

fn no_query(path: &str, raw: &Option<String>) -> Result<(), Reply> {
    query_pairs(path, raw.as_deref(), &[]).map(|_| ())
}

fn router(hub: Arc<Hub>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/events", get(events))
        .route("/api/frame", get(frame))
        .route("/api/target", get(target))
        .route("/api/health", get(health))
        .route("/api/map.png", get(map_png))
        .route("/api/status/{topic}", get(status))
        .route("/api/photo/{agent}/{n}", get(photo))
        .fallback(|uri: axum::http::Uri| async move {
            Reply::error(
                StatusCode::NOT_FOUND,
                format!(
                    "no such page: {} (the dashboard serves /, /api/events, /api/frame, /api/target, /api/health, \
                     /api/map.png, /api/status/<topic>, /api/photo/<agent>/<n>)",
                    uri.path()
                ),
            )
        })
        .with_state(hub)
}

async fn page(RawQuery(q): RawQuery) -> Result<Response, Reply> {
    no_query("/", &q)?;
    Ok(([(header::CONTENT_TYPE, "text/html; charset=utf-8"), (header::CACHE_CONTROL, "no-cache")], PAGE)
        .into_response())
}

/// One client on the event stream: counted while its stream lives.
#[derive(Debug)]
struct Client(Arc<Hub>);

impl Drop for Client {
    fn drop(&mut self) {
        self.0.clients.fetch_sub(1, Ordering::Relaxed);
        tracing::debug!("a dashboard client left ({} on the stream)", self.0.clients.load(Ordering::Relaxed));
    }
}

async fn events(State(hub): State<Arc<Hub>>, RawQuery(q): RawQuery) -> Result<Response, Reply> {
    no_query("/api/events", &q)?;
    hub.clients.fetch_add(1, Ordering::Relaxed);
    let mut rx = hub.frame.subscribe();
    rx.mark_changed(); // the newest frame at once
    let client = Client(hub);
    let stream = futures_util::stream::unfold((rx, client), |(mut rx, client)| async move {
        rx.changed().await.ok()?;
        let data = rx.borrow_and_update().clone();
        Some((Ok::<_, std::convert::Infallible>(Event::default().event("frame").data(&*data)), (rx, client)))
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(5))).into_response())
}

fn json(bytes: impl Into<Body>) -> Response {
    ([(header::CONTENT_TYPE, "application/json"), (header::CACHE_CONTROL, "no-cache")], bytes.into()).into_response()
}

async fn frame(State(hub): State<Arc<Hub>>, RawQuery(q): RawQuery) -> Result<Response, Reply> {
    no_query("/api/frame", &q)?;
    let data = hub.frame.borrow().clone();
    Ok(json(data.to_string()))
}

async fn target(State(hub): State<Arc<Hub>>, RawQuery(q): RawQuery) -> Result<Response, Reply> {
    no_query("/api/target", &q)?;
    match hub.target.lock().expect("target lock").as_ref() {
        Some((_, bytes)) => Ok(json(bytes.as_ref().clone())),
        None => Err(Reply::error(StatusCode::SERVICE_UNAVAILABLE, "no coordinator has answered status/target yet")),
    }
}

async fn health(State(hub): State<Arc<Hub>>, RawQuery(q): RawQuery) -> Result<Response, Reply> {
    no_query("/api/health", &q)?;
    let body = serde_json::json!({
        "fleet": hub.fleet.as_str(),
        "clients": hub.clients.load(Ordering::Relaxed),
        "frames": hub.frames.load(Ordering::Relaxed),
        "photos_cached": hub.photos.lock().expect("photos lock").len(),
    });
    Ok(json(body.to_string()))
}

async fn map_png(State(hub): State<Arc<Hub>>, RawQuery(q): RawQuery) -> Result<Response, Reply> {
    let params = query_pairs("/api/map.png", q.as_deref(), &["v"])?;
    if let Some(v) = params.get("v") {
        v.parse::<u64>().map_err(|_| {
            Reply::error(
                StatusCode::BAD_REQUEST,
                format!("query string: v: {v:?} is not a map version (a whole number)"),
            )
        })?;
    }
    let png = hub.map_png.lock().expect("map lock").png.clone();
    if png.is_empty() {
        return Err(Reply::error(StatusCode::SERVICE_UNAVAILABLE, "no map yet: no agent has published one"));
    }
    Ok(([(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "no-cache")], png.as_ref().clone())
        .into_response())
}

async fn status(
    State(hub): State<Arc<Hub>>,
    Path(topic): Path<String>,
    RawQuery(q): RawQuery,
) -> Result<Response, Reply> {
    let what = StatusTopic::parse(&topic).ok_or_else(|| {
        let known: Vec<&str> = StatusTopic::ALL.iter().map(|t| t.as_str()).collect();
        Reply::error(StatusCode::NOT_FOUND, format!("no status topic {topic:?} (the topics: {})", known.join(", ")))
    })?;
    no_query(&format!("/api/status/{topic}"), &q)?;
    let bytes = ask(&hub.session, &keys::status(&hub.fleet, what)).await?;
    // Verbatim, once it is known to be a reply of this protocol.
    from_json::<serde_json::Value>(&bytes)
        .map_err(|e| Reply::error(StatusCode::BAD_GATEWAY, format!("the coordinator's status/{topic}: {e}")))?;
    Ok(json(bytes))
}

fn cached(hub: &Hub, agent: &Name, n: u32, thumb: bool) -> Option<Arc<Vec<u8>>> {
    hub.photos.lock().expect("photos lock").get(&(agent.clone(), n, thumb)).cloned()
}

fn cache(hub: &Hub, agent: &Name, n: u32, thumb: bool, bytes: Arc<Vec<u8>>) {
    let mut cache = hub.photos.lock().expect("photos lock");
    if cache.len() >= MAX_CACHED_PHOTOS {
        if let Some(k) = cache.keys().next().cloned() {
            cache.remove(&k);
        }
    }
    cache.insert((agent.clone(), n, thumb), bytes);
}

/// Thumbnails' width, pixels.
const THUMB_WIDTH: u32 = 264;

/// A PNG's thumbnail, `THUMB_WIDTH` wide (box filter); `None` if the
/// image is not an 8-bit RGB or RGBA PNG (a camera's JPEG: served whole).
fn thumbnail(png_bytes: &[u8]) -> Option<Vec<u8>> {
    let mut reader = png::Decoder::new(std::io::Cursor::new(png_bytes)).read_info().ok()?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).ok()?;
    let channels = match (info.color_type, info.bit_depth) {
        (png::ColorType::Rgb, png::BitDepth::Eight) => 3,
        (png::ColorType::Rgba, png::BitDepth::Eight) => 4,
        _ => return None,
    };
    let (w, h) = (info.width as usize, info.height as usize);
    if w <= THUMB_WIDTH as usize {
        return Some(png_bytes.to_vec());
    }
    let k = w.div_ceil(THUMB_WIDTH as usize);
    let (tw, th) = (w / k, (h / k).max(1));
    let mut rgb = Vec::with_capacity(tw * th * 3);
    for y in 0..th {
        for x in 0..tw {
            let mut sum = [0u32; 3];
            for dy in 0..k {
                for dx in 0..k {
                    let i = (y * k + dy) * info.line_size + (x * k + dx) * channels;
                    for (c, s) in sum.iter_mut().enumerate() {
                        *s += u32::from(buf[i + c]);
                    }
                }
            }
            rgb.extend(sum.map(|v| (v / (k * k) as u32) as u8));
        }
    }
    Canvas::from_rgb(tw, th, rgb).ok()?.png_bytes().ok()
}

async fn photo(
    State(hub): State<Arc<Hub>>,
    Path((agent, n)): Path<(String, String)>,
    RawQuery(q): RawQuery,
) -> Result<Response, Reply> {
    let agent = Name::new("agent id", &agent).map_err(|e| Reply::error(StatusCode::BAD_REQUEST, e.to_string()))?;
    let n: u32 = n
        .strip_suffix(".png")
        .unwrap_or(&n)
        .parse()
        .map_err(|_| Reply::error(StatusCode::BAD_REQUEST, format!("photo number {n:?} is not a whole number")))?;
    let params = query_pairs("/api/photo", q.as_deref(), &["size"])?;
    let thumb = match params.get("size").map(String::as_str) {
        None | Some("full") => false,
        Some("thumb") => true,
        Some(other) => {
            return Err(Reply::error(
                StatusCode::BAD_REQUEST,
                format!("query string: size: {other:?} is not thumb or full"),
            ))
        }
    };
    let bytes = match cached(&hub, &agent, n, false) {
        Some(b) => b,
        None => {
            let b = Arc::new(ask(&hub.session, &keys::photo_image(&hub.fleet, &agent, n)).await?);
            cache(&hub, &agent, n, false, b.clone());
            b
        }
    };
    let bytes = match (thumb, cached(&hub, &agent, n, true)) {
        (false, _) => bytes,
        (true, Some(t)) => t,
        (true, None) => {
            let full = bytes.clone();
            let t = tokio::task::spawn_blocking(move || thumbnail(&full)).await.ok().flatten().map_or(bytes, Arc::new);
            cache(&hub, &agent, n, true, t.clone());
            t
        }
    };
    let kind = if bytes.starts_with(b"\x89PNG") { "image/png" } else { "application/octet-stream" };
    Ok(([(header::CONTENT_TYPE, kind), (header::CACHE_CONTROL, "max-age=3600")], bytes.as_ref().clone())
        .into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_strings_are_checked_by_name() {
        assert!(query_pairs("/x", Some("v=3"), &["v"]).is_ok());
        assert!(query_pairs("/x", None, &[]).is_ok());
        let e = query_pairs("/x", Some("w=3"), &["v"]).unwrap_err();
        assert_eq!(e.status, StatusCode::BAD_REQUEST);
        assert!(e.message.contains("no parameter \"w\" (it takes v)"), "{}", e.message);
        let e = query_pairs("/x", Some("v=1&v=2"), &["v"]).unwrap_err();
        assert!(e.message.contains("given twice"), "{}", e.message);
    }

    fn world(dimension: u8) -> TargetReply {
        TargetReply {
            protocol_version: bestshot_proto::PROTOCOL_VERSION,
            dimension,
            world_min: vec![0.0; dimension as usize],
            world_max: vec![10.0, 5.0, 10.0][..dimension as usize].to_vec(),
            map_resolution: 1.0,
            points: Vec::new(),
            region_of: Vec::new(),
            regions: Vec::new(),
            fov_deg: vec![90.0],
            range_m: 10.0,
        }
    }

    fn delta(cells: &[([i32; 3], f32)]) -> bestshot_proto::MapDelta {
        bestshot_proto::MapDelta {
            source: Name::new("id", "r0").unwrap(),
            seq: 1,
            dimension: 2,
            resolution: 1.0,
            cells: cells.iter().map(|&(key, log_odds)| bestshot_proto::Cell { key, log_odds }).collect(),
        }
    }

    #[test]
    fn the_map_is_drawn_north_up_with_the_ground_left_out_in_3d() {
        let mut maps = PeerMaps::default();
        // Occupied (2, 1), free (3, 1); in 3D also an occupied ground cell
        // under (5, 1) and free air above it.
        maps.apply(&delta(&[([2, 1, 1], 2.0), ([3, 1, 1], -1.0), ([5, 1, 0], 2.0), ([5, 1, 1], -1.0)]));
        let (c, extent) = map_canvas(&maps, &world(3)).unwrap();
        assert_eq!(extent, [0.0, 0.0, 10.0, 5.0]);
        let s = c.width / 10;
        assert_eq!(c.height, 5 * s);
        // Cell (i, j) spans pixels x in [i s, (i + 1) s), y from the top.
        let at = |i: usize, j: usize| c.get(i * s + s / 2, (4 - j) * s + s / 2);
        assert_eq!(at(2, 1), [52, 56, 64], "occupied");
        assert_eq!(at(3, 1), [250, 250, 250], "free");
        assert_eq!(at(5, 1), [250, 250, 250], "the ground under free air is not an obstacle");
        assert_eq!(at(7, 3), [206, 210, 216], "unknown");
        // In 2D every cell counts.
        let mut flat = PeerMaps::default();
        flat.apply(&delta(&[([5, 1, 0], 2.0)]));
        let (c, _) = map_canvas(&flat, &world(2)).unwrap();
        assert_eq!(c.get(5 * s + s / 2, 3 * s + s / 2), [52, 56, 64]);
    }

    #[test]
    fn a_thumbnail_averages_blocks_of_the_photo() {
        // 800 x 60: left half red, right half blue.
        let mut rgb = Vec::new();
        for _ in 0..60 {
            for x in 0..800 {
                rgb.extend(if x < 400 { [200, 0, 0] } else { [0, 0, 200] });
            }
        }
        let full = Canvas::from_rgb(800, 60, rgb).unwrap().png_bytes().unwrap();
        let t = thumbnail(&full).unwrap();
        let mut r = png::Decoder::new(std::io::Cursor::new(&t)).read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (200, 15), "a quarter: the first divisor at most 264 wide");
        assert_eq!(&buf[..3], &[200, 0, 0]);
        assert_eq!(&buf[(199 * 3)..(200 * 3)], &[0, 0, 200]);
        assert!(thumbnail(b"not a png").is_none());
    }

    #[test]
    fn thinning_keeps_the_newest_points() {
        let mut p: Vec<[f64; 2]> = (0..1000).map(|k| [k as f64, 0.0]).collect();
        thin(&mut p, 400);
        assert!(p.len() < 1000 && p.len() >= 500, "{}", p.len());
        assert_eq!(p.last(), Some(&[999.0, 0.0]));
        assert!(p.windows(2).all(|w| w[0][0] < w[1][0]));
    }
}
