//! The live view of a run (`cogswarm run --view`): what a browser sees of a swarm while it runs,
//! and the hands it has on the run's clock.
//!
//! It owns three pieces, at the edge of the lockstep and never on its path:
//! - [`LiveView`], the lockstep's [`Observer`](world_server::lockstep::Observer): after a tick
//!   it takes a [`Frame`] (poses, modes, who imitates whom, essential variables, the survivors)
//!   at most `rate` times a second, keeps the deaths and restarts as they happen, answers a
//!   viewer's request for one robot's map between ticks, and holds the clock between ticks
//!   while a viewer has paused the run (a pause or a step changes no result);
//! - [`ViewServer`], the HTTP server of the page and its JSON protocol (`docs/view.md`), on
//!   127.0.0.1 unless told otherwise; every request carries the run's token;
//! - the page itself (`assets/live.html`), in the look of `replay.html`.
//!
//! A viewer that is slow or stalled takes frames less often; the lockstep never waits for it.

mod live;
mod server;

pub use live::{Frame, LiveView, RobotFrame, Scene, Shared, ViewEvent};
pub use server::{idle_priority, new_token, ViewError, ViewPlan, ViewServer};
