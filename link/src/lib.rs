//! `link` owns cogswarm's transport edge, on one host and across hosts: everything that makes the
//! brain and the world, pure libraries, into processes of a run.
//!
//! - [`run`]: a run's isolated iceoryx2 configuration (prefix and root from the run id), nodes and
//!   their liveness, the run's root with its owner file, clean-up of what runs leave behind;
//! - [`ports`]: the run's services, each payload and size defined once for both sides;
//! - [`doorbell`]: the lockstep's futex wake-ups; [`floor`]: the lockstep of processes that only
//!   answer the doorbell, what a tick of N processes costs on a machine at the least;
//! - [`agent`]: [`AgentLink`], what an agent process (or a bridge) calls to join and step;
//! - [`exchange`]: the world's side of a tick, written once ([`exchange::Exchange`]) over the seam
//!   [`exchange::Route`], one implementation per way of reaching agents: [`local::LocalAgents`]
//!   (iceoryx2 and the doorbell), [`socket::SocketRoute`] (the socket peer),
//!   [`hosts::HostGate`] (agent hosts over Zenoh, a relay each; [`hosts::HostLink`] is a
//!   relay's side); [`remote`]: the Zenoh endpoints, TLS and the seal; [`hostauth`]: over TLS,
//!   a host's certificate bound to its name, and its frames encrypted for it alone;
//! - [`hub`]: [`WorldHub`], the world process's side of a run: its services, admission, the
//!   exchange over its routes, fault requests to the supervisor, the event stream;
//! - [`body`]: [`body::BodyLink`], what a bridge calls to carry a robot's body (its measured pose
//!   in, the world's command out); [`body_hub`]: the world's side of the bridges;
//! - [`pace`]: the real-time clock (`clock.mode = "realtime"`);
//! - [`supervisor`]: [`SupervisorLink`], the recorder's and supervisor's side;
//! - [`socket`]: the same lockstep over Unix domain sockets, the peer iceoryx2 is measured
//!   against ([`socket::SocketAgent`], [`socket::SocketRoute`]);
//! - [`secret`]: the run's secret; [`process`]: start-up and logging of every run process;
//! - [`clean`]: `cogswarm clean`, what dead runs of this user left behind, removed.
//!
//! Messages themselves (their layout, the codec) are the contract and live in `proto`.

pub mod agent;
pub mod body;
pub mod body_hub;
pub mod clean;
pub mod doorbell;
pub mod exchange;
pub mod floor;
pub mod hostauth;
pub mod hosts;
pub mod hub;
pub mod local;
pub mod pace;
pub mod ports;
pub mod process;
pub mod remote;
pub mod run;
pub mod secret;
pub mod socket;
pub mod supervisor;

pub use agent::{AgentLink, JoinError, JoinOptions, Joined, Next, TickView};
pub use hub::{Admission, HubError, HubOptions, WorldHub};
pub use run::TransportError;
pub use supervisor::SupervisorLink;
