//! The recorder's and supervisor's side of the link (`cogswarm`): it reads the world's events
//! (tick records, fault requests, how the run ended) and answers the world's fault requests,
//! signed with the run's secret.

use crate::ports::{self, services, BytesPublisher, BytesService, BytesSubscriber};
use crate::run::{self, iox};
use crate::TransportError;
use iceoryx2::prelude::*;
use proto::wire::{
    codec, DropCounts, EventEnvelope, FaultReply, SupervisorEnvelope, WorldEvent, PROTOCOL_VERSION,
};
use std::time::Instant;

/// A recorder's and supervisor's connection to one run's world.
pub struct SupervisorLink {
    tag: u64,
    secret: u64,
    events_in: Option<BytesSubscriber>,
    events: Option<BytesService>,
    supervisor_out: BytesPublisher,
    _supervisor: BytesService,
    run_id: String,
    // Last: the node outlives its ports.
    _node: Node<ipc::Service>,
}

impl SupervisorLink {
    /// Connects to the world of `run_id` as its recorder, retrying until the world made its
    /// services, `deadline` passes, or `world_gone` says it died.
    pub fn connect(
        run_id: &str,
        secret: u64,
        deadline: Instant,
        mut world_gone: impl FnMut() -> Option<TransportError>,
    ) -> Result<SupervisorLink, TransportError> {
        let config = run::run_config(run_id)?;
        let node = run::create_node(&config, "recorder")?;
        run::restrict_shm(run_id);
        let limits = ports::ServiceLimits::for_robots(0);
        let events = ports::open_bytes(&node, run_id, services::EVENTS, deadline, &mut world_gone)?;
        let events_in = events
            .subscriber_builder()
            .buffer_size(limits.events_buffer)
            .create()
            .map_err(iox("events subscriber"))?;
        let supervisor = ports::open_bytes(
            &node,
            run_id,
            services::SUPERVISOR,
            deadline,
            &mut world_gone,
        )?;
        let supervisor_out = ports::bytes_publisher(
            &supervisor,
            limits.supervisor_message_bytes,
            "supervisor publisher",
        )?;
        // Every service exists now: no other user may write into the run's shared memory.
        run::restrict_shm(run_id);
        Ok(SupervisorLink {
            tag: run::run_tag(run_id),
            secret,
            events_in: Some(events_in),
            events: Some(events),
            supervisor_out,
            _supervisor: supervisor,
            run_id: run_id.to_string(),
            _node: node,
        })
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The next event of the run, if one is waiting; events of another protocol or run are
    /// dropped and counted in `dropped`.
    pub fn receive(&self, dropped: &mut DropCounts) -> Result<Option<WorldEvent>, TransportError> {
        let Some(events_in) = &self.events_in else {
            return Ok(None);
        };
        while let Some(sample) = events_in.receive().map_err(iox("receive events"))? {
            match codec::decode::<EventEnvelope>(sample.payload()) {
                Ok(e) if e.protocol == PROTOCOL_VERSION && e.run_tag == self.tag => {
                    return Ok(Some(e.event))
                }
                Ok(_) | Err(_) => dropped.malformed += 1,
            }
        }
        Ok(None)
    }

    /// Whether events are waiting.
    pub fn has_events(&self) -> bool {
        self.events_in
            .as_ref()
            .is_some_and(|s| s.has_samples().unwrap_or(false))
    }

    /// Answers one of the world's fault requests.
    pub fn answer(&self, reply: FaultReply) -> Result<(), TransportError> {
        let bytes = codec::encode(&SupervisorEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: self.tag,
            secret: self.secret,
            reply,
        });
        ports::send_bytes(&self.supervisor_out, &bytes)
            .map_err(|e| TransportError::Protocol(format!("answer the world: {e}")))
    }

    /// Lets go of the events (the world waits for that before it exits).
    pub fn close_events(&mut self) {
        self.events_in = None;
        self.events = None;
    }
}
