//! The view's HTTP server: the page and its JSON protocol (`docs/view.md`).
//!
//! Every request carries the run's token (`?token=`, which the printed URL holds); a request
//! without it, or with another, gets 403 and nothing else. Routes:
//! - `GET /`: the page;
//! - `GET /api/scene`: the arena, once;
//! - `GET /api/frame?after=SEQ`: the newest frame numbered above SEQ, waiting up to a second
//!   for one (a long poll: a viewer takes frames as fast as it reads them, at most the view's
//!   rate);
//! - `GET /api/robot?id=K`: robot K now, with its map as the run's thread next gives it;
//! - `POST /api/control?do=pause|resume|step[&ticks=N]`: the clock.
//!
//! A bad request gets a 4xx status and a JSON `{"error": ...}` naming what is wrong.

use crate::live::{Control, Shared};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;
use tiny_http::{Header, Method, Request, Response, Server};

const PAGE: &str = include_str!("../assets/live.html");
/// Most requests served at once (each long poll holds a thread up to a second).
const MAX_IN_FLIGHT: usize = 64;
/// Most ticks one step request may let go.
const MAX_STEP: u64 = 1_000_000;
/// How long a frame request waits for a new frame.
const FRAME_WAIT: Duration = Duration::from_secs(1);
/// How long a robot request waits for the map.
const MAP_WAIT: Duration = Duration::from_millis(1500);

/// The view cannot be served.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("--view-addr {addr}: cannot listen there: {reason}")]
    Bind { addr: SocketAddr, reason: String },
}

/// A run's view: where it listens, the token every request needs, the most frames a second.
#[derive(Clone, Debug)]
pub struct ViewPlan {
    pub addr: SocketAddr,
    pub token: String,
    pub rate: u32,
    /// Also serve the run on Foxglove's WebSocket protocol here (loopback).
    pub foxglove: Option<SocketAddr>,
}

impl ViewPlan {
    /// The page's URL, token included.
    pub fn url(&self) -> String {
        format!("http://{}/?token={}", self.addr, self.token)
    }
}

/// A fresh token: 128 bits from the kernel, as hex.
pub fn new_token() -> String {
    let mut bytes = [0u8; 16];
    if std::fs::File::open("/dev/urandom")
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut bytes))
        .is_err()
    {
        // No urandom: the clock and the pid, which still differ between runs.
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        bytes = (t ^ (u128::from(std::process::id()) << 64)).to_le_bytes();
    }
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The running server; dropping it stops it.
pub struct ViewServer {
    server: Arc<Server>,
    addr: SocketAddr,
    token: String,
    thread: Option<JoinHandle<()>>,
}

impl ViewServer {
    /// Serves the view of `shared` on `addr` with `token`. The server's threads (and those
    /// its HTTP library starts, which inherit it) run under `SCHED_IDLE`: they take only what
    /// the run leaves of the cores, so a viewer never slows a tick down.
    pub fn start(
        addr: SocketAddr,
        token: String,
        shared: Arc<Shared>,
    ) -> Result<ViewServer, ViewError> {
        let (started, bound) = std::sync::mpsc::channel();
        let key = token.clone();
        let thread = std::thread::Builder::new()
            .name("view-server".into())
            .spawn(move || {
                idle_priority();
                match Server::http(addr) {
                    Ok(server) => {
                        let server = Arc::new(server);
                        let _ = started.send(Ok(server.clone()));
                        accept_loop(&server, &key, &shared);
                    }
                    Err(e) => {
                        let _ = started.send(Err(e.to_string()));
                    }
                }
            })
            .map_err(|e| ViewError::Bind {
                addr,
                reason: format!("cannot start its thread: {e}"),
            })?;
        let server = match bound.recv() {
            Ok(Ok(server)) => server,
            Ok(Err(reason)) => return Err(ViewError::Bind { addr, reason }),
            Err(_) => {
                return Err(ViewError::Bind {
                    addr,
                    reason: "its thread ended before it listened".into(),
                })
            }
        };
        let bound = server.server_addr().to_ip().unwrap_or(addr);
        Ok(ViewServer {
            server,
            addr: bound,
            token,
            thread: Some(thread),
        })
    }

    /// Where it listens (the port the system chose for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's URL, token included.
    pub fn url(&self) -> String {
        format!("http://{}/?token={}", self.addr, self.token)
    }
}

impl Drop for ViewServer {
    /// Stops accepting and lets the accept thread go without waiting for it: a client that
    /// never reads its answers may hold it, and must never hold up the end of a run.
    fn drop(&mut self) {
        self.server.unblock();
        drop(self.thread.take());
    }
}

/// This thread, and every thread it starts, runs only on cores the run leaves idle
/// (`SCHED_IDLE`, Linux); where that is refused, it stays as it is.
pub fn idle_priority() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sched_setscheduler(2) on the calling thread (pid 0) with a valid parameter.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } != 0 {
        tracing::debug!(
            "the view's threads keep their priority: {}",
            std::io::Error::last_os_error()
        );
    }
}

fn accept_loop(server: &Server, token: &str, shared: &Arc<Shared>) {
    let in_flight = Arc::new(AtomicUsize::new(0));
    for request in server.incoming_requests() {
        if in_flight.load(Ordering::SeqCst) >= MAX_IN_FLIGHT {
            let _ = request.respond(error(503, "too many requests at once"));
            continue;
        }
        in_flight.fetch_add(1, Ordering::SeqCst);
        let (shared, token, count) = (shared.clone(), token.to_string(), in_flight.clone());
        let spawned = std::thread::Builder::new()
            .name("view-request".into())
            .spawn(move || {
                let response = answer(&request, &token, &shared);
                if let Err(e) = request.respond(response) {
                    tracing::debug!("a viewer went before its answer: {e}");
                }
                count.fetch_sub(1, Ordering::SeqCst);
            });
        if let Err(e) = spawned {
            in_flight.fetch_sub(1, Ordering::SeqCst);
            tracing::warn!("cannot serve a viewer's request: {e}");
        }
    }
}

type Reply = Response<std::io::Cursor<Vec<u8>>>;

fn reply(status: u16, content_type: &str, body: impl Into<Vec<u8>>) -> Reply {
    let header = Header::from_bytes(&b"Content-Type"[..], content_type.as_bytes())
        .expect("a static header is valid");
    let no_cache = Header::from_bytes(&b"Cache-Control"[..], &b"no-store"[..])
        .expect("a static header is valid");
    Response::from_data(body.into())
        .with_status_code(status)
        .with_header(header)
        .with_header(no_cache)
}

fn json(body: impl Into<Vec<u8>>) -> Reply {
    reply(200, "application/json", body)
}

fn error(status: u16, why: &str) -> Reply {
    reply(
        status,
        "application/json",
        serde_json::json!({ "error": why }).to_string(),
    )
}

/// The query's value of `name` (the first), if any.
fn param<'a>(query: &'a str, name: &str) -> Option<&'a str> {
    query
        .split('&')
        .filter_map(|kv| kv.split_once('=').or(Some((kv, ""))))
        .find(|(k, _)| *k == name)
        .map(|(_, v)| v)
}

/// Compares in time independent of where the strings differ.
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

fn number<T: std::str::FromStr>(query: &str, name: &str, default: T) -> Result<T, Reply> {
    match param(query, name) {
        None => Ok(default),
        Some(v) => v
            .parse()
            .map_err(|_| error(400, &format!("{name}={v:?} is not a number"))),
    }
}

fn answer(request: &Request, token: &str, shared: &Shared) -> Reply {
    let url = request.url();
    let (path, query) = url.split_once('?').unwrap_or((url, ""));
    if !param(query, "token").is_some_and(|t| same(t, token)) {
        return error(
            403,
            "this view needs the run's token: open the URL cogswarm printed",
        );
    }
    let method = request.method();
    let get = *method == Method::Get;
    match path {
        "/" | "/index.html" if get => reply(200, "text/html; charset=utf-8", PAGE),
        "/api/scene" if get => json(shared.scene_json()),
        "/api/frame" if get => match number(query, "after", 0u64) {
            Ok(after) => match shared.frame_after(after, FRAME_WAIT) {
                Some(frame) => json(frame.json()),
                None => error(503, "no frame yet: the run has not started its first tick"),
            },
            Err(e) => e,
        },
        "/api/robot" if get => robot(query, shared),
        "/api/control" if *method == Method::Post => control(query, shared),
        "/" | "/index.html" | "/api/scene" | "/api/frame" | "/api/robot" | "/api/control" => {
            error(405, &format!("{path} does not take {method}"))
        }
        _ => error(404, &format!("no such thing here: {path}")),
    }
}

fn robot(query: &str, shared: &Shared) -> Reply {
    let Some(id) = param(query, "id") else {
        return error(400, "robot: id=K is missing");
    };
    let Ok(id) = id.parse::<u32>() else {
        return error(400, &format!("robot: id={id:?} is not a robot id"));
    };
    let Some(frame) = shared.frame_after(0, Duration::ZERO) else {
        return error(503, "no frame yet: the run has not started its first tick");
    };
    let Some(mut detail) = frame.robot_json(id as usize) else {
        return error(
            404,
            &format!(
                "robot {id}: no such robot (robots are 0..{})",
                frame.robots.len()
            ),
        );
    };
    let map = shared
        .map_of(id, MAP_WAIT)
        .and_then(|m| serde_json::from_str::<serde_json::Value>(&m).ok());
    detail["map"] = map.unwrap_or(serde_json::Value::Null);
    json(detail.to_string())
}

fn control(query: &str, shared: &Shared) -> Reply {
    let what = match param(query, "do") {
        Some("pause") => Control::Pause,
        Some("resume") => Control::Resume,
        Some("step") => match number(query, "ticks", 1u64) {
            Ok(n) if (1..=MAX_STEP).contains(&n) => Control::Step(n),
            Ok(n) => return error(400, &format!("step: ticks={n} must lie in 1..={MAX_STEP}")),
            Err(e) => return e,
        },
        Some(other) => {
            return error(
                400,
                &format!("control: do={other:?} is not pause, resume or step"),
            )
        }
        None => return error(400, "control: do=pause|resume|step is missing"),
    };
    let paused = shared.control(what);
    let tick = shared.frame_after(0, Duration::ZERO).map_or(0, |f| f.tick);
    json(serde_json::json!({ "paused": paused, "tick": tick }).to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_query_gives_its_first_value_and_tokens_compare_whole() {
        assert_eq!(param("a=1&b=2&a=3", "a"), Some("1"));
        assert_eq!(param("a=1&flag", "flag"), Some(""));
        assert_eq!(param("a=1", "b"), None);
        assert!(same("abc", "abc"));
        assert!(!same("abc", "abd"));
        assert!(!same("abc", "ab"));
    }

    #[test]
    fn tokens_are_fresh_and_long() {
        let (a, b) = (new_token(), new_token());
        assert_eq!(a.len(), 32);
        assert_ne!(a, b);
        assert!(a.bytes().all(|c| c.is_ascii_hexdigit()));
    }
}
