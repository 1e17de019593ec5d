//! The lockstep's side of the view: [`LiveView`] takes frames after ticks and holds the clock
//! while paused; [`Shared`] is what it and the server's threads share.

use proto::events::{Fate, TickEvents};
use proto::faults::FaultRecord;
use proto::{PeerPose, Scenario};
use serde::Serialize;
use std::collections::VecDeque;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};
use world_server::lockstep::{Interrupt, MapSketch, Observer};
use world_server::World;

/// Most events a frame carries (the newest); a viewer that missed more sees the newest.
const EVENTS_KEPT: usize = 64;
/// How often a held clock tells the engine it lives (a process world's watchdog).
const HEARTBEAT: Duration = Duration::from_secs(1);
/// How long a held clock sleeps between looks at its controls.
const HOLD_POLL: Duration = Duration::from_millis(100);
/// No map request is marked by this robot id.
const NO_ROBOT: u32 = u32::MAX;

/// The arena as the page draws it, sent once.
#[derive(Clone, Debug, Serialize)]
pub struct Scene {
    pub title: String,
    pub steps: u64,
    pub robots: usize,
    pub radius: f64,
    pub goal_types: u32,
    pub engine: String,
    pub hw: f64,
    pub hh: f64,
    pub walls: Vec<[f64; 4]>,
    pub landmarks: Vec<[f64; 2]>,
    /// [type, x, y, radius]
    pub goals: Vec<[f64; 4]>,
}

impl Scene {
    /// The scene of `scenario`, run by `engine`.
    pub fn of(scenario: &Scenario, engine: &str) -> Scene {
        Scene {
            title: format!(
                "cogswarm live: {}, seed {}, trial {}, {} robots, {} engine",
                scenario.name,
                scenario.seed,
                scenario.trial,
                scenario.robot_count(),
                engine
            ),
            steps: scenario.steps,
            robots: scenario.robot_count(),
            radius: scenario.body.radius,
            goal_types: scenario.goal_types(),
            engine: engine.to_string(),
            hw: scenario.arena.width / 2.0,
            hh: scenario.arena.height / 2.0,
            walls: scenario.arena.walls.clone(),
            landmarks: scenario.landmark_positions(),
            goals: scenario.goal_discs(),
        }
    }
}

/// One robot in a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RobotFrame {
    pub x: f32,
    pub y: f32,
    pub heading: f32,
    /// Where it moves (its command's heading: the plan's way in planning mode).
    pub move_heading: f32,
    /// `proto::Mode` as a byte.
    pub mode: u8,
    pub alive: bool,
    /// The robot it imitates, or -1.
    pub target: i32,
    pub discovered: u32,
    pub place_cells: u32,
    pub transitions: u32,
}

/// A death or a fault, as it happened.
#[derive(Clone, Debug, Serialize)]
pub struct ViewEvent {
    pub seq: u64,
    pub tick: u64,
    pub robot: Option<u32>,
    /// `death`, or the fault's kind (`kill`, `hang`, `crash`, `stall`, `restart`, ...).
    pub kind: String,
    pub text: String,
}

/// The swarm after one tick, as the viewers get it.
#[derive(Debug)]
pub struct Frame {
    pub seq: u64,
    /// Ticks done.
    pub tick: u64,
    pub steps: u64,
    /// Ticks a second since the previous frame (0 while held).
    pub ticks_per_s: f64,
    pub survivors: u32,
    pub paused: bool,
    /// The run is over: no frame follows.
    pub over: bool,
    pub robots: Vec<RobotFrame>,
    /// Essential variables, `goal_types` per robot.
    pub essential: Vec<f32>,
    pub goal_types: usize,
    pub events: Vec<ViewEvent>,
    json: OnceLock<String>,
}

impl Frame {
    /// The frame as the protocol's JSON (made once, on a server thread, whoever asks first).
    pub fn json(&self) -> &str {
        self.json.get_or_init(|| {
            let mut s = String::with_capacity(64 + self.robots.len() * 48);
            let _ = write!(
                s,
                "{{\"seq\":{},\"tick\":{},\"steps\":{},\"rate\":{:.1},\"survivors\":{},\"robots\":{},\"paused\":{},\"over\":{}",
                self.seq,
                self.tick,
                self.steps,
                self.ticks_per_s,
                self.survivors,
                self.robots.len(),
                self.paused,
                self.over
            );
            let column = |s: &mut String, name: &str, f: &dyn Fn(&RobotFrame, &mut String)| {
                let _ = write!(s, ",\"{name}\":[");
                for (i, r) in self.robots.iter().enumerate() {
                    if i > 0 {
                        s.push(',');
                    }
                    f(r, s);
                }
                s.push(']');
            };
            column(&mut s, "x", &|r, s| {
                let _ = write!(s, "{:.3}", r.x);
            });
            column(&mut s, "y", &|r, s| {
                let _ = write!(s, "{:.3}", r.y);
            });
            column(&mut s, "h", &|r, s| {
                let _ = write!(s, "{:.2}", r.heading);
            });
            column(&mut s, "m", &|r, s| {
                let _ = write!(s, "{}", r.mode);
            });
            column(&mut s, "a", &|r, s| s.push(if r.alive { '1' } else { '0' }));
            column(&mut s, "t", &|r, s| {
                let _ = write!(s, "{}", r.target);
            });
            column(&mut s, "d", &|r, s| {
                let _ = write!(s, "{}", r.discovered);
            });
            s.push_str(",\"events\":");
            s.push_str(&serde_json::to_string(&self.events).unwrap_or_else(|_| "[]".into()));
            s.push('}');
            s
        })
    }

    /// One robot's detail (no map), or `None` for an id out of range.
    pub fn robot_json(&self, id: usize) -> Option<serde_json::Value> {
        let r = self.robots.get(id)?;
        let k = self.goal_types;
        let essential = &self.essential[id * k..id * k + k];
        Some(serde_json::json!({
            "id": id,
            "tick": self.tick,
            "alive": r.alive,
            "mode": proto::Mode::from_byte(r.mode).unwrap_or_default().name(),
            "x": r.x, "y": r.y, "heading": r.heading, "move_heading": r.move_heading,
            "target": (r.target >= 0).then_some(r.target),
            "discovered": r.discovered,
            "place_cells": r.place_cells,
            "transitions": r.transitions,
            "essential": essential,
        }))
    }
}

/// What the lockstep's thread and the server's share.
pub struct Shared {
    scene: String,
    state: Mutex<State>,
    /// A new frame or map answer.
    news: Condvar,
    /// The controls changed.
    controls: Condvar,
    paused: AtomicBool,
    map_wanted: AtomicU32,
}

#[derive(Default)]
struct State {
    frame: Option<Arc<Frame>>,
    /// Ticks a held clock may still let go (a viewer's step).
    steps_allowed: u64,
    /// The newest map answer: robot, answer number, JSON.
    map: Option<(u32, u64, Arc<String>)>,
    map_seq: u64,
    over: bool,
}

/// What a viewer asked of the clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Control {
    Pause,
    Resume,
    /// Let this many ticks go, then hold again.
    Step(u64),
}

impl Shared {
    /// The shared state of a run of `scene`.
    pub fn new(scene: &Scene) -> Arc<Shared> {
        Arc::new(Shared {
            scene: serde_json::to_string(scene).expect("a scene serialises"),
            state: Mutex::new(State::default()),
            news: Condvar::new(),
            controls: Condvar::new(),
            paused: AtomicBool::new(false),
            map_wanted: AtomicU32::new(NO_ROBOT),
        })
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn scene_json(&self) -> &str {
        &self.scene
    }

    /// The newest frame whose number is above `after`, waiting up to `wait` for one.
    pub fn frame_after(&self, after: u64, wait: Duration) -> Option<Arc<Frame>> {
        let until = Instant::now() + wait;
        let mut state = self.lock();
        loop {
            match &state.frame {
                Some(f) if f.seq > after || state.over => return Some(f.clone()),
                _ => {}
            }
            let now = Instant::now();
            if now >= until {
                return state.frame.clone();
            }
            state = self
                .news
                .wait_timeout(state, until - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Robot `robot`'s map as the run's thread next gives it, waiting up to `wait`; `None` when
    /// no answer came (the run is over, or busy in a long tick).
    pub fn map_of(&self, robot: u32, wait: Duration) -> Option<Arc<String>> {
        let until = Instant::now() + wait;
        let mut state = self.lock();
        if state.over {
            return None;
        }
        let asked = state.map_seq;
        self.map_wanted.store(robot, Ordering::SeqCst);
        self.controls.notify_all();
        loop {
            if let Some((r, seq, json)) = &state.map {
                if *r == robot && *seq > asked {
                    return Some(json.clone());
                }
            }
            let now = Instant::now();
            if now >= until || state.over {
                return None;
            }
            state = self
                .news
                .wait_timeout(state, until - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Applies a viewer's control; returns whether the clock is now paused.
    pub fn control(&self, control: Control) -> bool {
        let mut state = self.lock();
        match control {
            Control::Pause => {
                state.steps_allowed = 0;
                self.paused.store(true, Ordering::SeqCst);
            }
            Control::Resume => {
                state.steps_allowed = 0;
                self.paused.store(false, Ordering::SeqCst);
            }
            Control::Step(n) => {
                state.steps_allowed = state.steps_allowed.saturating_add(n);
                self.paused.store(true, Ordering::SeqCst);
            }
        }
        self.controls.notify_all();
        self.paused.load(Ordering::SeqCst)
    }

    pub fn is_paused(&self) -> bool {
        self.paused.load(Ordering::SeqCst)
    }

    /// Hands `frame` to the viewers, unless a server thread holds the state: the tick's thread
    /// never waits for one (they run under `SCHED_IDLE` and may sit preempted with the lock),
    /// and gets the frame back to offer again after the next tick.
    fn offer(&self, frame: Frame) -> Option<Frame> {
        match self.state.try_lock() {
            Ok(mut state) => {
                state.frame = Some(Arc::new(frame));
                self.news.notify_all();
                None
            }
            Err(_) => Some(frame),
        }
    }

    /// Hands a map answer to the viewer that asked, on the same terms as [`Shared::offer`].
    fn offer_map(&self, robot: u32, json: String) -> Option<(u32, String)> {
        match self.state.try_lock() {
            Ok(mut state) => {
                state.map_seq += 1;
                let seq = state.map_seq;
                state.map = Some((robot, seq, Arc::new(json)));
                self.news.notify_all();
                None
            }
            Err(_) => Some((robot, json)),
        }
    }

    /// The run is over: waiting viewers get the last frame at once.
    pub fn finish(&self) {
        let mut state = self.lock();
        state.over = true;
        if let Some(f) = state.frame.take() {
            state.frame = Some(Arc::new(Frame {
                over: true,
                paused: false,
                ticks_per_s: 0.0,
                robots: f.robots.clone(),
                essential: f.essential.clone(),
                events: f.events.clone(),
                seq: f.seq + 1,
                json: OnceLock::new(),
                ..*f
            }));
        }
        self.news.notify_all();
    }
}

impl Clone for Frame {
    fn clone(&self) -> Frame {
        Frame {
            robots: self.robots.clone(),
            essential: self.essential.clone(),
            events: self.events.clone(),
            json: OnceLock::new(),
            ..*self
        }
    }
}

/// A map as the protocol sends it.
fn map_json(robot: u32, sketch: Option<MapSketch>, note: &str) -> String {
    match sketch {
        Some(m) => serde_json::json!({
            "robot": robot,
            "tick": m.tick,
            "cells": m.cells,
            "edges": m.edges,
            "current": m.current,
        })
        .to_string(),
        None => serde_json::json!({ "robot": robot, "cells": null, "note": note }).to_string(),
    }
}

/// Where a robot's map comes from when the engine cannot see it (a process run's checkpoints).
pub type MapFallback = Box<dyn FnMut(u32) -> Option<MapSketch>>;

/// The lockstep's observer of a watched run.
pub struct LiveView {
    shared: Arc<Shared>,
    interval: Duration,
    next_due: Instant,
    /// The tick and time ticks a second are counted from.
    counted_from: (u64, Instant),
    seq: u64,
    steps: u64,
    goal_types: usize,
    heartbeat: Option<Box<dyn FnMut(u64)>>,
    fallback: Option<MapFallback>,
    no_map: String,
    /// The newest deaths and faults (at most [`EVENTS_KEPT`]), carried by every frame.
    events: VecDeque<ViewEvent>,
    event_seq: u64,
    /// A frame or map answer a server thread's lock kept back, offered again after a tick.
    pending: Option<Frame>,
    pending_map: Option<(u32, String)>,
}

impl LiveView {
    /// A view of a run of `steps` ticks and `goal_types` goal types, taking at most `rate`
    /// frames a second.
    pub fn new(shared: Arc<Shared>, rate: u32, steps: u64, goal_types: u32) -> LiveView {
        let now = Instant::now();
        LiveView {
            shared,
            interval: Duration::from_secs_f64(1.0 / f64::from(rate.max(1))),
            next_due: now,
            counted_from: (0, now),
            seq: 0,
            steps,
            goal_types: goal_types as usize,
            heartbeat: None,
            fallback: None,
            no_map: "this engine's brains are in other processes, and they wrote no map".into(),
            events: VecDeque::new(),
            event_seq: 0,
            pending: None,
            pending_map: None,
        }
    }

    /// Called about once a second while the clock is held (a world process tells its
    /// supervisor it lives).
    pub fn set_heartbeat(&mut self, heartbeat: impl FnMut(u64) + 'static) {
        self.heartbeat = Some(Box::new(heartbeat));
    }

    /// Where maps come from when the engine gives none, and what a viewer is told when that
    /// gives none either.
    pub fn set_map_fallback(&mut self, fallback: MapFallback, note: &str) {
        self.fallback = Some(fallback);
        self.no_map = note.to_string();
    }

    pub fn shared(&self) -> &Arc<Shared> {
        &self.shared
    }

    fn serve_map(&mut self, maps: &mut dyn FnMut(u32) -> Option<MapSketch>) {
        if self.shared.map_wanted.load(Ordering::Relaxed) == NO_ROBOT {
            return;
        }
        let robot = self.shared.map_wanted.swap(NO_ROBOT, Ordering::SeqCst);
        if robot == NO_ROBOT {
            return;
        }
        let sketch = maps(robot).or_else(|| self.fallback.as_mut().and_then(|f| f(robot)));
        self.pending_map = self
            .shared
            .offer_map(robot, map_json(robot, sketch, &self.no_map));
    }

    /// The run is over: the last frame goes out (waiting for the lock this once) and the viewers
    /// are told.
    pub fn finish(&mut self) {
        if let Some(frame) = self.pending.take() {
            self.shared.lock().frame = Some(Arc::new(frame));
        }
        self.shared.finish();
    }

    /// Offers again what a server thread's lock kept back.
    fn offer_pending(&mut self) {
        if let Some(frame) = self.pending.take() {
            self.pending = self.shared.offer(frame);
        }
        if let Some((robot, json)) = self.pending_map.take() {
            self.pending_map = self.shared.offer_map(robot, json);
        }
    }

    fn push_event(&mut self, tick: u64, robot: Option<u32>, kind: &str, text: String) {
        self.event_seq += 1;
        self.events.push_back(ViewEvent {
            seq: self.event_seq,
            tick,
            robot,
            kind: kind.to_string(),
            text,
        });
        if self.events.len() > EVENTS_KEPT {
            self.events.pop_front();
        }
    }

    fn take_frame(&mut self, done: u64, world: &World, poses: &[PeerPose], now: Instant) {
        let (from_tick, from_time) = self.counted_from;
        let dt = now.duration_since(from_time).as_secs_f64();
        let ticks_per_s = if dt > 0.0 && done > from_tick {
            (done - from_tick) as f64 / dt
        } else {
            0.0
        };
        self.counted_from = (done, now);
        let k = self.goal_types;
        let mut robots = Vec::with_capacity(world.robot_count());
        let mut essential = vec![0f32; world.robot_count() * k];
        let mut survivors = 0;
        for (i, body) in world.bodies().iter().enumerate() {
            let pose = poses.get(i).copied().unwrap_or_default();
            let stepped = pose.alive != 0;
            survivors += u32::from(body.is_alive());
            robots.push(RobotFrame {
                x: body.x as f32,
                y: body.y as f32,
                heading: body.heading as f32,
                move_heading: if stepped {
                    pose.move_heading as f32
                } else {
                    body.heading as f32
                },
                mode: if stepped { pose.mode } else { 0 },
                alive: body.is_alive(),
                target: if stepped { pose.imitation_target } else { -1 },
                discovered: body.discovered(),
                place_cells: pose.place_cells,
                transitions: pose.transition_cells,
            });
            for (slot, e) in essential[i * k..i * k + k].iter_mut().zip(&body.essential) {
                *slot = *e as f32;
            }
        }
        self.seq += 1;
        let paused = self.shared.is_paused();
        self.pending = self.shared.offer(Frame {
            seq: self.seq,
            tick: done,
            steps: self.steps,
            ticks_per_s: if paused { 0.0 } else { ticks_per_s },
            survivors,
            paused,
            over: false,
            robots,
            essential,
            goal_types: k,
            events: self.events.iter().cloned().collect(),
            json: OnceLock::new(),
        });
    }
}

impl Observer for LiveView {
    fn hold(
        &mut self,
        tick: u64,
        world: &World,
        published: &[PeerPose],
        stop: &AtomicBool,
        maps: &mut dyn FnMut(u32) -> Option<MapSketch>,
    ) -> Result<bool, Interrupt> {
        self.serve_map(maps);
        if !self.shared.is_paused() {
            return Ok(false);
        }
        // The viewers see where the clock stands while it is held.
        if self
            .shared
            .lock()
            .frame
            .as_ref()
            .is_none_or(|f| f.tick != tick || !f.paused)
        {
            self.take_frame(tick, world, published, Instant::now());
        }
        let mut beat = Instant::now();
        loop {
            {
                let mut state = self.shared.lock();
                if !self.shared.is_paused() {
                    break;
                }
                if state.steps_allowed > 0 {
                    state.steps_allowed -= 1;
                    break;
                }
                state = self
                    .shared
                    .controls
                    .wait_timeout(state, HOLD_POLL)
                    .unwrap_or_else(|e| e.into_inner())
                    .0;
                drop(state);
            }
            self.serve_map(maps);
            self.offer_pending();
            if stop.load(Ordering::SeqCst) {
                return Err(Interrupt::Stopped);
            }
            if beat.elapsed() >= HEARTBEAT {
                beat = Instant::now();
                if let Some(heartbeat) = self.heartbeat.as_mut() {
                    heartbeat(tick);
                }
            }
        }
        let now = Instant::now();
        self.counted_from = (tick, now);
        Ok(true)
    }

    fn watch(
        &mut self,
        tick: u64,
        world: &World,
        poses: &[PeerPose],
        events: &TickEvents,
        maps: &mut dyn FnMut(u32) -> Option<MapSketch>,
    ) {
        for death in &events.deaths {
            let how = match death.fate {
                Fate::Starved => "starved",
                Fate::Crashed => "crashed",
                Fate::Alive => "died",
            };
            self.push_event(
                death.tick,
                Some(death.robot),
                "death",
                format!("robot {} {how}", death.robot),
            );
        }
        self.offer_pending();
        self.serve_map(maps);
        let done = tick + 1;
        let now = Instant::now();
        if now >= self.next_due || done >= self.steps || self.shared.is_paused() {
            self.next_due = now + self.interval;
            self.take_frame(done, world, poses, now);
        }
    }

    fn fault(&mut self, record: &FaultRecord) {
        let kind = serde_json::to_value(record.kind)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_else(|| format!("{:?}", record.kind));
        let outcome = serde_json::to_value(record.outcome)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_else(|| format!("{:?}", record.outcome));
        let who = record
            .robot
            .map_or_else(|| "the world".to_string(), |r| format!("robot {r}"));
        self.push_event(
            record.tick,
            record.robot,
            &kind,
            format!("{kind} of {who}: {outcome}"),
        );
    }
}
